"""Nothing silently wrong: output paths checked before work, locks, resuming, interrupts."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import wildmotion as wm
from wildmotion.cli.main import app
from wildmotion.errors import OutputError
from wildmotion.io.files import output_lock
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import make_synthetic_trial

runner = CliRunner()


@pytest.fixture(scope="module")
def trial_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_trial(
        make_synthetic_trial(n_frames=20), tmp_path_factory.mktemp("trials") / "synth"
    )


def _one_line(output: str) -> str:
    return " ".join(output.split())


def test_an_out_that_is_a_file_is_refused_before_the_fit(trial_folder: Path, tmp_path: Path):
    out = tmp_path / "out"
    out.write_text("not a folder")
    result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(out)])
    assert result.exit_code == 1
    assert f"{out}" in _one_line(result.output) and "is a file" in _one_line(result.output)
    assert "iterations" not in result.output  # refused before any solve
    assert out.read_text() == "not a folder"


def test_an_out_estimate_that_is_a_folder_is_refused(trial_folder: Path, tmp_path: Path):
    (tmp_path / "out" / "estimate.nc").mkdir(parents=True)
    result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1
    assert "is a folder; expected the path of a file" in _one_line(result.output)


def test_an_existing_estimate_is_kept_without_overwrite(trial_folder: Path, tmp_path: Path):
    out = tmp_path / "out"
    assert runner.invoke(app, ["fit", str(trial_folder), "--out", str(out)]).exit_code == 0
    before = (out / "estimate.nc").stat().st_mtime_ns
    result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(out)])
    assert result.exit_code == 1
    assert "already exists; pass --overwrite" in _one_line(result.output)
    assert (out / "estimate.nc").stat().st_mtime_ns == before
    result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(out), "--overwrite"])
    assert result.exit_code == 0, result.output
    assert (out / "estimate.nc").stat().st_mtime_ns != before


def test_a_locked_output_is_refused(trial_folder: Path, tmp_path: Path):
    """Two runs into one folder cannot both win: the second names the first's process."""
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        out = tmp_path / "out"
        out.mkdir()
        (out / ".estimate.nc.lock").write_text(str(holder.pid))
        result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(out)])
        assert result.exit_code == 1
        assert f"another wildmotion run (process {holder.pid})" in _one_line(result.output)
        assert not (out / "estimate.nc").exists()
    finally:
        holder.kill()
        holder.wait()
    # its process gone, the lock is stale and taken over
    result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert not (out / ".estimate.nc.lock").exists()


def test_a_failed_run_leaves_no_folder_behind(tmp_path: Path):
    target = tmp_path / "a" / "b" / "estimate.nc"
    with pytest.raises(RuntimeError), output_lock(target):
        assert (tmp_path / "a" / "b" / ".estimate.nc.lock").is_file()
        raise RuntimeError("fit failed")
    assert not (tmp_path / "a").exists()


def test_fit_many_resumes_and_refits_only_what_changed(trial_folder: Path, tmp_path: Path):
    second = tmp_path / "trials" / "synth2"
    write_synthetic_trial(make_synthetic_trial(n_frames=20, seed=1), second)
    out = tmp_path / "out"
    first_run = wm.fit_many([trial_folder, second], out)
    assert [r.ok and not r.skipped for r in first_run] == [True, True]
    stamps = [r.estimate_path.stat().st_mtime_ns for r in first_run]
    again = wm.fit_many([trial_folder, second], out)
    assert [r.skipped for r in again] == [True, True]
    assert [r.estimate_path.stat().st_mtime_ns for r in again] == stamps
    assert again[0].summary["median_px"] == pytest.approx(first_run[0].summary["median_px"])
    # other settings: the existing estimates do not match them and are not replaced silently
    changed = wm.fit_many([trial_folder], out, options=wm.FteOptions(sigma_scale=2.0))
    assert not changed[0].ok and "fitted from other inputs or settings" in changed[0].error
    forced = wm.fit_many([trial_folder], out, options=wm.FteOptions(sigma_scale=2.0), force=True)
    assert forced[0].ok and not forced[0].skipped
    assert forced[0].estimate_path.stat().st_mtime_ns != stamps[0]


def test_fit_many_refuses_a_file_as_out(trial_folder: Path, tmp_path: Path):
    (tmp_path / "out").write_text("")
    with pytest.raises(OutputError, match="is a file; expected a folder"):
        wm.fit_many([trial_folder], tmp_path / "out")


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_solve_and_writes_nothing(
    trial_folder: Path, tmp_path: Path, sig: int, code: int
):
    """The signal is sent once IPOPT is iterating (its log is read), not after a delay."""
    out = tmp_path / "out"
    exe = Path(sys.executable).with_name("wildmotion")
    proc = subprocess.Popen(
        [str(exe), "fit", str(trial_folder), "--out", str(out), "--method", "kfte-freeform", "-v"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.lstrip().startswith("iter"):  # IPOPT's iteration table has started
            break
    proc.send_signal(sig)
    rest = proc.stdout.read()
    assert proc.wait(timeout=120) == code, rest
    stopped = [line for line in rest.splitlines() if line.startswith("stopped:")]
    assert stopped == [
        f"stopped: interrupted by {signal.Signals(sig).name}; nothing unfinished was written "
        "(a batch keeps the estimates it had completed)"
    ]
    assert not out.exists()


@pytest.fixture(scope="module")
def estimate_file(trial_folder: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fit") / "estimate.nc"
    wm.fit_and_save(trial_folder, path)
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda ref: ref.assign_attrs(trial="another_trial"), "is a reference of trial"),
        (lambda ref: ref.assign_coords(frame=ref["frame"] + 1000), "covers 0 of the estimate's"),
        (lambda ref: ref.assign(position=ref["position"] + 6.0), "a median 10.39 m from"),
    ],
)
def test_evaluate_refuses_another_trials_reference(
    estimate_file: Path, tmp_path: Path, edit, message: str
):
    reference = edit(wm.open_estimate(estimate_file).load())
    path = tmp_path / "reference.nc"
    wm.save_estimate(reference, path)
    result = runner.invoke(app, ["evaluate", str(estimate_file), "--reference", str(path)])
    assert result.exit_code == 1
    assert message in _one_line(result.output) and "pass --force" in _one_line(result.output)
    forced = runner.invoke(
        app, ["evaluate", str(estimate_file), "--reference", str(path), "--force"]
    )
    if "covers 0" in message:  # forced, it still has no frame to compare
        assert forced.exit_code == 1 and "no frame in common" in forced.output
    else:
        assert forced.exit_code == 0, forced.output


def test_evaluate_accepts_its_own_trials_reference(estimate_file: Path):
    report = wm.evaluate(estimate_file, reference=estimate_file)
    assert report.mpe_mm == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--max-iter", "-5"], "FteOptions.max_iter: expected a whole number >= 1, got -5"),
        (["--likelihood-threshold", "1.5"], "FteOptions.likelihood_threshold: expected a number"),
        (["--camera-weight", "cam1=-1"], "FteOptions.camera_weights['cam1']: expected a finite"),
        (["--camera-weight", "cam9=1"], "camera weights name unknown cameras ['cam9']"),
        (
            ["--method", "kfte-freeform", "--friction", "-1"],
            "KfteOptions.friction: expected a finite number > 0, got -1.0",
        ),
    ],
)
def test_options_out_of_range_are_refused_before_the_fit(
    trial_folder: Path, tmp_path: Path, args: list[str], message: str
):
    out = tmp_path / "out"
    result = runner.invoke(app, ["fit", str(trial_folder), "--out", str(out), *args])
    assert result.exit_code == 1, result.output
    assert message in _one_line(result.output)
    assert not out.exists()


def _preset_text() -> str:
    from importlib import resources

    return (resources.files("wildmotion.presets") / "cheetah.toml").read_text()


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "bodyF = [0.444, 14, 0.1141140942]",
            "bodyF = [0.444, -14, 0.1141140942]",
            "link 'bodyF': length, mass and radius must be finite and > 0",
        ),
        (
            "neck = [0.350, 0.4, 0.1]",
            "neck = [-0.350, 0.4, 0.1]",
            "link 'neck': length, mass and radius must be finite and > 0",
        ),
        (
            'limits = [[0, "pi"]], motion_sd = [186]',
            'limits = [["pi", 0]], motion_sd = [186]',
            "joint 'l_front_knee' (l_front_knee_pitch): lower limit 3.14",
        ),
    ],
)
def test_a_physically_impossible_model_is_refused(
    trial_folder: Path, tmp_path: Path, old: str, new: str, message: str
):
    text = _preset_text()
    assert old in text
    model = tmp_path / "model.toml"
    model.write_text(text.replace(old, new, 1))
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["fit", str(trial_folder), "--out", str(out), "--model", str(model)]
    )
    assert result.exit_code == 1
    assert f"{model}: subject" in _one_line(result.output) or f"{model}: joint" in _one_line(
        result.output
    )
    assert message in _one_line(result.output)
    assert not out.exists()


def test_a_model_file_that_is_not_text_is_named(tmp_path: Path):
    model = tmp_path / "model.toml"
    model.write_bytes(b"\xff\xfe[model]\x00\x81")
    with pytest.raises(wm.ModelError, match=r"model\.toml: not a text model file"):
        wm.load_model(model)


def test_an_export_replaces_the_whole_set_only_with_overwrite(estimate_file: Path, tmp_path: Path):
    out = tmp_path / "export"
    out.mkdir()
    (out / "grf.mot").write_text("an earlier kinetic export")
    (out / "notes.txt").write_text("the user's own file")
    result = runner.invoke(app, ["export", str(estimate_file), "--out", str(out)])
    assert result.exit_code == 1
    assert "holds an earlier export (grf.mot); pass --overwrite" in _one_line(result.output)
    assert not (out / "markers.trc").exists()
    result = runner.invoke(app, ["export", str(estimate_file), "--out", str(out), "--overwrite"])
    assert result.exit_code == 0, result.output
    assert (out / "markers.trc").is_file() and (out / "reprojection").is_dir()
    assert not (out / "grf.mot").exists()  # the kinematic estimate's set has no kinetic files
    assert (out / "notes.txt").read_text() == "the user's own file"

"""The command line, run the way a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from wildmotion.cli.main import app
from wildmotion.io.estimate import read_estimate
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import make_synthetic_trial

runner = CliRunner()


def test_help_lists_the_commands():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("demo", "fit", "evaluate"):
        assert command in result.output


def test_fit_reports_a_missing_trial(tmp_path):
    result = runner.invoke(app, ["fit", str(tmp_path / "nope"), "--out", str(tmp_path / "out")])
    assert result.exit_code == 1
    assert "error:" in result.output and "trial folder not found" in " ".join(result.output.split())
    assert not (tmp_path / "out").exists()


def test_fit_unknown_subject(tmp_path):
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    out = tmp_path / "out"
    result = runner.invoke(app, ["fit", str(folder), "--out", str(out), "--subject", "zorro"])
    assert result.exit_code == 1
    assert "unknown subject 'zorro'" in result.output
    assert not (out / "estimate.nc").exists()


def test_messages_keep_their_brackets(tmp_path, monkeypatch):
    """Paths and error text are printed as they are, not read as rich markup ("[run1]")."""
    from wildmotion.cli.terminal import console

    monkeypatch.setattr(console, "width", 40)  # a long path in a narrow console: one line
    result = runner.invoke(app, ["fit", str(tmp_path / "trial[run1]"), "--out", str(tmp_path)])
    assert result.exit_code == 1
    # one line, not wrapped at the console's width whatever the temporary path's length
    assert f"{tmp_path / 'trial[run1]'}: trial folder not found" in result.output.splitlines()[-1]
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    out = tmp_path / "out[run1]"
    result = runner.invoke(app, ["fit", str(folder), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert any(line.endswith(f"{out}/estimate.nc") for line in result.output.splitlines())


def test_non_convergence_writes_nothing(tmp_path):
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    out = tmp_path / "out"
    result = runner.invoke(app, ["fit", str(folder), "--out", str(out), "--max-iter", "2"])
    assert result.exit_code == 1
    assert "did not converge" in result.output
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--no-kinetics"])
    assert result.exit_code == 0, result.output
    assert "MPE against the truth" in result.output
    from wildmotion.evaluation import mpe

    ds = read_estimate(tmp_path / "estimate.nc")
    truth = np.load(tmp_path / "trial" / "truth" / "truth.npz")
    assert mpe(ds["position"].to_numpy(), truth["positions"]) <= 10.0
    assert ds.attrs["success"] and ds.attrs["method"] == "fte"


@pytest.mark.slow
def test_kinetic_demo_end_to_end(tmp_path):
    # a coarse (200 Hz) simulation keeps this test short; the 1 kHz truth is checked in
    # test_synthetic_kinetics.py
    result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--sim-fps", "200"])
    assert result.exit_code == 0, result.output
    assert "vertical GRF RMSE" in result.output and "kfte-freeform" in result.output
    truth = np.load(tmp_path / "kinetic_trial" / "truth" / "kinetics.npz")
    for method in ("kfte-sinusoidal", "kfte-freeform"):
        ds = read_estimate(tmp_path / f"estimate_{method}.nc")
        assert ds.attrs["success"] and ds.attrs["method"] == method
        # the estimate covers the truth's frames; GRF in N, NaN only at the two end frames
        assert list(ds["frame"].values) == list(truth["frames"])
        assert np.isnan(ds["grf"].values[[0, -1]]).all()
        assert np.isfinite(ds["grf"].values[1:-1]).all()
        exported = tmp_path / f"export_{method}"
        assert {"markers.trc", "markers.c3d", "grf.mot"} <= {p.name for p in exported.iterdir()}
    assert "export_kfte-freeform" in "".join(result.output.split())
    ds = read_estimate(tmp_path / "estimate_kfte-freeform.nc")
    inner = slice(1, -1)
    err = ds["grf"].values[inner, :, 2] - truth["grf_N"][inner, :, 2]
    peak = truth["grf_N"][..., 2].max()
    assert np.sqrt(np.mean(err**2)) / peak <= 0.10


@pytest.mark.slow
def test_fit_and_evaluate_a_shared_trial(tmp_path, shared_data: Path):
    folder = shared_data / "acinoset" / "2017_08_29_top_phantom_run1_1"
    out = tmp_path / "phantom"
    result = runner.invoke(app, ["fit", str(folder), "--method", "fte", "--out", str(out)])
    assert result.exit_code == 0, result.output
    ds = read_estimate(out / "estimate.nc")
    assert ds.sizes == {
        "frame": 44,
        "keypoint": 24,
        "space": 3,
        "view": 6,
        "uv": 2,
        "dof": 28,
        "joint": 22,
        "foot": 4,
    }
    for attr in (
        "method",
        "options",
        "solver_status",
        "iterations",
        "objective",
        "build_time_s",
        "solve_time_s",
        "total_time_s",
        "versions",
    ):
        assert attr in ds.attrs
    np.testing.assert_array_equal(ds["frame"], np.arange(59, 103))
    report = tmp_path / "eval.json"
    result = runner.invoke(
        app,
        [
            "evaluate",
            str(out / "estimate.nc"),
            "--reference",
            str(folder / "reference" / "fte.npz"),
            "--json",
            str(report),
        ],
    )
    assert result.exit_code == 0, result.output
    metrics = json.loads(report.read_text())
    assert metrics["position"]["mpe_mm"] <= 30.0
    assert set(metrics["reprojection"]) == {"cam1", "cam2", "cam3", "cam4", "cam5", "cam6", "all"}


def test_kfte_without_contacts_and_no_foot_down_is_refused(tmp_path):
    """No contact windows in the metadata, and none to detect: the ground is 1 m below the paws."""
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    meta_path = folder / "metadata.json"
    meta = json.loads(meta_path.read_text())
    meta["contacts"] = {}
    meta["ground_plane_height_m"] = -1.0
    meta_path.write_text(json.dumps(meta))
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["fit", str(folder), "--out", str(out), "--method", "kfte-freeform"]
    )
    assert result.exit_code == 1
    text = "".join(result.output.split())  # rich wraps long lines anywhere
    assert "metadata.json" in text and "field'contacts'hasnocontactwindows" in text
    assert "nofootwithin5cmoftheground" in text
    assert not (out / "estimate.nc").exists()


def test_peak_grf_of_an_unknown_foot_is_refused_before_fitting(tmp_path):
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    out = tmp_path / "out"
    args = ["fit", str(folder), "--out", str(out), "--method", "kfte-sinusoidal"]
    result = runner.invoke(app, [*args, "--peak-grf", "HXX=1.2"])
    assert result.exit_code == 1
    text = " ".join(result.output.split())
    assert "peak GRF given for unknown feet ['HXX']" in text and "'HFL'" in text
    assert "fitting" not in text
    result = runner.invoke(app, [*args, "--peak-grf", "HFL"])
    assert result.exit_code == 2
    assert "expected FOOT=BW, got 'HFL'" in " ".join(result.output.split())
    assert not out.exists()


def test_evaluate_force_plates_needs_a_kinetic_estimate(tmp_path):
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    out = tmp_path / "out"
    assert runner.invoke(app, ["fit", str(folder), "--out", str(out)]).exit_code == 0
    plates = tmp_path / "grf.csv"
    plates.write_text("frame,time_s,HFL_Fx_N,HFL_Fy_N,HFL_Fz_N\n0,0.0,0,0,0\n")
    result = runner.invoke(
        app, ["evaluate", str(out / "estimate.nc"), "--force-plates", str(plates)]
    )
    assert result.exit_code == 1
    assert "has no 'grf'" in " ".join(result.output.split())


def test_fit_several_trials_shares_the_solver_and_reports_failures(tmp_path):
    a = write_synthetic_trial(make_synthetic_trial(n_frames=20, seed=1), tmp_path / "run_a")
    b = write_synthetic_trial(make_synthetic_trial(n_frames=20, seed=2), tmp_path / "run_b")
    broken = write_synthetic_trial(make_synthetic_trial(n_frames=20, seed=3), tmp_path / "run_c")
    (broken / "metadata.json").write_text("{ not json")
    out = tmp_path / "out"
    result = runner.invoke(app, ["fit", str(a), str(broken), str(b), "--out", str(out)])
    assert result.exit_code == 1
    text = " ".join(result.output.split())
    assert "1 of 3 trials failed: run_c" in text and "malformed JSON" in text
    assert "fte: 2 of 3 trials fitted" in text  # the closing table, a row per trial
    assert text.count("median residual per camera: cam1") == 2  # each fitted trial's cameras
    first, second = (read_estimate(out / name / "estimate.nc") for name in ("run_a", "run_b"))
    assert first.attrs["success"] and second.attrs["success"]
    assert second.attrs["build_time_s"] < 0.1 * first.attrs["build_time_s"]  # solver reused
    assert not (out / "run_c").exists()


def test_fit_uncertainty_switch(tmp_path):
    """By default the estimate carries <variable>_sd; --no-uncertainty leaves them out."""
    import xarray as xr

    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    for flag, expected in (("--uncertainty", True), ("--no-uncertainty", False)):
        out = tmp_path / flag.strip("-")
        result = runner.invoke(app, ["fit", str(folder), "--out", str(out), flag])
        assert result.exit_code == 0, result.output
        with xr.open_dataset(out / "estimate.nc") as ds:
            assert ("position_sd" in ds) is expected and ("joint_angle_sd" in ds) is expected
            if expected:
                sd = ds["position_sd"].to_numpy()
                assert np.isfinite(sd).all() and (sd > 0).all()

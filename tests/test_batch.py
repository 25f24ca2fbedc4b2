"""Batches of trials (issue 16): worker processes, Dask clusters, resuming, summary.csv, synth.

The fits are deterministic, so a trial's estimate is the same whichever way the batch runs:
serially here, in worker processes of one thread each, or on a Dask cluster (the per-frame
threads of a serial fit only change the last bits, hence the 1e-9 tolerance).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import wildmotion as wm
from wildmotion.batch import SUMMARY_COLUMNS, TrialFit, _grf_rmse, write_summary
from wildmotion.cli.main import app
from wildmotion.io.estimate import read_estimate
from wildmotion.synthetic.folder import (
    read_kinetic_truth,
    synthesise_trial,
    write_synthetic_trial,
)
from wildmotion.synthetic.gallop import make_synthetic_trial

runner = CliRunner()

#: The variables whose values must agree between runs (those an estimate has of them).
COMPARED = ("position", "q", "joint_angle", "torque", "grf", "reprojection_residual")

#: Synthetic trials of one structure (12 frames, 3 cameras): a worker builds its solver once.
SEEDS = (1, 2, 3, 4)


def _one_line(output: str) -> str:
    return " ".join(output.split())


def _distributed():
    return pytest.importorskip(
        "distributed", reason='Dask distributed is not installed (pip install "wildmotion[dask]")'
    )


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("batch_trials")
    return [
        write_synthetic_trial(
            make_synthetic_trial(n_frames=12, n_cameras=3, seed=s), root / f"t{s}"
        )
        for s in SEEDS
    ]


@pytest.fixture(scope="module")
def serial(trials: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The serial run of ``trials``: the reference of every other way of running them."""
    out = tmp_path_factory.mktemp("serial")
    runs = wm.fit_many(trials, out)
    assert [r.status for r in runs] == ["fitted"] * len(trials)
    return out


def assert_same_estimates(out: Path, reference: Path, names: list[str]) -> None:
    for name in names:
        ours, theirs = (
            read_estimate(out / name / "estimate.nc"),
            read_estimate(reference / name / "estimate.nc"),
        )
        assert ours.attrs["iterations"] == theirs.attrs["iterations"], name
        assert ours.attrs["inputs_hash"] == theirs.attrs["inputs_hash"], name
        for var in COMPARED:
            if var in theirs:
                np.testing.assert_allclose(
                    ours[var].to_numpy(), theirs[var].to_numpy(), rtol=0, atol=1e-9,
                    err_msg=f"{name}: {var}",
                )  # fmt: skip


def read_summary(out: Path) -> list[dict[str, str]]:
    with (out / "summary.csv").open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames or ()) == SUMMARY_COLUMNS
        return list(reader)


def test_workers_equal_serial_and_a_failing_trial_is_reported(
    trials: list[Path], serial: Path, tmp_path: Path
):
    broken = tmp_path / "broken"
    shutil.copytree(trials[0], broken)
    (broken / "metadata.json").write_text("{ not json")
    out = tmp_path / "out"
    seen: list[tuple[str, int]] = []
    runs = wm.fit_many(
        [*trials[:2], broken, *trials[2:]],
        out,
        workers=2,
        on_result=lambda r: seen.append((r.name, os.getpid())),
    )
    names = [t.name for t in trials]
    assert [r.name for r in runs] == [*names[:2], "broken", *names[2:]]  # the order given
    assert [r.status for r in runs] == ["fitted", "fitted", "failed", "fitted", "fitted"]
    assert "malformed JSON" in runs[2].error
    assert sorted(n for n, _ in seen) == sorted(r.name for r in runs)
    assert {pid for _, pid in seen} == {os.getpid()}  # on_result: in this process
    assert_same_estimates(out, serial, names)
    # each worker built the solver of the one structure once, then reused it
    builds = [r.summary["build_time_s"] for r in runs if r.ok]
    assert sum(b > 0 for b in builds) <= 2
    rows = read_summary(out)
    assert [row["trial"] for row in rows] == [r.name for r in runs]
    assert rows[2]["status"] == "failed" and "malformed JSON" in rows[2]["error"]
    assert rows[2]["iterations"] == "" and rows[2]["median_px"] == ""
    for row, run in zip(rows, runs, strict=True):
        if run.ok:
            assert row["status"] == "fitted" and row["error"] == ""
            assert int(row["iterations"]) == run.summary["iterations"]
            assert float(row["median_px"]) == run.summary["median_px"]
            assert float(row["total_time_s"]) == run.summary["total_time_s"]
            assert row["grf_rmse_z_N"] == ""  # kinematic method: no GRF
    assert not (out / "broken").exists()


def test_workers_fit_with_one_thread_and_the_batch_module_loads_no_solver():
    from wildmotion.batch import _run_in_pool

    code = "import sys, wildmotion.batch; print(sorted({'casadi', 'numpy', 'xarray', " \
        "'wildmotion.api', 'wildmotion.estimation.nlp'} & set(sys.modules)))"  # fmt: skip
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert loaded.stdout.strip() == "[]", loaded.stderr  # workers set their threads first
    got: dict[int, object] = {}
    expr = "__import__('wildmotion.estimation.nlp', fromlist=['N_THREADS']).N_THREADS"
    env = "__import__('os').environ['OMP_NUM_THREADS']"
    pools = "max(i['num_threads'] for i in __import__('threadpoolctl').threadpool_info())"
    before = dict(os.environ)
    __import__("numpy")  # a forked worker has this process's BLAS, started before the pool
    _run_in_pool([(0, expr), (1, env), (2, pools)], 2, got.__setitem__, task=eval)
    # one thread for the per-frame work, for OpenMP, and in every BLAS or OpenMP pool loaded
    assert got == {0: 1, 1: "1", 2: 1}
    assert dict(os.environ) == before  # this process's environment is left as it was


def test_a_second_run_skips_everything_without_starting_workers(
    trials: list[Path], serial: Path, tmp_path: Path
):
    out = tmp_path / "out"
    shutil.copytree(serial, out)
    stamps = {t.name: (out / t.name / "estimate.nc").stat().st_mtime_ns for t in trials}
    runs = wm.fit_many(trials, out, workers=2)
    assert [r.status for r in runs] == ["skipped"] * len(trials)
    assert {t.name: (out / t.name / "estimate.nc").stat().st_mtime_ns for t in trials} == stamps
    assert [row["status"] for row in read_summary(out)] == ["skipped"] * len(trials)
    kept = wm.estimate_summary(read_estimate(serial / trials[0].name / "estimate.nc"))
    assert {k: runs[0].summary[k] for k in kept} == kept
    # other settings: refused without force, before any worker is started
    changed = wm.fit_many(trials[:1], out, options=wm.FteOptions(sigma_scale=2.0), workers=2)
    assert changed[0].status == "failed" and "--force" in changed[0].error


def test_invalid_workers_and_an_unreachable_scheduler_fail_before_any_work(
    trials: list[Path], tmp_path: Path
):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="workers must be a whole number >= 1"):
        wm.fit_many(trials, out, workers=0)
    result = runner.invoke(app, ["fit", *map(str, trials[:2]), "--out", str(out), "--workers", "0"])
    assert result.exit_code == 1
    assert _one_line(result.output) == "error: --workers must be 1 or more, got 0"
    _distributed()
    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    result = runner.invoke(
        app,
        ["fit", *map(str, trials[:2]), "--out", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"],
    )
    assert result.exit_code == 1
    text = _one_line(result.output)
    assert text.startswith(f"error: cannot reach the Dask scheduler at 'tcp://127.0.0.1:{port}'")
    assert result.output.strip().count("\n") == 0  # one line
    assert not out.exists()


def test_a_dask_cluster_equals_serial(trials: list[Path], serial: Path, tmp_path: Path):
    distributed = _distributed()
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        runs = wm.fit_many(trials, tmp_path / "out", scheduler=cluster.scheduler_address)
    assert [r.status for r in runs] == ["fitted"] * len(trials)
    assert_same_estimates(tmp_path / "out", serial, [t.name for t in trials])


def test_summary_rows_and_grf_rmse(tmp_path: Path):
    frames = np.arange(10, 20)
    plates = xr.DataArray(
        np.zeros((10, 1, 3)),
        dims=("frame", "foot", "space"),
        coords={"frame": frames, "foot": ["HFL"], "space": ["x", "y", "z"]},
    )
    plates[3:7, 0, 2] = 400.0
    estimate = xr.Dataset({"grf": plates + xr.DataArray([0.0, 0.0, 30.0], dims="space")})
    rmse = _grf_rmse(estimate, SimpleNamespace(force_plates=plates, fps=200.0, name="t"))
    assert rmse == pytest.approx(30.0)
    assert _grf_rmse(estimate.drop_vars("grf"), SimpleNamespace(force_plates=plates)) is None
    fitted = TrialFit(
        "a,b",
        tmp_path / "a,b" / "estimate.nc",
        summary={"frames": 10, "cameras": 2, "solver_status": "Solve_Succeeded",
                 "iterations": 7, "build_time_s": 1.5, "solve_time_s": 0.25,
                 "total_time_s": 2.0, "median_px": 1.125, "grf_rmse_z_N": rmse},
    )  # fmt: skip
    failed = TrialFit("c", tmp_path / "c" / "estimate.nc", error='bad "quote",\nsecond line')
    write_summary(tmp_path / "summary.csv", [fitted, failed], "kfte-freeform")
    rows = read_summary(tmp_path)
    assert rows[0]["trial"] == "a,b" and rows[0]["status"] == "fitted"
    assert rows[0]["method"] == "kfte-freeform" and rows[0]["iterations"] == "7"
    assert float(rows[0]["grf_rmse_z_N"]) == pytest.approx(30.0)
    assert float(rows[0]["median_px"]) == 1.125
    assert rows[1] == {
        **dict.fromkeys(SUMMARY_COLUMNS, ""),
        "trial": "c",
        "status": "failed",
        "error": 'bad "quote",\nsecond line',
        "method": "kfte-freeform",
        "estimate": str(tmp_path / "c" / "estimate.nc"),
    }
    assert [p.name for p in tmp_path.iterdir()] == ["summary.csv"]  # no temporary file left


def test_what_a_killed_run_left_is_removed_and_a_live_run_is_respected(
    trials: list[Path], serial: Path, tmp_path: Path
):
    out = tmp_path / "out"
    shutil.copytree(serial, out)
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead = gone.stdout.strip()  # the id of a process that has ended
    first, second = (out / t.name for t in trials[:2])
    (first / ".estimate.nc.lock").write_text(dead)
    (first / ".estimate.0123abcd.tmp.nc").write_bytes(b"half an estimate")
    (first / ".wildmotion-write-test-0123abcd").write_bytes(b"")
    (out / ".summary.csv.lock").write_text(dead)
    (out / ".summary.0123abcd.tmp.csv").write_text("trial,sta")
    (out / ".wildmotion-write-test-4567").write_bytes(b"")
    (second / "estimate.nc").unlink()
    (second / ".estimate.nc.lock").write_text(str(os.getppid()))  # a live process holds it
    runs = wm.fit_many(trials, out)
    assert [r.status for r in runs] == ["skipped", "failed", "skipped", "skipped"]
    assert f"another wildmotion run (process {os.getppid()})" in runs[1].error
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    others = [f"{t.name}/estimate.nc" for t in trials if t != trials[1]]
    assert left == sorted(["summary.csv", f"{trials[1].name}/.estimate.nc.lock", *others])


# --- a run killed midway ---------------------------------------------------------------------

#: Files a run may have in its output folder at any moment: estimates, the summary, their locks
#: and the temporary files of their atomic writes (``wildmotion.io.files``).
_ALLOWED = ("estimate.nc", "summary.csv", ".estimate.nc.lock", ".summary.csv.lock")


def _is_temporary(name: str) -> bool:
    """An atomic write's temporary file, or the empty file of a folder's write check."""
    return (
        (name.startswith(".estimate.") and name.endswith(".tmp.nc"))
        or (name.startswith(".summary.") and name.endswith(".tmp.csv"))
        or name.startswith(".wildmotion-write-test-")
    )


def check_no_partial_estimate(out: Path) -> list[Path]:
    """Every estimate in ``out`` opens with all its variables; no other stray file. Returns them."""
    found = []
    for path in sorted(p for p in out.rglob("*") if p.is_file()):
        if path.name == "estimate.nc":
            ds = read_estimate(path)
            assert {"position", "q", "reprojection_residual", "likelihood"} <= set(ds.data_vars)
            assert ds.attrs["inputs_hash"]
            found.append(path)
        else:
            assert path.name in _ALLOWED or _is_temporary(path.name), path
    return found


def _lock_holders(out: Path) -> list[int]:
    pids = []
    for lock in out.rglob(".*.lock"):
        try:
            pids.append(int(lock.read_text().strip() or "0"))
        except (OSError, ValueError):
            pass
    return [p for p in pids if p > 0]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.slow
@pytest.mark.parametrize("workers", [2, 1])
def test_a_killed_run_leaves_only_complete_estimates_and_a_rerun_finishes(
    trials: list[Path], serial: Path, tmp_path: Path, workers: int
):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "wildmotion.cli.main", "fit", *map(str, trials)]
    command += ["--out", str(out), "--workers", str(workers)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    done: list[Path] = []
    try:
        while not done:  # poll until the first estimate is written
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            if out.is_dir():
                done = check_no_partial_estimate(out)
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert len(check_no_partial_estimate(out)) < len(trials)  # killed midway
    deadline = time.monotonic() + 60  # the workers of a killed run leave promptly
    while any(_alive(p) for p in _lock_holders(out)) and time.monotonic() < deadline:
        check_no_partial_estimate(out)
        time.sleep(0.1)
    assert not any(_alive(p) for p in _lock_holders(out))
    finished = [row["trial"] for row in read_summary(out)] if (out / "summary.csv").exists() else []
    assert set(finished) <= {p.parent.name for p in check_no_partial_estimate(out)}

    runs = wm.fit_many(trials, out, workers=workers)
    assert all(r.ok for r in runs), [r.error for r in runs]
    assert {r.name for r in runs if r.skipped} >= set(finished)
    assert [row["status"] for row in read_summary(out)] == [r.status for r in runs]
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert left == ["summary.csv", *(f"{t.name}/estimate.nc" for t in trials)]
    assert_same_estimates(out, serial, [t.name for t in trials])


@pytest.mark.slow
def test_sigterm_stops_the_workers_and_leaves_no_lock(trials: list[Path], tmp_path: Path):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "wildmotion.cli.main", "fit", *map(str, trials)]
    proc = subprocess.Popen(
        [*command, "--out", str(out), "--workers", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        holders: list[int] = []
        while not holders:  # a worker has taken a trial's lock: fits are running
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            holders = [p for p in _lock_holders(out) if p != proc.pid] if out.is_dir() else []
            time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, output
    assert "stopped: interrupted by SIGTERM" in _one_line(output)
    assert not any(_alive(p) for p in holders)  # the workers are gone with the run
    found = check_no_partial_estimate(out) if out.exists() else []
    left = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    # complete estimates (one may have been written as the run stopped) and their summary
    assert left - {"summary.csv"} == {f.relative_to(out).as_posix() for f in found}


# --- a Dask cluster started as a lab would: 'dask scheduler' and two 'dask worker' -----------


def _dask_command() -> list[str]:
    script = Path(sys.executable).with_name("dask")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "dask"]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory: pytest.TempPathFactory):
    """``dask scheduler`` on a free port and two ``dask worker`` processes of one thread."""
    distributed = _distributed()
    folder = tmp_path_factory.mktemp("dask")
    info = folder / "scheduler.json"
    dask = _dask_command()
    logs = (folder / "log.txt").open("w")
    procs = [
        subprocess.Popen(
            [*dask, "scheduler", "--port", "0", "--dashboard-address", ":0",
             "--scheduler-file", str(info)],
            stdout=logs, stderr=subprocess.STDOUT, cwd=folder,
        )
    ]  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not info.is_file() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (folder / "log.txt").read_text()
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [*dask, "worker", address, "--nthreads", "1", "--no-dashboard"],
                    stdout=logs, stderr=subprocess.STDOUT, cwd=folder,
                )
            )  # fmt: skip
        with distributed.Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        logs.close()


@pytest.mark.slow
def test_a_dask_scheduler_and_two_workers_fit_like_serial(
    dask_cluster: str, trials: list[Path], serial: Path, tmp_path: Path
):
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["fit", *map(str, trials), "--out", str(out), "--scheduler", dask_cluster]
    )
    assert result.exit_code == 0, result.output
    assert f"fte: {len(trials)} of {len(trials)} trials fitted" in _one_line(result.output)
    assert_same_estimates(out, serial, [t.name for t in trials])
    assert [row["status"] for row in read_summary(out)] == ["fitted"] * len(trials)
    again = runner.invoke(
        app, ["fit", *map(str, trials), "--out", str(out), "--scheduler", dask_cluster]
    )
    assert again.exit_code == 0, again.output
    assert [row["status"] for row in read_summary(out)] == ["skipped"] * len(trials)


@pytest.mark.slow
def test_the_shared_trials_on_a_dask_cluster_equal_the_serial_run(
    dask_cluster: str, trial_dirs: list[Path], tmp_path: Path
):
    serial_runs = wm.fit_many(trial_dirs, tmp_path / "serial")
    runs = wm.fit_many(trial_dirs, tmp_path / "dask", scheduler=dask_cluster)
    assert [r.status for r in runs] == [r.status for r in serial_runs]
    assert all(r.ok for r in runs), [r.error for r in runs]
    assert_same_estimates(tmp_path / "dask", tmp_path / "serial", [d.name for d in trial_dirs])
    t0 = time.perf_counter()
    again = wm.fit_many(trial_dirs, tmp_path / "dask", scheduler=dask_cluster)
    assert [r.status for r in again] == ["skipped"] * len(trial_dirs)
    assert time.perf_counter() - t0 < 60  # the 10 s target is measured in benchmarks/batch.py


# --- wildmotion synth ------------------------------------------------------------------------


def test_synth_writes_a_trial_with_its_truth(tmp_path: Path):
    out = tmp_path / "synth"
    result = runner.invoke(
        app, ["synth", "--frames", "30", "--cameras", "3", "--seed", "5", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    text = _one_line(result.output)
    assert "30 frames at 200 fps" in text and "3 cameras" in text and "kinematic only" in text
    trial = wm.load_trial(out)
    assert (trial.n_frames, trial.n_views, trial.fps) == (30, 3, 200.0)
    with np.load(out / "truth" / "truth.npz") as truth:
        assert truth["positions"].shape == (30, len(trial.keypoint_names), 3)
        assert list(truth["marker_names"]) == list(trial.keypoint_names)
    same = make_synthetic_trial(n_frames=30, n_cameras=3, seed=5)  # the same gallop at 8 m
    np.testing.assert_array_equal(trial.keypoints.to_numpy(), same.detections)
    refused = runner.invoke(app, ["synth", "--frames", "30", "--out", str(out)])
    assert refused.exit_code == 1 and "--overwrite" in _one_line(refused.output)
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())


def test_synth_sees_a_long_trial_whole_and_refuses_long_kinetics(tmp_path: Path):
    made = synthesise_trial(tmp_path / "long", n_frames=600, n_cameras=2, fps=100.0, seed=1)
    assert made.in_view == 1.0 and made.distance_m > 8.0  # 72 m of path, all in view
    trial = wm.load_trial(made.folder)
    assert trial.n_frames == 600 and trial.fps == 100.0
    near = synthesise_trial(tmp_path / "near", n_frames=600, n_cameras=2, distance=8.0)
    assert near.distance_m == 8.0 and near.in_view < 0.5  # a rig that misses most of the run
    result = runner.invoke(
        app, ["synth", "--frames", "500", "--kinetic", "--out", str(tmp_path / "k")]
    )
    assert result.exit_code == 1
    assert "kinematic-only" in _one_line(result.output)
    assert not (tmp_path / "k").exists()


def test_synth_kinetic_writes_the_kinetic_truth(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The kinetic path, with a stand-in for the minutes-long simulation (tested elsewhere)."""
    from wildmotion.synthetic import kinetics

    calls = []

    def simulated(**kwargs) -> kinetics.KineticSyntheticTrial:
        calls.append(kwargs)
        base = make_synthetic_trial(
            n_frames=kwargs["n_frames"], n_cameras=kwargs["n_cameras"], seed=kwargs["seed"],
            fps=kwargs["camera_fps"],
        )  # fmt: skip
        n, feet = base.n_frames, ["HFL", "HFR", "HBL", "HBR"]
        fields = {f: getattr(base, f) for f in base.__dataclass_fields__}
        return kinetics.KineticSyntheticTrial(
            **fields, grf_true=np.full((n, 4, 3), 7.0), torque_true=np.ones((n, 2)),
            joint_names=["a", "b"], foot_names=feet, sim_fps=kwargs["sim_fps"], sim_offset=5,
        )  # fmt: skip

    monkeypatch.setattr(kinetics, "make_kinetic_synthetic_trial", simulated)
    out = tmp_path / "kinetic"
    result = runner.invoke(
        app, ["synth", "--frames", "10", "--kinetic", "--fps", "90", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "truth/kinetics.npz" in _one_line(result.output)
    assert calls[0]["sim_fps"] == 1080.0  # near 1 kHz, a multiple of 90 fps and of 4 Hz
    trial = wm.load_trial(out)
    truth = read_kinetic_truth(out)
    assert truth.sizes["frame"] == trial.n_frames == 10
    assert float(truth["grf"].max()) == 7.0
    refused = runner.invoke(
        app, ["synth", "--kinetic", "--fps", "29.97", "--out", str(tmp_path / "ntsc")]
    )
    assert refused.exit_code == 1 and "no kinetic truth at 29.97 fps" in _one_line(refused.output)

"""The embedded example: a synthetic trial with known truth, fitted and evaluated end to end."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import xarray as xr

from wildmotion.evaluation import EvaluationReport, evaluate_estimate
from wildmotion.io.estimate import read_reference_npz, write_estimate
from wildmotion.io.trial_writer import write_synthetic_trial
from wildmotion.pipeline import fit_trial
from wildmotion.skeleton.spec import load_skeleton
from wildmotion.synthetic import make_synthetic_trial
from wildmotion.trial import load_trial


@dataclass
class DemoResult:
    """What the demo produced and measured."""

    trial_folder: Path
    estimate_path: Path
    estimate: xr.Dataset
    report: EvaluationReport
    timings: dict[str, float]


def run_demo(
    out: Path,
    seed: int = 0,
    n_frames: int = 50,
    n_cameras: int = 4,
    step: Callable[[str], None] | None = None,
) -> DemoResult:
    """Generate a synthetic gallop, write it as a trial folder, fit it and compare to the truth.

    Parameters
    ----------
    out : pathlib.Path
        Output folder: ``trial/`` (the synthetic trial, with ``truth/truth.npz``) and
        ``estimate.nc``.
    seed : int
        Random seed of the trajectory, rig and detection noise.
    n_frames, n_cameras : int
        Size of the synthetic trial.
    step : callable, optional
        Called with a short description as each stage starts (for progress display).

    Returns
    -------
    DemoResult
        Paths, the estimate, its evaluation against the truth, and stage timings (s).
    """
    step = step or (lambda _: None)
    timings: dict[str, float] = {}
    skeleton = load_skeleton("cheetah")

    t0 = time.perf_counter()
    step("generating a synthetic gallop and a virtual 4-camera rig")
    synthetic = make_synthetic_trial(n_frames=n_frames, n_cameras=n_cameras, seed=seed)
    folder = write_synthetic_trial(synthetic, Path(out) / "trial")
    timings["generate_s"] = time.perf_counter() - t0

    step("fitting (triangulation, inverse kinematics, FTE)")
    t0 = time.perf_counter()
    trial = load_trial(folder, skeleton.marker_names, 0.5, skeleton.foot_names)
    estimate = fit_trial(trial, skeleton, "fte")
    timings["fit_s"] = time.perf_counter() - t0
    path = Path(out) / "estimate.nc"
    write_estimate(estimate, path)

    step("evaluating against the synthetic truth")
    truth = read_reference_npz(folder / "truth" / "truth.npz")
    truth.attrs["method"] = "synthetic truth"
    report = evaluate_estimate(estimate, truth, threshold=0.5)
    timings.update(
        build_s=estimate.attrs["build_time_s"],
        solve_s=estimate.attrs["solve_time_s"],
    )
    return DemoResult(folder, path, estimate, report, timings)

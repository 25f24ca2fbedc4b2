"""The embedded example: synthetic trials with known truth, fitted and evaluated end to end.

:func:`run_demo` checks the kinematics (FTE) on a synthetic gallop; :func:`run_kinetic_demo`
checks the joint torques and GRF of both K-FTE methods on a physically consistent one. Both
report their stages (and every IPOPT iteration within them) to a ``progress`` callback as
:class:`DemoProgress`, with the time each stage is expected to take; :func:`demo_folder`
gives the output folder (a new temporary one unless named).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from wildmotion.api import fit, load_trial
from wildmotion.errors import ModelError
from wildmotion.estimation.nlp import SolveProgress, report_progress
from wildmotion.evaluation import EvaluationReport, evaluate_estimate, grf_errors, mpe
from wildmotion.io.estimate import read_reference_npz, write_estimate
from wildmotion.io.export import export_estimate
from wildmotion.io.skeleton import load_skeleton
from wildmotion.synthetic.folder import (
    read_kinetic_truth,
    write_kinetic_synthetic_trial,
    write_synthetic_trial,
)
from wildmotion.synthetic.gallop import make_synthetic_trial
from wildmotion.synthetic.kinetics import KineticSyntheticTrial, make_kinetic_synthetic_trial
from wildmotion.viz.estimate import write_report


def demo_folder(out: Path | str | None = None) -> Path:
    """The demo's output folder: ``out`` (created if needed), else a new temporary folder.

    The temporary folder (``wildmotion-demo-*`` in the system's temporary directory) is kept
    after the demo, so that its files can be looked at; the working directory is not written.

    Parameters
    ----------
    out : pathlib.Path or str, optional
        The folder to write to.

    Returns
    -------
    pathlib.Path
        The folder, existing.
    """
    if out is None:
        return Path(tempfile.mkdtemp(prefix="wildmotion-demo-"))
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


#: Expected times of the demo's stages on an idle 2-core machine (s, or s per frame): the CPU
#: times measured on one (the solves run mostly on one core, so wall time is about the same);
#: the fits and the simulation scale with their frames (the 1 kHz simulation: 256 frames,
#: about 115 s; at 200 Hz 60 frames, about 25 s).
EXPECTED_S = {
    "generate": 1.0,
    "fte_per_frame": 0.1,
    "evaluate": 1.0,
    "simulation_per_frame": 0.45,
    "kfte_per_frame": 0.45,
    "figures": 5.0,
}


@dataclass(frozen=True)
class DemoProgress:
    """Where the demo is, as a ``progress`` callback receives it.

    Attributes
    ----------
    stage : str
        What the current stage does (e.g. ``"fitting kfte-freeform to 50 frames"``).
    number, total : int
        The stage's number (from 1) and the number of stages of this part of the demo.
    expected_s : float
        Time the stage is expected to take (s) on an idle 2-core machine, from its frame
        count (:data:`EXPECTED_S`).
    solve : SolveProgress, optional
        The latest IPOPT iteration within the stage (None as the stage starts).
    """

    stage: str
    number: int
    total: int
    expected_s: float
    solve: SolveProgress | None = None


class _Stages:
    """The demo's stages: reports each as it starts, and the IPOPT iterations within it."""

    def __init__(
        self,
        plan: list[tuple[str, float]],
        progress: Callable[[DemoProgress], None] | None,
        step: Callable[[str], None] | None,
    ) -> None:
        self.plan, self.progress, self.step, self.done = plan, progress, step, 0

    @contextmanager
    def next(self) -> Iterator[Callable[[SolveProgress], None] | None]:
        """The next stage of the plan, reported as it starts.

        Yields the stage's IPOPT reporter (None without ``progress``): solves within the block
        report to it, and :func:`wildmotion.api.fit` (which sets its own reporter) takes it as
        its ``progress``.
        """
        text, expected = self.plan[self.done]
        self.done += 1
        current = DemoProgress(text, self.done, len(self.plan), expected)
        if self.step is not None:
            self.step(text)
        report = self.progress
        if report is None:
            yield None
            return
        report(current)

        def iteration(solve: SolveProgress) -> None:
            report(DemoProgress(current.stage, current.number, current.total, expected, solve))

        with report_progress(iteration):
            yield iteration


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
    progress: Callable[[DemoProgress], None] | None = None,
) -> DemoResult:
    """Generate a synthetic gallop, write it as a trial folder, fit it and compare to the truth.

    Parameters
    ----------
    out : pathlib.Path
        Output folder: ``trial/`` (the synthetic trial, with ``truth/truth.npz``) and
        ``estimate.nc`` (see :func:`demo_folder` for a default).
    seed : int
        Random seed of the trajectory, rig and detection noise.
    n_frames, n_cameras : int
        Size of the synthetic trial.
    step : callable, optional
        Called with a short description as each stage starts.
    progress : callable, optional
        Called with a :class:`DemoProgress` as each of the 3 stages starts and at every
        IPOPT iteration within it (for a progress display).

    Returns
    -------
    DemoResult
        Paths, the estimate, its evaluation against the truth, and stage timings (s).
    """
    stages = _Stages(
        [
            (
                f"generating a synthetic gallop and a {n_cameras}-camera rig",
                EXPECTED_S["generate"],
            ),
            (
                f"fitting the FTE to {n_frames} frames",
                EXPECTED_S["fte_per_frame"] * n_frames,
            ),
            ("evaluating against the truth", EXPECTED_S["evaluate"]),
        ],
        progress,
        step,
    )
    timings: dict[str, float] = {}
    skeleton = load_skeleton("cheetah")

    t0 = time.perf_counter()
    with stages.next():
        synthetic = make_synthetic_trial(n_frames=n_frames, n_cameras=n_cameras, seed=seed)
        folder = write_synthetic_trial(synthetic, Path(out) / "trial")
    timings["generate_s"] = time.perf_counter() - t0

    with stages.next() as solves:
        t0 = time.perf_counter()
        trial = load_trial(folder, skeleton)
        estimate = fit(trial, "fte", progress=solves)
        timings["fit_s"] = time.perf_counter() - t0
        path = Path(out) / "estimate.nc"
        write_estimate(estimate, path)

    with stages.next():
        truth = read_reference_npz(folder / "truth" / "truth.npz")
        truth.attrs["method"] = "synthetic truth"
        report = evaluate_estimate(estimate, truth, threshold=0.5)
    timings.update(
        build_s=estimate.attrs["build_time_s"],
        solve_s=estimate.attrs["solve_time_s"],
    )
    return DemoResult(folder, path, estimate, report, timings)


def kinetic_errors(estimate: xr.Dataset, trial: KineticSyntheticTrial) -> dict[str, float]:
    """Errors of a K-FTE estimate against the truth of a kinetic synthetic trial.

    Over the frames of ``estimate`` (frame numbers of the trial) where its GRF is finite:

    - ``grf_z_rmse_pct_peak``: RMSE of the vertical GRF over all feet and frames, in % of the
      true peak vertical GRF (the convention of :func:`wildmotion.evaluation.grf_errors`);
      ``grf_rmse_pct_peak`` the same over all three components;
    - ``torque_rmse_pct_<group>`` for each group of the model's joint angles (its file's
      ``[evaluation.joint_groups]``; the cheetah's shoulder_hip, knee, ankle): RMSE over the
      group's joints and frames, in % of the group's largest true ``|torque|``, and
      ``torque_peak_<group>_Nm`` that peak;
    - ``vertical_impulse_ratio``: estimated over true vertical impulse;
    - ``mpe_mm``: mean position error of the markers over all frames
      (:func:`wildmotion.evaluation.mpe`).

    Parameters
    ----------
    estimate : xarray.Dataset
        A K-FTE estimate (:func:`wildmotion.api.fit_trial`).
    trial : KineticSyntheticTrial
        The trial it estimates.

    Returns
    -------
    dict of str to float
        The errors.

    Raises
    ------
    ModelError
        If the trial's model (preset) has no ``[evaluation.joint_groups]``.
    """
    index = np.asarray(estimate["frame"].values) - trial.start_frame
    grf = np.asarray(estimate["grf"].values, dtype=float)
    torque = np.asarray(estimate["torque"].values, dtype=float)
    true_grf, true_torque = trial.grf_true[index], trial.torque_true[index]
    ok = np.isfinite(grf).all(axis=(1, 2)) & np.isfinite(torque).all(axis=1)
    peak = float(true_grf[ok][..., 2].max())

    def rmse(d: np.ndarray) -> float:
        return float(np.sqrt(np.mean(d**2)))

    pooled = grf_errors(grf[ok], true_grf[ok], trial.fps).loc["all"]
    out = {
        "grf_z_rmse_pct_peak": float(pooled["rmse_z_pct_peak"]),
        "grf_rmse_pct_peak": 100 * rmse(grf[ok] - true_grf[ok]) / peak,
        "vertical_impulse_ratio": float(pooled["impulse_z_est_Ns"] / pooled["impulse_z_meas_Ns"]),
    }
    joints = [str(j) for j in estimate["joint"].values]
    groups = load_skeleton(trial.skeleton).joint_groups
    if not groups:
        raise ModelError(
            f"model {trial.skeleton!r} has no joint groups for the torque errors; its model file "
            "needs an [evaluation.joint_groups] table (group = [joint angle names])"
        )
    for group, names in groups.items():
        est = torque[:, [joints.index(n) for n in names]]
        true = true_torque[:, [trial.joint_names.index(n) for n in names]]
        group_peak = float(np.abs(true).max())
        out[f"torque_rmse_pct_{group}"] = 100 * rmse(est[ok] - true[ok]) / group_peak
        out[f"torque_peak_{group}_Nm"] = group_peak
    out["mpe_mm"] = mpe(np.asarray(estimate["position"].values), trial.positions_true[index])
    return out


#: The K-FTE methods the kinetic demo compares.
KINETIC_METHODS = ("kfte-sinusoidal", "kfte-freeform")


@dataclass
class KineticDemoResult:
    """What the kinetic demo produced and measured.

    Attributes
    ----------
    trial_folder : pathlib.Path
        The synthetic trial, with its kinetic truth in ``truth/kinetics.npz``.
    estimate_paths : dict of str to pathlib.Path
        ``estimate.nc`` of each method.
    report_dirs : dict of str to pathlib.Path
        Figures (PNG) of each method's estimate against the truth
        (:func:`wildmotion.viz.estimate.write_report`).
    export_dirs : dict of str to pathlib.Path
        Each method's estimate exported for OpenSim, C3D readers and Anipose
        (:func:`wildmotion.io.export.export_estimate`).
    errors : dict of str to dict
        Errors of each method against the truth (see
        :func:`kinetic_errors`).
    timings : dict of str to float
        ``generate_s`` and ``fit_s_<method>`` wall times (s).
    """

    trial_folder: Path
    estimate_paths: dict[str, Path]
    report_dirs: dict[str, Path]
    export_dirs: dict[str, Path]
    errors: dict[str, dict[str, float]]
    timings: dict[str, float]


def run_kinetic_demo(
    out: Path,
    seed: int = 0,
    sim_fps: float = 1000.0,
    step: Callable[[str], None] | None = None,
    progress: Callable[[DemoProgress], None] | None = None,
) -> KineticDemoResult:
    """Simulate a gallop with true torques and GRF, fit it with both K-FTE methods, compare.

    Parameters
    ----------
    out : pathlib.Path
        Output folder: ``kinetic_trial/`` and ``estimate_<method>.nc`` for each method.
    seed : int
        Random seed of the gallop, rig and detection noise.
    sim_fps : float
        Rate (Hz) of the predictive simulation that makes the truth (a multiple of the
        200 Hz cameras; its time grows with its frames, see :data:`EXPECTED_S`).
    step : callable, optional
        Called with a short description as each stage starts.
    progress : callable, optional
        Called with a :class:`DemoProgress` as each of the 5 stages starts (the simulation,
        then a fit and its figures per method) and at every IPOPT iteration within it.

    Returns
    -------
    KineticDemoResult
        Paths, errors against the truth and timings.
    """
    n_frames, camera_fps, margin = 50, 200.0, 5  # one stride seen at 200 Hz
    n_sim = (n_frames - 1) * round(sim_fps / camera_fps) + 1 + 2 * margin
    plan = [
        (
            f"simulating the true gallop: {n_sim} frames at {sim_fps:g} Hz",
            EXPECTED_S["simulation_per_frame"] * n_sim,
        )
    ]
    for method in KINETIC_METHODS:
        plan += [
            (
                f"fitting {method} to {n_frames} frames",
                EXPECTED_S["kfte_per_frame"] * n_frames,
            ),
            (f"figures and exports of {method}", EXPECTED_S["figures"]),
        ]
    stages = _Stages(plan, progress, step)
    skeleton = load_skeleton("cheetah")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    with stages.next():
        synthetic = make_kinetic_synthetic_trial(
            seed=seed, camera_fps=camera_fps, sim_fps=sim_fps, n_frames=n_frames, margin=margin
        )
        folder = write_kinetic_synthetic_trial(synthetic, Path(out) / "kinetic_trial")
    timings["generate_s"] = time.perf_counter() - t0
    trial = load_trial(folder, skeleton)
    truth = read_kinetic_truth(folder)
    paths: dict[str, Path] = {}
    reports: dict[str, Path] = {}
    exports: dict[str, Path] = {}
    errors: dict[str, dict[str, float]] = {}
    for method in KINETIC_METHODS:
        with stages.next() as solves:
            t0 = time.perf_counter()
            estimate = fit(trial, method, progress=solves)
            timings[f"fit_s_{method}"] = time.perf_counter() - t0
            paths[method] = Path(out) / f"estimate_{method}.nc"
            write_estimate(estimate, paths[method])
            errors[method] = kinetic_errors(estimate, synthetic)
        with stages.next():
            reports[method] = Path(out) / f"report_{method}"
            write_report(estimate, reports[method], formats=("png",), truth=truth)
            exports[method] = Path(out) / f"export_{method}"
            export_estimate(estimate, exports[method], overwrite=True)  # the demo owns its folder
    return KineticDemoResult(folder, paths, reports, exports, errors, timings)

"""Long recordings in overlapping windows, joined without seams.

One sparse NLP over the whole trial costs time and memory in proportion to its frames
(``benchmarks/trial_length.py``), so a long recording can be fitted in one piece. Windows
bound the memory of a fit and build one solver for any length: the trial is cut into windows
of ``window`` frames that overlap by ``overlap`` frames, solved in order, each window holding
its first :data:`HELD_FRAMES` frames fixed at the previous window's solution.

Why there is no seam: the motion prior's third differences and the K-FTE's central
differences span at most four consecutive frames. Window ``i`` contributes its frames from
the start of its held frames up to the held frames of window ``i + 1``, which are its own
values. So every four consecutive frames of the joined trajectory lie inside one window's
solution, and positions, velocities, accelerations (and the jerk the prior penalises) at a
join are those of one optimised window, to rounding: the join adds no step of its own.
What windows change is the solution itself near the ends of each window (a window does not
see the frames after it); the overlap keeps the contributed frames at least ``overlap -
HELD_FRAMES`` frames from the window's end. ``tests/test_windows.py`` checks both: the
discrete velocity and acceleration across every join equal the window's own (1e-9), and the
windowed fit stays within 1 mm (marker positions) of the one-problem fit of the same trial.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from wildmotion.errors import SolverError
from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import (
    HELD_FRAMES,
    FteOptions,
    FteResult,
    fit_fte,
    kinematic_start,
)
from wildmotion.estimation.kfte import KfteOptions, KfteResult, fit_kfte_setup, solve_kfte_frames
from wildmotion.estimation.nlp import SolveStats
from wildmotion.estimation.priors import GrfPrior
from wildmotion.model.cameras import CameraRig
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.skeleton.kinematics import marker_positions


@dataclass(frozen=True)
class WindowPlan:
    """Where the windows of a trial lie and which frames each contributes.

    Attributes
    ----------
    n_frames : int
        Frames of the trial.
    window : int
        Frames of every window (the trial's, if shorter).
    starts : tuple of int
        First frame of each window; the last window ends at the trial's last frame.
    """

    n_frames: int
    window: int
    starts: tuple[int, ...]

    def frames(self, i: int) -> slice:
        """Trial frames of window ``i``."""
        return slice(self.starts[i], self.starts[i] + self.window)

    def contributes(self, i: int) -> slice:
        """Trial frames whose values come from window ``i``.

        From its first held frame (frame 0 for the first window) up to the first held frame
        of the next window plus :data:`HELD_FRAMES`, so that the next window holds values of
        this one.
        """
        start = 0 if i == 0 else self.starts[i] + HELD_FRAMES
        stop = self.n_frames if i + 1 == len(self.starts) else self.starts[i + 1] + HELD_FRAMES
        return slice(start, stop)

    def held(self, i: int) -> slice:
        """Trial frames window ``i`` holds fixed (none for the first)."""
        return slice(self.starts[i], self.starts[i] + (HELD_FRAMES if i else 0))


def plan_windows(n_frames: int, window: int, overlap: int) -> WindowPlan:
    """Windows of ``window`` frames overlapping by at least ``overlap`` frames.

    As few windows as that allows, spread evenly from the trial's first frame to its last (so
    neighbours may overlap by more). A trial of at most ``window`` frames is one window.

    Raises
    ------
    ValueError
        If ``overlap`` is not more than :data:`HELD_FRAMES` or not less than ``window`` by
        at least :data:`HELD_FRAMES` + 1 frames.
    """
    if not HELD_FRAMES < overlap <= window - HELD_FRAMES - 1:
        raise ValueError(
            f"windows: overlap must be more than {HELD_FRAMES} and at most window - "
            f"{HELD_FRAMES + 1} frames, got window {window}, overlap {overlap}"
        )
    if n_frames <= window:
        return WindowPlan(n_frames, n_frames, (0,))
    count = -(-(n_frames - overlap) // (window - overlap))  # windows needed, rounded up
    starts = np.round(np.linspace(0, n_frames - window, count)).astype(int)
    return WindowPlan(n_frames, window, tuple(int(v) for v in starts))


def _joined_stats(stages: list[SolveStats], plan: WindowPlan) -> SolveStats:
    """The windows' solves as one: succeeded if every window did; summed counts and times."""
    failed = [i for i, st in enumerate(stages) if not st.success]
    status = stages[-1].status if not failed else stages[failed[0]].status
    return SolveStats(
        status=f"{status} ({len(plan.starts)} windows of {plan.window} frames)",
        success=not failed,
        iterations=sum(st.iterations for st in stages),
        objective=float(sum(st.objective for st in stages)),
        build_time_s=sum(st.build_time_s for st in stages),
        solve_time_s=sum(st.solve_time_s for st in stages),
    )


def _window_error(error: SolverError, plan: WindowPlan, i: int) -> SolverError:
    frames = plan.frames(i)
    return SolverError(
        f"window {i + 1} of {len(plan.starts)} (frames {frames.start}-{frames.stop - 1}): {error}"
    )


def fit_fte_windowed(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    options: FteOptions | None = None,
    verbose: bool = False,
    points: np.ndarray | None = None,
) -> FteResult:
    """:func:`~wildmotion.estimation.fte.fit_fte` of a long trial in overlapping windows.

    Parameters are those of :func:`~wildmotion.estimation.fte.fit_fte`; the windows are
    ``options.window_frames`` long and overlap by ``options.window_overlap`` frames
    (:func:`plan_windows`). A trial no longer than a window is one problem (:func:`fit_fte`
    itself). The start, the inverse kinematics of the triangulated points, is one problem over
    the whole trial (:func:`~wildmotion.estimation.fte.kinematic_start`; solved per window it
    took 4 s a window of 200 frames, half the windowed fit). Each window starts from it and
    is solved with its first :data:`HELD_FRAMES` frames held at the previous window's
    solution; every window has the same length, so one solver serves them
    all. The result covers the whole trial; its statistics sum the windows' (the objective
    too), its status names the number of windows.

    Raises
    ------
    SolverError
        If a window does not converge (the message names its frames).
    """
    options = options or FteOptions()
    plan = plan_windows(detections.shape[0], options.window_frames, options.window_overlap)
    if len(plan.starts) == 1:
        return fit_fte(
            skeleton, params, rig, detections, likelihood, fps, options, verbose, points=points
        )
    start, points, ik_stats, timings = kinematic_start(
        skeleton, params, rig, detections, likelihood, fps, options, verbose, points=points
    )
    q = np.empty_like(start)
    stages = []
    hold = None
    for i in range(len(plan.starts)):
        frames, own = plan.frames(i), plan.contributes(i)
        try:
            res = fit_fte(
                skeleton,
                params,
                rig,
                detections[frames],
                likelihood[frames],
                fps,
                options,
                verbose,
                initial_q=start[frames],
                hold=hold,
                points=points[frames],
            )
        except SolverError as error:
            raise _window_error(error, plan, i) from error
        local = slice(own.start - frames.start, own.stop - frames.start)
        q[own] = res.q[local]
        if i + 1 < len(plan.starts):
            hold = q[plan.held(i + 1)]
        stages.append(res.stats)
        for key in ("build_s", "solve_s"):
            timings[key] = timings.get(key, 0.0) + res.timings[key]
    timings["build_s"] += ik_stats.build_time_s
    timings["solve_s"] += ik_stats.solve_time_s
    timings["windows"] = float(len(plan.starts))
    return FteResult(
        q=q,
        positions=marker_positions(skeleton, q, params),
        initial_points=points,
        stats=_joined_stats(stages, plan),
        ik_stats=ik_stats,
        timings=timings,
    )


def fit_kfte_windowed(
    skeleton: Skeleton,
    params: SegmentParameters,
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    fps: float,
    q_init: np.ndarray,
    stances: list[Stance],
    ground_height: float,
    options: KfteOptions | None = None,
    verbose: bool = False,
    prior: str | GrfPrior = "sinusoidal",
) -> KfteResult:
    """:func:`~wildmotion.estimation.kfte.fit_kfte` of a long trial in overlapping windows.

    Parameters are those of :func:`~wildmotion.estimation.kfte.fit_kfte`; the windows are
    those of ``options.fte`` (:func:`fit_fte_windowed`). What depends on the whole trial is set up
    once for the whole trial, as by :func:`~wildmotion.estimation.kfte.fit_kfte`: the
    contact windows and limb roles, the running speed and heading, the GRF prior's bounds
    (so a stance that a window cuts keeps its whole profile). Each window then holds its
    first :data:`HELD_FRAMES` frames of coordinates, and the GRF of its held interior frames,
    at the previous window's solution. Torques, slack and the prior's diagnosis are computed
    on the joined trajectory.

    Raises
    ------
    SolverError
        If a window does not converge (the message names its frames).
    """
    options = options or KfteOptions()
    fte = options.fte
    plan = plan_windows(q_init.shape[0], fte.window_frames, fte.window_overlap)
    setup = fit_kfte_setup(skeleton, params, q_init, stances, fps, options, prior, ground_height)
    if len(plan.starts) == 1:
        solution = solve_kfte_frames(
            setup, rig, detections, likelihood, q_init, slice(0, q_init.shape[0]), verbose
        )
        return setup.result(
            solution.q, solution.grf, solution.stats, solution.timings, solution.optimum
        )
    n_frames = q_init.shape[0]
    q = np.empty_like(q_init, dtype=float)
    grf = np.zeros((n_frames, len(skeleton.feet), 3))  # body weights, track frame
    stages, timings = [], {}
    t0 = time.perf_counter()
    for i in range(len(plan.starts)):
        frames, own = plan.frames(i), plan.contributes(i)
        held = plan.held(i)
        start = q_init[frames].copy()
        start[: held.stop - held.start] = q[held]
        try:
            solution = solve_kfte_frames(
                setup,
                rig,
                detections[frames],
                likelihood[frames],
                start,
                frames,
                verbose,
                hold_q=q[held],
                hold_grf=grf[held],
            )
        except SolverError as error:
            raise _window_error(error, plan, i) from error
        local = slice(own.start - frames.start, own.stop - frames.start)
        q[own], grf[own] = solution.q[local], solution.grf[local]
        stages.append(solution.stats)
        for key, value in solution.timings.items():
            timings[key] = timings.get(key, 0.0) + value
    timings["windows"] = float(len(plan.starts))
    timings["windows_s"] = time.perf_counter() - t0
    return setup.result(q, grf, _joined_stats(stages, plan), timings)

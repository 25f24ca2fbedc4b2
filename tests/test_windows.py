"""Long recordings in overlapping windows: the plan, the joins, and the one-problem answer."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import FteOptions, fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.windows import (
    HELD_FRAMES,
    fit_fte_windowed,
    fit_kfte_windowed,
    plan_windows,
)
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.model.cameras import CameraRig
from wildmotion.skeleton.kinematics import marker_positions

sys.path.insert(0, str(Path(__file__).parent))
from test_kfte_tiny import TINY, _camera  # noqa: E402

#: Largest difference (rad, m) between a joined trajectory's discrete velocity or acceleration
#: at a join and that of the window it was taken from: none but rounding.
JOIN_TOL = 1e-9


@pytest.mark.parametrize("n_frames", [50, 201, 400, 1000, 1001])
def test_windows_cover_the_trial_and_hand_over_their_own_frames(n_frames):
    plan = plan_windows(n_frames, 200, 50)
    assert plan.starts[0] == 0 and plan.starts[-1] + plan.window == n_frames
    owned = np.concatenate(
        [np.arange(n_frames)[plan.contributes(i)] for i in range(len(plan.starts))]
    )
    np.testing.assert_array_equal(owned, np.arange(n_frames))  # each frame from one window
    for i in range(1, len(plan.starts)):
        held = plan.held(i)
        assert held.stop - held.start == HELD_FRAMES
        before = plan.contributes(i - 1)
        assert before.start <= held.start and held.stop <= before.stop  # the previous one's
        # every frame a window hands over is at least overlap - HELD_FRAMES from its end
        assert plan.frames(i - 1).stop - before.stop >= 50 - HELD_FRAMES
        assert plan.contributes(i).start == held.stop
    if n_frames <= 200:
        assert plan.starts == (0,) and plan.window == n_frames


def test_windows_refuse_an_overlap_that_cannot_join():
    with pytest.raises(ValueError, match="overlap must be more than 3"):
        plan_windows(500, 200, 3)
    with pytest.raises(ValueError, match="at most window - 4"):
        plan_windows(500, 200, 197)
    with pytest.raises(ValueError, match="FteOptions.window_overlap: expected more than 3"):
        FteOptions(window_frames=200, window_overlap=197)


def _bouncing_trial(n_frames: int):
    """The tiny model standing on both feet and bouncing 1 cm at 2 Hz, seen by three cameras."""
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    t = np.arange(n_frames) / 100.0
    q = np.zeros((n_frames, model.n_dof))
    q[:, 2] = 0.4 + 0.01 * np.sin(2 * np.pi * 2 * t)
    rig = CameraRig(
        [
            _camera("a", np.array([3.0, -3, 1])),
            _camera("b", np.array([-3.0, -3, 1.5])),
            _camera("c", np.array([0.0, 4, 1])),
        ]
    )
    det = rig.project(marker_positions(model, q, params)).transpose(1, 0, 2, 3)
    det = det + np.random.default_rng(0).normal(0.0, 0.5, det.shape)
    stances = [Stance("L", 0, n_frames - 1), Stance("R", 0, n_frames - 1)]
    return model, params, rig, det, np.ones(det.shape[:3]), stances


def _check_joins(joined: np.ndarray, window_solutions: dict[int, np.ndarray], plan) -> None:
    """Across every join, velocities and accelerations are those of one window's solution."""
    for i, own in window_solutions.items():
        frames = plan.frames(i)
        # the window's solution agrees with the joined one from its held frames to its hand-over
        span = slice(plan.held(i).start, plan.contributes(i).stop)
        local = slice(span.start - frames.start, span.stop - frames.start)
        np.testing.assert_allclose(own[local], joined[span], rtol=0, atol=JOIN_TOL)
        for order in (1, 2):
            np.testing.assert_allclose(
                np.diff(own[local], order, axis=0),
                np.diff(joined[span], order, axis=0),
                rtol=0,
                atol=JOIN_TOL,
            )


def _recording(monkeypatch, name: str) -> list:
    """Record what ``windows.<name>`` returns for each window of a windowed fit."""
    from wildmotion.estimation import windows

    calls: list = []
    original = getattr(windows, name)

    def record(*args, **kwargs):
        out = original(*args, **kwargs)
        calls.append(out)
        return out

    monkeypatch.setattr(windows, name, record)
    return calls


def test_windowed_fits_join_without_seams_and_match_one_problem(monkeypatch):
    model, params, rig, det, lik, stances = _bouncing_trial(60)
    plan = plan_windows(60, 30, 12)
    assert len(plan.starts) == 3
    kin = fit_fte(model, params, rig, det, lik, 100.0)
    fte_windows = _recording(monkeypatch, "fit_fte")
    small = FteOptions(window_frames=30, window_overlap=12)
    windowed_fte = fit_fte_windowed(model, params, rig, det, lik, 100.0, small)
    assert windowed_fte.stats.success and "3 windows of 30 frames" in windowed_fte.stats.status
    _check_joins(windowed_fte.q, {i: r.q for i, r in enumerate(fte_windows)}, plan)
    np.testing.assert_allclose(windowed_fte.positions, kin.positions, atol=1e-3)

    args = (model, params, rig, det, lik, 100.0, kin.q, stances, 0.0)
    one = fit_kfte(*args, KfteOptions(), prior="freeform")
    kfte_windows = _recording(monkeypatch, "solve_kfte_frames")
    joined = fit_kfte_windowed(*args, KfteOptions(fte=small), prior="freeform")
    assert joined.stats.success and "3 windows" in joined.stats.status
    _check_joins(joined.q, {i: s.q for i, s in enumerate(kfte_windows)}, plan)
    inner = [s.grf[1:-1] for s in kfte_windows]
    for i in range(1, 3):  # the held GRF are the previous window's
        held = plan.held(i)
        previous = plan.frames(i - 1)
        np.testing.assert_array_equal(
            inner[i][: HELD_FRAMES - 1],
            inner[i - 1][held.start + 1 - previous.start - 1 : held.stop - previous.start - 1],
        )
    # the same trial in one problem: positions within 1 mm, the force carrying the body within
    # 1 % of its weight (how two feet on the ground share it is barely determined: 5 %)
    np.testing.assert_allclose(joined.positions, one.positions, atol=1e-3)
    total = joined.grf[1:-1].sum(axis=1)
    np.testing.assert_allclose(total, one.grf[1:-1].sum(axis=1), atol=0.01 * one.body_weight)
    np.testing.assert_allclose(joined.grf[1:-1], one.grf[1:-1], atol=0.05 * one.body_weight)
    assert np.isnan(joined.torque[[0, -1]]).all() and np.isfinite(joined.torque[1:-1]).all()


@pytest.mark.slow
def test_a_300_frame_gallop_in_windows_is_the_one_problem_fit(monkeypatch):
    """Three strides (300 frames, 4 cameras): 2 windows of 200 frames overlapping by 100."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from trial_length import FPS, synthetic_trial

    trial = synthetic_trial(300, 4)
    args = (trial["skeleton"], trial["params"], trial["rig"], trial["detections"])
    args = (*args, trial["likelihood"], FPS)
    plan = plan_windows(300, 200, 100)
    assert len(plan.starts) == 2
    one = fit_fte(*args)
    fte_windows = _recording(monkeypatch, "fit_fte")
    windows = FteOptions(window_frames=200, window_overlap=100)
    joined = fit_fte_windowed(*args, windows)
    _check_joins(joined.q, {i: r.q for i, r in enumerate(fte_windows)}, plan)
    assert np.linalg.norm(joined.positions - one.positions, axis=-1).max() < 0.5e-3

    kinetic = (*args, one.q, trial["stances"], 0.0)
    kfte_one = fit_kfte(*kinetic, KfteOptions(), prior="freeform")
    kfte_windows = _recording(monkeypatch, "solve_kfte_frames")
    kfte_joined = fit_kfte_windowed(*kinetic, KfteOptions(fte=windows), prior="freeform")
    _check_joins(kfte_joined.q, {i: s.q for i, s in enumerate(kfte_windows)}, plan)
    gap = np.linalg.norm(kfte_joined.positions - kfte_one.positions, axis=-1)
    assert gap.max() < 1e-3
    force_gap = np.linalg.norm(kfte_joined.grf[1:-1] - kfte_one.grf[1:-1], axis=-1)
    weight = kfte_one.body_weight
    assert np.sqrt(np.mean(force_gap**2)) < 0.01 * weight and force_gap.max() < 0.05 * weight

"""K-FTE on a tiny two-legged model standing still: the contact forces must carry its weight."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from wildmotion.estimation.contact import ContactSchedule, Stance
from wildmotion.estimation.fte import fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.priors import SinusoidalPrior, sinusoidal_profile
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.skeleton.kinematics import marker_positions

TINY = {
    "model": {"name": "tiny", "default_subject": "s"},
    "links": [
        {
            "name": "body",
            "alignment": "-x",
            "joint": {
                "type": "free",
                "limits": [["-inf", "inf"], ["-1", "1"], ["-1", "1"]],
                "motion_sd": [1, 1, 1, 1, 1, 1],
            },
        },
        {
            "name": "left",
            "parent": "body",
            "alignment": "-z",
            "attach": {"anchor": "com", "offset": [0, "-radius", 0]},
            "joint": {
                "name": "l_hip",
                "type": "revolute",
                "axes": ["y"],
                "limits": [["-1", "1"]],
                "motion_sd": [10],
            },
        },
        {
            "name": "right",
            "parent": "body",
            "alignment": "-z",
            "attach": {"anchor": "com", "offset": [0, "radius", 0]},
            "joint": {
                "name": "r_hip",
                "type": "revolute",
                "axes": ["y"],
                "limits": [["-1", "1"]],
                "motion_sd": [10],
            },
        },
    ],
    "markers": [
        {"name": "front", "link": "body", "anchor": "bottom", "sigma_px": 2},
        {"name": "back", "link": "body", "anchor": "top", "sigma_px": 2},
        {
            "name": "l_side",
            "link": "body",
            "anchor": "com",
            "offset": [0, -0.1, 0.05],
            "sigma_px": 2,
        },
        {
            "name": "r_side",
            "link": "body",
            "anchor": "com",
            "offset": [0, 0.1, 0.05],
            "sigma_px": 2,
        },
        {"name": "l_knee", "link": "left", "anchor": "com", "sigma_px": 2},
        {"name": "r_knee", "link": "right", "anchor": "com", "sigma_px": 2},
        {"name": "l_foot", "link": "left", "anchor": "bottom", "sigma_px": 2},
        {"name": "r_foot", "link": "right", "anchor": "bottom", "sigma_px": 2},
    ],
    "feet": [{"name": "L", "link": "left"}, {"name": "R", "link": "right"}],
    "subjects": {
        "s": {"body": [0.5, 10.0, 0.1], "left": [0.4, 1.0, 0.02], "right": [0.4, 1.0, 0.02]}
    },
}


def _camera(name: str, centre: np.ndarray) -> Camera:
    forward = (np.array([0.0, 0.0, 0.3]) - centre) / np.linalg.norm(np.array([0, 0, 0.3]) - centre)
    right = np.cross(forward, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    rot = np.stack([right, np.cross(forward, right), forward])
    return Camera(
        name,
        "pinhole",
        [[1000, 0, 640], [0, 1000, 360], [0, 0, 1]],
        [0] * 5,
        rot,
        -rot @ centre,
        (1280, 720),
    )


def standing_still(model, params, n: int):
    """The tiny model standing still, seen by three cameras: (q, rig, truth, detections, lik)."""
    q = np.zeros((n, model.n_dof))
    q[:, 2] = 0.4  # body centre 0.4 m up: feet exactly on the ground
    rig = CameraRig(
        [
            _camera("a", np.array([3.0, -3, 1])),
            _camera("b", np.array([-3.0, -3, 1.5])),
            _camera("c", np.array([0.0, 4, 1])),
        ]
    )
    truth = marker_positions(model, q, params)
    det = rig.project(truth).transpose(1, 0, 2, 3)
    return q, rig, truth, det, np.ones(det.shape[:3])


@pytest.mark.parametrize("prior", ["freeform"])
def test_standing_still_weight_is_carried_by_the_feet(prior):
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    n = 12
    q, rig, truth, det, lik = standing_still(model, params, n)
    kin = fit_fte(model, params, rig, det, lik, 100.0)
    np.testing.assert_allclose(kin.positions, truth, atol=1e-3)
    stances = [Stance("L", 0, n - 1), Stance("R", 0, n - 1)]
    res = fit_kfte(
        model, params, rig, det, lik, 100.0, kin.q, stances, 0.0, KfteOptions(), prior=prior
    )
    weight = params.total_mass * model.gravity
    grf = res.grf[1:-1]
    np.testing.assert_allclose(grf[..., 2].sum(axis=1), weight, rtol=0.02)  # Fz carries weight
    np.testing.assert_allclose(grf[..., 2], weight / 2, rtol=0.05)  # shared by symmetry
    assert np.abs(grf[..., :2]).max() < 0.02 * weight  # no horizontal force needed
    assert np.abs(res.torque[1:-1]).max() < 0.5  # legs vertical: hips need (almost) no torque
    assert np.abs(res.slack[1:-1]).max() < 0.01 * weight
    np.testing.assert_allclose(res.positions, truth, atol=2e-3)


def test_flight_frames_carry_no_force():
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    n = 10
    q = np.zeros((n, model.n_dof))
    t = np.arange(n) / 100.0
    q[:, 2] = 0.45 + 0.5 * (-9.81) * (t - t.mean()) ** 2  # ballistic: free fall is consistent
    rig = CameraRig([_camera("a", np.array([3.0, -3, 1])), _camera("b", np.array([-3.0, -3, 1.5]))])
    truth = marker_positions(model, q, params)
    det = rig.project(truth).transpose(1, 0, 2, 3)
    lik = np.ones(det.shape[:3])
    kin = fit_fte(model, params, rig, det, lik, 100.0)
    # a contact window only on one frame of one foot: forces elsewhere must be exactly zero
    res = fit_kfte(
        model,
        params,
        rig,
        det,
        lik,
        100.0,
        kin.q,
        [Stance("L", 4, 5)],
        -0.5,
        KfteOptions(foot_band=1.0),
        prior="freeform",
    )
    grf = res.grf[1:-1]
    flight = ~res.contact[1:-1]
    assert np.all(grf[flight] == 0.0)
    assert np.all(grf[..., 2] >= -1e-8)


#: A [kinetics] section for the tiny model (the cheetah's fore lines, for any limb role).
KINETICS = {
    "stance_time_s": [[9.0, 0.09], [14.0, 0.06]],
    "peak_vertical_grf_bw": {"leading_fore": [[9.0, 2.0], [15.0, 1.8]]},
}


def _running(model):
    """A run at 10 m/s seen by two cameras: (params, rig, detections, likelihood, q)."""
    params = model.parameters("s")
    n = 8
    q = np.zeros((n, model.n_dof))
    q[:, 0] = np.linspace(0.0, 0.7, n)  # running at 10 m/s
    q[:, 2] = 0.4
    rig = CameraRig([_camera("a", np.array([3.0, -3, 1])), _camera("b", np.array([-3.0, -3, 1]))])
    det = rig.project(marker_positions(model, q, params)).transpose(1, 0, 2, 3)
    return params, rig, det, np.ones(det.shape[:3]), q


def test_sinusoidal_prior_needs_the_limb_of_every_foot():
    model = skeleton_from_dict({**TINY, "kinetics": KINETICS}, "tiny")  # its feet have no limb
    params, rig, det, lik, q = _running(model)
    stances = [Stance("L", 1, 4, "leading")]
    with pytest.raises(ValueError, match=r"feet \['L'\] of the model 'tiny' have no limb"):
        fit_kfte(model, params, rig, det, lik, 100.0, q, stances, 0.0)


def test_sinusoidal_prior_without_regressions_needs_every_peak():
    model = skeleton_from_dict(TINY, "tiny")  # no [kinetics] section
    params, rig, det, lik, q = _running(model)
    stances = [Stance("L", 1, 4), Stance("R", 3, 6)]
    with pytest.raises(ValueError, match=r"no peak-force regressions.*feet \['L', 'R'\]"):
        fit_kfte(model, params, rig, det, lik, 100.0, q, stances, 0.0)
    # given peaks need neither the regressions nor the limbs
    schedule = ContactSchedule(model, stances, q.shape[0], 100.0, 10.0)
    profile = SinusoidalPrior(peaks_bw={"L": 0.6, "R": 0.6}).profile(schedule)
    np.testing.assert_array_equal(profile[:, 0, 2], sinusoidal_profile(1, 4, 8, 0.6, -1.0)[0])


def test_a_cut_stance_without_stance_time_is_profiled_whole(caplog: pytest.LogCaptureFixture):
    model = skeleton_from_dict(TINY, "tiny")
    schedule = ContactSchedule(model, [Stance("L", 5, 7)], 8, 100.0, 10.0)
    with caplog.at_level(logging.WARNING, logger="wildmotion"):
        profile = SinusoidalPrior(peaks_bw={"L": 0.6}).profile(schedule)
    assert "contact of L (frames 5-7) is cut by the trial" in caplog.text
    np.testing.assert_array_equal(profile[:, 0, 2], sinusoidal_profile(5, 7, 8, 0.6, -1.0)[0])


@pytest.mark.parametrize("name", ["tiny", "cheetah"])
def test_assembled_dynamics_hessian_is_the_exact_one(name):
    """J^T W J plus the curvature of the equations of motion = CasADi's symbolic Hessian."""
    from wildmotion.estimation.hessian import triu_hessian_function
    from wildmotion.estimation.kfte import (
        _dynamics_cost_function,
        _dynamics_hessian,
        _frame_dynamics,
    )
    from wildmotion.io.skeleton import load_skeleton

    model = skeleton_from_dict(TINY, "tiny") if name == "tiny" else load_skeleton(name)
    params = model.parameters(model.default_subject)
    symbolic, s_rows, s_cols = triu_hessian_function(
        _dynamics_cost_function(_frame_dynamics(model)), 4
    )
    fn, rows, cols = _dynamics_hessian(model)
    rng = np.random.default_rng(2)
    q = rng.normal(0.0, 0.3, model.n_dof)
    inputs = (
        q,
        q + rng.normal(0.0, 0.01, q.size),
        q + rng.normal(0.0, 0.02, q.size),
        rng.uniform(-0.5, 1.5, (3, len(model.feet))),
        params.length,
        params.mass,
        params.radius,
        200.0,
        [0.6, 0.8],
        [1.0, 1e4],
    )
    n = 3 * model.n_dof + 3 * len(model.feet)

    def dense(values, r, c):
        upper = np.zeros((n, n))
        upper[r, c] = np.asarray(values).ravel()
        return upper

    expected = dense(symbolic(*inputs), s_rows, s_cols)
    got = dense(fn(*inputs), rows, cols)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-13 * np.abs(expected).max())
    assert np.all(rows <= cols)


def test_unknown_prior_names_the_known_ones():
    model = skeleton_from_dict(TINY, "tiny")
    params, rig, det, lik, q = _running(model)
    stances = [Stance("L", 1, 4)]
    with pytest.raises(ValueError, match="unknown GRF prior 'bogus'; known priors: sinusoidal"):
        fit_kfte(model, params, rig, det, lik, 100.0, q, stances, 0.0, prior="bogus")

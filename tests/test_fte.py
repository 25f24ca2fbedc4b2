"""Triangulation, initialisation and the kinematic FTE, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wildmotion.errors import SolverError
from wildmotion.estimation import fte
from wildmotion.estimation.fte import FteOptions, fit_fte
from wildmotion.estimation.hessian import triu_hessian_function
from wildmotion.estimation.initialise import initial_coordinates, triangulate
from wildmotion.evaluation import mpe
from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.cameras import CameraRig
from wildmotion.skeleton.kinematics import marker_positions
from wildmotion.synthetic.gallop import make_synthetic_trial, virtual_rig


@pytest.fixture(scope="module")
def cheetah():
    return load_skeleton("cheetah")


@pytest.fixture(scope="module")
def synthetic():
    return make_synthetic_trial(n_frames=40, seed=3)


def test_triangulation_rejects_outliers_and_keeps_exact_points():
    rig: CameraRig = virtual_rig(np.zeros(3), n_cameras=4, seed=1)
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 0.5, size=(5, 3, 3)) + [0, 0, 0.5]
    det = rig.project(points).transpose(1, 0, 2, 3).copy()  # (N, C, M, 2)
    lik = np.ones(det.shape[:3])
    det[2, 1, 0] += [150.0, -80.0]  # a gross outlier that still has likelihood 1
    lik[4, :, 2] = 0.0  # unusable everywhere
    lik[3, 1:, 1] = 0.0  # only one usable camera
    out = triangulate(rig, det, lik)
    ok = np.isfinite(out[..., 0])
    assert not ok[4, 2] and not ok[3, 1]
    assert ok.sum() == 13
    np.testing.assert_allclose(out[ok], points[ok], atol=1e-6)


def test_triangulation_drops_points_whose_rays_are_nearly_parallel():
    import copy

    rig: CameraRig = virtual_rig(np.zeros(3), n_cameras=4, seed=1)
    near = copy.deepcopy(rig.cameras[0])
    near.name = "near"
    near.translation = near.translation + np.array([0.05, 0.0, 0.0])  # a 5 cm baseline
    pair = CameraRig([rig.cameras[0], near])
    points = np.array([[[0.1, -0.2, 0.5], [0.0, 0.3, 0.4]]])
    det = pair.project(points).transpose(1, 0, 2, 3).copy()
    lik = np.ones(det.shape[:3])
    distance = np.linalg.norm(points[0, 0] - rig.cameras[0].center)
    assert np.degrees(0.05 / distance) < 5.0  # the rays meet at well under 5 degrees
    assert np.isnan(triangulate(pair, det, lik)).all()
    kept = triangulate(pair, det, lik, min_angle_deg=0.0)
    np.testing.assert_allclose(kept, points, atol=1e-6)


@pytest.mark.parametrize("direction", [1, -1])
def test_initial_heading_follows_the_data(cheetah, direction):
    trial = make_synthetic_trial(n_frames=20, seed=0, direction=direction)
    params = cheetah.parameters(trial.subject)
    q0 = initial_coordinates(cheetah, trial.positions_true, params)
    yaw_true = trial.q_true[:, cheetah.dof_names.index("base_yaw")]
    yaw0 = q0[:, cheetah.dof_names.index("base_yaw")]
    assert np.abs(np.angle(np.exp(1j * (yaw0 - yaw_true)))).max() < 0.2
    assert np.linalg.norm(q0[:, :2] - trial.q_true[:, :2], axis=1).max() < 0.15


def test_fte_recovers_synthetic_truth_and_reuses_its_solver(cheetah, synthetic):
    params = cheetah.parameters(synthetic.subject)
    args = (cheetah, params, synthetic.rig, synthetic.detections, synthetic.likelihood)
    first = fit_fte(*args, synthetic.fps)
    assert first.stats.success
    assert mpe(first.positions, synthetic.positions_true) < 12.0
    second = fit_fte(*args, synthetic.fps, FteOptions(likelihood_threshold=0.6))
    assert second.stats.build_time_s == 0.0  # same structure: solver reused
    assert second.ik_stats.build_time_s == 0.0


def test_fit_from_given_coordinates_skips_the_inverse_kinematics(cheetah, synthetic):
    params = cheetah.parameters(synthetic.subject)
    args = (cheetah, params, synthetic.rig, synthetic.detections, synthetic.likelihood)
    default = fit_fte(*args, synthetic.fps)
    again = fit_fte(*args, synthetic.fps, initial_q=default.q)
    assert again.ik_stats.iterations == 0 and again.ik_stats.status.startswith("skipped")
    total = default.stats.iterations + default.ik_stats.iterations  # from the triangulation
    assert again.stats.iterations < total
    assert mpe(again.positions, default.positions) < 0.1
    # from the truth it reaches the same optimum: the start does not decide the answer here
    from_truth = fit_fte(*args, synthetic.fps, initial_q=synthetic.q_true)
    assert mpe(from_truth.positions, default.positions) < 0.1
    with pytest.raises(ValueError, match=r"initial_q must be \(40, 28\)"):
        fit_fte(*args, synthetic.fps, initial_q=default.q[:-1])


def test_non_convergence_raises(cheetah, synthetic):
    params = cheetah.parameters(synthetic.subject)
    with pytest.raises(SolverError, match=r"did not converge.*max_iter=2"):
        fit_fte(
            cheetah,
            params,
            synthetic.rig,
            synthetic.detections,
            synthetic.likelihood,
            synthetic.fps,
            FteOptions(max_iter=2, gauss_newton_iterations=0),
        )


def _frame_inputs(cheetah, synthetic, k):
    params = cheetah.parameters(synthetic.subject)
    weights = fte.reprojection_weights(
        cheetah, synthetic.rig, synthetic.likelihood, synthetic.detections, FteOptions()
    )[k]
    y = np.where(weights[..., None] > 0, synthetic.detections[k], 0.0)
    cams = synthetic.rig.params().T  # (N_CAMERA_PARAMS, n_cameras)
    return synthetic.q_true[k], cams, y.reshape(-1, 2).T, weights.reshape(1, -1), params


def _dense(values, rows, cols, n):
    upper = np.zeros((n, n))
    upper[rows, cols] = np.asarray(values).ravel()
    return upper + np.triu(upper, 1).T


def test_gauss_newton_hessian_is_exact_at_zero_residual(cheetah, synthetic):
    """Where every detection is the projection itself, the dropped terms vanish."""
    q, cams, _, w, params = _frame_inputs(cheetah, synthetic, 5)
    y = synthetic.rig.project(marker_positions(cheetah, q[None], params))[:, 0]
    y = y.reshape(-1, 2).T
    models = synthetic.rig.models
    thresholds = FteOptions().loss_thresholds
    gn, rows, cols = fte.reprojection_gauss_newton_hessian(cheetah, models, thresholds)
    exact_fn, e_rows, e_cols = triu_hessian_function(
        fte.reprojection_cost_function(cheetah, models, thresholds), 1
    )
    inputs = (q, cams, np.nan_to_num(y), w, params.length, params.radius)
    n = cheetah.n_dof
    approx = _dense(gn(*inputs), rows, cols, n)
    exact = _dense(exact_fn(*inputs), e_rows, e_cols, n)
    np.testing.assert_allclose(approx, exact, rtol=1e-8, atol=1e-8 * np.abs(exact).max())


def test_gauss_newton_hessian_is_positive_semidefinite_with_outliers(cheetah, synthetic):
    q, cams, y, w, params = _frame_inputs(cheetah, synthetic, 7)
    y = y + np.random.default_rng(0).normal(0.0, 40.0, y.shape)  # many in the tapering zone
    models = synthetic.rig.models
    thresholds = FteOptions().loss_thresholds
    gn, rows, cols = fte.reprojection_gauss_newton_hessian(cheetah, models, thresholds)
    exact_fn, e_rows, e_cols = triu_hessian_function(
        fte.reprojection_cost_function(cheetah, models, thresholds), 1
    )
    inputs = (q, cams, y, w, params.length, params.radius)
    n = cheetah.n_dof
    approx = np.linalg.eigvalsh(_dense(gn(*inputs), rows, cols, n))
    exact = np.linalg.eigvalsh(_dense(exact_fn(*inputs), e_rows, e_cols, n))
    assert approx.min() >= -1e-9 * approx.max()
    assert exact.min() < -1e-3 * exact.max()  # the exact one is indefinite there


@pytest.mark.parametrize("models", [None, ("fisheye", "pinhole", "pinhole", "fisheye")])
def test_assembled_reprojection_hessian_is_the_exact_one(cheetah, synthetic, models):
    """Through the markers (projection and kinematics curvature) = CasADi's symbolic Hessian."""
    q, cams, y, w, params = _frame_inputs(cheetah, synthetic, 7)
    y = y + np.random.default_rng(1).normal(0.0, 25.0, y.shape)  # every zone of the loss
    models = models or synthetic.rig.models
    thresholds = FteOptions().loss_thresholds
    fn, rows, cols = fte.reprojection_hessian(cheetah, models, thresholds)
    exact_fn, e_rows, e_cols = triu_hessian_function(
        fte.reprojection_cost_function(cheetah, models, thresholds), 1
    )
    cams = cams.copy()
    cams[4:8] *= 0.5  # distortion coefficients of either lens model
    inputs = (q, cams, y, w, params.length, params.radius)
    n = cheetah.n_dof
    exact = _dense(exact_fn(*inputs), e_rows, e_cols, n)
    np.testing.assert_allclose(
        _dense(fn(*inputs), rows, cols, n), exact, rtol=1e-9, atol=1e-11 * np.abs(exact).max()
    )
    assert np.all(rows <= cols)


def test_prior_hessian_is_the_symbolic_one():
    import casadi as ca

    n_dof, n_frames = 3, 9
    q = ca.SX.sym("Q", n_dof, n_frames)
    weights = [ca.SX.sym(name, n_dof) for name in ("motion_w", "pose_w")]
    rate = ca.SX.sym("fps")
    prior = ca.Function("prior", [q, *weights, rate], [fte.prior_cost(q, *weights, rate)])
    symbolic, s_rows, s_cols = triu_hessian_function(prior, 1)
    fn, rows, cols = fte.prior_hessian(n_dof, n_frames)
    rng = np.random.default_rng(0)
    inputs = (rng.normal(size=(n_dof, n_frames)), [1.0, 0.0, 2.5], [0.5, 0.0, 0.1], 120.0)
    n = n_dof * n_frames
    expected = _dense(symbolic(*inputs), s_rows, s_cols, n)
    np.testing.assert_allclose(_dense(fn(*inputs), rows, cols, n), expected, rtol=1e-12)
    with pytest.raises(ValueError, match="at least 4 frames"):
        fte.prior_hessian(n_dof, 3)


def test_gauss_newton_start_reaches_the_exact_optimum(cheetah, synthetic):
    params = cheetah.parameters(synthetic.subject)
    args = (cheetah, params, synthetic.rig, synthetic.detections, synthetic.likelihood)
    exact = fit_fte(*args, synthetic.fps, FteOptions(gauss_newton_iterations=0))
    started = fit_fte(*args, synthetic.fps, FteOptions(gauss_newton_iterations=20))
    assert started.stats.objective == pytest.approx(exact.stats.objective, rel=1e-7)
    assert mpe(started.positions, exact.positions) < 0.1


def test_reprojection_weights(cheetah, synthetic):
    weights = fte.reprojection_weights(
        cheetah,
        synthetic.rig,
        synthetic.likelihood,
        synthetic.detections,
        FteOptions(camera_weights={"cam2": 0.5}),
    )
    used = synthetic.likelihood > 0.5
    assert np.all(weights[~used] == 0)
    sigma = cheetah.marker_sigma
    np.testing.assert_allclose(
        weights[:, 0][used[:, 0]], np.broadcast_to(1 / sigma, used[:, 0].shape)[used[:, 0]]
    )
    np.testing.assert_allclose(
        weights[:, 1][used[:, 1]], np.broadcast_to(0.5 / sigma, used[:, 1].shape)[used[:, 1]]
    )


@pytest.mark.slow
def test_fte_on_a_shared_trial_matches_the_reference(cheetah, shared_data: Path):
    from wildmotion.api import fit, load_trial

    folder = shared_data / "kinetic" / "2009_09_07_arabia_trial06"
    trial = load_trial(folder, cheetah)
    ds = fit(trial)
    ref = np.load(folder / "reference" / "fte.npz")
    assert ds.attrs["success"]
    assert mpe(ds["position"].to_numpy(), ref["positions"]) <= 30.0
    used = ds["likelihood"].to_numpy() > 0.5
    median = np.median(np.linalg.norm(ds["reprojection_residual"].to_numpy(), axis=-1)[used])
    assert median <= np.median(np.linalg.norm(ref["residual_px"], axis=-1)[used])
    # the heading was not assumed: this trial runs along -x
    assert np.diff(ds["position"].sel(keypoint="spine", space="x").to_numpy()).mean() < 0
    meta = json.loads((folder / "metadata.json").read_text())
    assert ds.sizes["frame"] == meta["n_frames"]
    positions = marker_positions(cheetah, ds["q"].to_numpy(), cheetah.parameters("arabia"))
    np.testing.assert_allclose(positions, ds["position"].to_numpy(), atol=1e-12)


#: Segment dimensions (length m, mass kg, radius m) that ``model init --template cheetah``
#: measured on shiraz 0908 (its own triangulation, 9.0 px): lengths 10-50 % off the preset's.
MEASURED_SHIRAZ_0908 = {
    "base": [0.4023, 21.5863, 0.1028],
    "bodyF": [0.3233, 10.7931, 0.0997],
    "neck": [0.3270, 0.3084, 0.1062],
    "tail0": [0.3325, 0.3084, 0.0303],
    "tail1": [0.3336, 0.1542, 0.0236],
    "UF*": [0.3586, 0.1582, 0.0179],
    "LF*": [0.2389, 0.0629, 0.0043],
    "HF*": [0.1149, 0.0154, 0.0066],
    "UB*": [0.3290, 0.1943, 0.0123],
    "LB*": [0.2197, 0.0925, 0.0088],
    "HB*": [0.1793, 0.0555, 0.0081],
}


def test_inverse_kinematics_start_of_a_measured_model_keeps_its_heading(shared_data: Path):
    """The start of shiraz 0908 with lengths measured on it (before: a spin of 38 rad).

    Its first guess leaves 286 triangulated markers beyond the robust loss's reach; the plain
    inverse kinematics then turned the body about the vertical frame after frame (the third
    differences do not penalise a parabolic yaw) and ended 421 mm (median) from the points,
    beyond the loss's linear part (0.3 m). The retry from a widened loss ends 72 mm from them,
    heading steady.
    """
    import tomllib

    from wildmotion.api import load_trial
    from wildmotion.io.skeleton import skeleton_from_dict

    folder = shared_data / "kinetic" / "2009_09_08_shiraz_trial04"
    if not folder.is_dir():
        pytest.skip(f"shared trial not found at {folder}")
    preset = Path(fte.__file__).parents[1] / "presets" / "cheetah.toml"
    data = tomllib.loads(preset.read_text(encoding="utf-8"))
    data["subjects"]["shiraz"] = MEASURED_SHIRAZ_0908
    skeleton = skeleton_from_dict(data, "measured shiraz")
    trial = load_trial(folder, skeleton)
    params = skeleton.parameters("shiraz")
    q, points, _, _ = fte.kinematic_start(
        skeleton,
        params,
        trial.rig,
        trial.keypoints.to_numpy(),
        trial.likelihood.to_numpy(),
        trial.fps,
        FteOptions(),
    )
    assert np.ptp(q[:, 3]) < 1.0  # yaw range (rad); the run is straight
    distance = np.linalg.norm(marker_positions(skeleton, q, params) - points, axis=-1)
    assert np.nanmedian(distance) < 0.1  # m; measured 0.072

"""Recovering camera poses from the animal (``calibrate from-animal``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from wildmotion.calibration import cameras_from_animal
from wildmotion.calibration.from_animal import (
    FromAnimalReport,
    RecoveryOptions,
    pose_difference,
    recover_cameras,
)
from wildmotion.cli.calibrate import calibrate_app
from wildmotion.errors import CalibrationError
from wildmotion.io.calibration import read_calibration
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import dlc_like_detections, make_synthetic_trial

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cheetah"
runner = CliRunner()


@pytest.fixture(scope="module")
def synthetic():
    """A synthetic gallop (4 pinhole cameras, 3 px noise, 5 % gross outliers, 10 % missing)."""
    return make_synthetic_trial(n_frames=40, seed=0)


def _scrambled(rig: CameraRig, names: list[str]) -> CameraRig:
    """The rig with the poses of ``names`` replaced by nonsense (they must not be used)."""
    cams = [
        replace(c, rotation=np.eye(3), translation=np.array([5.0, -3.0, 1.0]))
        if c.name in names
        else c
        for c in rig.cameras
    ]
    return CameraRig(cams)


# --------------------------------------------------------------------------- synthetic


def test_exact_detections_give_the_exact_pose(synthetic):
    det, lik = dlc_like_detections(
        synthetic.rig, synthetic.positions_true, noise_px=0.0, outlier_fraction=0.0,
        missing_fraction=0.0,
    )  # fmt: skip
    rig, report = recover_cameras(_scrambled(synthetic.rig, ["cam2"]), det, lik, ["cam2"])
    angle, dist = pose_difference(rig["cam2"], synthetic.rig["cam2"])
    assert angle < 1e-3 and dist < 1e-4
    assert report.cameras["cam2"].median_px < 1e-3
    assert report.converged


def test_recovers_one_camera_from_noisy_detections_with_outliers(synthetic):
    rig, report = recover_cameras(
        _scrambled(synthetic.rig, ["cam1"]), synthetic.detections, synthetic.likelihood, ["cam1"]
    )
    angle, dist = pose_difference(rig["cam1"], synthetic.rig["cam1"])
    assert angle < 1.0 and dist < 0.15
    rec = report.cameras["cam1"]
    assert rec.outliers > 0 and rec.inliers > 500
    assert rec.median_px < 3.5  # 3 px noise: median of |r| about 3.5 px... of the inliers less
    assert 0 < rec.rotation_sd_deg < 2 and 0 < rec.position_sd_m < 0.3
    # the known cameras are untouched, the recovered one keeps its intrinsics
    for name in ("cam2", "cam3", "cam4"):
        assert rig[name] is synthetic.rig[name]
    np.testing.assert_array_equal(rig["cam1"].matrix, synthetic.rig["cam1"].matrix)
    assert report.rounds >= 1 and sum(report.iterations) > 0 and report.nfev > 0
    assert any("cam1" in line for line in report.lines())


def test_pose_in_the_rig_is_ignored(synthetic):
    a, _ = recover_cameras(synthetic.rig, synthetic.detections, synthetic.likelihood, ["cam1"])
    b, _ = recover_cameras(
        _scrambled(synthetic.rig, ["cam1"]), synthetic.detections, synthetic.likelihood, ["cam1"]
    )
    np.testing.assert_allclose(a["cam1"].rotation, b["cam1"].rotation, atol=1e-9)
    np.testing.assert_allclose(a["cam1"].translation, b["cam1"].translation, atol=1e-9)


def test_recovers_two_cameras_jointly_with_the_straight_line_prior(synthetic):
    names = ["cam3", "cam4"]
    rig, report = recover_cameras(
        _scrambled(synthetic.rig, names),
        synthetic.detections,
        synthetic.likelihood,
        names,
        options=RecoveryOptions(straight_line_prior=True),
    )
    for name in names:
        angle, dist = pose_difference(rig[name], synthetic.rig[name])
        assert angle < 1.0 and dist < 0.15, name
    assert report.straight_line_prior and report.line_rms_m is not None
    assert report.line_rms_m < 0.1
    assert abs(report.line_direction[0]) > 0.99  # the synthetic run is along x
    assert report.known == ["cam1", "cam2"]


def test_estimates_the_focal_length(synthetic):
    true = synthetic.rig["cam2"]
    wrong = true.matrix.copy()
    wrong[0, 0] *= 1.08
    wrong[1, 1] *= 1.08
    cams = [replace(c, matrix=wrong) if c.name == "cam2" else c for c in synthetic.rig.cameras]
    rig, report = recover_cameras(
        _scrambled(CameraRig(cams), ["cam2"]),
        synthetic.detections,
        synthetic.likelihood,
        ["cam2"],
        options=RecoveryOptions(estimate_focal=True),
    )
    rec = report.cameras["cam2"]
    assert rec.initial_focal_px == pytest.approx(wrong[0, 0])
    assert abs(rec.focal_px / true.matrix[0, 0] - 1) < 0.04
    assert np.isfinite(rec.focal_sd_px) and rec.focal_sd_px > 0
    k = rig["cam2"].matrix
    assert k[1, 1] / k[0, 0] == pytest.approx(true.matrix[1, 1] / true.matrix[0, 0])
    assert k[0, 2] == true.matrix[0, 2]
    angle, dist = pose_difference(rig["cam2"], true)
    assert angle < 1.0 and dist < 0.4


def test_fisheye_camera(synthetic):
    fisheye = [
        Camera(
            c.name,
            "fisheye",
            np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]]),
            [0.03, -0.01, 0.002, 0.0],
            c.rotation,
            c.translation,
            c.image_size,
        )
        for c in synthetic.rig.cameras
    ]
    rig = CameraRig(fisheye)
    det, lik = dlc_like_detections(rig, synthetic.positions_true, noise_px=1.0, seed=3)
    out, report = recover_cameras(_scrambled(rig, ["cam4"]), det, lik, ["cam4"])
    angle, dist = pose_difference(out["cam4"], rig["cam4"])
    assert out["cam4"].model == "fisheye"
    assert angle < 0.5 and dist < 0.1
    assert report.cameras["cam4"].median_px < 1.5


def test_initial_pose_skips_pnp(synthetic):
    start = CameraRig([synthetic.rig["cam1"]])
    rig, report = recover_cameras(
        _scrambled(synthetic.rig, ["cam1"]),
        synthetic.detections,
        synthetic.likelihood,
        ["cam1"],
        initial=start,
    )
    angle, dist = pose_difference(rig["cam1"], synthetic.rig["cam1"])
    assert angle < 1.0 and dist < 0.15
    assert report.cameras["cam1"].pnp_inliers > 0


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("unknown", "message"),
    [
        (["cam9"], "unknown camera names ['cam9']"),
        ([], "no camera to recover"),
        (["cam1", "cam1"], "listed more than once"),
        (["cam1", "cam2", "cam3", "cam4"], "all cameras"),
        (["cam1", "cam2", "cam3"], "only one known camera (cam4)"),
    ],
)
def test_bad_camera_lists(synthetic, unknown, message):
    with pytest.raises(CalibrationError) as err:
        recover_cameras(synthetic.rig, synthetic.detections, synthetic.likelihood, unknown)
    assert message in str(err.value)


def test_too_few_correspondences_names_the_camera(synthetic):
    lik = synthetic.likelihood.copy()
    seen = np.argwhere(lik[:, 2] > 0.5)
    lik[:, 2] = 0.0
    for f, k in seen[:12]:
        lik[f, 2, k] = 1.0
    with pytest.raises(CalibrationError, match=r"cam3: too few usable correspondences: 1[0-2] "):
        recover_cameras(synthetic.rig, synthetic.detections, lik, ["cam3"])


def test_collinear_keypoints_are_degenerate(synthetic):
    n, m = synthetic.positions_true.shape[:2]
    centre = synthetic.positions_true.reshape(-1, 3).mean(axis=0)
    line = np.linspace(-1.5, 1.5, n * m).reshape(n, m, 1) * np.array([1.0, 0.0, 0.0])
    det, lik = dlc_like_detections(
        synthetic.rig, centre + line, noise_px=0.0, outlier_fraction=0.0, missing_fraction=0.0
    )
    with pytest.raises(CalibrationError, match="cam1: degenerate geometry.*collinear"):
        recover_cameras(synthetic.rig, det, lik, ["cam1"])


def test_focal_length_of_a_distant_telephoto_is_not_determined(synthetic):
    from wildmotion.model.geometry import look_at

    centre = synthetic.positions_true.reshape(-1, 3).mean(axis=0)
    where = centre + np.array([0.0, -60.0, 0.5])
    rot = look_at(where, centre)
    matrix = [[12000.0, 0, 640], [0, 12000.0, 360], [0, 0, 1]]
    far = Camera("far", "pinhole", matrix, np.zeros(5), rot, -rot @ where, (1280, 720))
    rig = CameraRig([*synthetic.rig.cameras, far])
    det, lik = dlc_like_detections(rig, synthetic.positions_true, seed=5)
    with pytest.raises(CalibrationError, match="far: degenerate geometry: its focal length"):
        recover_cameras(rig, det, lik, ["far"], options=RecoveryOptions(estimate_focal=True))


def test_array_shapes_are_checked(synthetic):
    with pytest.raises(CalibrationError, match="detections must have shape"):
        recover_cameras(
            synthetic.rig, synthetic.detections[:, :3], synthetic.likelihood[:, :3], ["cam1"]
        )
    with pytest.raises(CalibrationError, match="likelihood shape"):
        recover_cameras(synthetic.rig, synthetic.detections, synthetic.likelihood[1:], ["cam1"])
    with pytest.raises(CalibrationError, match="unknown loss"):
        RecoveryOptions(loss="l3")
    with pytest.raises(CalibrationError, match=r"likelihood threshold must be in \[0, 1\)"):
        RecoveryOptions(likelihood_threshold=1.0)


def test_pose_difference():
    cam = Camera("a", "pinhole", np.eye(3), np.zeros(5), np.eye(3), np.zeros(3), (10, 10))
    turn = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    other = replace(cam, rotation=turn, translation=np.array([0.0, 0.0, -2.0]))
    angle, dist = pose_difference(other, cam)
    assert angle == pytest.approx(90.0) and dist == pytest.approx(2.0)


def _skeleton_and_params(synthetic):
    from wildmotion.io.skeleton import load_skeleton

    skeleton = load_skeleton(synthetic.skeleton)
    return skeleton, skeleton.parameters(synthetic.subject)


@pytest.mark.slow
def test_trajectory_refinement_returns_a_perturbed_camera_to_the_truth(synthetic):
    from wildmotion.calibration.trajectory import refine_with_trajectory
    from wildmotion.model.geometry import cayley_rotation

    skeleton, params = _skeleton_and_params(synthetic)
    det, lik = dlc_like_detections(
        synthetic.rig, synthetic.positions_true, noise_px=0.5, outlier_fraction=0.0,
        missing_fraction=0.0, seed=2,
    )  # fmt: skip
    true = synthetic.rig["cam3"]
    # within the robust loss's reach (it is flat beyond 20 sigma): start from about 1 deg, 0.1 m
    rot = cayley_rotation(np.array([0.006, -0.004, 0.003])) @ true.rotation
    start = replace(true, rotation=rot, translation=-rot @ (true.center + [0.06, -0.06, 0.04]))
    rig = CameraRig([start if c.name == "cam3" else c for c in synthetic.rig.cameras])
    assert pose_difference(start, true)[0] > 0.8
    out, ref = refine_with_trajectory(
        skeleton, params, rig, det, lik, synthetic.fps, ["cam3"], q0=synthetic.q_true
    )
    angle, dist = pose_difference(out["cam3"], true)
    # measured 0.23 deg, 0.026 m; the motion prior alone leaves 0.13 deg with exact detections
    # (the synthetic gallop is not exactly constant-acceleration)
    assert angle < 0.4 and dist < 0.05, (angle, dist)
    assert ref.median_px["cam3"] < 1.0 < ref.initial_median_px["cam3"]
    assert ref.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    for name in ("cam1", "cam2", "cam4"):
        assert out[name] is rig[name]
    assert ref.positions.shape == synthetic.positions_true.shape
    assert any("cam3" in line for line in ref.lines())


def test_trajectory_refinement_checks_its_arguments(synthetic):
    from wildmotion.calibration.trajectory import refine_with_trajectory

    skeleton, params = _skeleton_and_params(synthetic)
    args = (skeleton, params, synthetic.rig, synthetic.detections, synthetic.likelihood, 200.0)
    with pytest.raises(CalibrationError, match="must be among"):
        refine_with_trajectory(*args, ["cam9"])
    with pytest.raises(CalibrationError, match="at least one camera must stay fixed"):
        refine_with_trajectory(*args, synthetic.rig.names)
    with pytest.raises(CalibrationError, match="q0 must have shape"):
        refine_with_trajectory(*args, ["cam1"], q0=np.zeros((3, 3)))


# --------------------------------------------------------------------------- command line


@pytest.fixture(scope="module")
def trial_folder(tmp_path_factory, synthetic):
    return write_synthetic_trial(synthetic, tmp_path_factory.mktemp("from_animal") / "trial")


def test_cameras_from_animal_is_the_bundle_adjustment_of_the_trial(trial_folder):
    from wildmotion.api import load_trial

    trial = load_trial(trial_folder, model="cheetah")
    result = cameras_from_animal(trial, ["cam3", "cam4"])
    direct, report = recover_cameras(
        trial.rig, trial.keypoints.values, trial.likelihood.values, ["cam3", "cam4"]
    )
    for name in ("cam3", "cam4"):
        np.testing.assert_array_equal(result.rig[name].rotation, direct[name].rotation)
        np.testing.assert_array_equal(result.rig[name].translation, direct[name].translation)
    assert result.method == "bundle" and result.refinement is None and result.given is trial.rig
    assert result.lines() == report.lines()
    rows = result.comparisons()
    assert [r.name for r in rows] == ["cam3", "cam4"]
    angle, dist = pose_difference(result.rig["cam3"], trial.rig["cam3"])
    assert rows[0].rotation_deg == angle and rows[0].position_m == dist
    assert rows[0].inliers == report.cameras["cam3"].inliers
    assert rows[0].given_focal_px == trial.rig["cam3"].matrix[0, 0]
    assert rows[0].trajectory_median_px is None


def test_cameras_from_animal_errors(trial_folder):
    from wildmotion.api import load_trial

    trial = load_trial(trial_folder, model="cheetah")
    with pytest.raises(CalibrationError, match="unknown method 'magic'"):
        cameras_from_animal(trial, ["cam3"], method="magic")
    with pytest.raises(CalibrationError, match=r"unknown camera names \['cam7'\]"):
        cameras_from_animal(trial, ["cam7"])
    trial.model = None
    with pytest.raises(CalibrationError, match="needs the trial's body model"):
        cameras_from_animal(trial, ["cam3"], method="trajectory")


def test_cli_recovers_and_writes_the_full_rig(tmp_path, trial_folder, synthetic):
    out = tmp_path / "rig.toml"
    result = runner.invoke(
        calibrate_app,
        ["from-animal", str(trial_folder), "--cameras", "cam3,cam4", "--out", str(out)],
    )
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "rotation (deg)" in text and "position (m)" in text and "median (px)" in text
    assert "cam3" in text and "cam4" in text
    rig = read_calibration(out)
    assert rig.names == synthetic.rig.names
    for name in ("cam1", "cam2"):
        np.testing.assert_allclose(rig[name].translation, synthetic.rig[name].translation)
    for name in ("cam3", "cam4"):
        angle, dist = pose_difference(rig[name], synthetic.rig[name])
        assert angle < 1.0 and dist < 0.15


@pytest.mark.slow
def test_cli_trajectory_method(tmp_path, trial_folder, synthetic):
    out = tmp_path / "rig.toml"
    result = runner.invoke(
        calibrate_app,
        [
            "from-animal", str(trial_folder), "--cameras", "cam3", "--out", str(out),
            "--method", "trajectory",
        ],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "trajectory refinement" in text and "median reprojection error" in text
    angle, dist = pose_difference(read_calibration(out)["cam3"], synthetic.rig["cam3"])
    assert angle < 1.0 and dist < 0.15


def test_cli_errors(tmp_path, trial_folder):
    result = runner.invoke(
        calibrate_app,
        ["from-animal", str(trial_folder), "--cameras", "cam7", "--out", str(tmp_path / "a.toml")],
    )
    assert result.exit_code == 1
    assert "unknown camera names ['cam7']" in " ".join(result.output.split())
    result = runner.invoke(
        calibrate_app,
        ["from-animal", str(trial_folder), "--cameras", "cam3", "--out", str(tmp_path / "a.json")],
    )
    assert result.exit_code == 1 and "fisheye" in result.output
    assert not (tmp_path / "a.json").exists()
    result = runner.invoke(
        calibrate_app,
        ["from-animal", str(trial_folder), "--cameras", "cam3", "--out", str(tmp_path / "a.txt")],
    )
    assert result.exit_code == 2
    result = runner.invoke(
        calibrate_app,
        [
            "from-animal", str(trial_folder), "--cameras", "cam3", "--out",
            str(tmp_path / "a.toml"), "--method", "magic",
        ],
    )  # fmt: skip
    assert result.exit_code == 2 and "--method" in result.output


# --------------------------------------------------------------------------- shared data

KINETIC = "kinetic/2009_09_07_arabia_trial06"
ACINOSET = "acinoset/2017_08_29_top_phantom_run1_1"


def _load(folder: str):
    from wildmotion.io.skeleton import load_skeleton
    from wildmotion.io.trial import read_trial

    path = SHARED / folder
    if not (path / "metadata.json").is_file():
        pytest.skip(f"shared cheetah data not found at {path}")
    return read_trial(path, load_skeleton("cheetah").marker_names)


@pytest.fixture(scope="module")
def kinetic_recovery():
    trial = _load(KINETIC)
    rig, report = recover_cameras(
        trial.rig, trial.keypoints.values, trial.likelihood.values, ["cam3", "cam4"]
    )
    return trial, rig, report


@pytest.fixture(scope="module")
def acinoset_recovery():
    trial = _load(ACINOSET)
    rig, report = recover_cameras(
        trial.rig, trial.keypoints.values, trial.likelihood.values, ["cam3"]
    )
    return trial, rig, report


@pytest.mark.slow
def test_kinetic_recovery_runs(kinetic_recovery):
    trial, rig, report = kinetic_recovery
    assert isinstance(report, FromAnimalReport) and report.known == ["cam1", "cam2"]
    for name in ("cam3", "cam4"):
        rec = report.cameras[name]
        assert rec.correspondences >= 200 and rec.inliers >= 20
        assert np.isfinite(rig[name].center).all()
        assert rec.median_px < 10


@pytest.fixture(scope="module")
def kinetic_trajectory(kinetic_recovery):
    """The far-side cameras of the kinetic trial refined jointly with the full trajectory."""
    from wildmotion.calibration.trajectory import refine_with_trajectory
    from wildmotion.io.skeleton import load_skeleton

    trial, rig, _ = kinetic_recovery
    skeleton = load_skeleton("cheetah")
    out, refinement = refine_with_trajectory(
        skeleton,
        skeleton.parameters(trial.subject),
        rig,
        trial.keypoints.values,
        trial.likelihood.values,
        trial.fps,
        ["cam3", "cam4"],
    )
    return trial, out, refinement


def _pooled_median_px(rig, positions, trial) -> float:
    uv = rig.project(positions).transpose(1, 0, 2, 3)
    err = np.linalg.norm(uv - trial.keypoints.values, axis=-1)
    used = (trial.likelihood.values > 0.5) & np.isfinite(err)
    return float(np.median(err[used]))


@pytest.mark.slow
def test_kinetic_trajectory_refinement_fits_better_and_moves_towards_the_calibration(
    kinetic_recovery, kinetic_trajectory
):
    trial, bundle_rig, _ = kinetic_recovery
    _, rig, refinement = kinetic_trajectory
    assert refinement.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    for name in ("cam3", "cam4"):
        before = pose_difference(bundle_rig[name], trial.rig[name])
        after = pose_difference(rig[name], trial.rig[name])
        # measured: cam3 21.3 -> 12.3 deg, 6.1 -> 3.6 m; cam4 34.1 -> 15.5 deg, 9.9 -> 4.8 m
        assert after[0] < 0.75 * before[0] and after[1] < 0.75 * before[1], name
        assert refinement.median_px[name] < 30
    # the recovered far cameras with their trajectory fit the detections better than the
    # reference FTE does with the shared calibration (measured 10.6 vs 10.9 px)
    ref = np.load(SHARED / KINETIC / "reference" / "fte.npz")
    ours = _pooled_median_px(rig, refinement.positions, trial)
    theirs = _pooled_median_px(trial.rig, ref["positions"], trial)
    assert ours < theirs


@pytest.mark.slow
def test_shared_far_side_poses_are_not_the_best_fit_of_the_trials_own_detections():
    """Why the kinetic tolerance is out of reach: even on the reference's own 3D solution
    (computed with the shared cameras), a robust pose-only fit of a far-side camera to its
    detections moves it many degrees from the shared pose, so the trial's keypoints do not
    single out that pose."""
    from wildmotion.calibration.from_animal import _refine_pose
    from wildmotion.model.geometry import rodrigues, rotation_vector

    trial = _load(KINETIC)
    ref = np.load(SHARED / KINETIC / "reference" / "fte.npz")
    for name, least in (("cam3", 5.0), ("cam4", 20.0)):  # measured 11.1 and 37.4 deg
        c = trial.rig.names.index(name)
        cam = trial.rig[name]
        det = trial.keypoints.values[:, c]
        sel = (trial.likelihood.values[:, c] > 0.5) & np.isfinite(det).all(-1)
        rvec, tvec, _ = _refine_pose(
            cam, ref["positions"][sel], det[sel], rotation_vector(cam.rotation),
            cam.translation, "soft_l1", 7.0, 1e9, 1e9, rounds=1,
        )  # fmt: skip
        best = replace(cam, rotation=rodrigues(rvec), translation=tvec)
        assert pose_difference(best, cam)[0] > least, name


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="issue tolerance (1 deg, 0.3 m) not met, and out of reach from the trial's own "
    "keypoints: the shared far-side poses are not the best fit of the detections even on the "
    "reference 3D solution (see test_shared_far_side_poses_are_not_the_best_fit_...). "
    "Measured on this trial: bundle adjustment 21.3 deg / 6.1 m (cam3), 34.1 deg / 9.9 m "
    "(cam4); refined with the trajectory 12.3 deg / 3.6 m (cam3), 15.5 deg / 4.8 m (cam4); "
    "other trials 2.3-19.2 deg, 1.0-6.0 m",
)
def test_kinetic_far_side_cameras_within_issue_tolerance(kinetic_trajectory):
    trial, rig, _ = kinetic_trajectory
    for name in ("cam3", "cam4"):
        angle, dist = pose_difference(rig[name], trial.rig[name])
        assert angle < 1.0 and dist < 0.3, f"{name}: {angle:.2f} deg, {dist:.3f} m"


@pytest.mark.slow
def test_acinoset_recovery_fits_the_detections(acinoset_recovery):
    trial, rig, report = acinoset_recovery
    rec = report.cameras["cam3"]
    angle, dist = pose_difference(rig["cam3"], trial.rig["cam3"])
    assert angle < 3.0 and dist < 0.5  # regression bound, looser than the issue's
    # the recovered pose fits the detections of the adjusted keypoints at least as well as the
    # shared calibration does
    points = report.points
    seen = np.isfinite(points).all(-1) & (trial.likelihood.values[:, 2] > 0.5)
    uv = trial.keypoints.values[:, 2][seen]
    given = np.median(np.linalg.norm(trial.rig["cam3"].project(points[seen]) - uv, axis=1))
    ours = np.median(np.linalg.norm(rig["cam3"].project(points[seen]) - uv, axis=1))
    assert ours <= given
    assert rec.median_px < 5


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="issue tolerance (0.5 deg, 5 cm) not met with DeepLabCut-quality detections: "
    "measured 0.96 deg / 0.175 m for cam3 of this trial by bundle adjustment (2.2 deg / 0.31 m "
    "refined with the trajectory); over 18 AcinoSet cases (3 trials x 6 cameras) 0.96-7.3 deg, "
    "0.04-0.68 m (median 2.2 deg); a pose-only fit to the reference 3D solution itself lands "
    "0.3-9 deg from the board calibration",
)
def test_acinoset_camera_within_issue_tolerance(acinoset_recovery):
    trial, rig, _ = acinoset_recovery
    angle, dist = pose_difference(rig["cam3"], trial.rig["cam3"])
    assert angle < 0.5 and dist < 0.05, f"{angle:.2f} deg, {dist:.3f} m"

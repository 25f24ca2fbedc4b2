from __future__ import annotations

import numpy as np
import pytest

from wildmotion.calibration import (
    CalibrationError,
    Detection,
    Detections,
    Observations,
    calibrate_extrinsics,
    cameras_for_rig,
    detect_frames,
    parse_board,
    world_frame,
)
from wildmotion.calibration.extrinsics import (
    FRAME_RULES,
    _Problem,
    _solve,
    match_frame_names,
    reprojection_residuals,
    similarity_transform,
    strip_camera_name,
    triangulate_point_linear,
)
from wildmotion.calibration.render import (
    board_in_camera,
    board_visible,
    project_board,
    random_world_board_poses,
    render_board,
    synthetic_rig,
)
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.geometry import rotation_angle_deg

BOARD = parse_board("checkerboard:9x6:0.05")


def intrinsics_only(rig):
    """Copies of the cameras with an identity pose (tests may alter them)."""
    return [
        Camera(
            c.name,
            c.model,
            c.matrix.copy(),
            c.distortion.copy(),
            np.eye(3),
            np.zeros(3),
            c.image_size,
        )
        for c in rig.cameras
    ]


def relative_to_first(rig):
    """The rig expressed in its first camera's frame."""
    r0, t0 = rig.cameras[0].rotation, rig.cameras[0].translation
    out = []
    for c in rig.cameras:
        r = c.rotation @ r0.T
        out.append(
            Camera(c.name, c.model, c.matrix, c.distortion, r, c.translation - r @ t0, c.image_size)
        )
    return CameraRig(out)


def pose_errors(estimate, truth):
    """Per camera: rotation error (deg) and camera-centre error (mm)."""
    return [
        (rotation_angle_deg(e.rotation, t.rotation), 1000 * np.linalg.norm(e.center - t.center))
        for e, t in zip(estimate.cameras, truth.cameras, strict=True)
    ]


def synthetic_detections(board, rig, poses, rng, noise=0.1, skip=()):
    dets = {}
    for cam in rig.cameras:
        views, failed = [], {}
        for i, pose in enumerate(poses):
            name = f"{i:04d}"
            bp = board_in_camera(cam, pose)
            if (cam.name, name) in skip or not board_visible(board, cam, bp, max_obliquity_deg=60):
                failed[name] = "not visible"
                continue
            uv = project_board(board, cam, bp) + rng.normal(0, noise, (board.n_points, 2))
            views.append(Detection(name, uv, np.arange(board.n_points), board.object_points()))
        dets[cam.name] = Detections(cam.image_size, views, failed, str(board))
    return dets


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(3)
    rig = synthetic_rig(4, rng=rng)
    poses = random_world_board_poses(BOARD, rig, 16, rng)
    return rig, poses


@pytest.fixture(scope="module")
def rendered_detections(scene):
    rig, poses = scene
    rng = np.random.default_rng(4)
    tex = BOARD.texture()
    dets = {}
    for cam in rig.cameras:
        frames = [
            (f"{i:04d}", render_board(BOARD, cam, board_in_camera(cam, p), texture=tex, rng=rng))
            for i, p in enumerate(poses)
        ]
        dets[cam.name] = detect_frames(frames, BOARD, cam.name)
    return dets


def test_four_camera_rig_from_rendered_images(scene, rendered_detections):
    rig, _ = scene
    dets = rendered_detections
    # Some frames are not seen by every camera (among them, frames without camera 1).
    assert any(d.failed for d in dets.values())
    est, report = calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD)
    assert est.names == rig.names
    np.testing.assert_allclose(est.cameras[0].rotation, np.eye(3))
    np.testing.assert_allclose(est.cameras[0].translation, 0)
    for rot_deg, centre_mm in pose_errors(est, relative_to_first(rig)):
        assert rot_deg < 0.1
        assert centre_mm < 1.0
    assert report.rms < 0.3
    assert report.n_frames >= 12
    assert all(s["rms"] < 0.3 for s in report.per_camera.values())
    # Re-fitting every frame's board to the rig reproduces the small errors.
    obs = Observations.from_detections(dets)
    res = reprojection_residuals(est, obs)
    assert np.sqrt(np.nanmean(np.sum(res**2, axis=1))) < 0.3


def test_outliers_are_rejected(scene):
    rig, poses = scene
    rng = np.random.default_rng(5)
    dets = synthetic_detections(BOARD, rig, poses, rng)
    n_bad = 0
    for d in dets.values():
        for v in d.views[::3]:
            idx = rng.choice(len(v.ids), 2, replace=False)
            v.image_points[idx] += rng.choice([-1, 1], (2, 2)) * rng.uniform(15, 40, (2, 2))
            n_bad += 2
    est, report = calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD)
    assert n_bad <= report.n_outliers <= n_bad + 10
    for rot_deg, centre_mm in pose_errors(est, relative_to_first(rig)):
        assert rot_deg < 0.1 and centre_mm < 1.0


def test_cameras_are_chained_through_others(scene):
    rig, poses = scene
    rng = np.random.default_rng(6)
    # cam4 never sees a frame together with cam1: it must be placed through cam2 / cam3.
    plain = synthetic_detections(BOARD, rig, poses, rng)
    with_cam1 = set(plain["cam1"].frames)
    skip = {("cam4", f) for f in with_cam1}
    dets = synthetic_detections(BOARD, rig, poses, np.random.default_rng(6), skip=skip)
    assert not set(dets["cam1"].frames) & set(dets["cam4"].frames)
    assert dets["cam4"].views
    est, _ = calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD, loss="huber")
    for rot_deg, centre_mm in pose_errors(est, relative_to_first(rig)):
        assert rot_deg < 0.1 and centre_mm < 1.0


def test_camera_without_shared_frames(scene):
    rig, poses = scene
    dets = synthetic_detections(BOARD, rig, poses, np.random.default_rng(7))
    others = set().union(*(dets[n].frames for n in ("cam1", "cam2", "cam3")))
    dets["cam4"].views = [v for v in dets["cam4"].views if v.frame not in others]
    dets["cam4"].views.append(
        Detection(
            "lonely", dets["cam1"].views[0].image_points, np.arange(54), BOARD.object_points()
        )
    )
    with pytest.raises(CalibrationError, match=r"cameras \['cam4'\] never see the board") as info:
        calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD)
    # The message shows the frames each camera saw and how frames are matched.
    text = str(info.value)
    assert "Frames with the board: cam1: " in text and "cam4: " in text and "lonely" in text
    assert "file name without the camera's name" in text


@pytest.mark.parametrize(
    ("stem", "camera", "expected"),
    [
        ("cam1-000012", "cam1", "000012"),
        ("session_cam1_12", "cam1", "session_12"),
        ("CAM1_frame3", "cam1", "frame3"),
        ("cam1frame7", "cam1", "frame7"),
        ("cam10_5", "cam1", "cam10_5"),
        ("webcam1_5", "cam1", "webcam1_5"),
        ("back-02242022135219-0", "back", "02242022135219-0"),
        ("cam1", "cam1", "cam1"),
        ("000012", "cam1", "000012"),
    ],
)
def test_strip_camera_name(stem, camera, expected):
    assert strip_camera_name(stem, camera) == expected


@pytest.mark.parametrize(
    ("files", "rule", "key"),
    [
        # Shared names stay the frame names, whatever else is in them.
        ({"cam1": ["000001.png", "000002.png"], "cam2": ["000001.png"]}, "name", "000001"),
        ({"cam1": ["cam-01.png"], "cam2": ["cam-01.png"]}, "name", "cam-01"),
        # The camera as a prefix (sleap-anipose: <camera>/<camera>-<frame>.png).
        ({"cam1": ["cam1-0001.png", "cam1-0002.png"], "cam2": ["cam2-0001.png"]}, "camera", "0001"),
        ({"left": ["run_left_7.png"], "right": ["run_right_7.png"]}, "camera", "run_7"),
        # Numbers padded differently, or a time stamp that differs between the cameras.
        ({"cam1": ["s_cam1_1.png", "s_cam1_2.png"], "cam2": ["s_cam2_01.png"]}, "number", "1"),
        (
            {"back": ["back-02242022135219-1.jpg"], "mid": ["mid-02242022135220-1.jpg"]},
            "number",
            "1",
        ),
    ],
)
def test_frames_matched_across_camera_folders(files, rule, key):
    matching = match_frame_names(files)
    assert matching.rule == rule and matching.shared >= 1
    first = {camera: names[0] for camera, names in files.items()}
    assert {matching.key(c, n) for c, n in first.items()} == {key}
    assert FRAME_RULES[rule] in matching.describe()
    # A video's frames are keyed by their index under every rule.
    assert matching.key("cam9", "cam9.mp4#0010") in ("0010", "10")


def test_frames_that_match_under_no_rule():
    files = {"cam1": ["a1.png", "a2.png", "a3.png", "a4.png"], "cam2": ["left.png", "right.png"]}
    with pytest.raises(CalibrationError, match="no frame is found in two camera folders") as info:
        match_frame_names(files)
    text = str(info.value)
    assert "cam1: a1.png, a2.png, a3.png, ... (4 in all); cam2: left.png, right.png" in text
    for rule in FRAME_RULES.values():
        assert rule in text
    with pytest.raises(CalibrationError, match="x.png and x.jpg are both frame 'x'"):
        match_frame_names({"cam1": ["x.png", "x.jpg"], "cam2": ["x.png"]})
    # One camera folder (the others videos): nothing to match.
    assert match_frame_names({"cam1": ["a.png"]}).rule == "name"


def test_camera_without_detections(scene):
    rig, poses = scene
    dets = synthetic_detections(BOARD, rig, poses, np.random.default_rng(8))
    dets["cam3"].views = []
    with pytest.raises(CalibrationError, match="too few detections"):
        calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD)
    del dets["cam3"]
    with pytest.raises(CalibrationError, match="no detections for cameras"):
        calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD)


def test_image_size_must_match_intrinsics(scene):
    rig, poses = scene
    dets = synthetic_detections(BOARD, rig, poses, np.random.default_rng(9))
    dets["cam2"].image_size = (800, 600)
    with pytest.raises(CalibrationError, match="inconsistent image sizes"):
        calibrate_extrinsics(intrinsics_only(rig), dets, board=BOARD)


def test_ambiguous_checkerboard_is_refused(scene):
    rig, poses = scene
    dets = synthetic_detections(BOARD, rig, poses, np.random.default_rng(10))
    with pytest.raises(CalibrationError, match="180 degrees"):
        calibrate_extrinsics(intrinsics_only(rig), dets, board=parse_board("checkerboard:8x6:0.05"))


def test_never_nan(scene):
    rig, poses = scene
    rng = np.random.default_rng(11)
    dets = synthetic_detections(BOARD, rig, poses, rng)
    # Garbage: one camera's points shuffled, and wildly wrong intrinsics for another.
    for v in dets["cam2"].views:
        v.image_points = rng.permutation(v.image_points)
    cams = intrinsics_only(rig)
    cams[3].matrix[0, 0] *= 3
    try:
        est, report = calibrate_extrinsics(cams, dets, board=BOARD)
    except CalibrationError:
        return
    assert all(
        np.all(np.isfinite(c.rotation)) and np.all(np.isfinite(c.translation)) for c in est.cameras
    )
    assert np.isfinite(report.rms)


def test_non_finite_start_is_an_error():
    cams = intrinsics_only(synthetic_rig(2))
    problem = _Problem(
        cams, np.array([0, 1]), np.array([0, 0]), np.zeros((2, 3)), np.zeros((2, 2)), 1
    )
    x0 = np.full(12, np.nan)
    with pytest.raises(CalibrationError, match="not finite"):
        _solve(problem, x0, "soft_l1", 1.0, 10)
    # Points behind a camera give large, finite residuals rather than NaN.
    x = np.zeros(12)
    x[9:12] = [0, 0, -1.0]
    assert np.all(np.isfinite(problem.residuals(x)))


# --------------------------------------------------------------------------- world frame

WORLD_POINTS = {
    "p1": [-0.4, -0.3, 0.0],
    "p2": [0.4, -0.3, 0.0],
    "p3": [0.45, 0.35, 0.0],
    "p4": [-0.35, 0.4, 0.0],
    "p5": [0.0, 0.0, 0.0],
    "pole": [0.1, 0.2, 0.9],
}


def world_labels(rig, rng, cameras=None, noise=0.2):
    labels = {}
    for cam in rig.cameras:
        if cameras is not None and cam.name not in cameras:
            continue
        labels[cam.name] = {
            p: cam.project(np.array(x)) + rng.normal(0, noise, 2) for p, x in WORLD_POINTS.items()
        }
    return labels


@pytest.mark.parametrize(("method", "cameras"), [("auto", None), ("pnp", ["cam2"])])
def test_world_frame(scene, method, cameras):
    rig, _ = scene
    rng = np.random.default_rng(12)
    labels = world_labels(rig, rng, cameras)
    local = relative_to_first(rig)
    points = {k: np.array(v) for k, v in WORLD_POINTS.items()}
    est, report = world_frame(local, points, labels, method=method)
    assert report.method == ("triangulation" if cameras is None else "pnp")
    # Six points labelled with 0.2 px noise: triangulation from four cameras gives about
    # 0.05 deg / 2 mm, one camera's PnP about 0.1 deg / 4 mm.
    tol_deg, tol_mm = (0.1, 3.0) if cameras is None else (0.3, 10.0)
    for rot_deg, centre_mm in pose_errors(est, rig):
        assert rot_deg < tol_deg
        assert centre_mm < tol_mm
    assert report.rms < 0.5
    assert not report.cameras_below
    # z is up: every camera is above the ground points.
    assert all(c.center[2] > 0 for c in est.cameras)


def test_world_frame_errors(scene):
    rig, _ = scene
    rng = np.random.default_rng(13)
    points = {k: np.array(v) for k, v in WORLD_POINTS.items()}
    labels = world_labels(rig, rng)
    labels["cam1"]["nowhere"] = np.array([1.0, 2.0])
    with pytest.raises(CalibrationError, match="not among the world points"):
        world_frame(rig, points, labels)
    labels = world_labels(rig, rng)
    labels["cam9"] = {"p1": np.array([1.0, 2.0])}
    with pytest.raises(CalibrationError, match="not in the rig"):
        world_frame(rig, points, labels)
    line = {k: np.array([i * 0.1, 0.0, 0.0]) for i, k in enumerate(WORLD_POINTS)}
    with pytest.raises(CalibrationError, match="collinear"):
        world_frame(rig, line, world_labels(rig, rng))
    few = {c: {p: v[p] for p in ("p1", "p2")} for c, v in world_labels(rig, rng).items()}
    with pytest.raises(CalibrationError, match="at least 3"):
        world_frame(rig, points, few)


def test_triangulate_point_linear(scene):
    rig, _ = scene
    point = np.array([0.1, -0.2, 0.3])
    labels = {c.name: c.project(point) for c in rig.cameras}
    np.testing.assert_allclose(triangulate_point_linear(rig, labels), point, atol=1e-9)
    with pytest.raises(CalibrationError, match="at least two cameras"):
        triangulate_point_linear(rig, {"cam1": labels["cam1"]})


def test_cameras_for_rig(scene):
    rig, _ = scene
    files = [CameraRig([c]) for c in intrinsics_only(rig)]
    assert [c.name for c in cameras_for_rig(files)] == rig.names
    assert [c.name for c in cameras_for_rig(files, ["cam3", "cam1"])] == ["cam3", "cam1"]
    with pytest.raises(CalibrationError, match=r"cameras \['cam9'\] are not in the intrinsics"):
        cameras_for_rig(files, ["cam9"])
    with pytest.raises(CalibrationError, match=r"\['cam1'\] appear in more than one"):
        cameras_for_rig([*files, files[0]])


def test_similarity_transform():
    rng = np.random.default_rng(14)
    src = rng.normal(size=(10, 3))
    from wildmotion.model.geometry import rodrigues

    rot = rodrigues(np.array([0.3, -0.2, 1.0]))
    dst = 2.5 * src @ rot.T + [1, 2, 3]
    s, r, t = similarity_transform(src, dst)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(t, [1, 2, 3], atol=1e-12)


def test_observations_round_trip(tmp_path, scene):
    from wildmotion.io.targets import observations_path, read_observations, write_observations

    rig, poses = scene
    dets = synthetic_detections(BOARD, rig, poses, np.random.default_rng(15))
    obs = Observations.from_detections(dets)
    assert len(obs) == sum(len(v.ids) for d in dets.values() for v in d.views)
    path = observations_path(tmp_path / "rig.toml")
    assert path.name == "rig.observations.npz"
    write_observations(obs, path)
    back = read_observations(path)
    np.testing.assert_array_equal(back.camera, obs.camera)
    np.testing.assert_array_equal(back.frame, obs.frame)
    np.testing.assert_allclose(back.image_points, obs.image_points)
    assert back.board == str(BOARD)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(CalibrationError, match="not an observations file"):
        read_observations(tmp_path / "bad.npz")
    with pytest.raises(CalibrationError, match="not found"):
        read_observations(tmp_path / "none.npz")

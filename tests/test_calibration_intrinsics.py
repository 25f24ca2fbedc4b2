from __future__ import annotations

import logging
import re

import cv2
import numpy as np
import pytest

from wildmotion.calibration import (
    CalibrationError,
    calibrate_intrinsics,
    detect_frames,
    detect_source,
    parse_board,
)
from wildmotion.calibration.intrinsics import (
    DISTORTION_NAMES,
    MAX_CORNER_STD_PX,
    distortion_extent,
    iter_frames,
    resolve_distortion_terms,
)
from wildmotion.calibration.render import (
    BoardPose,
    project_board,
    random_board_poses,
    render_board,
)
from wildmotion.io.targets import read_target, read_target_labels
from wildmotion.model.cameras import Camera, undistort
from wildmotion.model.targets import Detection, Detections

BOARD = parse_board("checkerboard:9x6:0.04")
CAMERAS = {
    "pinhole": Camera(
        "cam1",
        "pinhole",
        [[700, 0, 330], [0, 705, 235], [0, 0, 1]],
        [-0.25, 0.08, 0.001, -0.0005, 0.0],
        np.eye(3),
        np.zeros(3),
        (640, 480),
    ),
    "fisheye": Camera(
        "cam1",
        "fisheye",
        [[300, 0, 322], [0, 301, 238], [0, 0, 1]],
        [0.05, -0.02, 0.01, -0.002],
        np.eye(3),
        np.zeros(3),
        (640, 480),
    ),
}


def render_views(board, camera, n, seed):
    rng = np.random.default_rng(seed)
    tex = board.texture()
    poses = random_board_poses(board, camera, n, rng)
    return [
        (f"view{i:02d}.png", render_board(board, camera, p, texture=tex, rng=rng))
        for i, p in enumerate(poses)
    ]


@pytest.fixture(scope="module", params=["pinhole", "fisheye"])
def rendered(request):
    camera = CAMERAS[request.param]
    return camera, render_views(BOARD, camera, 16, seed=1)


def assert_recovered(est, truth, report, centre_px=2.0):
    k, k0 = est.matrix, truth.matrix
    assert abs(k[0, 0] / k0[0, 0] - 1) < 0.005
    assert abs(k[1, 1] / k0[1, 1] - 1) < 0.005
    assert abs(k[0, 2] - k0[0, 2]) < centre_px
    assert abs(k[1, 2] - k0[1, 2]) < centre_px
    assert report.rms < 0.5


def test_intrinsics_recovered_from_synthetic_images(rendered):
    truth, frames = rendered
    dets = detect_frames(frames, BOARD)
    assert len(dets.views) == 16 and not dets.failed
    est, report = calibrate_intrinsics(dets, truth.model, "cam1")
    assert est.model == truth.model
    np.testing.assert_allclose(est.rotation, np.eye(3))
    np.testing.assert_allclose(est.translation, 0)
    assert_recovered(est, truth, report)
    assert set(report.per_view) == {name for name, _ in frames}
    assert all(v < 0.5 for v in report.per_view.values())
    assert report.std["fx"] < 0.002 * truth.matrix[0, 0]
    # The distortion is recovered well enough to reproject the truth's image.
    rng = np.random.default_rng(5)
    points = np.column_stack([rng.uniform(-0.5, 0.5, (200, 2)), np.full(200, 1.0)])
    err = np.linalg.norm(est.project(points) - truth.project(points), axis=1)
    assert np.percentile(err, 90) < 1.0


def test_bad_view_is_rejected(rendered):
    truth, frames = rendered
    dets = detect_frames(frames, BOARD)
    # Corrupt one view: its corners shifted along a wave, several pixels.
    bad = dets.views[3]
    bad.image_points = bad.image_points + 4.0 * np.sin(bad.image_points[:, ::-1] / 25.0)
    est, report = calibrate_intrinsics(dets, truth.model)
    assert bad.frame in report.rejected
    assert bad.frame not in report.per_view
    assert_recovered(est, truth, report)


def test_failed_frames_are_reported_by_name():
    truth = CAMERAS["pinhole"]
    frames = render_views(BOARD, truth, 5, seed=2)
    frames.insert(2, ("blank.png", np.full((480, 640), 90, np.uint8)))
    frames.append(("broken.png", None))
    dets = detect_frames(frames, BOARD)
    assert len(dets.views) == 5
    assert set(dets.failed) == {"blank.png", "broken.png"}
    assert "not found" in dets.failed["blank.png"]
    assert dets.failed["broken.png"] == "unreadable image"
    _, report = calibrate_intrinsics(dets, "pinhole", min_views=4)
    assert set(report.failed) == {"blank.png", "broken.png"}
    assert any("blank.png" in line for line in report.lines())


def test_too_few_detections():
    truth = CAMERAS["pinhole"]
    frames = render_views(BOARD, truth, 2, seed=3)
    frames += [(f"empty{i}.png", np.full((480, 640), 100, np.uint8)) for i in range(3)]
    dets = detect_frames(frames, BOARD)
    with pytest.raises(CalibrationError, match="too few detections") as info:
        calibrate_intrinsics(dets, "pinhole")
    assert "2 of 5 frames" in str(info.value)
    assert "empty0.png" in str(info.value)


def test_inconsistent_image_sizes():
    frames = [
        ("a.png", np.zeros((480, 640), np.uint8)),
        ("b.png", np.zeros((480, 640), np.uint8)),
        ("c.png", np.zeros((600, 800), np.uint8)),
    ]
    with pytest.raises(CalibrationError, match="inconsistent image sizes") as info:
        detect_frames(frames, BOARD, "cam1_frames")
    assert "800x600" in str(info.value) and "c.png" in str(info.value)


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
@pytest.mark.parametrize("layout", ["same pose", "parallel"])
def test_degenerate_views(model, layout):
    camera = CAMERAS[model]
    rng = np.random.default_rng(4)
    distance = camera.matrix[0, 0] * 0.48 / (0.6 * 640)
    frames = []
    for i in range(6):
        shift = np.zeros(3)
        if layout == "parallel":
            shift = rng.uniform([-0.05, -0.04, -0.1], [0.05, 0.04, 0.1])
        pose = BoardPose(np.eye(3), np.array([0, 0, distance]) - [0.16, 0.1, 0] + shift)
        frames.append((f"v{i}.png", render_board(BOARD, camera, pose, rng=rng)))
    dets = detect_frames(frames, BOARD)
    assert len(dets.views) == 6
    with pytest.raises(CalibrationError, match="degenerate"):
        calibrate_intrinsics(dets, model)


def test_image_folder_and_video(tmp_path):
    truth = CAMERAS["pinhole"]
    frames = render_views(BOARD, truth, 6, seed=6)
    folder = tmp_path / "cam1_frames"
    folder.mkdir()
    for name, image in frames:
        cv2.imwrite(str(folder / name), image)
    (folder / "notes.txt").write_text("not an image")
    dets = detect_source(folder, BOARD)
    assert dets.frames == [name for name, _ in frames]
    assert dets.image_size == (640, 480)

    video = tmp_path / "cam1.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    if not writer.isOpened():
        pytest.skip("no MJPG video writer in this OpenCV build")
    for _, image in frames:
        for _ in range(3):
            writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
    writer.release()
    names = [name for name, _ in iter_frames(video, every=3)]
    assert names == [f"cam1.avi#{i:02d}" for i in range(0, 18, 3)]
    dets = detect_source(video, BOARD, max_frames=6)
    assert len(dets.views) + len(dets.failed) == 6
    assert len(dets.views) >= 5


def test_missing_source(tmp_path):
    with pytest.raises(CalibrationError, match="no such image folder or video"):
        detect_source(tmp_path / "nothing", BOARD)
    (tmp_path / "empty").mkdir()
    with pytest.raises(CalibrationError, match="no images"):
        detect_source(tmp_path / "empty", BOARD)


def test_charuco_detection_and_calibration():
    board = parse_board("charuco:7x5:0.04:0.03:DICT_4X4_50")
    truth = CAMERAS["pinhole"]
    frames = render_views(board, truth, 12, seed=7)
    # Half the board hidden: ChArUco still gives the visible corners.
    half = frames[0][1].copy()
    half[:, 320:] = 110
    frames.append(("half.png", half))
    dets = detect_frames(frames, board)
    assert not dets.failed
    partial = dets.by_frame()["half.png"]
    assert 6 <= len(partial.ids) < board.n_points
    est, report = calibrate_intrinsics(dets, "pinhole")
    # 24 ChArUco corners a view, found less precisely than checkerboard corners: the
    # principal point is known to about 1.5 px (1 sigma) from 12 views.
    assert_recovered(est, truth, report, centre_px=3.0)


# --------------------------------------------------------------------------- lens options


def projected_views(board, camera, poses, rng, noise=0.1):
    """Detections of the board at these poses: its corners projected, with pixel noise."""
    views = []
    for i, pose in enumerate(poses):
        uv = project_board(board, camera, pose) + rng.normal(0, noise, (board.n_points, 2))
        views.append(Detection(f"v{i:02d}", uv, np.arange(board.n_points), board.object_points()))
    return Detections(camera.image_size, views, {}, str(board))


def central_poses(board, camera, n, rng, max_radius_px=230.0):
    """Board poses whose corners all lie within ``max_radius_px`` of the image centre."""
    poses = []
    while len(poses) < n:
        pose = random_board_poses(board, camera, 1, rng, fill=(0.3, 0.5))[0]
        uv = project_board(board, camera, pose)
        if np.linalg.norm(uv - camera.matrix[:2, 2], axis=1).max() <= max_radius_px:
            poses.append(pose)
    return poses


@pytest.fixture(scope="module")
def spread_views():
    """16 views of the pinhole camera, spread over the image (as render_views)."""
    truth = CAMERAS["pinhole"]
    rng = np.random.default_rng(1)
    return truth, projected_views(BOARD, truth, random_board_poses(BOARD, truth, 16, rng), rng)


@pytest.mark.parametrize(
    ("model", "terms", "fitted"),
    [
        ("pinhole", 0, []),
        ("pinhole", 1, ["k1"]),
        ("pinhole", 2, ["k1", "k2"]),
        ("pinhole", 4, ["k1", "k2", "p1", "p2"]),
        ("pinhole", 5, ["k1", "k2", "p1", "p2", "k3"]),
        ("fisheye", 0, []),
        ("fisheye", 2, ["k1", "k2"]),
        ("fisheye", 3, ["k1", "k2", "k3"]),
        ("fisheye", 4, ["k1", "k2", "k3", "k4"]),
    ],
)
def test_distortion_terms(model, terms, fitted):
    truth = CAMERAS[model]
    rng = np.random.default_rng(11)
    dets = projected_views(BOARD, truth, random_board_poses(BOARD, truth, 12, rng), rng)
    est, report = calibrate_intrinsics(dets, model, distortion_terms=terms)
    names = DISTORTION_NAMES[model]
    assert report.fitted == ["fx", "fy", "cx", "cy", *fitted]
    for name, value in zip(names, est.distortion, strict=True):
        assert (value != 0) == (name in fitted), (name, value)
    line = next(line for line in report.lines() if line.startswith("fitted:"))
    assert all(f"{n} = 0" in line for n in names if n not in fitted)


def test_fixed_principal_point_is_the_image_centre(spread_views):
    truth, dets = spread_views
    est, report = calibrate_intrinsics(dets, "pinhole", fix_principal_point=True)
    np.testing.assert_allclose(est.matrix[:2, 2], [319.5, 239.5])
    assert report.std["cx"] == report.std["cy"] == 0.0
    assert report.std["fx"] > 0 and "cx" not in report.fitted
    assert "cx, cy at the image centre" in " ".join(report.lines())
    fisheye = CAMERAS["fisheye"]
    rng = np.random.default_rng(12)
    dets = projected_views(BOARD, fisheye, random_board_poses(BOARD, fisheye, 12, rng), rng)
    est, _ = calibrate_intrinsics(dets, "fisheye", fix_principal_point=True, fix_k3=True)
    np.testing.assert_allclose(est.matrix[:2, 2], [319.5, 239.5])
    assert est.distortion[2] == est.distortion[3] == 0.0


def test_k3_is_fixed_by_default_for_the_pinhole_model(spread_views):
    truth, dets = spread_views
    est, report = calibrate_intrinsics(dets, "pinhole")
    assert est.distortion[4] == 0.0 and "k3" not in report.fitted
    assert_recovered(est, truth, report)
    free, report = calibrate_intrinsics(dets, "pinhole", fix_k3=False)
    assert free.distortion[4] != 0.0 and report.fitted[-1] == "k3"
    assert_recovered(free, truth, report)
    # Views spread over the image: no warning either way.
    assert not report.warnings and report.extent is not None and not report.extent.extrapolates


@pytest.mark.parametrize(
    ("model", "terms", "fix_k3", "expected"),
    [
        ("pinhole", None, None, 4),
        ("pinhole", None, True, 4),
        ("pinhole", None, False, 5),
        ("pinhole", 2, None, 2),
        ("pinhole", 2, True, 2),
        ("fisheye", None, None, 4),
        ("fisheye", None, True, 2),
        ("fisheye", 3, False, 3),
    ],
)
def test_resolve_distortion_terms(model, terms, fix_k3, expected):
    assert resolve_distortion_terms(model, terms, fix_k3) == expected


@pytest.mark.parametrize(
    ("model", "terms", "fix_k3", "message"),
    [
        ("pinhole", 3, None, "fits 0, 1, 2, 4, 5 distortion terms, not 3 (p1 and p2"),
        ("pinhole", 6, None, "not 6"),
        ("fisheye", 5, None, "fits 0, 1, 2, 3, 4 distortion terms, not 5"),
        ("pinhole", 5, True, "fixing k3 contradicts fitting 5 pinhole distortion terms"),
        ("pinhole", 2, False, "fitting k3 contradicts fitting only 2 pinhole distortion terms"),
        ("fisheye", 4, True, "fixing k3 contradicts"),
    ],
)
def test_contradictory_distortion_options(model, terms, fix_k3, message):
    with pytest.raises(CalibrationError, match=re.escape(message)):
        resolve_distortion_terms(model, terms, fix_k3)
    with pytest.raises(CalibrationError, match=re.escape(message)):
        calibrate_intrinsics(Detections((640, 480)), model, distortion_terms=terms, fix_k3=fix_k3)


def test_extrapolated_k3_is_a_warning(caplog):
    """Views near the image centre only: k3 fitted runs off at the corners, k3 = 0 does not."""
    truth = CAMERAS["pinhole"]
    rng = np.random.default_rng(0)
    dets = projected_views(BOARD, truth, central_poses(BOARD, truth, 10, rng), rng)
    with caplog.at_level(logging.WARNING, logger="wildmotion.calibration.intrinsics"):
        free, report = calibrate_intrinsics(dets, "pinhole", "cam7", fix_k3=False)
    extent = report.extent
    assert extent.beyond_views and extent.coverage < 0.7
    assert extent.extrapolates and extent.corner_std_px > 2 * MAX_CORNER_STD_PX
    assert abs(free.distortion[4]) > 0.2
    (warning,) = report.warnings
    assert warning.startswith("cam7: the pinhole distortion model (k1, k2, p1, p2, k3)")
    assert "extrapolated beyond the board views" in warning
    assert f"{extent.observed_deg:.1f} deg" in warning and f"{extent.corner_deg:.1f} deg" in warning
    assert f"uncertain by {extent.corner_std_px:.1f} px" in warning
    for advice in ("--fix-k3", "--distortion-terms 2", "near the image corners"):
        assert advice in warning
    assert [r.getMessage() for r in caplog.records] == [warning]
    # k3 kept at 0 (the default): the same views determine the corners to a few pixels.
    fixed, report = calibrate_intrinsics(dets, "pinhole", "cam7")
    assert report.extent.beyond_views and not report.extent.extrapolates
    assert report.extent.corner_std_px < MAX_CORNER_STD_PX and not report.warnings
    assert report.extent.line() in report.lines()
    # It is also closer to the truth at the corners.
    corners = np.array([[0.0, 0.0], [639.0, 0.0], [0.0, 479.0], [639.0, 479.0]])
    rays, _ = undistort(truth, corners)

    def corner_error(camera):
        return np.linalg.norm(camera.to_pixels(rays[:, 0], rays[:, 1]) - corners, axis=1).max()

    assert corner_error(fixed) < 0.5 * corner_error(free)


def test_distortion_extent_of_a_folding_model():
    # k3 = -30: the distorted radius turns back before the image corners.
    camera = Camera(
        "c",
        "pinhole",
        CAMERAS["pinhole"].matrix,
        [0, 0, 0, 0, -30.0],
        np.eye(3),
        np.zeros(3),
        (640, 480),
    )
    near_axis = np.array([[0.0, 0.0, 1.0], [0.05, 0.05, 1.0]])
    extent = distortion_extent(camera, near_axis)
    assert extent.folds and extent.extrapolates
    assert extent.observed_deg == pytest.approx(np.degrees(np.arctan(np.hypot(0.05, 0.05))))
    assert extent.corner_shift_px > 100 and extent.observed_shift_px < 1
    # The same model with points out to the corners is not extrapolated, however it folds.
    far = np.array([[0.6, 0.5, 1.0]])
    assert not distortion_extent(camera, far).extrapolates
    # No distortion: nothing moves.
    plain = Camera("c", "pinhole", camera.matrix, np.zeros(5), np.eye(3), np.zeros(3), (640, 480))
    extent = distortion_extent(plain, near_axis)
    assert extent.corner_shift_px == pytest.approx(0, abs=1e-9) and not extent.folds
    assert not extent.extrapolates


# --------------------------------------------------------------------------- hand labels

TARGET = """name = "wall"
[points]
A = [0.0, 0.0]
B = [0.9, 0.0]
C = [1.5, 0.1]
D = [1.4, 0.8]
E = [0.7, 0.9]
F = [0.0, 0.7]
G = [0.4, 0.4]
H = [1.1, 0.45]
"""


def write_labels(path, target, camera, poses, rng, drop=None, extra=()):
    lines = ["image,point,x,y"]
    for i, pose in enumerate(poses):
        uv = project_board(target, camera, pose) + rng.normal(0, 0.15, (target.n_points, 2))
        for name, (u, v) in zip(target.names, uv, strict=True):
            if drop and (i, name) in drop:
                continue
            lines.append(f"img{i:02d}.png,{name},{u:.3f},{v:.3f}")
    lines += list(extra)
    path.write_text("\n".join(lines) + "\n")


def target_poses(target, camera, n, rng):
    from wildmotion.model.geometry import rotation_about

    poses = []
    centre = np.array([0.75, 0.45, 0.0])
    while len(poses) < n:
        axis = rng.normal(size=2)
        rot = rotation_about([axis[0], axis[1], 0], np.radians(rng.uniform(15, 40)))
        t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(2.2, 3.2)])
        pose = BoardPose(rot, t - rot @ centre)
        uv = project_board(target, camera, pose)
        if np.all((uv > 5) & (uv < [635, 475])):
            poses.append(pose)
    return poses


def test_hand_labelled_target(tmp_path):
    (tmp_path / "target.toml").write_text(TARGET)
    target = read_target(tmp_path / "target.toml")
    truth = CAMERAS["pinhole"]
    rng = np.random.default_rng(8)
    poses = target_poses(target, truth, 14, rng)
    # One image with only three labels: reported, not used.
    drop = {(5, n) for n in "DEFGH"}
    write_labels(tmp_path / "labels.csv", target, truth, poses, rng, drop=drop)
    dets = read_target_labels(tmp_path / "labels.csv", target, image_size=(640, 480))
    assert "img05.png" in dets.failed and "3 labelled points" in dets.failed["img05.png"]
    assert len(dets.views) == 13
    est, report = calibrate_intrinsics(dets, "pinhole")
    assert_recovered(est, truth, report)


def test_labels_naming_unknown_points(tmp_path):
    (tmp_path / "target.toml").write_text(TARGET)
    target = read_target(tmp_path / "target.toml")
    rng = np.random.default_rng(9)
    poses = target_poses(target, CAMERAS["pinhole"], 3, rng)
    extra = ["img00.png,Z,10,20", "img01.png,corner_9,11,21"]
    write_labels(tmp_path / "labels.csv", target, CAMERAS["pinhole"], poses, rng, extra=extra)
    with pytest.raises(CalibrationError, match="does not have") as info:
        read_target_labels(tmp_path / "labels.csv", target, image_size=(640, 480))
    assert "'Z'" in str(info.value) and "'corner_9'" in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("img,pt,u,v\na.png,A,1,2\n", "columns image, point, x, y"),
        ("image,point,x,y\na.png,A,1,2\na.png,A,3,4\n", "labelled twice"),
        ("image,point,x,y\na.png,A,one,2\n", "must be numbers"),
    ],
)
def test_malformed_labels(tmp_path, text, message):
    (tmp_path / "target.toml").write_text(TARGET)
    (tmp_path / "labels.csv").write_text(text)
    with pytest.raises(CalibrationError, match=message):
        target = read_target(tmp_path / "target.toml")
        read_target_labels(tmp_path / "labels.csv", target, (640, 480))


def test_labelled_image_sizes_come_from_the_images(tmp_path):
    (tmp_path / "target.toml").write_text(TARGET)
    target = read_target(tmp_path / "target.toml")
    rows = ["image,point,x,y"] + [
        f"{im},{p},{10 + i},{20 + 3 * i}" for im in ("a.png", "b.png") for i, p in enumerate("ABCD")
    ]
    (tmp_path / "labels.csv").write_text("\n".join(rows) + "\n")
    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "a.png"), np.zeros((480, 640), np.uint8))
    with pytest.raises(CalibrationError, match="not found"):
        read_target_labels(tmp_path / "labels.csv", target, images=images)
    cv2.imwrite(str(images / "b.png"), np.zeros((500, 640), np.uint8))
    with pytest.raises(CalibrationError, match="inconsistent image sizes"):
        read_target_labels(tmp_path / "labels.csv", target, images=images)
    cv2.imwrite(str(images / "b.png"), np.zeros((480, 640), np.uint8))
    labels = read_target_labels(tmp_path / "labels.csv", target, images=images)
    assert labels.image_size == (640, 480)
    with pytest.raises(CalibrationError, match="image size is unknown"):
        read_target_labels(tmp_path / "labels.csv", target)

from __future__ import annotations

import numpy as np
import pytest

from wildmotion.calibration import detect_board, parse_board
from wildmotion.calibration.render import (
    BoardPose,
    board_in_camera,
    board_visible,
    project_board,
    random_board_poses,
    random_world_board_poses,
    render_board,
    synthetic_rig,
)
from wildmotion.model.cameras import Camera

PINHOLE = Camera(
    "p",
    "pinhole",
    [[700, 0, 330], [0, 705, 235], [0, 0, 1]],
    [-0.25, 0.08, 0.001, -0.0005, 0.0],
    np.eye(3),
    np.zeros(3),
    (640, 480),
)
FISHEYE = Camera(
    "f",
    "fisheye",
    [[300, 0, 322], [0, 301, 238], [0, 0, 1]],
    [0.05, -0.02, 0.01, -0.002],
    np.eye(3),
    np.zeros(3),
    (640, 480),
)


@pytest.mark.parametrize("camera", [PINHOLE, FISHEYE], ids=["pinhole", "fisheye"])
@pytest.mark.parametrize("spec", ["checkerboard:9x6:0.04", "charuco:7x5:0.04:0.03:DICT_4X4_50"])
def test_rendered_corners_are_where_the_camera_projects_them(camera, spec):
    board = parse_board(spec)
    rng = np.random.default_rng(2)
    tex = board.texture()
    for pose in random_board_poses(board, camera, 3, rng):
        assert board_visible(board, camera, pose)
        image = render_board(board, camera, pose, texture=tex, rng=rng)
        assert image.shape == (480, 640) and image.dtype == np.uint8
        found = detect_board(image, board)
        assert not isinstance(found, str), found
        truth = project_board(board, camera, pose)[found.ids]
        err = np.linalg.norm(found.image_points - truth, axis=1)
        # Checkerboard corners are found more precisely than ChArUco ones.
        rms_limit, max_limit = (0.2, 0.6) if board.kind == "checkerboard" else (0.3, 1.0)
        assert np.sqrt(np.mean(err**2)) < rms_limit
        assert err.max() < max_limit


@pytest.mark.parametrize("roll_deg", [0, 90, 180, 270])
def test_checkerboard_corner_order_is_canonical(roll_deg):
    import cv2

    board = parse_board("checkerboard:9x6:0.04")
    rot = cv2.Rodrigues(np.array([0.3, 0.2, np.radians(roll_deg)]))[0]
    pose = BoardPose(rot, np.array([0, 0, 0.75]) - rot @ np.array([0.16, 0.1, 0]))
    image = render_board(board, PINHOLE, pose, rng=np.random.default_rng(0))
    found = detect_board(image, board)
    assert not isinstance(found, str)
    np.testing.assert_allclose(found.image_points, project_board(board, PINHOLE, pose), atol=0.5)


def test_board_seen_from_behind_is_blank():
    board = parse_board("checkerboard:9x6:0.04")
    flip = np.diag([1.0, -1.0, -1.0])
    pose = BoardPose(flip, np.array([0, 0, 0.75]) - flip @ np.array([0.16, 0.1, 0]))
    assert not board_visible(board, PINHOLE, pose)
    image = render_board(board, PINHOLE, pose, noise_sigma=0)
    assert isinstance(detect_board(image, board), str)


def test_synthetic_rig_and_world_poses():
    board = parse_board("checkerboard:9x6:0.05")
    rng = np.random.default_rng(0)
    rig = synthetic_rig(4, rng=rng)
    assert rig.names == ["cam1", "cam2", "cam3", "cam4"]
    for cam in rig.cameras:
        np.testing.assert_allclose(cam.rotation @ cam.rotation.T, np.eye(3), atol=1e-12)
        assert cam.center[2] > 0.2
    poses = random_world_board_poses(board, rig, 5, rng)
    for pose in poses:
        seen = [
            board_visible(board, c, board_in_camera(c, pose), max_obliquity_deg=60)
            for c in rig.cameras
        ]
        assert sum(seen) >= 2

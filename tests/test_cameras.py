from __future__ import annotations

import casadi as ca
import cv2
import numpy as np
import pytest

from wildmotion.model.cameras import (
    LENSES,
    Camera,
    CameraRig,
    lens_for,
    normalised_to_pixels,
    project_xyz,
    undistort,
)


def random_camera(rng: np.random.Generator, model: str) -> Camera:
    rvec = rng.normal(size=3)
    rotation, _ = cv2.Rodrigues(rvec)
    f = rng.uniform(500, 3000)
    matrix = [
        [f, 0, rng.uniform(300, 1000)],
        [0, f * rng.uniform(0.95, 1.05), rng.uniform(200, 600)],
        [0, 0, 1],
    ]
    if model == "pinhole":
        distortion = rng.normal(scale=[0.1, 0.05, 1e-3, 1e-3, 0.01])
    else:
        distortion = rng.normal(scale=[0.1, 0.05, 0.01, 1e-3])
    return Camera(
        name="cam",
        model=model,
        matrix=np.array(matrix),
        distortion=distortion,
        rotation=rotation,
        translation=rng.normal(size=3),
        image_size=(1920, 1080),
    )


def points_in_front(rng: np.random.Generator, camera: Camera, n: int) -> np.ndarray:
    """World points within about 35 degrees of the optical axis, 2-20 m away."""
    depth = rng.uniform(2, 20, size=n)
    xy = rng.uniform(-0.7, 0.7, size=(n, 2)) * depth[:, None]
    cam = np.column_stack([xy, depth])
    return (cam - camera.translation) @ camera.rotation  # R^T (x_cam - t)


def opencv_project(camera: Camera, points: np.ndarray) -> np.ndarray:
    rvec, _ = cv2.Rodrigues(camera.rotation)
    tvec = camera.translation.reshape(3, 1)
    if camera.model == "fisheye":
        out, _ = cv2.fisheye.projectPoints(
            points.reshape(-1, 1, 3), rvec, tvec, camera.matrix, camera.distortion
        )
    else:
        out, _ = cv2.projectPoints(points, rvec, tvec, camera.matrix, camera.distortion)
    return out.reshape(-1, 2)


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_project_matches_opencv(model: str) -> None:
    rng = np.random.default_rng(0 if model == "pinhole" else 1)
    for _ in range(20):
        camera = random_camera(rng, model)
        points = points_in_front(rng, camera, 50)
        np.testing.assert_allclose(
            camera.project(points), opencv_project(camera, points), rtol=0, atol=1e-6
        )


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_casadi_projection_matches_numpy(model: str) -> None:
    rng = np.random.default_rng(2)
    x, y, z = ca.SX.sym("x"), ca.SX.sym("y"), ca.SX.sym("z")
    params = ca.SX.sym("p", 21)
    u, v = project_xyz(x, y, z, params, model)
    project = ca.Function("project", [x, y, z, params], [u, v])
    for _ in range(5):
        camera = random_camera(rng, model)
        points = points_in_front(rng, camera, 20)
        expected = camera.project(points)
        got = np.array([[float(c) for c in project(*p, camera.params())] for p in points])
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got, opencv_project(camera, points), rtol=0, atol=1e-6)


def test_rig_project_shape_and_lookup() -> None:
    rng = np.random.default_rng(3)
    cameras = [random_camera(rng, "pinhole") for _ in range(3)]
    for i, c in enumerate(cameras):
        c.name = f"cam{i + 1}"
    rig = CameraRig(cameras)
    points = rng.normal(size=(4, 5, 3))
    out = rig.project(points)
    assert out.shape == (3, 4, 5, 2)
    np.testing.assert_array_equal(out[1], rig["cam2"].project(points))


def test_depth_along_the_optical_axis() -> None:
    rng = np.random.default_rng(3)
    camera = random_camera(rng, "pinhole")
    points = points_in_front(rng, camera, 20)
    expected = (points @ camera.rotation.T + camera.translation)[:, 2]  # camera-frame z
    np.testing.assert_allclose(camera.depth(points), expected, rtol=1e-12)
    assert (camera.depth(points) >= 2.0).all()
    behind = 2 * camera.center - points  # mirrored through the camera centre
    assert (camera.depth(behind) < 0).all()


def test_project_in_front_and_in_image() -> None:
    rng = np.random.default_rng(4)
    camera = random_camera(rng, "pinhole")
    points = points_in_front(rng, camera, 10)
    behind = 2 * camera.center - points
    uv = camera.project_in_front(np.concatenate([points, behind]))
    np.testing.assert_array_equal(uv[:10], camera.project(points))
    assert np.isnan(uv[10:]).all()
    inside = camera.in_image(
        np.array([[0.0, 0.0], [1919.9, 1079.9], [1920.0, 5.0], [-1, 5], [np.nan, 1]])
    )
    assert inside.tolist() == [True, True, False, False, False]


def test_lens_lookup() -> None:
    assert set(LENSES) == {"pinhole", "fisheye"}
    assert lens_for("fisheye").n_coefficients == 4 and lens_for("pinhole").n_coefficients == 5
    with pytest.raises(ValueError, match="unknown camera model 'kb8'"):
        lens_for("kb8")
    with pytest.raises(ValueError, match="unknown camera model"):
        Camera("c", "kb8", np.eye(3), [], np.eye(3), np.zeros(3), (10, 10))


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_lens_distort_casadi_matches_numpy(model: str) -> None:
    rng = np.random.default_rng(5)
    camera = random_camera(rng, model)
    a, b = rng.uniform(-0.7, 0.7, size=(2, 30))
    a_sym, b_sym = ca.SX.sym("a"), ca.SX.sym("b")
    d_sym = ca.SX.sym("d", camera.lens.n_coefficients)
    coefficients = [d_sym[i] for i in range(camera.lens.n_coefficients)]
    fn = ca.Function(
        "distort", [a_sym, b_sym, d_sym], [*camera.lens.distort(a_sym, b_sym, coefficients)]
    )
    xd, yd = camera.lens.distort(a, b, camera.distortion)
    got = np.array([[float(v) for v in fn(a[i], b[i], camera.distortion)] for i in range(30)])
    np.testing.assert_allclose(got, np.column_stack([xd, yd]), rtol=0, atol=1e-15)
    k = camera.matrix
    np.testing.assert_allclose(
        camera.to_pixels(a, b), np.column_stack([k[0, 0] * xd + k[0, 2], k[1, 1] * yd + k[1, 2]])
    )
    u, v = normalised_to_pixels(a, b, camera.params(), model)
    np.testing.assert_array_equal(np.column_stack([u, v]), camera.to_pixels(a, b))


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
def test_undistort_round_trip(camera: Camera) -> None:
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [640, 480], (2000, 2))
    rays, valid = undistort(camera, uv)
    assert valid.mean() > 0.99
    back = camera.to_pixels(rays[valid, 0], rays[valid, 1])
    np.testing.assert_allclose(back, uv[valid], atol=1e-6)
    points = np.column_stack([rays, np.ones(len(rays))])
    # Same model as Camera.project.
    np.testing.assert_allclose(camera.project(points[valid] * 2.0), uv[valid], atol=1e-6)
    # The grid keeps its shape.
    grid = uv[:12].reshape(3, 4, 2)
    rays_grid, valid_grid = undistort(camera, grid)
    assert rays_grid.shape == (3, 4, 2) and valid_grid.shape == (3, 4)
    np.testing.assert_array_equal(rays_grid.reshape(-1, 2), rays[:12])


@pytest.mark.parametrize("camera", [PINHOLE, FISHEYE], ids=["pinhole", "fisheye"])
def test_undistort_refines_opencv(camera: Camera) -> None:
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [640, 480], (500, 2))
    pts = uv.reshape(-1, 1, 2)
    if camera.model == "fisheye":
        opencv = cv2.fisheye.undistortPoints(pts, camera.matrix, camera.distortion)
    else:
        opencv = cv2.undistortPoints(pts, camera.matrix, camera.distortion)
    opencv = opencv.reshape(-1, 2)
    rays, valid = undistort(camera, uv)
    assert valid.all()
    np.testing.assert_allclose(rays, opencv, atol=1e-4)
    ours = np.linalg.norm(camera.to_pixels(rays[:, 0], rays[:, 1]) - uv, axis=1)
    theirs = np.linalg.norm(camera.to_pixels(opencv[:, 0], opencv[:, 1]) - uv, axis=1)
    assert ours.max() < 1e-8
    assert (ours <= theirs + 1e-9).all()

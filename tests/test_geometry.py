from __future__ import annotations

import casadi as ca
import cv2
import numpy as np
import pytest

from wildmotion.model.geometry import (
    axis_rotation,
    cayley_rotation,
    compose_poses,
    invert_pose,
    look_at,
    nearest_rotation,
    rodrigues,
    rotation_about,
    rotation_angle_deg,
    rotation_vector,
    skew,
)


def test_skew_is_the_cross_product() -> None:
    rng = np.random.default_rng(0)
    v, w = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(skew(v) @ w[..., None], np.cross(v, w)[..., None], atol=1e-15)
    a = ca.SX.sym("a", 3)
    fn = ca.Function("skew", [a], [skew(a)])
    np.testing.assert_array_equal(np.array(fn(v[0])), skew(v[0]))


def test_rodrigues_matches_opencv() -> None:
    rng = np.random.default_rng(1)
    r = rng.normal(size=(20, 3))
    ours = rodrigues(r)
    for i in range(20):
        np.testing.assert_allclose(ours[i], cv2.Rodrigues(r[i])[0], atol=1e-12)
        np.testing.assert_allclose(rotation_vector(ours[i]), cv2.Rodrigues(ours[i])[0].ravel())
    np.testing.assert_allclose(rodrigues(np.zeros(3)), np.eye(3))
    tiny = np.array([1e-14, -2e-14, 3e-14])
    np.testing.assert_allclose(rodrigues(tiny), np.eye(3) + skew(tiny), atol=0)


def test_rotation_about_an_axis_of_any_length() -> None:
    rot = rotation_about([0.0, 0.0, 5.0], np.pi / 2)
    np.testing.assert_allclose(rot @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    axis = np.array([1.0, -2.0, 0.5])
    rot = rotation_about(axis, 0.4)
    np.testing.assert_allclose(rot @ axis, axis, atol=1e-15)
    assert rotation_angle_deg(rot, np.eye(3)) == pytest.approx(np.degrees(0.4))


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_axis_rotation_numpy_and_casadi_agree(axis: str) -> None:
    q = ca.SX.sym("q")
    fn = ca.Function("rot", [q], [axis_rotation(axis, q)])
    for angle in (-1.2, 0.0, 0.3, 2.9):
        numeric = axis_rotation(axis, angle)
        np.testing.assert_array_equal(np.array(fn(angle)), numeric)
        unit = np.eye(3)["xyz".index(axis)]
        np.testing.assert_allclose(numeric, rotation_about(unit, angle), atol=1e-15)


def test_cayley_rotation_is_a_rotation() -> None:
    a = np.array([0.1, -0.2, 0.3])
    rot = cayley_rotation(a)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    angle = rotation_angle_deg(rot, np.eye(3))
    assert angle == pytest.approx(np.degrees(2 * np.arctan(np.linalg.norm(a))))
    np.testing.assert_allclose(rot @ a, a, atol=1e-12)  # a is the axis
    np.testing.assert_array_equal(cayley_rotation(np.zeros(3)), np.eye(3))
    sym = ca.MX.sym("a", 3)
    fn = ca.Function("cayley", [sym], [cayley_rotation(sym)])
    np.testing.assert_allclose(np.array(fn(a)), rot, atol=1e-15)


def test_nearest_rotation_of_a_perturbed_rotation() -> None:
    rot = rodrigues(np.array([0.3, 0.1, -0.7]))
    noisy = rot + 1e-3 * np.random.default_rng(2).normal(size=(3, 3))
    near = nearest_rotation(noisy)
    np.testing.assert_allclose(near @ near.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(near) == pytest.approx(1.0)
    assert rotation_angle_deg(near, rot) < 0.2
    np.testing.assert_allclose(nearest_rotation(rot), rot, atol=1e-12)


def test_look_at_points_the_optical_axis_at_the_target() -> None:
    centre, target = np.array([1.0, -4.0, 1.5]), np.array([0.0, 0.0, 0.5])
    rot = look_at(centre, target)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    ahead = rot @ (target - centre)
    np.testing.assert_allclose(ahead[:2], 0.0, atol=1e-12)
    assert ahead[2] > 0
    assert (rot @ [0.0, 0.0, 1.0])[1] < 0  # image y points down, away from world up


def test_pose_inverse_and_composition() -> None:
    rng = np.random.default_rng(3)
    a = (rodrigues(rng.normal(size=3)), rng.normal(size=3))
    b = (rodrigues(rng.normal(size=3)), rng.normal(size=3))
    x = rng.normal(size=3)
    rot, t = compose_poses(a, b)
    np.testing.assert_allclose(rot @ x + t, a[0] @ (b[0] @ x + b[1]) + a[1], atol=1e-12)
    ident = compose_poses(invert_pose(*a), a)
    np.testing.assert_allclose(ident[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(ident[1], 0.0, atol=1e-12)

"""Rotations and rigid poses, written once (numpy; CasADi too where the solvers use them).

A pose is a pair ``(R, t)`` for the map ``x -> R x + t``. Rotation vectors follow OpenCV's
``cv2.Rodrigues`` (axis times angle, radians); Gibbs vectors ``a`` parametrise the Cayley map, a
rotation by ``2 atan(|a|)`` about ``a``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

Pose = tuple[np.ndarray, np.ndarray]


def is_symbolic(*values: Any) -> bool:
    """Whether any of the values is a CasADi expression (``SX`` or ``MX``)."""
    return any(isinstance(v, ca.SX | ca.MX) for v in values)


def skew(v: Any) -> Any:
    """Cross-product matrix ``[v]x`` (so that ``[v]x w = v x w``).

    Parameters
    ----------
    v : numpy.ndarray or casadi.SX or casadi.MX
        ``(..., 3)`` vectors (numpy) or one 3-vector (CasADi).

    Returns
    -------
    numpy.ndarray or casadi.SX or casadi.MX
        ``(..., 3, 3)`` (numpy) or ``3 x 3`` (CasADi).
    """
    if is_symbolic(v):
        return ca.vertcat(
            ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
        )
    v = np.asarray(v, dtype=float)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack(
        [
            np.stack([zero, -z, y], axis=-1),
            np.stack([z, zero, -x], axis=-1),
            np.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (vectorised)."""
    r = np.asarray(rvecs, dtype=float)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    small = theta < 1e-12
    k = skew(r / np.where(small, 1.0, theta))
    th = theta[..., None]
    eye = np.broadcast_to(np.eye(3), k.shape)
    rot = eye + np.sin(th) * k + (1 - np.cos(th)) * (k @ k)
    # First order for tiny angles: I + [r]x.
    return np.where(small[..., None], eye + skew(r), rot)


def rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` of a 3x3 rotation matrix (``cv2.Rodrigues``)."""
    import cv2

    rvec, _ = cv2.Rodrigues(np.asarray(rotation, dtype=float).reshape(3, 3))
    return rvec.ravel()


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix by ``angle`` (rad) about ``axis`` (any length but zero)."""
    axis = np.asarray(axis, dtype=float)
    return rodrigues(axis / np.linalg.norm(axis) * angle)


def axis_rotation(axis: str, angle: Any) -> Any:
    """Active right-handed rotation about a principal axis ``"x"``, ``"y"`` or ``"z"``.

    Parameters
    ----------
    axis : {"x", "y", "z"}
        The axis.
    angle : float or numpy.ndarray or casadi.SX or casadi.MX
        Angle (rad): a number (numpy result) or a CasADi scalar (CasADi result).

    Returns
    -------
    numpy.ndarray or casadi.SX or casadi.MX
        ``3 x 3`` rotation matrix.
    """
    if is_symbolic(angle):
        c, s = ca.cos(angle), ca.sin(angle)
        if axis == "x":
            return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
        if axis == "y":
            return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    c, s = float(np.cos(angle)), float(np.sin(angle))
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def cayley_rotation(a: Any) -> Any:
    """Rotation matrix of a Gibbs vector ``a`` (Cayley map; numpy or CasADi).

    ``R = I + 2 / (1 + a.a) ([a]x + [a]x^2)``: a rotation by ``2 atan(|a|)`` about ``a``.
    """
    if is_symbolic(a):
        s = skew(a)
        return ca.DM.eye(3) + 2.0 / (1 + ca.dot(a, a)) * (s + s @ s)
    a = np.asarray(a, dtype=float)
    s = skew(a)
    return np.eye(3) + 2.0 / (1 + a @ a) * (s + s @ s)


def nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest (Frobenius) to a 3x3 matrix, e.g. a mean of rotations."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    """Angle (degrees) of the rotation ``r1 r2^T``."""
    c = (np.trace(np.asarray(r1) @ np.asarray(r2).T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """World-to-camera rotation of a camera at ``centre`` looking at ``target`` (OpenCV axes).

    The camera looks along its ``+z`` axis, image ``x`` to the right and image ``y`` down, away
    from ``up`` (default world ``z``).
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
    z = np.asarray(target, dtype=float) - np.asarray(centre, dtype=float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def invert_pose(rotation: np.ndarray, translation: np.ndarray) -> Pose:
    """Inverse of ``x -> R x + t``."""
    return rotation.T, -rotation.T @ translation


def compose_poses(outer: Pose, inner: Pose) -> Pose:
    """The pose ``x -> outer(inner(x))``."""
    return outer[0] @ inner[0], outer[0] @ inner[1] + outer[1]


__all__ = [
    "Pose",
    "axis_rotation",
    "cayley_rotation",
    "compose_poses",
    "invert_pose",
    "is_symbolic",
    "look_at",
    "nearest_rotation",
    "rodrigues",
    "rotation_about",
    "rotation_angle_deg",
    "rotation_vector",
    "skew",
]

"""Geometry shared by the calibration tools: lens models, accurate undistortion, rotations.

The lens models are those of :func:`wildmotion.model.cameras.project_xyz` (OpenCV's pinhole
``[k1, k2, p1, p2, k3]`` and fisheye ``[k1, k2, k3, k4]``), written here for intrinsics only
and vectorised over many points.
"""

from __future__ import annotations

import cv2
import numpy as np

from wildmotion.model.cameras import Camera

#: Round-trip tolerance (px) below which an undistorted pixel counts as a valid ray.
RAY_TOLERANCE_PX = 1e-3


def distort(
    model: str, dist: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Apply lens distortion to normalised image coordinates ``(a, b) = (x/z, y/z)``.

    Parameters
    ----------
    model : {"pinhole", "fisheye"}
        Lens model.
    dist : numpy.ndarray
        ``[k1, k2, p1, p2, k3]`` (pinhole) or ``[k1, k2, k3, k4]`` (fisheye).
    a, b : numpy.ndarray
        Normalised coordinates, equal shapes.

    Returns
    -------
    tuple of numpy.ndarray
        Distorted normalised coordinates (multiply by ``fx, fy`` and add ``cx, cy`` for
        pixels).
    """
    d = np.zeros(5)
    given = np.asarray(dist, dtype=float).ravel()[:5]
    d[: given.size] = given
    r2 = a * a + b * b
    if model == "pinhole":
        k1, k2, p1, p2, k3 = d
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        ab2 = 2 * a * b
        return (
            a * radial + p1 * ab2 + p2 * (r2 + 2 * a * a),
            b * radial + p1 * (r2 + 2 * b * b) + p2 * ab2,
        )
    if model == "fisheye":
        k1, k2, k3, k4 = d[:4]
        rr = np.sqrt(r2 + 1e-30)
        theta = np.arctan(rr)
        t2 = theta * theta
        scale = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) / rr
        return a * scale, b * scale
    raise ValueError(f"unknown camera model {model!r}; expected 'pinhole' or 'fisheye'")


def to_pixels(camera: Camera, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pixels ``(..., 2)`` of normalised image coordinates, with the camera's distortion."""
    k = camera.matrix
    xd, yd = distort(camera.model, camera.distortion, a, b)
    return np.stack([k[0, 0] * xd + k[0, 2], k[1, 1] * yd + k[1, 2]], axis=-1)


def project_camera_frame(camera: Camera, points: np.ndarray, min_depth: float = 1e-6) -> np.ndarray:
    """Project points given in the camera frame ``(..., 3)`` to pixels ``(..., 2)``.

    Depths below ``min_depth`` are clamped, so that the result stays finite (an optimiser
    then sees a large residual rather than a NaN).
    """
    p = np.asarray(points, dtype=float)
    z = np.maximum(p[..., 2], min_depth)
    return to_pixels(camera, p[..., 0] / z, p[..., 1] / z)


def undistort(camera: Camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undistort pixels to normalised image coordinates, to full precision.

    Parameters
    ----------
    camera : Camera
        Pinhole or fisheye camera.
    pixels : numpy.ndarray
        ``(..., 2)`` pixel coordinates.

    Returns
    -------
    rays : numpy.ndarray
        ``(..., 2)`` normalised coordinates ``(x/z, y/z)``.
    valid : numpy.ndarray
        ``(...)`` boolean: the ray reprojects onto the pixel within
        :data:`RAY_TOLERANCE_PX` (pixels outside the lens's image circle, or where a strong
        distortion folds over, are not valid).
    """
    uv = np.asarray(pixels, dtype=float)
    k = camera.matrix
    xd = (uv[..., 0] - k[0, 2]) / k[0, 0]
    yd = (uv[..., 1] - k[1, 2]) / k[1, 1]
    with np.errstate(all="ignore"):
        if camera.model == "fisheye":
            a, b = _undistort_fisheye(camera.distortion, xd, yd)
        else:
            a, b = _undistort_pinhole(camera.distortion, xd, yd)
        back = to_pixels(camera, a, b)
        err = np.hypot(back[..., 0] - uv[..., 0], back[..., 1] - uv[..., 1])
    valid = np.isfinite(err) & (err < RAY_TOLERANCE_PX)
    return np.stack([a, b], axis=-1), valid


def _undistort_fisheye(
    dist: np.ndarray, xd: np.ndarray, yd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Invert ``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)`` by Newton's method."""
    k1, k2, k3, k4 = np.asarray(dist, dtype=float)[:4]
    theta_d = np.hypot(xd, yd)
    limit = np.pi / 2 - 1e-6
    theta = np.clip(theta_d, 0.0, limit)
    for _ in range(30):
        t2 = theta * theta
        f = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        step = np.where(np.abs(df) > 1e-12, f / np.where(df == 0, 1.0, df), 0.0)
        theta = np.clip(theta - step, 0.0, limit)
        if float(np.max(np.abs(step), initial=0.0)) < 1e-15:
            break
    scale = np.where(theta_d > 1e-15, np.tan(theta) / np.where(theta_d > 0, theta_d, 1.0), 1.0)
    return xd * scale, yd * scale


def _undistort_pinhole(
    dist: np.ndarray, xd: np.ndarray, yd: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Invert the Brown-Conrady model: OpenCV's iteration, polished by Newton's method."""
    shape = xd.shape
    pts = np.stack([np.ravel(xd), np.ravel(yd)], axis=-1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    start = cv2.undistortPoints(pts, np.eye(3), np.asarray(dist, float), criteria=criteria)
    a = start[:, 0, 0].reshape(shape).astype(float)
    b = start[:, 0, 1].reshape(shape).astype(float)
    h = 1e-7
    for _ in range(6):
        fa, fb = distort("pinhole", dist, a, b)
        ra, rb = fa - xd, fb - yd
        todo = np.isfinite(ra) & np.isfinite(rb) & (np.abs(ra) + np.abs(rb) > 1e-12)
        if not np.any(todo):
            break
        sa, sb, sra, srb = a[todo], b[todo], ra[todo], rb[todo]
        f0a, f0b = fa[todo], fb[todo]
        ja_a, jb_a = distort("pinhole", dist, sa + h, sb)
        ja_b, jb_b = distort("pinhole", dist, sa, sb + h)
        j11, j21 = (ja_a - f0a) / h, (jb_a - f0b) / h
        j12, j22 = (ja_b - f0a) / h, (jb_b - f0b) / h
        det = j11 * j22 - j12 * j21
        ok = np.isfinite(det) & (np.abs(det) > 1e-12)
        safe = np.where(ok, det, 1.0)
        da = np.where(ok, (j22 * sra - j12 * srb) / safe, 0.0)
        db = np.where(ok, (-j21 * sra + j11 * srb) / safe, 0.0)
        small = np.abs(da) + np.abs(db) < 0.5
        a[todo] = sa - np.where(small, da, 0.0)
        b[todo] = sb - np.where(small, db, 0.0)
    return a, b


def rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``(..., 3)`` (vectorised)."""
    r = np.asarray(rvecs, dtype=float)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    small = theta < 1e-12
    axis = r / np.where(small, 1.0, theta)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    skew = np.stack(
        [
            np.stack([zero, -z, y], axis=-1),
            np.stack([z, zero, -x], axis=-1),
            np.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )
    th = theta[..., None]
    eye = np.broadcast_to(np.eye(3), skew.shape)
    rot = eye + np.sin(th) * skew + (1 - np.cos(th)) * (skew @ skew)
    # First order for tiny angles: I + [r]x.
    rx = np.stack(
        [
            np.stack([zero, -r[..., 2], r[..., 1]], axis=-1),
            np.stack([r[..., 2], zero, -r[..., 0]], axis=-1),
            np.stack([-r[..., 1], r[..., 0], zero], axis=-1),
        ],
        axis=-2,
    )
    return np.where(small[..., None], eye + rx, rot)


def rotation_vector(rotation: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` of a 3x3 rotation matrix."""
    rvec, _ = cv2.Rodrigues(np.asarray(rotation, dtype=float).reshape(3, 3))
    return rvec.ravel()


def nearest_rotation(matrix: np.ndarray) -> np.ndarray:
    """The rotation closest (Frobenius) to a 3x3 matrix, e.g. a mean of rotations."""
    u, _, vt = np.linalg.svd(np.asarray(matrix, dtype=float))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    """Angle (degrees) of the rotation ``r1 r2^T``."""
    c = (np.trace(np.asarray(r1) @ np.asarray(r2).T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def cv_message(err: Exception) -> str:
    """The useful part of an OpenCV error message (without the source path)."""
    text = " ".join(str(err).split())
    marker = "error: "
    return text[text.index(marker) + len(marker) :] if marker in text else text


def invert_pose(rotation: np.ndarray, translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``x -> R x + t``."""
    return rotation.T, -rotation.T @ translation


def compose_poses(
    outer: tuple[np.ndarray, np.ndarray], inner: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """The pose ``x -> outer(inner(x))``."""
    return outer[0] @ inner[0], outer[0] @ inner[1] + outer[1]

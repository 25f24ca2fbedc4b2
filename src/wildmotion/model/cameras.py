"""Camera models and projection, written once for numpy and CasADi.

World to camera is ``x_cam = R X_world + t`` (metres); pixels follow OpenCV conventions
(``cv2.projectPoints`` for the pinhole model with distortion ``[k1, k2, p1, p2, k3]``,
``cv2.fisheye.projectPoints`` for the fisheye model with ``[k1, k2, k3, k4]``).

The projection is a function of a flat parameter vector (see :data:`N_CAMERA_PARAMS`), so that
a CasADi solver built once can be reused for any rig with the same camera models.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np

CameraModel = Literal["pinhole", "fisheye"]

#: Layout of the flat camera parameter vector: fx, fy, cx, cy, 5 distortion coefficients
#: (pinhole: k1 k2 p1 p2 k3; fisheye: k1 k2 k3 k4 and an unused 0), R (9, row-major), t (3).
N_CAMERA_PARAMS = 21


@dataclass
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name : str
        Camera name, as in the trial metadata (e.g. ``"cam1"``).
    model : {"pinhole", "fisheye"}
        Lens model.
    matrix : numpy.ndarray
        3x3 intrinsic matrix (zero skew).
    distortion : numpy.ndarray
        ``[k1, k2, p1, p2, k3]`` (pinhole) or ``[k1, k2, k3, k4]`` (fisheye).
    rotation : numpy.ndarray
        3x3 world-to-camera rotation.
    translation : numpy.ndarray
        World-to-camera translation (m).
    image_size : tuple of int
        ``(width, height)`` in pixels.
    """

    name: str
    model: CameraModel
    matrix: np.ndarray
    distortion: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        self.matrix = np.asarray(self.matrix, dtype=float).reshape(3, 3)
        self.rotation = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        self.translation = np.asarray(self.translation, dtype=float).reshape(3)
        n_dist = 5 if self.model == "pinhole" else 4
        dist = np.zeros(n_dist)
        given = np.asarray(self.distortion, dtype=float).ravel()[:n_dist]
        dist[: given.size] = given
        self.distortion = dist
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (m)."""
        return -self.rotation.T @ self.translation

    def depth(self, points: np.ndarray) -> np.ndarray:
        """Depth (m) of world points ``(..., 3)`` along the optical axis; <= 0 behind the camera."""
        return np.asarray(points) @ self.rotation[2] + self.translation[2]

    def params(self) -> np.ndarray:
        """Flat parameter vector used by :func:`project_with_params`."""
        k = self.matrix
        dist = np.zeros(5)
        dist[: self.distortion.size] = self.distortion
        return np.concatenate(
            [[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], dist, self.rotation.ravel(), self.translation]
        )

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points ``(..., 3)`` to pixels ``(..., 2)``."""
        return project_with_params(points, self.params(), self.model)

    def project_in_front(self, points: np.ndarray) -> np.ndarray:
        """:meth:`project`, with NaN pixels for the points not in front of the camera."""
        uv = self.project(points)
        uv[~(self.depth(points) > 0)] = np.nan
        return uv

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Whether pixels ``(..., 2)`` are finite and inside the image (``[0, w) x [0, h)``)."""
        width, height = self.image_size
        u, v = uv[..., 0], uv[..., 1]
        return np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < width) & (v >= 0) & (v < height)


@dataclass
class CameraRig:
    """An ordered set of calibrated cameras sharing one world frame (z up, metres)."""

    cameras: list[Camera] = field(default_factory=list)

    @property
    def names(self) -> list[str]:
        """Camera names in rig order."""
        return [c.name for c in self.cameras]

    @property
    def models(self) -> tuple[str, ...]:
        """Lens model of each camera, in rig order."""
        return tuple(c.model for c in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            return self.cameras[self.names.index(key)]
        return self.cameras[key]

    def params(self) -> np.ndarray:
        """Parameter matrix ``(n_cameras, N_CAMERA_PARAMS)``."""
        return np.stack([c.params() for c in self.cameras])

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points ``(..., 3)`` into every camera: ``(n_cameras, ..., 2)``."""
        return np.stack([c.project(points) for c in self.cameras])


def _is_symbolic(*values: Any) -> bool:
    return any(isinstance(v, ca.SX | ca.MX) for v in values)


def project_xyz(x: Any, y: Any, z: Any, params: Any, model: CameraModel) -> tuple[Any, Any]:
    """Project world coordinates to pixels; works on numpy arrays and CasADi expressions.

    Parameters
    ----------
    x, y, z
        World coordinates (m), numpy arrays of equal shape or CasADi scalars.
    params
        Flat camera parameters, length :data:`N_CAMERA_PARAMS` (numpy or CasADi).
    model : {"pinhole", "fisheye"}
        Lens model.

    Returns
    -------
    u, v
        Pixel coordinates, same type and shape as the inputs.
    """
    fx, fy, cx, cy = params[0], params[1], params[2], params[3]
    d = [params[4 + i] for i in range(5)]
    r = [params[9 + i] for i in range(9)]
    t = [params[18 + i] for i in range(3)]
    xc = r[0] * x + r[1] * y + r[2] * z + t[0]
    yc = r[3] * x + r[4] * y + r[5] * z + t[1]
    zc = r[6] * x + r[7] * y + r[8] * z + t[2]
    a = xc / zc
    b = yc / zc
    r2 = a * a + b * b
    symbolic = _is_symbolic(a, params)
    if model == "pinhole":
        k1, k2, p1, p2, k3 = d
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
        yd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
    elif model == "fisheye":
        k1, k2, k3, k4 = d[:4]
        rr = ca.sqrt(r2 + 1e-30) if symbolic else np.sqrt(r2 + 1e-30)
        theta = ca.atan(rr) if symbolic else np.arctan(rr)
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = theta_d / rr
        xd = a * scale
        yd = b * scale
    else:
        raise ValueError(f"unknown camera model {model!r}; expected 'pinhole' or 'fisheye'")
    return fx * xd + cx, fy * yd + cy


def project_with_params(points: np.ndarray, params: np.ndarray, model: CameraModel) -> np.ndarray:
    """Project world points ``(..., 3)`` to pixels ``(..., 2)`` with numpy."""
    p = np.asarray(points, dtype=float)
    u, v = project_xyz(p[..., 0], p[..., 1], p[..., 2], np.asarray(params, dtype=float), model)
    return np.stack([u, v], axis=-1)


def undistort_pixels(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """Map pixels ``(n, 2)`` to normalised image coordinates ``(n, 2)`` (OpenCV undistortion)."""
    import cv2

    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    if camera.model == "fisheye":
        out = cv2.fisheye.undistortPoints(pts, camera.matrix, camera.distortion)
    else:
        out = cv2.undistortPoints(pts, camera.matrix, camera.distortion)
    return out.reshape(-1, 2)

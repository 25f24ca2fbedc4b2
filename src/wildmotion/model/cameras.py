"""Camera models and projection, written once for numpy and CasADi.

World to camera is ``x_cam = R X_world + t`` (metres); pixels follow OpenCV conventions
(``cv2.projectPoints`` for the pinhole model with distortion ``[k1, k2, p1, p2, k3]``,
``cv2.fisheye.projectPoints`` for the fisheye model with ``[k1, k2, k3, k4]``).

Each lens model is one :class:`Lens` (:data:`LENSES`): its distortion of normalised image
coordinates, for numpy arrays and CasADi expressions alike, and the inverse. The projection is a
function of a flat parameter vector (see :data:`N_CAMERA_PARAMS`), so that a CasADi solver
built once can be reused for any rig with the same camera models.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np

from wildmotion.model.geometry import is_symbolic

CameraModel = Literal["pinhole", "fisheye"]

#: Layout of the flat camera parameter vector: fx, fy, cx, cy, 5 distortion coefficients
#: (pinhole: k1 k2 p1 p2 k3; fisheye: k1 k2 k3 k4 and an unused 0), R (9, row-major), t (3).
N_CAMERA_PARAMS = 21

#: Round-trip tolerance (px) below which an undistorted pixel counts as a valid ray.
RAY_TOLERANCE_PX = 1e-3


class Lens(ABC):
    """A lens model: distortion of normalised image coordinates ``(a, b) = (x/z, y/z)``.

    A lens holds no coefficients; they are passed in (numbers or CasADi expressions), so that
    one formula serves numpy and the solvers.
    """

    #: Model name, as in :attr:`Camera.model`.
    name: ClassVar[str]
    #: Number of distortion coefficients.
    n_coefficients: ClassVar[int]

    @abstractmethod
    def distort(self, a: Any, b: Any, coefficients: Sequence[Any]) -> tuple[Any, Any]:
        """Distorted normalised coordinates of ``(a, b)`` (numpy arrays or CasADi).

        Parameters
        ----------
        a, b
            Normalised image coordinates, numpy arrays of equal shape or CasADi expressions.
        coefficients
            The distortion coefficients (at least :attr:`n_coefficients`; more are ignored).

        Returns
        -------
        tuple
            Distorted normalised coordinates (multiply by ``fx, fy`` and add ``cx, cy`` for
            pixels).
        """

    @abstractmethod
    def undistort(
        self, xd: np.ndarray, yd: np.ndarray, coefficients: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Normalised coordinates ``(a, b)`` whose :meth:`distort` is ``(xd, yd)`` (numpy).

        To full precision; where there is no such point (outside a fisheye's image circle) or
        several (a strong distortion folds over), the result does not round-trip.
        """


class PinholeLens(Lens):
    """OpenCV's pinhole (Brown-Conrady) lens, ``[k1, k2, p1, p2, k3]``."""

    name = "pinhole"
    n_coefficients = 5

    def distort(self, a: Any, b: Any, coefficients: Sequence[Any]) -> tuple[Any, Any]:
        """Radial and tangential distortion of ``(a, b)`` (see :meth:`Lens.distort`)."""
        k1, k2, p1, p2, k3 = (coefficients[i] for i in range(5))
        r2 = a * a + b * b
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
        yd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
        return xd, yd

    def undistort(
        self, xd: np.ndarray, yd: np.ndarray, coefficients: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """OpenCV's iteration to convergence, polished by Newton's method."""
        import cv2

        dist = np.asarray(coefficients, dtype=float)
        shape = xd.shape
        pts = np.stack([np.ravel(xd), np.ravel(yd)], axis=-1).reshape(-1, 1, 2)
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        start = cv2.undistortPoints(pts, np.eye(3), dist, criteria=criteria)
        a = start[:, 0, 0].reshape(shape).astype(float)
        b = start[:, 0, 1].reshape(shape).astype(float)
        h = 1e-7
        for _ in range(6):
            fa, fb = self.distort(a, b, dist)
            ra, rb = fa - xd, fb - yd
            todo = np.isfinite(ra) & np.isfinite(rb) & (np.abs(ra) + np.abs(rb) > 1e-12)
            if not np.any(todo):
                break
            sa, sb, sra, srb = a[todo], b[todo], ra[todo], rb[todo]
            f0a, f0b = fa[todo], fb[todo]
            ja_a, jb_a = self.distort(sa + h, sb, dist)
            ja_b, jb_b = self.distort(sa, sb + h, dist)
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


class FisheyeLens(Lens):
    """OpenCV's fisheye lens, ``theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8)``."""

    name = "fisheye"
    n_coefficients = 4

    def distort(self, a: Any, b: Any, coefficients: Sequence[Any]) -> tuple[Any, Any]:
        """Polynomial in the angle of incidence (see :meth:`Lens.distort`)."""
        k1, k2, k3, k4 = (coefficients[i] for i in range(4))
        r2 = a * a + b * b
        symbolic = is_symbolic(a, b, k1, k2, k3, k4)
        rr = ca.sqrt(r2 + 1e-30) if symbolic else np.sqrt(r2 + 1e-30)
        theta = ca.atan(rr) if symbolic else np.arctan(rr)
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
        scale = theta_d / rr
        return a * scale, b * scale

    def undistort(
        self, xd: np.ndarray, yd: np.ndarray, coefficients: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Newton's method on the angle of incidence, kept within ``[0, pi/2)``."""
        k1, k2, k3, k4 = np.asarray(coefficients, dtype=float)[:4]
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
        positive = np.where(theta_d > 0, theta_d, 1.0)
        scale = np.where(theta_d > 1e-15, np.tan(theta) / positive, 1.0)
        return xd * scale, yd * scale


#: The lens of each camera model.
LENSES: dict[str, Lens] = {lens.name: lens for lens in (PinholeLens(), FisheyeLens())}


def lens_for(model: str) -> Lens:
    """The :class:`Lens` of a camera model.

    Raises
    ------
    ValueError
        If the model is neither ``"pinhole"`` nor ``"fisheye"``.
    """
    try:
        return LENSES[model]
    except KeyError:
        expected = " or ".join(repr(name) for name in LENSES)
        raise ValueError(f"unknown camera model {model!r}; expected {expected}") from None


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
        n_dist = lens_for(self.model).n_coefficients
        dist = np.zeros(n_dist)
        given = np.asarray(self.distortion, dtype=float).ravel()[:n_dist]
        dist[: given.size] = given
        self.distortion = dist
        self.image_size = (int(self.image_size[0]), int(self.image_size[1]))

    @property
    def lens(self) -> Lens:
        """The camera's :class:`Lens`."""
        return lens_for(self.model)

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

    def to_pixels(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Pixels ``(..., 2)`` of normalised image coordinates ``(a, b) = (x/z, y/z)``."""
        return np.stack(normalised_to_pixels(a, b, self.params(), self.model), axis=-1)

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
    r = [params[9 + i] for i in range(9)]
    t = [params[18 + i] for i in range(3)]
    xc = r[0] * x + r[1] * y + r[2] * z + t[0]
    yc = r[3] * x + r[4] * y + r[5] * z + t[1]
    zc = r[6] * x + r[7] * y + r[8] * z + t[2]
    return normalised_to_pixels(xc / zc, yc / zc, params, model)


def normalised_to_pixels(a: Any, b: Any, params: Any, model: CameraModel) -> tuple[Any, Any]:
    """Pixels of normalised image coordinates ``(a, b) = (x/z, y/z)`` (numpy or CasADi).

    The lens's distortion (:meth:`Lens.distort`), then the focal lengths and principal point;
    ``params`` is the flat vector of :func:`project_xyz` (its pose is not used).
    """
    fx, fy, cx, cy = params[0], params[1], params[2], params[3]
    xd, yd = lens_for(model).distort(a, b, [params[4 + i] for i in range(5)])
    return fx * xd + cx, fy * yd + cy


def project_with_params(points: np.ndarray, params: np.ndarray, model: CameraModel) -> np.ndarray:
    """Project world points ``(..., 3)`` to pixels ``(..., 2)`` with numpy."""
    p = np.asarray(points, dtype=float)
    u, v = project_xyz(p[..., 0], p[..., 1], p[..., 2], np.asarray(params, dtype=float), model)
    return np.stack([u, v], axis=-1)


def undistort(camera: Camera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undistort pixels to normalised image coordinates ``(x/z, y/z)``, to full precision.

    Parameters
    ----------
    camera : Camera
        Pinhole or fisheye camera.
    pixels : numpy.ndarray
        ``(..., 2)`` pixel coordinates.

    Returns
    -------
    rays : numpy.ndarray
        ``(..., 2)`` normalised coordinates.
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
        a, b = camera.lens.undistort(xd, yd, camera.distortion)
        back = camera.to_pixels(a, b)
        err = np.hypot(back[..., 0] - uv[..., 0], back[..., 1] - uv[..., 1])
    return np.stack([a, b], axis=-1), np.isfinite(err) & (err < RAY_TOLERANCE_PX)

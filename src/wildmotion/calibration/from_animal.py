"""Recover camera poses (and focal lengths) from the animal itself.

Given a trial in which some cameras are calibrated (the *known* cameras) and others are not
(the *unknown* cameras, e.g. far-side cameras that never saw a board), the animal's keypoints
serve as the calibration object:

1. every keypoint of every frame is triangulated robustly from the known cameras only
   (:func:`wildmotion.estimation.initialise.triangulate`);
2. each unknown camera is placed by ``cv2.solvePnPRansac`` on its detections of those points,
   undistorted with the camera's own intrinsics (pinhole or fisheye); the pose given for it in a
   calibration file, if any, is not used;
3. the unknown cameras' poses (and optionally their focal lengths) and the 3D keypoints are
   refined together by a robust bundle adjustment, with the known cameras fixed, so that the
   world frame and scale are theirs: ``soft_l1``, ``huber`` or ``cauchy`` loss (scipy's
   definitions) with a pixel scale, a sparse Jacobian, and Levenberg-Marquardt steps solved
   directly (``scipy.sparse.linalg.splu``). Observations far above their camera's median
   residual are dropped and the problem solved again. An optional prior keeps the path of the
   per-frame centroid of the keypoints near a straight line (a straight run).

The report gives per camera the reprojection errors, inlier counts and approximate
(Gauss-Newton) standard deviations of the orientation and position. With detections of
DeepLabCut quality (errors of several pixels) and an animal that covers a narrow band of the
image, a rotation of the camera about the animal traded against a shift of its position is
weakly determined: check these standard deviations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csc_matrix, csr_matrix, diags
from scipy.sparse.linalg import splu

from wildmotion.calibration.geometry import cv_message
from wildmotion.errors import CalibrationError
from wildmotion.estimation.initialise import triangulate
from wildmotion.model.cameras import Camera, CameraRig, undistort
from wildmotion.model.geometry import rodrigues, rotation_angle_deg, rotation_vector

#: Robust losses accepted by :func:`recover_cameras`.
LOSSES = ("soft_l1", "huber", "cauchy", "linear")

#: Outlier rejection stops once fewer than this fraction of the observations change.
STABLE_FRACTION = 0.002

#: Smallest ratio of the second to the first singular value of the centred 3D points seen by
#: an unknown camera; below it the points are (nearly) collinear and the pose is undetermined.
MIN_SPREAD_RATIO = 1e-3


@dataclass
class RecoveredCamera:
    """How one unknown camera was recovered.

    Attributes
    ----------
    name : str
        Camera name.
    correspondences : int
        Keypoint-frames detected by this camera and triangulated from the known cameras.
    pnp_inliers : int
        Correspondences within the RANSAC threshold of the ``solvePnPRansac`` pose.
    initial_median_px : float
        Median reprojection error (px) of the correspondences at the initial pose (PnP, then
        a robust refinement on the fixed triangulated points), before the joint adjustment.
    observations : int
        Detections of this camera in the bundle adjustment (of its anchored 3D points).
    inliers, outliers : int
        Of these, those kept and those rejected in the last round.
    rms_px, median_px, p90_px : float
        RMS, median and 90th percentile of the inlier reprojection errors (px).
    focal_px : float
        Focal length ``fx`` (px) of the result.
    initial_focal_px : float
        Focal length ``fx`` (px) it started from.
    rotation_sd_deg, position_sd_m : float
        Approximate (Gauss-Newton) standard deviations of its orientation (degrees) and of its
        centre (m, root of the trace of the covariance); NaN where not computed.
    focal_sd_px : float
        Approximate standard deviation of ``fx`` (px) with ``estimate_focal``, else NaN.
    """

    name: str
    correspondences: int
    pnp_inliers: int
    initial_median_px: float
    observations: int = 0
    inliers: int = 0
    outliers: int = 0
    rms_px: float = float("nan")
    median_px: float = float("nan")
    p90_px: float = float("nan")
    focal_px: float = float("nan")
    initial_focal_px: float = float("nan")
    rotation_sd_deg: float = float("nan")
    position_sd_m: float = float("nan")
    focal_sd_px: float = float("nan")


@dataclass
class FromAnimalReport:
    """Outcome of :func:`recover_cameras`.

    Attributes
    ----------
    cameras : dict of str to RecoveredCamera
        Per unknown camera, in the order asked for.
    known : list of str
        The fixed cameras.
    known_median_px : dict of str to float
        Median inlier reprojection error (px) of each known camera at the solution.
    n_points : int
        3D keypoints (keypoint-frames) estimated in the last round.
    n_triangulated : int
        Keypoint-frames triangulated from the known cameras.
    rounds : int
        Solve-and-reject rounds run.
    nfev, njev : int
        Cost and Jacobian evaluations, summed over the rounds.
    iterations : list of int
        Levenberg-Marquardt iterations of each round.
    converged : bool
        The last solve stopped on a tolerance (not on its iteration limit).
    message : str
        The last solver message.
    estimate_focal, straight_line_prior : bool
        The options used.
    line_rms_m : float or None
        With the straight-line prior: RMS distance (m) of the frame centroids from the line.
    line_direction : numpy.ndarray or None
        With the straight-line prior: unit direction of the line (world frame).
    points : numpy.ndarray or None
        ``(N, M, 3)`` the adjusted 3D keypoints (m), NaN where not estimated.
    """

    cameras: dict[str, RecoveredCamera]
    known: list[str]
    known_median_px: dict[str, float] = field(default_factory=dict)
    n_points: int = 0
    n_triangulated: int = 0
    rounds: int = 0
    nfev: int = 0
    njev: int = 0
    iterations: list[int] = field(default_factory=list)
    converged: bool = False
    message: str = ""
    estimate_focal: bool = False
    straight_line_prior: bool = False
    line_rms_m: float | None = None
    line_direction: np.ndarray | None = None
    points: np.ndarray | None = None

    def lines(self) -> list[str]:
        """A short human-readable summary."""
        out = [
            f"known cameras {', '.join(self.known)} fixed; {self.n_triangulated} keypoint-frames "
            f"triangulated, {self.n_points} adjusted; {self.rounds} rounds, "
            f"{sum(self.iterations)} iterations {self.iterations} "
            f"({'converged' if self.converged else 'stopped: ' + self.message})"
        ]
        for c in self.cameras.values():
            focal = f", fx {c.focal_px:.1f} px (from {c.initial_focal_px:.1f})"
            out.append(
                f"{c.name}: {c.correspondences} correspondences, PnP {c.pnp_inliers} inliers "
                f"(median {c.initial_median_px:.2f} px); adjusted {c.inliers}/{c.observations} "
                f"inliers, median {c.median_px:.2f} px, RMS {c.rms_px:.2f} px"
                + (focal if self.estimate_focal else "")
                + f"; sd {c.rotation_sd_deg:.3f} deg, {c.position_sd_m:.3f} m"
            )
        if self.line_rms_m is not None:
            out.append(f"straight-line prior: centroid RMS distance {self.line_rms_m:.3f} m")
        return out


# --------------------------------------------------------------------------- helpers


def pose_difference(camera: Camera, reference: Camera) -> tuple[float, float]:
    """Orientation and position difference between two cameras.

    Parameters
    ----------
    camera, reference : Camera
        The two cameras.

    Returns
    -------
    tuple of float
        The angle (degrees) of the relative rotation and the distance (m) between the camera
        centres.
    """
    angle = rotation_angle_deg(camera.rotation, reference.rotation)
    return angle, float(np.linalg.norm(camera.center - reference.center))


def _usable(
    camera: Camera, uv: np.ndarray, likelihood: np.ndarray, threshold: float, border_px: float
) -> np.ndarray:
    """Detections above the threshold, finite and at least ``border_px`` inside the image.

    DeepLabCut puts body parts outside the image a few pixels inside its border, often with a
    high confidence; such detections are not used.
    """
    width, height = camera.image_size
    u, v = uv[..., 0], uv[..., 1]
    with np.errstate(invalid="ignore"):
        return (
            (likelihood > threshold)
            & np.isfinite(uv).all(axis=-1)
            & (u >= border_px)
            & (u <= width - 1 - border_px)
            & (v >= border_px)
            & (v <= height - 1 - border_px)
        )


def _pnp(
    camera: Camera,
    points: np.ndarray,
    uv: np.ndarray,
    ransac_px: float,
    min_correspondences: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-to-camera pose of one camera from 3D-2D correspondences, by RANSAC PnP.

    Returns the rotation vector, the translation and the inlier mask.
    """
    rays, inside = undistort(camera, uv)
    if inside.sum() < min_correspondences:
        raise CalibrationError(
            f"{camera.name}: only {int(inside.sum())} of {len(uv)} detections can be undistorted "
            f"with its intrinsics (at least {min_correspondences} needed); check its lens model "
            "and distortion"
        )
    obj = np.ascontiguousarray(points[inside], dtype=np.float64)
    img = np.ascontiguousarray(rays[inside], dtype=np.float64)
    threshold = ransac_px / float(camera.matrix[0, 0])
    try:
        ok, rvec, tvec, idx = cv2.solvePnPRansac(
            obj,
            img,
            np.eye(3),
            None,
            iterationsCount=2000,
            reprojectionError=threshold,
            confidence=0.9999,
            flags=cv2.SOLVEPNP_SQPNP,
        )
    except cv2.error as err:
        raise CalibrationError(f"{camera.name}: PnP failed: {cv_message(err)}") from err
    n_in = 0 if idx is None else len(idx)
    if not ok or n_in < min_correspondences:
        raise CalibrationError(
            f"{camera.name}: PnP found no pose that fits at least {min_correspondences} of its "
            f"{len(obj)} correspondences within {ransac_px:g} px ({n_in} inliers); degenerate "
            "geometry or inconsistent detections"
        )
    sel = idx.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[sel], img[sel], np.eye(3), None, rvec, tvec)
    rvec, tvec = rvec.ravel().astype(float), tvec.ravel().astype(float)
    # Inliers again at the refined pose, among all correspondences.
    pc = points @ rodrigues(rvec).T + tvec
    err = np.linalg.norm(_pixels(camera, pc, float(camera.matrix[0, 0])) - uv, axis=1)
    inlier = (err < ransac_px) & (pc[:, 2] > 0)
    if inlier.sum() < min_correspondences:
        raise CalibrationError(
            f"{camera.name}: the PnP pose fits only {int(inlier.sum())} correspondences within "
            f"{ransac_px:g} px (at least {min_correspondences} needed); degenerate geometry or "
            "inconsistent detections"
        )
    return rvec, tvec, inlier


def _refine_pose(
    camera: Camera,
    points: np.ndarray,
    uv: np.ndarray,
    rvec: np.ndarray,
    tvec: np.ndarray,
    loss: str,
    f_scale: float,
    outlier_factor: float,
    outlier_floor_px: float,
    rounds: int = 4,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust pose-only refinement of one camera on fixed 3D points, rejecting outliers.

    Returns the rotation vector, the translation and the per-correspondence error (px).
    """
    fx = float(camera.matrix[0, 0])

    def errors(p: np.ndarray, sel: np.ndarray | slice) -> np.ndarray:
        pc = points[sel] @ rodrigues(p[:3]).T + p[3:]
        return _pixels(camera, pc, fx) - uv[sel]

    p = np.concatenate([rvec, tvec])
    err = np.linalg.norm(errors(p, slice(None)), axis=1)
    keep = err <= max(outlier_factor * float(np.median(err)), outlier_floor_px)
    for _ in range(rounds):
        if keep.sum() < 6:
            break
        sol = least_squares(
            lambda q, sel=keep: errors(q, sel).ravel(),
            p,
            loss=loss,
            f_scale=f_scale,
            x_scale="jac",
            max_nfev=200,
        )
        p = sol.x
        err = np.linalg.norm(errors(p, slice(None)), axis=1)
        new_keep = err <= max(outlier_factor * float(np.median(err[keep])), outlier_floor_px)
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return p[:3].copy(), p[3:].copy(), err


def _pixels(camera: Camera, pc: np.ndarray, fx: float, min_depth: float = 1e-3) -> np.ndarray:
    """Pixels of camera-frame points, with the focal length ``fx`` (aspect ratio kept)."""
    k = camera.matrix
    z = np.maximum(pc[..., 2], min_depth)
    xd, yd = camera.lens.distort(pc[..., 0] / z, pc[..., 1] / z, camera.distortion)
    fy = fx * k[1, 1] / k[0, 0]
    return np.stack([fx * xd + k[0, 2], fy * yd + k[1, 2]], axis=-1)


def _orthonormal_basis(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to ``direction`` and to each other."""
    d = direction / np.linalg.norm(direction)
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


# --------------------------------------------------------------------------- the problem


@dataclass
class _Joint:
    """Bundle adjustment of unknown camera poses (+ focal) and 3D points, known cameras fixed."""

    cameras: list[Camera]  # every camera of the rig, rig order
    moving: list[int]  # rig indices of the unknown cameras
    focal0: np.ndarray  # (n_moving,) starting fx
    estimate_focal: bool
    cam_index: np.ndarray  # (m,) rig index of each observation
    point_index: np.ndarray  # (m,) point of each observation
    image_points: np.ndarray  # (m, 2)
    n_points: int
    point_frame: np.ndarray  # (n_points,) frame of each point
    line: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None  # o0, d0, e1, e2
    line_weight: float = 0.0  # residual per metre of centroid offset

    @property
    def block(self) -> int:
        return 7 if self.estimate_focal else 6

    @property
    def n_cam_params(self) -> int:
        return self.block * len(self.moving)

    @property
    def n_line_params(self) -> int:
        return 0 if self.line is None else 4

    @property
    def n_params(self) -> int:
        return self.n_cam_params + 3 * self.n_points + self.n_line_params

    def pack(self, rvecs: np.ndarray, tvecs: np.ndarray, points: np.ndarray) -> np.ndarray:
        cams = np.hstack([rvecs, tvecs] + ([np.zeros((len(rvecs), 1))] * self.estimate_focal))
        return np.concatenate([cams.ravel(), points.ravel(), np.zeros(self.n_line_params)])

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cams = x[: self.n_cam_params].reshape(len(self.moving), self.block)
        focal = self.focal0 * (np.exp(cams[:, 6]) if self.estimate_focal else 1.0)
        start = self.n_cam_params
        points = x[start : start + 3 * self.n_points].reshape(-1, 3)
        return cams[:, :3], cams[:, 3:6], focal, points

    def line_of(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert self.line is not None
        o0, d0, e1, e2 = self.line
        a1, a2, b1, b2 = x[self.n_params - 4 :]
        d = d0 + b1 * e1 + b2 * e2
        return o0 + a1 * e1 + a2 * e2, d / np.linalg.norm(d)

    def centroids(self, points: np.ndarray) -> np.ndarray:
        frames, inverse = np.unique(self.point_frame, return_inverse=True)
        sums = np.zeros((frames.size, 3))
        np.add.at(sums, inverse, points)
        return sums / np.bincount(inverse)[:, None]

    def line_offsets(self, x: np.ndarray) -> np.ndarray:
        """Offsets (m) of each frame's centroid from the line, ``(frames, 3)``."""
        points = self.unpack(x)[3]
        c = self.centroids(points)
        o, d = self.line_of(x)
        rel = c - o
        return rel - np.outer(rel @ d, d)

    def __post_init__(self) -> None:
        self._by_camera = [np.flatnonzero(self.cam_index == c) for c in range(len(self.cameras))]
        frames, inverse = np.unique(self.point_frame, return_inverse=True)
        self._frame_of_point = inverse
        self._n_frames = int(frames.size)

    def errors(self, x: np.ndarray) -> np.ndarray:
        """Reprojection residuals ``(m, 2)`` in px."""
        rvecs, tvecs, focal, points = self.unpack(x)
        rot = np.stack([c.rotation for c in self.cameras])
        trans = np.stack([c.translation for c in self.cameras])
        fx = np.array([c.matrix[0, 0] for c in self.cameras])
        if self.moving:
            rot[self.moving] = rodrigues(rvecs)
            trans[self.moving] = tvecs
            fx[self.moving] = focal
        uv = np.empty_like(self.image_points)
        for c, cam in enumerate(self.cameras):
            sel = self._by_camera[c]
            if sel.size:
                pc = points[self.point_index[sel]] @ rot[c].T + trans[c]
                uv[sel] = _pixels(cam, pc, fx[c])
        res = uv - self.image_points
        return np.where(np.isfinite(res), res, 1e6)

    def prior(self, x: np.ndarray) -> np.ndarray:
        """Weighted straight-line residuals ``(frames, 3)`` (empty without the prior)."""
        if self.line is None:
            return np.zeros((0, 3))
        return self.line_weight * self.line_offsets(x)

    def cost(self, x: np.ndarray, loss: str, f_scale: float) -> float:
        """Robust cost ``0.5 s^2 sum rho(|r|^2 / s^2)`` over observations and prior frames."""
        z = _squared_norms(self.errors(x), self.prior(x)) / f_scale**2
        return float(0.5 * f_scale**2 * np.sum(_rho(z, loss)))

    def jacobian(self, x: np.ndarray) -> csr_matrix:
        """Sparse Jacobian of the residuals (observations, then prior frames).

        Central differences, grouped: a residual depends on one point and at most one camera.
        """
        m = len(self.cam_index)
        p0 = self.n_cam_params
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        obs = np.arange(m)
        for k in range(3):
            step = np.zeros_like(x)
            step[p0 + k : p0 + 3 * self.n_points : 3] = POINT_STEP_M
            diff = (self.errors(x + step) - self.errors(x - step)) / (2 * POINT_STEP_M)
            for a in (0, 1):
                rows.append(2 * obs + a)
                cols.append(p0 + 3 * self.point_index + k)
                vals.append(diff[:, a])
        for j, c in enumerate(self.moving):
            sel = self._by_camera[c]
            for k in range(self.block):
                col = self.block * j + k
                step = np.zeros_like(x)
                step[col] = CAMERA_STEP
                diff = (self.errors(x + step)[sel] - self.errors(x - step)[sel]) / (2 * CAMERA_STEP)
                for a in (0, 1):
                    rows.append(2 * sel + a)
                    cols.append(np.full(sel.size, col))
                    vals.append(diff[:, a])
        n_rows = 2 * m
        if self.line is not None:
            _, d = self.line_of(x)
            proj = self.line_weight * (np.eye(3) - np.outer(d, d))
            counts = np.bincount(self._frame_of_point)
            f = self._frame_of_point
            pts = np.arange(self.n_points)
            for a in range(3):
                for b in range(3):
                    rows.append(n_rows + 3 * f + a)
                    cols.append(p0 + 3 * pts + b)
                    vals.append(proj[a, b] / counts[f])
            for k in range(4):
                col = self.n_params - 4 + k
                step = np.zeros_like(x)
                step[col] = CAMERA_STEP
                diff = (self.prior(x + step) - self.prior(x - step)) / (2 * CAMERA_STEP)
                for a in range(3):
                    rows.append(n_rows + 3 * np.arange(self._n_frames) + a)
                    cols.append(np.full(self._n_frames, col))
                    vals.append(diff[:, a])
            n_rows += 3 * self._n_frames
        r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        return coo_matrix((v, (r, c)), shape=(n_rows, self.n_params)).tocsr()

    def normal_equations(
        self, x: np.ndarray, loss: str, f_scale: float
    ) -> tuple[csc_matrix, np.ndarray, float]:
        """Normal matrix, gradient and weighted squared residuals of the robust cost.

        Each observation (and prior frame) is one residual group ``r`` with the cost
        ``0.5 s^2 rho(|r|^2 / s^2)``; its Gauss-Newton weight is ``rho'`` across ``r`` and
        ``rho' + 2 rho'' |r|^2 / s^2`` (kept positive) along ``r``, as scipy's robust losses do
        per residual, so that the iteration converges like Newton's rather than like IRLS.
        """
        err, pri = self.errors(x), self.prior(x)
        z = _squared_norms(err, pri) / f_scale**2
        d1, d2 = _rho_derivatives(z, loss)
        along = np.maximum(d1 + 2 * d2 * z, 1e-3 * d1)
        groups = [(err, 0, 2), (pri, len(err), 3)]
        res = np.concatenate([err.ravel(), pri.ravel()])
        rows, cols, vals = [], [], []
        offset = 0
        for r, first, size in groups:
            n = len(r)
            if n == 0:
                continue
            w1, wa = d1[first : first + n], along[first : first + n]
            norm = np.linalg.norm(r, axis=1, keepdims=True)
            unit = np.divide(r, norm, out=np.zeros_like(r), where=norm > 0)
            block = w1[:, None, None] * np.eye(size) + (wa - w1)[:, None, None] * (
                unit[:, :, None] * unit[:, None, :]
            )
            base = offset + size * np.arange(n)
            for a in range(size):
                for b in range(size):
                    rows.append(base + a)
                    cols.append(base + b)
                    vals.append(block[:, a, b])
            offset += size * n
        weight = coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(res.size, res.size),
        ).tocsr()
        jac = self.jacobian(x)
        w_res = np.concatenate([np.repeat(d1[: len(err)], 2), np.repeat(d1[len(err) :], 3)])
        return (
            (jac.T @ (weight @ jac)).tocsc(),
            jac.T @ (w_res * res),
            float(np.sum(w_res * res**2)),
        )


#: Finite-difference steps of the Jacobian: points (m) and camera / line parameters.
POINT_STEP_M = 1e-6
CAMERA_STEP = 1e-7


def _squared_norms(errors: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """Squared norm of each observation's residual, then of each prior frame's."""
    return np.concatenate([np.sum(errors**2, axis=1), np.sum(prior**2, axis=1)])


def _rho(z: np.ndarray, loss: str) -> np.ndarray:
    """Robust loss of squared scaled residuals (scipy's conventions)."""
    if loss == "soft_l1":
        return 2 * (np.sqrt(1 + z) - 1)
    if loss == "huber":
        return np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
    if loss == "cauchy":
        return np.log1p(z)
    return z


def _rho_derivatives(z: np.ndarray, loss: str) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives of :func:`_rho`."""
    if loss == "soft_l1":
        t = 1 + z
        return t**-0.5, -0.5 * t**-1.5
    if loss == "huber":
        big = z > 1
        zz = np.where(big, z, 1.0)
        return np.where(big, zz**-0.5, 1.0), np.where(big, -0.5 * zz**-1.5, 0.0)
    if loss == "cauchy":
        t = 1 + z
        return 1 / t, -1 / t**2
    return np.ones_like(z), np.zeros_like(z)


@dataclass
class _Solution:
    x: np.ndarray
    iterations: int
    nfev: int
    njev: int
    converged: bool
    message: str


def _solve(
    problem: _Joint,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    max_iter: int,
    ftol: float = 1e-9,
    xtol: float = 1e-10,
) -> _Solution:
    """Robust Levenberg-Marquardt: IRLS-weighted Gauss-Newton steps, solved exactly.

    The normal equations are sparse (each residual depends on one point and at most one
    camera) and solved directly by SuperLU; a step is kept only where it lowers the robust
    cost. (scipy's ``least_squares`` solves such steps iteratively with LSMR, which needs
    thousands of iterations here: the unknown poses and the points are strongly coupled.)
    """
    x = np.asarray(x0, dtype=float).copy()
    cost = problem.cost(x, loss, f_scale)
    nfev, njev = 1, 0
    if not np.isfinite(cost):
        raise CalibrationError("bundle adjustment: the initial poses and points are not finite")
    damping = 1e-4
    message = f"reached {max_iter} iterations"
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        normal, grad, _ = problem.normal_equations(x, loss, f_scale)
        njev += 1
        diag = normal.diagonal()
        if float(np.max(np.abs(grad), initial=0.0)) < 1e-12:
            converged, message = True, "gradient below tolerance"
            break
        reference = np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-12))
        while True:
            system = (normal + diags(damping * reference)).tocsc()
            try:
                step = -splu(system).solve(grad)
            except RuntimeError as err:
                raise CalibrationError(
                    f"bundle adjustment: singular normal equations ({err}); the unknown camera "
                    "poses or some 3D keypoints are not determined (degenerate geometry)"
                ) from err
            x_new = x + step
            new_cost = problem.cost(x_new, loss, f_scale)
            nfev += 1
            if np.isfinite(new_cost) and new_cost < cost:
                damping = max(damping / 3, 1e-12)
                break
            damping *= 4
            if damping > 1e12:
                break
        if damping > 1e12:
            converged, message = True, "no step lowers the cost"
            break
        reduction = cost - new_cost
        small_step = np.linalg.norm(step) <= xtol * (xtol + np.linalg.norm(x))
        x, cost = x_new, new_cost
        if reduction <= ftol * cost or small_step:
            converged, message = True, "cost reduction below tolerance"
            break
    if not np.all(np.isfinite(x)):
        raise CalibrationError(
            "bundle adjustment diverged (non-finite camera poses or 3D points); check the "
            "intrinsics of the unknown cameras and the synchronisation of their detections"
        )
    return _Solution(x, it, nfev, njev, converged, message)


def _camera_covariance(
    problem: _Joint, x: np.ndarray, loss: str, f_scale: float
) -> tuple[np.ndarray, float]:
    """Gauss-Newton covariance of the unknown cameras' parameters and the residual variance."""
    normal, _, weighted = problem.normal_equations(x, loss, f_scale)
    n_rows = 2 * len(problem.cam_index) + 3 * problem.prior(x).shape[0]
    sigma2 = weighted / max(n_rows - problem.n_params, 1)
    n = problem.n_cam_params
    diag = normal.diagonal()
    damped = (normal + diags(1e-12 * max(float(diag.max()), 1e-12) * np.ones(diag.size))).tocsc()
    try:
        lu = splu(damped)
    except RuntimeError as err:
        raise CalibrationError(f"the unknown camera poses are not determined: {err}") from err
    rhs = np.zeros((normal.shape[0], n))
    rhs[:n] = np.eye(n)
    return sigma2 * lu.solve(rhs)[:n], sigma2


def _pose_sd(rvec: np.ndarray, tvec: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """Standard deviations of the orientation (deg) and of the centre (m) of one camera."""
    rot_sd = math.degrees(math.sqrt(max(float(np.trace(cov[:3, :3])), 0.0)))

    def centre(p: np.ndarray) -> np.ndarray:
        r = rodrigues(p[:3])
        return -r.T @ p[3:6]

    p0 = np.concatenate([rvec, tvec])
    jac = np.zeros((3, 6))
    for k in range(6):
        h = 1e-6 * max(1.0, abs(p0[k]))
        dp = np.zeros(6)
        dp[k] = h
        jac[:, k] = (centre(p0 + dp) - centre(p0 - dp)) / (2 * h)
    cov_c = jac @ cov[:6, :6] @ jac.T
    return rot_sd, math.sqrt(max(float(np.trace(cov_c)), 0.0))


# --------------------------------------------------------------------------- main entry


def recover_cameras(
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    unknown: Sequence[str],
    initial: CameraRig | None = None,
    estimate_focal: bool = False,
    straight_line_prior: bool = False,
    *,
    threshold: float = 0.5,
    loss: str = "soft_l1",
    f_scale: float = 3.0,
    triangulation_px: float = 15.0,
    ransac_px: float = 15.0,
    border_px: float = 6.0,
    outlier_factor: float = 4.0,
    outlier_floor_px: float = 8.0,
    line_sigma_m: float = 0.05,
    min_correspondences: int = 20,
    max_rounds: int = 4,
    max_iterations: int = 100,
    max_rotation_sd_deg: float = 5.0,
    max_focal_sd_fraction: float = 0.25,
) -> tuple[CameraRig, FromAnimalReport]:
    """Estimate the poses (and optionally focal lengths) of cameras from the animal's keypoints.

    The known cameras (all cameras of ``rig`` not in ``unknown``) are fixed and define the world
    frame. Their detections are triangulated robustly; each unknown camera is placed by RANSAC
    PnP on its detections of the triangulated points (its pose in ``rig`` is ignored), then the
    unknown poses, optional focal lengths and all 3D points are adjusted jointly with a robust
    loss, rejecting outlier detections between rounds.

    Parameters
    ----------
    rig : CameraRig
        All cameras, in the order of the ``view`` axis of ``detections``. The known cameras must
        be calibrated; of the unknown ones only the intrinsics (lens model, matrix, distortion,
        image size) are used, as a starting point.
    detections : numpy.ndarray
        ``(N, C, M, 2)`` pixel detections, NaN where missing, synchronised across cameras.
    likelihood : numpy.ndarray
        ``(N, C, M)`` detection confidences.
    unknown : sequence of str
        Names of the cameras to recover.
    initial : CameraRig, optional
        Starting cameras for (some of) the unknown ones: their intrinsics replace those of
        ``rig`` and their poses start the adjustment instead of PnP (which is then skipped).
        Its other cameras are ignored.
    estimate_focal : bool
        Also estimate each unknown camera's focal length (``fx`` and ``fy`` scaled together;
        principal point and distortion kept).
    straight_line_prior : bool
        Add a soft prior keeping the per-frame centroid of the 3D keypoints near a straight line
        (fitted jointly), for a straight run.
    threshold : float
        Detections with a likelihood above this value are used.
    loss : {"soft_l1", "huber", "cauchy", "linear"}
        Robust loss of the adjustment.
    f_scale : float
        Residual (px) at which the robust loss sets in: about the detection noise.
    triangulation_px : float
        Reprojection error (px) below which a known camera agrees with a triangulated point.
    ransac_px : float
        RANSAC threshold (px) of the PnP initialisation.
    border_px : float
        Detections closer than this (px) to the image border are not used (DeepLabCut puts
        body parts outside the image just inside its border).
    outlier_factor, outlier_floor_px : float
        Between rounds, detections of a camera whose error exceeds ``outlier_factor`` times that
        camera's median error (and at least ``outlier_floor_px``) are dropped.
    line_sigma_m : float
        Distance (m) of a centroid from the line that costs as much as an ``f_scale``
        reprojection residual (straight-line prior).
    min_correspondences : int
        Fewest keypoint-frames an unknown camera must see among the triangulated points (and
        the fewest PnP inliers).
    max_rounds : int
        Most solve-and-reject rounds.
    max_iterations : int
        Most Levenberg-Marquardt iterations per round.
    max_rotation_sd_deg : float
        Largest acceptable standard deviation (degrees) of a recovered orientation; above it
        the geometry is taken to be degenerate.
    max_focal_sd_fraction : float
        With ``estimate_focal``: largest acceptable standard deviation of a focal length, as a
        fraction of it.

    Returns
    -------
    rig : CameraRig
        The rig (same order), the unknown cameras replaced by the recovered ones.
    report : FromAnimalReport
        Per-camera reprojection errors, inlier counts, uncertainties and solver iterations.

    Raises
    ------
    CalibrationError
        If a camera name is unknown, every camera (or all but one) is unknown, the array shapes
        disagree with the rig, an unknown camera has too few usable correspondences, or the
        geometry is degenerate (collinear points, no consistent PnP pose, undetermined pose).
    """
    names = rig.names
    unknown = list(unknown)
    if not unknown:
        raise CalibrationError("no camera to recover: give at least one unknown camera")
    dup = sorted({n for n in unknown if unknown.count(n) > 1})
    if dup:
        raise CalibrationError(f"cameras {dup} are listed more than once")
    missing = [n for n in unknown if n not in names]
    if missing:
        raise CalibrationError(f"unknown camera names {missing}; the rig has cameras {names}")
    known = [n for n in names if n not in unknown]
    if not known:
        raise CalibrationError(
            f"all cameras {names} are unknown: at least two calibrated cameras must stay fixed "
            "to triangulate the animal"
        )
    if len(known) < 2:
        raise CalibrationError(
            f"only one known camera ({known[0]}): at least two calibrated cameras are needed to "
            "triangulate the animal"
        )
    if loss not in LOSSES:
        raise CalibrationError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")
    detections = np.asarray(detections, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)
    n_cams = len(rig)
    if detections.ndim != 4 or detections.shape[1] != n_cams or detections.shape[3] != 2:
        raise CalibrationError(
            f"detections must have shape (frames, {n_cams} cameras, keypoints, 2), got "
            f"{detections.shape}"
        )
    if likelihood.shape != detections.shape[:3]:
        raise CalibrationError(
            f"likelihood shape {likelihood.shape} does not match detections {detections.shape}"
        )

    cameras = list(rig.cameras)
    starts: dict[str, Camera] = {}
    if initial is not None:
        for cam in initial.cameras:
            if cam.name in unknown:
                starts[cam.name] = cam
                i = names.index(cam.name)
                cameras[i] = replace(cameras[i], **_intrinsics_of(cam))
    moving = [names.index(n) for n in unknown]
    known_idx = [names.index(n) for n in known]
    known_rig = CameraRig([cameras[i] for i in known_idx])
    usable = np.stack(
        [
            _usable(cam, detections[:, i], likelihood[:, i], threshold, border_px)
            for i, cam in enumerate(cameras)
        ],
        axis=1,
    )
    lik = np.where(usable, likelihood, 0.0)
    tri = triangulate(
        known_rig,
        detections[:, known_idx],
        lik[:, known_idx],
        threshold=threshold,
        inlier_px=triangulation_px,
    )
    has_point = np.isfinite(tri).all(axis=-1)
    n_tri = int(has_point.sum())

    # ---- initial poses of the unknown cameras
    records: dict[str, RecoveredCamera] = {}
    rvecs, tvecs = [], []
    start_err = np.full(usable.shape, np.inf)  # (N, C, M) errors at the initial poses
    for name, c in zip(unknown, moving, strict=True):
        cam = cameras[c]
        seen = usable[:, c] & has_point
        n_corr = int(seen.sum())
        if n_corr < min_correspondences:
            raise CalibrationError(
                f"{name}: too few usable correspondences: {n_corr} keypoint-frames detected by "
                f"{name} (likelihood > {threshold}) and triangulated from the known cameras "
                f"{known} ({n_tri} triangulated in all); at least {min_correspondences} needed"
            )
        pts, uv = tri[seen], detections[:, c][seen]
        spread = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        if spread[1] <= MIN_SPREAD_RATIO * max(spread[0], 1e-12):
            raise CalibrationError(
                f"{name}: degenerate geometry: the {n_corr} triangulated keypoints it sees are "
                "(nearly) collinear, so its pose is not determined"
            )
        if name in starts:
            rvec = rotation_vector(starts[name].rotation)
            tvec = np.asarray(starts[name].translation, dtype=float)
            pc = pts @ rodrigues(rvec).T + tvec
            err = np.linalg.norm(_pixels(cam, pc, float(cam.matrix[0, 0])) - uv, axis=1)
            pnp_in = int((err < ransac_px).sum())
        else:
            rvec, tvec, inl = _pnp(cam, pts, uv, ransac_px, min_correspondences)
            pnp_in = int(inl.sum())
        rvec, tvec, err = _refine_pose(
            cam, pts, uv, rvec, tvec, loss, f_scale, outlier_factor, outlier_floor_px
        )
        rvecs.append(rvec)
        tvecs.append(tvec)
        start_err[:, c][seen] = err
        records[name] = RecoveredCamera(
            name=name,
            correspondences=n_corr,
            pnp_inliers=pnp_in,
            initial_median_px=float(np.median(err)),
            initial_focal_px=float(cam.matrix[0, 0]),
        )

    # ---- observations: every usable detection of a triangulated point
    frame_of, kp_of = np.nonzero(has_point)
    point_id = np.full(has_point.shape, -1)
    point_id[frame_of, kp_of] = np.arange(frame_of.size)
    f_idx, c_idx, k_idx = np.nonzero(usable & has_point[:, None, :])
    obs_point = point_id[f_idx, k_idx]
    obs_uv = detections[f_idx, c_idx, k_idx]
    is_known = np.isin(c_idx, known_idx)
    # Start from the known-camera inliers of the triangulation and the unknown cameras'
    # inliers at their initial poses.
    norms0 = start_err[f_idx, c_idx, k_idx]
    inlier = np.zeros(len(c_idx), dtype=bool)
    for c, cam in enumerate(cameras):
        sel = c_idx == c
        if not np.any(sel):
            continue
        if c in known_idx:
            err = np.linalg.norm(cam.project(tri[f_idx[sel], k_idx[sel]]) - obs_uv[sel], axis=1)
            inlier[sel] = err < triangulation_px
        else:
            limit = max(outlier_factor * float(np.median(norms0[sel])), outlier_floor_px)
            inlier[sel] = norms0[sel] <= limit

    points_all = tri[frame_of, kp_of]
    x_cams = (np.stack(rvecs), np.stack(tvecs))
    focal_scale = np.zeros(len(moving))
    report = FromAnimalReport(
        cameras=records,
        known=known,
        n_triangulated=n_tri,
        estimate_focal=estimate_focal,
        straight_line_prior=straight_line_prior,
    )
    focal0 = np.array([float(cameras[c].matrix[0, 0]) for c in moving])
    problem = None
    result = None
    active = np.zeros(frame_of.size, bool)
    for _ in range(max_rounds):
        # Points anchored by at least two known-camera inliers.
        anchor = np.bincount(obs_point[inlier & is_known], minlength=frame_of.size)
        active = anchor >= 2
        keep = inlier & active[obs_point]
        for name, c in zip(unknown, moving, strict=True):
            n_obs = int(np.sum(keep & (c_idx == c)))
            if n_obs < min_correspondences:
                raise CalibrationError(
                    f"{name}: too few usable correspondences: only {n_obs} of its detections "
                    f"remain consistent with the triangulated keypoints (at least "
                    f"{min_correspondences} needed); its detections, intrinsics or "
                    "synchronisation disagree with the known cameras"
                )
        renumber = np.full(frame_of.size, -1)
        renumber[active] = np.arange(int(active.sum()))
        line = None
        weight = 0.0
        pts_active = points_all[active]
        if straight_line_prior:
            frames = frame_of[active]
            line = _initial_line(pts_active, frames)
            weight = f_scale / line_sigma_m
        problem = _Joint(
            cameras=cameras,
            moving=moving,
            focal0=focal0,
            estimate_focal=estimate_focal,
            cam_index=c_idx[keep],
            point_index=renumber[obs_point[keep]],
            image_points=obs_uv[keep],
            n_points=int(active.sum()),
            point_frame=frame_of[active],
            line=line,
            line_weight=weight,
        )
        x0 = problem.pack(*x_cams, pts_active)
        if estimate_focal:
            x0[6 : problem.n_cam_params : 7] = focal_scale
        result = _solve(problem, x0, loss, f_scale, max_iterations)
        report.rounds += 1
        report.nfev += result.nfev
        report.njev += result.njev
        report.iterations.append(result.iterations)
        x = result.x
        cams = x[: problem.n_cam_params].reshape(len(moving), problem.block)
        x_cams = (cams[:, :3].copy(), cams[:, 3:6].copy())
        if estimate_focal:
            focal_scale = cams[:, 6].copy()
        points_all = points_all.copy()
        points_all[active] = problem.unpack(x)[3]
        # Errors of every observation (of active points) at the solution.
        full = replace(
            problem,
            cam_index=c_idx,
            point_index=np.maximum(renumber[obs_point], 0),
            image_points=obs_uv,
        )
        norms = np.linalg.norm(full.errors(x), axis=1)
        norms[~active[obs_point]] = np.inf
        new_inlier = np.zeros_like(inlier)
        for c in range(len(cameras)):
            sel = c_idx == c
            if not np.any(sel & keep):
                continue
            limit = max(outlier_factor * float(np.median(norms[sel & keep])), outlier_floor_px)
            new_inlier[sel] = norms[sel] <= limit
        changed = int(np.sum(new_inlier != inlier))
        inlier = new_inlier
        if changed <= STABLE_FRACTION * len(inlier):
            break
    assert problem is not None and result is not None
    report.converged = result.converged
    report.message = result.message

    # ---- the result
    rvec_out, tvec_out = x_cams
    focal = focal0 * np.exp(focal_scale) if estimate_focal else focal0
    out = list(rig.cameras)
    for j, c in enumerate(moving):
        cam = cameras[c]
        matrix = cam.matrix.copy()
        matrix[0, 0] = focal[j]
        matrix[1, 1] = focal[j] * cam.matrix[1, 1] / cam.matrix[0, 0]
        out[c] = replace(
            cam, matrix=matrix, rotation=rodrigues(rvec_out[j]), translation=tvec_out[j].copy()
        )
    new_rig = CameraRig(out)

    final = np.linalg.norm(problem.errors(result.x), axis=1)
    cov, _ = _camera_covariance(problem, result.x, loss, f_scale)
    for j, (name, c) in enumerate(zip(unknown, moving, strict=True)):
        rec = records[name]
        sel = problem.cam_index == c
        errs = final[sel]
        b = problem.block
        block = cov[b * j : b * (j + 1), b * j : b * (j + 1)]
        rot_sd, pos_sd = _pose_sd(rvec_out[j], tvec_out[j], block)
        rec.observations = int(np.sum((c_idx == c) & active[obs_point]))
        rec.inliers = int(sel.sum())
        rec.outliers = rec.observations - rec.inliers
        rec.rms_px = float(np.sqrt(np.mean(errs**2)))
        rec.median_px = float(np.median(errs))
        rec.p90_px = float(np.percentile(errs, 90))
        rec.focal_px = float(focal[j])
        rec.rotation_sd_deg = rot_sd
        rec.position_sd_m = pos_sd
        if estimate_focal:
            rec.focal_sd_px = float(focal[j] * math.sqrt(max(float(block[6, 6]), 0.0)))
        if not (math.isfinite(rot_sd) and math.isfinite(pos_sd)) or rot_sd > max_rotation_sd_deg:
            raise CalibrationError(
                f"{name}: degenerate geometry: its orientation is not determined by the "
                f"keypoints (standard deviation {rot_sd:.2f} deg > {max_rotation_sd_deg:g} deg); "
                "more frames or detections of it would help, or raise the limit "
                "(--max-rotation-sd, max_rotation_sd_deg) to accept so uncertain a pose"
            )
        if estimate_focal and not rec.focal_sd_px <= max_focal_sd_fraction * rec.focal_px:
            raise CalibrationError(
                f"{name}: degenerate geometry: its focal length is not determined by the "
                f"keypoints (fx {rec.focal_px:.0f} +- {rec.focal_sd_px:.0f} px, more than "
                f"{100 * max_focal_sd_fraction:g} %; the focal length trades against the "
                "distance to the animal); recover its pose with the given focal length"
            )
    for c in known_idx:
        sel = problem.cam_index == c
        if np.any(sel):
            report.known_median_px[names[c]] = float(np.median(final[sel]))
    report.n_points = problem.n_points
    points_out = np.full(tri.shape, np.nan)
    points_out[frame_of[active], kp_of[active]] = points_all[active]
    report.points = points_out
    if problem.line is not None:
        offsets = problem.line_offsets(result.x)
        report.line_rms_m = float(np.sqrt(np.mean(np.sum(offsets**2, axis=1))))
        report.line_direction = problem.line_of(result.x)[1]
    return new_rig, report


def _intrinsics_of(camera: Camera) -> dict[str, object]:
    return {
        "model": camera.model,
        "matrix": camera.matrix.copy(),
        "distortion": camera.distortion.copy(),
        "image_size": camera.image_size,
    }


def _initial_line(
    points: np.ndarray, frames: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Line through the per-frame centroids (principal direction), with a perpendicular basis."""
    _, inverse = np.unique(frames, return_inverse=True)
    sums = np.zeros((int(inverse.max()) + 1, 3))
    np.add.at(sums, inverse, points)
    centroids = sums / np.bincount(inverse)[:, None]
    o0 = centroids.mean(axis=0)
    if len(centroids) < 2:
        raise CalibrationError("the straight-line prior needs keypoints in at least two frames")
    _, s, vt = np.linalg.svd(centroids - o0)
    if s[0] <= 1e-9:
        raise CalibrationError(
            "the straight-line prior needs a moving animal: the body centroid does not move"
        )
    d0 = vt[0]
    e1, e2 = _orthonormal_basis(d0)
    return o0, d0, e1, e2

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
from wildmotion.model.detections import used_detections
from wildmotion.model.geometry import rodrigues, rotation_angle_deg, rotation_vector

#: Robust losses accepted by :func:`recover_cameras`.
LOSSES = ("soft_l1", "huber", "cauchy", "linear")

#: Outlier rejection stops once fewer than this fraction of the observations change.
STABLE_FRACTION = 0.002

#: Smallest ratio of the second to the first singular value of the centred 3D points seen by
#: an unknown camera; below it the points are (nearly) collinear and the pose is undetermined.
MIN_SPREAD_RATIO = 1e-3


@dataclass(frozen=True)
class RecoveryOptions:
    """Settings of :func:`recover_cameras`, the recovery of cameras from the animal.

    Attributes
    ----------
    estimate_focal : bool
        Also estimate each unknown camera's focal length (``fx`` and ``fy`` scaled together;
        principal point and distortion kept).
    straight_line_prior : bool
        Add a soft prior keeping the per-frame centroid of the 3D keypoints near a straight line
        (fitted jointly), for a straight run.
    likelihood_threshold : float
        Detections with a likelihood above this value are used, in ``[0, 1)``.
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
        Most solve-and-reject rounds (at least 1).
    max_iterations : int
        Most Levenberg-Marquardt iterations per round.
    max_rotation_sd_deg : float
        Largest acceptable standard deviation (degrees) of a recovered orientation; above it
        the geometry is taken to be degenerate.
    max_focal_sd_fraction : float
        With ``estimate_focal``: largest acceptable standard deviation of a focal length, as a
        fraction of it.

    Raises
    ------
    CalibrationError
        On an unknown loss, a likelihood threshold outside ``[0, 1)`` or no round.
    """

    estimate_focal: bool = False
    straight_line_prior: bool = False
    likelihood_threshold: float = 0.5
    loss: str = "soft_l1"
    f_scale: float = 3.0
    triangulation_px: float = 15.0
    ransac_px: float = 15.0
    border_px: float = 6.0
    outlier_factor: float = 4.0
    outlier_floor_px: float = 8.0
    line_sigma_m: float = 0.05
    min_correspondences: int = 20
    max_rounds: int = 4
    max_iterations: int = 100
    max_rotation_sd_deg: float = 5.0
    max_focal_sd_fraction: float = 0.25

    def __post_init__(self) -> None:
        if self.loss not in LOSSES:
            raise CalibrationError(
                f"unknown loss {self.loss!r}; expected one of {', '.join(LOSSES)}"
            )
        if not 0 <= self.likelihood_threshold < 1:
            raise CalibrationError(
                f"the likelihood threshold must be in [0, 1), got {self.likelihood_threshold}"
            )
        if self.max_rounds < 1:
            raise CalibrationError(f"max_rounds must be at least 1, got {self.max_rounds}")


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
            used_detections(uv, likelihood, threshold)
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

#: Sparse matrix entries: row indices, column indices and values, in pieces.
_Triplets = tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]


@dataclass
class _StraightLine:
    """Soft prior: each frame's centroid of the 3D points stays near one line, fitted jointly.

    The line passes through ``origin + a1 e1 + a2 e2`` along ``direction + b1 e1 + b2 e2``
    (normalised), so that its four parameters ``(a1, a2, b1, b2)`` start at zero.
    """

    origin: np.ndarray
    direction: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    weight: float  # residual per metre of centroid offset
    point_frame: np.ndarray  # (n_points,) frame of each point

    def __post_init__(self) -> None:
        frames, inverse = np.unique(self.point_frame, return_inverse=True)
        self.frame_of_point = inverse
        self.n_frames = int(frames.size)

    def line(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A point of the line and its unit direction, for the parameters ``(a1, a2, b1, b2)``."""
        a1, a2, b1, b2 = params
        d = self.direction + b1 * self.e1 + b2 * self.e2
        return self.origin + a1 * self.e1 + a2 * self.e2, d / np.linalg.norm(d)

    def centroids(self, points: np.ndarray) -> np.ndarray:
        """Centroid ``(frames, 3)`` of each frame's points."""
        sums = np.zeros((self.n_frames, 3))
        np.add.at(sums, self.frame_of_point, points)
        return sums / np.bincount(self.frame_of_point)[:, None]

    def offsets(self, points: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Offsets (m) of each frame's centroid from the line, ``(frames, 3)``."""
        o, d = self.line(params)
        rel = self.centroids(points) - o
        return rel - np.outer(rel @ d, d)

    def residuals(self, points: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Weighted offsets ``(frames, 3)``."""
        return self.weight * self.offsets(points, params)

    def jacobian(
        self, points: np.ndarray, params: np.ndarray, first_row: int, point_col: int, param_col: int
    ) -> _Triplets:
        """Jacobian entries of the residuals (rows from ``first_row``).

        Exact in the points (columns from ``point_col``, three per point), central differences
        in the four line parameters (columns from ``param_col``).
        """
        rows, cols, vals = [], [], []
        _, d = self.line(params)
        proj = self.weight * (np.eye(3) - np.outer(d, d))
        counts = np.bincount(self.frame_of_point)
        f = self.frame_of_point
        pts = np.arange(len(points))
        for a in range(3):
            for b in range(3):
                rows.append(first_row + 3 * f + a)
                cols.append(point_col + 3 * pts + b)
                vals.append(proj[a, b] / counts[f])
        for k in range(4):
            step = np.zeros(4)
            step[k] = CAMERA_STEP
            diff = (
                self.residuals(points, params + step) - self.residuals(points, params - step)
            ) / (2 * CAMERA_STEP)
            for a in range(3):
                rows.append(first_row + 3 * np.arange(self.n_frames) + a)
                cols.append(np.full(self.n_frames, param_col + k))
                vals.append(diff[:, a])
        return rows, cols, vals


@dataclass
class _Joint:
    """Bundle adjustment of unknown camera poses (+ focal) and 3D points, known cameras fixed.

    The parameter vector holds, per unknown camera, its rotation vector, translation (and log
    focal scale), then the points, then the four parameters of the straight line (if any).
    """

    cameras: list[Camera]  # every camera of the rig, rig order
    moving: list[int]  # rig indices of the unknown cameras
    focal0: np.ndarray  # (n_moving,) starting fx
    estimate_focal: bool
    cam_index: np.ndarray  # (m,) rig index of each observation
    point_index: np.ndarray  # (m,) point of each observation
    image_points: np.ndarray  # (m, 2)
    n_points: int
    line: _StraightLine | None = None

    def __post_init__(self) -> None:
        self._by_camera = [np.flatnonzero(self.cam_index == c) for c in range(len(self.cameras))]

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

    def line_params(self, x: np.ndarray) -> np.ndarray:
        return x[self.n_params - 4 :]

    def line_of(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        assert self.line is not None
        return self.line.line(self.line_params(x))

    def line_offsets(self, x: np.ndarray) -> np.ndarray:
        """Offsets (m) of each frame's centroid from the line, ``(frames, 3)``."""
        assert self.line is not None
        return self.line.offsets(self.unpack(x)[3], self.line_params(x))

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
        return self.line.residuals(self.unpack(x)[3], self.line_params(x))

    def jacobian(self, x: np.ndarray) -> csr_matrix:
        """Sparse Jacobian of the residuals (observations, then prior frames).

        Central differences, grouped: a residual depends on one point and at most one camera.
        """
        rows, cols, vals = self._point_jacobian(x)
        for part, extra in zip((rows, cols, vals), self._camera_jacobian(x), strict=True):
            part += extra
        n_rows = 2 * len(self.cam_index)
        if self.line is not None:
            first_param = self.n_params - 4
            line = self.line.jacobian(
                self.unpack(x)[3], self.line_params(x), n_rows, self.n_cam_params, first_param
            )
            for part, extra in zip((rows, cols, vals), line, strict=True):
                part += extra
            n_rows += 3 * self.line.n_frames
        r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        return coo_matrix((v, (r, c)), shape=(n_rows, self.n_params)).tocsr()

    def _point_jacobian(self, x: np.ndarray) -> _Triplets:
        """Jacobian entries of the reprojection residuals in the points."""
        obs = np.arange(len(self.cam_index))
        p0 = self.n_cam_params
        rows, cols, vals = [], [], []
        for k in range(3):
            step = np.zeros_like(x)
            step[p0 + k : p0 + 3 * self.n_points : 3] = POINT_STEP_M
            diff = (self.errors(x + step) - self.errors(x - step)) / (2 * POINT_STEP_M)
            for a in (0, 1):
                rows.append(2 * obs + a)
                cols.append(p0 + 3 * self.point_index + k)
                vals.append(diff[:, a])
        return rows, cols, vals

    def _camera_jacobian(self, x: np.ndarray) -> _Triplets:
        """Jacobian entries of the reprojection residuals in the unknown cameras' parameters."""
        rows, cols, vals = [], [], []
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
        return rows, cols, vals


# --------------------------------------------------------------------------- robust cost


def _robust_cost(problem: _Joint, x: np.ndarray, loss: str, f_scale: float) -> float:
    """Robust cost ``0.5 s^2 sum rho(|r|^2 / s^2)`` over observations and prior frames."""
    z = _squared_norms(problem.errors(x), problem.prior(x)) / f_scale**2
    return float(0.5 * f_scale**2 * np.sum(_rho(z, loss)))


def _normal_equations(
    problem: _Joint, x: np.ndarray, loss: str, f_scale: float
) -> tuple[csc_matrix, np.ndarray, float]:
    """Normal matrix, gradient and weighted squared residuals of the robust cost.

    Each observation (and prior frame) is one residual group ``r`` with the cost
    ``0.5 s^2 rho(|r|^2 / s^2)``; its Gauss-Newton weight is ``rho'`` across ``r`` and
    ``rho' + 2 rho'' |r|^2 / s^2`` (kept positive) along ``r``, as scipy's robust losses do
    per residual, so that the iteration converges like Newton's rather than like IRLS.
    """
    err, pri = problem.errors(x), problem.prior(x)
    z = _squared_norms(err, pri) / f_scale**2
    d1, d2 = _rho_derivatives(z, loss)
    along = np.maximum(d1 + 2 * d2 * z, 1e-3 * d1)
    res = np.concatenate([err.ravel(), pri.ravel()])
    weight = _group_weights([(err, 0, 2), (pri, len(err), 3)], d1, along, res.size)
    jac = problem.jacobian(x)
    w_res = np.concatenate([np.repeat(d1[: len(err)], 2), np.repeat(d1[len(err) :], 3)])
    return (
        (jac.T @ (weight @ jac)).tocsc(),
        jac.T @ (w_res * res),
        float(np.sum(w_res * res**2)),
    )


def _group_weights(
    groups: list[tuple[np.ndarray, int, int]], d1: np.ndarray, along: np.ndarray, size: int
) -> csr_matrix:
    """Block-diagonal Gauss-Newton weight of residual groups (see :func:`_normal_equations`).

    ``groups`` are ``(residuals (n, size), first group index, size)``; ``d1`` and ``along`` the
    weights across and along each group's residual, indexed by group.
    """
    rows, cols, vals = [], [], []
    offset = 0
    for r, first, dim in groups:
        n = len(r)
        if n == 0:
            continue
        w1, wa = d1[first : first + n], along[first : first + n]
        norm = np.linalg.norm(r, axis=1, keepdims=True)
        unit = np.divide(r, norm, out=np.zeros_like(r), where=norm > 0)
        block = w1[:, None, None] * np.eye(dim) + (wa - w1)[:, None, None] * (
            unit[:, :, None] * unit[:, None, :]
        )
        base = offset + dim * np.arange(n)
        for a in range(dim):
            for b in range(dim):
                rows.append(base + a)
                cols.append(base + b)
                vals.append(block[:, a, b])
        offset += dim * n
    return coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(size, size)
    ).tocsr()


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
    cost = _robust_cost(problem, x, loss, f_scale)
    nfev, njev = 1, 0
    if not np.isfinite(cost):
        raise CalibrationError("bundle adjustment: the initial poses and points are not finite")
    damping = 1e-4
    message = f"reached {max_iter} iterations"
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        normal, grad, _ = _normal_equations(problem, x, loss, f_scale)
        njev += 1
        if float(np.max(np.abs(grad), initial=0.0)) < 1e-12:
            converged, message = True, "gradient below tolerance"
            break
        step, new_cost, damping, n_costs = _damped_step(
            problem, x, cost, normal, grad, damping, loss, f_scale
        )
        nfev += n_costs
        if step is None:
            converged, message = True, "no step lowers the cost"
            break
        reduction = cost - new_cost
        small_step = np.linalg.norm(step) <= xtol * (xtol + np.linalg.norm(x))
        x, cost = x + step, new_cost
        if reduction <= ftol * cost or small_step:
            converged, message = True, "cost reduction below tolerance"
            break
    if not np.all(np.isfinite(x)):
        raise CalibrationError(
            "bundle adjustment diverged (non-finite camera poses or 3D points); check the "
            "intrinsics of the unknown cameras and the synchronisation of their detections"
        )
    return _Solution(x, it, nfev, njev, converged, message)


def _damped_step(
    problem: _Joint,
    x: np.ndarray,
    cost: float,
    normal: csc_matrix,
    grad: np.ndarray,
    damping: float,
    loss: str,
    f_scale: float,
) -> tuple[np.ndarray | None, float, float, int]:
    """The first Levenberg-Marquardt step that lowers the cost, raising the damping until then.

    Returns the step (None once the damping exceeds 1e12 without one), its cost, the damping
    for the next iteration and the number of costs evaluated.
    """
    diag = normal.diagonal()
    reference = np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-12))
    n_costs = 0
    while True:
        system = (normal + diags(damping * reference)).tocsc()
        try:
            step = -splu(system).solve(grad)
        except RuntimeError as err:
            raise CalibrationError(
                f"bundle adjustment: singular normal equations ({err}); the unknown camera "
                "poses or some 3D keypoints are not determined (degenerate geometry)"
            ) from err
        new_cost = _robust_cost(problem, x + step, loss, f_scale)
        n_costs += 1
        if np.isfinite(new_cost) and new_cost < cost:
            return step, new_cost, max(damping / 3, 1e-12), n_costs
        damping *= 4
        if damping > 1e12:
            return None, new_cost, damping, n_costs


def _camera_covariance(
    problem: _Joint, x: np.ndarray, loss: str, f_scale: float
) -> tuple[np.ndarray, float]:
    """Gauss-Newton covariance of the unknown cameras' parameters and the residual variance."""
    normal, _, weighted = _normal_equations(problem, x, loss, f_scale)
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
    options: RecoveryOptions | None = None,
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
    options : RecoveryOptions, optional
        Focal lengths, straight-line prior, likelihood threshold, robust loss, outlier
        rejection and acceptance limits; default ``RecoveryOptions()``.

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
    options = options or RecoveryOptions()
    names, unknown = rig.names, list(unknown)
    known = _known_cameras(names, unknown)
    detections, likelihood = _checked_arrays(detections, likelihood, len(rig))
    cameras, starts = _starting_cameras(rig, unknown, initial)
    moving = [names.index(n) for n in unknown]
    known_idx = [names.index(n) for n in known]
    usable = _usable_detections(cameras, detections, likelihood, options)
    tri = _triangulate_known(cameras, known_idx, detections, likelihood, usable, options)
    has_point = np.isfinite(tri).all(axis=-1)
    report = FromAnimalReport(
        cameras={},
        known=known,
        n_triangulated=int(has_point.sum()),
        estimate_focal=options.estimate_focal,
        straight_line_prior=options.straight_line_prior,
    )
    seen = usable & has_point[:, None, :]
    poses, start_err = _initial_poses(
        cameras, moving, starts, tri, seen, detections, report, options
    )
    obs = _keypoint_observations(seen, has_point, detections, known_idx)
    inlier = _initial_inliers(obs, cameras, tri, start_err, options)
    bundle = _adjust(cameras, moving, obs, tri[obs.frame_of, obs.kp_of], poses, inlier, options)
    _add_rounds(report, bundle)
    final = np.linalg.norm(bundle.problem.errors(bundle.result.x), axis=1)
    _report_unknown_cameras(report, bundle, final, obs, unknown, options)
    _report_solution(report, bundle, final, obs, names, known_idx, tri.shape)
    return _recovered_rig(rig, cameras, bundle), report


def _known_cameras(names: list[str], unknown: list[str]) -> list[str]:
    """The cameras that stay fixed; refuses unknown names, repeats and fewer than two known."""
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
    return known


def _checked_arrays(
    detections: np.ndarray, likelihood: np.ndarray, n_cams: int
) -> tuple[np.ndarray, np.ndarray]:
    """The detections ``(N, C, M, 2)`` and likelihoods ``(N, C, M)`` as floats, shapes checked."""
    detections = np.asarray(detections, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)
    if detections.ndim != 4 or detections.shape[1] != n_cams or detections.shape[3] != 2:
        raise CalibrationError(
            f"detections must have shape (frames, {n_cams} cameras, keypoints, 2), got "
            f"{detections.shape}"
        )
    if likelihood.shape != detections.shape[:3]:
        raise CalibrationError(
            f"likelihood shape {likelihood.shape} does not match detections {detections.shape}"
        )
    return detections, likelihood


def _starting_cameras(
    rig: CameraRig, unknown: list[str], initial: CameraRig | None
) -> tuple[list[Camera], dict[str, Camera]]:
    """The rig's cameras with the intrinsics of ``initial`` for the unknown ones it has.

    Also returns those starting cameras by name (their poses start the adjustment).
    """
    cameras = list(rig.cameras)
    starts: dict[str, Camera] = {}
    for cam in initial.cameras if initial is not None else []:
        if cam.name in unknown:
            starts[cam.name] = cam
            i = rig.names.index(cam.name)
            cameras[i] = replace(cameras[i], **_intrinsics_of(cam))
    return cameras, starts


def _intrinsics_of(camera: Camera) -> dict[str, object]:
    return {
        "model": camera.model,
        "matrix": camera.matrix.copy(),
        "distortion": camera.distortion.copy(),
        "image_size": camera.image_size,
    }


def _usable_detections(
    cameras: list[Camera], detections: np.ndarray, likelihood: np.ndarray, options: RecoveryOptions
) -> np.ndarray:
    """Mask ``(N, C, M)`` of the detections used (see :func:`_usable`)."""
    threshold, border = options.likelihood_threshold, options.border_px
    return np.stack(
        [
            _usable(cam, detections[:, i], likelihood[:, i], threshold, border)
            for i, cam in enumerate(cameras)
        ],
        axis=1,
    )


def _triangulate_known(
    cameras: list[Camera],
    known_idx: list[int],
    detections: np.ndarray,
    likelihood: np.ndarray,
    usable: np.ndarray,
    options: RecoveryOptions,
) -> np.ndarray:
    """Every keypoint of every frame triangulated from the usable detections of the known cameras.

    Returns ``(N, M, 3)`` points, NaN where not triangulated.
    """
    lik = np.where(usable, likelihood, 0.0)
    return triangulate(
        CameraRig([cameras[i] for i in known_idx]),
        detections[:, known_idx],
        lik[:, known_idx],
        threshold=options.likelihood_threshold,
        inlier_px=options.triangulation_px,
    )


def _initial_poses(
    cameras: list[Camera],
    moving: list[int],
    starts: dict[str, Camera],
    tri: np.ndarray,
    seen: np.ndarray,
    detections: np.ndarray,
    report: FromAnimalReport,
    options: RecoveryOptions,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """Initial pose of each unknown camera on the triangulated points ``tri (N, M, 3)``.

    ``seen (N, C, M)`` marks the usable detections of triangulated points. Records each camera
    in ``report``; returns the poses (rotation vector, translation) and the errors (px) of
    every detection at them, ``(N, C, M)``, inf where not computed.
    """
    start_err = np.full(seen.shape, np.inf)
    poses = []
    for c in moving:
        cam = cameras[c]
        pts, uv = tri[seen[:, c]], detections[:, c][seen[:, c]]
        _check_correspondences(cam.name, pts, report, options)
        rvec, tvec, err, report.cameras[cam.name] = _initial_pose(
            cam, pts, uv, starts.get(cam.name), options
        )
        poses.append((rvec, tvec))
        start_err[:, c][seen[:, c]] = err
    return poses, start_err


def _check_correspondences(
    name: str, points: np.ndarray, report: FromAnimalReport, options: RecoveryOptions
) -> None:
    """Refuse an unknown camera that sees too few triangulated points, or collinear ones."""
    n_corr = len(points)
    if n_corr < options.min_correspondences:
        raise CalibrationError(
            f"{name}: too few usable correspondences: {n_corr} keypoint-frames detected by "
            f"{name} (likelihood > {options.likelihood_threshold}) and triangulated from the "
            f"known cameras {report.known} ({report.n_triangulated} triangulated in all); at "
            f"least {options.min_correspondences} needed"
        )
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    if spread[1] <= MIN_SPREAD_RATIO * max(spread[0], 1e-12):
        raise CalibrationError(
            f"{name}: degenerate geometry: the {n_corr} triangulated keypoints it sees are "
            "(nearly) collinear, so its pose is not determined"
        )


def _initial_pose(
    camera: Camera,
    points: np.ndarray,
    uv: np.ndarray,
    start: Camera | None,
    options: RecoveryOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, RecoveredCamera]:
    """Initial pose of one unknown camera on the fixed triangulated points.

    From ``start``'s pose if given, else by RANSAC PnP; then refined robustly. Returns the
    rotation vector, the translation, each correspondence's error (px) and the camera's record.
    """
    if start is not None:
        rvec = rotation_vector(start.rotation)
        tvec = np.asarray(start.translation, dtype=float)
        pc = points @ rodrigues(rvec).T + tvec
        err = np.linalg.norm(_pixels(camera, pc, float(camera.matrix[0, 0])) - uv, axis=1)
        pnp_in = int((err < options.ransac_px).sum())
    else:
        rvec, tvec, inl = _pnp(camera, points, uv, options.ransac_px, options.min_correspondences)
        pnp_in = int(inl.sum())
    rvec, tvec, err = _refine_pose(
        camera,
        points,
        uv,
        rvec,
        tvec,
        options.loss,
        options.f_scale,
        options.outlier_factor,
        options.outlier_floor_px,
    )
    record = RecoveredCamera(
        name=camera.name,
        correspondences=len(points),
        pnp_inliers=pnp_in,
        initial_median_px=float(np.median(err)),
        initial_focal_px=float(camera.matrix[0, 0]),
    )
    return rvec, tvec, err, record


@dataclass
class _KeypointObservations:
    """Every usable detection of a triangulated point, one row per detection."""

    frame_of: np.ndarray  # (P,) frame of each triangulated point
    kp_of: np.ndarray  # (P,) keypoint of each triangulated point
    frame: np.ndarray  # (m,) frame of each detection
    camera: np.ndarray  # (m,) rig index of its camera
    keypoint: np.ndarray  # (m,) its keypoint
    point: np.ndarray  # (m,) its triangulated point
    uv: np.ndarray  # (m, 2) its pixels
    is_known: np.ndarray  # (m,) seen by a known camera


def _keypoint_observations(
    seen: np.ndarray, has_point: np.ndarray, detections: np.ndarray, known_idx: list[int]
) -> _KeypointObservations:
    """The detections ``seen (N, C, M)`` of the triangulated points ``has_point (N, M)``."""
    frame_of, kp_of = np.nonzero(has_point)
    point_id = np.full(has_point.shape, -1)
    point_id[frame_of, kp_of] = np.arange(frame_of.size)
    f_idx, c_idx, k_idx = np.nonzero(seen)
    return _KeypointObservations(
        frame_of=frame_of,
        kp_of=kp_of,
        frame=f_idx,
        camera=c_idx,
        keypoint=k_idx,
        point=point_id[f_idx, k_idx],
        uv=detections[f_idx, c_idx, k_idx],
        is_known=np.isin(c_idx, known_idx),
    )


def _initial_inliers(
    obs: _KeypointObservations,
    cameras: list[Camera],
    tri: np.ndarray,
    start_err: np.ndarray,
    options: RecoveryOptions,
) -> np.ndarray:
    """The known cameras' inliers of the triangulation and the unknown ones' at their starts."""
    norms0 = start_err[obs.frame, obs.camera, obs.keypoint]
    floor = options.outlier_floor_px
    inlier = np.zeros(len(obs.camera), dtype=bool)
    for c, cam in enumerate(cameras):
        sel = obs.camera == c
        if not np.any(sel):
            continue
        if np.any(obs.is_known[sel]):
            points = tri[obs.frame[sel], obs.keypoint[sel]]
            err = np.linalg.norm(cam.project(points) - obs.uv[sel], axis=1)
            inlier[sel] = err < options.triangulation_px
        else:
            limit = max(options.outlier_factor * float(np.median(norms0[sel])), floor)
            inlier[sel] = norms0[sel] <= limit
    return inlier


# --------------------------------------------------------------------------- adjustment rounds


@dataclass
class _Bundle:
    """The last round of the adjustment."""

    problem: _Joint
    result: _Solution
    rvecs: np.ndarray  # (n_moving, 3)
    tvecs: np.ndarray  # (n_moving, 3)
    focal_scale: np.ndarray  # (n_moving,) log focal scale
    points: np.ndarray  # (P, 3) every triangulated point, adjusted where active
    active: np.ndarray  # (P,) points estimated in the last round
    rounds: list[_Solution] = field(default_factory=list)

    @property
    def focal(self) -> np.ndarray:
        """Focal lengths ``fx`` (px) of the unknown cameras."""
        if self.problem.estimate_focal:
            return self.problem.focal0 * np.exp(self.focal_scale)
        return self.problem.focal0


def _adjust(
    cameras: list[Camera],
    moving: list[int],
    obs: _KeypointObservations,
    points: np.ndarray,
    poses: list[tuple[np.ndarray, np.ndarray]],
    inlier: np.ndarray,
    options: RecoveryOptions,
) -> _Bundle:
    """Solve-and-reject rounds of the joint adjustment, until the inliers settle."""
    focal0 = np.array([float(cameras[c].matrix[0, 0]) for c in moving])
    rvecs, tvecs = np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses])
    focal_scale = np.zeros(len(moving))
    rounds: list[_Solution] = []
    for _ in range(options.max_rounds):
        active = _anchored(obs, inlier)
        keep = inlier & active[obs.point]
        _check_enough_kept(obs, keep, cameras, moving, options.min_correspondences)
        problem, renumber = _round_problem(
            cameras, moving, focal0, obs, keep, active, points, options
        )
        x0 = problem.pack(rvecs, tvecs, points[active])
        if options.estimate_focal:
            x0[6 : problem.n_cam_params : 7] = focal_scale
        result = _solve(problem, x0, options.loss, options.f_scale, options.max_iterations)
        rounds.append(result)
        cams = result.x[: problem.n_cam_params].reshape(len(moving), problem.block)
        rvecs, tvecs = cams[:, :3].copy(), cams[:, 3:6].copy()
        if options.estimate_focal:
            focal_scale = cams[:, 6].copy()
        points = points.copy()
        points[active] = problem.unpack(result.x)[3]
        new_inlier = _inliers_at(problem, result.x, obs, renumber, active, keep, options)
        changed = int(np.sum(new_inlier != inlier))
        inlier = new_inlier
        if changed <= STABLE_FRACTION * len(inlier):
            break
    return _Bundle(problem, result, rvecs, tvecs, focal_scale, points, active, rounds)


def _anchored(obs: _KeypointObservations, inlier: np.ndarray) -> np.ndarray:
    """Points anchored by at least two known-camera inliers, ``(P,)``."""
    anchor = np.bincount(obs.point[inlier & obs.is_known], minlength=obs.frame_of.size)
    return anchor >= 2


def _check_enough_kept(
    obs: _KeypointObservations,
    keep: np.ndarray,
    cameras: list[Camera],
    moving: list[int],
    min_correspondences: int,
) -> None:
    """Refuse an unknown camera left with too few detections consistent with the points."""
    for c in moving:
        n_obs = int(np.sum(keep & (obs.camera == c)))
        if n_obs < min_correspondences:
            raise CalibrationError(
                f"{cameras[c].name}: too few usable correspondences: only {n_obs} of its "
                f"detections remain consistent with the triangulated keypoints (at least "
                f"{min_correspondences} needed); its detections, intrinsics or "
                "synchronisation disagree with the known cameras"
            )


def _round_problem(
    cameras: list[Camera],
    moving: list[int],
    focal0: np.ndarray,
    obs: _KeypointObservations,
    keep: np.ndarray,
    active: np.ndarray,
    points: np.ndarray,
    options: RecoveryOptions,
) -> tuple[_Joint, np.ndarray]:
    """The adjustment of one round over the ``active`` points and the ``keep`` observations.

    Also returns each point's index among the active ones (-1 if inactive).
    """
    renumber = np.full(active.size, -1)
    renumber[active] = np.arange(int(active.sum()))
    line = None
    if options.straight_line_prior:
        weight = options.f_scale / options.line_sigma_m
        line = _initial_line(points[active], obs.frame_of[active], weight)
    problem = _Joint(
        cameras=cameras,
        moving=moving,
        focal0=focal0,
        estimate_focal=options.estimate_focal,
        cam_index=obs.camera[keep],
        point_index=renumber[obs.point[keep]],
        image_points=obs.uv[keep],
        n_points=int(active.sum()),
        line=line,
    )
    return problem, renumber


def _inliers_at(
    problem: _Joint,
    x: np.ndarray,
    obs: _KeypointObservations,
    renumber: np.ndarray,
    active: np.ndarray,
    keep: np.ndarray,
    options: RecoveryOptions,
) -> np.ndarray:
    """Inliers among all observations at the solution ``x``: within each camera's limit."""
    full = replace(
        problem,
        cam_index=obs.camera,
        point_index=np.maximum(renumber[obs.point], 0),
        image_points=obs.uv,
    )
    norms = np.linalg.norm(full.errors(x), axis=1)
    norms[~active[obs.point]] = np.inf
    floor = options.outlier_floor_px
    inlier = np.zeros(len(obs.camera), dtype=bool)
    for c in range(len(problem.cameras)):
        sel = obs.camera == c
        if not np.any(sel & keep):
            continue
        limit = max(options.outlier_factor * float(np.median(norms[sel & keep])), floor)
        inlier[sel] = norms[sel] <= limit
    return inlier


def _initial_line(points: np.ndarray, frames: np.ndarray, weight: float) -> _StraightLine:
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
    return _StraightLine(o0, d0, e1, e2, weight, frames)


# --------------------------------------------------------------------------- the result


def _add_rounds(report: FromAnimalReport, bundle: _Bundle) -> None:
    """Solver statistics of every round, and how the last one stopped."""
    for result in bundle.rounds:
        report.rounds += 1
        report.nfev += result.nfev
        report.njev += result.njev
        report.iterations.append(result.iterations)
    report.converged = bundle.result.converged
    report.message = bundle.result.message


def _report_unknown_cameras(
    report: FromAnimalReport,
    bundle: _Bundle,
    final: np.ndarray,
    obs: _KeypointObservations,
    unknown: list[str],
    options: RecoveryOptions,
) -> None:
    """Errors, inliers and uncertainties of each recovered camera; refuses undetermined ones.

    ``final`` are the errors (px) of the last round's observations at its solution.
    """
    problem = bundle.problem
    cov, _ = _camera_covariance(problem, bundle.result.x, options.loss, options.f_scale)
    b = problem.block
    for j, (name, c) in enumerate(zip(unknown, problem.moving, strict=True)):
        rec = report.cameras[name]
        sel = problem.cam_index == c
        errs = final[sel]
        block = cov[b * j : b * (j + 1), b * j : b * (j + 1)]
        rec.rotation_sd_deg, rec.position_sd_m = _pose_sd(bundle.rvecs[j], bundle.tvecs[j], block)
        rec.observations = int(np.sum((obs.camera == c) & bundle.active[obs.point]))
        rec.inliers = int(sel.sum())
        rec.outliers = rec.observations - rec.inliers
        rec.rms_px = float(np.sqrt(np.mean(errs**2)))
        rec.median_px = float(np.median(errs))
        rec.p90_px = float(np.percentile(errs, 90))
        rec.focal_px = float(bundle.focal[j])
        if options.estimate_focal:
            rec.focal_sd_px = float(bundle.focal[j] * math.sqrt(max(float(block[6, 6]), 0.0)))
        _check_determined(rec, options)


def _check_determined(rec: RecoveredCamera, options: RecoveryOptions) -> None:
    """Refuse a recovered camera whose orientation (or focal length) the keypoints leave open."""
    rot_sd, pos_sd = rec.rotation_sd_deg, rec.position_sd_m
    limit = options.max_rotation_sd_deg
    if not (math.isfinite(rot_sd) and math.isfinite(pos_sd) and rot_sd <= limit):
        raise CalibrationError(
            f"{rec.name}: degenerate geometry: its orientation is not determined by the "
            f"keypoints (standard deviation {rot_sd:.2f} deg > {limit:g} deg); "
            "more frames or detections of it would help, or raise the limit "
            "(--max-rotation-sd, max_rotation_sd_deg) to accept so uncertain a pose"
        )
    focal_known = rec.focal_sd_px <= options.max_focal_sd_fraction * rec.focal_px
    if options.estimate_focal and not focal_known:
        raise CalibrationError(
            f"{rec.name}: degenerate geometry: its focal length is not determined by the "
            f"keypoints (fx {rec.focal_px:.0f} +- {rec.focal_sd_px:.0f} px, more than "
            f"{100 * options.max_focal_sd_fraction:g} %; the focal length trades against the "
            "distance to the animal); recover its pose with the given focal length"
        )


def _report_solution(
    report: FromAnimalReport,
    bundle: _Bundle,
    final: np.ndarray,
    obs: _KeypointObservations,
    names: list[str],
    known_idx: list[int],
    shape: tuple[int, ...],
) -> None:
    """The known cameras' errors, the adjusted points ``shape (N, M, 3)`` and the line."""
    problem = bundle.problem
    for c in known_idx:
        sel = problem.cam_index == c
        if np.any(sel):
            report.known_median_px[names[c]] = float(np.median(final[sel]))
    report.n_points = problem.n_points
    active = bundle.active
    points = np.full(shape, np.nan)
    points[obs.frame_of[active], obs.kp_of[active]] = bundle.points[active]
    report.points = points
    if problem.line is not None:
        offsets = problem.line_offsets(bundle.result.x)
        report.line_rms_m = float(np.sqrt(np.mean(np.sum(offsets**2, axis=1))))
        report.line_direction = problem.line_of(bundle.result.x)[1]


def _recovered_rig(rig: CameraRig, cameras: list[Camera], bundle: _Bundle) -> CameraRig:
    """The rig with the unknown cameras at their adjusted poses (and focal lengths)."""
    out = list(rig.cameras)
    for j, c in enumerate(bundle.problem.moving):
        cam = cameras[c]
        matrix = cam.matrix.copy()
        matrix[0, 0] = bundle.focal[j]
        matrix[1, 1] = bundle.focal[j] * cam.matrix[1, 1] / cam.matrix[0, 0]
        out[c] = replace(
            cam,
            matrix=matrix,
            rotation=rodrigues(bundle.rvecs[j]),
            translation=bundle.tvecs[j].copy(),
        )
    return CameraRig(out)

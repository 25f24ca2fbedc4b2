"""Initialisation: robust multi-view triangulation and a first pose trajectory."""

from __future__ import annotations

import warnings
from itertools import combinations

import numpy as np

from wildmotion.model.cameras import CameraRig, undistort
from wildmotion.model.detections import used_detections
from wildmotion.model.skeleton import Skeleton


def triangulate_linear(projections: np.ndarray, xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted linear (DLT) triangulation of many points from normalised image points.

    Parameters
    ----------
    projections : numpy.ndarray
        ``(V, 3, 4)`` the views' ``[R | t]``.
    xy : numpy.ndarray
        ``(P, V, 2)`` normalised (undistorted) image coordinates of each point in each view.
    weights : numpy.ndarray
        ``(P, V)`` weight of each view's two equations; 0 leaves a view out.

    Returns
    -------
    numpy.ndarray
        ``(P, 3)`` points, NaN where the solution is at infinity.
    """
    rows = (
        np.concatenate(
            [
                xy[..., 0, None] * projections[None, :, 2] - projections[None, :, 0],
                xy[..., 1, None] * projections[None, :, 2] - projections[None, :, 1],
            ],
            axis=1,
        )
        * np.concatenate([weights, weights], axis=1)[..., None]
    )
    _, _, vt = np.linalg.svd(rows, full_matrices=False)
    x = vt[:, -1]
    finite = np.abs(x[:, 3]) > 1e-12
    out = np.full((x.shape[0], 3), np.nan)
    out[finite] = x[finite, :3] / x[finite, 3:]
    return out


def triangulate(
    rig: CameraRig,
    detections: np.ndarray,
    likelihood: np.ndarray,
    threshold: float = 0.5,
    inlier_px: float = 15.0,
    min_angle_deg: float = 5.0,
) -> np.ndarray:
    """Robust multi-view triangulation of every keypoint in every frame.

    For each (frame, keypoint) the detections with likelihood above ``threshold`` are used. With
    three or more views, every pair is triangulated and the pair whose point agrees with the
    most views (reprojection error below ``inlier_px``) seeds a final likelihood-weighted
    triangulation from those agreeing views; gross outliers and disagreeing cameras are dropped.
    A point seen by only two views is kept if both reproject within ``inlier_px``. Points whose
    agreeing rays meet at less than ``min_angle_deg`` (e.g. two distant cameras side by side) are
    dropped: their depth is unknown. All (frame, keypoint) points are processed together.

    Parameters
    ----------
    rig : CameraRig
        Calibrated cameras (``C`` of them).
    detections : numpy.ndarray
        ``(N, C, M, 2)`` pixel detections, NaN where missing.
    likelihood : numpy.ndarray
        ``(N, C, M)`` detection confidences.
    threshold : float
        Minimum likelihood of a usable detection.
    inlier_px : float
        Reprojection error (px) below which a view agrees with a point.
    min_angle_deg : float
        Smallest acceptable largest angle between the agreeing cameras' rays (degrees).

    Returns
    -------
    numpy.ndarray
        ``(N, M, 3)`` world points (m), NaN where no consistent point exists.
    """
    n_frames, n_views, n_kp, _ = detections.shape
    # one row per (frame, keypoint) point, views along the second axis
    uv = detections.transpose(0, 2, 1, 3).reshape(-1, n_views, 2)
    usable = used_detections(detections, likelihood, threshold).transpose(0, 2, 1)
    usable = usable.reshape(-1, n_views)
    conf = np.clip(likelihood.transpose(0, 2, 1).reshape(-1, n_views), 1e-3, 1.0)
    normalised = np.zeros(uv.shape)
    for c, cam in enumerate(rig.cameras):
        if usable[:, c].any():
            normalised[usable[:, c], c], _ = undistort(cam, uv[usable[:, c], c])
    proj = np.stack([np.hstack([c.rotation, c.translation[:, None]]) for c in rig.cameras])
    centres = np.stack([c.center for c in rig.cameras])

    def inliers(points: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Agreeing usable views ``(P, C)`` of the points at ``rows``, and capped error sums."""
        finite = np.isfinite(points).all(axis=1)
        safe = np.where(finite[:, None], points, 0.0)
        errs = np.linalg.norm(rig.project(safe).transpose(1, 0, 2) - uv[rows], axis=-1)
        depth = safe @ proj[:, 2, :3].T + proj[:, 2, 3]
        seen = usable[rows]
        ok = seen & (errs < inlier_px) & (depth > 0) & finite[:, None]
        capped = np.minimum(np.nan_to_num(errs, nan=inlier_px), inlier_px)
        return ok, np.where(finite, np.where(seen, capped, 0.0).sum(axis=1), np.inf)

    n_points = uv.shape[0]
    best = np.zeros((n_points, n_views), bool)
    best_count = np.full(n_points, -1)
    best_score = np.full(n_points, np.inf)
    for a, b in combinations(range(n_views), 2):
        pair = usable[:, a] & usable[:, b]
        if not pair.any():
            continue
        rows = np.flatnonzero(pair)
        views = [a, b]  # the pair's equations only: the other views' would be rows of zeros
        seed = triangulate_linear(proj[views], normalised[rows][:, views], conf[rows][:, views])
        ok, score = inliers(seed, rows)
        count = ok.sum(axis=1)
        # the first pair with the most agreeing views, then the smallest capped error, wins
        old_count, old_score = best_count[rows], best_score[rows]
        better = (
            ok[:, a]
            & ok[:, b]
            & ((count > old_count) | ((count == old_count) & (score < old_score)))
        )
        won = rows[better]
        best[won], best_count[won], best_score[won] = ok[better], count[better], score[better]
    out = np.full((n_points, 3), np.nan)
    rows = np.flatnonzero(best.sum(axis=1) >= 2)
    if rows.size:
        points = triangulate_linear(proj, normalised[rows], np.where(best[rows], conf[rows], 0.0))
        agree = inliers(points, rows)[0]
        rays = points[:, None, :] - centres[None]
        rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
        cosines = np.einsum("pcd,pkd->pck", rays, rays)
        both = agree[:, :, None] & agree[:, None, :]
        widest = np.where(both, cosines, np.inf).min(axis=(1, 2))  # largest angle's cosine
        keep = (agree.sum(axis=1) >= 2) & (widest <= np.cos(np.radians(min_angle_deg)))
        out[rows[keep]] = points[keep]
    return out.reshape(n_frames, n_kp, 3)


def _fill_gaps(values: np.ndarray) -> np.ndarray:
    """Linearly interpolate NaN rows of ``(N, D)`` over the frame index (edges held)."""
    out = values.copy()
    idx = np.arange(values.shape[0])
    for d in range(values.shape[1]):
        good = np.isfinite(values[:, d])
        if good.any():
            out[:, d] = np.interp(idx, idx[good], values[good, d])
    return out


def initial_coordinates(skeleton: Skeleton, points: np.ndarray, params) -> np.ndarray:
    """A first guess of the generalised coordinates from triangulated markers.

    The base is placed at the centre of the torso markers and turned to face the direction from
    the tail-side to the head-side markers (no running direction is assumed); all joint angles
    are set to the middle of their limits or zero.

    Parameters
    ----------
    skeleton : Skeleton
        The body model.
    points : numpy.ndarray
        ``(N, M, 3)`` triangulated markers in skeleton marker order (NaN allowed).
    params : SegmentParameters
        Segment dimensions of the subject.

    Returns
    -------
    numpy.ndarray
        ``(N, n_dof)`` coordinates.
    """
    from wildmotion.skeleton.kinematics import marker_positions

    n_frames = points.shape[0]
    if not np.isfinite(points).any():
        raise ValueError("no keypoint could be triangulated from two or more agreeing cameras")
    # Where do markers sit along the body axis in the model's rest pose (facing -x)?
    rest = marker_positions(skeleton, np.zeros((1, skeleton.n_dof)), params)[0]
    along = -rest[:, 0]  # larger = further towards the head
    head_side = along > np.median(along)
    with warnings.catch_warnings():  # frames without a point on one side are NaN, filled below
        warnings.simplefilter("ignore", RuntimeWarning)
        centre = np.nanmean(points, axis=1)
        head = np.nanmean(points[:, head_side], axis=1)
        tail = np.nanmean(points[:, ~head_side], axis=1)
    forward = _fill_gaps(head - tail)
    forward_mean = np.nanmean(forward, axis=0)
    forward = np.where(np.isfinite(forward), forward, forward_mean)
    yaw = np.unwrap(np.arctan2(-forward[:, 1], -forward[:, 0]))
    centre = _fill_gaps(centre)
    # shift the base so that the rest-pose marker centroid matches the observed one
    q = np.zeros((n_frames, skeleton.n_dof))
    lower, upper = skeleton.lower, skeleton.upper
    bounded = np.isfinite(lower) & np.isfinite(upper)
    mid = 0.5 * (np.where(bounded, lower, 0.0) + np.where(bounded, upper, 0.0))
    inside = (lower <= 0) & (upper >= 0)
    q[:] = np.where(inside, 0.0, mid)
    offset = rest.mean(axis=0)
    cos, sin = np.cos(yaw), np.sin(yaw)
    world_offset = np.stack(
        [cos * offset[0] - sin * offset[1], sin * offset[0] + cos * offset[1]], 1
    )
    q[:, 0:2] = centre[:, :2] - world_offset
    q[:, 2] = centre[:, 2] - offset[2]
    q[:, 3] = yaw
    return q

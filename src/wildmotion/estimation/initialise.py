"""Initialisation: robust multi-view triangulation and a first pose trajectory."""

from __future__ import annotations

import warnings
from itertools import combinations

import numpy as np

from wildmotion.cameras import CameraRig, undistort_pixels
from wildmotion.skeleton.spec import Skeleton


def _dlt(projections: np.ndarray, xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Weighted linear triangulation from normalised image points.

    ``projections (V, 3, 4)`` are ``[R | t]``, ``xy (V, 2)`` normalised coordinates.
    """
    rows = []
    for p, (x, y), w in zip(projections, xy, weights, strict=True):
        rows.append(w * (x * p[2] - p[0]))
        rows.append(w * (y * p[2] - p[1]))
    _, _, vt = np.linalg.svd(np.asarray(rows))
    x = vt[-1]
    return x[:3] / x[3] if abs(x[3]) > 1e-12 else np.full(3, np.nan)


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
    dropped: their depth is unknown.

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
    usable = (likelihood > threshold) & np.isfinite(detections).all(axis=-1)
    normalised = np.full(detections.shape, np.nan)
    for c, cam in enumerate(rig.cameras):
        mask = usable[:, c]
        if mask.any():
            normalised[:, c][mask] = undistort_pixels(cam, detections[:, c][mask])
    proj = np.stack([np.hstack([c.rotation, c.translation[:, None]]) for c in rig.cameras])
    centres = np.stack([c.center for c in rig.cameras])
    min_cos = np.cos(np.radians(min_angle_deg))
    out = np.full((n_frames, n_kp, 3), np.nan)
    for k in range(n_frames):
        for m in range(n_kp):
            views = np.flatnonzero(usable[k, :, m])
            if views.size < 2:
                continue
            uv = detections[k, views, m]
            conf = np.clip(likelihood[k, views, m], 1e-3, 1.0)

            def inliers(point: np.ndarray, views=views, uv=uv) -> tuple[np.ndarray, float]:
                if not np.isfinite(point).all():
                    return np.zeros(views.size, bool), np.inf
                errs = np.array(
                    [
                        np.linalg.norm(rig.cameras[v].project(point) - uv[i])
                        for i, v in enumerate(views)
                    ]
                )
                depth = np.array([(proj[v, 2, :3] @ point + proj[v, 2, 3]) for v in views])
                ok = (errs < inlier_px) & (depth > 0)
                return ok, float(np.sum(np.minimum(errs, inlier_px)))

            best, best_key = None, None
            for i, j in combinations(range(views.size), 2):
                sel = [i, j]
                pt = _dlt(proj[views[sel]], normalised[k, views[sel], m], conf[sel])
                ok, score = inliers(pt)
                key = (int(ok.sum()), -score)
                if ok[sel].all() and (best_key is None or key > best_key):
                    best, best_key = ok, key
            if best is None or best.sum() < 2:
                continue
            pt = _dlt(proj[views[best]], normalised[k, views[best], m], conf[best])
            agree = views[inliers(pt)[0]]
            if agree.size >= 2 and _widest_ray_cosine(centres[agree], pt) <= min_cos:
                out[k, m] = pt
    return out


def _widest_ray_cosine(centres: np.ndarray, point: np.ndarray) -> float:
    """Cosine of the largest angle between the rays from ``centres`` to ``point``."""
    rays = point - centres
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return float(np.min(rays @ rays.T))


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

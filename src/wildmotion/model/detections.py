"""Which 2D detections count, and their reprojection errors.

One definition of a *used* detection serves the fit, the metrics, the figures, the exports and
the calibration: its pixels are finite and its likelihood is strictly above the threshold
(:func:`used_detections`). Arrays follow the trial's axes: ``(frame, view, keypoint)`` for
likelihoods and ``(frame, view, keypoint, 2)`` for pixels and residuals.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def used_detections(
    pixels: np.ndarray, likelihood: np.ndarray | None, threshold: float
) -> np.ndarray:
    """Mask of the detections that count: finite pixels and ``likelihood > threshold``.

    Parameters
    ----------
    pixels : numpy.ndarray
        ``(..., 2)`` detections in px, or residuals (projection minus detection), NaN where
        there is no detection.
    likelihood : numpy.ndarray or None
        Confidences ``(...)`` (NaN counts as below any threshold); None: every finite pixel
        pair counts.
    threshold : float
        Likelihood threshold (strict).

    Returns
    -------
    numpy.ndarray
        Boolean mask of shape ``pixels.shape[:-1]``.

    Raises
    ------
    ValueError
        If ``likelihood`` does not have the shape ``pixels.shape[:-1]``.
    """
    uv = np.asarray(pixels, dtype=float)
    used = np.isfinite(uv).all(axis=-1)
    if likelihood is None:
        return used
    lik = np.asarray(likelihood, dtype=float)
    if lik.shape != used.shape:
        raise ValueError(f"likelihood shape {lik.shape} does not match the detections {used.shape}")
    with np.errstate(invalid="ignore"):
        return used & (lik > threshold)


def detection_errors(
    residual: np.ndarray, likelihood: np.ndarray | None, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Reprojection error ``||r_uv||_2`` (px) of every detection and which detections count.

    Parameters
    ----------
    residual : numpy.ndarray
        Residuals ``(frame, view, keypoint, 2)`` in px, NaN where there is no detection.
    likelihood : numpy.ndarray or None
        Confidences ``(frame, view, keypoint)``; None counts every finite residual.
    threshold : float
        Likelihood threshold (strict).

    Returns
    -------
    errors, used : numpy.ndarray
        ``(frame, view, keypoint)`` each: the norms, and :func:`used_detections` of the
        residuals.

    Raises
    ------
    ValueError
        If ``residual`` is not ``(frame, view, keypoint, 2)`` or ``likelihood`` does not match.
    """
    res = np.asarray(residual, dtype=float)
    if res.ndim != 4 or res.shape[-1] != 2:
        raise ValueError(f"residual must have shape (frame, view, keypoint, 2), got {res.shape}")
    return np.linalg.norm(res, axis=-1), used_detections(res, likelihood, threshold)


def view_errors(
    residual: np.ndarray,
    likelihood: np.ndarray | None,
    threshold: float,
    views: Sequence[str],
) -> dict[str, np.ndarray]:
    """Reprojection errors (px) of the used detections, per view.

    Parameters
    ----------
    residual : numpy.ndarray
        Residuals ``(frame, view, keypoint, 2)`` in px.
    likelihood : numpy.ndarray or None
        Confidences ``(frame, view, keypoint)``; None counts every finite residual.
    threshold : float
        Likelihood threshold (strict).
    views : sequence of str
        View names, in the order of the view axis.

    Returns
    -------
    dict of str to numpy.ndarray
        Per view, the 1-D errors of its used detections (frame-major order).

    Raises
    ------
    ValueError
        If the number of view names does not match the view axis.
    """
    errors, used = detection_errors(residual, likelihood, threshold)
    names = [str(v) for v in views]
    if len(names) != errors.shape[1]:
        raise ValueError(f"{len(names)} view names given for {errors.shape[1]} views")
    return {name: errors[:, i][used[:, i]] for i, name in enumerate(names)}


def keypoint_reprojection(
    residual: np.ndarray, likelihood: np.ndarray, threshold: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame and keypoint: mean reprojection error, cameras counted and mean likelihood.

    Over the used detections (:func:`used_detections` of the residuals): the mean of
    ``||r_uv||_2`` (px), their number, and the mean of their likelihoods; NaN error and score
    where no camera counts. These are the ``error``, ``ncams`` and ``score`` of Anipose's 3D
    tables.

    Parameters
    ----------
    residual : numpy.ndarray
        Residuals ``(frame, view, keypoint, 2)`` in px, NaN where there is no detection.
    likelihood : numpy.ndarray
        Detection confidences ``(frame, view, keypoint)``.
    threshold : float, optional
        Likelihood threshold (strict), by default 0.5.

    Returns
    -------
    error, n_views, score : numpy.ndarray
        ``(frame, keypoint)`` each; ``n_views`` is an integer array.
    """
    errors, used = detection_errors(residual, likelihood, threshold)
    n_views = used.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        error = np.where(used, errors, 0.0).sum(axis=1) / n_views
        score = np.where(used, np.asarray(likelihood, dtype=float), 0.0).sum(axis=1) / n_views
    return error, n_views, score

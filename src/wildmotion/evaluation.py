"""Evaluation metrics: each one a small pure function with its definition in the docstring.

The metric functions take numpy arrays and return numbers or tables; :func:`evaluate_estimate`
applies them to an estimate dataset (layout in :mod:`wildmotion.model.estimate`) and collects
the results in an :class:`EvaluationReport` (printed by :mod:`wildmotion.cli.tables`). Which
detections count is :func:`wildmotion.model.detections.used_detections`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
import xarray as xr

from wildmotion.model.detections import detection_errors
from wildmotion.model.estimate import frame_rate, pck_head_markers, rig_from_estimate

#: Name of the row of :func:`reprojection_stats` that pools all views.
ALL_VIEWS = "all"


def _nanmean(values: np.ndarray, axis: int | None = None) -> Any:
    """Mean ignoring NaN; NaN (without a warning) where there is nothing to average."""
    values = np.asarray(values, dtype=float)
    finite = np.isfinite(values)
    count = finite.sum(axis=axis)
    total = np.where(finite, values, 0.0).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _norm_stats(norms: np.ndarray) -> dict[str, float]:
    """``n``, mean, median and 90th percentile of a 1-D array of finite values."""
    if norms.size == 0:
        return {"n": 0, "mean": math.nan, "median": math.nan, "p90": math.nan}
    return {
        "n": int(norms.size),
        "mean": float(np.mean(norms)),
        "median": float(np.median(norms)),
        "p90": float(np.percentile(norms, 90)),
    }


def reprojection_stats(
    residual: np.ndarray,
    likelihood: np.ndarray | None,
    threshold: float = 0.5,
    views: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Summarise reprojection residuals per view and over all views.

    For every detection ``(frame, view, keypoint)`` the error is the Euclidean norm
    ``e = ||r_uv||_2`` (px) of its residual ``r_uv = projection - detection``. Only detections
    with ``likelihood > threshold`` and a finite residual are counted. For each view and for all
    views pooled (row ``"all"``) the table gives ``n`` (number of detections), ``mean``,
    ``median`` and ``p90`` (90th percentile, linear interpolation) of ``e``; NaN where ``n = 0``.

    Parameters
    ----------
    residual : numpy.ndarray
        Residuals ``(frame, view, keypoint, 2)`` in px, NaN where there is no detection.
    likelihood : numpy.ndarray or None
        Detection confidences ``(frame, view, keypoint)``; None counts every finite residual.
    threshold : float, optional
        Likelihood threshold (strict), by default 0.5.
    views : sequence of str, optional
        View names, by default ``"0"``, ``"1"``, ...

    Returns
    -------
    pandas.DataFrame
        Index ``view`` (each view, then ``"all"``), columns ``n``, ``mean``, ``median``, ``p90``.
    """
    norms, valid = detection_errors(residual, likelihood, threshold)
    n_views = norms.shape[1]
    names = [str(i) for i in range(n_views)] if views is None else [str(v) for v in views]
    if len(names) != n_views:
        raise ValueError(f"{len(names)} view names given for {n_views} views")
    rows = {name: _norm_stats(norms[:, i][valid[:, i]]) for i, name in enumerate(names)}
    rows[ALL_VIEWS] = _norm_stats(norms[valid])
    table = pd.DataFrame.from_dict(rows, orient="index", columns=["n", "mean", "median", "p90"])
    table["n"] = table["n"].astype(int)
    table.index.name = "view"
    return table


def _check_positions(estimate: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    est = np.asarray(estimate, dtype=float)
    ref = np.asarray(reference, dtype=float)
    if est.shape != ref.shape or est.ndim != 3 or est.shape[-1] != 3:
        raise ValueError(
            f"positions must both have shape (frame, keypoint, 3), got {est.shape} and {ref.shape}"
        )
    return est, ref


def _centre(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Subtract each frame's mean over the markers that are finite in both arrays."""
    both = np.isfinite(est).all(-1) & np.isfinite(ref).all(-1)  # (frame, keypoint)
    mask = both[..., None]
    est_c = _nanmean(np.where(mask, est, np.nan), axis=1)  # (frame, 3)
    ref_c = _nanmean(np.where(mask, ref, np.nan), axis=1)
    return est - est_c[:, None, :], ref - ref_c[:, None, :]


def keypoint_position_errors(
    estimate_positions: np.ndarray, reference_positions: np.ndarray, centred: bool = False
) -> np.ndarray:
    """Mean position error of each keypoint, in mm.

    ``d_kj = ||X_kj - Y_kj||_2`` for frame ``k`` and keypoint ``j``; the error of keypoint ``j``
    is ``1000 * mean_k d_kj`` over the frames where both positions are finite (NaN if none).
    With ``centred=True`` each array first has, per frame, its mean over the keypoints that
    are finite in both arrays subtracted (the MPJPE convention).

    Parameters
    ----------
    estimate_positions, reference_positions : numpy.ndarray
        Positions ``(frame, keypoint, 3)`` in metres, NaN where unknown.
    centred : bool, optional
        Remove each frame's mean position first, by default False.

    Returns
    -------
    numpy.ndarray
        Error per keypoint ``(keypoint,)`` in mm.
    """
    est, ref = _check_positions(estimate_positions, reference_positions)
    if centred:
        est, ref = _centre(est, ref)
    dist = np.linalg.norm(est - ref, axis=-1)
    return 1000.0 * _nanmean(dist, axis=0)


def mpe(estimate_positions: np.ndarray, reference_positions: np.ndarray) -> float:
    """Mean position error (MPE) in mm.

    ``MPE = mean_j (1000 * mean_k ||X_kj - Y_kj||_2)``: the mean over keypoints ``j`` of each
    keypoint's mean Euclidean distance over frames ``k`` (see :func:`keypoint_position_errors`),
    ignoring NaN (a pair with a NaN is skipped; a keypoint with no valid frame is left out).

    Parameters
    ----------
    estimate_positions, reference_positions : numpy.ndarray
        Positions ``(frame, keypoint, 3)`` in metres.

    Returns
    -------
    float
        MPE in mm (NaN if no pair is valid).
    """
    return float(_nanmean(keypoint_position_errors(estimate_positions, reference_positions)))


def mpjpe(estimate_positions: np.ndarray, reference_positions: np.ndarray) -> float:
    """Mean per-joint position error (MPJPE) in mm: the MPE after centring each frame.

    From both arrays, each frame's mean position over the keypoints finite in both arrays is
    subtracted; then ``MPJPE = mean_j (1000 * mean_k ||X'_kj - Y'_kj||_2)`` ignoring NaN, as
    in :func:`mpe`.

    Parameters
    ----------
    estimate_positions, reference_positions : numpy.ndarray
        Positions ``(frame, keypoint, 3)`` in metres.

    Returns
    -------
    float
        MPJPE in mm (NaN if no pair is valid).
    """
    errors = keypoint_position_errors(estimate_positions, reference_positions, centred=True)
    return float(_nanmean(errors))


class PCKResult(NamedTuple):
    """Result of :func:`pck`: fraction of correct keypoints and number evaluated."""

    fraction: float
    count: int


def _pck_masks(
    pred_uv: np.ndarray, label_uv: np.ndarray, nose: int, eyes: Sequence[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks ``(evaluated, correct)`` of shape ``(..., keypoint)`` and ``eligible`` ``(...)``."""
    pred = np.asarray(pred_uv, dtype=float)
    lab = np.asarray(label_uv, dtype=float)
    if pred.shape != lab.shape or pred.ndim < 2 or pred.shape[-1] != 2:
        raise ValueError(
            f"pred_uv and label_uv must both have shape (..., keypoint, 2), got {pred.shape} "
            f"and {lab.shape}"
        )
    eyes = list(eyes)
    if not eyes:
        raise ValueError("at least one eye keypoint index is needed")
    labelled = np.isfinite(lab).all(axis=-1)
    nose_uv = lab[..., nose, :]
    eye_dist = np.stack([np.linalg.norm(lab[..., e, :] - nose_uv, axis=-1) for e in eyes], -1)
    ref_length = _nanmean(eye_dist, axis=-1)
    eligible = labelled[..., nose] & labelled[..., eyes].any(axis=-1)
    evaluated = labelled & eligible[..., None]
    err = np.linalg.norm(pred - lab, axis=-1)
    with np.errstate(invalid="ignore"):
        correct = evaluated & (err < ref_length[..., None])
    return evaluated, correct, eligible


def pck(pred_uv: np.ndarray, label_uv: np.ndarray, nose: int, eyes: Sequence[int]) -> PCKResult:
    """Percentage of correct keypoints (PCK) with the nose-eye length as threshold.

    Paper definition: a labelled keypoint is correct if its reprojection error
    ``||pred_uv - label_uv||_2`` (px) is smaller than the nose-eye segment length ``L`` in px,
    measured on the labels of the same image. Only images (e.g. ``(frame, view)``) where the nose
    and at least one eye are labelled are evaluated, and in them every labelled keypoint
    (the nose and eyes included). The paper does not say how two visible eyes are combined:
    here ``L`` is the mean of the two nose-eye distances (with one eye visible, that eye's
    distance). A labelled keypoint without a prediction (NaN) counts as incorrect.

    Parameters
    ----------
    pred_uv : numpy.ndarray
        Predicted (reprojected) pixels ``(..., keypoint, 2)``.
    label_uv : numpy.ndarray
        Labelled pixels, same shape, NaN where not labelled.
    nose : int
        Index of the nose along the keypoint axis.
    eyes : sequence of int
        Indices of the eyes (one or two).

    Returns
    -------
    PCKResult
        ``fraction`` correct (0-1, NaN if nothing is evaluated) and ``count`` of keypoints
        evaluated.
    """
    evaluated, correct, _ = _pck_masks(pred_uv, label_uv, nose, eyes)
    count = int(evaluated.sum())
    fraction = float(correct.sum()) / count if count else math.nan
    return PCKResult(fraction, count)


def align_frames(a: xr.Dataset, b: xr.Dataset) -> tuple[xr.Dataset, xr.Dataset]:
    """Restrict two datasets to the frames (and keypoints) they share, matched by label.

    Frames keep the order of ``a``; keypoints too (only where both datasets have a
    ``keypoint`` coordinate). Other dimensions are left alone.

    Parameters
    ----------
    a, b : xarray.Dataset
        Datasets with a ``frame`` coordinate.

    Returns
    -------
    tuple of xarray.Dataset
        ``a`` and ``b`` on the common frames and keypoints, in the same order.

    Raises
    ------
    ValueError
        If they have no frame or no keypoint in common.
    """
    frames_b = set(b["frame"].values.tolist())
    frames = [f for f in a["frame"].values.tolist() if f in frames_b]
    if not frames:
        raise ValueError("the datasets have no frame in common")
    sel: dict[str, list[Any]] = {"frame": frames}
    if "keypoint" in a.coords and "keypoint" in b.coords:
        kp_b = {str(k) for k in b["keypoint"].values}
        keypoints = [k for k in a["keypoint"].values if str(k) in kp_b]
        if not keypoints:
            raise ValueError("the datasets have no keypoint in common")
        sel["keypoint"] = keypoints
    return a.sel(sel), b.sel(sel)


#: Name of the row of :func:`grf_errors` that pools all feet.
ALL_FEET = "all"

#: Columns of :func:`grf_errors`, in order (units in the names: N, N s, %).
GRF_COLUMNS = (
    "n_z",
    "rmse_z_N",
    "rmse_z_pct_peak",
    "peak_z_est_N",
    "peak_z_meas_N",
    "impulse_est_Ns",
    "impulse_meas_Ns",
    "impulse_err_pct",
    "impulse_z_est_Ns",
    "impulse_z_meas_Ns",
    "impulse_z_err_pct",
    "n_xy",
    "rmse_xy_N",
    "impulse_xy_est_Ns",
    "impulse_xy_meas_Ns",
    "impulse_xy_err_pct",
)


def _rmse(diff: np.ndarray) -> float:
    """Root mean square of a 1-D array; NaN if it is empty."""
    return float(np.sqrt(np.mean(diff**2))) if diff.size else math.nan


def _pct_error(estimate: float, measured: float) -> float:
    """``100 * (estimate - measured) / |measured|``; NaN where ``measured`` is 0 or not finite."""
    if not (math.isfinite(estimate) and math.isfinite(measured)) or measured == 0.0:
        return math.nan
    return 100.0 * (estimate - measured) / abs(measured)


def _grf_row(est: np.ndarray, meas: np.ndarray, dt: float) -> dict[str, float]:
    """The :func:`grf_errors` metrics pooled over all entries of ``(frame, foot, 3)`` arrays."""
    ez, mz = est[..., 2], meas[..., 2]
    vz = np.isfinite(ez) & np.isfinite(mz)
    n_z = int(vz.sum())
    rmse_z = _rmse(ez[vz] - mz[vz])
    peak_est = float(ez[vz].max()) if n_z else math.nan
    peak_meas = float(mz[vz].max()) if n_z else math.nan
    pct_peak = 100.0 * rmse_z / peak_meas if n_z and peak_meas > 0 else math.nan
    imp_z_est = float(ez[vz].sum()) * dt if n_z else math.nan
    imp_z_meas = float(mz[vz].sum()) * dt if n_z else math.nan

    mag_est = np.linalg.norm(est, axis=-1)  # NaN where any component is NaN
    horizontal = meas[..., :2]
    horizontal_or_0 = np.where(np.isfinite(horizontal), horizontal, 0.0)
    mag_meas = np.sqrt(mz**2 + np.sum(horizontal_or_0**2, axis=-1))  # NaN where Fz is NaN
    vm = np.isfinite(mag_est) & np.isfinite(mag_meas)
    imp_est = float(mag_est[vm].sum()) * dt if vm.any() else math.nan
    imp_meas = float(mag_meas[vm].sum()) * dt if vm.any() else math.nan

    eh, mh = est[..., :2], horizontal
    vh = np.isfinite(eh) & np.isfinite(mh)
    n_xy = int(vh.sum())
    imp_xy_est = float(np.abs(eh[vh]).sum()) * dt if n_xy else math.nan
    imp_xy_meas = float(np.abs(mh[vh]).sum()) * dt if n_xy else math.nan
    return {
        "n_z": n_z,
        "rmse_z_N": rmse_z,
        "rmse_z_pct_peak": pct_peak,
        "peak_z_est_N": peak_est,
        "peak_z_meas_N": peak_meas,
        "impulse_est_Ns": imp_est,
        "impulse_meas_Ns": imp_meas,
        "impulse_err_pct": _pct_error(imp_est, imp_meas),
        "impulse_z_est_Ns": imp_z_est,
        "impulse_z_meas_Ns": imp_z_meas,
        "impulse_z_err_pct": _pct_error(imp_z_est, imp_z_meas),
        "n_xy": n_xy,
        "rmse_xy_N": _rmse(eh[vh] - mh[vh]),
        "impulse_xy_est_Ns": imp_xy_est,
        "impulse_xy_meas_Ns": imp_xy_meas,
        "impulse_xy_err_pct": _pct_error(imp_xy_est, imp_xy_meas),
    }


def grf_errors(
    estimate_grf: np.ndarray,
    measured_grf: np.ndarray,
    fps: float,
    feet: Sequence[str] | None = None,
) -> pd.DataFrame:
    """Compare estimated ground reaction forces (GRF) with force-plate measurements.

    Both arrays are ``(frame, foot, space)`` in N on the same frames and feet, ``space`` =
    ``(x, y, z)`` (world axes, z up). Every metric is computed for each foot (its frames) and,
    in the row ``"all"``, pooled over all feet and frames; ``dt = 1 / fps``. Zeros outside
    contact (foot in the air) are ordinary values and count wherever they are finite.

    - **Vertical** (``Fz``), over the ``(frame, foot)`` entries where both ``Fz`` are finite
      (``n_z`` of them): ``rmse_z_N = sqrt(mean (Fz_est - Fz_meas)^2)``, the reference's
      definition (RMSE over all feet x all frames, zeros included); ``peak_z_est_N`` and
      ``peak_z_meas_N`` = max of ``Fz`` over those entries (per foot, or over all feet and
      frames for ``"all"``); ``rmse_z_pct_peak = 100 * rmse_z_N / peak_z_meas_N`` (NaN if the
      peak is not positive); vertical impulse ``impulse_z_{est,meas}_Ns = sum Fz * dt``.
    - **Magnitude**: ``impulse_{est,meas}_Ns = sum ||F||_2 * dt`` over the entries where both
      magnitudes are finite. The force plates keep only the dominant horizontal component per
      contact frame (the other is NaN, and its magnitude is at most that of the kept one):
      for the measured magnitude a NaN ``Fx`` or ``Fy`` is taken as 0 (a slight underestimate),
      while a NaN ``Fz`` leaves the entry out. The estimate needs all three components finite.
    - **Horizontal**, over the ``(frame, foot, component)`` entries with ``component`` in
      ``(x, y)`` where both the measured and the estimated component are finite (``n_xy``; in
      contact this is the dominant component only, outside contact both zeros):
      ``rmse_xy_N = sqrt(mean (F_est - F_meas)^2)``, and the horizontal impulse
      ``impulse_xy_{est,meas}_Ns = sum |F_c| * dt`` (absolute values, so that braking and
      propulsion do not cancel).
    - Impulse errors ``impulse*_err_pct = 100 * (est - meas) / |meas|`` (signed; NaN if the
      measured impulse is 0).

    A metric with no valid entry is NaN.

    Parameters
    ----------
    estimate_grf : numpy.ndarray
        Estimated GRF ``(frame, foot, 3)`` in N, NaN where not evaluated.
    measured_grf : numpy.ndarray
        Force-plate GRF, same shape and frames, NaN where unknown.
    fps : float
        Frame rate (Hz); the impulse time step is ``1 / fps``.
    feet : sequence of str, optional
        Foot names (row labels), by default ``"0"``, ``"1"``, ...

    Returns
    -------
    pandas.DataFrame
        Index ``foot`` (each foot, then ``"all"``), columns :data:`GRF_COLUMNS`: ``n_z``,
        ``rmse_z_N``, ``rmse_z_pct_peak``, ``peak_z_est_N``, ``peak_z_meas_N``,
        ``impulse_est_Ns``, ``impulse_meas_Ns``, ``impulse_err_pct``, ``impulse_z_est_Ns``,
        ``impulse_z_meas_Ns``, ``impulse_z_err_pct``, ``n_xy``, ``rmse_xy_N``,
        ``impulse_xy_est_Ns``, ``impulse_xy_meas_Ns``, ``impulse_xy_err_pct``.

    Raises
    ------
    ValueError
        If the shapes differ or are not ``(frame, foot, 3)``, ``fps`` is not positive, or the
        number of foot names does not match.
    """
    est = np.asarray(estimate_grf, dtype=float)
    meas = np.asarray(measured_grf, dtype=float)
    if est.shape != meas.shape or est.ndim != 3 or est.shape[-1] != 3:
        raise ValueError(
            f"GRF arrays must both have shape (frame, foot, 3), got {est.shape} and {meas.shape}"
        )
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    n_feet = est.shape[1]
    names = [str(i) for i in range(n_feet)] if feet is None else [str(f) for f in feet]
    if len(names) != n_feet:
        raise ValueError(f"{len(names)} foot names given for {n_feet} feet")
    dt = 1.0 / float(fps)
    rows = {
        name: _grf_row(est[:, j : j + 1], meas[:, j : j + 1], dt) for j, name in enumerate(names)
    }
    rows[ALL_FEET] = _grf_row(est, meas, dt)
    table = pd.DataFrame.from_dict(rows, orient="index", columns=list(GRF_COLUMNS))
    table["n_z"] = table["n_z"].astype(int)
    table["n_xy"] = table["n_xy"].astype(int)
    table.index.name = "foot"
    return table


def align_grf(
    estimate_grf: xr.DataArray, measured_grf: xr.DataArray
) -> tuple[xr.DataArray, xr.DataArray]:
    """Restrict two GRF arrays to the frames and feet they share, matched by label.

    Frames and feet keep the order of ``estimate_grf`` (feet are matched by their names as
    strings); both results are ``(frame, foot, space)`` with ``space`` = ``x, y, z``.

    Parameters
    ----------
    estimate_grf, measured_grf : xarray.DataArray
        GRF with dims ``frame``, ``foot`` and ``space`` (e.g. the estimate's ``grf`` and
        :func:`wildmotion.io.forceplates.load_force_plates`).

    Returns
    -------
    tuple of xarray.DataArray
        ``estimate_grf`` and ``measured_grf`` on the common frames and feet.

    Raises
    ------
    ValueError
        If a dimension is missing or they have no frame or no foot in common.
    """
    arrays = []
    for name, grf in (("estimate", estimate_grf), ("force-plate", measured_grf)):
        missing = {"frame", "foot", "space"} - set(grf.dims)
        if missing:
            raise ValueError(f"the {name} GRF lacks the dims {sorted(missing)}")
        arrays.append(grf.transpose("frame", "foot", "space").sel(space=["x", "y", "z"]))
    est, meas = arrays
    meas_frames = set(meas["frame"].values.tolist())
    frames = [f for f in est["frame"].values.tolist() if f in meas_frames]
    if not frames:
        raise ValueError("the estimate and the force plates have no frame in common")
    meas_feet = {str(f): f for f in meas["foot"].values.tolist()}
    feet = [f for f in est["foot"].values.tolist() if str(f) in meas_feet]
    if not feet:
        raise ValueError(
            "the estimate and the force plates have no foot in common: "
            f"{[str(f) for f in est['foot'].values]} vs {sorted(meas_feet)}"
        )
    return (
        est.sel(frame=frames, foot=feet),
        meas.sel(frame=frames, foot=[meas_feet[str(f)] for f in feet]),
    )


#: Columns of :func:`contact_timing`'s table.
CONTACT_COLUMNS = (
    "foot",
    "status",
    "plate_start",
    "plate_end",
    "start",
    "end",
    "touchdown_frames",
    "liftoff_frames",
    "touchdown_ms",
    "liftoff_ms",
)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges (inclusive) of the runs of True of a 1-D mask."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def contact_timing(
    contact: xr.DataArray, force_plates: xr.DataArray, fps: float, threshold_n: float = 0.0
) -> pd.DataFrame:
    """Touchdown and lift-off of each stance of an estimate against the force plates.

    Parameters
    ----------
    contact : xarray.DataArray
        ``(frame, foot)`` contact mask of the estimate (nonzero where the foot carries load).
    force_plates : xarray.DataArray
        Force-plate GRF ``(frame, foot, space)`` in N
        (:func:`~wildmotion.io.forceplates.load_force_plates`); its windows are
        :func:`~wildmotion.io.forceplates.plate_contacts` on the estimate's frames.
    fps : float
        Frame rate (Hz), for the errors in ms.
    threshold_n : float
        Plate force (N) above which a foot is loaded.

    Returns
    -------
    pandas.DataFrame
        One row per plate stance (index ``<foot> <start>-<end>``, plate frames), then one per
        estimated stance that overlaps none (``<foot> extra <start>-<end>``); columns
        :data:`CONTACT_COLUMNS`: ``status`` ``matched``, ``missed`` or ``extra``, the windows
        (frames, inclusive), and the errors estimate minus plate (positive: late) in frames
        and ms, NaN where the plate window is cut by the record (that edge is not seen) or the
        stance is missed. An estimated stance matches the plate stance of its foot it overlaps
        most.

    Raises
    ------
    ValueError
        If the two share no frame or no foot.
    """
    from wildmotion.io.forceplates import plate_contacts

    mask = contact.transpose("frame", "foot")
    frames = [int(f) for f in mask["frame"].to_numpy()]
    shared = [f for f in frames if f in set(force_plates["frame"].to_numpy().astype(int).tolist())]
    feet = [str(f) for f in mask["foot"].to_numpy()]
    plate_feet = {str(f) for f in force_plates["foot"].to_numpy()}
    feet = [f for f in feet if f in plate_feet]
    if not shared or not feet:
        raise ValueError("the estimate's contacts and the force plates share no frame or foot")
    plates = force_plates.sel(frame=shared)
    ms = 1000.0 / fps
    rows: dict[str, dict[str, Any]] = {}
    for foot in feet:
        on = np.asarray(mask.sel(foot=foot, frame=shared).to_numpy(), dtype=float) > 0
        estimated = [(shared[a], shared[b]) for a, b in _runs(np.nan_to_num(on))]
        used: set[int] = set()
        for pc in (c for c in plate_contacts(plates, threshold_n) if c.foot == foot):
            overlap = [min(b, pc.end) - max(a, pc.start) + 1 for a, b in estimated]
            row: dict[str, Any] = dict.fromkeys(CONTACT_COLUMNS, math.nan)
            row.update(foot=foot, plate_start=pc.start, plate_end=pc.end, status="missed")
            if overlap and max(overlap) > 0:
                i = int(np.argmax(overlap))
                used.add(i)
                start, end = estimated[i]
                row.update(status="matched", start=start, end=end)
                if not pc.open_start:
                    row["touchdown_frames"] = start - pc.start
                if not pc.open_end:
                    row["liftoff_frames"] = end - pc.end
                row["touchdown_ms"] = row["touchdown_frames"] * ms
                row["liftoff_ms"] = row["liftoff_frames"] * ms
            rows[f"{foot} {pc.start}-{pc.end}"] = row
        for i, (start, end) in enumerate(estimated):
            if i not in used:
                row = dict.fromkeys(CONTACT_COLUMNS, math.nan)
                row.update(foot=foot, status="extra", start=start, end=end)
                rows[f"{foot} extra {start}-{end}"] = row
    table = pd.DataFrame.from_dict(rows, orient="index", columns=list(CONTACT_COLUMNS))
    table.index.name = "stance"
    return table


def contact_timing_summary(table: pd.DataFrame) -> dict[str, float]:
    """Counts and median absolute edge errors of a :func:`contact_timing` table.

    Returns
    -------
    dict
        ``stances``, ``missed``, ``extra`` (counts) and ``median_touchdown_frames``,
        ``median_liftoff_frames``, ``median_touchdown_ms``, ``median_liftoff_ms`` (medians of
        the absolute errors over the timed edges; NaN without any).
    """
    out: dict[str, float] = {
        "stances": int((table["status"] != "extra").sum()),
        "missed": int((table["status"] == "missed").sum()),
        "extra": int((table["status"] == "extra").sum()),
    }
    for edge in ("touchdown", "liftoff"):
        for unit in ("frames", "ms"):
            values = np.abs(table[f"{edge}_{unit}"].to_numpy(dtype=float))
            values = values[np.isfinite(values)]
            out[f"median_{edge}_{unit}"] = float(np.median(values)) if values.size else math.nan
    return out


#: Columns of :func:`torque_agreement`.
TORQUE_AGREEMENT_COLUMNS = ("joints", "frames", "mean_r", "pooled_r", "rmse", "rmse_pct_peak")


def torque_agreement(
    torque: xr.DataArray, reference: xr.DataArray, groups: dict[str, Sequence[str]]
) -> pd.DataFrame:
    """How closely two joint-torque series agree, per group of joints.

    Parameters
    ----------
    torque, reference : xarray.DataArray
        ``(frame, joint)`` torques in the same units and sign convention; compared on the
        frames both have, where both are finite.
    groups : dict of str to sequence of str
        Joint names per group (e.g. the model's ``joint_groups``); joints missing from either
        series are left out.

    Returns
    -------
    pandas.DataFrame
        Index: each group, then ``"all"``. Columns :data:`TORQUE_AGREEMENT_COLUMNS`: the
        number of joints and frames, ``mean_r`` the mean over the joints of each joint's
        Pearson correlation, ``pooled_r`` the correlation of the group's values pooled,
        ``rmse`` (the series' units) and ``rmse_pct_peak`` (in % of the reference's largest
        ``|torque|`` in the group).
    """
    a, b = xr.align(torque, reference, join="inner", exclude=["joint"])
    known = set(map(str, a["joint"].values)) & set(map(str, b["joint"].values))
    rows = {}
    named = {g: [j for j in js if j in known] for g, js in groups.items()}
    named["all"] = [j for js in named.values() for j in js]
    for group, joints in named.items():
        x = a.sel(joint=joints).transpose("frame", "joint").to_numpy()
        y = b.sel(joint=joints).transpose("frame", "joint").to_numpy()
        ok = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
        x, y = x[ok], y[ok]
        if not joints or len(x) < 3:
            rows[group] = [len(joints), len(x), *[math.nan] * 4]
            continue
        per_joint = [np.corrcoef(x[:, j], y[:, j])[0, 1] for j in range(len(joints))]
        diff = x - y
        peak = float(np.abs(y).max())
        rmse = _rmse(diff)
        rows[group] = [
            len(joints),
            len(x),
            float(np.nanmean(per_joint)),
            float(np.corrcoef(x.ravel(), y.ravel())[0, 1]),
            rmse,
            100.0 * rmse / peak if peak > 0 else math.nan,
        ]
    table = pd.DataFrame.from_dict(rows, orient="index", columns=list(TORQUE_AGREEMENT_COLUMNS))
    table.index.name = "group"
    return table


@dataclass
class EvaluationReport:
    """Metrics of one estimate.

    Attributes
    ----------
    trial : str
        Trial name (estimate attr ``trial``).
    method : str
        Estimation method (estimate attr ``method``).
    likelihood_threshold : float
        Detections with likelihood above this count in ``reprojection``.
    n_frames : int
        Frames in the estimate.
    reprojection : pandas.DataFrame
        :func:`reprojection_stats` of the estimate's residuals: index ``view`` (each view, then
        ``"all"``), columns ``n``, ``mean``, ``median``, ``p90`` (px).
    reference_method : str or None
        Method of the reference the positions were compared with.
    n_frames_compared : int or None
        Frames shared with the reference.
    mpe_mm, mpjpe_mm : float or None
        :func:`mpe` and :func:`mpjpe` against the reference (mm).
    position_per_keypoint : pandas.DataFrame or None
        Index ``keypoint``; columns ``mpe_mm``, ``mpjpe_mm`` and ``n_frames`` (frames where both
        positions are finite).
    pck : float or None
        :func:`pck` fraction (0-1) against hand labels.
    pck_count : int or None
        Keypoints evaluated by PCK.
    pck_images : int or None
        Images ``(frame, view)`` eligible for PCK.
    pck_per_keypoint : pandas.DataFrame or None
        Index ``keypoint``; columns ``n`` (evaluated) and ``fraction`` (correct).
    grf : pandas.DataFrame or None
        :func:`grf_errors` of the estimate's ``grf`` against the force plates: index ``foot``
        (each foot, then ``"all"``), columns :data:`GRF_COLUMNS` (N, N s, %).
    grf_prior_bound : pandas.DataFrame or None
        Sinusoidal K-FTE only (estimate attr ``grf_prior_bound_frames``): index ``foot``,
        columns ``stance``, ``floor`` and ``ceiling``, the stance frames and how many of them
        have the vertical GRF on the floor or ceiling of the prior's band (there the force
        came from the prior, not from the motion).
    contact_timing : pandas.DataFrame or None
        :func:`contact_timing` of the estimate's ``contact`` against the force plates: each
        stance's touchdown and lift-off error (frames and ms).
    """

    trial: str
    method: str
    likelihood_threshold: float
    n_frames: int
    reprojection: pd.DataFrame
    reference_method: str | None = None
    n_frames_compared: int | None = None
    mpe_mm: float | None = None
    mpjpe_mm: float | None = None
    position_per_keypoint: pd.DataFrame | None = None
    pck: float | None = None
    pck_count: int | None = None
    pck_images: int | None = None
    pck_per_keypoint: pd.DataFrame | None = None
    grf: pd.DataFrame | None = None
    grf_prior_bound: pd.DataFrame | None = None
    contact_timing: pd.DataFrame | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible dict (NaN becomes None).

        Returns
        -------
        dict
            Keys ``trial``, ``method``, ``likelihood_threshold``, ``n_frames``,
            ``reprojection`` (``{view: {n, mean, median, p90}}``), ``position`` (None or
            ``{reference_method, n_frames, mpe_mm, mpjpe_mm, per_keypoint: {keypoint: {...}}}``),
            ``pck`` (None or ``{fraction, count, n_images, per_keypoint: {keypoint: {n,
            fraction}}}``), ``grf`` and ``grf_prior_bound`` (None or
            ``{row: {column: value}}``), ``contact_timing`` (None or ``{stances: {row:
            {column: value}}, summary: contact_timing_summary}``).
        """
        out: dict[str, Any] = {
            "trial": self.trial,
            "method": self.method,
            "likelihood_threshold": _json_number(self.likelihood_threshold),
            "n_frames": int(self.n_frames),
            "reprojection": _table_to_dict(self.reprojection),
            "position": None,
            "pck": None,
            "grf": None if self.grf is None else _table_to_dict(self.grf),
            "grf_prior_bound": None
            if self.grf_prior_bound is None
            else _table_to_dict(self.grf_prior_bound),
            "contact_timing": None
            if self.contact_timing is None
            else {
                "stances": _table_to_dict(self.contact_timing),
                "summary": {
                    k: _json_number(v)
                    for k, v in contact_timing_summary(self.contact_timing).items()
                },
            },
        }
        if self.mpe_mm is not None:
            out["position"] = {
                "reference_method": self.reference_method,
                "n_frames": self.n_frames_compared,
                "mpe_mm": _json_number(self.mpe_mm),
                "mpjpe_mm": _json_number(self.mpjpe_mm),
                "per_keypoint": _table_to_dict(self.position_per_keypoint),
            }
        if self.pck is not None:
            out["pck"] = {
                "fraction": _json_number(self.pck),
                "count": self.pck_count,
                "n_images": self.pck_images,
                "per_keypoint": _table_to_dict(self.pck_per_keypoint),
            }
        return out


def _json_number(value: Any) -> Any:
    """Python number, with NaN and infinities as None."""
    if value is None:
        return None
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _table_to_dict(table: pd.DataFrame | None) -> dict[str, dict[str, Any]] | None:
    """``{row: {column: value}}`` with JSON-compatible values."""
    if table is None:
        return None
    return {
        str(idx): {str(col): _json_number(row[col]) for col in table.columns}
        for idx, row in table.iterrows()
    }


def _project_labels(
    estimate: xr.Dataset, labels: xr.DataArray
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Reproject the estimate into the labelled images: ``pred, label (frame, view, kp, 2)``."""
    rig = rig_from_estimate(estimate)
    missing = {"frame", "view", "keypoint", "uv"} - set(labels.dims)
    if missing:
        raise ValueError(f"labels need dims (frame, view, keypoint, uv); missing {sorted(missing)}")
    est_frames = set(estimate["frame"].values.tolist())
    frames = [f for f in labels["frame"].values.tolist() if f in est_frames]
    views = [str(v) for v in labels["view"].values if str(v) in rig.names]
    est_kps = {str(k) for k in estimate["keypoint"].values}
    keypoints = [str(k) for k in labels["keypoint"].values if str(k) in est_kps]
    if not frames or not views or not keypoints:
        raise ValueError(
            "the labels share no frame, view or keypoint with the estimate "
            f"({len(frames)} frames, {len(views)} views, {len(keypoints)} keypoints in common)"
        )
    lab = labels.sel(frame=frames, view=views, keypoint=keypoints)
    if "uv" in lab.coords:
        lab = lab.sel(uv=["u", "v"])
    lab_uv = lab.transpose("frame", "view", "keypoint", "uv").values.astype(float)
    pos = estimate["position"].sel(frame=frames, keypoint=keypoints)
    pos = pos.transpose("frame", "keypoint", "space").sel(space=["x", "y", "z"]).values
    pred_uv = np.stack([rig[v].project(pos) for v in views], axis=1)
    return pred_uv, lab_uv, keypoints


def evaluate_estimate(
    estimate: xr.Dataset,
    reference: xr.Dataset | None = None,
    labels: xr.DataArray | None = None,
    threshold: float = 0.5,
    *,
    nose: str | None = None,
    eyes: Sequence[str] | None = None,
    force_plates: xr.DataArray | None = None,
) -> EvaluationReport:
    """Evaluate an estimate.

    - Always: :func:`reprojection_stats` of ``reprojection_residual`` (with ``likelihood`` and
      ``threshold`` where the estimate has likelihoods).
    - With ``reference``: :func:`mpe`, :func:`mpjpe` and :func:`keypoint_position_errors` of
      ``position`` on the frames and keypoints both share (:func:`align_frames`).
    - With ``labels``: :func:`pck` of ``position`` reprojected through the estimate's cameras
      (attr ``cameras``) against the labels, on the frames, views and keypoints both share;
      the head size from the model's PCK markers (attr ``pck_head_markers``: nose, then eyes)
      unless ``nose`` and ``eyes`` are given.
    - With ``force_plates`` and where the estimate has ``grf(frame, foot, space)`` (N):
      :func:`grf_errors` on the frames and feet both share (:func:`align_grf`), with the frame
      rate of the estimate (:func:`wildmotion.model.estimate.frame_rate`), else that of the
      force plates; and where it has ``contact(frame, foot)``, :func:`contact_timing` of its
      stances against the plates' windows.
    - Where the estimate has the attr ``grf_prior_bound_frames`` (sinusoidal K-FTE): its
      counts per foot as ``grf_prior_bound``.

    Parameters
    ----------
    estimate : xarray.Dataset
        The estimate (layout in :mod:`wildmotion.model.estimate`).
    reference : xarray.Dataset, optional
        A dataset with ``position(frame, keypoint, space)`` in m, e.g. from
        :func:`wildmotion.io.estimate.read_reference_npz`.
    labels : xarray.DataArray, optional
        Hand labels ``(frame, view, keypoint, uv)`` in px, NaN where not labelled; ``frame`` is
        the camera-1 frame (as in the estimate) and ``view`` the camera name.
    threshold : float, optional
        Likelihood threshold of the reprojection statistics, by default 0.5.
    nose : str, optional
        Nose keypoint name for PCK, by default the first of the estimate's
        ``pck_head_markers``.
    eyes : sequence of str, optional
        Eye keypoint names for PCK, by default the others of ``pck_head_markers``.
    force_plates : xarray.DataArray, optional
        Force-plate GRF ``(frame, foot, space)`` in N, NaN where unknown, as from
        :func:`wildmotion.io.forceplates.load_force_plates`; ignored if the estimate has no
        ``grf``.

    Returns
    -------
    EvaluationReport
        The metrics; fields of the parts not computed are None.

    Raises
    ------
    ValueError
        Where a comparison is asked for but the data share nothing (frames, keypoints, views,
        feet), PCK's head markers are unknown, or the GRF frame rate is unknown.
    """
    residual = estimate["reprojection_residual"].transpose("frame", "view", "keypoint", "uv")
    likelihood = None
    if "likelihood" in estimate.data_vars:
        likelihood = estimate["likelihood"].transpose("frame", "view", "keypoint").values
    report = EvaluationReport(
        trial=str(estimate.attrs.get("trial", "")),
        method=str(estimate.attrs.get("method", "")),
        likelihood_threshold=float(threshold),
        n_frames=int(estimate.sizes["frame"]),
        reprojection=reprojection_stats(
            residual.values, likelihood, threshold, views=[str(v) for v in residual["view"].values]
        ),
    )
    if reference is not None:
        est, ref = align_frames(estimate, reference)
        est_pos = est["position"].transpose("frame", "keypoint", "space").sel(space=["x", "y", "z"])
        ref_pos = ref["position"].transpose("frame", "keypoint", "space").sel(space=["x", "y", "z"])
        x, y = est_pos.values, ref_pos.values
        both = np.isfinite(x).all(-1) & np.isfinite(y).all(-1)
        report.reference_method = str(reference.attrs.get("method", "")) or None
        report.n_frames_compared = int(est.sizes["frame"])
        report.mpe_mm = mpe(x, y)
        report.mpjpe_mm = mpjpe(x, y)
        report.position_per_keypoint = pd.DataFrame(
            {
                "mpe_mm": keypoint_position_errors(x, y),
                "mpjpe_mm": keypoint_position_errors(x, y, centred=True),
                "n_frames": both.sum(axis=0).astype(int),
            },
            index=pd.Index([str(k) for k in est_pos["keypoint"].values], name="keypoint"),
        )
    if labels is not None:
        nose, eyes = _head_markers(estimate, nose, eyes)
        pred_uv, lab_uv, keypoints = _project_labels(estimate, labels)
        needed = [nose, *eyes]
        absent = [k for k in needed if k not in keypoints]
        if absent:
            raise ValueError(
                f"PCK needs the keypoints {needed}; not labelled or estimated: {absent}"
            )
        evaluated, correct, eligible = _pck_masks(
            pred_uv, lab_uv, keypoints.index(nose), [keypoints.index(e) for e in eyes]
        )
        count = int(evaluated.sum())
        report.pck = float(correct.sum()) / count if count else math.nan
        report.pck_count = count
        report.pck_images = int(eligible.sum())
        n_kp = evaluated.sum(axis=(0, 1))
        with np.errstate(invalid="ignore", divide="ignore"):
            frac = np.where(n_kp > 0, correct.sum(axis=(0, 1)) / np.maximum(n_kp, 1), np.nan)
        report.pck_per_keypoint = pd.DataFrame(
            {"n": n_kp.astype(int), "fraction": frac},
            index=pd.Index(keypoints, name="keypoint"),
        )
    if force_plates is not None and "grf" in estimate.data_vars:
        est_grf, meas_grf = align_grf(estimate["grf"], force_plates)
        report.grf = grf_errors(
            est_grf.values,
            meas_grf.values,
            _grf_frame_rate(estimate, force_plates),
            feet=[str(f) for f in est_grf["foot"].values],
        )
        if "contact" in estimate.data_vars:
            report.contact_timing = contact_timing(
                estimate["contact"], force_plates, _grf_frame_rate(estimate, force_plates)
            )
    bound = estimate.attrs.get("grf_prior_bound_frames")
    if isinstance(bound, dict) and bound:
        report.grf_prior_bound = pd.DataFrame.from_dict(bound, orient="index")[
            ["stance", "floor", "ceiling"]
        ].rename_axis("foot")
    return report


def _head_markers(
    estimate: xr.Dataset, nose: str | None, eyes: Sequence[str] | None
) -> tuple[str, list[str]]:
    """PCK's nose and eyes: as given, else from the estimate's ``pck_head_markers``."""
    head = pck_head_markers(estimate)
    if nose is None:
        if not head:
            raise ValueError(
                "PCK needs the head markers (nose, then eyes): the estimate records no "
                "'pck_head_markers' (fit it again with this version of wildmotion, or give "
                "nose and eyes)"
            )
        nose = head[0]
    if eyes is None:
        eyes = [m for m in head if m != nose]
    return nose, list(eyes)


def _grf_frame_rate(estimate: xr.Dataset, force_plates: xr.DataArray) -> float:
    """Frame rate (Hz) of the estimate, else of the force plates."""
    fps = frame_rate(estimate) or frame_rate(force_plates)
    if fps is None:
        raise ValueError(
            "cannot compare GRF impulses: the estimate has no attr 'fps' and no usable 'time' "
            "coordinate"
        )
    return fps


#: Share of an estimate's frames a reference must cover to be compared with it.
MIN_SHARED_FRAMES = 0.5
#: Median distance (m) between an estimate's and a reference's keypoints beyond which the
#: reference is taken for another trial's (a body length: no fit of the same animal is that far).
MAX_REFERENCE_DISTANCE_M = 0.5


def check_reference_matches(estimate: xr.Dataset, reference: xr.Dataset, source: str) -> None:
    """Refuse a reference of another trial: its name, its frames or its positions.

    Raises
    ------
    ValueError
        Naming ``source`` and what does not match, with how to compare anyway.
    """
    hint = "; pass --force (force=True) to compare anyway"
    ours, theirs = estimate.attrs.get("trial"), reference.attrs.get("trial")
    if ours and theirs and ours != theirs:
        raise ValueError(f"{source}: is a reference of trial {theirs!r}, not {ours!r}{hint}")
    frames = estimate["frame"].to_numpy()
    shared = np.intersect1d(frames, reference["frame"].to_numpy())
    if shared.size < MIN_SHARED_FRAMES * frames.size:
        raise ValueError(
            f"{source}: covers {shared.size} of the estimate's {frames.size} frames "
            f"({frames[0]}..{frames[-1]}); it does not look like this trial's reference{hint}"
        )
    keypoints = [k for k in estimate["keypoint"].values if k in reference["keypoint"].values]
    if not keypoints:
        raise ValueError(f"{source}: has none of the estimate's keypoints{hint}")
    sel = {"frame": shared, "keypoint": keypoints}
    gap = np.linalg.norm(
        estimate["position"].sel(sel).to_numpy() - reference["position"].sel(sel).to_numpy(),
        axis=-1,
    )
    distance = float(np.nanmedian(gap)) if np.isfinite(gap).any() else np.inf
    if distance > MAX_REFERENCE_DISTANCE_M:
        raise ValueError(
            f"{source}: its keypoints are a median {distance:.2f} m from the estimate's, more "
            f"than {MAX_REFERENCE_DISTANCE_M} m; it does not look like this trial's reference"
            f"{hint}"
        )


def check_plates_match(estimate: xr.Dataset, plates: xr.DataArray, source: str) -> None:
    """Refuse plates of another trial: feet the estimate lacks, or loads outside its frames.

    Raises
    ------
    ValueError
        Naming ``source`` and what does not match, with how to compare anyway.
    """
    hint = "; pass --force (force=True) to compare anyway"
    feet = [str(f) for f in plates["foot"].values]
    unknown = sorted(set(feet) - {str(f) for f in estimate["foot"].values})
    if unknown:
        raise ValueError(
            f"{source}: has feet {unknown} that the estimate's model does not have "
            f"({[str(f) for f in estimate['foot'].values]}){hint}"
        )
    loaded = plates["frame"].to_numpy()[(np.abs(plates.fillna(0.0)).sum(("foot", "space")) > 0)]
    frames = estimate["frame"].to_numpy()
    inside = np.isin(loaded, frames)
    if loaded.size and inside.mean() < MIN_SHARED_FRAMES:
        raise ValueError(
            f"{source}: {int(inside.sum())} of its {loaded.size} loaded frames lie in the "
            f"estimate's frames {frames[0]}..{frames[-1]}; they do not look like this trial's "
            f"plates{hint}"
        )

"""Left-out-camera check: how well a reconstruction predicts a camera it was not given.

With no truth at hand, the accuracy a user can check on their own recording is how well a fit of
all cameras but one predicts the one left out. :func:`left_out_camera` leaves each camera out in
turn, fits the others (:func:`wildmotion.api.fit` on :func:`without_cameras` of the trial),
projects the fitted markers into the left-out camera and compares them with its detections
(those that count, :func:`~wildmotion.model.detections.used_detections`). The camera with the
largest median error is the one the reconstruction predicts worst.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from wildmotion.estimation.fte import FteOptions
from wildmotion.estimation.kfte import KfteOptions
from wildmotion.model.cameras import Camera
from wildmotion.model.detections import used_detections
from wildmotion.model.trial import Trial

#: Columns of :func:`left_out_camera`'s table (index ``camera``).
COLUMNS = ("n", "median_px", "mean_px", "p90_px", "worst")


@dataclass(frozen=True)
class LeftOutProgress:
    """Where a :func:`left_out_camera` run is, as its ``progress`` callback receives it.

    Attributes
    ----------
    camera : str
        The camera left out now (or the last one, once ``done == total``).
    done, total : int
        Cameras finished and cameras to leave out.
    """

    camera: str
    done: int
    total: int


def without_cameras(trial: Trial, cameras: Sequence[str]) -> Trial:
    """The trial with ``cameras`` removed: rig, detections, likelihoods, offsets, pose files.

    The returned trial shares the other fields (frames, contacts, model, metadata) with
    ``trial``; its ``metadata`` is a copy whose ``cameras`` list no longer names them.

    Raises
    ------
    ValueError
        If a name is not one of the trial's cameras, or no camera would be left.
    """
    drop = [str(c) for c in cameras]
    unknown = sorted(set(drop) - set(trial.camera_names))
    if unknown:
        raise ValueError(
            f"{trial.path}: no camera {unknown} to leave out; its cameras are {trial.camera_names}"
        )
    keep = [c for c in trial.camera_names if c not in drop]
    if not keep:
        raise ValueError(f"{trial.path}: leaving out {drop} leaves no camera")
    rig = dataclasses.replace(trial.rig, cameras=[trial.rig[c] for c in keep])
    metadata = dict(trial.metadata)
    if isinstance(metadata.get("cameras"), list):
        metadata["cameras"] = [c for c in metadata["cameras"] if str(c) not in drop]
    return dataclasses.replace(
        trial,
        rig=rig,
        keypoints=trial.keypoints.sel(view=keep),
        likelihood=trial.likelihood.sel(view=keep),
        frame_offsets={c: v for c, v in trial.frame_offsets.items() if c in keep},
        pose_files={c: p for c, p in trial.pose_files.items() if c in keep},
        metadata=metadata,
    )


def left_out_keypoint_errors(
    camera: Camera,
    positions: np.ndarray,
    detections: np.ndarray,
    likelihood: np.ndarray,
    threshold: float,
) -> np.ndarray:
    """Pixel errors of 3D points projected into a camera, per frame and keypoint.

    Parameters
    ----------
    camera : Camera
        The left-out camera.
    positions : numpy.ndarray
        ``(frame, keypoint, 3)`` world positions (m), NaN where unknown.
    detections : numpy.ndarray
        ``(frame, keypoint, 2)`` the camera's detections (px), NaN where missing.
    likelihood : numpy.ndarray
        ``(frame, keypoint)`` their likelihoods.
    threshold : float
        Likelihood threshold (strict).

    Returns
    -------
    numpy.ndarray
        ``(frame, keypoint)`` errors ``||projection - detection||`` (px) at the used
        detections (:func:`~wildmotion.model.detections.used_detections`), NaN elsewhere; a
        used detection whose point is unknown or behind the camera has an infinite error.
    """
    used = used_detections(detections, likelihood, threshold)
    uv = camera.project_in_front(np.asarray(positions, dtype=float))
    errors = np.linalg.norm(uv - detections, axis=-1)
    return np.where(used, np.where(np.isfinite(errors), errors, np.inf), np.nan)


def left_out_errors(
    camera: Camera,
    positions: np.ndarray,
    detections: np.ndarray,
    likelihood: np.ndarray,
    threshold: float,
) -> np.ndarray:
    """The errors of :func:`left_out_keypoint_errors` at the used detections, 1-D, frame-major."""
    errors = left_out_keypoint_errors(camera, positions, detections, likelihood, threshold)
    return errors[~np.isnan(errors)]


def keypoint_medians(errors: list[np.ndarray], names: Sequence[str]) -> dict[str, float]:
    """Median error (px) of each keypoint over ``(frame, keypoint)`` arrays pooled (NaN: none)."""
    pooled = np.concatenate([np.asarray(e, dtype=float) for e in errors], axis=0)
    out = {}
    for i, name in enumerate(names):
        column = pooled[:, i][~np.isnan(pooled[:, i])]
        out[str(name)] = float(np.median(column)) if column.size else float("nan")
    return out


def error_summary(errors: np.ndarray) -> dict[str, float]:
    """``n``, ``median_px``, ``mean_px``, ``p90_px`` of 1-D pixel errors (NaN where none)."""
    errors = np.asarray(errors, dtype=float)
    if errors.size == 0:
        return {"n": 0, "median_px": np.nan, "mean_px": np.nan, "p90_px": np.nan}
    return {
        "n": int(errors.size),
        "median_px": float(np.median(errors)),
        "mean_px": float(np.mean(errors)),
        "p90_px": float(np.percentile(errors, 90)),
    }


def left_out_table(errors: dict[str, np.ndarray]) -> pd.DataFrame:
    """The table of :func:`left_out_camera` from each camera's errors (:func:`left_out_errors`).

    Index ``camera``; columns :data:`COLUMNS`; ``worst`` marks the camera of the largest
    median. ``table.attrs["median_px"]`` is the median over the cameras of their medians.
    """
    table = pd.DataFrame.from_dict(
        {cam: error_summary(e) for cam, e in errors.items()}, orient="index"
    )
    table.index.name = "camera"
    table["n"] = table["n"].astype(int)
    medians = table["median_px"]
    table["worst"] = False
    if medians.notna().any():
        table.loc[medians.idxmax(), "worst"] = True
    table.attrs["median_px"] = float(np.nanmedian(medians)) if medians.notna().any() else np.nan
    return table[list(COLUMNS)]


def left_out_record(table: pd.DataFrame) -> dict:
    """:func:`left_out_camera`'s table as plain JSON values (None where NaN)."""

    def plain(value: object) -> object:
        value = value.item() if hasattr(value, "item") else value
        return None if isinstance(value, float) and not np.isfinite(value) else value

    keypoints = table.attrs.get("keypoint_median_px", {})
    return {
        "median_px": plain(table.attrs.get("median_px", np.nan)),
        "keypoint_median_px": {k: plain(v) for k, v in keypoints.items()},
        "cameras": [
            {"camera": str(name), **{k: plain(v) for k, v in row.items()}}
            for name, row in table.iterrows()
        ],
    }


def _options_without(options: FteOptions | KfteOptions | None, camera: str):
    """``options`` with no camera weight for ``camera`` (the fit refuses unknown cameras)."""
    if options is None:
        return None
    fte = options.fte if isinstance(options, KfteOptions) else options
    if not fte.camera_weights or camera not in fte.camera_weights:
        return options
    weights = {c: w for c, w in fte.camera_weights.items() if c != camera}
    fte = dataclasses.replace(fte, camera_weights=weights or None)
    return dataclasses.replace(options, fte=fte) if isinstance(options, KfteOptions) else fte


def left_out_camera(
    trial: Trial,
    method: str = "fte",
    options: FteOptions | KfteOptions | None = None,
    cameras: Sequence[str] | None = None,
    subject: str | None = None,
    progress: Callable[[LeftOutProgress], None] | None = None,
    measure_lengths: bool = False,
) -> pd.DataFrame:
    """Leave each camera out in turn, fit the others, and compare with the one left out.

    Parameters
    ----------
    trial : Trial
        A trial read by :func:`wildmotion.load_trial` (at least three cameras: two are left
        to fit).
    method : str
        The estimator (see :func:`wildmotion.fit`).
    options : FteOptions or KfteOptions, optional
        Its options; their ``likelihood_threshold`` also picks the left-out camera's
        detections that are compared (default 0.5). A weight of the left-out camera is
        dropped for its fit.
    cameras : sequence of str, optional
        The cameras to leave out; default every camera.
    subject : str, optional
        Subject whose segment dimensions to use; default the trial's.
    progress : callable, optional
        Called with a :class:`LeftOutProgress` before each camera's fit and after the last.
    measure_lengths : bool
        Fit the other cameras with the links' lengths measured on them
        (:func:`wildmotion.model_init.measure_lengths`, the camera left out not seen) in place
        of the subject's: how well this trial's own lengths predict the camera.

    Returns
    -------
    pandas.DataFrame
        One row per left-out camera (index ``camera``): ``n`` (its detections compared),
        ``median_px``, ``mean_px``, ``p90_px`` (errors of the others' reconstruction
        projected into it) and ``worst`` (the camera of the largest median).
        ``attrs["median_px"]``: the median over the cameras; ``attrs["keypoint_median_px"]``:
        each keypoint's median error over all the left-out cameras' detections.

    Raises
    ------
    ValueError
        If a camera named is not the trial's, or fewer than three cameras are available.
    WildmotionError
        As :func:`wildmotion.fit` (e.g. the fit of the other cameras does not converge).
    """
    from wildmotion.api import fit, method_options

    chosen = list(trial.camera_names if cameras is None else cameras)
    if trial.n_views < 3:
        raise ValueError(
            f"{trial.path}: the left-out-camera check needs at least 3 cameras (2 to fit), "
            f"the trial has {trial.n_views}"
        )
    threshold = _fte_options(method_options(method, options)).likelihood_threshold
    errors: dict[str, np.ndarray] = {}
    per_keypoint = []
    for done, camera in enumerate(chosen):
        if progress is not None:
            progress(LeftOutProgress(camera, done, len(chosen)))
        others = without_cameras(trial, [camera])
        if measure_lengths:
            others = with_measured_lengths(others, subject, threshold)
        estimate = fit(others, method, _options_without(options, camera), subject)
        view = trial.camera_names.index(camera)
        per_keypoint.append(
            left_out_keypoint_errors(
                trial.rig[camera],
                estimate["position"].sel(keypoint=trial.keypoint_names).to_numpy(),
                trial.keypoints.to_numpy()[:, view],
                trial.likelihood.to_numpy()[:, view],
                threshold,
            )
        )
        errors[camera] = per_keypoint[-1][~np.isnan(per_keypoint[-1])]
    if progress is not None and chosen:
        progress(LeftOutProgress(chosen[-1], len(chosen), len(chosen)))
    table = left_out_table(errors)
    if per_keypoint:
        table.attrs["keypoint_median_px"] = keypoint_medians(per_keypoint, trial.keypoint_names)
    return table


def with_measured_lengths(
    trial: Trial, subject: str | None = None, likelihood_threshold: float = 0.5
) -> Trial:
    """The trial with its subject's link lengths (and radii) measured on its own detections.

    :func:`wildmotion.model_init.measure_lengths`; the masses are kept. ``subject`` as for
    :func:`wildmotion.fit` (default the trial's, else the model's default).
    """
    from wildmotion.model_init import measure_lengths

    model = trial.body_model()
    params = model.parameters(subject or trial.subject)  # as the fit resolves the subject
    length = measure_lengths(trial, likelihood_threshold).length
    radius = params.radius * length / params.length
    table = {
        link: (float(length[i]), float(params.mass[i]), float(radius[i]))
        for i, link in enumerate(model.link_names)
    }
    model = dataclasses.replace(model, subjects={**model.subjects, params.subject: table})
    return dataclasses.replace(trial, model=model)


def _fte_options(options: FteOptions | KfteOptions) -> FteOptions:
    return options.fte if isinstance(options, KfteOptions) else options

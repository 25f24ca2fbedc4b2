"""An estimate as a ``movement`` poses dataset (netCDF), written without importing movement.

`movement <https://movement.neuroinformatics.dev>`_ keeps pose tracks as an
:class:`xarray.Dataset` and saves and opens them as netCDF (``ds.to_netcdf`` /
``xr.open_dataset``). Its poses layout, which :func:`movement_dataset` follows (the contract of
``movement.validators.datasets.ValidPosesInputs`` in movement 0.15), is

- ``position(time, space, keypoints, individuals)``: here the estimate's 3D marker positions
  (m, the estimate's world axes, z up), ``space`` ``x``, ``y``, ``z``, one individual (the
  subject);
- ``confidence(time, keypoints, individuals)``: here the mean likelihood of the detections a
  marker was fitted to (those above the fit's likelihood threshold), NaN at frames where no
  camera saw it above the threshold (and everywhere for an estimate without likelihoods);
- coordinates ``time`` (s, the estimate's ``time``: camera-1 video frame / fps), ``space``,
  ``keypoints``, ``individuals``, and ``frame`` along ``time`` (the camera-1 video frame);
- attributes ``ds_type = "poses"``, ``fps``, ``time_unit = "seconds"``, ``source_software =
  "wildmotion"`` and ``source_file`` (the estimate file, where known), plus ``trial``,
  ``method`` and ``model`` of the estimate.

``xr.open_dataset(path)`` then gives a dataset that movement's validators, kinematics and
filters accept.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from wildmotion.model.estimate import frame_rate, reprojection_per_keypoint

#: File name of the movement export.
MOVEMENT_FILE = "movement_poses.nc"


def movement_dataset(ds: xr.Dataset) -> xr.Dataset:
    """The estimate's 3D positions as a ``movement`` poses dataset.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate (:func:`wildmotion.io.estimate.read_estimate`).

    Returns
    -------
    xarray.Dataset
        ``position(time, space, keypoints, individuals)``, ``confidence(time, keypoints,
        individuals)`` and the attributes of the module docstring.

    Raises
    ------
    ValueError
        If the estimate has no frame rate.
    """
    fps = frame_rate(ds)
    if fps is None:
        raise ValueError("the estimate has no frame rate (attribute 'fps' or a 'time' coordinate)")
    position = ds["position"].transpose("frame", "space", "keypoint").to_numpy()
    n_frames, _, n_keypoints = position.shape
    confidence = np.full((n_frames, n_keypoints), np.nan)
    if "reprojection_residual" in ds and "likelihood" in ds:
        _, n_views, score = reprojection_per_keypoint(ds)
        confidence = np.where(n_views > 0, score, np.nan)
    if "time" in ds.coords:
        time = np.asarray(ds["time"].to_numpy(), dtype=float)
    else:
        time = np.asarray(ds["frame"].to_numpy(), dtype=float) / fps
    subject = str(ds.attrs.get("subject") or "individual_0")
    out = xr.Dataset(
        {
            "position": (("time", "space", "keypoints", "individuals"), position[..., None]),
            "confidence": (("time", "keypoints", "individuals"), confidence[..., None]),
        },
        coords={
            "time": time,
            "space": ["x", "y", "z"],
            "keypoints": [str(k) for k in ds["keypoint"].to_numpy()],
            "individuals": [subject],
            "frame": ("time", np.asarray(ds["frame"].to_numpy(), dtype=np.int64)),
        },
        attrs={
            "source_software": "wildmotion",
            "ds_type": "poses",
            "fps": float(fps),
            "time_unit": "seconds",
            "source_file": str(ds.encoding.get("source") or ""),
            "trial": str(ds.attrs.get("trial", "")),
            "method": str(ds.attrs.get("method", "")),
            "model": str(ds.attrs.get("model", "")),
        },
    )
    out["position"].attrs = {"units": "m", "description": "marker positions, world axes, z up"}
    out["confidence"].attrs = {
        "units": "1",
        "description": "mean likelihood of the detections the marker was fitted to",
    }
    out["time"].attrs = {"units": "s"}
    out["frame"].attrs = {"description": "camera-1 video frame"}
    return out


def write_movement(ds: xr.Dataset, path: Path) -> None:
    """Write the estimate as a ``movement`` poses netCDF file (:func:`movement_dataset`).

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate.
    path : pathlib.Path
        Destination ``.nc`` file (written as it is; :func:`wildmotion.io.export.export_estimate`
        writes it into a staging folder first).
    """
    movement_dataset(ds).to_netcdf(path, engine="h5netcdf")

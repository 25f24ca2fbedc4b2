"""From a loaded trial to an estimate dataset (the ``estimate.nc`` contract)."""

from __future__ import annotations

import platform
import time
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
import xarray as xr

from wildmotion.estimation.fte import FteOptions, FteResult, fit_fte
from wildmotion.io.estimate import rig_to_attr
from wildmotion.skeleton.spec import SegmentParameters, Skeleton
from wildmotion.trial import Trial

METHODS = ("fte",)


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a result (provenance)."""
    out = {"python": platform.python_version()}
    for name in ("wildmotion", "casadi", "numpy", "scipy", "xarray", "opencv-python-headless"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def fit_trial(
    trial: Trial,
    skeleton: Skeleton,
    method: str = "fte",
    options: FteOptions | None = None,
    subject: str | None = None,
    verbose: bool = False,
) -> xr.Dataset:
    """Estimate the 3D motion of a trial.

    Parameters
    ----------
    trial : Trial
        A trial loaded with ``keypoint_names=skeleton.marker_names``.
    skeleton : Skeleton
        Body model.
    method : {"fte"}
        Estimator.
    options : FteOptions, optional
        Estimator options (the trial's likelihood threshold is used unless given here).
    subject : str, optional
        Subject whose segment dimensions to use; default the trial's subject.
    verbose : bool
        Print the solver's per-iteration log.

    Returns
    -------
    xarray.Dataset
        The estimate (see :func:`estimate_dataset`).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if list(trial.keypoint_names) != skeleton.marker_names:
        raise ValueError("the trial must be loaded with keypoint_names=skeleton.marker_names")
    t0 = time.perf_counter()
    params = skeleton.parameters(subject or trial.subject)
    options = options or FteOptions(likelihood_threshold=trial.likelihood_threshold)
    result = fit_fte(
        skeleton,
        params,
        trial.rig,
        trial.keypoints.to_numpy(),
        trial.likelihood.to_numpy(),
        trial.fps,
        options,
        verbose=verbose,
    )
    total = time.perf_counter() - t0
    return estimate_dataset(trial, skeleton, params, result, method, options, total)


def estimate_dataset(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    result: FteResult,
    method: str,
    options: FteOptions,
    total_time_s: float,
) -> xr.Dataset:
    """Assemble the estimate dataset of a fitted trial.

    Contains ``position(frame, keypoint, space)`` (m), ``q(frame, dof)``,
    ``joint_angle(frame, joint)`` (rad), ``reprojection_residual(frame, view, keypoint, uv)``
    (px, projection minus detection), the detections and likelihoods, the triangulated initial
    points, and provenance attributes.
    """
    frames = trial.frames
    detections = trial.keypoints.to_numpy()
    projected = trial.rig.project(result.positions).transpose(1, 0, 2, 3)  # (N, C, M, 2)
    residual = projected - detections
    joint_idx = [skeleton.dof_names.index(n) for n in skeleton.joint_angle_names]
    coords = {
        "frame": frames,
        "time": ("frame", frames / trial.fps),
        "keypoint": skeleton.marker_names,
        "space": ["x", "y", "z"],
        "view": trial.rig.names,
        "uv": ["u", "v"],
        "dof": skeleton.dof_names,
        "joint": skeleton.joint_angle_names,
    }
    stats = result.stats
    attrs: dict[str, Any] = {
        "trial": trial.name,
        "subject": params.subject,
        "model": skeleton.name,
        "fps": float(trial.fps),
        "method": method,
        "options": options.to_dict(),
        "likelihood_threshold": float(options.likelihood_threshold),
        "solver": "ipopt (CasADi, MUMPS)",
        "solver_status": stats.status,
        "success": stats.success,
        "iterations": stats.iterations,
        "ik_iterations": result.ik_stats.iterations,
        "objective": stats.objective,
        "build_time_s": result.timings["build_s"],
        "solve_time_s": result.timings["solve_s"],
        "initialisation_time_s": result.timings["triangulation_s"],
        "total_time_s": float(total_time_s),
        "ground_height_m": float(trial.ground_height),
        "body_mass_kg": params.total_mass,
        "versions": package_versions(),
        "cameras": rig_to_attr(trial.rig),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    units = {"units": "m"}
    return xr.Dataset(
        {
            "position": (("frame", "keypoint", "space"), result.positions, units),
            "q": (("frame", "dof"), result.q, {"units": "m (base_x/y/z), rad (angles)"}),
            "joint_angle": (("frame", "joint"), result.q[:, joint_idx], {"units": "rad"}),
            "reprojection_residual": (
                ("frame", "view", "keypoint", "uv"),
                residual,
                {"units": "px", "description": "projection minus detection"},
            ),
            "detection": (("frame", "view", "keypoint", "uv"), detections, {"units": "px"}),
            "likelihood": (("frame", "view", "keypoint"), trial.likelihood.to_numpy()),
            "triangulated_position": (
                ("frame", "keypoint", "space"),
                result.initial_points,
                {"units": "m", "description": "robust triangulation used to initialise"},
            ),
        },
        coords=coords,
        attrs=attrs,
    )


def mean_speed(positions: np.ndarray, fps: float) -> float:
    """Mean horizontal speed (m/s) of the keypoint centroid."""
    centre = np.nanmean(positions, axis=1)[:, :2]
    return float(np.nanmean(np.linalg.norm(np.diff(centre, axis=0), axis=1)) * fps)

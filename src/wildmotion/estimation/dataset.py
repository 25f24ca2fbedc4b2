"""A fit's results as an estimate dataset: the ``estimate.nc`` contract of model/estimate."""

from __future__ import annotations

import platform
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from wildmotion.estimation.fte import FteOptions, FteResult
from wildmotion.estimation.kfte import KfteOptions, KfteResult, track_rotation
from wildmotion.estimation.uncertainty import Uncertainty, fte_uncertainty, kfte_uncertainty
from wildmotion.model.estimate import rig_to_attr, skeleton_attrs
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.trial import Trial
from wildmotion.skeleton.kinematics import foot_positions


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a result (provenance)."""
    out = {"python": platform.python_version()}
    for name in ("wildmotion", "casadi", "numpy", "scipy", "xarray", "opencv-python-headless"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def estimate_dataset(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    result: FteResult,
    method: str,
    options: FteOptions | KfteOptions,
    total_time_s: float,
    kinetics: KfteResult | None = None,
    contact_source: str | None = None,
) -> xr.Dataset:
    """Assemble the estimate dataset of a fitted trial.

    Contains ``position(frame, keypoint, space)`` (m), ``q(frame, dof)``,
    ``joint_angle(frame, joint)`` (rad), ``reprojection_residual(frame, view, keypoint, uv)``
    (px, projection minus detection), the detections and likelihoods, the triangulated initial
    points, ``foot_position(frame, foot, space)`` (m, the feet's contact points) and provenance
    attributes. With ``kinetics``: ``torque(frame, joint)`` (N m),
    ``grf(frame, foot, space)`` (N), ``dynamics_slack(frame, base_dof)``, ``contact(frame, foot)``,
    ``grf_prior`` (the prior's profile), ``grf_prior_sd`` (its sd, for the learned prior) and
    the kinematic FTE's positions as ``fte_position``.
    Unless the options' ``uncertainty`` is off, the standard deviations ``position_sd``,
    ``q_sd``, ``joint_angle_sd``, ``foot_position_sd`` and, with ``kinetics``, ``torque_sd``
    and ``grf_sd`` (dims and units of the variable; :mod:`wildmotion.estimation.uncertainty`),
    and the ``uncertainty`` attribute (:meth:`Uncertainty.summary`); their time is counted in
    ``total_time_s``.
    """
    fte_options = options.fte if isinstance(options, KfteOptions) else options
    uncertainty = None
    if fte_options.uncertainty:
        uncertainty = fit_uncertainty(trial, skeleton, params, result, options, kinetics)
        total_time_s += uncertainty.time_s
    coords = _coordinates(trial, skeleton)
    attrs = _provenance(trial, skeleton, params, result, method, options, total_time_s, kinetics)
    q = result.q if kinetics is None else kinetics.q
    positions = result.positions if kinetics is None else kinetics.positions
    data = _kinematic_variables(trial, skeleton, params, q, positions, result.initial_points)
    if kinetics is not None:
        coords["base_dof"] = skeleton.dof_names[:6]
        data.update(_kinetic_variables(kinetics, result))
        attrs.update(_kinetic_attrs(kinetics, method, contact_source, trial.frames))
    if uncertainty is not None:
        data.update(_uncertainty_variables(skeleton, uncertainty, data))
        attrs["uncertainty"] = uncertainty.summary()
    return xr.Dataset(data, coords=coords, attrs=attrs)


def fit_uncertainty(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    result: FteResult,
    options: FteOptions | KfteOptions,
    kinetics: KfteResult | None = None,
) -> Uncertainty:
    """The per-frame standard deviations of a fit (the K-FTE's where ``kinetics`` is given).

    :func:`~wildmotion.estimation.uncertainty.fte_uncertainty` or
    :func:`~wildmotion.estimation.uncertainty.kfte_uncertainty` at the fit's solution. The
    GRF prior (its bounds and, for ``kfte-learned``, its quadratic cost, whose weight was
    chosen for the estimate's error, not as a variance) shapes the estimate but is not
    counted as information: the GRF's sd is what the detections, the equations of motion and
    the physical constraints determine (counted, the learned prior's bands held 5 % of
    arabia 06's plate forces at 1 % of the peak wide).
    """
    detections, likelihood = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    common = (skeleton, params, trial.rig, detections, likelihood, trial.fps)
    if kinetics is None:
        fte_options = options.fte if isinstance(options, KfteOptions) else options
        return fte_uncertainty(
            *common, result.q, result.positions, fte_options, optimum=result.optimum
        )
    if not isinstance(options, KfteOptions):
        raise TypeError(f"a K-FTE's uncertainty needs KfteOptions, got {type(options).__name__}")
    to_track = track_rotation(kinetics.heading)  # world = track @ to_track.T
    grf_bw = np.nan_to_num(kinetics.grf @ to_track / kinetics.body_weight)
    return kfte_uncertainty(
        *common,
        kinetics.q,
        kinetics.positions,
        grf_bw,
        kinetics.contact,
        kinetics.heading,
        kinetics.body_weight,
        options,
        optimum=kinetics.optimum,
    )


def _uncertainty_variables(
    skeleton: Skeleton, uncertainty: Uncertainty, data: dict[str, Any]
) -> dict[str, Any]:
    """``<variable>_sd`` of every variable with an sd: the variable's dims and units."""
    joint_idx = [skeleton.dof_names.index(n) for n in skeleton.joint_angle_names]
    values = {
        "position": uncertainty.position_sd,
        "q": uncertainty.q_sd,
        "joint_angle": uncertainty.q_sd[:, joint_idx],
        "foot_position": uncertainty.foot_position_sd,
        "torque": uncertainty.torque_sd,
        "grf": uncertainty.grf_sd,
    }
    note = "standard deviation (Laplace approximation at the optimum, calibrated)"
    out: dict[str, Any] = {}
    for name, sd in values.items():
        if sd is None or name not in data:
            continue
        dims, _, attrs = data[name]
        out[f"{name}_sd"] = (dims, sd, {"units": attrs["units"], "description": note})
    if uncertainty.grf_total_sd is not None and "grf" in data:
        out["grf_total_sd"] = (
            ("frame", "space"),
            uncertainty.grf_total_sd,
            {"units": "N", "description": f"{note} of the GRF summed over the feet"},
        )
    return out


def _coordinates(trial: Trial, skeleton: Skeleton) -> dict[str, Any]:
    """The estimate's coordinates: camera-1 frames and their time, and the model's names."""
    return {
        "frame": trial.frames,
        "time": ("frame", trial.frames / trial.fps, {"units": "s", "description": "frame / fps"}),
        "keypoint": skeleton.marker_names,
        "space": ["x", "y", "z"],
        "view": trial.rig.names,
        "uv": ["u", "v"],
        "dof": skeleton.dof_names,
        "joint": skeleton.joint_angle_names,
        "foot": skeleton.foot_names,
    }


def _provenance(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    result: FteResult,
    method: str,
    options: FteOptions | KfteOptions,
    total_time_s: float,
    kinetics: KfteResult | None,
) -> dict[str, Any]:
    """Attributes every estimate has: the trial, the model, the options, the solve, versions."""
    stats = result.stats if kinetics is None else kinetics.stats
    build = result.timings["build_s"] + (0.0 if kinetics is None else kinetics.timings["build_s"])
    solve = result.timings["solve_s"] + (0.0 if kinetics is None else kinetics.timings["solve_s"])
    fte_options = options.fte if isinstance(options, KfteOptions) else options
    return {
        "trial": trial.name,
        "trial_path": str(Path(trial.path).resolve()),
        "subject": params.subject,
        "model": skeleton.name,
        "fps": float(trial.fps),
        "method": method,
        "options": options.to_dict(),
        "likelihood_threshold": float(fte_options.likelihood_threshold),
        "solver": "ipopt (CasADi, MUMPS)",
        "solver_status": stats.status,
        "success": stats.success,
        "iterations": stats.iterations,
        "ik_iterations": result.ik_stats.iterations,
        "fte_iterations": result.stats.iterations,
        "objective": stats.objective,
        "build_time_s": build,
        "solve_time_s": solve,
        "initialisation_time_s": result.timings["triangulation_s"],
        "total_time_s": float(total_time_s),
        "ground_height_m": float(trial.ground_height),
        "body_mass_kg": params.total_mass,
        "versions": package_versions(),
        "cameras": rig_to_attr(trial.rig),
        "frame_offsets": {cam: int(v) for cam, v in trial.frame_offsets.items()},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **skeleton_attrs(skeleton),
    }


def _kinematic_variables(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    q: np.ndarray,
    positions: np.ndarray,
    triangulated: np.ndarray,
) -> dict[str, Any]:
    """Positions, coordinates, joint angles, residuals, the inputs and the feet's points."""
    detections = trial.keypoints.to_numpy()
    residual = trial.rig.project(positions).transpose(1, 0, 2, 3) - detections  # (N, C, M, 2)
    joint_idx = [skeleton.dof_names.index(n) for n in skeleton.joint_angle_names]
    return {
        "position": (("frame", "keypoint", "space"), positions, {"units": "m"}),
        "q": (("frame", "dof"), q, {"units": "m (base_x/y/z), rad (angles)"}),
        "joint_angle": (("frame", "joint"), q[:, joint_idx], {"units": "rad"}),
        "reprojection_residual": (
            ("frame", "view", "keypoint", "uv"),
            residual,
            {"units": "px", "description": "projection minus detection"},
        ),
        "detection": (("frame", "view", "keypoint", "uv"), detections, {"units": "px"}),
        "likelihood": (("frame", "view", "keypoint"), trial.likelihood.to_numpy()),
        "triangulated_position": (
            ("frame", "keypoint", "space"),
            triangulated,
            {"units": "m", "description": "robust triangulation used to initialise"},
        ),
        "foot_position": (
            ("frame", "foot", "space"),
            foot_positions(skeleton, q, params),
            {"units": "m", "description": "contact point of each foot (where its GRF acts)"},
        ),
    }


def _kinetic_variables(kinetics: KfteResult, kinematic: FteResult) -> dict[str, Any]:
    """Torques, GRF, dynamics slack, the contact schedule, the prior and the initial FTE."""
    nan_note = "NaN at the first and last frame (dynamics not evaluated there)"
    data: dict[str, Any] = {
        "torque": (("frame", "joint"), kinetics.torque, {"units": "N m", "description": nan_note}),
        "grf": (("frame", "foot", "space"), kinetics.grf, {"units": "N", "description": nan_note}),
        "dynamics_slack": (
            ("frame", "base_dof"),
            kinetics.slack,
            {
                "units": "N (base_x/y/z), N m (angles)",
                "description": "residual of the unactuated base rows of the dynamics",
            },
        ),
        "contact": (
            ("frame", "foot"),
            kinetics.contact.astype(np.int8),
            {"description": "1 where the foot may carry load (contact schedule used)"},
        ),
        "fte_position": (
            ("frame", "keypoint", "space"),
            kinematic.positions,
            {"units": "m", "description": "kinematic FTE used to initialise"},
        ),
    }
    if kinetics.profile is not None:
        data["grf_prior"] = (("frame", "foot", "space"), kinetics.profile, {"units": "N"})
    if kinetics.profile_sd is not None:
        data["grf_prior_sd"] = (
            ("frame", "foot", "space"),
            kinetics.profile_sd,
            {
                "units": "N",
                "description": "standard deviation of grf_prior (learned prior), world axes "
                "(|R| @ sd of the track frame, KfteResult); NaN where the prior gives none",
            },
        )
    return data


def _kinetic_attrs(
    kinetics: KfteResult, method: str, contact_source: str | None, frames: np.ndarray
) -> dict[str, Any]:
    """Body weight, running speed and direction, weight support, prior and contacts used."""
    attrs: dict[str, Any] = {}
    if kinetics.profile is not None:
        attrs["grf_prior_bound_frames"] = kinetics.prior_bound_frames
    attrs.update(
        body_weight_N=float(kinetics.body_weight),
        running_speed_m_s=float(kinetics.speed),
        running_direction=[float(v) for v in kinetics.running_direction],
        grf_track_direction=[float(v) for v in kinetics.heading],
        grf_weight_support_bw=list(kinetics.weight_support),
        grf_prior=method.removeprefix("kfte-"),
        contact_source=contact_source,
        contacts=[
            {
                "foot": s.foot,
                "start": int(frames[s.start]),
                "end": int(frames[s.end]),
                "role": s.role,
            }
            for s in kinetics.stances
        ],
    )
    return attrs

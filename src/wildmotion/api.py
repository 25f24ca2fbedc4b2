"""From a loaded trial to an estimate dataset (the ``estimate.nc`` contract)."""

from __future__ import annotations

import logging
import platform
import time
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from wildmotion.estimation.contact import (
    DETECTION_HEIGHT_M,
    Stance,
    detect_stances,
    retime_stance,
)
from wildmotion.estimation.fte import FteOptions, FteResult, fit_fte
from wildmotion.estimation.kfte import (
    KfteOptions,
    KfteResult,
    check_peak_grf,
    fit_kfte,
    running_speed,
)
from wildmotion.io.estimate import rig_to_attr
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.trial import Trial
from wildmotion.skeleton.kinematics import foot_positions

log = logging.getLogger(__name__)

METHODS = ("fte", "kfte-sinusoidal", "kfte-freeform")


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a result (provenance)."""
    out = {"python": platform.python_version()}
    for name in ("wildmotion", "casadi", "numpy", "scipy", "xarray", "opencv-python-headless"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def trial_stances(
    trial: Trial, foot_heights: Mapping[str, np.ndarray] | None = None
) -> list[Stance]:
    """Contact windows of a trial as frame indices (roles kept where given).

    With ``foot_heights`` (foot name to ``(n_frames,)`` height above the ground in a
    kinematic solution, m), windows whose source is ``auto_detected`` are shifted by up to
    half their length to where that solution has the foot down
    (:func:`~wildmotion.estimation.contact.retime_stance`).
    """
    out = []
    for windows in trial.contacts.values():
        for w in windows:
            stance = Stance(w.foot, w.start - trial.start_frame, w.end - trial.start_frame, w.role)
            if foot_heights is not None and w.source == "auto_detected" and w.foot in foot_heights:
                moved = retime_stance(stance, foot_heights[w.foot], max(1, w.n_frames // 2))
                if moved != stance:
                    log.info(
                        "%s contact %d-%d re-timed by %+d frames to the kinematic solution",
                        w.foot,
                        w.start,
                        w.end,
                        moved.start - stance.start,
                    )
                stance = moved
            out.append(stance)
    return out


def kinematic_foot_heights(
    trial: Trial, skeleton: Skeleton, params: SegmentParameters, q: np.ndarray
) -> dict[str, np.ndarray]:
    """Height above the trial's ground of every foot, ``(n_frames,)`` per foot name (m)."""
    heights = foot_positions(skeleton, q, params)[..., 2] - trial.ground_height
    return {foot: heights[:, j] for j, foot in enumerate(skeleton.foot_names)}


def fit_trial(
    trial: Trial,
    skeleton: Skeleton,
    method: str = "fte",
    options: FteOptions | KfteOptions | None = None,
    subject: str | None = None,
    verbose: bool = False,
) -> xr.Dataset:
    """Estimate the 3D motion (and, for the kinetic methods, torques and GRF) of a trial.

    Parameters
    ----------
    trial : Trial
        A trial loaded with ``keypoint_names=skeleton.marker_names``.
    skeleton : Skeleton
        Body model.
    method : {"fte", "kfte-sinusoidal", "kfte-freeform"}
        Kinematic FTE, or K-FTE with the sinusoidal or the freeform GRF prior (both start from
        the kinematic FTE).
    options : FteOptions or KfteOptions, optional
        Estimator options (:class:`FteOptions` for ``fte``, :class:`KfteOptions` otherwise).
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
    kinetic = method.startswith("kfte")
    if kinetic:
        kopts = options if isinstance(options, KfteOptions) else KfteOptions()
        check_peak_grf(skeleton, kopts.peak_grf_bw)  # before the FTE, not after it
        fte_options = kopts.fte
    else:
        fte_options = options if isinstance(options, FteOptions) else None
        fte_options = fte_options or FteOptions(likelihood_threshold=trial.likelihood_threshold)
    detections, likelihood = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    result = fit_fte(
        skeleton, params, trial.rig, detections, likelihood, trial.fps, fte_options, verbose
    )
    kinetics = None
    if kinetic:
        heights = kinematic_foot_heights(trial, skeleton, params, result.q)
        stances = trial_stances(trial, heights if kopts.retime_auto_contacts else None)
        if not stances:
            stances = detect_stances(
                np.stack([heights[foot] for foot in skeleton.foot_names], axis=1),
                skeleton.foot_names,
                running_speed(skeleton, params, result.q, trial.fps)[0],
                trial.fps,
            )
            log.warning(
                "%s: no contact windows in the metadata; %d detected on the kinematic FTE "
                "(foot within %g cm of the ground, speed-based stance duration)",
                trial.path / "metadata.json",
                len(stances),
                100 * DETECTION_HEIGHT_M,
            )
        if not stances:
            raise ValueError(
                f"{trial.path / 'metadata.json'}: field 'contacts' has no contact windows and "
                f"the kinematic FTE has no foot within {100 * DETECTION_HEIGHT_M:g} cm of the "
                f"ground (ground_plane_height_m {trial.ground_height} m); {method} needs the "
                "stance frames of each foot"
            )
        kinetics = fit_kfte(
            skeleton,
            params,
            trial.rig,
            detections,
            likelihood,
            trial.fps,
            result.q,
            stances,
            trial.ground_height,
            kopts,
            verbose,
            prior=method.removeprefix("kfte-"),
        )
    total = time.perf_counter() - t0
    used = kopts if kinetic else fte_options
    return estimate_dataset(trial, skeleton, params, result, method, used, total, kinetics)


def estimate_dataset(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    result: FteResult,
    method: str,
    options: FteOptions | KfteOptions,
    total_time_s: float,
    kinetics: KfteResult | None = None,
) -> xr.Dataset:
    """Assemble the estimate dataset of a fitted trial.

    Contains ``position(frame, keypoint, space)`` (m), ``q(frame, dof)``,
    ``joint_angle(frame, joint)`` (rad), ``reprojection_residual(frame, view, keypoint, uv)``
    (px, projection minus detection), the detections and likelihoods, the triangulated initial
    points, ``foot_position(frame, foot, space)`` (m, the feet's contact points) and provenance
    attributes. With ``kinetics``: ``torque(frame, joint)`` (N m),
    ``grf(frame, foot, space)`` (N), ``dynamics_slack(frame, base_dof)``, ``contact(frame, foot)``,
    ``grf_prior`` (sinusoidal prior) and the kinematic FTE's positions as ``fte_position``.
    """
    frames = trial.frames
    detections = trial.keypoints.to_numpy()
    q = result.q if kinetics is None else kinetics.q
    positions = result.positions if kinetics is None else kinetics.positions
    projected = trial.rig.project(positions).transpose(1, 0, 2, 3)  # (N, C, M, 2)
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
        "foot": skeleton.foot_names,
    }
    stats = result.stats if kinetics is None else kinetics.stats
    build = result.timings["build_s"] + (0.0 if kinetics is None else kinetics.timings["build_s"])
    solve = result.timings["solve_s"] + (0.0 if kinetics is None else kinetics.timings["solve_s"])
    fte_likelihood = options.fte.likelihood_threshold if isinstance(options, KfteOptions) else None
    attrs: dict[str, Any] = {
        "trial": trial.name,
        "trial_path": str(Path(trial.path).resolve()),
        "subject": params.subject,
        "model": skeleton.name,
        "fps": float(trial.fps),
        "method": method,
        "options": options.to_dict(),
        "likelihood_threshold": float(
            fte_likelihood or getattr(options, "likelihood_threshold", 0.5)
        ),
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
    }
    units = {"units": "m"}
    data: dict[str, Any] = {
        "position": (("frame", "keypoint", "space"), positions, units),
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
            result.initial_points,
            {"units": "m", "description": "robust triangulation used to initialise"},
        ),
        "foot_position": (
            ("frame", "foot", "space"),
            foot_positions(skeleton, q, params),
            {"units": "m", "description": "contact point of each foot (where its GRF acts)"},
        ),
    }
    if kinetics is not None:
        coords["base_dof"] = skeleton.dof_names[:6]
        nan_note = "NaN at the first and last frame (dynamics not evaluated there)"
        data.update(
            torque=(("frame", "joint"), kinetics.torque, {"units": "N m", "description": nan_note}),
            grf=(("frame", "foot", "space"), kinetics.grf, {"units": "N", "description": nan_note}),
            dynamics_slack=(
                ("frame", "base_dof"),
                kinetics.slack,
                {
                    "units": "N (base_x/y/z), N m (angles)",
                    "description": "residual of the unactuated base rows of the dynamics",
                },
            ),
            contact=(
                ("frame", "foot"),
                kinetics.contact.astype(np.int8),
                {"description": "1 where the foot may carry load (contact schedule used)"},
            ),
            fte_position=(
                ("frame", "keypoint", "space"),
                result.positions,
                {"units": "m", "description": "kinematic FTE used to initialise"},
            ),
        )
        if kinetics.profile is not None:
            data["grf_prior"] = (("frame", "foot", "space"), kinetics.profile, {"units": "N"})
            attrs["grf_prior_bound_frames"] = kinetics.prior_bound_frames
        attrs.update(
            body_weight_N=float(kinetics.body_weight),
            running_speed_m_s=float(kinetics.speed),
            running_direction=[float(v) for v in kinetics.heading],
            grf_weight_support_bw=list(kinetics.weight_support),
            grf_prior=method.removeprefix("kfte-"),
            contact_source="metadata"
            if any(trial.contacts.values())
            else "detected on the kinematic FTE",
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
    return xr.Dataset(data, coords=coords, attrs=attrs)

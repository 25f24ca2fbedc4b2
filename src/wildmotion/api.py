"""The Python API: load a model and trials, fit them, evaluate, draw and export the results.

Every ``wildmotion`` command is a thin layer over these functions::

    import wildmotion as wm

    trial = wm.load_trial("trials/arabia06", model="cheetah")
    estimate = wm.fit(trial, method="kfte-sinusoidal")
    wm.save_estimate(estimate, "out/arabia06/estimate.nc")
    report = wm.evaluate(estimate, force_plates=trial.force_plate_file)

One options object per method holds every setting of that method: :class:`FteOptions` for
``"fte"``, :class:`KfteOptions` (which nests the kinematic :class:`FteOptions`) for the kinetic
methods; the method name alone chooses the GRF prior.
"""

from __future__ import annotations

import hashlib
import json
import logging
import platform
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from wildmotion.errors import OutputError, TrialError, WildmotionError
from wildmotion.estimation.contact import kinematic_foot_heights, schedule_stances
from wildmotion.estimation.fte import FteOptions, FteResult, fit_fte
from wildmotion.estimation.kfte import (
    KfteOptions,
    KfteResult,
    check_peak_grf,
    fit_kfte,
    running_speed,
)
from wildmotion.estimation.nlp import SolveProgress, report_progress
from wildmotion.io.estimate import read_estimate, write_estimate
from wildmotion.io.files import check_output_file, check_output_folder, output_lock
from wildmotion.io.skeleton import load_skeleton
from wildmotion.io.trial import read_trial
from wildmotion.model.detections import used_detections
from wildmotion.model.estimate import rig_to_attr, skeleton_attrs
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.trial import Trial
from wildmotion.skeleton.kinematics import foot_positions

if TYPE_CHECKING:
    from wildmotion.evaluation import EvaluationReport

log = logging.getLogger(__name__)

#: Estimators: the kinematic FTE and the K-FTE with each GRF prior.
METHODS = ("fte", "kfte-sinusoidal", "kfte-freeform")

#: The options object of a method (:class:`FteOptions` or :class:`KfteOptions`).
Options = FteOptions | KfteOptions


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a result (provenance)."""
    out = {"python": platform.python_version()}
    for name in ("wildmotion", "casadi", "numpy", "scipy", "xarray", "opencv-python-headless"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def load_model(model: str | Path | Skeleton = "cheetah") -> Skeleton:
    """A body model: a preset name (``"cheetah"``), a ``.toml`` / ``.yaml`` model file, or a model.

    Raises
    ------
    ModelError
        If the file is missing, malformed or inconsistent.
    """
    return model if isinstance(model, Skeleton) else load_skeleton(model)


def load_trial(path: str | Path, model: str | Path | Skeleton = "cheetah") -> Trial:
    """Read and validate a trial folder for a body model.

    Parameters
    ----------
    path : str or pathlib.Path
        Trial folder: ``metadata.json``, ``pose_2d/`` (one pose file per camera) and
        ``calibration/`` (see :func:`wildmotion.io.trial.read_trial`).
    model : str, pathlib.Path or Skeleton
        Body model (see :func:`load_model`): its markers are read from the pose files by name
        and its feet are the allowed names of contacts and force plates.

    Returns
    -------
    Trial
        The trial, with ``trial.model`` set.

    Raises
    ------
    TrialError
        If a file or field is missing or malformed (the message names the file and field).
    """
    skeleton = load_model(model)
    trial = read_trial(path, skeleton.marker_names, skeleton.foot_names)
    trial.model = skeleton
    return trial


def _method_options(method: str, options: Options | None) -> Options:
    """The options of ``method``: ``options`` checked against it, or the method's defaults."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    expected = FteOptions if method == "fte" else KfteOptions
    if options is None:
        return expected()
    if not isinstance(options, expected):
        raise TypeError(
            f"method {method!r} takes {expected.__name__}, got {type(options).__name__}"
            + ("; put the kinematic settings in KfteOptions(fte=...)" if method != "fte" else "")
        )
    return options


def check_detections(trial: Trial, threshold: float) -> None:
    """Check that every camera has a detection above the likelihood threshold.

    Raises
    ------
    TrialError
        Naming the camera's pose file, where a camera has none (the fit could not use it).
    ValueError
        If ``threshold`` is not in [0, 1).
    """
    if not 0 <= threshold < 1:
        raise ValueError(f"likelihood_threshold must be in [0, 1), got {threshold}")
    usable = used_detections(trial.keypoints.to_numpy(), trial.likelihood.to_numpy(), threshold)
    for i, cam in enumerate(trial.camera_names):
        if not usable[:, i].any():
            source = trial.pose_files.get(cam, trial.path)
            raise TrialError(
                f"{source}: camera {cam} has no usable detection (likelihood > {threshold}) of "
                f"{trial.keypoint_names} in camera-1 frames {trial.start_frame}..{trial.end_frame}"
            )


def fit(
    trial: Trial,
    method: str = "fte",
    options: Options | None = None,
    subject: str | None = None,
    verbose: bool = False,
    progress: Callable[[SolveProgress], None] | None = None,
) -> xr.Dataset:
    """Estimate the 3D motion (and, for the kinetic methods, torques and GRF) of a trial.

    Parameters
    ----------
    trial : Trial
        A trial read by :func:`load_trial` (it carries its body model).
    method : {"fte", "kfte-sinusoidal", "kfte-freeform"}
        Kinematic FTE, or K-FTE with the sinusoidal or the freeform GRF prior (both start from
        the kinematic FTE).
    options : FteOptions or KfteOptions, optional
        The method's options (:class:`FteOptions` for ``"fte"``, :class:`KfteOptions`
        otherwise); default the method's defaults.
    subject : str, optional
        Subject whose segment dimensions to use; default the trial's subject.
    verbose : bool
        Print the solver's per-iteration log.
    progress : callable, optional
        Called at every IPOPT iteration with a
        :class:`~wildmotion.estimation.nlp.SolveProgress` (stage, iteration, objective).

    Returns
    -------
    xarray.Dataset
        The estimate (the ``estimate.nc`` contract, see :func:`estimate_dataset`).

    Raises
    ------
    SolverError
        If the solver does not converge.
    TrialError, ModelError, ValueError, TypeError
        If the trial, the model or the options cannot be used (checked before any solve).
    """
    if trial.model is None:
        raise ValueError("the trial has no body model: read it with wildmotion.load_trial")
    options = _method_options(method, options)
    fte_options = options.fte if isinstance(options, KfteOptions) else options
    check_detections(trial, fte_options.likelihood_threshold)
    unknown = sorted(set(fte_options.camera_weights or {}) - set(trial.camera_names))
    if unknown:
        raise ValueError(
            f"camera weights name unknown cameras {unknown}; the trial's cameras are "
            f"{trial.camera_names}"
        )
    skeleton = trial.model
    params = skeleton.parameters(subject or trial.subject)
    if isinstance(options, KfteOptions):
        check_peak_grf(skeleton, options.peak_grf_bw)  # before the FTE, not after it
    with report_progress(progress):
        return _fit(trial, skeleton, params, method, options, verbose)


def _fit(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    method: str,
    options: Options,
    verbose: bool,
) -> xr.Dataset:
    """The solves of :func:`fit`, its checks done: FTE, then the K-FTE where asked for."""
    fte_options = options.fte if isinstance(options, KfteOptions) else options
    t0 = time.perf_counter()
    detections, likelihood = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    result = fit_fte(
        skeleton, params, trial.rig, detections, likelihood, trial.fps, fte_options, verbose
    )
    kinetics = source = None
    if isinstance(options, KfteOptions):
        heights = kinematic_foot_heights(trial, skeleton, params, result.q)
        speed = running_speed(skeleton, params, result.q, trial.fps)[0]
        stances, source = schedule_stances(trial, heights, speed, options.retime_auto_contacts)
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
            options,
            verbose,
            prior=method.removeprefix("kfte-"),
        )
    total = time.perf_counter() - t0
    return estimate_dataset(
        trial, skeleton, params, result, method, options, total, kinetics, source
    )


def save_estimate(estimate: xr.Dataset, path: str | Path) -> Path:
    """Write an estimate to ``path`` (netCDF), atomically: a failed write leaves no file."""
    path = Path(path)
    write_estimate(estimate, path)
    return path


def open_estimate(estimate: str | Path | xr.Dataset) -> xr.Dataset:
    """An estimate: ``estimate`` itself if it is a dataset, else the ``estimate.nc`` it names."""
    return estimate if isinstance(estimate, xr.Dataset) else read_estimate(estimate)


def fit_and_save(
    trial: str | Path | Trial,
    path: str | Path,
    method: str = "fte",
    options: Options | None = None,
    model: str | Path | Skeleton = "cheetah",
    subject: str | None = None,
    verbose: bool = False,
    overwrite: bool = False,
    progress: Callable[[SolveProgress], None] | None = None,
) -> xr.Dataset:
    """Read a trial (unless given loaded), fit it and write its estimate to ``path``.

    ``path`` is checked before any work (a writable folder, not an existing file unless
    ``overwrite``) and locked while the fit runs, so that two runs cannot both write it. The
    estimate records :func:`inputs_hash` as its ``inputs_hash`` attribute. ``model`` is used
    only where ``trial`` is a folder. Returns the estimate.

    Raises
    ------
    OutputError
        If ``path`` cannot be written, exists (without ``overwrite``) or is locked.
    """
    path = Path(path)
    check_output_file(path, overwrite)
    with output_lock(path):
        loaded = trial if isinstance(trial, Trial) else load_trial(trial, model)
        estimate = fit(loaded, method, options, subject, verbose, progress)
        estimate.attrs["inputs_hash"] = inputs_hash(loaded, method, options, subject)
        save_estimate(estimate, path)
    return estimate


def inputs_hash(
    trial: Trial, method: str, options: Options | None = None, subject: str | None = None
) -> str:
    """A digest of everything a fit depends on: files, model, method, options, version.

    The bytes of the trial's metadata, pose, calibration and force-plate files; the body
    model; the method, the options (defaults filled in), the subject and wildmotion's version.
    Two fits with the same digest give the same estimate, so :func:`fit_many` skips a trial
    whose estimate carries the digest it would compute.
    """
    digest = hashlib.sha256()
    files = [trial.path / "metadata.json", *trial.pose_files.values()]
    if trial.calibration_file is not None:
        calib = trial.calibration_file
        files += sorted(calib.iterdir()) if calib.is_dir() else [calib]
    if trial.force_plate_file is not None:
        files.append(trial.force_plate_file)
    for file in files:
        digest.update(file.name.encode())
        digest.update(Path(file).read_bytes())
    settings = {
        "method": method,
        "options": _method_options(method, options).to_dict(),
        "subject": subject,
        "model": repr(trial.model),
        "version": package_versions().get("wildmotion", ""),
    }
    digest.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return digest.hexdigest()


@dataclass
class TrialFit:
    """The outcome of one trial of :func:`fit_many`.

    Attributes
    ----------
    name : str
        Trial name (its folder's name).
    estimate_path : pathlib.Path
        Where its estimate is (or would have been) written.
    error : str or None
        Why it failed; None where it was fitted or skipped.
    skipped : bool
        Whether an existing estimate of the same inputs was kept (see :func:`fit_many`).
    summary : dict
        For a fitted trial: ``frames``, ``cameras``, ``solver_status``, ``iterations``,
        ``build_time_s``, ``total_time_s`` and ``median_px`` (median reprojection residual of
        the detections the fit used).
    """

    name: str
    estimate_path: Path
    error: str | None = None
    skipped: bool = False
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the trial has its estimate (fitted now, or kept from an earlier run)."""
        return self.error is None


def estimate_summary(estimate: xr.Dataset) -> dict[str, Any]:
    """The figures of an estimate a batch table shows (see :class:`TrialFit`)."""
    from wildmotion.evaluation import reprojection_stats

    stats = reprojection_stats(
        estimate["reprojection_residual"].to_numpy(),
        estimate["likelihood"].to_numpy(),
        estimate.attrs["likelihood_threshold"],
        list(estimate["view"].values),
    ).loc["all"]
    return {
        "frames": int(estimate.sizes["frame"]),
        "cameras": int(estimate.sizes["view"]),
        "solver_status": estimate.attrs["solver_status"],
        "iterations": int(estimate.attrs["iterations"]),
        "build_time_s": float(estimate.attrs["build_time_s"]),
        "solve_time_s": float(estimate.attrs["solve_time_s"]),
        "total_time_s": float(estimate.attrs["total_time_s"]),
        "median_px": float(stats["median"]),
        "mean_px": float(stats["mean"]),
    }


def _fit_or_keep(
    outcome: TrialFit,
    trial: str | Path | Trial,
    method: str,
    options: Options,
    skeleton: Skeleton,
    subject: str | None,
    verbose: bool,
    force: bool,
    progress: Callable[[SolveProgress], None] | None,
) -> None:
    """Fit one trial of :func:`fit_many` into ``outcome``, or keep its up-to-date estimate."""
    loaded = trial if isinstance(trial, Trial) else load_trial(trial, skeleton)
    path = outcome.estimate_path
    if path.is_file() and not force:
        existing = read_estimate(path)
        if existing.attrs.get("inputs_hash") != inputs_hash(loaded, method, options, subject):
            raise OutputError(
                f"{path}: holds an estimate fitted from other inputs or settings; pass "
                "--force (force=True) to refit it"
            )
        outcome.skipped = True
        outcome.summary = estimate_summary(existing)
        return
    estimate = fit_and_save(
        loaded, path, method, options, skeleton, subject, verbose, force, progress
    )
    outcome.summary = estimate_summary(estimate)


def _trial_name(trial: str | Path | Trial) -> str:
    return trial.name if isinstance(trial, Trial) else Path(trial).resolve().name


def fit_many(
    trials: Iterable[str | Path | Trial],
    out: str | Path,
    method: str = "fte",
    options: Options | None = None,
    model: str | Path | Skeleton = "cheetah",
    subject: str | None = None,
    verbose: bool = False,
    on_result: Callable[[TrialFit], None] | None = None,
    force: bool = False,
    progress: Callable[[SolveProgress], None] | None = None,
) -> list[TrialFit]:
    """Fit several trials, one after another, writing ``out/<trial>/estimate.nc`` for each.

    A trial that fails (bad input, no convergence) is reported in its :class:`TrialFit` and
    the others are still fitted. Trials of the same structure (frame count, camera models)
    share one solver, built once. The run can be resumed: a trial whose estimate exists and
    records the :func:`inputs_hash` it would be fitted with now is skipped (unless
    ``force``); one whose estimate was fitted from other inputs or settings is refitted only
    with ``force``, and is otherwise reported as failed. Each estimate is written atomically,
    so a run killed at any moment leaves only complete estimates.

    Parameters
    ----------
    trials : iterable of str, pathlib.Path or Trial
        Trial folders or trials read by :func:`load_trial`; their names must differ.
    out : str or pathlib.Path
        Output folder.
    method, options, subject, verbose
        As for :func:`fit`.
    model : str, pathlib.Path or Skeleton
        Body model of the trials given as folders.
    on_result : callable, optional
        Called with each trial's :class:`TrialFit` as soon as it is done (progress).
    force : bool
        Refit every trial, replacing existing estimates.
    progress : callable, optional
        Called at every IPOPT iteration (see :func:`fit`).

    Returns
    -------
    list of TrialFit
        One per trial, in the order given.
    """
    trials = list(trials)
    names = [_trial_name(t) for t in trials]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"trials share the names {twice}; fit them into separate folders")
    options = _method_options(method, options)
    skeleton = load_model(model)
    outcomes = []
    check_output_folder(Path(out))
    for trial, name in zip(trials, names, strict=True):
        outcome = TrialFit(name, Path(out) / name / "estimate.nc")
        try:
            _fit_or_keep(
                outcome, trial, method, options, skeleton, subject, verbose, force, progress
            )
        except (WildmotionError, ValueError) as err:
            outcome.error = str(err)
        outcomes.append(outcome)
        if on_result is not None:
            on_result(outcome)
    return outcomes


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
    ``grf_prior`` (sinusoidal prior) and the kinematic FTE's positions as ``fte_position``.
    """
    coords = _coordinates(trial, skeleton)
    attrs = _provenance(trial, skeleton, params, result, method, options, total_time_s, kinetics)
    q = result.q if kinetics is None else kinetics.q
    positions = result.positions if kinetics is None else kinetics.positions
    data = _kinematic_variables(trial, skeleton, params, q, positions, result.initial_points)
    if kinetics is not None:
        coords["base_dof"] = skeleton.dof_names[:6]
        data.update(_kinetic_variables(kinetics, result))
        attrs.update(_kinetic_attrs(kinetics, method, contact_source, trial.frames))
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _coordinates(trial: Trial, skeleton: Skeleton) -> dict[str, Any]:
    """The estimate's coordinates: camera-1 frames and their time, and the model's names."""
    return {
        "frame": trial.frames,
        "time": ("frame", trial.frames / trial.fps),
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
        running_direction=[float(v) for v in kinetics.heading],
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


def evaluate(
    estimate: str | Path | xr.Dataset,
    reference: str | Path | xr.Dataset | None = None,
    labels: str | Path | None = None,
    force_plates: str | Path | xr.DataArray | None = None,
    force: bool = False,
) -> EvaluationReport:
    """Evaluate an estimate: reprojection, PCK, MPE/MPJPE and GRF against force plates.

    A reference or force-plate table that does not belong to the estimate's trial (another
    trial's name, frames that barely overlap, positions metres apart, feet the model does not
    have) is refused, unless ``force``.

    Parameters
    ----------
    estimate : str, pathlib.Path or xarray.Dataset
        An estimate or its ``estimate.nc``.
    reference : str, pathlib.Path or xarray.Dataset, optional
        Another estimate (``.nc``) or a reference solution (``.npz``) for MPE / MPJPE.
    labels : str or pathlib.Path, optional
        Folder of hand-labelled 2D keypoints for PCK (one pose file per camera, rows = that
        camera's video frames).
    force_plates : str, pathlib.Path or xarray.DataArray, optional
        Force-plate table (``force_plates/grf.csv``) for GRF RMSE, % of peak and impulse.
    force : bool
        Compare even where the reference or the plates seem to belong to another trial.

    Returns
    -------
    EvaluationReport
        The metrics (``report.to_dict()`` for JSON).
    """
    from wildmotion.evaluation import evaluate_estimate
    from wildmotion.io.estimate import read_reference_npz
    from wildmotion.io.forceplates import load_force_plates
    from wildmotion.io.trial import read_labels

    ds = open_estimate(estimate)
    ref = reference
    if isinstance(reference, str | Path):
        ref = (
            read_reference_npz(reference)
            if Path(reference).suffix == ".npz"
            else read_estimate(reference)
        )
    if ref is not None and not force:
        _check_reference(ds, ref, _describe(reference))
    label_da = None
    if labels is not None:
        label_da = read_labels(
            labels,
            [str(v) for v in ds["view"].values],
            [str(k) for k in ds["keypoint"].values],
            ds["frame"].to_numpy(),
            ds.attrs.get("frame_offsets"),
        )
    plates = force_plates
    if force_plates is not None:
        if "grf" not in ds:
            raise ValueError(
                f"{_describe(estimate)}: has no 'grf' (method {ds.attrs.get('method')!r}); fit "
                "with method kfte-sinusoidal or kfte-freeform to compare with force plates"
            )
        if isinstance(force_plates, str | Path):
            plates = load_force_plates(force_plates)
        if not force:
            _check_force_plates(ds, plates, _describe(force_plates))
    return evaluate_estimate(
        ds, ref, label_da, ds.attrs.get("likelihood_threshold", 0.5), force_plates=plates
    )


#: Share of an estimate's frames a reference must cover to be compared with it.
MIN_SHARED_FRAMES = 0.5
#: Median distance (m) between an estimate's and a reference's keypoints beyond which the
#: reference is taken for another trial's (a body length: no fit of the same animal is that far).
MAX_REFERENCE_DISTANCE_M = 0.5


def _check_reference(estimate: xr.Dataset, reference: xr.Dataset, source: str) -> None:
    """Refuse a reference of another trial: its name, its frames or its positions."""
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


def _check_force_plates(estimate: xr.Dataset, plates: xr.DataArray, source: str) -> None:
    """Refuse plates of another trial: feet the estimate lacks, or loads outside its frames."""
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


def _describe(estimate: str | Path | xr.Dataset) -> str:
    if isinstance(estimate, xr.Dataset):
        return f"estimate of {estimate.attrs.get('trial', 'a trial')}"
    return str(estimate)


@dataclass
class FittedTrialData:
    """What a fitted trial's folder holds for comparison with its estimate.

    Attributes
    ----------
    force_plate_file : pathlib.Path or None
        The trial's ``force_plates/grf.csv``, where it has one.
    kinetic_truth_file : pathlib.Path or None
        A synthetic trial's true torques and GRF, where it is one.
    """

    force_plate_file: Path | None = None
    kinetic_truth_file: Path | None = None


def fitted_trial_data(estimate: xr.Dataset) -> FittedTrialData:
    """The force plates or synthetic truth of the trial an estimate was fitted to, if any.

    The trial is found through the estimate's ``trial_path`` attribute.
    """
    from wildmotion.io.trial import FORCE_PLATE_FILE
    from wildmotion.synthetic.folder import KINETIC_TRUTH_FILE

    found = FittedTrialData()
    if "trial_path" not in estimate.attrs:
        return found
    folder = Path(estimate.attrs["trial_path"])
    if (folder / FORCE_PLATE_FILE).is_file():
        found.force_plate_file = folder / FORCE_PLATE_FILE
    if (folder / KINETIC_TRUTH_FILE).is_file():
        found.kinetic_truth_file = folder / KINETIC_TRUTH_FILE
    return found


def report(
    estimate: str | Path | xr.Dataset,
    out: str | Path,
    force_plates: str | Path | xr.DataArray | None = None,
    frame: int | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Draw the figures of an estimate into ``out`` (one file per figure and format).

    GRF per foot, total vertical GRF in body weights, joint angles and torques, stick figures,
    the skeleton reprojected into every camera and the reprojection errors per camera.

    Parameters
    ----------
    estimate : str, pathlib.Path or xarray.Dataset
        An estimate or its ``estimate.nc``.
    out : str or pathlib.Path
        Folder for the figures.
    force_plates : str, pathlib.Path or xarray.DataArray, optional
        Measured forces to draw with a kinetic estimate's GRF. Default: the fitted trial's
        ``force_plates/grf.csv`` where it has one; for a synthetic trial, its true GRF and
        torques (see :func:`fitted_trial_data`).
    frame : int, optional
        Camera-1 frame of the reprojection figure; default the middle frame.
    formats : sequence of str
        File formats matplotlib writes (``"png"``, ``"pdf"``, ``"svg"``, ...).

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    from wildmotion.io.forceplates import load_force_plates
    from wildmotion.synthetic.folder import read_kinetic_truth
    from wildmotion.viz.estimate import write_report

    ds = open_estimate(estimate)
    truth = None
    if force_plates is None and "grf" in ds:
        found = fitted_trial_data(ds)
        force_plates = found.force_plate_file
        if force_plates is None and found.kinetic_truth_file is not None:
            truth = read_kinetic_truth(Path(ds.attrs["trial_path"]))
    if isinstance(force_plates, str | Path):
        force_plates = load_force_plates(force_plates)
    return write_report(
        ds, out, force_plates=force_plates, frame=frame, formats=formats, truth=truth
    )


def export(
    estimate: str | Path | xr.Dataset, out: str | Path, overwrite: bool = False
) -> list[Path]:
    """Export an estimate for OpenSim, Pose2Sim, C3D readers, Anipose/movement and spreadsheets.

    Writes the whole set into ``out`` atomically (a failed export leaves none of it); an
    earlier export there is replaced as a whole set, only with ``overwrite``. See
    :func:`wildmotion.io.export.export_estimate` for the files. Returns their paths.
    """
    from wildmotion.io.export import export_estimate

    return export_estimate(open_estimate(estimate), Path(out), overwrite)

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
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from wildmotion.errors import ModelError, TrialError
from wildmotion.estimation.camera_diagnostics import record_camera_report
from wildmotion.estimation.contact import Stance
from wildmotion.estimation.contact_refine import kfte_contacts
from wildmotion.estimation.dataset import estimate_dataset, package_versions
from wildmotion.estimation.fte import FteOptions
from wildmotion.estimation.kfte import (
    KfteOptions,
)
from wildmotion.estimation.measured_grf import MeasuredPrior, plate_stances
from wildmotion.estimation.nlp import SolveProgress, one_blas_thread, report_progress
from wildmotion.estimation.priors import GRF_PRIORS, GrfPrior, check_peak_grf
from wildmotion.estimation.rig_checks import check_rig, trial_points
from wildmotion.estimation.windows import fit_fte_windowed, fit_kfte_windowed
from wildmotion.io.estimate import read_estimate, write_estimate
from wildmotion.io.files import check_output_file, output_lock
from wildmotion.io.pose_formats import SourceDefaults, source_defaults, trial_source_defaults
from wildmotion.io.skeleton import load_skeleton
from wildmotion.io.trial import read_trial
from wildmotion.model.detections import used_detections
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.trial import Trial

if TYPE_CHECKING:
    from wildmotion.evaluation import EvaluationReport
    from wildmotion.model_init import ModelInit

log = logging.getLogger(__name__)

#: Estimators: the kinematic FTE and the K-FTE with each registered GRF prior.
METHODS = ("fte", *(f"kfte-{name}" for name in GRF_PRIORS))

#: The options object of a method (:class:`FteOptions` or :class:`KfteOptions`).
Options = FteOptions | KfteOptions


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
    # a model without feet (kinematics only) leaves the trial's contacts unchecked: only the
    # K-FTE uses them, and it refuses such a model
    trial = read_trial(path, skeleton.marker_names, skeleton.foot_names or None)
    trial.model = skeleton
    return trial


def method_options(method: str, options: Options | None) -> Options:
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


def kinematic_options(options: Options) -> FteOptions:
    """The kinematic settings of a method's options (a K-FTE's nested :class:`FteOptions`)."""
    return options.fte if isinstance(options, KfteOptions) else options


def pose_source_defaults(trial: Trial | str | Path) -> tuple[str, SourceDefaults]:
    """The kind of a trial's detections and the fit's defaults for it.

    Parameters
    ----------
    trial : Trial, str or pathlib.Path
        A loaded trial, or a trial folder (only its metadata and file names are read).

    Returns
    -------
    source : str
        ``"deeplabcut"``, ``"sleap"``, ``"lightning_pose"``, ``"openpose"``, ``"movement"``,
        or ``"mixed"`` (cameras of several kinds: the loosest defaults of theirs).
    defaults : SourceDefaults
        Its likelihood threshold and keypoint-noise scale (``presets/pose_sources.toml``).
    """
    from wildmotion.io.trial import trial_pose_files

    files = trial.pose_files if isinstance(trial, Trial) else trial_pose_files(trial)
    if not files:  # a trial made in memory: DeepLabCut-like detections
        return "deeplabcut", source_defaults("deeplabcut")
    return trial_source_defaults(files)


def source_options(trial: Trial | str | Path, method: str = "fte") -> Options:
    """The default options of ``method`` with the trial's pose-source defaults.

    The likelihood threshold and the keypoint-noise scale (``sigma_scale``) of the trial's
    kind of detections (:func:`pose_source_defaults`); everything else the method's defaults.
    """
    return with_source_defaults(trial, method, None)


def with_source_defaults(
    trial: Trial | str | Path, method: str, options: Options | None
) -> Options:
    """``options`` (default the method's) with the trial's likelihood threshold and noise scale.

    The two settings that depend on the kind of detections (:func:`pose_source_defaults`)
    are the trial's; every other setting is kept.
    """
    _, defaults = pose_source_defaults(trial)
    options = method_options(method, options)
    fte = replace(
        kinematic_options(options),
        likelihood_threshold=defaults.likelihood_threshold,
        sigma_scale=defaults.sigma_scale,
    )
    return replace(options, fte=fte) if isinstance(options, KfteOptions) else fte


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
    method : {"fte", "kfte-sinusoidal", "kfte-freeform", "kfte-learned", "kfte-measured"}
        Kinematic FTE, or K-FTE (started from the kinematic FTE) with the sinusoidal, the
        freeform or the learned GRF prior, or with the force plates' GRF as inputs
        (``"kfte-measured"``: :func:`measured_prior`).
    options : FteOptions or KfteOptions, optional
        The method's options (:class:`FteOptions` for ``"fte"``, :class:`KfteOptions`
        otherwise); default the method's defaults with the likelihood threshold and noise
        scale of the trial's kind of detections (:func:`source_options`).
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
        The estimate (the ``estimate.nc`` contract, see :func:`estimate_dataset`), with the
        attributes ``pose_source`` and ``pose_source_defaults`` (the trial's kind of
        detections and its defaults), ``camera_median_px`` (each camera's median residual)
        and ``camera_warnings`` (cameras far off the others, also logged; see
        :mod:`wildmotion.estimation.camera_diagnostics`).

    Raises
    ------
    SolverError
        If the solver does not converge.
    TrialError, ModelError, ValueError, TypeError
        If the trial, the model or the options cannot be used (checked before any solve).
    """
    trial.body_model()
    options = method_options(method, options) if options is not None else None
    options = source_options(trial, method) if options is None else options
    fte_options = kinematic_options(options)
    check_detections(trial, fte_options.likelihood_threshold)
    unknown = sorted(set(fte_options.camera_weights or {}) - set(trial.camera_names))
    if unknown:
        raise ValueError(
            f"camera weights name unknown cameras {unknown}; the trial's cameras are "
            f"{trial.camera_names}"
        )
    points = trial_points(trial, fte_options.likelihood_threshold, fte_options.inlier_px)
    warnings = check_rig(
        trial,
        fte_options.likelihood_threshold,
        inlier_px=fte_options.inlier_px,
        camera_weights=fte_options.camera_weights,
        points=points,
    )
    for message in warnings:
        log.warning(message)
    skeleton = trial.model
    params = skeleton.parameters(subject or trial.subject)
    if isinstance(options, KfteOptions):
        if not skeleton.feet:
            raise ModelError(
                f"{skeleton.source}: model {skeleton.name!r} has no feet; the kinetic methods "
                f"({method}) need the model file's [[feet]] (the contact points that carry the "
                "GRF); fit it with method 'fte' (kinematics), or add its feet"
            )
        check_peak_grf(skeleton, options.peak_grf_bw)  # before the FTE, not after it
    prior: str | GrfPrior = method.removeprefix("kfte-")
    if prior == MeasuredPrior.name:
        prior = measured_prior(trial, params, options)
    with report_progress(progress), one_blas_thread():
        estimate = _fit(trial, skeleton, params, method, options, verbose, prior, points)
    source, defaults = pose_source_defaults(trial)
    estimate.attrs["pose_source"] = source
    estimate.attrs["pose_source_defaults"] = defaults.to_dict()
    line, warnings = record_camera_report(estimate)
    log.info("%s: %s", trial.name, line)
    for message in warnings:
        log.warning("%s: %s", trial.name, message)
    return estimate


def _fit(
    trial: Trial,
    skeleton: Skeleton,
    params: SegmentParameters,
    method: str,
    options: Options,
    verbose: bool,
    prior: str | GrfPrior,
    points: np.ndarray,
) -> xr.Dataset:
    """The solves of :func:`fit`, its checks done: FTE, then the K-FTE where asked for.

    ``points`` is the triangulation of the checks (:func:`trial_points`), the FTE's start.
    """
    fte_options = kinematic_options(options)
    t0 = time.perf_counter()
    detections, likelihood = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    result = fit_fte_windowed(
        skeleton,
        params,
        trial.rig,
        detections,
        likelihood,
        trial.fps,
        fte_options,
        verbose,
        points=points,
    )
    kinetics = source = None
    if isinstance(options, KfteOptions):
        if isinstance(prior, MeasuredPrior):
            stances, source = _measured_contacts(trial, params, result.q, prior, options)
        else:
            stances, source = kfte_contacts(trial, params, result.q, options, verbose)
        kinetics = fit_kfte_windowed(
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
            prior=prior,
        )
    total = time.perf_counter() - t0
    return estimate_dataset(
        trial, skeleton, params, result, method, options, total, kinetics, source
    )


def measured_prior(trial: Trial, params: SegmentParameters, options: KfteOptions) -> MeasuredPrior:
    """The ``kfte-measured`` prior of a trial: its force plates at its frames, in body weights.

    The plates are ``options.force_plates``, else the trial's ``force_plates/grf.csv``.

    Raises
    ------
    TrialError
        Naming the plate file (or the trial, where it has none) and what does not fit.
    """
    from wildmotion.io.forceplates import load_force_plates

    path = options.force_plates or trial.force_plate_file
    if path is None:
        raise TrialError(
            f"{trial.path}: method kfte-measured needs force plates: the trial has no "
            "force_plates/grf.csv; give the plate table with --force-plates FILE "
            "(KfteOptions.force_plates)"
        )
    plates = load_force_plates(Path(path))
    body_weight = params.total_mass * trial.model.gravity
    made = MeasuredPrior.from_plates(plates, trial.frames, body_weight, options)
    try:
        made.check(trial.model)
    except ValueError as err:
        raise TrialError(
            f"{path}: {err} (camera-1 frames {trial.start_frame}..{trial.end_frame})"
        ) from err
    if made.clipped_frames:
        log.info(
            "%s: %d loaded frames' horizontal force lies outside the friction pyramid "
            "(mu %.2f); scaled onto it",
            path,
            made.clipped_frames,
            options.friction,
        )
    return made


def _measured_contacts(
    trial: Trial,
    params: SegmentParameters,
    q: np.ndarray,
    prior: MeasuredPrior,
    options: KfteOptions,
) -> tuple[list[Stance], str]:
    """Contact windows of ``kfte-measured``: the plates' for their feet, the usual for others."""
    stances = plate_stances(prior)
    others = [f for f in trial.model.foot_names if f not in prior.feet]
    if not others:
        return stances, "force_plate"
    found, source = kfte_contacts(trial, params, q, options)
    return stances + [s for s in found if s.foot in others], f"force_plate+{source}"


@dataclass(frozen=True)
class CompiledKernel:
    """One per-frame function of a fit and whether it now runs compiled (see ``kernels``)."""

    name: str
    compiled: bool


def compile_kernels(
    trial: Trial, methods: Sequence[str] = METHODS, options: Options | None = None
) -> list[CompiledKernel]:
    """Compile the per-frame functions that fitting ``trial`` with ``methods`` evaluates.

    Fits compile them in the background on their own (the first fits of a model and rig run
    without them); this waits for the compiler instead, so that every fit after it runs at
    full speed. The libraries are kept in the kernel cache (``WILDMOTION_KERNEL_CACHE``) and
    serve every trial of the same model, lens models and robust-loss thresholds.

    Parameters
    ----------
    trial : Trial
        A trial (its model, and its cameras' lens models).
    methods : sequence of str
        Methods of :data:`METHODS` to prepare.
    options : FteOptions or KfteOptions, optional
        The options the fits will use (their robust-loss thresholds).

    Returns
    -------
    list of CompiledKernel
        Each function and whether it is compiled (False where there is no C compiler).
    """
    from wildmotion.estimation.fte import fte_kernels
    from wildmotion.estimation.kernels import compiling, is_compiled
    from wildmotion.estimation.kfte import kfte_kernels
    from wildmotion.estimation.nlp import clear_solver_cache

    skeleton = trial.body_model()
    thresholds = {kinematic_options(method_options(m, options)).loss_thresholds for m in methods}
    clear_solver_cache()  # what the caches hold may be uncompiled
    with compiling("wait"):
        models = trial.rig.models
        kernels = [k for t in sorted(thresholds) for k in fte_kernels(skeleton, models, t)]
        if any(m != "fte" for m in methods):
            kernels += kfte_kernels(skeleton)
    return [CompiledKernel(k.name(), is_compiled(k)) for k in kernels]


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

    The bytes of the trial's metadata, pose, calibration and force-plate files and of the plate
    table ``kfte-measured`` is given in its options; the body model; the method, the options
    (defaults filled in), the subject and wildmotion's version.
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
    given = isinstance(options, KfteOptions) and options.force_plates  # kfte-measured's plates
    if given and Path(given).is_file():
        files.append(Path(given))
    for source in files:  # a folder (OpenPose-style JSON frames): each of its files
        source = Path(source)
        inside = sorted(p for p in source.rglob("*") if p.is_file()) if source.is_dir() else []
        for file in inside or [source]:
            name = file.relative_to(source.parent) if inside else Path(file.name)
            digest.update(name.as_posix().encode())
            digest.update(file.read_bytes())
    settings = {
        "method": method,
        "options": (
            source_options(trial, method) if options is None else method_options(method, options)
        ).to_dict(),
        "subject": subject,
        "model": repr(trial.model),
        "version": package_versions().get("wildmotion", ""),
    }
    digest.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return digest.hexdigest()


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
    from wildmotion.evaluation import (
        check_plates_match,
        check_reference_matches,
        evaluate_estimate,
    )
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
        check_reference_matches(ds, ref, _describe(reference))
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
            check_plates_match(ds, plates, _describe(force_plates))
    return evaluate_estimate(
        ds, ref, label_da, ds.attrs.get("likelihood_threshold", 0.5), force_plates=plates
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
    estimate: str | Path | xr.Dataset,
    out: str | Path,
    overwrite: bool = False,
    formats: str | Sequence[str] | None = None,
) -> list[Path]:
    """Export an estimate for OpenSim, Pose2Sim, C3D readers, Anipose, movement, NWB, spreadsheets.

    Writes the whole set into ``out`` atomically (a failed export leaves none of it); an
    earlier export there is replaced as a whole set, only with ``overwrite``. ``formats``: the
    formats to write (``opensim``, ``c3d``, ``anipose``, ``csv``, ``reprojection``, ``nwb``,
    ``movement``, ``"default"`` or ``"all"``; default the first five). See
    :func:`wildmotion.io.export.export_estimate` for the files. Returns their paths.
    """
    from wildmotion.io.export import export_estimate

    return export_estimate(open_estimate(estimate), Path(out), overwrite, formats)


def overlay(
    trial: str | Path | Trial | None,
    estimate: str | Path | xr.Dataset,
    videos: dict[str, str | Path],
    out: str | Path,
    **settings: Any,
) -> list[Path]:
    """Draw an estimate over each camera's video (camera name to video file) into ``out``.

    The reprojected stick figure and the detections coloured by residual, with the sync
    offsets applied; see :func:`wildmotion.viz.overlay.write_overlays` for ``settings``
    (``progress``, ``overwrite``, ``codec``, ``residual_px``). Returns the videos written.
    """
    from wildmotion.viz.overlay import write_overlays

    return write_overlays(trial, open_estimate(estimate), videos, out, **settings)


def view(estimate: str | Path | xr.Dataset, out: str | Path) -> Path:
    """Write the 3D viewer of an estimate: one self-contained HTML file (no network needed).

    The skeleton over the ground with the cameras, the GRF arrows and their +-2 sd boxes
    (``grf_sd``) where the estimate has them, play / pause / frame slider / speed, and the
    values of a clicked keypoint, joint or foot; see :mod:`wildmotion.viz.viewer`. Returns
    ``out``.
    """
    from wildmotion.viz.viewer import write_viewer

    return write_viewer(open_estimate(estimate), out)


def init_model(
    template: str | Path,
    trials: Sequence[str | Path],
    mass: float | None = None,
    markers: str | Path | dict[str, str] | None = None,
    static: str | Path | None = None,
    subject: str | None = None,
    likelihood_threshold: float = 0.5,
) -> ModelInit:
    """Make a body model from a template and the animal's own recordings.

    The trials' keypoints are matched to the template's markers (names, aliases, or
    ``markers``: keypoint -> marker), the links' lengths fitted to their detections (left and
    right equal), the masses and radii taken from the template's fractions. See
    :func:`wildmotion.model_init.init_model`; :func:`write_model` writes the result.

    Parameters
    ----------
    template : str or pathlib.Path
        ``"cheetah"``, ``"quadruped"``, ``"human"`` or a TOML model file.
    trials : sequence of str or pathlib.Path
        Trial folders of the animal.
    mass : float, optional
        Total body mass (kg); default the trials' ``body_mass_kg``, else the template's
        scaled by the measured size.
    markers : str, pathlib.Path or dict, optional
        ``"KP=MARKER,..."``, a file of such pairs, or a dict.
    static : str or pathlib.Path, optional
        A static trial: the lengths are measured on it alone.
    subject : str, optional
        The measured subject's name (default the trials').
    likelihood_threshold : float
        Detections above it are used.

    Returns
    -------
    ModelInit
        ``.skeleton`` (the model), ``.text`` (its file), ``.rows`` (each length and how well
        it is determined), ``.match``, ``.mass_kg``.

    Raises
    ------
    ModelError, TrialError, ValueError
        If the template, a trial or an argument cannot be used.
    """
    from wildmotion.model_init import init_model as _init_model

    return _init_model(template, list(trials), mass, markers, static, subject, likelihood_threshold)


def write_model(made: ModelInit, path: str | Path, overwrite: bool = False) -> Path:
    """Write a model made by :func:`init_model` as a TOML model file (atomically).

    Raises
    ------
    OutputError
        If ``path`` exists (and not ``overwrite``) or cannot be written.
    """
    from wildmotion.model_init import write_model as _write_model

    return _write_model(made, path, overwrite)

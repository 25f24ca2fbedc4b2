"""Sanity checks of a trial's cameras before a fit: a calibration that cannot be right is an error.

A fit with a wrong calibration still "solves": the robust reprojection loss gives a camera that
disagrees with the others no influence, and the summary median hides it (a camera whose
translation is flipped sat at 843 px while the overall median was 18 px, exit 0). These checks
read a loaded :class:`~wildmotion.model.trial.Trial` (they change nothing) and return
:class:`RigFinding` s; :func:`check_rig` raises :class:`~wildmotion.errors.TrialError` on the
errors, naming the file and camera and what to check, and returns the warnings.

The checks, and why their thresholds are what they are:

- **Detections outside the image** (:func:`detections_outside_image`): a detector cannot place a
  keypoint beyond the image it ran on, so used detections more than
  :data:`IMAGE_MARGIN_FRACTION` of the width or height beyond the calibration's declared image
  size mean that the calibration is of another resolution (or the video was cropped or
  rescaled), and its intrinsics cannot be those of the video. An error from
  :data:`OUTSIDE_ERROR_COUNT` such detections and :data:`OUTSIDE_ERROR_FRACTION` of the
  camera's used detections; fewer (a filter's overshoot at the border) are a warning.
- **Identical poses** (:func:`identical_poses`): two cameras whose centres are within
  :data:`SAME_POSITION_FRACTION` of their distance to the animal and whose orientations differ by
  less than :data:`SAME_ORIENTATION_DEG` see the same rays: distinct cameras are never calibrated
  that close, a copied entry is. An error.
- **Scale of the calibration** (:func:`calibration_scale`): the triangulated animal against the
  body model's subject (median ratio of marker-pair distances, pairs longer than a tenth of the
  body). Units slips come in powers of ten (m, cm, mm); beyond :data:`SCALE_ERROR_RATIO`
  (``sqrt(10)``, halfway to the nearest slip on a log scale) the calibration is in another unit
  than it was read in, and the likely unit is named. Beyond :data:`SCALE_WARNING_RATIO` it is a
  warning (another subject or model?). The shared trials sit at 0.81-1.17.
- **Far cameras** (:func:`far_cameras`): a camera more than :data:`FAR_ERROR_M` from the
  triangulated animal is an error (no rig films an animal from a kilometre; millimetres read as
  metres put lab rigs there), with the unit that brings the rig to a plausible size; one more
  than :data:`FAR_SPREAD_RATIO` times the spread of the triangulated points away is a warning.
- **Triangulation** (:func:`camera_disagreement`): fewer than :data:`TRIANGULATED_ERROR_FRACTION`
  of the points seen by two or more cameras triangulating from agreeing cameras is an error
  (the cameras do not agree with each other at all); fewer than
  :data:`TRIANGULATED_WARNING_FRACTION` a warning. The shared trials triangulate 94-100%.
- **Camera disagreement** (:func:`camera_disagreement`): after the robust triangulation
  (:func:`~wildmotion.estimation.initialise.triangulate`, which leaves out the cameras that
  disagree with a point), each camera's median reprojection residual over its used detections
  (a point behind the camera counts as infinitely far) is compared with the median of the other
  cameras' medians. An error where it is at least :data:`DISAGREEMENT_ERROR_RATIO` times that
  and at least :data:`DISAGREEMENT_ERROR_PX`: the FTE's robust loss gives a residual beyond
  ``c = 20`` keypoint sigmas no influence, which is 30-90 px for the cheetah model's sigmas
  (1.5-4.5 px), so such a camera is left out of the fit for most of its detections while the fit
  reports success. A warning from :data:`DISAGREEMENT_WARNING_RATIO` times and
  :data:`DISAGREEMENT_WARNING_PX` (beyond ``b = 10`` sigmas, where the loss tapers off, for most
  keypoints). A camera rotated by 2 degrees on an 8 m rig (~50 px) is a warning; a flipped
  translation (hundreds of px) an error. The shared trials' cameras sit at 2.5-30 px (at most
  6 times the others, a camera of 30 px), under the warning.
- **Swapped names** (:func:`swapped_names`): two cameras each at least
  :data:`DISAGREEMENT_WARNING_RATIO` times the others, each of whose detections fit the other's
  calibration at most half as far off as its own and like the other cameras, are swapped
  between the pose files and the calibration (or the metadata's camera order, which names an
  AcinoSet file's cameras): an error, whatever the size (two neighbouring cameras of a shared
  trial swapped sat at 30 px only), as distinct cameras never fit each other's detections
  better than their own. Every swap of two of the six cameras of a shared AcinoSet trial is
  found, and of a five- or six-camera synthetic rig; in the four-camera synthetic rig (two
  mirror-symmetric pairs around a nearly planar animal) a swapped pair finds another
  consistent reconstruction with the two right cameras and is not seen.

A camera of weight 0 (``camera_weights``, ``--camera-weight CAMERA=0``) is left out of the fit:
its errors are warnings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from itertools import combinations
from typing import Literal

import numpy as np

from wildmotion.errors import ModelError, TrialError
from wildmotion.estimation.initialise import triangulate
from wildmotion.model.cameras import Camera
from wildmotion.model.detections import used_detections
from wildmotion.model.trial import Trial

#: Used detections may lie this fraction of the image width / height beyond the image.
IMAGE_MARGIN_FRACTION = 0.02
#: Detections beyond the margin that make an error: at least this many ...
OUTSIDE_ERROR_COUNT = 3
#: ... and at least this fraction of the camera's used detections (fewer: a warning).
OUTSIDE_ERROR_FRACTION = 0.005
#: Cameras closer than this fraction of their distance to the animal ...
SAME_POSITION_FRACTION = 1e-3
#: ... and turned less than this (degrees) from each other have the same pose.
SAME_ORIENTATION_DEG = 0.1
#: Triangulated animal / model size beyond which (or below whose inverse) the units are wrong.
SCALE_ERROR_RATIO = math.sqrt(10.0)
#: ... and beyond which it is a warning.
SCALE_WARNING_RATIO = 2.0
#: A camera further than this (m) from the triangulated animal is an error.
FAR_ERROR_M = 1000.0
#: A camera further than this many times the spread of the triangulated points is a warning.
FAR_SPREAD_RATIO = 100.0
#: Fewer of the points seen by 2+ cameras triangulating than this fraction: an error ...
TRIANGULATED_ERROR_FRACTION = 0.1
#: ... and than this fraction: a warning.
TRIANGULATED_WARNING_FRACTION = 0.5
#: A camera's median residual this many times the others' median, and ...
DISAGREEMENT_ERROR_RATIO = 5.0
#: ... at least this (px), is an error.
DISAGREEMENT_ERROR_PX = 100.0
#: A camera's median residual this many times the others' median, and ...
DISAGREEMENT_WARNING_RATIO = 2.0
#: ... at least this (px), is a warning.
DISAGREEMENT_WARNING_PX = 40.0
#: Cameras with fewer residuals than this are not compared.
MIN_RESIDUALS = 10

#: Metres per unit of the length units of ``calibration_units`` (as
#: :data:`wildmotion.io.calibration.LENGTH_UNITS`).
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: The unit each calibration format is read in by default, by suffix (as
#: :data:`wildmotion.io.calibration.FORMAT_UNITS`; a folder is OpenCV YAML).
_SUFFIX_UNITS = {".toml": "m", ".json": "m"}
_YAML_UNITS = "mm"
#: Typical camera-to-animal distance (m) of the rigs, for naming a likely unit from distances.
_TYPICAL_DISTANCE_M = 5.0

Level = Literal["error", "warning"]


@dataclass(frozen=True)
class RigFinding:
    """One finding of a check.

    Attributes
    ----------
    level : {"error", "warning"}
        An error: the calibration cannot be right for these detections; a warning: worth a look.
    check : str
        The check: ``"image size"``, ``"identical poses"``, ``"scale"``, ``"far cameras"``,
        ``"triangulation"``, ``"swapped names"`` or ``"disagreement"``.
    message : str
        What was found, naming the file and camera, and what to check.
    cameras : tuple of str
        The cameras concerned.
    """

    level: Level
    check: str
    message: str
    cameras: tuple[str, ...] = ()


def check_rig(
    trial: Trial,
    threshold: float = 0.5,
    *,
    inlier_px: float = 15.0,
    camera_weights: Mapping[str, float] | None = None,
    points: np.ndarray | None = None,
) -> list[str]:
    """Run every check of the trial's cameras; raise on errors, return the warnings.

    Parameters
    ----------
    trial : Trial
        A loaded trial (with its body model for the scale check, as :func:`wildmotion.load_trial`
        reads it; without one, that check is skipped).
    threshold : float
        Likelihood threshold of a used detection (strict, as the fit's).
    inlier_px : float
        Triangulation inlier threshold (px), as the fit's.
    camera_weights : mapping of str to float, optional
        The fit's camera weights; a camera of weight 0 is left out of the fit, and its errors
        are warnings.
    points : numpy.ndarray, optional
        The detections' triangulation with ``threshold`` and ``inlier_px``
        (:func:`trial_points`), where it is already made.

    Returns
    -------
    list of str
        The warnings' messages, to log.

    Raises
    ------
    TrialError
        With every error's message, one per line, where a check finds an error.
    """
    findings = rig_findings(
        trial, threshold, inlier_px=inlier_px, camera_weights=camera_weights, points=points
    )
    errors = [f.message for f in findings if f.level == "error"]
    if errors:
        head = (
            f"{trial.path}: the calibration cannot be right for these detections"
            if len(errors) > 1
            else None
        )
        raise TrialError("\n".join([head, *errors] if head else errors))
    return [f.message for f in findings if f.level == "warning"]


def rig_findings(
    trial: Trial,
    threshold: float = 0.5,
    *,
    inlier_px: float = 15.0,
    camera_weights: Mapping[str, float] | None = None,
    points: np.ndarray | None = None,
) -> list[RigFinding]:
    """Every check's findings (errors and warnings), in the order of the module's list.

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    threshold : float
        Likelihood threshold of a used detection (strict).
    inlier_px : float
        Triangulation inlier threshold (px).
    camera_weights : mapping of str to float, optional
        The fit's camera weights (weight 0: errors of that camera become warnings).
    points : numpy.ndarray, optional
        The detections' triangulation with ``threshold`` and ``inlier_px``
        (:func:`trial_points`), where it is already made.

    Returns
    -------
    list of RigFinding
        The findings; empty where everything looks right.
    """
    if points is None:
        points = trial_points(trial, threshold, inlier_px)
    findings = detections_outside_image(trial, threshold)
    findings += identical_poses(trial, points)
    scale = calibration_scale(trial, points)
    findings += scale
    units_named = any(f.level == "error" for f in scale)
    findings += [f for f in far_cameras(trial, points) if not (units_named and f.level == "error")]
    findings += camera_disagreement(trial, points, threshold)
    return _weighted(findings, camera_weights)


def trial_points(trial: Trial, threshold: float = 0.5, inlier_px: float = 15.0) -> np.ndarray:
    """The trial's detections triangulated, ``(N, M, 3)`` (see ``initialise.triangulate``).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    threshold : float
        Likelihood threshold of a used detection (strict).
    inlier_px : float
        Triangulation inlier threshold (px).

    Returns
    -------
    numpy.ndarray
        World points (m), NaN where no consistent point exists; quietly also for a wrong
        calibration (the checks judge it).
    """
    detections, likelihood = _arrays(trial)
    with np.errstate(all="ignore"):  # points behind a wrong camera divide by zero depths
        return triangulate(trial.rig, detections, likelihood, threshold, inlier_px)


def detections_outside_image(trial: Trial, threshold: float = 0.5) -> list[RigFinding]:
    """Used detections beyond the calibration's image size (see the module notes).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    threshold : float
        Likelihood threshold of a used detection (strict).

    Returns
    -------
    list of RigFinding
        One per camera with used detections more than :data:`IMAGE_MARGIN_FRACTION` of the
        image beyond its declared size.
    """
    detections, likelihood = _arrays(trial)
    used = used_detections(detections, likelihood, threshold)
    findings = []
    for c, cam in enumerate(trial.rig.cameras):
        width, height = cam.image_size
        uv = detections[:, c]
        margin_u, margin_v = IMAGE_MARGIN_FRACTION * width, IMAGE_MARGIN_FRACTION * height
        with np.errstate(invalid="ignore"):
            beyond = np.maximum(
                np.maximum(-uv[..., 0] - margin_u, uv[..., 0] - width - margin_u),
                np.maximum(-uv[..., 1] - margin_v, uv[..., 1] - height - margin_v),
            )
        outside = used[:, c] & (beyond > 0)
        count, n_used = int(outside.sum()), int(used[:, c].sum())
        if count == 0:
            continue
        f, k = np.unravel_index(np.argmax(np.where(outside, beyond, -np.inf)), outside.shape)
        frame = int(trial.frames[f])
        row = frame - trial.frame_offsets.get(cam.name, 0)
        error = count >= OUTSIDE_ERROR_COUNT and count >= OUTSIDE_ERROR_FRACTION * n_used
        u, v = (float(x) for x in uv[f, k])
        message = (
            f"{_pose_file(trial, cam.name)}: camera {cam.name}: {count} of its {n_used} used "
            f"detections (likelihood > {threshold:g}) lie beyond the image size {width}x{height} "
            f"px that {_calibration_name(trial)} declares for it, by more than "
            f"{100 * IMAGE_MARGIN_FRACTION:g}% of the image; the worst is "
            f"({u:.0f}, {v:.0f}) px ({trial.keypoint_names[k]}, camera-1 frame {frame}, row "
            f"{row} of the pose file). "
            + (
                "Check that the calibration was made at the resolution of the video the pose "
                "file comes from (not a cropped or rescaled copy): its intrinsics are of "
                "another image"
                if error
                else "Too few to be a wrong image size; a filter's overshoot at the border?"
            )
        )
        findings.append(
            RigFinding("error" if error else "warning", "image size", message, (cam.name,))
        )
    return findings


def identical_poses(trial: Trial, points: np.ndarray | None = None) -> list[RigFinding]:
    """Pairs of cameras with (near-)identical poses (see the module notes).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    points : numpy.ndarray, optional
        Triangulated points ``(N, M, 3)``; their median is the animal's place, from which the
        cameras' distances set the tolerance (default: the world origin).

    Returns
    -------
    list of RigFinding
        One error per pair of cameras with the same pose.
    """
    rig = trial.rig
    centre = _centre(points)
    findings = []
    for a, b in combinations(rig.cameras, 2):
        distance = max(
            float(np.linalg.norm(a.center - centre)), float(np.linalg.norm(b.center - centre))
        )
        apart = float(np.linalg.norm(a.center - b.center))
        angle = _rotation_angle_deg(a, b)
        if apart > SAME_POSITION_FRACTION * distance or angle > SAME_ORIENTATION_DEG:
            continue
        same_lens = (
            a.model == b.model
            and np.array_equal(a.matrix, b.matrix)
            and np.array_equal(a.distortion, b.distortion)
        )
        findings.append(
            RigFinding(
                "error",
                "identical poses",
                f"{_calibration_name(trial)}: cameras {a.name} and {b.name} have the same pose "
                f"(centres {_length(apart)} apart, {distance:.3g} m from the animal; "
                f"orientations {angle:.3f} degrees apart"
                + ("; the same intrinsics too" if same_lens else "")
                + "): a copied calibration entry? Two distinct cameras are never calibrated "
                f"that close. Check the entries of {a.name} and {b.name} in the calibration "
                "(recalibrate the camera whose entry was copied)",
                (a.name, b.name),
            )
        )
    return findings


def calibration_scale(trial: Trial, points: np.ndarray) -> list[RigFinding]:
    """The triangulated animal's size against its body model's (see the module notes).

    Parameters
    ----------
    trial : Trial
        A loaded trial; without a body model (``trial.model``) nothing is checked.
    points : numpy.ndarray
        Triangulated points ``(N, M, 3)`` in the trial's keypoint order.

    Returns
    -------
    list of RigFinding
        An error naming the likely unit where the ratio is beyond :data:`SCALE_ERROR_RATIO`,
        a warning beyond :data:`SCALE_WARNING_RATIO`; else nothing.
    """
    ratio = body_scale_ratio(trial, points)
    if ratio is None or 1 / SCALE_WARNING_RATIO <= ratio <= SCALE_WARNING_RATIO:
        return []
    model = trial.model
    assert model is not None  # body_scale_ratio returns None without one
    subject = _subject(trial)
    current, described = _current_units(trial)
    size = (
        f"the animal triangulated with {_calibration_name(trial)} is {_times(ratio)} the size "
        f"of model {model.name!r}, subject {subject!r} (median over marker pairs)"
    )
    if 1 / SCALE_ERROR_RATIO < ratio < SCALE_ERROR_RATIO:
        return [
            RigFinding(
                "warning",
                "scale",
                f"{trial.path / 'metadata.json'}: {size}; the calibration was read in "
                f"{described}. Check 'calibration_units', the subject and the body model",
            )
        ]
    return [
        RigFinding(
            "error",
            "scale",
            f"{trial.path / 'metadata.json'}: {size}: the calibration's translations are not in "
            f"the unit they were read in ({described}), or the body model is not of this "
            f"animal. {_unit_advice(current / ratio)}",
        )
    ]


def body_scale_ratio(trial: Trial, points: np.ndarray) -> float | None:
    """Median ratio of triangulated to model marker-pair distances (pairs over 10% of the body).

    Parameters
    ----------
    trial : Trial
        A loaded trial with its body model.
    points : numpy.ndarray
        Triangulated points ``(N, M, 3)`` in the trial's keypoint order.

    Returns
    -------
    float or None
        The ratio (1: the model's size); None without a body model, with an unknown subject,
        fewer than three of the model's markers, or fewer than :data:`MIN_RESIDUALS` distances.
    """
    model = trial.model
    if model is None:
        return None
    try:
        params = model.parameters(_subject(trial))
    except ModelError:
        return None
    from wildmotion.skeleton.kinematics import marker_positions

    names = [k for k in trial.keypoint_names if k in model.marker_names]
    if len(names) < 3:
        return None
    rest = marker_positions(model, np.zeros((1, model.n_dof)), params)[0]
    rest = rest[[model.marker_names.index(k) for k in names]]
    pts = np.asarray(points)[:, [trial.keypoint_names.index(k) for k in names]]
    i, j = np.triu_indices(len(names), 1)
    model_d = np.linalg.norm(rest[i] - rest[j], axis=-1)
    long = model_d > 0.1 * model_d.max()
    if not long.any():
        return None
    seen = np.linalg.norm(pts[:, i[long]] - pts[:, j[long]], axis=-1) / model_d[long]
    seen = seen[np.isfinite(seen)]
    return float(np.median(seen)) if seen.size >= MIN_RESIDUALS else None


def far_cameras(trial: Trial, points: np.ndarray) -> list[RigFinding]:
    """Cameras implausibly far from the triangulated animal (see the module notes).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    points : numpy.ndarray
        Triangulated points ``(N, M, 3)``.

    Returns
    -------
    list of RigFinding
        An error listing the cameras beyond :data:`FAR_ERROR_M`, with the likely unit; a
        warning listing those beyond :data:`FAR_SPREAD_RATIO` times the points' spread.
    """
    finite = _finite_points(points)
    if finite.shape[0] < MIN_RESIDUALS:
        return []
    centre = np.median(finite, axis=0)
    spread = float(np.percentile(np.linalg.norm(finite - centre, axis=1), 95))
    cams = trial.rig.cameras
    distance = {c.name: float(np.linalg.norm(c.center - centre)) for c in cams}
    far = [n for n in distance if distance[n] > FAR_ERROR_M]
    findings = []
    if far:
        near = [distance[n] for n in distance if n not in far]
        current, described = _current_units(trial)
        listed = ", ".join(f"{n} is {_length(distance[n])}" for n in far)
        if near:  # the other cameras are at plausible distances: these are in another unit
            factor = _nearest_unit_factor(np.median([distance[n] for n in far]) / np.median(near))
            their = "its translation looks" if len(far) == 1 else "their translations look"
            advice = (
                f"Against the other cameras ({_span(near)} away) {their} {1 / factor:.0f} times "
                "too large: in another unit than the rest of the calibration? Check the entries "
                f"of {', '.join(far)} (recalibrate in the rig's unit)"
            )
        else:
            factor = _distance_unit_factor(float(np.median(list(distance.values()))))
            advice = (
                f"{_unit_advice(current * factor)}; the cameras would then be "
                f"{_span([d * factor for d in distance.values()])} from the animal"
            )
        findings.append(
            RigFinding(
                "error",
                "far cameras",
                f"{_calibration_name(trial)}: camera {listed} from the triangulated animal "
                f"(read in {described}): no rig films an animal from over {FAR_ERROR_M:g} m. "
                + advice,
                tuple(far),
            )
        )
    wide = [n for n in distance if n not in far and distance[n] > FAR_SPREAD_RATIO * spread]
    if wide and spread > 0:
        listed = ", ".join(
            f"{n} is {_length(distance[n])} ({distance[n] / spread:.0f} times)" for n in wide
        )
        findings.append(
            RigFinding(
                "warning",
                "far cameras",
                f"{_calibration_name(trial)}: camera {listed} from the animal, whose "
                f"triangulated points spread {_length(spread)} (95th percentile from their "
                "median): is a translation in another unit, or is the camera that far?",
                tuple(wide),
            )
        )
    return findings


@dataclass(frozen=True)
class CameraResiduals:
    """Reprojection residuals of one camera's used detections of the triangulated points.

    Attributes
    ----------
    camera : str
        Camera name.
    median_px : float
        Median residual (px); inf where most points are behind the camera, NaN without any.
    count : int
        Used detections of a triangulated point.
    behind : int
        Of those, points behind the camera (counted as infinitely far).
    """

    camera: str
    median_px: float
    count: int
    behind: int


def camera_residuals(
    trial: Trial, points: np.ndarray, threshold: float = 0.5, camera: Camera | None = None
) -> list[CameraResiduals]:
    """Each camera's median residual of the triangulated points over its used detections.

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    points : numpy.ndarray
        Triangulated points ``(N, M, 3)``.
    threshold : float
        Likelihood threshold of a used detection (strict).
    camera : Camera, optional
        Project into this camera instead of each view's own (to test swapped names).

    Returns
    -------
    list of CameraResiduals
        In rig order.
    """
    detections, likelihood = _arrays(trial)
    used = used_detections(detections, likelihood, threshold) & np.isfinite(points).all(-1)[:, None]
    safe = np.where(np.isfinite(points), points, 0.0)
    out = []
    for c, cam in enumerate(trial.rig.cameras):
        lens = camera or cam
        mask = used[:, c]
        front = lens.depth(safe) > 0
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            residual = np.linalg.norm(lens.project(safe) - detections[:, c], axis=-1)
        residual = np.where(front, residual, np.inf)[mask]
        residual = np.where(np.isnan(residual), np.inf, residual)
        median = float(np.median(residual)) if residual.size else math.nan
        out.append(CameraResiduals(cam.name, median, int(mask.sum()), int((~front[mask]).sum())))
    return out


def camera_disagreement(
    trial: Trial, points: np.ndarray, threshold: float = 0.5
) -> list[RigFinding]:
    """Cameras that disagree with the others after the robust triangulation (module notes).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    points : numpy.ndarray
        Points ``(N, M, 3)`` of :func:`~wildmotion.estimation.initialise.triangulate`.
    threshold : float
        Likelihood threshold of a used detection (strict).

    Returns
    -------
    list of RigFinding
        A triangulation finding where too few points triangulate; per disagreeing camera an
        error or a warning, with the mapping of camera names to files and, where two cameras'
        names look swapped, which.
    """
    detections, likelihood = _arrays(trial)
    used = used_detections(detections, likelihood, threshold)
    findings: list[RigFinding] = []
    seen = used.sum(axis=1) >= 2
    made = seen & np.isfinite(points).all(axis=-1)
    n_seen, n_made = int(seen.sum()), int(made.sum())
    if n_seen and n_made < TRIANGULATED_WARNING_FRACTION * n_seen:
        level: Level = "error" if n_made < TRIANGULATED_ERROR_FRACTION * n_seen else "warning"
        findings.append(
            RigFinding(
                level,
                "triangulation",
                f"{_calibration_name(trial)}: only {n_made} of the {n_seen} points (frame, "
                f"keypoint) seen by two or more cameras triangulate from cameras that agree "
                f"with each other: the cameras' calibrations do not fit their detections. "
                f"{_check_list()}. Cameras: {_mapping(trial, trial.rig.names)}",
                tuple(trial.rig.names),
            )
        )
    stats = camera_residuals(trial, points, threshold)
    compared = [s for s in stats if s.count >= MIN_RESIDUALS and not math.isnan(s.median_px)]
    if len(compared) < 3:
        return findings  # two cameras cannot tell which of them is wrong
    reference = {
        s.camera: float(np.median([o.median_px for o in compared if o is not s])) for s in compared
    }
    ratio = {s.camera: s.median_px / max(reference[s.camera], 1e-9) for s in compared}
    by_name = {s.camera: s for s in compared}
    swaps = swapped_names(trial, points, threshold, stats)
    for (a, b), (ab, ba) in swaps.items():
        sa, sb = by_name[a], by_name[b]
        findings.append(
            RigFinding(
                "error",
                "swapped names",
                f"{_calibration_name(trial)}: cameras {a} and {b} look swapped: {a}'s "
                f"detections fit the calibration of {b} (median reprojection error "
                f"{_px(ab)}) and {b}'s fit that of {a} ({_px(ba)}), against {_px(sa.median_px)} "
                f"and {_px(sb.median_px)} as named (the other cameras: "
                f"{_px(float(np.median([o.median_px for o in compared if o not in (sa, sb)])))}"
                f"). The camera names differ between the pose files and the calibration (or "
                f"metadata.json 'cameras', whose order names an AcinoSet file's cameras): "
                f"rename them so that each pose file and calibration entry is of one camera. "
                f"Cameras: {_mapping(trial, [a, b])}",
                (a, b),
            )
        )
    swapped = {c for pair in swaps for c in pair}
    for s in compared:
        if s.camera in swapped:
            continue
        if s.median_px >= DISAGREEMENT_ERROR_PX and ratio[s.camera] >= DISAGREEMENT_ERROR_RATIO:
            level = "error"
        elif (
            s.median_px >= DISAGREEMENT_WARNING_PX and ratio[s.camera] >= DISAGREEMENT_WARNING_RATIO
        ):
            level = "warning"
        else:
            continue
        behind = f"; {s.behind} of these points are behind the camera" if s.behind else ""
        findings.append(
            RigFinding(
                level,
                "disagreement",
                f"{_calibration_name(trial)}: camera {s.camera} disagrees with the other "
                f"cameras: the median reprojection error of the triangulated points over its "
                f"{s.count} used detections is {_px(s.median_px)}, {_versus(ratio[s.camera])}"
                f"the other cameras' {_px(reference[s.camera])} (median of their medians)"
                f"{behind}. {_check_list(s.camera)}. Cameras: {_mapping(trial, [s.camera])}",
                (s.camera,),
            )
        )
    return findings


def swapped_names(
    trial: Trial,
    points: np.ndarray,
    threshold: float = 0.5,
    stats: list[CameraResiduals] | None = None,
) -> dict[tuple[str, str], tuple[float, float]]:
    """Pairs of cameras whose names look swapped: each one's detections fit the other's camera.

    Candidates are the cameras whose median residual is at least
    :data:`DISAGREEMENT_WARNING_RATIO` times the median of the other cameras' medians. A pair
    ``(a, b)`` of candidates is swapped where ``a``'s detections projected with ``b``'s
    calibration and ``b``'s with ``a``'s have medians at most half their own and at most
    :data:`DISAGREEMENT_WARNING_PX` or :data:`DISAGREEMENT_WARNING_RATIO` times the other
    cameras' median (a camera left out of the triangulation reprojects worse than those it was
    made from): crossed, they look like the other cameras. Distinct cameras do not fit each
    other's detections better than their own, so a pair found is a swap whatever its size (two
    neighbouring cameras swapped sat at 30 px in a shared trial).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    points : numpy.ndarray
        Points ``(N, M, 3)`` of :func:`~wildmotion.estimation.initialise.triangulate`.
    threshold : float
        Likelihood threshold of a used detection (strict).
    stats : list of CameraResiduals, optional
        :func:`camera_residuals` of these points, where already computed.

    Returns
    -------
    dict
        ``(a, b)`` (in rig order) to the crossed medians ``(a's detections with b's
        calibration, b's with a's)`` in px.
    """
    stats = stats if stats is not None else camera_residuals(trial, points, threshold)
    compared = [s for s in stats if s.count >= MIN_RESIDUALS and not math.isnan(s.median_px)]
    if len(compared) < 3:
        return {}
    own = {s.camera: s.median_px for s in compared}

    def reference(*left_out: str) -> float:
        return float(np.median([s.median_px for s in compared if s.camera not in left_out]))

    candidates = [c for c in own if own[c] >= DISAGREEMENT_WARNING_RATIO * reference(c)]
    names = trial.rig.names
    crossed = {}
    for b in candidates:
        into_b = camera_residuals(trial, points, threshold, camera=trial.rig[b])
        for a in candidates:
            if a != b:
                crossed[a, b] = into_b[names.index(a)].median_px
    out: dict[tuple[str, str], tuple[float, float]] = {}
    taken: set[str] = set()
    pairs = sorted(combinations(candidates, 2), key=lambda p: crossed[p] + crossed[p[::-1]])
    for a, b in pairs:
        if a in taken or b in taken:
            continue
        others = reference(a, b)
        ab, ba = crossed[a, b], crossed[b, a]
        if (
            ab <= 0.5 * own[a]
            and ba <= 0.5 * own[b]
            and max(ab, ba) <= max(DISAGREEMENT_WARNING_PX, DISAGREEMENT_WARNING_RATIO * others)
        ):
            out[a, b] = (ab, ba)
            taken |= {a, b}
    return out


def _weighted(
    findings: list[RigFinding], camera_weights: Mapping[str, float] | None
) -> list[RigFinding]:
    """Errors of cameras that all have weight 0 become warnings (the fit leaves them out)."""
    if not camera_weights:
        return findings
    out = []
    for f in findings:
        ignored = f.cameras and all(camera_weights.get(c, 1.0) == 0 for c in f.cameras)
        fitted = ("image size", "disagreement", "swapped names")
        if f.level == "error" and ignored and f.check in fitted:
            f = RigFinding(
                "warning", f.check, f.message + " (camera weight 0: not fitted)", f.cameras
            )
        out.append(f)
    return out


def _arrays(trial: Trial) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(trial.keypoints, dtype=float), np.asarray(trial.likelihood, dtype=float)


def _finite_points(points: np.ndarray | None) -> np.ndarray:
    if points is None:
        return np.zeros((0, 3))
    flat = np.asarray(points, dtype=float).reshape(-1, 3)
    return flat[np.isfinite(flat).all(axis=1)]


def _centre(points: np.ndarray | None) -> np.ndarray:
    finite = _finite_points(points)
    return np.median(finite, axis=0) if finite.size else np.zeros(3)


def _rotation_angle_deg(a: Camera, b: Camera) -> float:
    cos = (np.trace(a.rotation @ b.rotation.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _subject(trial: Trial) -> str | None:
    model = trial.model
    if model is None:
        return None
    return trial.subject if trial.subject in model.subjects else None


def _current_units(trial: Trial) -> tuple[float, str]:
    """Metres per file unit the calibration was read in, and those words."""
    given = trial.metadata.get("calibration_units")
    if given is not None:
        scale = _UNITS.get(given.lower(), math.nan) if isinstance(given, str) else float(given)
        return scale, f"calibration_units {given!r} of metadata.json"
    path = trial.calibration_file
    suffix = path.suffix.lower() if path is not None else ""
    unit = _SUFFIX_UNITS.get(suffix, _YAML_UNITS)
    return _UNITS[
        unit
    ], f"{unit!r}, the format's default, as metadata.json has no calibration_units"


def _unit_advice(metres_per_unit: float) -> str:
    """What to set ``calibration_units`` to, for a file of ``metres_per_unit``."""
    if not math.isfinite(metres_per_unit) or metres_per_unit <= 0:
        return "Check 'calibration_units' in metadata.json"
    name = min(_UNITS, key=lambda n: abs(math.log10(_UNITS[n] / metres_per_unit)))
    if abs(math.log10(_UNITS[name] / metres_per_unit)) < 0.5:  # within sqrt(10)
        return (
            f'The file looks like it is in {_UNIT_WORDS[name]}: set "calibration_units": '
            f'"{name}" in metadata.json (a board given in {_UNIT_WORDS[name]}, e.g. '
            "sleap-anipose's, gives a calibration in that unit)"
        )
    return (
        f'Its unit looks like {metres_per_unit:.3g} m: set "calibration_units": '
        f"{metres_per_unit:.3g} (metres per unit) in metadata.json, or check the calibration"
    )


_UNIT_WORDS = {"m": "metres", "cm": "centimetres", "mm": "millimetres"}


def _nearest_unit_factor(ratio: float) -> float:
    """The power of ten (10, 100, 1000 or their inverses) nearest ``ratio``, on a log scale."""
    if not math.isfinite(ratio) or ratio <= 0:
        return 1.0
    return 10.0 ** -max(-3, min(3, round(math.log10(ratio))))


def _distance_unit_factor(distance: float) -> float:
    """The factor of 0.01 or 0.001 that brings ``distance`` (m) nearest a typical rig's."""
    return min(
        (0.01, 0.001),
        key=lambda f: abs(math.log10(max(distance * f, 1e-12) / _TYPICAL_DISTANCE_M)),
    )


def _span(distances: list[float]) -> str:
    low, high = min(distances), max(distances)
    return (
        _length(low) if math.isclose(low, high, rel_tol=5e-3) else f"{_length(low)}-{_length(high)}"
    )


def _times(ratio: float) -> str:
    return f"{ratio:.3g} times" if ratio >= 1 else f"1/{1 / ratio:.3g} of"


def _length(metres: float) -> str:
    if metres >= 1000:
        return f"{metres / 1000:.3g} km"
    if metres >= 1:
        return f"{metres:.3g} m"
    return f"{metres * 1000:.3g} mm"


def _versus(ratio: float) -> str:
    return "against " if math.isinf(ratio) else f"{ratio:.3g} times "


def _px(value: float) -> str:
    return "infinite (points behind it)" if math.isinf(value) else f"{value:.1f} px"


def _calibration_name(trial: Trial) -> str:
    return str(trial.calibration_file) if trial.calibration_file is not None else str(trial.path)


def _pose_file(trial: Trial, camera: str) -> str:
    path = trial.pose_files.get(camera)
    return str(path) if path is not None else str(trial.path)


def _calibration_entry(trial: Trial, camera: str) -> str:
    """Where a camera's calibration is in its file, by the format (as the reader matches it)."""
    path = trial.calibration_file
    if path is None:
        return "the rig"
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return f"{path.name} table named {camera!r}"
    if suffix == ".json":
        index = trial.rig.names.index(camera)
        return f"{path.name} cameras[{index}] (named by metadata.json 'cameras' order)"
    return f"{camera}.yaml"


def _mapping(trial: Trial, cameras: list[str]) -> str:
    """Each camera's pose file and calibration entry."""
    return "; ".join(
        f"{c}: pose file {trial.pose_files[c].name if c in trial.pose_files else '?'}, "
        f"calibration {_calibration_entry(trial, c)}"
        for c in cameras
    )


def _check_list(camera: str | None = None) -> str:
    if camera is None:
        return (
            "Check the calibration (is it of this rig and session?), the camera names of "
            "metadata.json 'cameras', of the pose files and of the calibration, and the sync "
            "offsets (metadata.json 'cam_sync')"
        )
    return (
        f"Check {camera}'s calibration (was it moved after calibrating? a flipped or copied "
        f"entry?), its sync offset (metadata.json 'cam_sync' frame_offset) and that its pose "
        f"file is of this camera; to fit without it, give it weight 0 (--camera-weight "
        f"{camera}=0)"
    )

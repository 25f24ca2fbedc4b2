"""The calibration workflows behind the ``wildmotion calibrate`` commands, for Python users.

- :func:`cameras_from_animal`: recover cameras of a trial from the animal's own keypoints (a
  robust bundle adjustment, :func:`~wildmotion.calibration.from_animal.recover_cameras`), then
  optionally refine them jointly with the skeleton's full trajectory
  (:func:`~wildmotion.calibration.trajectory.refine_with_trajectory`); ``calibrate
  from-animal``.
- :func:`cameras_for_rig`: the cameras of a rig, in order, from one or more intrinsics
  calibrations; ``calibrate extrinsics`` then detects the board
  (:func:`~wildmotion.calibration.extrinsics.detect_rig`) and adjusts the rig
  (:func:`~wildmotion.calibration.extrinsics.calibrate_extrinsics`).

Nothing here reads or writes a file: the trial comes from :func:`wildmotion.load_trial`, the
calibrations from :func:`wildmotion.io.calibration.read_calibration`, and the results are
written by :func:`wildmotion.io.calibration.write_calibration`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from wildmotion.calibration.from_animal import (
    FromAnimalReport,
    RecoveryOptions,
    pose_difference,
    recover_cameras,
)
from wildmotion.errors import CalibrationError
from wildmotion.model.cameras import Camera, CameraRig

if TYPE_CHECKING:
    from wildmotion.calibration.trajectory import TrajectoryRefinement
    from wildmotion.model.skeleton import Skeleton
    from wildmotion.model.trial import Trial

log = logging.getLogger(__name__)

#: Methods of :func:`cameras_from_animal`.
FROM_ANIMAL_METHODS = ("bundle", "trajectory")


@dataclass(frozen=True)
class CameraComparison:
    """A recovered camera beside the trial's own calibration of it.

    Attributes
    ----------
    name : str
        Camera name.
    rotation_deg, position_m : float
        Angle of the rotation between the two orientations (degrees) and distance between the
        two centres (m).
    focal_px, given_focal_px : float
        Focal length ``fx`` (px) of the result and of the trial's calibration.
    inliers, observations : int
        Inlier detections of the bundle adjustment, of those it used.
    median_px, rms_px : float
        Median and RMS reprojection error (px) of the inliers in the bundle adjustment.
    trajectory_median_px : float or None
        Median reprojection error (px) after the trajectory refinement, where refined.
    """

    name: str
    rotation_deg: float
    position_m: float
    focal_px: float
    given_focal_px: float
    inliers: int
    observations: int
    median_px: float
    rms_px: float
    trajectory_median_px: float | None = None


@dataclass
class AnimalCalibration:
    """Outcome of :func:`cameras_from_animal`.

    Attributes
    ----------
    rig : CameraRig
        Every camera of the trial, the recovered ones replaced.
    given : CameraRig
        The trial's own calibration.
    recovered : list of str
        The recovered cameras, in the order asked for.
    method : {"bundle", "trajectory"}
        How they were recovered.
    bundle : FromAnimalReport
        The bundle adjustment's report.
    refinement : TrajectoryRefinement or None
        The trajectory refinement's outcome (method ``"trajectory"``).
    estimate_focal : bool
        Whether the focal lengths were estimated.
    """

    rig: CameraRig
    given: CameraRig
    recovered: list[str]
    method: str
    bundle: FromAnimalReport
    refinement: TrajectoryRefinement | None = None
    estimate_focal: bool = False

    def lines(self) -> list[str]:
        """A short human-readable summary of each step."""
        return self.bundle.lines() + (self.refinement.lines() if self.refinement else [])

    def comparisons(self) -> list[CameraComparison]:
        """Each recovered camera beside the trial's calibration of it, in recovery order."""
        out = []
        for name in self.recovered:
            rec = self.bundle.cameras[name]
            angle, dist = pose_difference(self.rig[name], self.given[name])
            focal = rec.focal_px if self.refinement is None else self.refinement.focal_px[name]
            out.append(
                CameraComparison(
                    name=name,
                    rotation_deg=angle,
                    position_m=dist,
                    focal_px=focal,
                    given_focal_px=float(self.given[name].matrix[0, 0]),
                    inliers=rec.inliers,
                    observations=rec.observations,
                    median_px=rec.median_px,
                    rms_px=rec.rms_px,
                    trajectory_median_px=(
                        None if self.refinement is None else self.refinement.median_px[name]
                    ),
                )
            )
        return out


def cameras_from_animal(
    trial: Trial,
    cameras: Sequence[str],
    method: str = "bundle",
    options: RecoveryOptions | None = None,
    *,
    verbose: bool = False,
) -> AnimalCalibration:
    """Recover cameras of a trial from the animal's keypoints; the others stay fixed.

    The keypoints are triangulated from the other (calibrated) cameras, each camera to recover
    is placed by PnP and then adjusted jointly with the 3D keypoints (``"bundle"``); with
    ``"trajectory"`` the result is then refined jointly with the full-trajectory estimation of
    the trial's body model (rigid skeleton, smooth motion; FTE cost over all cameras).

    Parameters
    ----------
    trial : Trial
        The trial, as read by :func:`wildmotion.load_trial` (with its model for
        ``"trajectory"``). Of the cameras to recover only the intrinsics are used.
    cameras : sequence of str
        Names of the cameras to recover.
    method : {"bundle", "trajectory"}
        Bundle adjustment only, or followed by the trajectory refinement.
    options : RecoveryOptions, optional
        Settings of the bundle adjustment; its likelihood threshold and ``estimate_focal``
        also apply to the refinement. Default ``RecoveryOptions()``.
    verbose : bool
        Print IPOPT's log of the refinement.

    Returns
    -------
    AnimalCalibration
        The rig with the recovered cameras, and the report of each step.

    Raises
    ------
    CalibrationError
        On an unknown method or camera, too few usable detections, degenerate geometry, or a
        trajectory refinement without the trial's body model.
    SolverError
        If the trajectory refinement does not converge.
    """
    if method not in FROM_ANIMAL_METHODS:
        raise CalibrationError(
            f"unknown method {method!r}; expected one of {', '.join(FROM_ANIMAL_METHODS)}"
        )
    options = options or RecoveryOptions()
    names = list(cameras)
    skeleton = _trial_model(trial) if method == "trajectory" else None
    detections, likelihood = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    log.info("bundle adjustment of %s from the animal's keypoints", ", ".join(names))
    rig, bundle = recover_cameras(trial.rig, detections, likelihood, names, options=options)
    refinement = None
    if skeleton is not None:
        rig, refinement = _refine(trial, skeleton, rig, names, options, verbose)
    return AnimalCalibration(
        rig=rig,
        given=trial.rig,
        recovered=names,
        method=method,
        bundle=bundle,
        refinement=refinement,
        estimate_focal=options.estimate_focal,
    )


def _trial_model(trial: Trial) -> Skeleton:
    """The trial's body model, whose markers must be the trial's keypoints."""
    if trial.model is None:
        raise CalibrationError(
            f"{trial.name}: the trajectory method needs the trial's body model; read the trial "
            "with wildmotion.load_trial(path, model=...)"
        )
    if list(trial.keypoint_names) != list(trial.model.marker_names):
        raise CalibrationError(
            f"{trial.name}: the trial's keypoints {trial.keypoint_names} are not the markers "
            f"of its body model {trial.model.marker_names}"
        )
    return trial.model


def _refine(
    trial: Trial,
    skeleton: Skeleton,
    rig: CameraRig,
    names: list[str],
    options: RecoveryOptions,
    verbose: bool,
) -> tuple[CameraRig, TrajectoryRefinement]:
    """The recovered cameras refined jointly with the trial's full trajectory."""
    from wildmotion.calibration.trajectory import refine_with_trajectory
    from wildmotion.estimation.fte import FteOptions

    log.info("refining jointly with the full trajectory")
    return refine_with_trajectory(
        skeleton,
        skeleton.parameters(trial.subject),
        rig,
        trial.keypoints.to_numpy(),
        trial.likelihood.to_numpy(),
        trial.fps,
        names,
        options=FteOptions(likelihood_threshold=options.likelihood_threshold),
        estimate_focal=options.estimate_focal,
        verbose=verbose,
    )


def cameras_for_rig(
    intrinsics: Sequence[CameraRig], names: Sequence[str] | None = None
) -> list[Camera]:
    """The cameras of a rig to calibrate, from one or more intrinsics calibrations.

    Parameters
    ----------
    intrinsics : sequence of CameraRig
        Calibrations holding the cameras' intrinsics (e.g. one file per camera); their poses
        are not used.
    names : sequence of str, optional
        The cameras to use, in this order (the first defines the rig frame); default: every
        camera, in the order given.

    Returns
    -------
    list of Camera
        The cameras, in rig order.

    Raises
    ------
    CalibrationError
        If a camera appears in more than one calibration or a name is not among them.
    """
    cams = [cam for rig in intrinsics for cam in rig.cameras]
    available = [c.name for c in cams]
    dup = sorted({n for n in available if available.count(n) > 1})
    if dup:
        raise CalibrationError(f"cameras {dup} appear in more than one intrinsics calibration")
    if not names:
        return cams
    unknown = [n for n in names if n not in available]
    if unknown:
        raise CalibrationError(f"cameras {unknown} are not in the intrinsics {available}")
    return [cams[available.index(n)] for n in names]

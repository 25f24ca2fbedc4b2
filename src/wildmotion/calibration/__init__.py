"""Camera calibration: boards, synthetic images, intrinsics, rig extrinsics and world frame.

- :mod:`~wildmotion.calibration.boards`: checkerboard and ChArUco boards.
- :mod:`~wildmotion.calibration.render`: synthetic calibration images with known truth.
- :mod:`~wildmotion.calibration.intrinsics`: detection and OpenCV intrinsic calibration, and
  how far the board views reach towards the image corners (:func:`distortion_extent`).
- :mod:`~wildmotion.calibration.extrinsics`: frames of one instant matched across the cameras'
  folders (:func:`match_frames`), bundle adjustment of a rig; world frame.
- :mod:`~wildmotion.calibration.from_animal`: cameras recovered from the animal's keypoints.
- :mod:`~wildmotion.calibration.trajectory`: those refined with the full trajectory.
- :mod:`~wildmotion.calibration.workflows`: the workflows of the ``wildmotion calibrate``
  commands (:func:`cameras_from_animal`, :func:`cameras_for_rig`).
- :mod:`~wildmotion.viz.calibration`: camera layout (top view) and reprojection-error figures.
- :mod:`~wildmotion.io.targets`: target files, target and world-point labels, and the board
  observations kept next to a rig (nothing in this package opens a file, except the images
  and videos read for board detection).
- :mod:`~wildmotion.cli.calibrate`: the ``wildmotion calibrate`` commands.

:func:`refine_with_trajectory` and :class:`TrajectoryRefinement` (CasADi) are imported on
first use.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

from wildmotion.calibration.boards import CharucoBoard, Checkerboard, parse_board
from wildmotion.calibration.extrinsics import (
    ExtrinsicsReport,
    FrameMatching,
    WorldReport,
    calibrate_extrinsics,
    detect_rig,
    match_frames,
    triangulate_point_linear,
    world_frame,
)
from wildmotion.calibration.from_animal import (
    FromAnimalReport,
    RecoveredCamera,
    RecoveryOptions,
    pose_difference,
    recover_cameras,
)
from wildmotion.calibration.intrinsics import (
    DistortionExtent,
    IntrinsicsReport,
    calibrate_intrinsics,
    detect_board,
    detect_frames,
    detect_source,
    distortion_extent,
)
from wildmotion.calibration.workflows import (
    AnimalCalibration,
    CameraComparison,
    cameras_for_rig,
    cameras_from_animal,
)
from wildmotion.errors import CalibrationError
from wildmotion.model.targets import Detection, Detections, Observations, PlanarTarget

if TYPE_CHECKING:
    from wildmotion.calibration.trajectory import TrajectoryRefinement, refine_with_trajectory

#: Public names imported on first use (they load CasADi), and their module.
_LAZY = {
    "TrajectoryRefinement": "wildmotion.calibration.trajectory",
    "refine_with_trajectory": "wildmotion.calibration.trajectory",
}

__all__ = [
    "AnimalCalibration",
    "CalibrationError",
    "CameraComparison",
    "CharucoBoard",
    "Checkerboard",
    "Detection",
    "Detections",
    "DistortionExtent",
    "ExtrinsicsReport",
    "FrameMatching",
    "FromAnimalReport",
    "IntrinsicsReport",
    "Observations",
    "PlanarTarget",
    "RecoveredCamera",
    "RecoveryOptions",
    "TrajectoryRefinement",
    "WorldReport",
    "calibrate_extrinsics",
    "calibrate_intrinsics",
    "cameras_for_rig",
    "cameras_from_animal",
    "detect_board",
    "detect_frames",
    "detect_rig",
    "detect_source",
    "distortion_extent",
    "match_frames",
    "parse_board",
    "pose_difference",
    "recover_cameras",
    "refine_with_trajectory",
    "triangulate_point_linear",
    "world_frame",
]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'wildmotion.calibration' has no attribute {name!r}")
    value = getattr(import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)

"""Camera calibration: boards, synthetic images, intrinsics, rig extrinsics and world frame.

- :mod:`~wildmotion.calibration.boards`: checkerboard, ChArUco and hand-labelled targets.
- :mod:`~wildmotion.calibration.render`: synthetic calibration images with known truth.
- :mod:`~wildmotion.calibration.intrinsics`: detection and OpenCV intrinsic calibration.
- :mod:`~wildmotion.calibration.extrinsics`: bundle adjustment of a rig; world frame.
- :mod:`~wildmotion.viz.calibration`: camera layout (top view) and reprojection-error figures.
- :mod:`~wildmotion.io.targets`: target files, target and world-point labels, and the board
  observations kept next to a rig (nothing in this package opens a file, except the images
  and videos read for board detection).
- :mod:`~wildmotion.cli.calibrate`: the ``wildmotion calibrate`` commands.
"""

from wildmotion.calibration.boards import CharucoBoard, Checkerboard, parse_board
from wildmotion.calibration.extrinsics import (
    ExtrinsicsReport,
    WorldReport,
    calibrate_extrinsics,
    detect_rig,
    world_frame,
)
from wildmotion.calibration.intrinsics import (
    IntrinsicsReport,
    calibrate_intrinsics,
    detect_board,
    detect_frames,
    detect_source,
)
from wildmotion.errors import CalibrationError
from wildmotion.model.targets import Detection, Detections, Observations, PlanarTarget

__all__ = [
    "CalibrationError",
    "CharucoBoard",
    "Checkerboard",
    "Detection",
    "Detections",
    "ExtrinsicsReport",
    "IntrinsicsReport",
    "Observations",
    "PlanarTarget",
    "WorldReport",
    "calibrate_extrinsics",
    "calibrate_intrinsics",
    "detect_board",
    "detect_frames",
    "detect_rig",
    "detect_source",
    "parse_board",
    "world_frame",
]

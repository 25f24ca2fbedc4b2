"""Camera calibration: boards, synthetic images, intrinsics, rig extrinsics and world frame.

- :mod:`~wildmotion.calibration.boards`: checkerboard, ChArUco and hand-labelled targets.
- :mod:`~wildmotion.calibration.render`: synthetic calibration images with known truth.
- :mod:`~wildmotion.calibration.intrinsics`: detection and OpenCV intrinsic calibration.
- :mod:`~wildmotion.calibration.extrinsics`: bundle adjustment of a rig; world frame.
- :mod:`~wildmotion.viz.calibration`: camera layout (top view) and reprojection-error figures.
- :mod:`~wildmotion.cli.calibrate`: the ``wildmotion calibrate`` commands.
"""

from wildmotion.calibration.boards import (
    CharucoBoard,
    Checkerboard,
    PlanarTarget,
    parse_board,
    read_target,
)
from wildmotion.calibration.extrinsics import (
    ExtrinsicsReport,
    WorldReport,
    calibrate_extrinsics,
    detect_rig,
    world_frame,
)
from wildmotion.calibration.intrinsics import (
    Detection,
    Detections,
    IntrinsicsReport,
    calibrate_intrinsics,
    detect_board,
    detect_frames,
    detect_source,
    read_labels,
)
from wildmotion.calibration.observations import Observations
from wildmotion.errors import CalibrationError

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
    "read_labels",
    "read_target",
    "world_frame",
]

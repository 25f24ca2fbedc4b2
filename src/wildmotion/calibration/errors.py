"""Exceptions raised by the calibration tools."""

from __future__ import annotations

from wildmotion.errors import WildmotionError


class CalibrationError(WildmotionError, ValueError):
    """Invalid calibration input or a calibration that cannot be trusted.

    Raised for too few detections, degenerate views, inconsistent image sizes, a target file
    that does not match its labels, or a bundle adjustment that diverged. The message says
    what was found and what is needed.
    """

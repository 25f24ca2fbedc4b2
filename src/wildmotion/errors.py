"""Exceptions raised by wildmotion."""


class WildmotionError(Exception):
    """Base class of the errors raised by wildmotion."""


class TrialError(WildmotionError, ValueError):
    """Invalid or inconsistent trial input (metadata, 2D keypoints, calibration, force plates).

    The message names the file and the field at fault and what was expected.
    """


class ModelError(WildmotionError, ValueError):
    """Invalid body-model description or unknown subject."""


class SolverError(WildmotionError, RuntimeError):
    """The trajectory optimisation did not converge (nothing is written)."""


class CalibrationError(WildmotionError, ValueError):
    """Invalid calibration input or a calibration that cannot be trusted.

    Raised for too few detections, degenerate views, inconsistent image sizes, a target file
    that does not match its labels, or a bundle adjustment that diverged. The message says
    what was found and what is needed.
    """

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


class OutputError(WildmotionError, ValueError):
    """An output path that cannot be used: not a folder, not writable, already there, or locked.

    Raised before any work is done, so that a long fit never fails at its last step.
    """


class Interrupted(BaseException):  # noqa: N818 (not an error: a request to stop)
    """A run stopped by SIGINT (Ctrl-C) or SIGTERM; nothing unfinished was written.

    A ``BaseException``, like :class:`KeyboardInterrupt`, so that code catching errors (a batch
    going on after a failed trial) does not catch it.

    Attributes
    ----------
    signum : int
        The signal received.
    """

    def __init__(self, signum: int) -> None:
        import signal

        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")

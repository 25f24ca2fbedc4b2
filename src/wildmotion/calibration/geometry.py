"""Helpers the calibration tools share: camera-frame projection and OpenCV's error messages.

The lens models and the undistortion are :mod:`wildmotion.model.cameras`'s, the rotations and
poses :mod:`wildmotion.model.geometry`'s.
"""

from __future__ import annotations

import numpy as np

from wildmotion.model.cameras import Camera


def project_camera_frame(camera: Camera, points: np.ndarray, min_depth: float = 1e-6) -> np.ndarray:
    """Project points given in the camera frame ``(..., 3)`` to pixels ``(..., 2)``.

    Depths below ``min_depth`` are clamped, so that the result stays finite (an optimiser
    then sees a large residual rather than a NaN).
    """
    p = np.asarray(points, dtype=float)
    z = np.maximum(p[..., 2], min_depth)
    return camera.to_pixels(p[..., 0] / z, p[..., 1] / z)


def cv_message(err: Exception) -> str:
    """The useful part of an OpenCV error message (without the source path)."""
    text = " ".join(str(err).split())
    marker = "error: "
    return text[text.index(marker) + len(marker) :] if marker in text else text

"""A loaded multi-camera trial (:class:`Trial`) and its contact windows (data only).

The trial folder format and its reader are in :mod:`wildmotion.io.trial`. Frames are camera-1
video frame numbers; camera ``c`` is synchronised by ``frame_offset``: its video frame is the
camera-1 frame minus ``frame_offset``. Dimension names follow ``movement`` (``keypoint``,
``space``), with ``view`` for the cameras and ``uv`` for the pixel coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from wildmotion.model.cameras import CameraRig
from wildmotion.model.skeleton import Skeleton


@dataclass(frozen=True)
class ContactWindow:
    """Frames during which one foot is on the ground.

    Attributes
    ----------
    foot : str
        Foot name (e.g. ``"HFL"``).
    start, end : int
        First and last contact frame (camera-1 frames, both inclusive).
    role : str or None
        E.g. ``"leading"`` / ``"trailing"`` limb, where known.
    source : str or None
        How the contact was obtained, e.g. ``"force_plate"`` or ``"auto_detected"``.
    """

    foot: str
    start: int
    end: int
    role: str | None = None
    source: str | None = None

    @property
    def n_frames(self) -> int:
        """Number of contact frames."""
        return self.end - self.start + 1


@dataclass(eq=False)
class Trial:
    """A loaded, validated multi-camera trial.

    Attributes
    ----------
    name : str
        Trial folder name.
    path : pathlib.Path
        Trial folder.
    fps : float
        Frame rate (Hz).
    start_frame, end_frame : int
        First and last camera-1 frame (both inclusive).
    frames : numpy.ndarray
        Camera-1 frame numbers ``start_frame .. end_frame``.
    subject : str
        Subject (animal) name.
    rig : CameraRig
        Calibrated cameras, in metadata camera order.
    keypoint_names : list of str
        Keypoints, in the order of the ``keypoint`` dimension.
    keypoints : xarray.DataArray
        Detections in pixels, dims ``("frame", "view", "keypoint", "uv")``; NaN where
        missing.
    likelihood : xarray.DataArray
        Detection confidence, dims ``("frame", "view", "keypoint")``; 0 where missing.
    frame_offsets : dict of str to int
        ``frame_offset`` of each camera (video frame = camera-1 frame - offset).
    ground_height : float
        World z of the ground plane (m).
    contacts : dict of str to list of ContactWindow
        Contact windows per foot, sorted by start frame.
    body_weight_N, body_mass_kg : float or None
        Subject body weight (N) and mass (kg), where given.
    metadata : dict
        The raw content of ``metadata.json``.
    pose_files : dict of str to pathlib.Path
        Pose file of each camera.
    calibration_file : pathlib.Path
        Calibration file (or the folder of OpenCV YAML camera files).
    force_plate_file : pathlib.Path or None
        ``force_plates/grf.csv`` where present.
    force_plates : xarray.DataArray or None
        Its content (dims ``("frame", "foot", "space")``, N), where present.
    model : Skeleton or None
        The body model the trial was read for (its markers are the keypoints); set by
        :func:`wildmotion.load_trial`.
    """

    name: str
    path: Path
    fps: float
    start_frame: int
    end_frame: int
    frames: np.ndarray
    subject: str
    rig: CameraRig
    keypoint_names: list[str]
    keypoints: xr.DataArray
    likelihood: xr.DataArray
    frame_offsets: dict[str, int]
    ground_height: float = 0.0
    contacts: dict[str, list[ContactWindow]] = field(default_factory=dict)
    body_weight_N: float | None = None
    body_mass_kg: float | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    pose_files: dict[str, Path] = field(default_factory=dict)
    calibration_file: Path | None = None
    force_plate_file: Path | None = None
    force_plates: xr.DataArray | None = None
    model: Skeleton | None = None

    def body_model(self) -> Skeleton:
        """:attr:`model`, which a fit needs; ValueError where the trial was read without one."""
        if self.model is None:
            raise ValueError("the trial has no body model: read it with wildmotion.load_trial")
        return self.model

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.frames.size)

    @property
    def n_views(self) -> int:
        """Number of cameras."""
        return len(self.rig)

    @property
    def camera_names(self) -> list[str]:
        """Camera names, in the order of the ``view`` dimension."""
        return self.rig.names

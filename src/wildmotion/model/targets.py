"""Calibration targets and what the cameras saw of them (data only, no files, no OpenCV).

- :class:`PlanarTarget`: named points on a plane, for calibration from hand-labelled images
  (read by :func:`wildmotion.io.targets.read_target`).
- :class:`Detection` / :class:`Detections`: the board or target points found in the frames of
  one camera (by :mod:`wildmotion.calibration.intrinsics` or
  :func:`wildmotion.io.targets.read_target_labels`).
- :class:`Observations`: the board points of every camera and frame of a calibration, kept next
  to its rig file (:func:`wildmotion.io.targets.write_observations`) for the error report.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from wildmotion.errors import CalibrationError


@dataclass(frozen=True)
class PlanarTarget:
    """Named points on a plane (metres), for calibration from hand-labelled images.

    Attributes
    ----------
    names : tuple of str
        Point names, in file order; a point's id is its index here.
    points : numpy.ndarray
        ``(n, 2)`` plane coordinates (m).
    name : str
        Target name.
    """

    names: tuple[str, ...]
    points: np.ndarray
    name: str = "target"

    kind = "target"
    orientation_is_unique = True

    @property
    def n_points(self) -> int:
        """Number of points."""
        return len(self.names)

    def object_points(self) -> np.ndarray:
        """Points in the target frame, ``(n, 3)`` metres (``z = 0``)."""
        return np.column_stack([self.points, np.zeros(len(self.names))])

    def index(self, name: str) -> int:
        """Id of the point called ``name``."""
        return self.names.index(name)


@dataclass
class Detection:
    """The board (or target) points found in one frame.

    Attributes
    ----------
    frame : str
        Frame name: image file name, ``video.mp4#000123`` for a video frame, or the image
        name of a hand-labelled view.
    image_points : numpy.ndarray
        ``(n, 2)`` pixel coordinates.
    ids : numpy.ndarray
        ``(n,)`` point ids on the board (corner index, ChArUco id or target point index).
    object_points : numpy.ndarray
        ``(n, 3)`` the same points in the board frame (m).
    """

    frame: str
    image_points: np.ndarray
    ids: np.ndarray
    object_points: np.ndarray

    def __post_init__(self) -> None:
        self.image_points = np.asarray(self.image_points, dtype=float).reshape(-1, 2)
        self.ids = np.asarray(self.ids, dtype=int).ravel()
        self.object_points = np.asarray(self.object_points, dtype=float).reshape(-1, 3)


@dataclass
class Detections:
    """Board detections in the frames of one camera.

    Attributes
    ----------
    image_size : tuple of int
        ``(width, height)`` of every frame.
    views : list of Detection
        Frames where the board was found, in frame order.
    failed : dict of str to str
        Frames where it was not, with the reason.
    board : str
        Board description.
    """

    image_size: tuple[int, int]
    views: list[Detection] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    board: str = ""

    @property
    def frames(self) -> list[str]:
        """Names of the frames with a detection."""
        return [v.frame for v in self.views]

    def by_frame(self) -> dict[str, Detection]:
        """Detections keyed by frame name."""
        return {v.frame: v for v in self.views}


@dataclass
class Observations:
    """Board points seen by the cameras, one row per point and camera.

    Attributes
    ----------
    camera : numpy.ndarray
        ``(n,)`` camera names.
    frame : numpy.ndarray
        ``(n,)`` frame names (synchronised frames share a name across cameras).
    point : numpy.ndarray
        ``(n,)`` point ids on the board.
    object_points : numpy.ndarray
        ``(n, 3)`` points in the board frame (m).
    image_points : numpy.ndarray
        ``(n, 2)`` detected pixels.
    board : str
        Board description.
    """

    camera: np.ndarray
    frame: np.ndarray
    point: np.ndarray
    object_points: np.ndarray
    image_points: np.ndarray
    board: str = ""

    def __post_init__(self) -> None:
        self.camera = np.asarray(self.camera, dtype=str).ravel()
        self.frame = np.asarray(self.frame, dtype=str).ravel()
        self.point = np.asarray(self.point, dtype=int).ravel()
        self.object_points = np.asarray(self.object_points, dtype=float).reshape(-1, 3)
        self.image_points = np.asarray(self.image_points, dtype=float).reshape(-1, 2)
        n = self.camera.size
        sizes = {self.frame.size, self.point.size, len(self.object_points), len(self.image_points)}
        if sizes != {n}:
            raise CalibrationError("observations: columns of different lengths")

    def __len__(self) -> int:
        return int(self.camera.size)

    @classmethod
    def from_detections(cls, detections: Mapping[str, Detections]) -> Observations:
        """Gather the detections of several cameras, keyed by camera name."""
        cams, frames, ids, obj, img = [], [], [], [], []
        board = ""
        for name, dets in detections.items():
            board = board or dets.board
            for v in dets.views:
                cams += [name] * len(v.ids)
                frames += [v.frame] * len(v.ids)
                ids.append(v.ids)
                obj.append(v.object_points)
                img.append(v.image_points)
        if not ids:
            return cls(np.array([], str), np.array([], str), [], np.zeros((0, 3)), np.zeros((0, 2)))
        return cls(
            np.array(cams),
            np.array(frames),
            np.concatenate(ids),
            np.concatenate(obj),
            np.concatenate(img),
            board,
        )

    def select(self, mask: np.ndarray) -> Observations:
        """The rows where ``mask`` is true."""
        m = np.asarray(mask, dtype=bool)
        return Observations(
            self.camera[m],
            self.frame[m],
            self.point[m],
            self.object_points[m],
            self.image_points[m],
            self.board,
        )


def describe_image_sizes(sizes: Mapping[tuple[int, int], list[str]]) -> str:
    """Describe frames of several sizes, most common first, for an error message.

    Parameters
    ----------
    sizes : mapping of (int, int) to list of str
        ``(width, height)`` to the names of the frames of that size.

    Returns
    -------
    str
        E.g. ``"640x480 (2 frames: a.png, b.png); 640x500 (1 frames: c.png); all frames of one
        camera must have the same size"``.
    """
    parts = []
    for (w, h), names in sorted(sizes.items(), key=lambda kv: -len(kv[1])):
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        parts.append(f"{w}x{h} ({len(names)} frames: {shown})")
    return "; ".join(parts) + "; all frames of one camera must have the same size"

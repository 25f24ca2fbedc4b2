"""Board observations of a calibration, kept next to its rig file for the error report.

``calibrate extrinsics --out rig.toml`` (and ``calibrate intrinsics``) also write
``rig.observations.npz``: every detected board point of every camera and frame, in the
board's frame and in pixels. ``calibrate report`` reads it back and reprojects the points
with the rig, whatever world frame the rig was moved to since.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wildmotion.calibration.intrinsics import Detections
from wildmotion.errors import CalibrationError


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

    def save(self, path: Path) -> None:
        """Write to a ``.npz`` file."""
        np.savez_compressed(
            Path(path),
            camera=self.camera,
            frame=self.frame,
            point=self.point,
            object_points=self.object_points,
            image_points=self.image_points,
            board=np.array(self.board),
        )

    @classmethod
    def load(cls, path: Path) -> Observations:
        """Read a file written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise CalibrationError(
                f"{path}: observations file not found; it is written next to the rig by "
                "'calibrate extrinsics' or 'calibrate intrinsics'"
            )
        try:
            with np.load(path, allow_pickle=False) as data:
                return cls(
                    data["camera"],
                    data["frame"],
                    data["point"],
                    data["object_points"],
                    data["image_points"],
                    str(data["board"]) if "board" in data else "",
                )
        except (OSError, ValueError, KeyError) as err:
            raise CalibrationError(f"{path}: not an observations file: {err}") from err


def observations_path(rig_path: Path) -> Path:
    """Where the observations of a rig file are kept: ``rig.toml -> rig.observations.npz``."""
    rig_path = Path(rig_path)
    return rig_path.with_name(rig_path.stem + ".observations.npz")

"""The estimate drawn over each camera's video: reprojected skeleton and detections.

:func:`write_overlays` reads each camera's video with OpenCV and writes a copy with, on every
frame the estimate covers,

- the stick figure of the estimate's model (its ``segments``) and its markers, projected into
  the camera with the estimate's calibration (cyan lines, white dots);
- the 2D detections the fit used (likelihood above the fit's threshold) as filled dots
  coloured by their reprojection residual, green at 0 px through yellow to red at
  ``residual_px`` (default 20 px) and beyond, and those it did not use as grey rings;
- a legend (top left) with the camera, its video frame and the camera-1 frame.

Frames are matched through the sync offsets of the estimate (``frame_offsets``): the video
frame of camera ``c`` is the camera-1 frame minus its offset, video frames being counted from
0. Video frames outside the estimate's range are copied unchanged, so that an overlay has the
frame count, size and frame rate of its video. Each overlay is written to a temporary file
beside its destination and then renamed (an error or an interrupt leaves no partial video).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import xarray as xr

from wildmotion.errors import OutputError
from wildmotion.io.files import atomic_write, check_output_folder
from wildmotion.model.cameras import Camera
from wildmotion.model.estimate import (
    frame_rate,
    likelihood_threshold,
    rig_from_estimate,
    segments,
)

log = logging.getLogger(__name__)

#: Video codecs (OpenCV fourcc) that :func:`write_overlays` can write, and their file suffix.
CODECS = {"mp4v": ".mp4", "MJPG": ".avi"}

#: Colours (BGR).
SKELETON_COLOUR = (255, 255, 0)
MARKER_COLOUR = (255, 255, 255)
UNUSED_COLOUR = (160, 160, 160)


@dataclass(frozen=True)
class OverlayProgress:
    """Where :func:`write_overlays` is: after each video frame written.

    Attributes
    ----------
    camera : str
        The camera whose video is being written.
    done : int
        Video frames written so far, all cameras together.
    total : int or None
        Video frames of all the videos (None where a video does not say how many it has).
    """

    camera: str
    done: int
    total: int | None


def overlay_path(out: Path, camera: str, codec: str = "mp4v") -> Path:
    """The overlay video of ``camera`` in folder ``out``: ``<camera>_overlay.mp4`` (or .avi).

    Parameters
    ----------
    out : pathlib.Path
        Output folder.
    camera : str
        Camera name.
    codec : str
        A codec of :data:`CODECS`.

    Returns
    -------
    pathlib.Path
        The path.
    """
    return Path(out) / f"{camera}_overlay{CODECS[codec]}"


def residual_colour(residual_px: float, scale_px: float) -> tuple[int, int, int]:
    """BGR colour of a detection's residual: green at 0, yellow at half ``scale_px``, red beyond.

    Parameters
    ----------
    residual_px : float
        Distance (px) between the detection and the reprojected marker.
    scale_px : float
        Residual drawn fully red.

    Returns
    -------
    tuple of int
        Blue, green, red.
    """
    t = float(np.clip(residual_px / scale_px, 0.0, 1.0)) if np.isfinite(residual_px) else 1.0
    red = int(round(255 * min(1.0, 2.0 * t)))
    green = int(round(255 * min(1.0, 2.0 * (1.0 - t))))
    return (0, green, red)


def _point(uv: np.ndarray, size: tuple[int, int]) -> tuple[int, int]:
    """Integer pixel of ``uv``, kept within a band around the image (cv2 needs int32)."""
    w, h = size
    return (int(np.clip(uv[0], -4 * w, 5 * w)), int(np.clip(uv[1], -4 * h, 5 * h)))


@dataclass(frozen=True)
class _CameraLayers:
    """What is drawn on one camera's frames, per estimate frame."""

    projected: np.ndarray  # (frame, keypoint, 2), NaN behind the camera
    detection: np.ndarray | None  # (frame, keypoint, 2), NaN where missing
    residual: np.ndarray | None  # (frame, keypoint) px
    used: np.ndarray | None  # (frame, keypoint) bool


def _layers(ds: xr.Dataset, camera: Camera) -> _CameraLayers:
    """The projections and detections of one camera, ``(frame, keypoint, ...)``."""
    position = ds["position"].transpose("frame", "keypoint", "space").to_numpy()
    projected = camera.project_in_front(position)
    views = [str(v) for v in ds["view"].to_numpy()] if "view" in ds.coords else []
    if "detection" not in ds or camera.name not in views:
        return _CameraLayers(projected, None, None, None)
    detection = ds["detection"].sel(view=camera.name).transpose("frame", "keypoint", "uv")
    detection = detection.to_numpy()
    residual = np.linalg.norm(projected - detection, axis=-1)
    used = np.isfinite(detection).all(axis=-1)
    if "likelihood" in ds:
        likelihood = ds["likelihood"].sel(view=camera.name).transpose("frame", "keypoint")
        used &= likelihood.to_numpy() > likelihood_threshold(ds)
    return _CameraLayers(projected, detection, residual, used)


def _scale(size: tuple[int, int]) -> float:
    """Drawing scale of an image: 1 for 1280 x 720, smaller and larger with the image."""
    return max(0.4, min(size) / 720.0)


def _draw_frame(
    image: np.ndarray,
    i: int,
    layers: _CameraLayers,
    links: list[tuple[int, int]],
    residual_px: float,
) -> None:
    """Draw estimate frame ``i`` (skeleton, markers, detections) on ``image`` in place."""
    size = (image.shape[1], image.shape[0])
    s = _scale(size)
    thick = max(1, int(round(2 * s)))
    uv = layers.projected[i]
    for a, b in links:
        if np.isfinite(uv[a]).all() and np.isfinite(uv[b]).all():
            cv2.line(
                image, _point(uv[a], size), _point(uv[b], size), SKELETON_COLOUR, thick, cv2.LINE_AA
            )
    for k in range(len(uv)):
        if np.isfinite(uv[k]).all():
            cv2.circle(image, _point(uv[k], size), thick + 1, MARKER_COLOUR, -1, cv2.LINE_AA)
    if layers.detection is None or layers.residual is None or layers.used is None:
        return
    radius = max(3, int(round(5 * s)))
    for k, xy in enumerate(layers.detection[i]):
        if not np.isfinite(xy).all():
            continue
        if layers.used[i, k]:
            colour = residual_colour(float(layers.residual[i, k]), residual_px)
            cv2.circle(image, _point(xy, size), radius, colour, -1, cv2.LINE_AA)
        else:
            cv2.circle(image, _point(xy, size), radius, UNUSED_COLOUR, thick, cv2.LINE_AA)


def _draw_legend(image: np.ndarray, lines: list[str], residual_px: float, threshold: float) -> None:
    """The legend box, top left: the frame, then what the symbols mean."""
    s = _scale((image.shape[1], image.shape[0]))
    font, fs, th = cv2.FONT_HERSHEY_SIMPLEX, 0.5 * s, max(1, int(round(s)))
    step = int(round(22 * s))
    x0, y0 = int(10 * s), int(10 * s)
    rows = len(lines) + 3
    box_w = int(round(370 * s))
    overlay = image.copy()
    cv2.rectangle(overlay, (x0, y0), (x0 + box_w, y0 + step * rows + step // 2), (0, 0, 0), -1)
    cv2.addWeighted(overlay, 0.55, image, 0.45, 0, dst=image)
    y = y0 + step
    for text in lines:
        cv2.putText(image, text, (x0 + 8, y), font, fs, (255, 255, 255), th, cv2.LINE_AA)
        y += step
    sym = x0 + int(26 * s)  # the symbols' centre
    text_x = x0 + int(52 * s)
    r = max(3, int(round(5 * s)))
    cv2.line(image, (sym - r * 2, y - r), (sym + r * 2, y - r), SKELETON_COLOUR, max(1, th + 1))
    cv2.circle(image, (sym, y - r), th + 1, MARKER_COLOUR, -1)
    cv2.putText(image, "estimate, reprojected", (text_x, y), font, fs, (255, 255, 255), th)
    y += step
    for j, value in enumerate((0.0, residual_px / 2, residual_px)):
        cv2.circle(
            image, (sym - r * 3 + j * r * 3, y - r), r, residual_colour(value, residual_px), -1
        )
    cv2.putText(
        image,
        f"detection, residual 0 / {residual_px / 2:g} / >={residual_px:g} px",
        (text_x, y),
        font,
        fs,
        (255, 255, 255),
        th,
    )
    y += step
    cv2.circle(image, (sym, y - r), r, UNUSED_COLOUR, th)
    cv2.putText(
        image,
        f"detection not used (likelihood <= {threshold:g})",
        (text_x, y),
        font,
        fs,
        (255, 255, 255),
        th,
    )


def _video_frames(capture: Any) -> int | None:
    """The frame count a video reports (None where it reports none)."""
    n = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    return n if n > 0 else None


def _open(path: Path) -> Any:
    """An opened ``cv2.VideoCapture`` of ``path``."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"video file not found: {path}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ValueError(f"{path}: OpenCV cannot read this video")
    return capture


def _trial_checks(trial: Any, ds: xr.Dataset) -> None:
    """The estimate must be of ``trial`` and have its sync offsets."""
    if isinstance(trial, str | Path):
        from wildmotion.io.trial import read_trial

        trial = read_trial(trial)
    name = str(ds.attrs.get("trial", ""))
    if name and name != trial.name:
        raise ValueError(
            f"the estimate is of trial {name!r}, not of {trial.name!r} ({trial.path}): pass "
            "the trial that was fitted"
        )
    offsets = {str(k): int(v) for k, v in (ds.attrs.get("frame_offsets") or {}).items()}
    theirs = {str(k): int(v) for k, v in trial.frame_offsets.items()}
    differ = {c: (offsets.get(c, 0), v) for c, v in theirs.items() if offsets.get(c, 0) != v}
    if differ:
        text = ", ".join(
            f"{c}: {a} in the estimate, {b} in the trial" for c, (a, b) in differ.items()
        )
        raise ValueError(
            f"the trial's cam_sync offsets are not those of the estimate ({text}): fit the "
            "trial again"
        )


def write_overlays(
    trial: Any,
    estimate: xr.Dataset,
    videos: Mapping[str, str | Path],
    out: str | Path,
    progress: Callable[[OverlayProgress], None] | None = None,
    overwrite: bool = False,
    codec: str = "mp4v",
    residual_px: float = 20.0,
) -> list[Path]:
    """Draw the estimate over each camera's video and write the results as videos.

    Parameters
    ----------
    trial : str, pathlib.Path, wildmotion.model.trial.Trial or None
        The fitted trial (folder or loaded): the estimate must be of it (its name) and have
        its sync offsets. None skips the check.
    estimate : xarray.Dataset
        The estimate (with ``cameras``; ``detection``, ``reprojection_residual`` and
        ``likelihood`` for the detections; ``segments`` for the stick figure).
    videos : mapping of str to path
        Video file of each camera to draw on, by camera name (any subset of the cameras).
    out : str or pathlib.Path
        Output folder: ``<camera>_overlay.mp4`` per camera (:func:`overlay_path`).
    progress : callable, optional
        Called with an :class:`OverlayProgress` after each video frame.
    overwrite : bool
        Replace overlays already in ``out``.
    codec : {"mp4v", "MJPG"}
        Video codec (``.mp4`` or ``.avi``).
    residual_px : float
        Residual (px) drawn fully red.

    Returns
    -------
    list of pathlib.Path
        The videos written, in the order of ``videos``.

    Raises
    ------
    ValueError
        If a camera is not one of the estimate's, the estimate is not of ``trial`` or has
        other sync offsets, a video cannot be read, or an argument is invalid.
    FileNotFoundError
        If a video file does not exist.
    OutputError
        If ``out`` cannot be written, or holds an overlay and not ``overwrite``.
    """
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {', '.join(CODECS)}; got {codec!r}")
    if not (np.isfinite(residual_px) and residual_px > 0):
        raise ValueError(f"residual_px must be a positive number; got {residual_px}")
    if not videos:
        raise ValueError("no video given: pass at least one CAMERA=FILE")
    rig = rig_from_estimate(estimate)
    cameras = {c.name: c for c in rig.cameras}
    unknown = [c for c in videos if c not in cameras]
    if unknown:
        raise ValueError(
            f"camera(s) {', '.join(unknown)} not in the estimate; its cameras: {', '.join(cameras)}"
        )
    if trial is not None:
        _trial_checks(trial, estimate)
    out = Path(out)
    check_output_folder(out)
    targets = {c: overlay_path(out, c, codec) for c in videos}
    existing = [p for p in targets.values() if p.exists()]
    if existing and not overwrite:
        raise OutputError(
            f"{out}: already holds {', '.join(p.name for p in existing)}; pass --overwrite "
            "(overwrite=True) to replace"
        )
    captures = {c: _open(Path(p)) for c, p in videos.items()}
    try:
        counts = [_video_frames(cap) for cap in captures.values()]
        total = None if any(n is None for n in counts) else int(sum(n or 0 for n in counts))
        state = {"done": 0}
        for name, capture in captures.items():
            _write_one(
                estimate,
                cameras[name],
                capture,
                Path(videos[name]),
                targets[name],
                codec,
                residual_px,
                partial(_tick, progress, name, state, total),
            )
    finally:
        for capture in captures.values():
            capture.release()
    return list(targets.values())


def _tick(
    progress: Callable[[OverlayProgress], None] | None,
    camera: str,
    state: dict[str, int],
    total: int | None,
) -> None:
    """Count one video frame written and report it."""
    state["done"] += 1
    if progress is not None:
        progress(OverlayProgress(camera, state["done"], total))


def _write_one(
    ds: xr.Dataset,
    camera: Camera,
    capture: Any,
    video: Path,
    target: Path,
    codec: str,
    residual_px: float,
    tick: Callable[[], None],
) -> None:
    """Write the overlay of one camera's video to ``target`` (atomically)."""
    frames = np.asarray(ds["frame"].to_numpy(), dtype=np.int64)
    index = {int(f): i for i, f in enumerate(frames)}
    offset = int((ds.attrs.get("frame_offsets") or {}).get(camera.name, 0))
    layers = _layers(ds, camera)
    keypoints = [str(k) for k in ds["keypoint"].to_numpy()]
    at = {k: i for i, k in enumerate(keypoints)}
    links = [(at[a], at[b]) for a, b in segments(ds) if a in at and b in at]
    threshold = likelihood_threshold(ds)
    fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
    if not fps > 0:
        fps = frame_rate(ds) or 30.0
    ok, image = capture.read()
    if not ok:
        raise ValueError(f"{video}: no frame could be read")
    size = (image.shape[1], image.shape[0])
    if tuple(size) != tuple(camera.image_size):
        log.warning(
            "%s: frames are %dx%d px, the calibration of %s says %dx%d; drawing at the "
            "calibrated pixel coordinates",
            video,
            size[0],
            size[1],
            camera.name,
            camera.image_size[0],
            camera.image_size[1],
        )
    drawn = 0

    def write(tmp: Path) -> None:
        nonlocal ok, image, drawn
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codec), fps, size)
        if not writer.isOpened():
            raise OutputError(f"{target}: OpenCV cannot write {codec} video here")
        try:
            n = 0
            while ok:
                i = index.get(n + offset)  # camera-1 frame = video frame + offset
                if i is not None:
                    _draw_frame(image, i, layers, links, residual_px)
                    legend = [f"{camera.name} video frame {n}, camera-1 frame {n + offset}"]
                    _draw_legend(image, legend, residual_px, threshold)
                    drawn += 1
                if image.shape[1] != size[0] or image.shape[0] != size[1]:
                    image = cv2.resize(image, size)
                writer.write(image)
                tick()
                n += 1
                ok, image = capture.read()
        finally:
            writer.release()

    atomic_write(target, write)
    if drawn == 0:
        log.warning(
            "%s: none of its frames is in the estimate (camera-1 frames %d-%d, offset %d): "
            "copied unchanged",
            video,
            frames[0],
            frames[-1],
            offset,
        )

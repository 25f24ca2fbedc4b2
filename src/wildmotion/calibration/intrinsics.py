"""Intrinsic calibration of one camera from board or hand-labelled views.

Detection works on an image folder or on frames sampled from a video; every frame where
no board was found is reported by name (with the reason), never silently dropped. The
camera is calibrated with OpenCV (``cv2.calibrateCamera`` for the pinhole model,
``cv2.fisheye.calibrate`` for the fisheye model); views whose RMS reprojection error is far
above the median are rejected and the camera is recalibrated. A calibration whose views do
not constrain the focal length or the principal point (all boards parallel to the image
plane, for instance) is refused with :class:`CalibrationError`.

Which lens parameters are fitted is chosen with ``distortion_terms``, ``fix_k3`` and
``fix_principal_point`` (OpenCV's ``CALIB_FIX_*`` flags). By default the pinhole model fits
``k1, k2, p1, p2`` and keeps ``k3 = 0``: the sixth-power term is what a few views near the
image centre cannot pin down, and it then moves the image corners by far more than the board
ever showed (a check on 7 views per camera: k3 = +3.57 moved a corner by 151 px, against
11 px with k3 fixed). After the fit, :func:`distortion_extent` measures how far the board
reached towards the image corners and how far the lens model moves points beyond; a model
evaluated well beyond the views and moving points a lot there is reported as a warning
(:attr:`IntrinsicsReport.warnings`, also logged).

The images and videos are read here, by OpenCV, where the board is detected in them; the
hand labels of a target are read by :func:`wildmotion.io.targets.read_target_labels`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from wildmotion.calibration.boards import MIN_CHARUCO_CORNERS, Board, CharucoBoard, Checkerboard
from wildmotion.calibration.geometry import cv_message, project_camera_frame
from wildmotion.errors import CalibrationError
from wildmotion.model.cameras import Camera, CameraModel
from wildmotion.model.geometry import rodrigues
from wildmotion.model.targets import Detection, Detections, describe_image_sizes

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv", ".webm"}

#: Fewest usable views for an intrinsic calibration.
MIN_VIEWS = 4
#: Largest accepted standard deviation of a focal length, relative to it.
MAX_FOCAL_STD = 0.02
#: Largest accepted standard deviation of the principal point, as a fraction of image size.
MAX_CENTRE_STD = 0.05
#: Detection noise (px) assumed at least, when judging how well the views constrain a camera.
MIN_NOISE_PX = 0.1

#: Distortion coefficients of each lens model, in OpenCV's order.
DISTORTION_NAMES: dict[str, tuple[str, ...]] = {
    "pinhole": ("k1", "k2", "p1", "p2", "k3"),
    "fisheye": ("k1", "k2", "k3", "k4"),
}
#: Accepted numbers of fitted distortion terms: pinhole 0 (none), 1 (k1), 2 (k1 k2),
#: 4 (k1 k2 p1 p2), 5 (and k3), the tangential p1 and p2 as a pair; fisheye the first 0-4.
DISTORTION_TERMS: dict[str, tuple[int, ...]] = {
    "pinhole": (0, 1, 2, 4, 5),
    "fisheye": (0, 1, 2, 3, 4),
}
#: Distortion terms fitted by default: pinhole k1 k2 p1 p2 (k3 kept at 0), fisheye k1..k4.
DEFAULT_DISTORTION_TERMS: dict[str, int] = {"pinhole": 4, "fisheye": 4}
#: Fewest terms that fit k3 (fisheye: k3 and k4 are fixed together by ``fix_k3``).
_K3_TERMS = {"pinhole": 5, "fisheye": 3}
#: Terms left by ``fix_k3``.
_FIXED_K3_TERMS = {"pinhole": 4, "fisheye": 2}

#: The model is evaluated beyond the views when the image corners lie more than this factor
#: farther off-axis than the outermost board point.
EXTRAPOLATION_MARGIN = 1.05
#: Beyond the views, the image corners may be uncertain by this much (px, one standard
#: deviation from the calibration's covariance) before a warning.
MAX_CORNER_STD_PX = 10.0
#: Beyond the views, the model may move the image corners this much (px) more or less than
#: its leading (cubic) term alone would before a warning.
MAX_EXTRA_SHIFT_PX = 50.0

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistortionExtent:
    """How far the board views reached towards the image corners, and what the lens model does.

    Angles are off the optical axis. The *ideal* point of a pixel is the ray that the camera
    without distortion (pinhole: ``K`` alone; fisheye: the equidistant ``r = f theta``)
    images there; the *shift* of a ray is the distance (px) between where the fitted model
    and the distortion-free camera image it. Shifts are the largest along the directions of
    the four image corners.

    Attributes
    ----------
    observed_deg : float
        Largest angle of a board point used in the calibration (degrees).
    corner_deg : float
        Angle of the ideal point of the farthest image corner (degrees).
    observed_shift_px : float
        Shift at ``observed_deg`` (or at the corner, where nearer).
    corner_shift_px : float
        Shift of the ideal points of the image corners.
    cubic_shift_px : float
        The corner shift that the leading term alone would give: ``observed_shift_px``
        grown as the cube of the radius (pinhole: ``tan(angle)``; fisheye: the angle).
    corner_std_px : float
        Standard deviation (px) of where the model images the corners' rays, from the
        calibration's covariance (NaN where not computed).
    folds : bool
        The distorted radius stops growing on the way out to some image corner: the model
        folds the image over itself.
    """

    observed_deg: float
    corner_deg: float
    observed_shift_px: float
    corner_shift_px: float
    cubic_shift_px: float
    corner_std_px: float
    folds: bool

    @property
    def coverage(self) -> float:
        """``observed_deg / corner_deg``: how far the views reached towards the corners."""
        return self.observed_deg / self.corner_deg if self.corner_deg > 0 else float("inf")

    @property
    def beyond_views(self) -> bool:
        """True if the image corners lie beyond the views (by :data:`EXTRAPOLATION_MARGIN`)."""
        return self.corner_deg > EXTRAPOLATION_MARGIN * self.observed_deg

    @property
    def extrapolates(self) -> bool:
        """True if the model, evaluated beyond the views, is not determined there or runs off.

        That is: :attr:`beyond_views`, and the model folds, or the corners are uncertain by
        more than :data:`MAX_CORNER_STD_PX`, or they shift by :data:`MAX_EXTRA_SHIFT_PX` more
        (or less) than the leading term alone would shift them.
        """
        if not self.beyond_views:
            return False
        runaway = abs(self.corner_shift_px - self.cubic_shift_px) > MAX_EXTRA_SHIFT_PX
        uncertain = bool(self.corner_std_px > MAX_CORNER_STD_PX)  # NaN: not uncertain
        return bool(self.folds or runaway or uncertain)

    def line(self) -> str:
        """One line: the coverage, the shifts and the corners' uncertainty."""
        folds = "; the model folds the image before the corners" if self.folds else ""
        std = (
            f", uncertain by {self.corner_std_px:.1f} px"
            if np.isfinite(self.corner_std_px)
            else ", not determined"
            if np.isinf(self.corner_std_px)
            else ""
        )
        return (
            f"board views reach {self.observed_deg:.1f} deg off-axis, {100 * self.coverage:.0f}% "
            f"of the way to the image corners ({self.corner_deg:.1f} deg); the distortion moves "
            f"points by {self.observed_shift_px:.1f} px there and by {self.corner_shift_px:.1f} "
            f"px at the corners (its leading term alone: {self.cubic_shift_px:.1f} px){std}"
            f"{folds}"
        )


@dataclass
class IntrinsicsReport:
    """What an intrinsic calibration used, rejected and achieved.

    Attributes
    ----------
    model : str
        Lens model.
    image_size : tuple of int
        ``(width, height)``.
    rms : float
        RMS reprojection error (px) over the views kept.
    per_view : dict of str to float
        RMS reprojection error (px) of each view kept.
    rejected : dict of str to float
        Views rejected as outliers, with their RMS (px) at rejection.
    failed : dict of str to str
        Frames without a detection, with the reason.
    std : dict of str to float
        Standard deviations of ``fx, fy, cx, cy`` (px), from the Jacobian at the solution.
    n_points : int
        Points used.
    fitted : list of str
        The parameters fitted: ``fx, fy``, ``cx, cy`` unless the principal point was fixed,
        and the distortion coefficients fitted (the others are 0).
    extent : DistortionExtent or None
        How far the views reached towards the image corners, and the model's shifts there.
    warnings : list of str
        Warnings about the result (each also logged), e.g. a distortion model extrapolated
        far beyond the board views.
    """

    model: str
    image_size: tuple[int, int]
    rms: float
    per_view: dict[str, float]
    rejected: dict[str, float]
    failed: dict[str, str]
    std: dict[str, float]
    n_points: int
    fitted: list[str] = field(default_factory=list)
    extent: DistortionExtent | None = None
    warnings: list[str] = field(default_factory=list)

    def lines(self, include_failed: bool = True) -> list[str]:
        """A short human-readable summary (with the failed frames unless told not to).

        The warnings are not repeated here: they are logged, and kept in :attr:`warnings`.
        """
        out = [
            f"model {self.model}, image {self.image_size[0]}x{self.image_size[1]}",
            f"{len(self.per_view)} views used ({self.n_points} points), RMS {self.rms:.3f} px",
            "std: " + ", ".join(f"{k} {v:.2f} px" for k, v in self.std.items()),
        ]
        if self.fitted:
            fixed = [
                f"{n} = 0" for n in DISTORTION_NAMES.get(self.model, ()) if n not in self.fitted
            ]
            if "cx" not in self.fitted:
                fixed.insert(0, "cx, cy at the image centre")
            held = f"; fixed: {', '.join(fixed)}" if fixed else ""
            out.append("fitted: " + ", ".join(self.fitted) + held)
        if self.extent is not None:
            out.append(self.extent.line())
        if self.rejected:
            out.append(
                f"{len(self.rejected)} views rejected as outliers: "
                + ", ".join(f"{k} ({v:.2f} px)" for k, v in self.rejected.items())
            )
        if self.failed and include_failed:
            out.append(
                f"{len(self.failed)} frames without detection: "
                + ", ".join(f"{k} ({v})" for k, v in self.failed.items())
            )
        return out


# --------------------------------------------------------------------------- frames


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of images")
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def iter_frames(
    source: Path, *, every: int | None = None, max_frames: int = 60
) -> Iterator[tuple[str, np.ndarray | None]]:
    """Frames of an image folder, or frames sampled from a video file.

    Parameters
    ----------
    source : pathlib.Path
        Folder of images (read in name order) or a video file.
    every : int, optional
        Video only: take every ``every``-th frame. Default: ``max_frames`` frames evenly
        spread over the video.
    max_frames : int
        Video only: the most frames taken.

    Yields
    ------
    tuple of (str, numpy.ndarray or None)
        Frame name and greyscale image (``None`` if it could not be read).

    Raises
    ------
    CalibrationError
        If the source does not exist, holds no images, or the video cannot be opened.
    """
    source = Path(source)
    if source.is_dir():
        files = list_images(source)
        if not files:
            raise CalibrationError(
                f"{source}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in the folder"
            )
        for path in files:
            yield path.name, cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        return
    if not source.exists():
        raise CalibrationError(f"{source}: no such image folder or video file")
    if source.suffix.lower() in IMAGE_SUFFIXES:
        yield source.name, cv2.imread(str(source), cv2.IMREAD_GRAYSCALE)
        return
    yield from _video_frames(source, every, max_frames)


def _video_frames(
    path: Path, every: int | None, max_frames: int
) -> Iterator[tuple[str, np.ndarray | None]]:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise CalibrationError(f"{path}: cannot open the video (unknown format or codec?)")
    try:
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0:
            raise CalibrationError(f"{path}: the video has no frames")
        if every is not None:
            if every < 1:
                raise CalibrationError(f"frame step must be >= 1, got {every}")
            wanted = list(range(0, count, every))[:max_frames]
        else:
            n = min(max_frames, count)
            wanted = sorted({int(round(i)) for i in np.linspace(0, count - 1, n)})
        wanted_set = set(wanted)
        width = len(str(count))
        index = 0
        # Sequential reading: seeking is unreliable with many codecs.
        while index <= wanted[-1]:
            ok, frame = cap.read()
            if not ok:
                for missing in (w for w in wanted if w >= index):
                    yield f"{path.name}#{missing:0{width}d}", None
                break
            if index in wanted_set:
                grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
                yield f"{path.name}#{index:0{width}d}", grey
            index += 1
    finally:
        cap.release()


# --------------------------------------------------------------------------- detection


def detect_board(image: np.ndarray, board: Board) -> Detection | str:
    """Find a board in one greyscale image.

    Parameters
    ----------
    image : numpy.ndarray
        ``(height, width)`` uint8 image (colour images are converted).
    board : Checkerboard or CharucoBoard
        The board to find.

    Returns
    -------
    Detection or str
        The detection (named ``""``), or the reason why there is none.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if isinstance(board, Checkerboard):
        return _detect_checkerboard(grey, board)
    if isinstance(board, CharucoBoard):
        return _detect_charuco(grey, board)
    raise CalibrationError(f"cannot detect {type(board).__name__} automatically; label it")


def _detect_checkerboard(grey: np.ndarray, board: Checkerboard) -> Detection | str:
    size = (board.cols, board.rows)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    found, corners = cv2.findChessboardCorners(grey, size, flags=flags)
    if found:
        pts = corners.reshape(-1, 2).astype(np.float32)
        spacing = _min_spacing(pts.reshape(board.rows, board.cols, 2))
        half = int(np.clip(np.floor(spacing * 0.4), 2, 11))
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
        pts = cv2.cornerSubPix(grey, pts.reshape(-1, 1, 2), (half, half), (-1, -1), criteria)
    else:
        sb_flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
        found, pts = cv2.findChessboardCornersSB(grey, size, flags=sb_flags)
        if not found:
            return f"checkerboard {board.cols}x{board.rows} not found"
    points = _canonical_corner_order(grey, pts.reshape(-1, 2).astype(float), board)
    ids = np.arange(board.n_points)
    return Detection("", points, ids, board.object_points())


def _min_spacing(grid: np.ndarray) -> float:
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=-1)
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=-1)
    return float(min(dx.min(), dy.min()))


def _canonical_corner_order(grey: np.ndarray, pts: np.ndarray, board: Checkerboard) -> np.ndarray:
    """Order detected corners as :meth:`Checkerboard.object_points`, whatever OpenCV chose.

    A board seen from its printed side keeps its handedness, so a mirrored order is
    undone first; then, where the board's colouring allows, a 180-degree turn is told
    apart by the colour of the squares (the square inside the first corner's quad is
    black).
    """
    grid = pts.reshape(board.rows, board.cols, 2)
    ex = np.mean(np.diff(grid, axis=1), axis=(0, 1))
    ey = np.mean(np.diff(grid, axis=0), axis=(0, 1))
    if ex[0] * ey[1] - ex[1] * ey[0] < 0:
        grid = grid[:, ::-1]
    if board.orientation_is_unique:
        centres = 0.25 * (grid[:-1, :-1] + grid[:-1, 1:] + grid[1:, :-1] + grid[1:, 1:])
        jj, ii = np.mgrid[0 : board.rows - 1, 0 : board.cols - 1]
        values = _sample(grey, centres.reshape(-1, 2)).reshape(centres.shape[:2])
        dark = (ii + jj) % 2 == 0
        if values[dark].mean() > values[~dark].mean():
            grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2)


def _sample(grey: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mean grey level in a 3x3 patch around each point."""
    img = grey.astype(np.float32)
    return np.array(
        [float(cv2.getRectSubPix(img, (3, 3), (float(u), float(v))).mean()) for u, v in uv]
    )


def _detect_charuco(grey: np.ndarray, board: CharucoBoard) -> Detection | str:
    params = cv2.aruco.DetectorParameters()
    # Marker corners refined on their contours: ChArUco corners interpolated from them are
    # then more precise (about 0.065 px RMS against 0.085 px on rendered boards).
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
    detector = cv2.aruco.CharucoDetector(board.cv_board, cv2.aruco.CharucoParameters(), params)
    corners, ids, _, marker_ids = detector.detectBoard(grey)
    if ids is None or len(ids) == 0:
        n_markers = 0 if marker_ids is None else len(marker_ids)
        return f"ChArUco board not found ({n_markers} markers)"
    ids = np.asarray(ids).ravel().astype(int)
    if len(ids) < MIN_CHARUCO_CORNERS:
        return f"only {len(ids)} ChArUco corners (need {MIN_CHARUCO_CORNERS})"
    if board.cv_board.checkCharucoCornersCollinear(ids.reshape(-1, 1).astype(np.int32)):
        return "ChArUco corners are collinear"
    obj = board.object_points()[ids]
    return Detection("", np.asarray(corners, float).reshape(-1, 2), ids, obj)


def detect_frames(
    frames: Iterable[tuple[str, np.ndarray | None]], board: Board, source: str = ""
) -> Detections:
    """Find the board in every frame; frames without it are listed with the reason.

    Parameters
    ----------
    frames : iterable of (str, numpy.ndarray or None)
        Frame names and images, e.g. from :func:`iter_frames`.
    board : Checkerboard or CharucoBoard
        The board.
    source : str
        Where the frames come from, for messages.

    Returns
    -------
    Detections
        Detections and failed frames.

    Raises
    ------
    CalibrationError
        If the frames do not all have the same size, or there are none.
    """
    where = f"{source}: " if source else ""
    sizes: dict[tuple[int, int], list[str]] = {}
    views: list[Detection] = []
    failed: dict[str, str] = {}
    for name, image in frames:
        if image is None:
            failed[name] = "unreadable image"
            continue
        size = (int(image.shape[1]), int(image.shape[0]))
        sizes.setdefault(size, []).append(name)
        found = detect_board(image, board)
        if isinstance(found, str):
            failed[name] = found
        else:
            found.frame = name
            views.append(found)
    if not sizes:
        if failed:
            raise CalibrationError(f"{where}no frame could be read: {sorted(failed)}")
        raise CalibrationError(f"{where}no frames")
    if len(sizes) > 1:
        raise CalibrationError(f"{where}inconsistent image sizes: {describe_image_sizes(sizes)}")
    return Detections(next(iter(sizes)), views, failed, str(board))


def detect_source(
    source: Path, board: Board, *, every: int | None = None, max_frames: int = 60
) -> Detections:
    """Find the board in an image folder or in frames sampled from a video."""
    return detect_frames(
        iter_frames(source, every=every, max_frames=max_frames), board, str(source)
    )


# --------------------------------------------------------------------------- calibration


def calibrate_intrinsics(
    detections: Detections,
    model: CameraModel = "pinhole",
    name: str = "cam1",
    *,
    reject_factor: float = 3.0,
    reject_floor_px: float = 1.0,
    min_views: int = MIN_VIEWS,
    max_rounds: int = 3,
    distortion_terms: int | None = None,
    fix_k3: bool | None = None,
    fix_principal_point: bool = False,
) -> tuple[Camera, IntrinsicsReport]:
    """Calibrate one camera's intrinsics from board views.

    Parameters
    ----------
    detections : Detections
        Board detections of the camera.
    model : {"pinhole", "fisheye"}
        Lens model: ``cv2.calibrateCamera`` with ``[k1, k2, p1, p2, k3]``, or
        ``cv2.fisheye.calibrate`` with ``[k1, k2, k3, k4]`` (recomputed extrinsics, no skew).
    name : str
        Camera name.
    reject_factor : float
        Views whose RMS error exceeds ``reject_factor`` times the median (and
        ``reject_floor_px``) are dropped, then the camera is recalibrated.
    reject_floor_px : float
        Views at or below this RMS (px) are never rejected.
    min_views : int
        Fewest views accepted.
    max_rounds : int
        Most calibrate-and-reject rounds.
    distortion_terms : int, optional
        Distortion coefficients fitted, in OpenCV's order (the others are 0): pinhole 0
        (none), 1 (k1), 2 (k1 k2), 4 (k1 k2 p1 p2) or 5 (and k3); fisheye 0 to 4 (k1..k4).
        Default: pinhole 4, fisheye 4, or as ``fix_k3`` says.
    fix_k3 : bool, optional
        True: keep k3 at 0 (fisheye: k3 and k4, the terms in theta**7 and theta**9); the
        pinhole model then fits 4 terms, the fisheye 2. False: fit k3 (pinhole 5 terms,
        fisheye 4). Default: as ``distortion_terms`` says (pinhole: k3 = 0).
    fix_principal_point : bool
        Keep the principal point at the image centre, ``((w - 1) / 2, (h - 1) / 2)``.

    Returns
    -------
    camera : Camera
        Calibrated camera with identity pose.
    report : IntrinsicsReport
        Per-view errors, rejected views, failed frames, uncertainty, the parameters fitted,
        how far the views reach towards the image corners (:func:`distortion_extent`) and
        the warnings.

    Raises
    ------
    CalibrationError
        If there are too few views, OpenCV fails, the views are degenerate (they do not
        fix the focal length or the principal point), or the distortion options are unknown
        or contradict each other.

    Notes
    -----
    Where the lens model is evaluated well beyond the board views and moves points a lot
    there (:attr:`DistortionExtent.extrapolates`), a warning naming the camera is logged and
    kept in :attr:`IntrinsicsReport.warnings`.
    """
    if model not in ("pinhole", "fisheye"):
        raise CalibrationError(f"unknown camera model {model!r}; expected 'pinhole' or 'fisheye'")
    terms = resolve_distortion_terms(model, distortion_terms, fix_k3)
    free = _free_distortion(model, terms)
    views = list(detections.views)
    _check_enough(views, detections, min_views)
    rejected: dict[str, float] = {}
    for round_ in range(max_rounds + 1):
        k, dist, poses = _opencv_calibrate(
            views, detections.image_size, model, free, fix_principal_point
        )
        errors = _view_errors(views, k, dist, poses, model, detections.image_size)
        rms_view = np.array([np.sqrt(np.mean(e**2)) for e in errors])
        limit = max(reject_factor * float(np.median(rms_view)), reject_floor_px)
        bad = set(np.flatnonzero(rms_view > limit).tolist())
        if not bad or len(views) - len(bad) < min_views or round_ == max_rounds:
            break
        for i in sorted(bad):
            rejected[views[i].frame] = float(rms_view[i])
        views = [v for i, v in enumerate(views) if i not in bad]
    camera = Camera(name, model, k, dist, np.eye(3), np.zeros(3), detections.image_size)
    all_err = np.concatenate(errors)
    rms = float(np.sqrt(np.mean(all_err**2)))
    free_int = np.concatenate([[True, True], np.full(2, not fix_principal_point), free])
    sigma = max(rms, MIN_NOISE_PX)
    cov = _intrinsic_covariance(views, camera, poses, free_int)
    std = _intrinsic_std(cov, free_int, sigma)
    _check_constrained(std, camera, len(views))
    names = DISTORTION_NAMES[model]
    fitted = ["fx", "fy"] + ([] if fix_principal_point else ["cx", "cy"])
    fitted += [n for n, f in zip(names, free, strict=True) if f]
    extent = distortion_extent(
        camera, _camera_frame_points(views, poses), _corner_std(camera, cov, free_int, sigma)
    )
    warnings = []
    if extent.extrapolates:
        warnings.append(_extrapolation_warning(name, extent, model, terms))
    for message in warnings:
        log.warning(message)
    report = IntrinsicsReport(
        model=model,
        image_size=detections.image_size,
        rms=rms,
        per_view={v.frame: float(r) for v, r in zip(views, rms_view, strict=True)},
        rejected=rejected,
        failed=dict(detections.failed),
        std=std,
        n_points=int(sum(len(v.ids) for v in views)),
        fitted=fitted,
        extent=extent,
        warnings=warnings,
    )
    return camera, report


def resolve_distortion_terms(
    model: str, distortion_terms: int | None = None, fix_k3: bool | None = None
) -> int:
    """The number of distortion terms :func:`calibrate_intrinsics` fits for these options.

    Parameters
    ----------
    model : {"pinhole", "fisheye"}
        Lens model.
    distortion_terms : int, optional
        Terms asked for (see :data:`DISTORTION_TERMS`).
    fix_k3 : bool, optional
        Keep k3 at 0 (True) or fit it (False); default: as ``distortion_terms`` says.

    Returns
    -------
    int
        The terms fitted: ``distortion_terms`` if given, else 4 (pinhole) or 2 (fisheye)
        with ``fix_k3``, 5 (pinhole) or 4 (fisheye) with ``fix_k3=False``, else
        :data:`DEFAULT_DISTORTION_TERMS`.

    Raises
    ------
    CalibrationError
        If the number is not one of the model's, or contradicts ``fix_k3``.
    """
    if model not in DISTORTION_TERMS:
        raise CalibrationError(f"unknown camera model {model!r}; expected 'pinhole' or 'fisheye'")
    allowed = DISTORTION_TERMS[model]
    names = DISTORTION_NAMES[model]
    if distortion_terms is None:
        if fix_k3 is None:
            return DEFAULT_DISTORTION_TERMS[model]
        return _FIXED_K3_TERMS[model] if fix_k3 else len(names)
    terms = int(distortion_terms)
    if terms not in allowed:
        extra = " (p1 and p2 are fitted together)" if model == "pinhole" else ""
        raise CalibrationError(
            f"the {model} model fits {', '.join(map(str, allowed))} distortion terms, not "
            f"{distortion_terms}{extra}"
        )
    with_k3 = terms >= _K3_TERMS[model]
    if fix_k3 is True and with_k3:
        raise CalibrationError(
            f"fixing k3 contradicts fitting {terms} {model} distortion terms "
            f"({', '.join(names[:terms])}); give one or the other"
        )
    if fix_k3 is False and not with_k3:
        raise CalibrationError(
            f"fitting k3 contradicts fitting only {terms} {model} distortion terms"
            + (f" ({', '.join(_fitted_names(model, terms))})" if terms else "")
            + "; give one or the other"
        )
    return terms


def _fitted_names(model: str, terms: int) -> list[str]:
    names = DISTORTION_NAMES[model]
    return [n for n, f in zip(names, _free_distortion(model, terms), strict=True) if f]


def _free_distortion(model: str, terms: int) -> np.ndarray:
    """Which distortion coefficients (OpenCV's order) are fitted with ``terms`` terms."""
    names = DISTORTION_NAMES[model]
    if model == "pinhole":
        order = {"k1": 1, "k2": 2, "p1": 4, "p2": 4, "k3": 5}
        return np.array([terms >= order[n] for n in names])
    return np.arange(len(names)) < terms


def _opencv_flags(model: str, free: np.ndarray, fix_principal_point: bool) -> int:
    """OpenCV's calibration flags that fix what is not fitted."""
    if model == "pinhole":
        flags = 0
        for fixed, flag in (
            (not free[0], cv2.CALIB_FIX_K1),
            (not free[1], cv2.CALIB_FIX_K2),
            (not (free[2] and free[3]), cv2.CALIB_ZERO_TANGENT_DIST),
            (not free[4], cv2.CALIB_FIX_K3),
            (fix_principal_point, cv2.CALIB_FIX_PRINCIPAL_POINT),
        ):
            flags |= flag if fixed else 0
        return flags
    fisheye = cv2.fisheye
    flags = fisheye.CALIB_RECOMPUTE_EXTRINSIC | fisheye.CALIB_FIX_SKEW
    fix_k = (fisheye.CALIB_FIX_K1, fisheye.CALIB_FIX_K2, fisheye.CALIB_FIX_K3, fisheye.CALIB_FIX_K4)
    for is_free, flag in zip(free, fix_k, strict=True):
        flags |= 0 if is_free else flag
    if fix_principal_point:
        flags |= fisheye.CALIB_FIX_PRINCIPAL_POINT
    return flags


def _camera_frame_points(
    views: list[Detection], poses: list[tuple[np.ndarray, np.ndarray]]
) -> np.ndarray:
    """Board points of every view in the camera frame, ``(n, 3)``, at the fitted poses."""
    return np.concatenate(
        [v.object_points @ rodrigues(r).T + t for v, (r, t) in zip(views, poses, strict=True)]
    )


def _ideal_normalised(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """Normalised coordinates ``(n, 2)`` that the distortion-free camera images at ``uv``."""
    k = camera.matrix
    xy = (np.asarray(uv, dtype=float) - k[:2, 2]) / np.array([k[0, 0], k[1, 1]])
    if camera.model != "fisheye":
        return xy
    rho = np.linalg.norm(xy, axis=1, keepdims=True)
    theta = np.minimum(rho, np.radians(89.9))  # equidistant: r = f theta
    return xy * np.tan(theta) / np.maximum(rho, 1e-12)


def _ideal_pixels(camera: Camera, xy: np.ndarray) -> np.ndarray:
    """Pixels where the distortion-free camera images normalised coordinates ``(n, 2)``."""
    k = camera.matrix
    xy = np.asarray(xy, dtype=float)
    if camera.model == "fisheye":
        r = np.linalg.norm(xy, axis=1, keepdims=True)
        xy = xy * np.arctan(r) / np.maximum(r, 1e-12)
    return xy * np.array([k[0, 0], k[1, 1]]) + k[:2, 2]


def _shift(camera: Camera, xy: np.ndarray) -> np.ndarray:
    """Distance (px) between where the camera and its distortion-free model image ``xy``."""
    uv = camera.to_pixels(xy[:, 0], xy[:, 1])
    return np.linalg.norm(uv - _ideal_pixels(camera, xy), axis=1)


def _image_corners(image_size: tuple[int, int]) -> np.ndarray:
    """The centres of the four corner pixels, ``(4, 2)``."""
    w, h = image_size
    return np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])


def distortion_extent(
    camera: Camera, points: np.ndarray, corner_std_px: float = float("nan")
) -> DistortionExtent:
    """How far observed points reach towards the image corners, and the lens model's shifts.

    Parameters
    ----------
    camera : Camera
        The calibrated camera (its pose is ignored).
    points : numpy.ndarray
        ``(n, 3)`` points seen by it, in the camera frame (e.g. the board corners at the
        calibrated board poses).
    corner_std_px : float
        Uncertainty (px) of the corners, if known (:func:`calibrate_intrinsics` computes it
        from the calibration's covariance).

    Returns
    -------
    DistortionExtent
        The largest angle of the points and of the image corners, the shifts at both, and
        whether the model folds the image before the corners.
    """
    pc = np.asarray(points, dtype=float).reshape(-1, 3)
    pc = pc[pc[:, 2] > 0]
    off_axis = np.arctan2(np.linalg.norm(pc[:, :2], axis=1), pc[:, 2])
    observed = float(np.max(off_axis, initial=0.0))
    ideal = _ideal_normalised(camera, _image_corners(camera.image_size))
    r_corner = np.linalg.norm(ideal, axis=1)
    direction = ideal / np.maximum(r_corner, 1e-12)[:, None]
    angle = np.arctan(r_corner)
    near = np.minimum(angle, observed)
    corner_shift = _shift(camera, ideal)
    observed_shift = _shift(camera, direction * np.tan(near)[:, None])
    # The polynomial's variable: r = tan(angle) (pinhole) or the angle (fisheye).
    var_c, var_o = (angle, near) if camera.model == "fisheye" else (r_corner, np.tan(near))
    cubic = observed_shift * (var_c / np.maximum(var_o, 1e-12)) ** 3
    # The distorted radius along each corner direction, from the axis out to the corner.
    steps = np.linspace(0.0, 1.0, 257)[1:]
    folds = False
    centre = camera.matrix[:2, 2]
    for d, a in zip(direction, angle, strict=True):
        xy = d * np.tan(steps * a)[:, None]
        radius = np.linalg.norm(camera.to_pixels(xy[:, 0], xy[:, 1]) - centre, axis=1)
        folds = folds or not bool(np.all(np.diff(radius) > 0))
    worst = int(np.argmax(corner_shift))
    return DistortionExtent(
        observed_deg=float(np.degrees(observed)),
        corner_deg=float(np.degrees(angle.max())),
        observed_shift_px=float(observed_shift.max()),
        corner_shift_px=float(corner_shift[worst]),
        cubic_shift_px=float(cubic[worst]),
        corner_std_px=float(corner_std_px),
        folds=folds,
    )


def _extrapolation_warning(name: str, extent: DistortionExtent, model: str, terms: int) -> str:
    """The warning of a distortion model extrapolated beyond the board views, with advice."""
    fitted = ", ".join(_fitted_names(model, terms)) or "no distortion terms"
    advice = []
    if terms >= _K3_TERMS[model]:
        advice.append(
            "keep k3 at 0 (--fix-k3" + (", fisheye: k3 and k4)" if model == "fisheye" else ")")
        )
    if terms > 1:
        fewer = 2 if terms > 2 else 1
        advice.append(f"fit fewer distortion terms (--distortion-terms {fewer})")
    advice.append("add views with the board near the image corners")
    return (
        f"{name}: the {model} distortion model ({fitted}) is extrapolated beyond the board "
        f"views: {extent.line()}. Beyond {extent.observed_deg:.1f} deg off-axis the image "
        f"follows the fitted polynomial only; " + ", or ".join(advice) + "."
    )


def _check_enough(views: list[Detection], detections: Detections, min_views: int) -> None:
    if len(views) >= min_views:
        return
    n_frames = len(views) + len(detections.failed)
    failed = ", ".join(f"{k} ({v})" for k, v in list(detections.failed.items())[:8])
    more = f" and {len(detections.failed) - 8} more" if len(detections.failed) > 8 else ""
    raise CalibrationError(
        f"too few detections: the board was found in {len(views)} of {n_frames} frames; "
        f"at least {min_views} views are needed"
        + (f". Frames without detection: {failed}{more}" if failed else "")
    )


def _opencv_calibrate(
    views: list[Detection],
    size: tuple[int, int],
    model: str,
    free: np.ndarray,
    fix_principal_point: bool,
) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    obj = [v.object_points.astype(np.float64) for v in views]
    img = [v.image_points.astype(np.float64) for v in views]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    flags = _opencv_flags(model, free, fix_principal_point)
    try:
        if model == "pinhole":
            _, k, dist, rvecs, tvecs = cv2.calibrateCamera(
                [o.astype(np.float32) for o in obj],
                [i.astype(np.float32).reshape(-1, 1, 2) for i in img],
                size,
                None,
                None,
                flags=flags,
                criteria=criteria,
            )
        else:
            _, k, dist, rvecs, tvecs = cv2.fisheye.calibrate(
                [o.reshape(1, -1, 3) for o in obj],
                [i.reshape(1, -1, 2) for i in img],
                size,
                np.eye(3),
                np.zeros(4),
                flags=flags,
                criteria=criteria,
            )
    except cv2.error as err:
        raise CalibrationError(
            f"OpenCV could not calibrate the {model} camera from {len(views)} views; the views "
            f"are probably degenerate (tilt the board in different directions): "
            f"{cv_message(err)}"
        ) from err
    k = np.asarray(k, dtype=float)
    dist = np.asarray(dist, dtype=float).ravel()
    poses = [
        (np.asarray(r, float).ravel(), np.asarray(t, float).ravel())
        for r, t in zip(rvecs, tvecs, strict=True)
    ]
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(dist))):
        raise CalibrationError(
            f"the {model} calibration did not converge (non-finite intrinsics); the views are "
            "probably degenerate: tilt the board in different directions"
        )
    return k, dist, poses


def _view_errors(
    views: list[Detection],
    k: np.ndarray,
    dist: np.ndarray,
    poses: list[tuple[np.ndarray, np.ndarray]],
    model: str,
    size: tuple[int, int],
) -> list[np.ndarray]:
    cam = Camera("c", model, k, dist, np.eye(3), np.zeros(3), size)  # type: ignore[arg-type]
    out = []
    for v, (r, t) in zip(views, poses, strict=True):
        pc = v.object_points @ rodrigues(r).T + t
        out.append(np.linalg.norm(project_camera_frame(cam, pc) - v.image_points, axis=1))
    return out


def _view_residuals(
    intrinsics: np.ndarray,
    pose: np.ndarray,
    view: Detection,
    model: str,
    size: tuple[int, int],
) -> np.ndarray:
    fx, fy, cx, cy = intrinsics[:4]
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    cam = Camera("c", model, k, intrinsics[4:], np.eye(3), np.zeros(3), size)  # type: ignore[arg-type]
    pc = view.object_points @ rodrigues(pose[:3]).T + pose[3:]
    return (project_camera_frame(cam, pc) - view.image_points).ravel()


def _intrinsic_vector(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``fx, fy, cx, cy`` and the distortion as one vector, and finite-difference steps."""
    k = camera.matrix
    x_int = np.concatenate([[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], camera.distortion])
    h_int = np.concatenate([np.full(4, 1e-3), np.full(camera.distortion.size, 1e-6)])
    return x_int, h_int


def _intrinsic_covariance(
    views: list[Detection],
    camera: Camera,
    poses: list[tuple[np.ndarray, np.ndarray]],
    free: np.ndarray,
) -> np.ndarray | None:
    """Covariance of the fitted intrinsics for unit pixel noise, the view poses marginalised.

    The Gauss-Newton information matrix of the fitted intrinsics (``free``, over ``fx, fy,
    cx, cy`` and the distortion, :func:`_intrinsic_vector`) is accumulated view by view
    (Schur complement of each view's pose block), from finite-difference Jacobians. Rows and
    columns are the fitted parameters in order; ``None`` if the matrix is singular.
    """
    x_int, h_int = _intrinsic_vector(camera)
    index = np.flatnonzero(free)
    m = index.size
    info = np.zeros((m, m))
    args = (camera.model, camera.image_size)
    for view, (r, t) in zip(views, poses, strict=True):
        pose = np.concatenate([r, t])
        base = _view_residuals(x_int, pose, view, *args)
        j_int = np.empty((base.size, m))
        for col, j in enumerate(index):
            x = x_int.copy()
            x[j] += h_int[j]
            j_int[:, col] = (_view_residuals(x, pose, view, *args) - base) / h_int[j]
        j_pose = np.empty((base.size, 6))
        for j in range(6):
            p = pose.copy()
            p[j] += 1e-6
            j_pose[:, j] = (_view_residuals(x_int, p, view, *args) - base) / 1e-6
        a_blk = j_int.T @ j_int
        b_blk = j_int.T @ j_pose
        c_blk = j_pose.T @ j_pose
        info += a_blk - b_blk @ np.linalg.pinv(c_blk, rcond=1e-12) @ b_blk.T
    scale = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    scaled = info / np.outer(scale, scale)
    eig = np.linalg.eigvalsh(scaled)
    if not np.all(np.isfinite(eig)) or eig[0] <= eig[-1] * 1e-12:
        return None
    return np.linalg.inv(scaled) / np.outer(scale, scale)


def _intrinsic_std(cov: np.ndarray | None, free: np.ndarray, sigma: float) -> dict[str, float]:
    """Standard deviations of fx, fy, cx, cy (px); 0 where fixed, infinite if undetermined."""
    names = ["fx", "fy", "cx", "cy"]
    index = np.flatnonzero(free).tolist()
    if cov is None:
        return {n: float("inf") if free[i] else 0.0 for i, n in enumerate(names)}
    var = dict(zip(index, np.diag(cov), strict=True))
    return {
        n: float(sigma * np.sqrt(max(var[i], 0.0))) if free[i] else 0.0 for i, n in enumerate(names)
    }


def _corner_std(camera: Camera, cov: np.ndarray | None, free: np.ndarray, sigma: float) -> float:
    """Largest standard deviation (px) of where the camera images the rays of the corners.

    The rays are the ideal points of the four image corners (:func:`_ideal_normalised`); the
    uncertainty is the intrinsics' covariance carried through the projection.
    """
    if cov is None:
        return float("inf")
    x_int, h_int = _intrinsic_vector(camera)
    index = np.flatnonzero(free)
    xy = _ideal_normalised(camera, _image_corners(camera.image_size))

    def pixels(x: np.ndarray) -> np.ndarray:
        k = np.array([[x[0], 0.0, x[2]], [0.0, x[1], x[3]], [0.0, 0.0, 1.0]])
        cam = Camera("c", camera.model, k, x[4:], np.eye(3), np.zeros(3), camera.image_size)
        return cam.to_pixels(xy[:, 0], xy[:, 1]).ravel()

    base = pixels(x_int)
    jac = np.empty((base.size, index.size))
    for col, j in enumerate(index):
        x = x_int.copy()
        x[j] += h_int[j]
        jac[:, col] = (pixels(x) - base) / h_int[j]
    var = np.einsum("ij,jk,ik->i", jac, cov, jac).reshape(-1, 2).sum(axis=1)
    return float(sigma * np.sqrt(max(float(var.max()), 0.0)))


def _check_constrained(std: dict[str, float], camera: Camera, n_views: int) -> None:
    k = camera.matrix
    w, h = camera.image_size
    rel_f = max(std["fx"] / k[0, 0], std["fy"] / k[1, 1])
    rel_c = max(std["cx"] / w, std["cy"] / h)
    centre_inside = 0 < k[0, 2] < w and 0 < k[1, 2] < h
    if rel_f > MAX_FOCAL_STD or rel_c > MAX_CENTRE_STD or not centre_inside:
        raise CalibrationError(
            f"degenerate views: the {n_views} board views do not determine the "
            f"{camera.model} intrinsics (focal length uncertain by {100 * rel_f:.3g}%, "
            f"principal point by {100 * rel_c:.3g}% of the image; fx {k[0, 0]:.1f}, "
            f"cx {k[0, 2]:.1f}, cy {k[1, 2]:.1f} px). Show the board at different tilts "
            "(not parallel to the image plane) and in different parts of the image"
        )

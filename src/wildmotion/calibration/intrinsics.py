"""Intrinsic calibration of one camera from board or hand-labelled views.

Detection works on an image folder or on frames sampled from a video; every frame where
no board was found is reported by name (with the reason), never silently dropped. The
camera is calibrated with OpenCV (``cv2.calibrateCamera`` for the pinhole model,
``cv2.fisheye.calibrate`` for the fisheye model); views whose RMS reprojection error is far
above the median are rejected and the camera is recalibrated. A calibration whose views do
not constrain the focal length or the principal point (all boards parallel to the image
plane, for instance) is refused with :class:`CalibrationError`.

The images and videos are read here, by OpenCV, where the board is detected in them; the
hand labels of a target are read by :func:`wildmotion.io.targets.read_target_labels`.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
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
    """

    model: str
    image_size: tuple[int, int]
    rms: float
    per_view: dict[str, float]
    rejected: dict[str, float]
    failed: dict[str, str]
    std: dict[str, float]
    n_points: int

    def lines(self, include_failed: bool = True) -> list[str]:
        """A short human-readable summary (with the failed frames unless told not to)."""
        out = [
            f"model {self.model}, image {self.image_size[0]}x{self.image_size[1]}",
            f"{len(self.per_view)} views used ({self.n_points} points), RMS {self.rms:.3f} px",
            "std: " + ", ".join(f"{k} {v:.2f} px" for k, v in self.std.items()),
        ]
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

    Returns
    -------
    camera : Camera
        Calibrated camera with identity pose.
    report : IntrinsicsReport
        Per-view errors, rejected views, failed frames, uncertainty.

    Raises
    ------
    CalibrationError
        If there are too few views, OpenCV fails, or the views are degenerate (they do not
        fix the focal length or the principal point).
    """
    if model not in ("pinhole", "fisheye"):
        raise CalibrationError(f"unknown camera model {model!r}; expected 'pinhole' or 'fisheye'")
    views = list(detections.views)
    _check_enough(views, detections, min_views)
    rejected: dict[str, float] = {}
    for round_ in range(max_rounds + 1):
        k, dist, poses = _opencv_calibrate(views, detections.image_size, model)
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
    std = _intrinsic_std(views, camera, poses, max(rms, MIN_NOISE_PX))
    _check_constrained(std, camera, len(views))
    report = IntrinsicsReport(
        model=model,
        image_size=detections.image_size,
        rms=rms,
        per_view={v.frame: float(r) for v, r in zip(views, rms_view, strict=True)},
        rejected=rejected,
        failed=dict(detections.failed),
        std=std,
        n_points=int(sum(len(v.ids) for v in views)),
    )
    return camera, report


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
    views: list[Detection], size: tuple[int, int], model: str
) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    obj = [v.object_points.astype(np.float64) for v in views]
    img = [v.image_points.astype(np.float64) for v in views]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        if model == "pinhole":
            _, k, dist, rvecs, tvecs = cv2.calibrateCamera(
                [o.astype(np.float32) for o in obj],
                [i.astype(np.float32).reshape(-1, 1, 2) for i in img],
                size,
                None,
                None,
                flags=0,
                criteria=criteria,
            )
        else:
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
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


def _intrinsic_std(
    views: list[Detection],
    camera: Camera,
    poses: list[tuple[np.ndarray, np.ndarray]],
    sigma: float,
) -> dict[str, float]:
    """Standard deviations of fx, fy, cx, cy (px), the view poses marginalised out.

    The Gauss-Newton information matrix of the intrinsics is accumulated view by view
    (Schur complement of each view's pose block), from finite-difference Jacobians.
    """
    k = camera.matrix
    x_int = np.concatenate([[k[0, 0], k[1, 1], k[0, 2], k[1, 2]], camera.distortion])
    h_int = np.concatenate([np.full(4, 1e-3), np.full(camera.distortion.size, 1e-6)])
    m = x_int.size
    info = np.zeros((m, m))
    args = (camera.model, camera.image_size)
    for view, (r, t) in zip(views, poses, strict=True):
        pose = np.concatenate([r, t])
        base = _view_residuals(x_int, pose, view, *args)
        j_int = np.empty((base.size, m))
        for j in range(m):
            x = x_int.copy()
            x[j] += h_int[j]
            j_int[:, j] = (_view_residuals(x, pose, view, *args) - base) / h_int[j]
        j_pose = np.empty((base.size, 6))
        for j in range(6):
            p = pose.copy()
            p[j] += 1e-6
            j_pose[:, j] = (_view_residuals(x_int, p, view, *args) - base) / 1e-6
        a_blk = j_int.T @ j_int
        b_blk = j_int.T @ j_pose
        c_blk = j_pose.T @ j_pose
        info += a_blk - b_blk @ np.linalg.pinv(c_blk, rcond=1e-12) @ b_blk.T
    names = ["fx", "fy", "cx", "cy"]
    scale = np.sqrt(np.clip(np.diag(info), 1e-300, None))
    scaled = info / np.outer(scale, scale)
    eig = np.linalg.eigvalsh(scaled)
    if not np.all(np.isfinite(eig)) or eig[0] <= eig[-1] * 1e-12:
        return dict.fromkeys(names, float("inf"))
    cov = np.linalg.inv(scaled) / np.outer(scale, scale)
    var = np.diag(cov)[:4]
    return {n: float(sigma * np.sqrt(max(v, 0.0))) for n, v in zip(names, var, strict=True)}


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

"""Extrinsic calibration of a camera rig by bundle adjustment over board observations.

Each camera's pose is initialised from ``solvePnP`` board poses in frames it shares with
the first camera (or, failing that, with a camera already placed: poses are chained
through the rig). All camera poses (but the first, fixed at the identity) and all board
poses are then refined together by ``scipy.optimize.least_squares`` with a sparse
Jacobian, a robust loss and ``x_scale="jac"``; observations far above the median residual
are dropped and the problem solved again. The scale comes from the board (metres).

:func:`world_frame` then moves the rig into a world frame given by known 3D points (z up),
labelled in the images (read by :func:`wildmotion.io.targets.read_world_points` and
:func:`~wildmotion.io.targets.read_world_labels`).
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import OptimizeResult, least_squares
from scipy.sparse import coo_matrix

from wildmotion.calibration.boards import Board, Checkerboard
from wildmotion.calibration.geometry import project_camera_frame
from wildmotion.calibration.intrinsics import (
    VIDEO_SUFFIXES,
    detect_frames,
    iter_frames,
    list_images,
)
from wildmotion.errors import CalibrationError
from wildmotion.estimation.initialise import triangulate_linear
from wildmotion.model.cameras import Camera, CameraRig, undistort
from wildmotion.model.geometry import (
    compose_poses,
    invert_pose,
    nearest_rotation,
    rodrigues,
    rotation_vector,
)
from wildmotion.model.targets import Detections, Observations

log = logging.getLogger(__name__)

Pose = tuple[np.ndarray, np.ndarray]

#: Largest median error (px) of a single-camera board pose accepted for initialisation.
MAX_PNP_MEDIAN_PX = 3.0


@dataclass
class ExtrinsicsReport:
    """Outcome of a bundle adjustment.

    Attributes
    ----------
    rms : float
        RMS reprojection error (px) of the inlier observations.
    per_camera : dict of str to dict
        For each camera: ``rms`` (px, inliers), ``median`` (px), ``observations``,
        ``outliers``, ``frames`` (board poses seen).
    n_frames : int
        Board poses estimated (frames seen by at least two cameras).
    n_outliers : int
        Observations dropped as outliers.
    board_poses : dict of str to tuple
        Board-to-rig pose ``(R, t)`` of each frame, in the first camera's frame.
    initial_rms : float
        RMS (px) at the initialisation, before the adjustment.
    skipped : dict of str to str
        ``camera/frame`` detections not used, with the reason.
    """

    rms: float
    per_camera: dict[str, dict[str, float]]
    n_frames: int
    n_outliers: int
    board_poses: dict[str, Pose] = field(default_factory=dict)
    initial_rms: float = float("nan")
    skipped: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """A short human-readable summary."""
        out = [
            f"{self.n_frames} board poses, RMS {self.rms:.3f} px (initial "
            f"{self.initial_rms:.2f} px), {self.n_outliers} outlier observations dropped"
        ]
        for name, s in self.per_camera.items():
            out.append(
                f"{name}: {int(s['frames'])} frames, {int(s['observations'])} points, RMS "
                f"{s['rms']:.3f} px, median {s['median']:.3f} px, {int(s['outliers'])} outliers"
            )
        if self.skipped:
            out.append(
                f"{len(self.skipped)} detections not used: "
                + ", ".join(f"{k} ({v})" for k, v in list(self.skipped.items())[:10])
            )
        return out


# --------------------------------------------------------------------------- board poses


def board_pose_pnp(camera: Camera, object_points: np.ndarray, image_points: np.ndarray) -> Pose:
    """Board-to-camera pose of one view by PnP on undistorted points.

    Parameters
    ----------
    camera : Camera
        Calibrated camera (pinhole or fisheye; its pose is ignored).
    object_points : numpy.ndarray
        ``(n, 3)`` board points (m), ``n >= 4``.
    image_points : numpy.ndarray
        ``(n, 2)`` their pixels.

    Returns
    -------
    tuple of numpy.ndarray
        ``(R, t)`` with ``x_cam = R x_board + t``.

    Raises
    ------
    CalibrationError
        If the points cannot be undistorted or PnP fails.
    """
    obj = np.asarray(object_points, dtype=float).reshape(-1, 3)
    rays, valid = undistort(camera, np.asarray(image_points, dtype=float).reshape(-1, 2))
    if valid.sum() < 4:
        raise CalibrationError("fewer than 4 points inside the camera's image circle")
    obj, rays = obj[valid], rays[valid]
    planar = np.ptp(obj[:, 2]) < 1e-9
    flags = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_SQPNP
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, rays, np.eye(3), None, flags=flags)
    except cv2.error as err:
        raise CalibrationError(f"PnP failed: {' '.join(str(err).split())[-120:]}") from err
    best, best_err = None, np.inf
    for r, t in zip(rvecs[:n], tvecs[:n], strict=True):
        r, t = cv2.solvePnPRefineLM(obj, rays, np.eye(3), None, r.copy(), t.copy())
        rot = rodrigues(r.ravel())
        pc = obj @ rot.T + t.ravel()
        if np.any(pc[:, 2] <= 0):
            continue
        err = float(np.mean((pc[:, :2] / pc[:, 2:] - rays) ** 2))
        if err < best_err:
            best, best_err = (rot, t.ravel().astype(float)), err
    if best is None:
        raise CalibrationError("PnP found no pose with the board in front of the camera")
    return best


def _view_median_error(camera: Camera, pose: Pose, obj: np.ndarray, uv: np.ndarray) -> float:
    pc = obj @ pose[0].T + pose[1]
    return float(np.median(np.linalg.norm(project_camera_frame(camera, pc) - uv, axis=1)))


# --------------------------------------------------------------------------- init


def _average_pose(poses: Sequence[Pose]) -> Pose:
    rot = nearest_rotation(np.sum([p[0] for p in poses], axis=0))
    trans = np.median(np.stack([p[1] for p in poses]), axis=0)
    return rot, trans


def _frames_seen(names: Sequence[str], frames_of: Mapping[str, set[str]]) -> str:
    """Examples of the frames where each camera saw the board, and how frames are matched."""
    seen = "; ".join(f"{n}: {_examples(sorted(frames_of[n]))}" for n in names)
    return f"Frames with the board: {seen} (frames of one instant are matched by {_RULES_TEXT})"


def _chain_camera_poses(names: list[str], views: dict[tuple[str, str], Pose]) -> dict[str, Pose]:
    """Camera poses (rig frame = first camera) from board poses in shared frames."""
    frames_of = {n: {f for (c, f) in views if c == n} for n in names}
    placed: dict[str, Pose] = {names[0]: (np.eye(3), np.zeros(3))}
    while len(placed) < len(names):
        best = None
        for j in names:
            if j in placed:
                continue
            for i in placed:
                shared = frames_of[i] & frames_of[j]
                # Prefer the first camera, then the most shared frames.
                key = (len(shared) > 0, i == names[0] and len(shared) >= 3, len(shared))
                if best is None or key > best[0]:
                    best = (key, i, j, shared)
        assert best is not None
        _, i, j, shared = best
        if not shared:
            missing = [n for n in names if n not in placed]
            raise CalibrationError(
                f"cameras {missing} never see the board in the same frame as "
                f"{sorted(placed)} (directly or through other cameras); record frames where "
                f"the board is seen by overlapping cameras. {_frames_seen(names, frames_of)}"
            )
        estimates = []
        for f in sorted(shared):
            # T_j = T_jf o T_if^-1 o T_i
            rel = compose_poses(views[(j, f)], invert_pose(*views[(i, f)]))
            estimates.append(compose_poses(rel, placed[i]))
        placed[j] = _average_pose(estimates)
        log.info("placed %s from %s (%d shared frames)", j, i, len(shared))
    return placed


# --------------------------------------------------------------------------- rig detections


def frame_key(name: str) -> str:
    """Name shared by synchronised frames: the file stem, or a video frame's index."""
    return name.rsplit("#", 1)[1] if "#" in name else Path(name).stem


#: How synchronised frames are matched across the cameras' folders, in order of preference:
#: :func:`match_frame_names` takes the rule that matches the most frames.
FRAME_RULES: dict[str, str] = {
    "name": "the same file name",
    "camera": "the file name without the camera's name",
    "number": "the frame number (the last number in the name, without the camera's name)",
}
_RULES_TEXT = ", by ".join(list(FRAME_RULES.values())[:-1]) + ", or by " + FRAME_RULES["number"]
#: Folder inside a camera's folder that holds its board images, where the camera's folder
#: holds none (as sleap-anipose lays out a session: ``<camera>/calibration_images/``).
CALIBRATION_IMAGES = "calibration_images"
#: Separators between the parts of a frame's file name.
_SEPARATORS = "-_. "


def strip_camera_name(stem: str, camera: str) -> str:
    """A file stem without the camera's name in it (case-insensitive), separators tidied.

    ``cam1-000012`` -> ``000012``, ``session_cam1_12`` -> ``session_12``,
    ``cam1frame7`` -> ``frame7``; the name does not count inside a longer word or number
    (``cam10_5`` and ``webcam1_5`` keep it for ``cam1``). A stem that is only the name stays.
    """
    if not camera:
        return stem

    def edge(char: str) -> str:
        return "A-Za-z" if char.isalpha() else "0-9" if char.isdigit() else ""

    head, tail = edge(camera[0]), edge(camera[-1])
    pattern = (
        (f"(?<![{head}])" if head else "") + re.escape(camera) + (f"(?![{tail}])" if tail else "")
    )
    out = re.sub(pattern, "", stem, flags=re.IGNORECASE)
    out = re.sub(rf"[{re.escape(_SEPARATORS)}]{{2,}}", lambda m: m.group(0)[0], out)
    return out.strip(_SEPARATORS) or stem


def _rule_key(rule: str, camera: str, name: str) -> str:
    """The frame key of one file (or video frame ``video#index``) under one rule."""
    stem = frame_key(name)
    if rule == "name":
        return stem
    if "#" not in name:
        stem = strip_camera_name(stem, camera)
    if rule == "camera":
        return stem
    numbers = re.findall(r"\d+", stem)
    return str(int(numbers[-1])) if numbers else stem


@dataclass(frozen=True)
class FrameMatching:
    """How the frames of a rig's cameras are matched: one frame key for every file.

    Attributes
    ----------
    rule : str
        The rule (a key of :data:`FRAME_RULES`).
    keys : dict of str to dict of str to str
        For each camera with a folder of images: file name -> frame key.
    shared : int
        Frame keys found in at least two cameras' folders.
    """

    rule: str
    keys: dict[str, dict[str, str]]
    shared: int

    def key(self, camera: str, name: str) -> str:
        """The frame key of a file (or video frame ``video#index``) of a camera."""
        known = self.keys.get(camera, {})
        return known[name] if name in known else _rule_key(self.rule, camera, name)

    def describe(self) -> str:
        """The rule in words, with an example."""
        text = f"frames matched by {FRAME_RULES[self.rule]}"
        for camera, keys in self.keys.items():
            for name, key in keys.items():
                if self.rule != "name":
                    return f"{text} ({camera}/{name} is frame {key})"
                return text
        return text


def _examples(names: Sequence[str], n: int = 3) -> str:
    names = sorted(names)
    more = f", ... ({len(names)} in all)" if len(names) > n else ""
    return ", ".join(names[:n]) + more


def match_frame_names(files: Mapping[str, Sequence[str]]) -> FrameMatching:
    """Match the frames of several cameras by file name, the rule chosen by the names.

    Each rule of :data:`FRAME_RULES` gives every file a frame key; a rule that gives two
    files of one camera the same key is not used. The rule that leaves the most keys shared
    by at least two cameras wins (ties: the earlier rule), so plain shared names stay as
    they were, and ``cam1/cam1-0001.png`` matches ``cam2/cam2-0001.png``.

    Parameters
    ----------
    files : mapping of str to sequence of str
        File names of each camera (its folder of images).

    Returns
    -------
    FrameMatching
        The rule and every file's key.

    Raises
    ------
    CalibrationError
        If no rule gives unique keys within each camera, or two or more cameras have
        files and no rule matches any frame between them; the message shows names found in
        each folder and the rules.
    """
    best: FrameMatching | None = None
    clashes: dict[str, str] = {}
    for rule in FRAME_RULES:
        keys: dict[str, dict[str, str]] = {}
        for camera, names in files.items():
            keyed = {n: _rule_key(rule, camera, n) for n in names}
            counts = Counter(keyed.values())
            if len(counts) < len(keyed):
                same = next(k for k, c in counts.items() if c > 1)
                pair = [n for n, k in keyed.items() if k == same][:2]
                clashes[rule] = f"{camera}: {pair[0]} and {pair[1]} are both frame {same!r}"
                break
            keys[camera] = keyed
        else:
            seen = Counter(k for keyed in keys.values() for k in set(keyed.values()))
            shared = sum(1 for c in seen.values() if c >= 2)
            if best is None or shared > best.shared:
                best = FrameMatching(rule, keys, shared)
    found = "; ".join(f"{c}: {_examples(n)}" for c, n in files.items())
    if best is None:
        raise CalibrationError(
            "cannot tell the frames apart: "
            + "; ".join(dict.fromkeys(clashes.values()))
            + f". Found {found}"
        )
    with_files = [c for c, n in files.items() if n]
    if best.shared == 0 and len(with_files) >= 2:
        raise CalibrationError(
            f"no frame is found in two camera folders: synchronised frames are matched by "
            f"{_RULES_TEXT}, and no rule matches any. Found {found}"
        )
    return best


def match_frames(images_dir: Path, cameras: Sequence[str]) -> FrameMatching:
    """How :func:`detect_rig` matches the frames of the cameras' folders of a rig folder.

    Parameters
    ----------
    images_dir : pathlib.Path
        The rig folder (see :func:`camera_source`).
    cameras : sequence of str
        Camera names.

    Returns
    -------
    FrameMatching
        The rule (:func:`match_frame_names`) and every image's frame key; videos' frames
        are keyed by their index.

    Raises
    ------
    CalibrationError
        If a camera has no frames, or the folders' file names do not match.
    """
    sources = {c: camera_source(images_dir, c) for c in cameras}
    return match_frame_names(
        {c: [p.name for p in list_images(s)] for c, s in sources.items() if s.is_dir()}
    )


def camera_source(images_dir: Path, camera: str) -> Path:
    """The frames of one camera in a rig folder: ``DIR/<camera>/`` or ``DIR/<camera>.<video>``.

    A camera folder without images whose ``calibration_images/`` folder has some
    (sleap-anipose's layout) gives that folder.

    Raises
    ------
    CalibrationError
        If neither exists.
    """
    images_dir = Path(images_dir)
    folder = images_dir / camera
    if folder.is_dir():
        inner = folder / CALIBRATION_IMAGES
        if not list_images(folder) and inner.is_dir() and list_images(inner):
            return inner
        return folder
    videos = sorted(p for p in images_dir.glob(f"{camera}.*") if p.suffix.lower() in VIDEO_SUFFIXES)
    if videos:
        return videos[0]
    raise CalibrationError(
        f"{images_dir}: no frames for camera {camera!r}; expected a folder {folder} of images "
        f"(synchronised frames share a file name, or one with the camera's name taken out) "
        f"or a video {camera}.mp4"
    )


def detect_rig(
    images_dir: Path,
    cameras: Sequence[str],
    board: Board,
    *,
    every: int | None = None,
    max_frames: int = 100,
    matching: FrameMatching | None = None,
) -> dict[str, Detections]:
    """Find the board in the synchronised frames of every camera of a rig.

    Parameters
    ----------
    images_dir : pathlib.Path
        Folder with one image folder (or video) per camera, named after the cameras.
        Synchronised frames have the same file name, or the same name once the camera's
        name is taken out of it (``cam1/cam1-0001.png``, ``cam2/cam2-0001.png``), or the
        same frame number in it (:data:`FRAME_RULES`); videos' frames share their index.
    cameras : sequence of str
        Camera names.
    board : Checkerboard or CharucoBoard
        The board.
    every : int, optional
        Videos: take every ``every``-th frame (the same frames in every camera).
    max_frames : int
        Videos: the most frames taken.
    matching : FrameMatching, optional
        How frames are matched; default :func:`match_frames`.

    Returns
    -------
    dict of str to Detections
        Detections per camera, views named by their frame key (shared across cameras),
        frames without detection by their file name.

    Raises
    ------
    CalibrationError
        If a camera has no frames, or the folders' file names match under no rule.
    """
    if matching is None:
        matching = match_frames(images_dir, cameras)
    if matching.rule != "name":
        log.info("%s", matching.describe())
    out = {}
    for name in cameras:
        source = camera_source(images_dir, name)
        if source.is_file() and every is None:
            # Evenly spread frames would differ between videos of different lengths.
            every = 10
        frames = iter_frames(source, every=every, max_frames=max_frames)
        detections = detect_frames(frames, board, str(source))
        for view in detections.views:
            view.frame = matching.key(name, view.frame)
        out[name] = detections
    return out


# --------------------------------------------------------------------------- bundle adjustment


@dataclass
class _Problem:
    cameras: list[Camera]
    cam_index: np.ndarray  # (m,)
    frame_index: np.ndarray  # (m,)
    object_points: np.ndarray  # (m, 3)
    image_points: np.ndarray  # (m, 2)
    n_frames: int

    @property
    def n_cam_params(self) -> int:
        return 6 * (len(self.cameras) - 1)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        nc = self.n_cam_params
        cam = np.concatenate([np.zeros(6), x[:nc]]).reshape(-1, 6)
        frm = x[nc:].reshape(-1, 6)
        return rodrigues(cam[:, :3]), cam[:, 3:], rodrigues(frm[:, :3]), frm[:, 3:]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        r_cam, t_cam, r_frm, t_frm = self.unpack(x)
        fi, ci = self.frame_index, self.cam_index
        pw = np.einsum("nij,nj->ni", r_frm[fi], self.object_points) + t_frm[fi]
        pc = np.einsum("nij,nj->ni", r_cam[ci], pw) + t_cam[ci]
        uv = np.empty_like(self.image_points)
        for c, cam in enumerate(self.cameras):
            sel = ci == c
            if np.any(sel):
                uv[sel] = project_camera_frame(cam, pc[sel], min_depth=1e-3)
        res = (uv - self.image_points).ravel()
        # Keep the optimiser away from NaN: a non-finite residual becomes a large one.
        return np.where(np.isfinite(res), res, 1e6)

    def sparsity(self) -> coo_matrix:
        """Which residuals depend on which parameters: 12 non-zeros per residual row."""
        m = len(self.cam_index)
        nc = self.n_cam_params
        obs = np.arange(m)
        rows, cols = [], []
        for k in range(6):
            for xy in (0, 1):
                rows.append(2 * obs + xy)
                cols.append(nc + 6 * self.frame_index + k)
                moving = self.cam_index > 0
                rows.append(2 * obs[moving] + xy)
                cols.append(6 * (self.cam_index[moving] - 1) + k)
        r, c = np.concatenate(rows), np.concatenate(cols)
        shape = (2 * m, nc + 6 * self.n_frames)
        return coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=shape)

    def select(self, mask: np.ndarray) -> _Problem:
        return replace(
            self,
            cam_index=self.cam_index[mask],
            frame_index=self.frame_index[mask],
            object_points=self.object_points[mask],
            image_points=self.image_points[mask],
        )


def _solve(
    problem: _Problem, x0: np.ndarray, loss: str, f_scale: float, max_nfev: int
) -> OptimizeResult:
    if not np.all(np.isfinite(x0)):
        raise CalibrationError("bundle adjustment: the initial poses are not finite")
    try:
        result = least_squares(
            problem.residuals,
            x0,
            jac_sparsity=problem.sparsity(),
            method="trf",
            loss=loss,
            f_scale=f_scale,
            x_scale="jac",
            ftol=1e-10,
            xtol=1e-10,
            gtol=1e-10,
            tr_options={"atol": 1e-10, "btol": 1e-10},
            max_nfev=max_nfev,
        )
    except (ValueError, np.linalg.LinAlgError) as err:
        raise CalibrationError(f"bundle adjustment failed: {err}") from err
    if not (np.all(np.isfinite(result.x)) and np.all(np.isfinite(result.fun))):
        raise CalibrationError(
            "bundle adjustment diverged (non-finite camera or board poses); check the "
            "intrinsics and that the cameras see the same board frames"
        )
    return result


def calibrate_extrinsics(
    cameras: Sequence[Camera],
    detections: Mapping[str, Detections],
    *,
    board: Board | None = None,
    loss: str = "soft_l1",
    f_scale: float = 1.0,
    outlier_factor: float = 5.0,
    outlier_floor_px: float = 1.0,
    max_rounds: int = 3,
    max_nfev: int = 100,
) -> tuple[CameraRig, ExtrinsicsReport]:
    """Calibrate the poses of a rig of cameras with known intrinsics.

    Parameters
    ----------
    cameras : sequence of Camera
        The cameras with their intrinsics, in rig order; the first one defines the rig
        frame (identity pose).
    detections : mapping of str to Detections
        Board detections of each camera, keyed by camera name; synchronised frames have the
        same frame name in every camera.
    board : Checkerboard or CharucoBoard, optional
        The board, to refuse checkerboards whose orientation is ambiguous.
    loss : str
        Robust loss of ``scipy.optimize.least_squares`` (``"soft_l1"``, ``"huber"``,
        ``"cauchy"``, ``"linear"``). ``soft_l1`` converges fastest with gross outliers:
        scipy drops the curvature of residuals beyond ``f_scale`` under ``huber`` and
        ``cauchy``, so their first solve may stop at ``max_nfev`` (outlier rejection then
        removes those residuals and the next solve converges).
    f_scale : float
        Residual (px) at which the robust loss sets in.
    outlier_factor : float
        Observations with a residual above ``outlier_factor`` times the median (and
        ``outlier_floor_px``) are dropped and the problem solved again.
    outlier_floor_px : float
        Residuals at or below this (px) are never outliers.
    max_rounds : int
        Most solve-and-reject rounds.
    max_nfev : int
        Function evaluations per solve.

    Returns
    -------
    rig : CameraRig
        The cameras with their poses in the first camera's frame (metres).
    report : ExtrinsicsReport
        Reprojection errors, outliers, board poses.

    Raises
    ------
    CalibrationError
        If a camera has no detections, image sizes differ from the intrinsics, some camera
        never shares a board frame with the others, the board is ambiguous, or the
        adjustment diverges.
    """
    cameras = list(cameras)
    names = [c.name for c in cameras]
    _check_rig_inputs(cameras, detections, board)
    views, data, skipped = _single_view_poses(cameras, detections)
    placed = _chain_camera_poses(names, views)
    frames, seen = _shared_frames(views, skipped)
    frame_poses = [_frame_pose(f, seen[f], views, data, placed) for f in frames]
    problem = _rig_problem(cameras, frames, seen, data)
    x = np.concatenate(
        [np.concatenate([rotation_vector(r), t]) for r, t in (placed[n] for n in names[1:])]
        + [np.concatenate([rotation_vector(r), t]) for r, t in frame_poses]
    )
    initial = problem.residuals(x).reshape(-1, 2)
    initial_rms = float(np.sqrt(np.mean(np.sum(initial**2, axis=1))))
    x, inlier = _adjust_rig(
        problem, x, loss, f_scale, outlier_factor, outlier_floor_px, max_rounds, max_nfev
    )
    r_cam, t_cam, r_frm, t_frm = problem.unpack(x)
    rig = CameraRig(
        [
            Camera(c.name, c.model, c.matrix, c.distortion, r_cam[i], t_cam[i], c.image_size)
            for i, c in enumerate(cameras)
        ]
    )
    norms = np.linalg.norm(problem.residuals(x).reshape(-1, 2), axis=1)
    report = ExtrinsicsReport(
        rms=float(np.sqrt(np.mean(norms[inlier] ** 2))),
        per_camera={n: _camera_summary(problem, norms, inlier, i) for i, n in enumerate(names)},
        n_frames=len(frames),
        n_outliers=int((~inlier).sum()),
        board_poses={f: (r_frm[i], t_frm[i]) for i, f in enumerate(frames)},
        initial_rms=initial_rms,
        skipped=skipped,
    )
    return rig, report


def _check_rig_inputs(
    cameras: list[Camera], detections: Mapping[str, Detections], board: Board | None
) -> None:
    """Refuse too few or repeated cameras, an ambiguous board, missing detections, wrong sizes."""
    names = [c.name for c in cameras]
    if len(cameras) < 2:
        raise CalibrationError(f"an extrinsic calibration needs at least 2 cameras, got {names}")
    if len(set(names)) != len(names):
        raise CalibrationError(f"camera names must be unique, got {names}")
    if isinstance(board, Checkerboard) and not board.orientation_is_unique:
        raise CalibrationError(
            f"checkerboard {board.cols}x{board.rows} looks the same turned by 180 degrees, so "
            "cameras can disagree on its corner order; use one odd and one even count of "
            "inner corners (e.g. 9x6) or a ChArUco board"
        )
    missing = [n for n in names if n not in detections]
    if missing:
        raise CalibrationError(f"no detections for cameras {missing}")
    for cam in cameras:
        size = tuple(detections[cam.name].image_size)
        if size != tuple(cam.image_size):
            raise CalibrationError(
                f"{cam.name}: images are {size[0]}x{size[1]} but its intrinsics are for "
                f"{cam.image_size[0]}x{cam.image_size[1]} (inconsistent image sizes)"
            )


def _single_view_poses(
    cameras: list[Camera], detections: Mapping[str, Detections]
) -> tuple[
    dict[tuple[str, str], Pose],
    dict[tuple[str, str], tuple[np.ndarray, np.ndarray]],
    dict[str, str],
]:
    """Board pose of every usable view by PnP, keyed by ``(camera, frame)``.

    Returns the poses, the views' object and image points, and the views skipped (keyed
    ``camera/frame``) with the reason.

    Raises
    ------
    CalibrationError
        If some camera has no usable view.
    """
    views: dict[tuple[str, str], Pose] = {}
    data: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    skipped: dict[str, str] = {}
    for cam in cameras:
        for v in detections[cam.name].views:
            key = f"{cam.name}/{v.frame}"
            if len(v.ids) < 4:
                skipped[key] = f"only {len(v.ids)} points"
                continue
            try:
                pose = board_pose_pnp(cam, v.object_points, v.image_points)
            except CalibrationError as err:
                skipped[key] = str(err)
                continue
            median = _view_median_error(cam, pose, v.object_points, v.image_points)
            if median > MAX_PNP_MEDIAN_PX:
                skipped[key] = f"board pose does not fit the points (median {median:.1f} px)"
                continue
            views[(cam.name, v.frame)] = pose
            data[(cam.name, v.frame)] = (v.object_points, v.image_points)
    counts = {c.name: sum(1 for (n, _) in views if n == c.name) for c in cameras}
    empty = [n for n, k in counts.items() if k == 0]
    if empty:
        raise CalibrationError(
            f"too few detections: cameras {empty} have no usable board view "
            f"(views per camera: {counts})"
        )
    return views, data, skipped


def _shared_frames(
    views: dict[tuple[str, str], Pose], skipped: dict[str, str]
) -> tuple[list[str], dict[str, list[str]]]:
    """Frames seen by at least two cameras (sorted) and the cameras seeing each frame.

    Views of frames seen by one camera only are added to ``skipped``.
    """
    seen: dict[str, list[str]] = {}
    for c, f in views:
        seen.setdefault(f, []).append(c)
    frames = sorted(f for f, cams in seen.items() if len(cams) >= 2)
    if not frames:
        names = sorted({c for c, _ in views})
        frames_of = {n: {f for (c, f) in views if c == n} for n in names}
        raise CalibrationError(
            "too few detections: no frame shows the board to two cameras. "
            + _frames_seen(names, frames_of)
        )
    for f, cams in seen.items():
        if len(cams) < 2:
            skipped[f"{cams[0]}/{f}"] = "board seen by this camera only"
    return frames, seen


def _frame_pose(
    frame: str,
    cameras: list[str],
    views: dict[tuple[str, str], Pose],
    data: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]],
    placed: dict[str, Pose],
) -> Pose:
    """Board pose of one frame in the rig frame, from the camera that sees most of its points."""
    best = max(cameras, key=lambda c: len(data[(c, frame)][0]))
    return compose_poses(invert_pose(*placed[best]), views[(best, frame)])


def _rig_problem(
    cameras: list[Camera],
    frames: list[str],
    seen: dict[str, list[str]],
    data: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]],
) -> _Problem:
    """The bundle adjustment over every point of the shared frames' views."""
    names = [c.name for c in cameras]
    cam_idx, frm_idx, obj, img = [], [], [], []
    for fi, f in enumerate(frames):
        for c in seen[f]:
            o, u = data[(c, f)]
            cam_idx.append(np.full(len(o), names.index(c)))
            frm_idx.append(np.full(len(o), fi))
            obj.append(o)
            img.append(u)
    return _Problem(
        cameras,
        np.concatenate(cam_idx),
        np.concatenate(frm_idx),
        np.concatenate(obj),
        np.concatenate(img),
        len(frames),
    )


def _adjust_rig(
    problem: _Problem,
    x: np.ndarray,
    loss: str,
    f_scale: float,
    outlier_factor: float,
    outlier_floor_px: float,
    max_rounds: int,
    max_nfev: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve-and-reject rounds; returns the solution and the inlier observations."""
    inlier = np.ones(len(problem.cam_index), dtype=bool)
    for _ in range(max_rounds):
        x = _solve(problem.select(inlier), x, loss, f_scale, max_nfev).x
        norms = np.linalg.norm(problem.residuals(x).reshape(-1, 2), axis=1)
        limit = max(outlier_factor * float(np.median(norms[inlier])), outlier_floor_px)
        new_inlier = norms <= limit
        if np.array_equal(new_inlier, inlier):
            break
        inlier = new_inlier
        if np.bincount(problem.cam_index[inlier], minlength=len(problem.cameras)).min() == 0:
            raise CalibrationError(
                "bundle adjustment: every observation of some camera was rejected as an "
                "outlier; the detections or intrinsics are inconsistent"
            )
    return x, inlier


def _camera_summary(
    problem: _Problem, norms: np.ndarray, inlier: np.ndarray, camera: int
) -> dict[str, float]:
    """``rms``, ``median`` (px, inliers), ``observations``, ``outliers``, ``frames`` of a camera."""
    sel = problem.cam_index == camera
    good = sel & inlier
    return {
        "rms": float(np.sqrt(np.mean(norms[good] ** 2))) if good.any() else float("nan"),
        "median": float(np.median(norms[good])) if good.any() else float("nan"),
        "observations": float(sel.sum()),
        "outliers": float((sel & ~inlier).sum()),
        "frames": float(len(np.unique(problem.frame_index[sel]))),
    }


# --------------------------------------------------------------------------- rig-fixed board pose


def rig_board_pose(
    rig: CameraRig, views: Mapping[str, tuple[np.ndarray, np.ndarray]], loss: str = "soft_l1"
) -> Pose:
    """Pose of a rigid object (board, set of world points) seen by calibrated cameras.

    Parameters
    ----------
    rig : CameraRig
        Calibrated cameras (fixed).
    views : mapping of str to (numpy.ndarray, numpy.ndarray)
        For each camera name: object points ``(n, 3)`` in the object's frame and their
        pixels ``(n, 2)``.
    loss : str
        Robust loss of the refinement.

    Returns
    -------
    tuple of numpy.ndarray
        Object-to-world pose ``(R, t)``: ``X_world = R x_object + t``.

    Raises
    ------
    CalibrationError
        If no camera sees at least 4 points, or the result is not finite.
    """
    best = max(views, key=lambda n: len(views[n][0]))
    obj, uv = views[best]
    if len(obj) < 4:
        raise CalibrationError("the object pose needs at least 4 points in some camera")
    cam = rig[best]
    pose_cam = board_pose_pnp(cam, obj, uv)
    init = compose_poses(invert_pose(cam.rotation, cam.translation), pose_cam)
    return _refine_object_pose(rig, views, init, loss)


def _refine_object_pose(
    rig: CameraRig,
    views: Mapping[str, tuple[np.ndarray, np.ndarray]],
    init: Pose,
    loss: str,
) -> Pose:
    cams = [rig[n] for n in views]
    data = [views[n] for n in views]

    def residuals(p: np.ndarray) -> np.ndarray:
        rot = rodrigues(p[:3])
        out = []
        for cam, (o, u) in zip(cams, data, strict=True):
            pw = o @ rot.T + p[3:]
            pc = pw @ cam.rotation.T + cam.translation
            out.append((project_camera_frame(cam, pc, min_depth=1e-3) - u).ravel())
        res = np.concatenate(out)
        return np.where(np.isfinite(res), res, 1e6)

    x0 = np.concatenate([rotation_vector(init[0]), init[1]])
    result = least_squares(residuals, x0, loss=loss, f_scale=1.0, x_scale="jac", method="trf")
    if not np.all(np.isfinite(result.x)):
        raise CalibrationError("object pose refinement diverged (non-finite pose)")
    return rodrigues(result.x[:3]), result.x[3:]


def reprojection_residuals(rig: CameraRig, observations: Observations) -> np.ndarray:
    """Residual vectors ``(n, 2)`` (px) of observations, each frame's board pose re-estimated.

    For every frame the board pose is fitted to all cameras at once with the rig fixed,
    so that the residuals measure the rig's consistency. Rows of frames whose pose cannot
    be estimated, or of cameras not in the rig, are NaN.
    """
    out = np.full((len(observations), 2), np.nan)
    known = set(rig.names)
    for f in np.unique(observations.frame):
        rows = np.flatnonzero((observations.frame == f) & np.isin(observations.camera, list(known)))
        views = {}
        for c in np.unique(observations.camera[rows]):
            r = rows[observations.camera[rows] == c]
            views[str(c)] = (observations.object_points[r], observations.image_points[r])
        try:
            rot, t = rig_board_pose(rig, views)
        except CalibrationError:
            continue
        for c, (o, u) in views.items():
            cam = rig[c]
            r = rows[observations.camera[rows] == c]
            pc = (o @ rot.T + t) @ cam.rotation.T + cam.translation
            out[r] = project_camera_frame(cam, pc) - u
    return out


# --------------------------------------------------------------------------- world frame


@dataclass
class WorldReport:
    """Outcome of :func:`world_frame`.

    Attributes
    ----------
    method : str
        ``"triangulation"`` (points seen by two or more cameras) or ``"pnp"``.
    rms : float
        RMS reprojection error (px) of the labelled world points.
    per_point : dict of str to float
        RMS reprojection error (px) of each point over the cameras that label it.
    triangulation_error : dict of str to float
        Distance (m) between each triangulated point, moved to the world frame, and its
        given position (triangulated points only).
    scale : float
        Scale of the best similarity from rig to world points (1 for a metric rig).
    cameras_below : list of str
        Cameras whose centre lies below the lowest world point (suspicious if z is up).
    """

    method: str
    rms: float
    per_point: dict[str, float]
    triangulation_error: dict[str, float]
    scale: float
    cameras_below: list[str]

    def lines(self) -> list[str]:
        """A short human-readable summary."""
        out = [
            f"world frame by {self.method} from {len(self.per_point)} points: RMS "
            f"{self.rms:.2f} px (rig-to-world scale {self.scale:.4f})"
        ]
        if self.triangulation_error:
            worst = max(self.triangulation_error.items(), key=lambda kv: kv[1])
            out.append(f"largest triangulation error {1000 * worst[1]:.1f} mm ({worst[0]})")
        if self.cameras_below:
            out.append(
                f"warning: cameras {self.cameras_below} are below the world points; are the "
                "world points given with z up?"
            )
        return out


def triangulate_point_linear(rig: CameraRig, labels: Mapping[str, np.ndarray]) -> np.ndarray:
    """Triangulate one point linearly (DLT) from its pixels in two or more cameras.

    The pixels are undistorted with each camera's lens; those outside its image circle are left
    out. For every keypoint of every frame at once, robustly, see
    :func:`wildmotion.estimation.initialise.triangulate`.

    Parameters
    ----------
    rig : CameraRig
        Calibrated cameras.
    labels : mapping of str to numpy.ndarray
        Pixel ``(2,)`` of the point in each camera that sees it.

    Returns
    -------
    numpy.ndarray
        ``(3,)`` point in the rig's frame (NaN if the rays are parallel).

    Raises
    ------
    CalibrationError
        If fewer than two cameras see the point inside their image circle.
    """
    projections, rays = [], []
    for name, uv in labels.items():
        cam = rig[name]
        ray, ok = undistort(cam, np.asarray(uv, dtype=float).reshape(1, 2))
        if ok[0]:
            projections.append(np.hstack([cam.rotation, cam.translation[:, None]]))
            rays.append(ray[0])
    if len(rays) < 2:
        raise CalibrationError("triangulation needs the point in at least two cameras")
    weights = np.ones((1, len(rays)))
    return triangulate_linear(np.stack(projections), np.stack(rays)[None], weights)[0]


def similarity_transform(
    source: np.ndarray, target: np.ndarray, with_scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity ``target ~ s R source + t`` (Umeyama).

    Parameters
    ----------
    source, target : numpy.ndarray
        ``(n, 3)`` corresponding points, ``n >= 3`` and not collinear.
    with_scale : bool
        Estimate the scale ``s`` (else ``s = 1``).

    Returns
    -------
    tuple
        ``(s, R, t)``.
    """
    src = np.asarray(source, dtype=float)
    dst = np.asarray(target, dtype=float)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rot = u @ sign @ vt
    var = np.mean(np.sum(xs**2, axis=1))
    scale = float(np.trace(np.diag(d) @ sign) / var) if with_scale else 1.0
    return scale, rot, mu_d - scale * rot @ mu_s


def world_frame(
    rig: CameraRig,
    world_points: Mapping[str, np.ndarray],
    labels: Mapping[str, Mapping[str, np.ndarray]],
    *,
    method: str = "auto",
    loss: str = "soft_l1",
) -> tuple[CameraRig, WorldReport]:
    """Move a calibrated rig into the world frame of known 3D points (z up, metres).

    The rig pose is initialised by triangulating the labelled points and aligning them to
    the given ones (Umeyama), or by PnP of the camera with the most labels, then refined on
    the reprojection error of all labels with the rig kept rigid (no rescaling).

    Parameters
    ----------
    rig : CameraRig
        Calibrated rig (any frame).
    world_points : mapping of str to numpy.ndarray
        Point name to ``(3,)`` world coordinates (m), z up.
    labels : mapping of str to mapping of str to numpy.ndarray
        Camera name to point name to pixel ``(2,)``.
    method : {"auto", "triangulation", "pnp"}
        Initialisation; ``"auto"`` triangulates when at least 3 points are seen by two
        cameras, else uses PnP.
    loss : str
        Robust loss of the refinement.

    Returns
    -------
    rig : CameraRig
        The cameras with poses in the world frame.
    report : WorldReport
        Reprojection errors and checks.

    Raises
    ------
    CalibrationError
        If labels name unknown cameras or points, there are too few points, the points are
        collinear, or the result is not finite.
    """
    used = _check_world_labels(rig, world_points, labels)
    seen_by = {p: {c: np.asarray(labels[c][p]) for c in labels if p in labels[c]} for p in used}
    multi = [p for p in used if len(seen_by[p]) >= 2]
    if method not in ("auto", "triangulation", "pnp"):
        raise CalibrationError(f"unknown method {method!r}; expected auto, triangulation or pnp")
    use_tri = method == "triangulation" or (method == "auto" and len(multi) >= 3)
    scale = 1.0
    if use_tri:
        init, tri, scale = _world_pose_by_triangulation(rig, world_points, seen_by, multi)
    else:
        init = _world_pose_by_pnp(rig, world_points, labels)
    views = {
        c: (
            np.array([world_points[p] for p in sorted(labels[c])]),
            np.array([labels[c][p] for p in sorted(labels[c])], dtype=float),
        )
        for c in labels
        if labels[c]
    }
    rot_wr, t_wr = _refine_object_pose(rig, views, init, loss)  # world -> rig frame
    cameras = []
    for cam in rig.cameras:
        r, t = compose_poses((cam.rotation, cam.translation), (rot_wr, t_wr))
        cameras.append(replace(cam, rotation=r, translation=t))
    new_rig = CameraRig(cameras)
    if not all(np.all(np.isfinite(c.translation)) for c in cameras):
        raise CalibrationError("world frame: the result is not finite")
    tri_err: dict[str, float] = {}
    if use_tri:
        inv = invert_pose(rot_wr, t_wr)  # rig -> world
        for p, x in zip(multi, tri, strict=True):
            tri_err[p] = float(np.linalg.norm(inv[0] @ x + inv[1] - world_points[p]))
    lowest = float(min(world_points[p][2] for p in used))
    used_method = "triangulation" if use_tri else "pnp"
    report = _world_report(new_rig, world_points, labels, used_method, tri_err, scale, lowest)
    return new_rig, report


def _check_world_labels(
    rig: CameraRig,
    world_points: Mapping[str, np.ndarray],
    labels: Mapping[str, Mapping[str, np.ndarray]],
) -> list[str]:
    """The labelled world points (sorted); refuses unknown names, too few or collinear points."""
    unknown_cams = sorted(set(labels) - set(rig.names))
    if unknown_cams:
        raise CalibrationError(
            f"labels name cameras {unknown_cams} that are not in the rig {rig.names}"
        )
    unknown_pts = sorted({p for per in labels.values() for p in per} - set(world_points))
    if unknown_pts:
        raise CalibrationError(
            f"labels name points {unknown_pts} that are not among the world points "
            f"{sorted(world_points)}"
        )
    used = sorted({p for per in labels.values() for p in per})
    if len(used) < 3:
        raise CalibrationError(f"the world frame needs at least 3 labelled points, got {used}")
    xyz = np.array([world_points[p] for p in used])
    s = np.linalg.svd(xyz - xyz.mean(axis=0), compute_uv=False)
    if s[1] <= 1e-6 * max(s[0], 1e-12):
        raise CalibrationError(f"the labelled world points {used} are collinear")
    return used


def _world_pose_by_triangulation(
    rig: CameraRig,
    world_points: Mapping[str, np.ndarray],
    seen_by: Mapping[str, Mapping[str, np.ndarray]],
    multi: list[str],
) -> tuple[Pose, np.ndarray, float]:
    """World-to-rig pose aligning the points ``multi`` triangulated in the rig to the world's.

    Returns the pose, the triangulated points (rig frame) and the rig-to-world scale.
    """
    if len(multi) < 3:
        raise CalibrationError(
            f"triangulation needs at least 3 points labelled in two or more cameras, got {multi}"
        )
    tri = np.array([triangulate_point_linear(rig, seen_by[p]) for p in multi])
    target = np.array([world_points[p] for p in multi])
    scale, _, _ = similarity_transform(tri, target, with_scale=True)
    _, rot, t = similarity_transform(tri, target, with_scale=False)
    # world = rot @ rig + t  ->  rig = rot^T world - rot^T t  (world-to-rig pose)
    return invert_pose(rot, t), tri, scale


def _world_pose_by_pnp(
    rig: CameraRig,
    world_points: Mapping[str, np.ndarray],
    labels: Mapping[str, Mapping[str, np.ndarray]],
) -> Pose:
    """World-to-rig pose by PnP of the camera with the most labelled points."""
    best = max(labels, key=lambda c: len(labels[c]))
    names = sorted(labels[best])
    if len(names) < 4:
        raise CalibrationError(
            f"PnP needs at least 4 world points in one camera; {best} has {names}"
        )
    cam = rig[best]
    obj = np.array([world_points[p] for p in names])
    uv = np.array([labels[best][p] for p in names])
    pose_cam = board_pose_pnp(cam, obj, uv)
    return compose_poses(invert_pose(cam.rotation, cam.translation), pose_cam)


def _world_report(
    rig: CameraRig,
    world_points: Mapping[str, np.ndarray],
    labels: Mapping[str, Mapping[str, np.ndarray]],
    method: str,
    triangulation_error: dict[str, float],
    scale: float,
    lowest: float,
) -> WorldReport:
    """Reprojection errors of the labels with the rig in the world frame, and its checks.

    ``lowest`` is the height (m) of the lowest labelled world point.
    """
    per_point: dict[str, list[float]] = {}
    for c, per in labels.items():
        cam = rig[c]
        for p, uv in per.items():
            err = float(np.linalg.norm(cam.project(world_points[p]) - uv))
            per_point.setdefault(p, []).append(err)
    all_err = np.concatenate([np.asarray(v) for v in per_point.values()])
    return WorldReport(
        method=method,
        rms=float(np.sqrt(np.mean(all_err**2))),
        per_point={p: float(np.sqrt(np.mean(np.square(v)))) for p, v in per_point.items()},
        triangulation_error=triangulation_error,
        scale=scale,
        cameras_below=[c.name for c in rig.cameras if c.center[2] < lowest],
    )

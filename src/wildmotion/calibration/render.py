"""Synthetic calibration images: a board seen by a camera of known intrinsics and pose.

Images are drawn by inverse mapping: every output pixel is undistorted to a ray, the ray is
intersected with the board plane and the board texture is sampled there (``cv2.remap``),
with supersampling against aliasing, then blurred and given sensor noise. The distortion
is exactly that of :func:`wildmotion.model.cameras.project_xyz`, so the images are consistent with
:meth:`wildmotion.model.cameras.Camera.project`.

Poses here map board coordinates to camera coordinates: ``x_cam = R x_board + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from wildmotion.calibration.boards import Board, BoardTexture, PlanarTarget
from wildmotion.errors import CalibrationError
from wildmotion.model.cameras import Camera, CameraModel, CameraRig, undistort
from wildmotion.model.geometry import look_at, rotation_about


@dataclass(frozen=True)
class BoardPose:
    """Pose of a board in a camera (or world) frame: ``x = R x_board + t``."""

    rotation: np.ndarray
    translation: np.ndarray

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Map board points ``(n, 3)`` into the frame of the pose."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation


_RAY_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _camera_key(camera: Camera, supersample: int) -> tuple:
    return (
        camera.model,
        tuple(np.round(camera.matrix.ravel(), 12)),
        tuple(np.round(camera.distortion, 12)),
        camera.image_size,
        supersample,
    )


def _image_rays(camera: Camera, supersample: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised ray coordinates ``a, b`` and validity of the sub-pixel samples (cached).

    Each array is ``(H * s, W * s)``.
    """
    key = _camera_key(camera, supersample)
    if key not in _RAY_CACHE:
        w, h = camera.image_size
        s = supersample
        u = (np.arange(w * s) + 0.5) / s - 0.5
        v = (np.arange(h * s) + 0.5) / s - 0.5
        grid = np.stack(np.meshgrid(u, v), axis=-1)
        ab, valid = undistort(camera, grid)
        if len(_RAY_CACHE) > 8:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = (
            np.ascontiguousarray(ab[..., 0]),
            np.ascontiguousarray(ab[..., 1]),
            valid,
        )
    return _RAY_CACHE[key]


def render_board(
    board: Board,
    camera: Camera,
    pose: BoardPose,
    *,
    texture: BoardTexture | None = None,
    supersample: int = 2,
    blur_sigma: float = 0.6,
    noise_sigma: float = 2.0,
    background: int = 110,
    back_side: int = 60,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Draw a board as seen by a camera.

    Parameters
    ----------
    board : Checkerboard or CharucoBoard
        The board; its texture is drawn unless ``texture`` is given.
    camera : Camera
        Intrinsics, distortion and image size (its pose is ignored).
    pose : BoardPose
        Board-to-camera pose.
    texture : BoardTexture, optional
        Texture to use (e.g. drawn once for many images).
    supersample : int
        Samples per pixel along each axis, averaged (anti-aliasing).
    blur_sigma : float
        Gaussian blur (px) of the optics; 0 for none.
    noise_sigma : float
        Standard deviation of the additive Gaussian sensor noise (grey levels).
    background : int
        Grey level where no board is seen.
    back_side : int
        Grey level of the board seen from behind (an opaque board's plain back).
    rng : numpy.random.Generator, optional
        Noise source.

    Returns
    -------
    numpy.ndarray
        ``(height, width)`` uint8 image.
    """
    if isinstance(board, PlanarTarget):
        raise CalibrationError("a hand-labelled target has no texture to render")
    tex = texture if texture is not None else board.texture()
    ray_a, ray_b, valid = _image_rays(camera, int(supersample))
    r = np.asarray(pose.rotation, dtype=float)
    t = np.asarray(pose.translation, dtype=float)
    # Ray d = (a, b, 1) meets the plane R (x, y, 0) + t at s d with s = (n . t) / (n . d);
    # there, x = s (d . R[:, 0]) - R[:, 0] . t and y likewise.
    normal = r[:, 2]
    with np.errstate(all="ignore"):
        s = float(normal @ t) / (ray_a * normal[0] + ray_b * normal[1] + normal[2])
    hit = valid & np.isfinite(s) & (s > 0)
    scale = tex.pixels_per_metre
    coords = []
    for axis, origin in ((0, tex.origin[0]), (1, tex.origin[1])):
        col = r[:, axis]
        local = s * (ray_a * col[0] + ray_b * col[1] + col[2]) - float(col @ t)
        coords.append(np.where(hit, origin - 0.5 + scale * local, -1e6).astype(np.float32))
    tex_u, tex_v = coords
    front = float(normal @ t) > 0
    source = tex.image if front else np.full_like(tex.image, back_side)
    sampled = cv2.remap(
        source.astype(np.float32),
        tex_u,
        tex_v,
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=float(background),
    )
    w, h = camera.image_size
    if supersample > 1:
        sampled = cv2.resize(sampled, (w, h), interpolation=cv2.INTER_AREA)
    if blur_sigma > 0:
        sampled = cv2.GaussianBlur(sampled, (0, 0), blur_sigma)
    if noise_sigma > 0:
        gen = rng if rng is not None else np.random.default_rng()
        sampled = sampled + gen.normal(0.0, noise_sigma, sampled.shape)
    return np.clip(np.round(sampled), 0, 255).astype(np.uint8)


def project_board(
    board: Board | PlanarTarget, camera: Camera, pose: BoardPose, points: np.ndarray | None = None
) -> np.ndarray:
    """Pixels ``(n, 2)`` of board points (default: the board's corners) for a board pose."""
    pts = board.object_points() if points is None else np.asarray(points, dtype=float)
    cam = pose.transform(pts)
    uv = camera.to_pixels(cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2])
    return np.where((cam[:, 2] > 0)[:, None], uv, np.nan)


def board_visible(
    board: Board,
    camera: Camera,
    pose: BoardPose,
    margin_px: float = 10.0,
    max_obliquity_deg: float = 75.0,
) -> bool:
    """True if the whole printed board lies in the image and faces the camera.

    Parameters
    ----------
    board : Checkerboard or CharucoBoard
        The board.
    camera : Camera
        The camera (pose ignored).
    pose : BoardPose
        Board-to-camera pose.
    margin_px : float
        Smallest distance (px) of the board's outline from the image border.
    max_obliquity_deg : float
        Largest angle between the board normal and the line of sight.
    """
    outline = board.texture(pixels_per_square=8).outline()
    # Sample the outline densely: distortion bends straight edges.
    dense = np.concatenate(
        [np.linspace(outline[i], outline[(i + 1) % 4], 16, endpoint=False) for i in range(4)]
    )
    cam = pose.transform(dense)
    if np.any(cam[:, 2] <= 1e-6):
        return False
    centre = pose.transform(np.mean(outline, axis=0, keepdims=True))[0]
    normal = pose.rotation[:, 2]
    cos = float(normal @ centre) / float(np.linalg.norm(centre))
    if cos <= np.cos(np.radians(max_obliquity_deg)):
        return False
    uv = project_board(board, camera, pose, dense)
    w, h = camera.image_size
    inside = (
        np.all(np.isfinite(uv))
        and np.all(uv[:, 0] >= margin_px)
        and np.all(uv[:, 0] <= w - 1 - margin_px)
        and np.all(uv[:, 1] >= margin_px)
        and np.all(uv[:, 1] <= h - 1 - margin_px)
    )
    if not inside:
        return False
    # The rays through the outline must be valid (inside the lens's image circle).
    _, valid = undistort(camera, uv)
    return bool(np.all(valid))


def random_board_poses(
    board: Board,
    camera: Camera,
    n: int,
    rng: np.random.Generator,
    *,
    fill: tuple[float, float] = (0.35, 0.7),
    tilt_deg: tuple[float, float] = (15.0, 45.0),
    roll_deg: float = 20.0,
    margin_px: float = 10.0,
    max_tries: int = 10_000,
) -> list[BoardPose]:
    """Random board poses fully visible in a camera, varied enough for calibration.

    Parameters
    ----------
    board : Checkerboard or CharucoBoard
        The board.
    camera : Camera
        The camera (pose ignored).
    n : int
        Number of poses.
    rng : numpy.random.Generator
        Random source.
    fill : tuple of float
        Range of the board's apparent width as a fraction of the image width (sets the
        distance).
    tilt_deg : tuple of float
        Range of the angle between the board normal and the optical axis, about a random
        axis in the board plane.
    roll_deg : float
        Largest rotation of the board about its normal.
    margin_px : float
        Smallest distance (px) of the board from the image border.
    max_tries : int
        Give up after this many rejected samples.

    Returns
    -------
    list of BoardPose
        Board-to-camera poses.

    Raises
    ------
    CalibrationError
        If not enough visible poses were found (board too big for the image, say).
    """
    outline = board.texture(pixels_per_square=8).outline()
    centre_board = np.mean(outline, axis=0)
    width_m = float(np.ptp(outline[:, 0]))
    w, h = camera.image_size
    k = camera.matrix
    poses: list[BoardPose] = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > max_tries:
            raise CalibrationError(
                f"found only {len(poses)} of {n} board poses fully visible in the "
                f"{w}x{h} image; make the board smaller or the fill range smaller"
            )
        frac = rng.uniform(*fill)
        distance = k[0, 0] * width_m / (frac * w)
        phi = rng.uniform(0, 2 * np.pi)
        tilt = np.radians(rng.uniform(*tilt_deg))
        roll = np.radians(rng.uniform(-roll_deg, roll_deg))
        rot = rotation_about([np.cos(phi), np.sin(phi), 0.0], tilt) @ rotation_about(
            [0.0, 0.0, 1.0], roll
        )
        target = np.array([rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h])
        ray, ok = undistort(camera, target)
        if not ok:
            continue
        direction = np.append(ray, 1.0)
        direction /= np.linalg.norm(direction)
        centre_cam = distance * direction
        t = centre_cam - rot @ centre_board
        pose = BoardPose(rot, t)
        if board_visible(board, camera, pose, margin_px):
            poses.append(pose)
    return poses


def board_in_camera(camera: Camera, world_pose: BoardPose) -> BoardPose:
    """Board-to-camera pose of a board placed in the world (``camera``'s pose used)."""
    return BoardPose(
        camera.rotation @ world_pose.rotation,
        camera.rotation @ world_pose.translation + camera.translation,
    )


def synthetic_rig(
    n_cameras: int = 4,
    *,
    model: CameraModel = "pinhole",
    image_size: tuple[int, int] = (640, 480),
    focal: float = 600.0,
    distortion: np.ndarray | None = None,
    radius: float = 1.6,
    spread_deg: float = 100.0,
    heights: tuple[float, float] = (0.3, 0.9),
    target: np.ndarray | None = None,
    rng: np.random.Generator | None = None,
) -> CameraRig:
    """Cameras on an arc around a point, all looking at it (world frame z up, metres).

    Parameters
    ----------
    n_cameras : int
        Number of cameras, named ``cam1``, ``cam2``, ...
    model : {"pinhole", "fisheye"}
        Lens model of all cameras.
    image_size : tuple of int
        ``(width, height)``.
    focal : float
        Focal length (px); each camera gets a slightly different one.
    distortion : numpy.ndarray, optional
        Distortion coefficients (default: a mild barrel distortion for the model).
    radius : float
        Horizontal distance of the cameras from the target (m).
    spread_deg : float
        Angle of the arc the cameras are spread over.
    heights : tuple of float
        Range of camera heights (m).
    target : numpy.ndarray, optional
        Point the cameras look at (default ``(0, 0, 0.5)``).
    rng : numpy.random.Generator, optional
        Random source for small variations.

    Returns
    -------
    CameraRig
        The cameras, with poses in the world frame.
    """
    gen = rng if rng is not None else np.random.default_rng(0)
    target = np.array([0.0, 0.0, 0.5]) if target is None else np.asarray(target, dtype=float)
    if distortion is None:
        distortion = (
            np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
            if model == "pinhole"
            else np.array([0.03, -0.01, 0.002, -0.0005])
        )
    w, h = image_size
    cameras = []
    angles = np.radians(np.linspace(-spread_deg / 2, spread_deg / 2, n_cameras))
    for i, a in enumerate(angles):
        z = np.interp(i % 2, [0, 1], heights) + gen.uniform(-0.05, 0.05)
        centre = np.array([radius * np.sin(a), -radius * np.cos(a), z])
        aim = target + gen.uniform(-0.05, 0.05, 3)
        rot = look_at(centre, aim)
        f = focal * gen.uniform(0.97, 1.03)
        k = np.array(
            [
                [f, 0, w / 2 + gen.uniform(-8, 8)],
                [0, f * gen.uniform(0.998, 1.002), h / 2],
                [0, 0, 1],
            ]
        )
        k[1, 2] += gen.uniform(-8, 8)
        cameras.append(Camera(f"cam{i + 1}", model, k, distortion, rot, -rot @ centre, image_size))
    return CameraRig(cameras)


def random_world_board_poses(
    board: Board,
    rig: CameraRig,
    n: int,
    rng: np.random.Generator,
    *,
    centre: np.ndarray | None = None,
    jitter: float = 0.15,
    tilt_deg: float = 30.0,
    roll_deg: float = 20.0,
    min_cameras: int = 2,
    max_obliquity_deg: float = 60.0,
    max_tries: int = 20_000,
) -> list[BoardPose]:
    """Board poses in the world, each fully seen by at least ``min_cameras`` cameras.

    Each board faces a randomly chosen camera of the rig, turned by up to ``tilt_deg``
    about a random axis and ``roll_deg`` about its normal, so that different frames are
    seen by different subsets of cameras.

    Returns
    -------
    list of BoardPose
        Board-to-world poses.
    """
    centre = np.array([0.0, 0.0, 0.5]) if centre is None else np.asarray(centre, dtype=float)
    outline = board.texture(pixels_per_square=8).outline()
    mid = np.mean(outline, axis=0)
    poses: list[BoardPose] = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > max_tries:
            raise CalibrationError(
                f"found only {len(poses)} of {n} board poses seen by {min_cameras} cameras"
            )
        position = centre + rng.uniform(-jitter, jitter, 3)
        facing = rig.cameras[int(rng.integers(len(rig)))].center
        # The board's z axis points into the board, away from the camera it faces.
        base = look_at(facing, position).T  # columns: camera axes in the world
        phi = rng.uniform(0, 2 * np.pi)
        tilt = np.radians(rng.uniform(0, tilt_deg))
        roll = np.radians(rng.uniform(-roll_deg, roll_deg))
        rot = (
            base
            @ rotation_about([np.cos(phi), np.sin(phi), 0.0], tilt)
            @ rotation_about([0.0, 0.0, 1.0], roll)
        )
        pose = BoardPose(rot, position - rot @ mid)
        seen = sum(
            board_visible(
                board, cam, board_in_camera(cam, pose), max_obliquity_deg=max_obliquity_deg
            )
            for cam in rig.cameras
        )
        if seen >= min_cameras:
            poses.append(pose)
    return poses

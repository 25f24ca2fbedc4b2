"""Report of a calibrated rig: camera layout, per-camera reprojection figures and tables.

The board observations kept next to the rig (:func:`wildmotion.io.targets.read_observations`)
are reprojected with the rig, each frame's board pose re-fitted to all cameras at once, so
the errors show how well the cameras agree. The camera layout (:func:`plot_camera_layout`)
needs the rig only. Figures are drawn without pyplot.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon

from wildmotion.calibration.extrinsics import reprojection_residuals
from wildmotion.errors import CalibrationError
from wildmotion.model.cameras import Camera, CameraRig, undistort
from wildmotion.model.targets import Observations

#: File name of the camera layout figure in a report folder.
LAYOUT_FILE = "camera_layout.png"
#: Cameras whose optical axis is steeper than this (deg below or above the horizon) get no
#: field-of-view wedge in the top view: their horizontal field of view is meaningless there.
MAX_WEDGE_TILT_DEG = 75.0


def camera_stats(norms: np.ndarray) -> dict[str, float]:
    """Summary of residual norms (px): count, RMS, median, 95th percentile, maximum."""
    n = np.asarray(norms, dtype=float)
    n = n[np.isfinite(n)]
    if n.size == 0:
        nan = float("nan")
        return {"points": 0.0, "rms": nan, "median": nan, "p95": nan, "max": nan}
    return {
        "points": float(n.size),
        "rms": float(np.sqrt(np.mean(n**2))),
        "median": float(np.median(n)),
        "p95": float(np.percentile(n, 95)),
        "max": float(n.max()),
    }


def camera_figure(
    name: str,
    image_size: tuple[int, int],
    image_points: np.ndarray,
    residuals: np.ndarray,
    frames: np.ndarray,
) -> Figure:
    """Figure of one camera's reprojection errors.

    Panels: residual vectors where the points were seen (magnified), a histogram of the
    error norms, and the RMS error per frame.

    Parameters
    ----------
    name : str
        Camera name (title).
    image_size : tuple of int
        ``(width, height)``.
    image_points : numpy.ndarray
        ``(n, 2)`` detected pixels.
    residuals : numpy.ndarray
        ``(n, 2)`` reprojected minus detected (px).
    frames : numpy.ndarray
        ``(n,)`` frame names.

    Returns
    -------
    matplotlib.figure.Figure
        The figure.
    """
    norms = np.linalg.norm(residuals, axis=1)
    ok = np.isfinite(norms)
    stats = camera_stats(norms)
    fig = Figure(figsize=(15, 4.6), layout="constrained")
    ax_img, ax_hist, ax_frames = fig.subplots(1, 3, width_ratios=[1.4, 1, 1.4])
    w, h = image_size
    gain = 0.03 * w / max(stats["p95"], 1e-3) if ok.any() else 1.0
    if ok.any():
        sc = ax_img.scatter(
            image_points[ok, 0], image_points[ok, 1], c=norms[ok], s=4, cmap="viridis"
        )
        ax_img.quiver(
            image_points[ok, 0],
            image_points[ok, 1],
            residuals[ok, 0] * gain,
            residuals[ok, 1] * gain,
            norms[ok],
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.002,
            cmap="viridis",
        )
        fig.colorbar(sc, ax=ax_img, label="error (px)")
        ax_hist.hist(norms[ok], bins=40, color="tab:blue")
        ax_hist.axvline(stats["median"], color="k", ls="--", label=f"median {stats['median']:.2f}")
        ax_hist.axvline(stats["p95"], color="tab:red", ls=":", label=f"95% {stats['p95']:.2f}")
        ax_hist.legend()
    ax_img.set_xlim(0, w)
    ax_img.set_ylim(h, 0)
    ax_img.set_aspect("equal")
    ax_img.set_title(f"{name}: residuals x{gain:.0f}")
    ax_img.set_xlabel("u (px)")
    ax_img.set_ylabel("v (px)")
    ax_hist.set_title(f"RMS {stats['rms']:.3f} px over {int(stats['points'])} points")
    ax_hist.set_xlabel("reprojection error (px)")
    ax_hist.set_ylabel("points")
    names = sorted(set(frames[ok].tolist()))
    rms = [float(np.sqrt(np.mean(norms[ok & (frames == f)] ** 2))) for f in names]
    ax_frames.bar(range(len(names)), rms, color="tab:blue")
    ax_frames.set_xticks(range(len(names)))
    ax_frames.set_xticklabels(names, rotation=90, fontsize=6)
    ax_frames.set_ylabel("RMS error (px)")
    ax_frames.set_title("per frame")
    return fig


def optical_axis(camera: Camera) -> np.ndarray:
    """Unit viewing direction (optical axis, camera +z) of a camera in world coordinates."""
    return camera.rotation[2] / np.linalg.norm(camera.rotation[2])


def horizontal_fov_rays(camera: Camera, n: int = 25) -> np.ndarray:
    """World directions ``(n, 3)`` through the middle image row, left edge to right edge.

    Pixels are undistorted with the camera's lens model, so fisheye cameras get their wide
    field of view.
    """
    w, h = camera.image_size
    uv = np.stack([np.linspace(0.0, w, n), np.full(n, h / 2.0)], axis=1)
    xy, _ = undistort(camera, uv)
    rays_cam = np.column_stack([xy, np.ones(n)])
    rays = rays_cam @ camera.rotation  # R^T applied to each row
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def keypoint_centroid_track(ds: xr.Dataset) -> np.ndarray:
    """Mean of the finite keypoint positions per frame, ``(n_frames, 3)`` (m); NaN if none.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate with ``position`` (frame, keypoint, space).

    Returns
    -------
    numpy.ndarray
        The animal's path.

    Raises
    ------
    CalibrationError
        If the dataset has no ``position`` variable.
    """
    if "position" not in ds.data_vars:
        raise CalibrationError("the estimate has no 'position' variable (frame, keypoint, space)")
    pos = ds["position"].transpose("frame", "keypoint", "space").to_numpy().astype(float)
    ok = np.all(np.isfinite(pos), axis=2)
    count = ok.sum(axis=1)
    total = np.where(ok[..., None], pos, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count[:, None] > 0, total / count[:, None], np.nan)


def plot_camera_layout(
    rig: CameraRig,
    ax: Axes | None = None,
    path_xyz: np.ndarray | None = None,
    fov: bool = True,
    origin: bool = True,
) -> Figure:
    """Top view of a rig: camera centres, viewing directions and fields of view (m).

    Each camera is a dot at its centre, labelled with its name and height, and an arrow
    along its optical axis projected onto the ground (x-y) plane: the arrow is shorter the
    more steeply the camera looks down or up. The wedge spans the horizontal field of view
    (rays through the middle image row), drawn out to the scene centre; cameras steeper than
    :data:`MAX_WEDGE_TILT_DEG` get none.

    Parameters
    ----------
    rig : CameraRig
        The cameras (world frame, z up, metres).
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; default a new figure.
    path_xyz : numpy.ndarray, optional
        ``(n, 3)`` path of the animal (e.g. :func:`keypoint_centroid_track`), drawn with its
        start; rows with NaN are skipped.
    fov : bool
        Draw the field-of-view wedges.
    origin : bool
        Mark the world origin.

    Returns
    -------
    matplotlib.figure.Figure
        The figure holding ``ax``. The arrows are one quiver with gid ``"viewing_direction"``
        (offsets: centres; ``U, V``: x-y of the optical axis times the arrow length).
    """
    if ax is None:
        fig = Figure(figsize=(8, 7), layout="constrained")
        ax = fig.add_subplot()
    fig = ax.get_figure()
    centres = np.array([c.center for c in rig.cameras]).reshape(-1, 3)
    axes3 = np.array([optical_axis(c) for c in rig.cameras]).reshape(-1, 3)
    path = None
    if path_xyz is not None:
        path = np.asarray(path_xyz, dtype=float).reshape(-1, 3)
        path = path[np.all(np.isfinite(path), axis=1)]
        if len(path) == 0:
            path = None
    extent_pts = [centres[:, :2]]
    if path is not None:
        extent_pts.append(path[:, :2])
    if origin:
        extent_pts.append(np.zeros((1, 2)))
    pts = np.concatenate(extent_pts)
    span = float(max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1e-3)) if len(pts) else 1.0
    arrow = 0.15 * span
    scene = path[:, :2].mean(axis=0) if path is not None else centres[:, :2].mean(axis=0)
    colours = [f"C{i % 10}" for i in range(len(rig))]
    handles: list = [
        Line2D([], [], ls="", marker="o", color="0.3", label="camera centre (name, height z)"),
        Line2D(
            [],
            [],
            ls="",
            marker=r"$\rightarrow$",
            ms=14,
            color="0.3",
            label="viewing direction (optical axis, top view)",
        ),
    ]
    if fov:
        wedge_drawn = False
        for cam, centre, axis, colour in zip(rig.cameras, centres, axes3, colours, strict=True):
            tilt = np.degrees(np.arcsin(np.clip(abs(axis[2]), 0.0, 1.0)))
            if tilt > MAX_WEDGE_TILT_DEG:
                continue
            rays = horizontal_fov_rays(cam)[:, :2]
            norms = np.linalg.norm(rays, axis=1)
            rays = rays[norms > 1e-6] / norms[norms > 1e-6, None]
            reach = max(float(np.linalg.norm(scene - centre[:2])), arrow)
            corners = np.vstack([centre[:2], centre[:2] + reach * rays])
            ax.add_patch(
                Polygon(
                    corners, closed=True, facecolor=colour, edgecolor=colour, alpha=0.12, lw=0.8
                )
            )
            wedge_drawn = True
        if wedge_drawn:
            handles.append(Patch(facecolor="0.5", alpha=0.25, label="horizontal field of view"))
    ax.scatter(centres[:, 0], centres[:, 1], c=colours, s=40, zorder=4, edgecolors="k", lw=0.5)
    quiver = ax.quiver(
        centres[:, 0],
        centres[:, 1],
        arrow * axes3[:, 0],
        arrow * axes3[:, 1],
        color=colours,
        angles="xy",
        scale_units="xy",
        scale=1.0,
        width=0.004,
        zorder=5,
    )
    quiver.set_gid("viewing_direction")
    for i, (cam, centre, colour) in enumerate(zip(rig.cameras, centres, colours, strict=True)):
        # a camera with a close neighbour to its right is labelled on its left
        gaps = centres[:, :2] - centre[:2]
        near = (np.linalg.norm(gaps, axis=1) < 0.08 * span) & (np.arange(len(rig)) != i)
        left = bool(np.any(near & (gaps[:, 0] > 0)))
        ax.annotate(
            f"{cam.name}\nz {centre[2]:.2f} m",
            centre[:2],
            xytext=(-6 if left else 6, 6),
            textcoords="offset points",
            ha="right" if left else "left",
            fontsize=8,
            color=colour,
            zorder=6,
        )
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], color="k", lw=1.5, zorder=3)
        ax.plot(*path[0, :2], ls="", marker="o", mfc="w", mec="k", zorder=3)
        handles.append(Line2D([], [], color="k", lw=1.5, label="animal path (keypoint centroid)"))
        handles.append(Line2D([], [], ls="", marker="o", mfc="w", mec="k", label="path start"))
    if origin:
        ax.plot(0.0, 0.0, ls="", marker="+", ms=12, mew=1.5, color="k", zorder=3)
        handles.append(
            Line2D([], [], ls="", marker="+", ms=10, mew=1.5, color="k", label="world origin")
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.08)
    ax.grid(True, color="0.9", lw=0.6)
    ax.set_axisbelow(True)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Camera layout, top view ({len(rig)} cameras)")
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.9)
    return fig


def write_camera_layout(rig: CameraRig, out_dir: Path, path_xyz: np.ndarray | None = None) -> Path:
    """Write :func:`plot_camera_layout` as ``<out_dir>/camera_layout.png``.

    Parameters
    ----------
    rig : CameraRig
        The rig.
    out_dir : pathlib.Path
        Output folder (created).
    path_xyz : numpy.ndarray, optional
        ``(n, 3)`` path of the animal (m).

    Returns
    -------
    pathlib.Path
        The file written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / LAYOUT_FILE
    plot_camera_layout(rig, path_xyz=path_xyz).savefig(out, dpi=130)
    return out


def write_calibration_report(
    rig: CameraRig,
    observations: Observations | None,
    out_dir: Path,
    path_xyz: np.ndarray | None = None,
) -> dict[str, dict[str, float]]:
    """Write the camera layout and per-camera reprojection figures and tables of a calibration.

    With board observations the report has the board figures and tables; without (a rig
    from another tool, say), only the camera layout.

    Parameters
    ----------
    rig : CameraRig
        The calibrated rig.
    observations : Observations or None
        Board observations of its calibration; ``None``: the camera layout only.
    out_dir : pathlib.Path
        Output folder (created): ``camera_layout.png`` (:func:`plot_camera_layout`) and,
        with observations, ``<camera>_reprojection.png`` for each camera, ``summary.csv``
        (per-camera statistics) and ``residuals.csv`` (every point).
    path_xyz : numpy.ndarray, optional
        ``(n, 3)`` path of the animal (m), drawn in the camera layout.

    Returns
    -------
    dict of str to dict
        Statistics of each camera (see :func:`camera_stats`); empty without observations.

    Raises
    ------
    CalibrationError
        If the observations name no camera of the rig.
    """
    out_dir = Path(out_dir)
    if observations is None:
        write_camera_layout(rig, out_dir, path_xyz)
        return {}
    cams = [n for n in rig.names if np.any(observations.camera == n)]
    if not cams:
        raise CalibrationError(
            f"the observations name cameras {sorted(set(observations.camera.tolist()))}, none "
            f"of which is in the rig {rig.names}"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    write_camera_layout(rig, out_dir, path_xyz)
    residuals = reprojection_residuals(rig, observations)
    norms = np.linalg.norm(residuals, axis=1)
    summary: dict[str, dict[str, float]] = {}
    for name in cams:
        sel = observations.camera == name
        summary[name] = camera_stats(norms[sel])
        fig = camera_figure(
            name,
            rig[name].image_size,
            observations.image_points[sel],
            residuals[sel],
            observations.frame[sel],
        )
        fig.savefig(out_dir / f"{name}_reprojection.png", dpi=110)
    with (out_dir / "summary.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["camera", "points", "rms_px", "median_px", "p95_px", "max_px"])
        for name, s in summary.items():
            writer.writerow(
                [name, int(s["points"])] + [f"{s[k]:.4f}" for k in ("rms", "median", "p95", "max")]
            )
    with (out_dir / "residuals.csv").open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["camera", "frame", "point", "u", "v", "du", "dv"])
        for i in range(len(observations)):
            writer.writerow(
                [observations.camera[i], observations.frame[i], int(observations.point[i])]
                + [f"{x:.4f}" for x in (*observations.image_points[i], *residuals[i])]
            )
    return summary

"""Reprojection-error report of a calibrated rig: per-camera figures and tables.

The board observations kept next to the rig (:mod:`wildmotion.calibration.observations`)
are reprojected with the rig, each frame's board pose re-fitted to all cameras at once, so
the errors show how well the cameras agree. Figures are drawn without pyplot.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from wildmotion.calibration.errors import CalibrationError
from wildmotion.calibration.extrinsics import reprojection_residuals
from wildmotion.calibration.observations import Observations
from wildmotion.cameras import CameraRig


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


def write_report(
    rig: CameraRig, observations: Observations, out_dir: Path
) -> dict[str, dict[str, float]]:
    """Write per-camera reprojection figures and tables of a calibration.

    Parameters
    ----------
    rig : CameraRig
        The calibrated rig.
    observations : Observations
        Board observations of its calibration.
    out_dir : pathlib.Path
        Output folder (created): ``<camera>_reprojection.png`` for each camera,
        ``summary.csv`` (per-camera statistics) and ``residuals.csv`` (every point).

    Returns
    -------
    dict of str to dict
        Statistics of each camera (see :func:`camera_stats`).

    Raises
    ------
    CalibrationError
        If the observations name no camera of the rig.
    """
    out_dir = Path(out_dir)
    cams = [n for n in rig.names if np.any(observations.camera == n)]
    if not cams:
        raise CalibrationError(
            f"the observations name cameras {sorted(set(observations.camera.tolist()))}, none "
            f"of which is in the rig {rig.names}"
        )
    out_dir.mkdir(parents=True, exist_ok=True)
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

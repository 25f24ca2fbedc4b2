"""Publication figures of an estimate: GRF, joint kinetics, stick figures and reprojection.

Every plotting function takes an estimate dataset (the ``estimate.nc`` layout, see
:mod:`wildmotion.model.estimate`) and returns a :class:`matplotlib.figure.Figure` built without
pyplot, so no global state is touched and no display is needed; :func:`write_report` saves all
the figures that apply to an estimate.

Time axes are in milliseconds (from the dataset's ``time`` coordinate, s), or in camera-1 frames
where the frame rate is unknown. Forces are in N in the world frame (z up), joint angles in
degrees and joint torques in N m.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr
from matplotlib import colors as mcolors
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from wildmotion.io.files import atomic_write
from wildmotion.model.detections import used_detections, view_errors
from wildmotion.model.estimate import (
    body_weight,
    foot_title,
    frame_rate,
    joint_limits,
    joint_panels,
    joint_positive,
    likelihood_threshold,
    require_variables,
    rig_from_estimate,
    segments,
)

_FZ_COLOUR = "tab:blue"
_FX_COLOUR = "tab:orange"
_LEFT_COLOUR = "tab:blue"
_RIGHT_COLOUR = "tab:red"
_MIDLINE_COLOUR = "0.25"
_USED_COLOUR = "tab:green"
_REJECTED_COLOUR = "tab:purple"
_CONTACT_COLOUR = "0.88"
_GRF_COLOUR = "0.1"
_PLATE_CONTACT_COLOUR = "0.1"
_FIT_CONTACT_COLOUR = "0.55"
_PNG_DPI = 200
#: Height of the plate-contact bar along the bottom of a GRF panel (fraction of the axes).
_PLATE_BAR_HEIGHT = 0.035
_PLATE_CONTACT_GID = "plate-contact"
_FIT_CONTACT_GID = "fit-contact"
#: Legend entry of the shaded contact windows the fit used.
_FIT_CONTACT_LABEL = "contact windows (fit)"


class _TimeAxis:
    """Map camera-1 frame numbers to the plotted time (ms, or frames without a frame rate)."""

    def __init__(self, ds: xr.Dataset) -> None:
        frames = np.asarray(ds["frame"].to_numpy(), dtype=float)
        self.frame0 = float(frames[0]) if frames.size else 0.0
        fps = frame_rate(ds)
        self.fps = fps
        if fps is None:
            self.t0 = 0.0
            self.label = "Frame (camera 1)"
        else:
            if "time" in ds.coords and ds["time"].size:
                self.t0 = float(ds["time"].to_numpy()[0])
            else:
                self.t0 = self.frame0 / fps
            self.label = "Time (ms)"

    def __call__(self, frames: np.ndarray | float) -> np.ndarray:
        f = np.asarray(frames, dtype=float)
        if self.fps is None:
            return f
        return (self.t0 + (f - self.frame0) / self.fps) * 1e3

    @property
    def frame_width(self) -> float:
        """Width of one frame on the plotted axis."""
        return 1.0 if self.fps is None else 1e3 / self.fps


def _describe(ds: xr.Dataset) -> str:
    """``"<trial> (<method>)"`` for figure titles, from whatever attributes exist."""
    trial = str(ds.attrs.get("trial", "") or "").strip()
    method = str(ds.attrs.get("method", "") or "").strip()
    if trial and method:
        return f"{trial} ({method})"
    return trial or method or "estimate"


def _require(ds: xr.Dataset, *names: str) -> None:
    """Raise a clear error if a variable the figure needs is missing."""
    require_variables(ds, *names, purpose="cannot draw this figure")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``(start, end)``, both inclusive, of the runs of true values of ``mask``."""
    m = np.nan_to_num(np.asarray(mask, dtype=float)) > 0.5
    edges = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _contact_runs(ds: xr.Dataset, foot: str) -> list[tuple[int, int]]:
    """Contact windows of ``foot`` as frame numbers ``(first, last)``; empty if unknown."""
    mask = _foot_contact(ds, foot)
    if mask is None:
        return []
    frames = ds["frame"].to_numpy()
    return [(int(frames[a]), int(frames[b])) for a, b in _runs(mask)]


def _shade_contacts(ax: Axes, windows: Sequence[tuple[int, int]], tx: _TimeAxis) -> None:
    """Shade contact windows (each frame covers half a frame either side of its instant)."""
    half = 0.5 * tx.frame_width
    for first, last in windows:
        ax.axvspan(
            float(tx(first)) - half,
            float(tx(last)) + half,
            color=_CONTACT_COLOUR,
            lw=0,
            zorder=0,
        )


def _plate_windows(plates: xr.DataArray | None) -> dict[str, list[tuple[int, int]]]:
    """Each foot's contact windows on ``plates`` (frames with ``Fz > 0``), as frame numbers.

    :func:`wildmotion.io.forceplates.plate_contacts` of the plates; empty without plates.
    """
    from wildmotion.io.forceplates import plate_contacts

    out: dict[str, list[tuple[int, int]]] = {}
    if plates is None:
        return out
    for pc in plate_contacts(plates):
        out.setdefault(pc.foot, []).append((pc.start, pc.end))
    return out


def _reference_contact_label(reference_label: str) -> str:
    """Legend entry of the reference's own contact windows (``"plate contact"`` for plates)."""
    return "plate contact" if "plate" in reference_label else f"{reference_label} contact"


def _mark_plate_contacts(ax: Axes, windows: Sequence[tuple[int, int]], tx: _TimeAxis) -> None:
    """A thin bar along the bottom of ``ax`` over each of the reference's contact windows."""
    half = 0.5 * tx.frame_width
    for first, last in windows:
        left = float(tx(first)) - half
        ax.add_patch(
            Rectangle(
                (left, 0.0),
                float(tx(last)) + half - left,
                _PLATE_BAR_HEIGHT,
                transform=ax.get_xaxis_transform(),
                facecolor=_PLATE_CONTACT_COLOUR,
                lw=0,
                zorder=6,
                gid=_PLATE_CONTACT_GID,
            )
        )


def _foot_contact(ds: xr.Dataset, foot: str) -> np.ndarray | None:
    """``(frame,)`` bool: where ``foot`` may carry load (``contact``); None where unknown."""
    if "contact" not in ds.data_vars or foot not in ds["contact"].coords["foot"].values:
        return None
    return np.nan_to_num(ds["contact"].sel(foot=foot).transpose("frame").to_numpy()) > 0


def _prior_where_used(
    y: np.ndarray, in_contact: np.ndarray | None, sd: np.ndarray | None
) -> np.ndarray:
    """A prior profile where it says something, NaN elsewhere.

    That is in the fit's contact windows (outside them the force is fixed at zero) and, for a
    prior with an sd, where it has one (the learned prior leaves a stance cut by the trial
    free: its profile's zeros there are no expectation).
    """
    shown = np.ones(y.shape, bool) if in_contact is None else in_contact.copy()
    if sd is not None:
        shown &= np.isfinite(sd)
    return np.where(shown, y, np.nan)


def _darker(colour: str) -> tuple[float, float, float]:
    """``colour`` darkened, for the prior's dotted line drawn over the estimate's solid one."""
    r, g, b = mcolors.to_rgb(colour)
    return 0.55 * r, 0.55 * g, 0.55 * b


def _prior_label(ds: xr.Dataset) -> str:
    """Legend entry of ``grf_prior``: what the dotted profile is, by the estimate's method."""
    method = str(ds.attrs.get("method", "") or "")
    return {"kfte-measured": "measured input", "kfte-learned": "learned prior mean"}.get(
        method, "prior profile"
    )


def _plates_in_range(force_plates: xr.DataArray | None, ds: xr.Dataset) -> xr.DataArray | None:
    """The force-plate samples within the estimate's frames, or None."""
    if force_plates is None:
        return None
    for dim in ("frame", "foot", "space"):
        if dim not in force_plates.dims:
            raise ValueError(
                f"force_plates must have dims (frame, foot, space); got {force_plates.dims}"
            )
    frames = ds["frame"].to_numpy()
    plate_frames = force_plates["frame"].to_numpy()
    keep = (plate_frames >= frames.min()) & (plate_frames <= frames.max())
    plates = force_plates.isel(frame=np.flatnonzero(keep)).sortby("frame")
    return plates if plates.sizes["frame"] else None


def _grid(n: int, max_cols: int) -> tuple[int, int]:
    """Rows and columns of a near-square grid for ``n`` panels."""
    ncols = max(1, min(n, max_cols, math.ceil(math.sqrt(n))))
    return math.ceil(n / ncols), ncols


def _drop_unused(fig: Figure, axes: np.ndarray, n_used: int) -> list[Axes]:
    """Remove the grid cells beyond the first ``n_used``; return the used axes."""
    flat = list(axes.ravel())
    for ax in flat[n_used:]:
        fig.delaxes(ax)
    return flat[:n_used]


def _component(force: xr.DataArray, comp: str, heading: Sequence[float] | None) -> np.ndarray:
    """``z``, or the fore-aft force along ``heading`` ``(hx, hy)`` (world x if ``None``).

    A missing world-y value (a plate without that channel) counts as 0.
    """
    if comp == "z" or heading is None:
        return force.sel(space="z" if comp == "z" else "x").to_numpy()
    hx, hy = (float(v) for v in heading)
    fx, fy = (force.sel(space=a).to_numpy() for a in ("x", "y"))
    return hx * fx + hy * np.where(np.isfinite(fy), fy, 0.0)


#: Half-width of the uncertainty bands drawn around an estimate, in its standard deviations.
BAND_SD = 2.0
_BAND_ALPHA = 0.22
_BAND_GID = "sd-band"


def _component_sd(sd: xr.DataArray, comp: str, heading: Sequence[float] | None) -> np.ndarray:
    """The sd of :func:`_component` of a force with per-axis sd ``sd`` (axes independent)."""
    if comp == "z" or heading is None:
        return sd.sel(space="z" if comp == "z" else "x").to_numpy()
    hx, hy = (float(v) for v in heading)
    sx, sy = (sd.sel(space=a).to_numpy() for a in ("x", "y"))
    return np.sqrt((hx * sx) ** 2 + (hy * sy) ** 2)


def _fill_sd_band(
    ax: Axes, x: np.ndarray, y: np.ndarray, sd: np.ndarray | None, **style: Any
) -> bool:
    """Fill ``y +- BAND_SD sd`` where both are finite; returns whether anything was drawn."""
    if sd is None:
        return False
    ok = np.isfinite(y) & np.isfinite(sd)
    if not ok.any():
        return False
    ax.fill_between(x, y - BAND_SD * sd, y + BAND_SD * sd, where=ok, **style)
    return True


def _band(ax: Axes, x: np.ndarray, y: np.ndarray, sd: np.ndarray | None, colour: str) -> bool:
    """Shade the estimate's ``y +- BAND_SD sd``; returns whether anything was drawn."""
    style = {"color": colour, "alpha": _BAND_ALPHA, "lw": 0, "zorder": 3, "gid": _BAND_GID}
    return _fill_sd_band(ax, x, y, sd, **style)


def _band_handle() -> Patch:
    return Patch(color="0.3", alpha=_BAND_ALPHA + 0.1, label=f"estimate +-{BAND_SD:g} sd")


_PRIOR_BAND_ALPHA = 0.10
_PRIOR_BAND_HATCH = "////"
_PRIOR_BAND_GID = "prior-band"
_PRIOR_BAND_LABEL = f"prior +-{BAND_SD:g} sd"


def _prior_component_sd(sd: xr.DataArray, comp: str, heading: Sequence[float] | None) -> np.ndarray:
    """The sd of :func:`_component` of the prior, from ``grf_prior_sd`` (world axes).

    The prior's world ``x`` / ``y`` sd are the projections ``|hx| s``, ``|hy| s`` of its one
    fore-aft sd ``s`` (:class:`~wildmotion.estimation.kfte.KfteResult`), so the fore-aft sd is
    ``|hx| sd_x + |hy| sd_y`` (exactly ``s``); a NaN axis counts as 0 where the other has one.
    """
    if comp == "z" or heading is None:
        return sd.sel(space="z" if comp == "z" else "x").to_numpy()
    hx, hy = (abs(float(v)) for v in heading)
    sx, sy = (sd.sel(space=a).to_numpy() for a in ("x", "y"))
    value = hx * np.nan_to_num(sx) + hy * np.nan_to_num(sy)
    return np.where(np.isfinite(sx) | np.isfinite(sy), value, np.nan)


def _prior_band(
    ax: Axes,
    x: np.ndarray,
    y: np.ndarray,
    sd: np.ndarray | None,
    colour: str,
    label: str | None = None,
) -> bool:
    """Hatch the prior's ``y +- BAND_SD sd``; returns whether anything was drawn."""
    return _fill_sd_band(
        ax,
        x,
        y,
        sd,
        facecolor=mcolors.to_rgba(colour, _PRIOR_BAND_ALPHA),
        edgecolor=mcolors.to_rgba(colour, 0.45),
        hatch=_PRIOR_BAND_HATCH,
        lw=0,
        zorder=1.5,
        gid=_PRIOR_BAND_GID,
        label=label,
    )


def _prior_band_handle() -> Patch:
    return Patch(
        facecolor=mcolors.to_rgba("0.3", _PRIOR_BAND_ALPHA + 0.05),
        edgecolor=mcolors.to_rgba("0.3", 0.5),
        hatch=_PRIOR_BAND_HATCH,
        lw=0,
        label=_PRIOR_BAND_LABEL,
    )


def plot_grf(
    ds: xr.Dataset, force_plates: xr.DataArray | None = None, reference_label: str = "force plate"
) -> Figure:
    """Estimated ground reaction forces per foot, with force plates and prior where known.

    One panel per foot (fore left / fore right on top, hind left / hind right below) shows the
    vertical (Fz) and fore-aft components over time (fore-aft: along the attribute
    ``running_direction``, positive propulsive; world x where it is absent): the estimate as
    solid lines with a band of +-2 sd where the estimate has ``grf_sd``, the force plates
    dashed, the prior profile ``grf_prior`` (if present) dotted (labelled "learned prior mean"
    for ``kfte-learned``, "measured input" for ``kfte-measured``) with a hatched band of +-2
    sd where the estimate has ``grf_prior_sd``, and the contact windows of ``contact`` (the
    ones the fit used) shaded. The profile is drawn inside those windows only (the force is
    zero outside them), and with ``grf_prior_sd`` only where the prior has an sd (not on a
    stance the learned prior leaves free, one cut by the trial). With force plates, a thin
    bar along the bottom of each panel marks the plates' own contact windows (frames with
    ``Fz > 0``, :func:`wildmotion.io.forceplates.plate_contacts`). With a known body weight
    the right-hand axes also read in body weights.

    Parameters
    ----------
    ds : xarray.Dataset
        A kinetic estimate with ``grf(frame, foot, space)`` in N; optionally ``contact(frame,
        foot)``, ``grf_prior(frame, foot, space)``, ``grf_prior_sd`` and the attribute
        ``body_weight_N``.
    force_plates : xarray.DataArray, optional
        Measured forces ``(frame, foot, space)`` in N (see
        :func:`wildmotion.io.forceplates.load_force_plates`), matched by frame and foot name;
        or another reference, such as a synthetic trial's true GRF.
    reference_label : str, optional
        Legend entry of ``force_plates``.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per foot.

    Raises
    ------
    ValueError
        If the estimate has no ``grf``.
    """
    _require(ds, "grf")
    grf = ds["grf"].transpose("frame", "foot", "space")
    feet = [str(f) for f in grf["foot"].values]
    prior = ds["grf_prior"] if "grf_prior" in ds.data_vars else None
    prior_sd = ds["grf_prior_sd"] if "grf_prior_sd" in ds.data_vars else None
    plates = _plates_in_range(force_plates, ds)
    plate_feet = [] if plates is None else [str(f) for f in plates["foot"].values]
    plate_windows = _plate_windows(plates)
    tx = _TimeAxis(ds)
    x = tx(ds["frame"].to_numpy())
    bw = body_weight(ds)
    heading = ds.attrs.get("running_direction")
    grf_sd = ds["grf_sd"].transpose("frame", "foot", "space") if "grf_sd" in ds else None

    nrows, ncols = _grid(len(feet), 2)
    fig = Figure(figsize=(4.4 * ncols + 0.6, 3.0 * nrows + 1.0), layout="constrained")
    grid = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    axes = _drop_unused(fig, grid, len(feet))
    shaded = has_prior = has_plates = has_band = has_prior_band = has_plate_contact = False
    for i, (ax, foot) in enumerate(zip(axes, feet, strict=True)):
        windows = _contact_runs(ds, foot)
        _shade_contacts(ax, windows, tx)
        shaded |= bool(windows)
        if plate_windows.get(foot):
            _mark_plate_contacts(ax, plate_windows[foot], tx)
            has_plate_contact = True
        ax.axhline(0.0, color="0.5", lw=0.6, zorder=1)
        in_contact = _foot_contact(ds, foot)
        for comp, colour in (("z", _FZ_COLOUR), ("fore-aft", _FX_COLOUR)):
            if prior is not None and foot in prior["foot"].values:
                sd = None
                if prior_sd is not None and foot in prior_sd["foot"].values:
                    sd = _prior_component_sd(prior_sd.sel(foot=foot), comp, heading)
                y = _prior_where_used(
                    _component(prior.sel(foot=foot), comp, heading), in_contact, sd
                )
                if np.isfinite(y).any():
                    ax.plot(x, y, color=_darker(colour), ls=":", lw=1.5, zorder=4.5)
                    has_prior = True
                has_prior_band |= _prior_band(ax, x, y, sd, colour)
            if plates is not None and foot in plate_feet:
                y = _component(plates.sel(foot=foot), comp, heading)
                if np.isfinite(y).any():
                    ax.plot(
                        tx(plates["frame"].to_numpy()), y, color=colour, ls="--", lw=1.4, zorder=3
                    )
                    has_plates = True
            y = _component(grf.sel(foot=foot), comp, heading)
            ax.plot(x, y, color=colour, lw=1.9, zorder=4)
            if grf_sd is not None:
                sd = _component_sd(grf_sd.sel(foot=foot), comp, heading)
                has_band |= _band(ax, x, y, sd, colour)
        ax.set_title(foot_title(ds, foot))
        ax.set_xlabel(tx.label)
        ax.set_ylabel("Force (N)")
        ax.tick_params(labelbottom=True, labelleft=True)
        ax.grid(True, color="0.92", lw=0.6)
        ax.set_axisbelow(True)
        if bw is not None and (i % ncols == ncols - 1 or i == len(feet) - 1):
            sec = ax.secondary_yaxis("right", functions=(lambda f: f / bw, lambda b: b * bw))
            sec.set_ylabel("Force (body weights)")
    if len(x):
        axes[0].set_xlim(float(x[0]) - 0.5 * tx.frame_width, float(x[-1]) + 0.5 * tx.frame_width)

    handles: list[Line2D | Patch] = [
        Line2D([], [], color=_FZ_COLOUR, lw=2, label="Fz (vertical)"),
        Line2D(
            [],
            [],
            color=_FX_COLOUR,
            lw=2,
            label="fore-aft (+ propulsive)" if heading is not None else "Fx (horizontal, world x)",
        ),
        Line2D([], [], color="0.2", lw=1.9, label=f"estimate ({ds.attrs.get('method', 'model')})"),
    ]
    if has_band:
        handles.append(_band_handle())
    if has_plates:
        handles.append(Line2D([], [], color="0.2", lw=1.4, ls="--", label=reference_label))
    if has_prior:
        handles.append(Line2D([], [], color="0.2", lw=1.4, ls=":", label=_prior_label(ds)))
    if has_prior_band:
        handles.append(_prior_band_handle())
    if shaded:
        handles.append(Patch(color=_CONTACT_COLOUR, label=_FIT_CONTACT_LABEL))
    if has_plate_contact:
        handles.append(
            Patch(color=_PLATE_CONTACT_COLOUR, label=_reference_contact_label(reference_label))
        )
    fig.legend(handles=handles, loc="outside lower center", ncols=3)
    fig.suptitle(f"Ground reaction forces: {_describe(ds)}")
    return fig


def _total_vertical(forces: xr.DataArray) -> np.ndarray:
    """Sum of Fz over the feet; NaN at a frame where any foot's Fz is unknown."""
    return forces.sel(space="z").sum("foot", skipna=False).transpose("frame").to_numpy()


def plot_vertical_grf_bw(
    ds: xr.Dataset, force_plates: xr.DataArray | None = None, reference_label: str = "force plates"
) -> Figure:
    """Total vertical ground reaction force, in body weights, estimate against force plates.

    The vertical force summed over the feet is divided by the body weight (a frame where any
    foot's force is unknown is left out), with a band of +-2 sd where the estimate has
    ``grf_total_sd``; the prior's total (dotted, labelled as in :func:`plot_grf`; at frames
    with a foot in contact and, with ``grf_prior_sd``, where the prior models every loaded
    foot) with a hatched band of +-2 sd where the estimate has ``grf_prior_sd`` (the feet's
    stances are independent in the prior, so their variances add). A horizontal line
    marks 1 body weight, the mean vertical force over a stride of steady locomotion. Where the
    estimate has ``contact`` or force plates are given, a footfall diagram below shows each
    foot's contact windows: those the fit used (upper bar) and, with plates, the plates' own
    (frames with ``Fz > 0``, lower thin bar).

    Parameters
    ----------
    ds : xarray.Dataset
        A kinetic estimate with ``grf(frame, foot, space)`` in N and the attribute
        ``body_weight_N`` (or ``body_mass_kg``); optionally ``grf_prior``, ``grf_prior_sd``
        and ``contact``.
    force_plates : xarray.DataArray, optional
        Measured forces ``(frame, foot, space)`` in N (or another reference, such as a
        synthetic trial's true GRF).
    reference_label : str, optional
        Legend entry of ``force_plates``.

    Returns
    -------
    matplotlib.figure.Figure
        The force axes, plus the footfall axes where ``contact`` or plate contacts exist.

    Raises
    ------
    ValueError
        If the estimate has no ``grf`` or no body weight.
    """
    _require(ds, "grf")
    bw = body_weight(ds)
    if bw is None:
        raise ValueError(
            "the estimate has no body weight (attrs body_weight_N, or body_mass_kg and "
            "gravity_m_s2)"
        )
    tx = _TimeAxis(ds)
    frames = ds["frame"].to_numpy()
    x = tx(frames)
    feet = [str(f) for f in ds["grf"]["foot"].values]
    windows = {foot: _contact_runs(ds, foot) for foot in feet}
    plates = _plates_in_range(force_plates, ds)
    plate_windows = _plate_windows(plates)
    gait = any(windows.values()) or any(plate_windows.get(foot) for foot in feet)

    fig = Figure(figsize=(8.6, 4.8 if gait else 3.8), layout="constrained")
    if gait:
        ax, ax_gait = fig.subplots(
            2, 1, sharex=True, gridspec_kw={"height_ratios": [4, max(1, len(feet)) * 0.3]}
        )
    else:
        ax, ax_gait = fig.subplots(1, 1), None
    method = ds.attrs.get("method", "model")
    total = _total_vertical(ds["grf"]) / bw
    ax.plot(x, total, color=_FZ_COLOUR, lw=2.0, label=f"estimate ({method})")
    if "grf_total_sd" in ds and _band(
        ax,
        x,
        total,
        ds["grf_total_sd"].sel(space="z").transpose("frame").to_numpy() / bw,
        _FZ_COLOUR,
    ):
        ax.fill_between([], [], [], color=_FZ_COLOUR, alpha=_BAND_ALPHA, label=f"+-{BAND_SD:g} sd")
    if "grf_prior" in ds.data_vars:
        total = _total_vertical(ds["grf_prior"]) / bw
        contact = None
        if "contact" in ds.data_vars:
            contact = ds["contact"].sel(foot=feet).transpose("frame", "foot").to_numpy() > 0
            total = np.where(contact.any(axis=1), total, np.nan)  # flight: no force, no prior
        var = None
        if "grf_prior_sd" in ds.data_vars:
            prior_sd = ds["grf_prior_sd"].sel(foot=feet, space="z").transpose("frame", "foot")
            var = prior_sd.to_numpy() ** 2
            # a frame whose loaded feet the prior does not all model has no total prior
            finite = np.isfinite(var)
            if contact is None:
                shown = finite.any(axis=1)
            else:
                shown = ~(contact & ~finite).any(axis=1)
            total = np.where(shown, total, np.nan)
        if np.isfinite(total).any():
            ax.plot(
                x,
                total,
                color=_darker(_FZ_COLOUR),
                lw=1.5,
                ls=":",
                zorder=4.5,
                label=_prior_label(ds),
            )
        if var is not None:
            sd = np.sqrt(np.nansum(var, axis=1)) / bw
            _prior_band(ax, x, total, sd, _FZ_COLOUR, label=_PRIOR_BAND_LABEL)
    if plates is not None:
        total = _total_vertical(plates) / bw
        if np.isfinite(total).any():
            ax.plot(
                tx(plates["frame"].to_numpy()),
                total,
                color="k",
                lw=1.5,
                ls="--",
                label=reference_label,
            )
    ax.axhline(1.0, color="0.35", lw=1.0, ls="-.", label="1 body weight")
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_ylabel("Total vertical GRF (body weights)")
    ax.set_title(f"Total vertical ground reaction force\n{_describe(ds)}, body weight {bw:.1f} N")
    ax.grid(True, color="0.92", lw=0.6)
    ax.set_axisbelow(True)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", borderaxespad=0)
    if len(x):
        ax.set_xlim(float(x[0]) - 0.5 * tx.frame_width, float(x[-1]) + 0.5 * tx.frame_width)
    if ax_gait is None:
        ax.set_xlabel(tx.label)
        return fig
    half = 0.5 * tx.frame_width

    def spans(runs: Sequence[tuple[int, int]]) -> list[tuple[float, float]]:
        return [(float(tx(a)) - half, float(tx(b) - tx(a)) + 2 * half) for a, b in runs]

    both = bool(plate_windows)
    fit_bar = (-0.38, 0.5) if both else (-0.35, 0.7)
    for row, foot in enumerate(feet):
        if windows[foot]:
            bars = ax_gait.broken_barh(
                spans(windows[foot]), (row + fit_bar[0], fit_bar[1]), color=_FIT_CONTACT_COLOUR
            )
            bars.set_gid(_FIT_CONTACT_GID)
        if plate_windows.get(foot):
            bars = ax_gait.broken_barh(
                spans(plate_windows[foot]), (row + 0.17, 0.2), color=_PLATE_CONTACT_COLOUR
            )
            bars.set_gid(_PLATE_CONTACT_GID)
    if both:
        gait_handles = [
            Patch(color=_PLATE_CONTACT_COLOUR, label=_reference_contact_label(reference_label))
        ]
        if any(windows.values()):
            gait_handles.insert(0, Patch(color=_FIT_CONTACT_COLOUR, label=_FIT_CONTACT_LABEL))
        ax_gait.legend(
            handles=gait_handles,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            fontsize="small",
            borderaxespad=0,
        )
    ax_gait.set_yticks(range(len(feet)), feet)
    ax_gait.set_ylim(len(feet) - 0.5, -0.5)
    ax_gait.set_ylabel("Contact")
    ax_gait.set_xlabel(tx.label)
    ax_gait.grid(True, axis="x", color="0.92", lw=0.6)
    ax_gait.set_axisbelow(True)
    return fig


def _stance_percent(ds: xr.Dataset, foot: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Frame indices of the first contact window of ``foot`` and their % of stance."""
    windows = _runs(ds["contact"].sel(foot=foot).transpose("frame").to_numpy())
    if not windows:
        return None
    a, b = windows[0]
    idx = np.arange(a, b + 1)
    return idx, 100.0 * (idx - a) / max(b - a, 1)


#: An angle within this many degrees of a joint limit is drawn as sitting on it.
AT_LIMIT_DEG = 0.5

#: Joint-panel columns per row of the joint kinetics figure.
_MAX_PANEL_COLS = 4

_LIMIT_COLOUR = "0.3"

#: Where a positive angle moves the lower segment, by :func:`joint_positive` direction.
_POSITIVE_WORDS = {
    "forward": "forward (towards the head)",
    "backward": "backward (towards the tail)",
    "up": "up",
    "down": "down",
    "right": "to the animal's right",
    "left": "to the animal's left",
}


def _panel_grid(n: int) -> tuple[int, int]:
    """Rows and columns of joint panels: rows of up to :data:`_MAX_PANEL_COLS`, balanced."""
    n_rows = math.ceil(n / _MAX_PANEL_COLS)
    return n_rows, math.ceil(n / n_rows)


def _degrees_text(value: float) -> str:
    """A limit in whole degrees, with a true minus sign (``"−135°"``, ``"∞"``)."""
    if not math.isfinite(value):
        return "∞" if value > 0 else "−∞"
    return f"{round(math.degrees(value)):d}°".replace("-", "−")


def _limits_text(limits: Sequence[tuple[float, float]]) -> str:
    """``"limits 0° to 180°, flexion +"`` for a panel's joints (distinct limits listed)."""
    distinct = list(dict.fromkeys((_degrees_text(a), _degrees_text(b)) for a, b in limits))
    text = "limits " + "; ".join(f"{a} to {b}" for a, b in distinct)
    # a hinge that bends one way only from straight (a limit at 0): that way is flexion
    if all(a == "0°" and b != "0°" and not b.startswith("−") for a, b in distinct):
        text += ", flexion +"
    elif all(b == "0°" and a.startswith("−") for a, b in distinct):
        text += ", flexion −"
    return text


def _sign_note(ds: xr.Dataset, joints: Sequence[str]) -> str:
    """The sign convention of the drawn joints, from the model's ``joint_positive``."""
    positive = joint_positive(ds)
    words = {_POSITIVE_WORDS.get(positive.get(j, ""), "") for j in joints}
    if len(words) == 1 and "" not in words:
        what = (
            f"positive angles swing the lower segment {words.pop()}, and positive torques "
            "act to swing it that way"
        )
    else:
        what = "positive torques act to increase the angle"
    return (
        f"Sign: each angle is the lower segment relative to the upper one (0: the model's zero "
        f"pose), right-handed about the joint's axis; {what}."
    )


def _on_limit(angle_deg: np.ndarray, limits_deg: tuple[float, float]) -> np.ndarray:
    """True where an angle (deg) lies within :data:`AT_LIMIT_DEG` of a limit, or past it."""
    with np.errstate(invalid="ignore"):
        return (angle_deg <= limits_deg[0] + AT_LIMIT_DEG) | (
            angle_deg >= limits_deg[1] - AT_LIMIT_DEG
        )


def _draw_limits(ax: Axes, limits_deg: Sequence[tuple[float, float]], drawn: np.ndarray) -> None:
    """Dotted lines at a panel's joint limits; the y range keeps the limits near the curves.

    A limit further than a quarter of the angles' span (at least 15°) from the curves is listed
    under the panel's title but left off the visible range, so that the curves keep their
    scale.
    """
    values = sorted({v for pair in limits_deg for v in pair if math.isfinite(v)})
    finite = drawn[np.isfinite(drawn)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        reach = max(15.0, 0.25 * (hi - lo))
        shown = [v for v in values if lo - reach <= v <= hi + reach]
        lo, hi = min([lo, *shown]), max([hi, *shown])
        pad = max(2.0, 0.06 * (hi - lo))
        ax.set_ylim(lo - pad, hi + pad)
    for v in values:
        ax.axhline(v, color=_LIMIT_COLOUR, lw=0.9, ls=":", zorder=1.5, gid="joint-limit")


def plot_joint_kinetics(ds: xr.Dataset, torque_reference: xr.DataArray | None = None) -> Figure:
    """Joint angles and torques of the limbs over stance, left against right.

    Panels: the model's joint panels (attribute ``joint_panels``, e.g. for the cheetah fore
    shoulder, knee and ankle, then hind hip, knee and ankle), in rows of up to four, each a
    left and a right joint with their feet; within a panel, joint angle (deg) above and, for a
    kinetic estimate, joint torque (N m) below. Each joint's curve runs over the first contact
    window of its foot (from ``contact``) as 0-100 % of stance. Without ``contact`` (a
    kinematic estimate) the angles are drawn over the whole trial against time; without
    ``torque`` only the angles are drawn. Where the estimate has ``joint_angle_sd`` and
    ``torque_sd``, each curve has a band of +-2 sd.

    Where the estimate records the model's ``joint_limits``, each angle panel draws them as
    dotted lines (those far from the curves are only listed under the panel's title) and rings
    the frames whose angle lies within :data:`AT_LIMIT_DEG` of a limit, or past it; a one-sided
    range from 0 (a knee's) names the flexion sign. The legend states the sign convention, from
    the model's ``joint_positive`` where recorded (for the cheetah's legs, positive angles swing
    the lower segment forward, towards the head, and positive torques act that way).

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate with ``joint_angle(frame, joint)`` in rad and the attribute
        ``joint_panels`` (:func:`wildmotion.model.estimate.skeleton_attrs`); optionally
        ``torque(frame, joint)`` in N m, ``contact(frame, foot)`` and the attributes
        ``joint_limits`` and ``joint_positive``.
    torque_reference : xarray.DataArray, optional
        Known torques ``(frame, joint)`` in N m (a synthetic trial's truth), drawn dashed
        over the estimate's on the frames both have.

    Returns
    -------
    matplotlib.figure.Figure
        Per panel, 1 (angles) or 2 (angles, torques) axes, the panels in rows of up to four.

    Raises
    ------
    ValueError
        If the estimate has no ``joint_angle`` or no joint panels.
    """
    _require(ds, "joint_angle")
    rows: list[tuple[str, str, Callable[[np.ndarray], np.ndarray]]] = [
        ("joint_angle", "Joint angle (deg)", np.degrees)
    ]
    if "torque" in ds.data_vars:
        rows.append(("torque", "Joint torque (N m)", np.asarray))
    use_stance = "contact" in ds.variables
    tx = _TimeAxis(ds)
    time_x = tx(ds["frame"].to_numpy())
    reference = None
    if torque_reference is not None and "torque" in ds.data_vars:
        reference = torque_reference.transpose("frame", "joint")
    limits = joint_limits(ds)

    panels = joint_panels(ds)
    if not panels:
        raise ValueError(
            "the estimate names no joint panels (attribute 'joint_panels', from the model's "
            "display.joint_panels); cannot draw the joint kinetics"
        )
    n_prows, ncols = _panel_grid(len(panels))
    fig = Figure(figsize=(3.1 * ncols, 2.5 * len(rows) * n_prows + 1.4), layout="constrained")
    grid = fig.subplots(len(rows) * n_prows, ncols, squeeze=False)
    for extra in range(len(panels), n_prows * ncols):
        for row in range(len(rows)):
            fig.delaxes(grid[(extra // ncols) * len(rows) + row, extra % ncols])
    any_at_limit = has_band = False
    for index, panel in enumerate(panels):
        axes = grid[(index // ncols) * len(rows) : (index // ncols + 1) * len(rows), index % ncols]
        (left, right), (left_foot, right_foot) = panel.joints, panel.feet
        notes: list[str] = []
        drawn: list[np.ndarray] = []
        panel_limits: list[tuple[float, float]] = []
        for joint, foot, colour in (
            (left, left_foot, _LEFT_COLOUR),
            (right, right_foot, _RIGHT_COLOUR),
        ):
            if joint not in ds["joint"].values:
                notes.append(f"no {joint}")
                continue
            if joint in limits:
                panel_limits.append(limits[joint])
            if use_stance:
                stance = _stance_percent(ds, foot) if foot in ds["contact"]["foot"].values else None
                if stance is None:
                    notes.append(f"no stance of {foot}")
                    continue
                idx, x = stance
            else:
                idx, x = np.arange(ds.sizes["frame"]), time_x
            for row, (var, _label, convert) in enumerate(rows):
                y = convert(ds[var].sel(joint=joint).transpose("frame").to_numpy()[idx])
                axes[row].plot(x, y, color=colour, lw=1.8, marker="." if len(x) < 25 else None)
                if f"{var}_sd" in ds:
                    sd = ds[f"{var}_sd"].sel(joint=joint).transpose("frame").to_numpy()[idx]
                    has_band |= _band(axes[row], x, y, convert(sd), colour)  # convert: linear
                if var == "torque" and reference is not None and joint in reference["joint"].values:
                    known = reference.sel(joint=joint).reindex(frame=ds["frame"].values[idx])
                    axes[row].plot(x, known.to_numpy(), color=colour, lw=1.3, ls="--")
                if var == "joint_angle":
                    drawn.append(y)
                    if joint in limits:
                        at = _on_limit(y, tuple(np.degrees(limits[joint])))
                        if at.any():
                            any_at_limit = True
                            axes[row].plot(
                                x[at],
                                y[at],
                                ls="none",
                                marker="o",
                                ms=6,
                                mfc="none",
                                mec="black",
                                mew=1.1,
                                zorder=3,
                                gid="at-limit",
                            )
        heading = f"{panel.title} ({left_foot}, {right_foot})" if use_stance else panel.title
        if panel_limits:
            degrees = [(math.degrees(a), math.degrees(b)) for a, b in panel_limits]
            _draw_limits(axes[0], degrees, np.concatenate(drawn) if drawn else np.array([]))
            heading += "\n" + _limits_text(panel_limits)
        for row, (var, label, _convert) in enumerate(rows):
            ax = axes[row]
            ax.set_ylabel(label)
            ax.grid(True, color="0.92", lw=0.6)
            ax.set_axisbelow(True)
            if use_stance:
                ax.set_xlim(0.0, 100.0)
            if row < len(rows) - 1:
                ax.tick_params(labelbottom=False)
            if var == "torque":
                ax.axhline(0.0, color="0.5", lw=0.6, zorder=1)
        if notes:
            axes[0].text(
                0.02,
                0.02,
                "; ".join(notes),
                transform=axes[0].transAxes,
                fontsize="x-small",
                color="0.35",
                va="bottom",
            )
        axes[0].set_title(heading, fontsize="medium")
        axes[-1].set_xlabel("Stance (%)" if use_stance else tx.label)
    handles = [
        Line2D([], [], color=_LEFT_COLOUR, lw=2, label="left limb"),
        Line2D([], [], color=_RIGHT_COLOUR, lw=2, label="right limb"),
    ]
    if has_band:
        handles.append(_band_handle())
    if reference is not None:
        handles.append(Line2D([], [], color="0.2", lw=1.3, ls="--", label="true torque"))
    if limits:
        handles.append(Line2D([], [], color=_LIMIT_COLOUR, lw=0.9, ls=":", label="joint limit"))
    if any_at_limit:
        handles.append(
            Line2D(
                [],
                [],
                ls="none",
                marker="o",
                mfc="none",
                mec="black",
                label=f"at a limit (within {AT_LIMIT_DEG:g}°) or past it",
            )
        )
    joints = [j for p in panels for j in p.joints]
    width = int(fig.get_figwidth() * 14)  # characters of small text across the figure
    fig.legend(
        handles=handles,
        loc="outside lower center",
        ncols=len(handles),
        title="\n".join(textwrap.wrap(_sign_note(ds, joints), width)),
        title_fontsize="small",
    )
    what = "Joint angles and torques" if len(rows) == 2 else "Joint angles"
    span = "over the first stance of each foot" if use_stance else "over the trial"
    fig.suptitle(f"{what} {span}: {_describe(ds)}")
    return fig


def _middle_frame(ds: xr.Dataset) -> int:
    """The middle frame number of the estimate."""
    frames = ds["frame"].to_numpy()
    return int(frames[len(frames) // 2])


def _resolve_frame(ds: xr.Dataset, frame: int | None) -> int:
    """``frame`` (a camera-1 frame number in the estimate) or the middle frame."""
    if frame is None:
        return _middle_frame(ds)
    frames = ds["frame"].to_numpy()
    if int(frame) not in frames:
        raise ValueError(f"frame {frame} is not in the estimate (frames {frames[0]}..{frames[-1]})")
    return int(frame)


def _segment_colour(a: str, b: str) -> str:
    """Stick-figure colour: left limbs, right limbs, midline."""
    if a.startswith("l_") or b.startswith("l_"):
        return _LEFT_COLOUR
    if a.startswith("r_") or b.startswith("r_"):
        return _RIGHT_COLOUR
    return _MIDLINE_COLOUR


def _segments(ds: xr.Dataset) -> list[tuple[int, int, str]]:
    """The model's stick-figure segments: keypoint index pairs and colours (both ends present).

    An estimate that records no segments is drawn as its keypoints only.
    """
    keypoints = [str(k) for k in ds["keypoint"].values]
    return [
        (keypoints.index(a), keypoints.index(b), _segment_colour(a, b))
        for a, b in segments(ds)
        if a in keypoints and b in keypoints
    ]


def _axis_limits(size: float, values: np.ndarray) -> tuple[float, float]:
    """Limits covering the image extent ``[0, size]`` and the points (up to one image beyond)."""
    lo, hi = 0.0, float(size)
    vals = values[np.isfinite(values)]
    vals = vals[(vals > -size) & (vals < 2 * size)]
    if vals.size:
        lo, hi = min(lo, float(vals.min())), max(hi, float(vals.max()))
    pad = 0.03 * (hi - lo)
    return lo - pad, hi + pad


class _View:
    """What one camera panel of :func:`plot_reprojection` shows (pixels, NaN where absent)."""

    def __init__(
        self,
        name: str,
        image_size: tuple[int, int],
        projection: np.ndarray,
        detection: np.ndarray,
        used: np.ndarray,
        rejected: np.ndarray,
    ) -> None:
        self.name = name
        self.width, self.height = image_size
        self.projection = projection
        self.detection = detection
        self.used = used
        self.rejected = rejected

    def points(self) -> np.ndarray:
        """All drawn points ``(n, 2)``: reprojections and detections, finite only."""
        pts = np.concatenate([self.projection, self.detection[self.used | self.rejected]])
        return pts[np.isfinite(pts).all(axis=1)]

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Axis limits ``(u_lo, u_hi), (v_lo, v_hi)`` covering the image and the points."""
        pts = self.points()
        return _axis_limits(self.width, pts[:, 0]), _axis_limits(self.height, pts[:, 1])


def _draw_view(ax: Axes, view: _View, lines: Sequence[tuple[int, int, str]]) -> None:
    """Draw the image rectangle, detections, residuals and reprojected stick figure."""
    det, proj = view.detection, view.projection
    ax.add_patch(
        Rectangle(
            (0, 0), view.width, view.height, facecolor="0.97", edgecolor="0.3", lw=1.0, zorder=0
        )
    )
    for k in np.flatnonzero(view.used & np.isfinite(proj).all(axis=1)):
        ax.plot([det[k, 0], proj[k, 0]], [det[k, 1], proj[k, 1]], color="0.55", lw=0.8, zorder=2)
    for a, b, colour in lines:
        ax.plot(
            proj[[a, b], 0],
            proj[[a, b], 1],
            color=colour,
            lw=1.6,
            zorder=3,
            solid_capstyle="round",
        )
    ax.plot(proj[:, 0], proj[:, 1], ls="none", marker="o", ms=2.5, color="k", zorder=4)
    used, rejected = view.used, view.rejected
    ax.scatter(det[used, 0], det[used, 1], s=16, color=_USED_COLOUR, edgecolors="none", zorder=5)
    ax.scatter(
        det[rejected, 0],
        det[rejected, 1],
        s=22,
        facecolors="none",
        edgecolors=_REJECTED_COLOUR,
        linewidths=1.0,
        zorder=5,
    )


def _add_zoom(
    ax: Axes, view: _View, lines: Sequence[tuple[int, int, str]], size: float = 0.46
) -> Axes | None:
    """Add an inset magnifying the animal, in a corner clear of it; None if not worth it."""
    pts = view.projection[np.isfinite(view.projection).all(axis=1)]
    if len(pts) < 2:
        return None
    (u_lo, u_hi), (v_lo, v_hi) = ax.get_xlim(), sorted(ax.get_ylim())
    pad_u = max(0.12 * float(np.ptp(pts[:, 0])), 0.02 * (u_hi - u_lo))
    pad_v = max(0.12 * float(np.ptp(pts[:, 1])), 0.02 * (v_hi - v_lo))
    box_u = (float(pts[:, 0].min()) - pad_u, float(pts[:, 0].max()) + pad_u)
    box_v = (float(pts[:, 1].min()) - pad_v, float(pts[:, 1].max()) + pad_v)
    # the animal's box in axes fractions (x to the right, y up; v is drawn downwards)
    fx = ((box_u[0] - u_lo) / (u_hi - u_lo), (box_u[1] - u_lo) / (u_hi - u_lo))
    fy = ((v_hi - box_v[1]) / (v_hi - v_lo), (v_hi - box_v[0]) / (v_hi - v_lo))
    if max(fx[1] - fx[0], fy[1] - fy[0]) > 0.6 * size:
        return None  # the animal is large already
    margin = 0.02
    corners = [
        (x0, y0)
        for x0 in (margin, 1.0 - margin - size)
        for y0 in (margin, 1.0 - margin - size)
        if x0 + size < fx[0] or x0 > fx[1] or y0 + size < fy[0] or y0 > fy[1]
    ]
    if not corners:
        return None
    centre = (0.5 * (fx[0] + fx[1]), 0.5 * (fy[0] + fy[1]))
    x0, y0 = max(
        corners,
        key=lambda c: (c[0] + size / 2 - centre[0]) ** 2 + (c[1] + size / 2 - centre[1]) ** 2,
    )
    # widen the zoomed box to the inset's shape (that of the main axes), so one scale fits both
    ratio = (v_hi - v_lo) / (u_hi - u_lo)
    du, dv = box_u[1] - box_u[0], box_v[1] - box_v[0]
    if dv < ratio * du:
        grow = 0.5 * (ratio * du - dv)
        box_v = (box_v[0] - grow, box_v[1] + grow)
    else:
        grow = 0.5 * (dv / ratio - du)
        box_u = (box_u[0] - grow, box_u[1] + grow)
    inset = ax.inset_axes((x0, y0, size, size))
    _draw_view(inset, view, lines)
    inset.set_xlim(*box_u)
    inset.set_ylim(box_v[1], box_v[0])
    inset.set_aspect("equal", adjustable="box")
    inset.set_xticks([])
    inset.set_yticks([])
    inset.set_facecolor("white")
    ax.indicate_inset_zoom(inset, edgecolor="0.35", lw=0.8)
    return inset


def plot_reprojection(ds: xr.Dataset, frame: int | None = None) -> Figure:
    """Detections and the reprojected model of one frame, one panel per camera.

    Each panel shows the image rectangle (from the camera's image size), the 2D detections
    (filled: likelihood above the threshold, i.e. used; hollow: the others, rejected), the
    estimated 3D keypoints projected through the camera and joined as a stick figure (left
    limbs blue, right limbs red), and grey lines from each used detection to its reprojection.
    Where the animal covers a small part of the image, an inset magnifies it. Image
    coordinates: u to the right, v down, equal scale on both axes.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate with ``position``, ``detection``, ``likelihood`` and the ``cameras``
        attribute (see :func:`wildmotion.model.estimate.rig_to_attr`); the stick figure joins
        the attribute ``segments`` (none: keypoints only).
    frame : int, optional
        Camera-1 frame number; default the middle frame of the estimate.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per camera (``view``); the zoom insets are child axes of these.

    Raises
    ------
    ValueError
        If a needed variable or the cameras are missing, or ``frame`` is not in the estimate.
    """
    _require(ds, "position", "detection", "likelihood")
    rig = rig_from_estimate(ds)
    frame = _resolve_frame(ds, frame)
    threshold = likelihood_threshold(ds)
    names = [str(v) for v in ds["view"].values]
    missing = [v for v in names if v not in rig.names]
    if missing:
        raise ValueError(f"no camera in the 'cameras' attribute for views {missing}")
    at = ds.sel(frame=frame)
    position = at["position"].transpose("keypoint", "space").to_numpy()
    lines = _segments(ds)
    views = []
    for name in names:
        cam = rig[name]
        proj = cam.project_in_front(position)
        det = at["detection"].sel(view=name).transpose("keypoint", "uv").to_numpy()
        lik = at["likelihood"].sel(view=name).transpose("keypoint").to_numpy()
        seen = np.isfinite(det).all(axis=1)
        used = used_detections(det, lik, threshold)
        views.append(_View(name, cam.image_size, proj, det, used, seen & ~used))

    nrows, ncols = _grid(len(views), 3)
    limits = [v.limits() for v in views]
    aspect = max((v[1] - v[0]) / (u[1] - u[0]) for u, v in limits)
    panel_w = 4.8
    fig = Figure(
        figsize=(panel_w * ncols, (0.85 * panel_w * aspect + 0.8) * nrows + 1.0),
        layout="constrained",
    )
    axes = _drop_unused(fig, fig.subplots(nrows, ncols, squeeze=False), len(views))
    for ax, view, (u_lim, v_lim) in zip(axes, views, limits, strict=True):
        _draw_view(ax, view, lines)
        ax.set_xlim(*u_lim)
        ax.set_ylim(v_lim[1], v_lim[0])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.set_title(
            f"{view.name} ({view.width}\u00d7{view.height} px): {int(view.used.sum())} used, "
            f"{int(view.rejected.sum())} rejected",
            fontsize="medium",
        )
        _add_zoom(ax, view, lines)
    handles = [
        Line2D(
            [],
            [],
            ls="none",
            marker="o",
            ms=5,
            color=_USED_COLOUR,
            label=f"detection, likelihood > {threshold:g} (used)",
        ),
        Line2D(
            [],
            [],
            ls="none",
            marker="o",
            ms=5,
            markerfacecolor="none",
            markeredgecolor=_REJECTED_COLOUR,
            label=f"detection, likelihood \u2264 {threshold:g} (rejected)",
        ),
        Line2D([], [], color=_LEFT_COLOUR, lw=1.6, label="reprojected model, left"),
        Line2D([], [], color=_RIGHT_COLOUR, lw=1.6, label="reprojected model, right"),
        Line2D(
            [],
            [],
            color=_MIDLINE_COLOUR,
            lw=1.6,
            marker="o",
            ms=2.5,
            markerfacecolor="k",
            markeredgecolor="k",
            label="reprojected model, midline (dots: keypoints)",
        ),
        Line2D([], [], color="0.55", lw=0.8, label="reprojection error"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize="small")
    tx = _TimeAxis(ds)
    when = f", t = {float(tx(frame)):.0f} ms" if tx.fps is not None else ""
    fig.suptitle(f"Reprojection of frame {frame}{when}: {_describe(ds)}")
    return fig


def _running_axes(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """Unit horizontal running direction and the horizontal direction to its left.

    The K-FTE's ``running_direction`` attribute where there is one, else the keypoints' mean
    horizontal displacement from the first frame to the last (x where the animal stands still).
    """
    if "running_direction" in ds.attrs:
        heading = np.asarray(ds.attrs["running_direction"], dtype=float)[:2]
    else:
        centroid = np.nanmean(ds["position"].transpose("frame", "keypoint", "space"), axis=1)
        heading = centroid[-1, :2] - centroid[0, :2]
    norm = float(np.linalg.norm(heading))
    heading = heading / norm if norm > 1e-9 else np.array([1.0, 0.0])
    return heading, np.array([-heading[1], heading[0]])


def plot_stick_figures(
    ds: xr.Dataset, n_poses: int = 6, metres_per_body_weight: float = 0.25
) -> Figure:
    """Side and top views of the 3D estimate: the animal at evenly spaced frames, in a row.

    The side view is the vertical plane of the running direction with the height above the
    ground plane (attribute ``ground_height_m``), the top view the horizontal plane with the
    lateral offset (left positive), both to scale. Each pose is centred on its own keypoint
    centroid along the run and the poses are laid out left to right in time, one body length
    apart, so that they do not overlap. The model's segments (attribute ``segments``; none:
    keypoints only) join them, left limbs blue, right limbs red. For a kinetic
    estimate, the GRF of every foot in contact at a drawn frame is an arrow from its contact
    point (``foot_position``), ``metres_per_body_weight`` long per body weight of force.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate with ``position`` (and, for the GRF arrows, ``grf``, ``contact``,
        ``foot_position`` and a body weight).
    n_poses : int, optional
        Number of frames drawn (at most all of them), evenly spaced from first to last.
    metres_per_body_weight : float, optional
        Arrow length per body weight of GRF (m).

    Returns
    -------
    matplotlib.figure.Figure
        Two axes: side view, top view.
    """
    _require(ds, "position")
    heading, left = _running_axes(ds)
    position = ds["position"].transpose("frame", "keypoint", "space").to_numpy()
    ground = float(ds.attrs.get("ground_height_m", 0.0))
    n_frames = position.shape[0]
    picks = np.unique(np.round(np.linspace(0, n_frames - 1, min(n_poses, n_frames))).astype(int))
    centroid = np.nanmean(position[picks], axis=1)  # (pose, 3)
    ahead = np.einsum("pki,i->pk", position[picks, :, :2] - centroid[:, None, :2], heading)
    spacing = 1.15 * float(np.nanmax(ahead) - np.nanmin(ahead))

    lines = _segments(ds)
    weight = body_weight(ds)
    arrows = weight is not None and all(v in ds for v in ("grf", "contact", "foot_position"))
    height = position[picks, :, 2] - ground
    lateral = np.einsum("pki,i->pk", position[picks, :, :2] - centroid[:, None, :2], left)
    x_lim = (
        float(np.nanmin(ahead)) - 0.1,
        (len(picks) - 1) * spacing + float(np.nanmax(ahead)) + 0.1,
    )
    z_lim = (min(-0.1, float(np.nanmin(height)) - 0.05), float(np.nanmax(height)) + 0.35)
    y_lim = (float(np.nanmin(lateral)) - 0.1, float(np.nanmax(lateral)) + 0.1)
    inches_per_m = 11.0 / (x_lim[1] - x_lim[0])  # both views to scale, 11 in wide
    fig = Figure(
        figsize=(12.0, inches_per_m * (z_lim[1] - z_lim[0] + y_lim[1] - y_lim[0]) + 2.2),
        layout="constrained",
    )
    side, top = fig.subplots(
        2, 1, sharex=True, height_ratios=(z_lim[1] - z_lim[0], y_lim[1] - y_lim[0])
    )
    frames = ds["frame"].to_numpy()
    tx = _TimeAxis(ds)
    for rank, i in enumerate(picks):
        shift = rank * spacing - centroid[rank, :2] @ heading  # pose centred at rank * spacing
        x, z = position[i, :, :2] @ heading + shift, position[i, :, 2] - ground
        for a, b, colour in lines:
            for ax, v in ((side, z), (top, lateral[rank])):
                ax.plot(x[[a, b]], v[[a, b]], color=colour, lw=1.5, solid_capstyle="round")
        side.plot(x, z, ls="none", marker="o", ms=2.0, color="k")
        label = f"frame {frames[i]}"
        if tx.fps is not None:
            label = f"{float(tx(frames[i])):.0f} ms\n({label})"
        side.annotate(
            label,
            (rank * spacing, np.nanmax(z)),
            xytext=(0, 8),
            textcoords="offset points",
            ha="center",
            fontsize="x-small",
            color="0.3",
        )
        if arrows:
            force = ds["grf"].isel(frame=i).transpose("foot", "space").to_numpy() / weight
            point = ds["foot_position"].isel(frame=i).transpose("foot", "space").to_numpy()
            down = (ds["contact"].isel(frame=i).to_numpy() > 0) & np.isfinite(force).all(axis=1)
            for f in np.flatnonzero(down):
                scaled = metres_per_body_weight * force[f]
                start = (point[f, :2] @ heading + shift, point[f, 2] - ground)
                side.annotate(
                    "",
                    xy=(start[0] + scaled[:2] @ heading, start[1] + scaled[2]),
                    xytext=start,
                    arrowprops={
                        "arrowstyle": "-|>,head_length=0.4,head_width=0.2",
                        "color": _GRF_COLOUR,
                        "lw": 1.3,
                        "shrinkA": 0.0,  # from the contact point to the tip, short ones too
                        "shrinkB": 0.0,
                    },
                    gid="grf_arrow",
                )
    side.axhline(0.0, color="0.5", lw=1.0, zorder=0)
    side.set_ylabel("Height (m)")
    top.set_ylabel("Left (m)")
    top.set_xlabel(f"Along the run (m; the poses are set {spacing:.2f} m apart)")
    side.set_xlim(*x_lim)
    side.set_ylim(*z_lim)
    top.set_ylim(*y_lim)
    for ax in (side, top):
        ax.set_aspect("equal", adjustable="box")
        ax.grid(True, color="0.92", lw=0.6)
    handles = [
        Line2D([], [], color=_LEFT_COLOUR, lw=1.5, label="left limbs"),
        Line2D([], [], color=_RIGHT_COLOUR, lw=1.5, label="right limbs"),
        Line2D([], [], color=_MIDLINE_COLOUR, lw=1.5, label="midline"),
    ]
    if arrows:
        handles.append(
            Line2D(
                [],
                [],
                color=_GRF_COLOUR,
                lw=1.3,
                marker=">",
                ms=5,
                label=f"GRF of feet in contact ({metres_per_body_weight:g} m = 1 body weight)",
            )
        )
    fig.legend(handles=handles, loc="outside lower center", fontsize="small", ncols=len(handles))
    fig.suptitle(f"Stick figures, frames {frames[picks[0]]}-{frames[picks[-1]]}: {_describe(ds)}")
    return fig


def reprojection_errors(ds: xr.Dataset) -> dict[str, np.ndarray]:
    """Reprojection error (px) of each used detection, per camera.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate with ``reprojection_residual(frame, view, keypoint, uv)`` and
        ``likelihood(frame, view, keypoint)``.

    Returns
    -------
    dict of str to numpy.ndarray
        Per view, the Euclidean residuals of the detections the fit used (likelihood above
        ``attrs["likelihood_threshold"]``, default 0.5; see
        :func:`wildmotion.model.detections.used_detections`), NaN residuals left out.
    """
    _require(ds, "reprojection_residual", "likelihood")
    return view_errors(
        ds["reprojection_residual"].transpose("frame", "view", "keypoint", "uv").to_numpy(),
        ds["likelihood"].transpose("frame", "view", "keypoint").to_numpy(),
        likelihood_threshold(ds),
        [str(view) for view in ds["view"].values],
    )


def plot_reprojection_errors(ds: xr.Dataset) -> Figure:
    """Distribution of the reprojection error per camera (box plot).

    Only detections with a likelihood above the threshold (those the estimator used)
    count. Boxes span the quartiles with the median marked, whiskers reach the furthest point
    within 1.5 interquartile ranges, points beyond are drawn individually; the median and the
    number of detections are written per camera.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate with ``reprojection_residual`` and ``likelihood``.

    Returns
    -------
    matplotlib.figure.Figure
        A single axes.
    """
    errors = reprojection_errors(ds)
    views = list(errors)
    threshold = likelihood_threshold(ds)
    fig = Figure(figsize=(max(4.5, 1.3 * len(views) + 2.0), 4.2), layout="constrained")
    ax = fig.subplots()
    positions = np.arange(1, len(views) + 1)
    data = [errors[v] if errors[v].size else np.array([np.nan]) for v in views]
    ax.boxplot(
        data,
        positions=positions,
        widths=0.55,
        patch_artist=True,
        boxprops={"facecolor": "#c6dbef", "edgecolor": "0.2"},
        medianprops={"color": "k", "lw": 1.5},
        flierprops={
            "marker": ".",
            "markersize": 3,
            "markerfacecolor": "0.4",
            "markeredgecolor": "none",
        },
    )
    ax.set_xticks(positions, [f"{v}\nn = {errors[v].size}" for v in views])
    top = max([float(np.nanmax(d)) for d in data if np.isfinite(d).any()], default=1.0)
    ax.set_ylim(0.0, 1.12 * top if top > 0 else 1.0)
    for pos, v in zip(positions, views, strict=True):
        if errors[v].size:
            ax.text(
                pos,
                1.02 * top,
                f"median {np.median(errors[v]):.1f}",
                ha="center",
                va="bottom",
                fontsize="small",
            )
    all_errors = np.concatenate([errors[v] for v in views]) if views else np.zeros(0)
    summary = (
        f"all cameras: median {np.median(all_errors):.2f} px, "
        f"RMS {np.sqrt(np.mean(all_errors**2)):.2f} px"
        if all_errors.size
        else "no used detections"
    )
    ax.set_xlabel("Camera")
    ax.set_ylabel("Reprojection error (px)")
    ax.set_title(
        f"Reprojection error, detections with likelihood > {threshold:g}\n"
        f"{_describe(ds)}; {summary}",
        fontsize="medium",
    )
    ax.grid(True, axis="y", color="0.92", lw=0.6)
    ax.set_axisbelow(True)
    return fig


def report_contact_timing(ds: xr.Dataset, force_plates: xr.DataArray) -> pd.DataFrame | None:
    """The touchdown / lift-off errors of the estimate's contact windows against the plates.

    :func:`wildmotion.evaluation.contact_timing` of ``contact`` and ``force_plates`` at the
    estimate's frame rate (errors in ms NaN without one); None where the estimate has no
    ``contact`` or shares no frame or foot with the plates.
    """
    from wildmotion.evaluation import contact_timing

    if "contact" not in ds.data_vars:
        return None
    fps = frame_rate(ds)
    try:
        return contact_timing(ds["contact"], force_plates, math.nan if fps is None else fps)
    except ValueError:
        return None


def _edge_text(frames: float, ms: float) -> str:
    """``"+1 (+5.0 ms)"`` of an edge error; ``"–"`` where it is not timed."""
    if not math.isfinite(frames):
        return "–"
    text = f"{frames:+.0f}" if frames else "0"
    if not math.isfinite(ms):
        return text
    return f"{text} ({ms:+.1f} ms)" if frames else f"{text} (0 ms)"


def _window_text(start: float, end: float) -> str:
    """``"120–135"`` of a window (frames, inclusive); ``"–"`` where there is none."""
    if not (math.isfinite(start) and math.isfinite(end)):
        return "–"
    return f"{start:.0f}–{end:.0f}"


def plot_contact_timing(table: pd.DataFrame, ds: xr.Dataset | None = None) -> Figure:
    """A table figure of the contact timing errors (:func:`report_contact_timing`).

    One row per stance: its foot and status, the plate's and the fit's windows (camera-1
    frames, inclusive) and the touchdown and lift-off errors (fit minus plate, positive:
    late) in frames and ms; under the title the counts and the median absolute errors
    (:func:`wildmotion.evaluation.contact_timing_summary`).

    Parameters
    ----------
    table : pandas.DataFrame
        A :func:`wildmotion.evaluation.contact_timing` table.
    ds : xarray.Dataset, optional
        The estimate, for the title.

    Returns
    -------
    matplotlib.figure.Figure
        One axes holding the table.
    """
    from wildmotion.evaluation import contact_timing_summary

    summary = contact_timing_summary(table)
    header = ["foot", "status", "plate frames", "fit frames", "touchdown error", "lift-off error"]
    rows = [
        [
            str(r["foot"]),
            str(r["status"]),
            _window_text(float(r["plate_start"]), float(r["plate_end"])),
            _window_text(float(r["start"]), float(r["end"])),
            _edge_text(float(r["touchdown_frames"]), float(r["touchdown_ms"])),
            _edge_text(float(r["liftoff_frames"]), float(r["liftoff_ms"])),
        ]
        for _, r in table.iterrows()
    ]
    fig = Figure(figsize=(8.6, 0.6 + 0.21 * (len(rows) + 1)), layout="constrained")
    ax = fig.subplots(1, 1)
    ax.set_axis_off()
    if rows:
        cells = ax.table(cellText=rows, colLabels=header, loc="upper center", cellLoc="center")
        cells.auto_set_font_size(False)
        cells.set_fontsize(8.5)
        cells.scale(1.0, 1.15)
        for (row, _), cell in cells.get_celld().items():
            cell.set_edgecolor("0.75")
            if row == 0:
                cell.set_facecolor("0.92")
                cell.set_text_props(weight="bold")
    else:
        ax.text(0.5, 0.5, "no stances on the plates", ha="center", va="center")

    def median(edge: str) -> str:
        frames, ms = summary[f"median_{edge}_frames"], summary[f"median_{edge}_ms"]
        if not math.isfinite(frames):
            return "–"
        return f"{frames:.1f} frames" + (f" ({ms:.1f} ms)" if math.isfinite(ms) else "")

    title = "Contact timing, fit against force plates"
    if ds is not None:
        title += f": {_describe(ds)}"
    fig.suptitle(
        f"{title}\n{summary['stances']} plate stances, {summary['missed']} missed, "
        f"{summary['extra']} extra; median |touchdown error| {median('touchdown')}, "
        f"|lift-off error| {median('liftoff')}",
        fontsize="medium",
    )
    return fig


def _save(fig: Figure, path: Path, fmt: str) -> None:
    """Save ``fig`` to ``path`` atomically (temporary file beside it, then ``os.replace``)."""
    dpi = _PNG_DPI if fmt == "png" else "figure"
    atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=dpi))


def write_report(
    ds: xr.Dataset,
    out_dir: Path | str,
    force_plates: xr.DataArray | None = None,
    frame: int | None = None,
    formats: Sequence[str] = ("png", "pdf"),
    truth: xr.Dataset | None = None,
) -> list[Path]:
    """Write every figure that applies to an estimate.

    Figures (file stems): ``grf`` and ``vertical_grf_bw`` (kinetic estimates, the latter with a
    known body weight), ``contact_timing`` (with force plates and the estimate's ``contact``:
    :func:`plot_contact_timing`), ``joint_kinetics`` (with the model's joint panels),
    ``stick_figures``, ``reprojection_frame<N>`` (with the cameras and detections) and
    ``reprojection_errors``; with force plates and ``contact`` also the table
    ``contact_timing.csv`` (the columns of :func:`wildmotion.evaluation.contact_timing`, one
    row per stance, index ``stance``). Each file is written atomically.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate.
    out_dir : pathlib.Path or str
        Output folder, created if needed.
    force_plates : xarray.DataArray, optional
        Measured forces ``(frame, foot, space)`` in N, drawn with the GRF figures.
    frame : int, optional
        Camera-1 frame of the reprojection figure; default the middle frame.
    formats : sequence of str
        File formats (extensions) understood by matplotlib, e.g. ``"png"``, ``"pdf"``, ``"svg"``.
    truth : xarray.Dataset, optional
        A synthetic trial's kinetic truth (``grf`` and ``torque``, see
        :func:`wildmotion.synthetic.folder.read_kinetic_truth`): its GRF is drawn in place of
        force plates (when none are given) and its torques with the estimated ones.

    Returns
    -------
    list of pathlib.Path
        The files written, figure by figure, in the order of ``formats``, then
        ``contact_timing.csv`` where written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fmts = [str(f).lower().lstrip(".") for f in formats]
    figures: list[tuple[str, Callable[[], Figure]]] = []
    forces, labels = force_plates, ("force plate", "force plates")
    if forces is None and truth is not None:
        forces, labels = truth["grf"], ("synthetic truth", "synthetic truth")
    if "grf" in ds.data_vars:
        figures.append(("grf", lambda: plot_grf(ds, forces, labels[0])))
        if body_weight(ds) is not None:
            figures.append(("vertical_grf_bw", lambda: plot_vertical_grf_bw(ds, forces, labels[1])))
    timing = None if force_plates is None else report_contact_timing(ds, force_plates)
    if timing is not None:
        figures.append(("contact_timing", lambda: plot_contact_timing(timing, ds)))
    if "joint_angle" in ds.data_vars and joint_panels(ds):
        torque = None if truth is None else truth["torque"]
        figures.append(("joint_kinetics", lambda: plot_joint_kinetics(ds, torque)))
    if "position" in ds.data_vars:
        figures.append(("stick_figures", lambda: plot_stick_figures(ds)))
    if "cameras" in ds.attrs and all(v in ds.data_vars for v in ("detection", "likelihood")):
        chosen = _resolve_frame(ds, frame)
        figures.append((f"reprojection_frame{chosen}", lambda: plot_reprojection(ds, chosen)))
    if "reprojection_residual" in ds.data_vars and "likelihood" in ds.data_vars:
        figures.append(("reprojection_errors", lambda: plot_reprojection_errors(ds)))
    paths: list[Path] = []
    for stem, make in figures:
        fig = make()
        for fmt in fmts:
            path = out / f"{stem}.{fmt}"
            _save(fig, path, fmt)
            paths.append(path)
    if timing is not None:
        path = out / "contact_timing.csv"
        atomic_write(path, lambda tmp: timing.to_csv(tmp))
        paths.append(path)
    return paths

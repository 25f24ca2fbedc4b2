"""Read force-plate ground reaction forces per foot (``force_plates/grf.csv``).

The file has one row per camera-1 frame and the columns ``frame``, ``time_s`` (optional)
and, for each foot, ``<foot>_Fx_N``, ``<foot>_Fy_N``, ``<foot>_Fz_N`` in newtons (world
axes). Missing values (NaN: e.g. a horizontal component that was not recorded) are kept.
:func:`plate_contacts` finds each foot's contact windows on the plates.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr

from wildmotion.errors import TrialError

_FORCE_COLUMN = re.compile(r"^(?P<foot>.+)_F(?P<axis>[xyz])_N$")
_SPACE = ("x", "y", "z")


def load_force_plates(path: Path) -> xr.DataArray:
    """Read a force-plate GRF table.

    Parameters
    ----------
    path : pathlib.Path
        CSV file with the columns ``frame``, optionally ``time_s``, and
        ``<foot>_F{x,y,z}_N`` for each foot.

    Returns
    -------
    xarray.DataArray
        Forces in N with dims ``("frame", "foot", "space")``; coords ``frame`` (camera-1
        frames), ``foot`` (in column order), ``space`` (``x``, ``y``, ``z``) and, where the
        file has ``time_s``, ``time`` (s) along ``frame``. NaN values are kept.

    Raises
    ------
    TrialError
        If the file cannot be parsed, lacks the ``frame`` column or a force component
        of a foot, or has non-numeric values or non-integer / duplicated frames.

    """
    path = Path(path)
    try:
        table = pd.read_csv(path)
    except FileNotFoundError as err:
        raise TrialError(f"{path}: force-plate file not found") from err
    except Exception as err:  # pandas raises ParserError, EmptyDataError, UnicodeDecodeError...
        raise TrialError(f"{path}: cannot parse as CSV: {err}") from err
    if "frame" not in table.columns:
        raise TrialError(f"{path}: missing column 'frame'; columns: {list(table.columns)}")
    feet: dict[str, dict[str, str]] = {}
    for column in table.columns:
        match = _FORCE_COLUMN.match(str(column))
        if match:
            feet.setdefault(match["foot"], {})[match["axis"]] = str(column)
    if not feet:
        raise TrialError(
            f"{path}: no force columns '<foot>_Fx_N', '<foot>_Fy_N', '<foot>_Fz_N' found; "
            f"columns: {list(table.columns)}"
        )
    incomplete = {f: [a for a in _SPACE if a not in axes] for f, axes in feet.items()}
    incomplete = {f: a for f, a in incomplete.items() if a}
    if incomplete:
        raise TrialError(
            f"{path}: missing force columns "
            + ", ".join(f"{f}_F{a}_N" for f, axes in incomplete.items() for a in axes)
        )
    frames = pd.to_numeric(table["frame"], errors="coerce").to_numpy(dtype=float)
    if not np.all(np.isfinite(frames)) or not np.all(frames == np.round(frames)):
        raise TrialError(f"{path}: column 'frame': expected integer frame numbers")
    frames = frames.astype(np.int64)
    if len(np.unique(frames)) != len(frames):
        raise TrialError(f"{path}: column 'frame': duplicated frame numbers")
    columns = [feet[f][a] for f in feet for a in _SPACE]
    try:
        values = table[columns].astype(float).to_numpy()
    except (TypeError, ValueError) as err:
        raise TrialError(f"{path}: non-numeric force values: {err}") from err
    coords: dict[str, object] = {"frame": frames, "foot": list(feet), "space": list(_SPACE)}
    if "time_s" in table.columns:
        try:
            coords["time"] = ("frame", table["time_s"].astype(float).to_numpy())
        except (TypeError, ValueError) as err:
            raise TrialError(f"{path}: column 'time_s': expected numbers: {err}") from err
    return xr.DataArray(
        values.reshape(len(frames), len(feet), len(_SPACE)),
        dims=("frame", "foot", "space"),
        coords=coords,
        name="grf",
        attrs={"units": "N", "source": str(path)},
    )


@dataclass(frozen=True)
class PlateContact:
    """One foot's contact on the force plates, in the plates' frame numbers (inclusive).

    ``open_start`` / ``open_end``: the window touches the first / last frame with a known
    vertical force, so the touchdown / lift-off may lie outside the record and is not timed.
    """

    foot: str
    start: int
    end: int
    open_start: bool
    open_end: bool


def plate_contacts(plates: xr.DataArray, threshold_n: float = 0.0) -> list[PlateContact]:
    """Contact windows of force-plate data: each run of frames with ``|Fz| > threshold_n``.

    Parameters
    ----------
    plates : xarray.DataArray
        GRF ``(frame, foot, space)`` in N (:func:`load_force_plates`); NaN vertical forces are
        unknown frames (the shared plates leave a trial's last frame unassigned).
    threshold_n : float
        Vertical force (N) above which a foot is loaded. The shared plates are exactly 0 out
        of contact (the default); give raw plate signals a threshold above their noise.

    Returns
    -------
    list of PlateContact
        In foot order, then time order.
    """
    fz = plates.transpose("frame", "foot", "space").sel(space="z")
    frames = fz["frame"].to_numpy().astype(int)
    out = []
    for j, foot in enumerate(fz["foot"].to_numpy()):
        values = fz.to_numpy()[:, j]
        known = np.flatnonzero(np.isfinite(values))
        if known.size == 0:
            continue
        first, last = int(known[0]), int(known[-1])
        loaded = np.isfinite(values) & (np.abs(np.nan_to_num(values)) > threshold_n)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], loaded.astype(int), [0]])))
        for a, b in zip(edges[::2], edges[1::2] - 1, strict=True):
            out.append(
                PlateContact(
                    str(foot), int(frames[a]), int(frames[b]), bool(a <= first), bool(b >= last)
                )
            )
    return out


def write_force_plates(plates: xr.DataArray, path: Path) -> Path:
    """Write a GRF table in the layout :func:`load_force_plates` reads, atomically.

    Parameters
    ----------
    plates : xarray.DataArray
        Forces in N with dims ``("frame", "foot", "space")`` (``space`` ``x``, ``y``, ``z``);
        a ``time`` coordinate along ``frame`` becomes the ``time_s`` column. NaN is written
        as an empty field.
    path : pathlib.Path
        The CSV file.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    from wildmotion.io.files import atomic_write

    table = plates.transpose("frame", "foot", "space").sel(space=list(_SPACE))
    columns: dict[str, np.ndarray] = {"frame": table["frame"].to_numpy().astype(np.int64)}
    if "time" in table.coords:
        columns["time_s"] = table["time"].to_numpy().astype(float)
    for j, foot in enumerate(table["foot"].to_numpy()):
        for a, axis in enumerate(_SPACE):
            columns[f"{foot}_F{axis}_N"] = table.to_numpy()[:, j, a]
    path = Path(path)
    atomic_write(path, lambda tmp: pd.DataFrame(columns).to_csv(tmp, index=False))
    return path

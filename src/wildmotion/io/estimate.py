"""Read and write estimates (``estimate.nc``) and the shared reference solutions (``.npz``).

The estimate's layout (coordinates, variables, units and attributes) is
:mod:`wildmotion.model.estimate`; :func:`read_estimate` checks a file against it.

netCDF attributes hold only strings, numbers and numeric arrays: on write, dicts, lists, tuples and
``None`` are JSON-encoded and booleans stored as integers; :func:`read_estimate` decodes them again.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from wildmotion.io.files import atomic_write
from wildmotion.model.estimate import validate_estimate

#: Attribute naming the attributes that were JSON-encoded on write.
JSON_ATTRS_KEY = "wildmotion_json_attrs"
#: Attribute naming the attributes that were booleans before being stored as integers.
BOOL_ATTRS_KEY = "wildmotion_bool_attrs"
#: Attribute marking a file written by :func:`write_estimate`.
FORMAT_KEY = "wildmotion_format"
FORMAT_VERSION_KEY = "wildmotion_format_version"
FORMAT_NAME = "estimate"
FORMAT_VERSION = 1

_POLYGON = ("+x", "+y", "-x", "-y")


def _json_default(value: Any) -> Any:
    """Convert numpy values and paths for :func:`json.dumps`."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"attribute value of type {type(value).__name__} is not JSON serialisable")


def _encode_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """Make attributes storable in netCDF, recording what was encoded."""
    out: dict[str, Any] = {}
    json_names: list[str] = []
    bool_names: list[str] = []
    for key, value in attrs.items():
        if key in (JSON_ATTRS_KEY, BOOL_ATTRS_KEY):
            continue
        if isinstance(value, bool | np.bool_):
            out[key] = int(value)
            bool_names.append(key)
        elif value is None or isinstance(value, Mapping | list | tuple):
            out[key] = json.dumps(value, default=_json_default)
            json_names.append(key)
        elif isinstance(value, Path):
            out[key] = str(value)
        elif isinstance(value, np.ndarray) and value.dtype == bool:
            out[key] = value.astype(np.int8)
        else:
            out[key] = value
    if json_names:
        out[JSON_ATTRS_KEY] = json.dumps(json_names)
    if bool_names:
        out[BOOL_ATTRS_KEY] = json.dumps(bool_names)
    return out


def decode_attrs(attrs: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Attributes as a file stores them (:func:`_encode_attrs`) back as they were.

    ``where`` names the file in the error of an attribute that is not valid JSON.
    """
    out = dict(attrs)
    json_names = json.loads(out.pop(JSON_ATTRS_KEY, "[]"))
    bool_names = json.loads(out.pop(BOOL_ATTRS_KEY, "[]"))
    for key in json_names:
        if key in out:
            try:
                out[key] = json.loads(out[key])
            except (TypeError, json.JSONDecodeError) as err:
                raise ValueError(f"{where}: attribute {key!r} is not valid JSON") from err
    for key in bool_names:
        if key in out:
            out[key] = bool(out[key])
    for key, value in out.items():
        if isinstance(value, np.generic):
            out[key] = value.item()
    return out


def write_estimate(ds: xr.Dataset, path: Path) -> None:
    """Write an estimate to a netCDF file (engine ``h5netcdf``), atomically.

    The dataset is written to a temporary file in the destination directory, which then replaces
    ``path`` in one step: on any failure the temporary file is removed and an existing ``path``
    is left untouched. The parent directory is created if needed. The input is not modified.

    Parameters
    ----------
    ds : xarray.Dataset
        The estimate (layout: :mod:`wildmotion.model.estimate`).
    path : pathlib.Path
        Destination file, conventionally ``estimate.nc``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = ds.copy(deep=False)
    out.attrs = _encode_attrs(ds.attrs)
    out.attrs[FORMAT_KEY] = FORMAT_NAME
    out.attrs[FORMAT_VERSION_KEY] = FORMAT_VERSION
    for name in out.variables:
        out.variables[name].attrs = _encode_attrs(ds.variables[name].attrs)
    atomic_write(path, lambda tmp: out.to_netcdf(tmp, engine="h5netcdf"))


def write_json(obj: Any, path: Path) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    text = json.dumps(obj, indent=2, allow_nan=False)
    atomic_write(Path(path), lambda tmp: tmp.write_text(text + "\n"))


def read_estimate(path: Path | str) -> xr.Dataset:
    """Read an estimate written by :func:`write_estimate`.

    The data are loaded into memory and the file is closed; JSON-encoded and boolean attributes
    are decoded.

    Parameters
    ----------
    path : pathlib.Path or str
        The netCDF file.

    Returns
    -------
    xarray.Dataset
        The estimate.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``path`` is not a netCDF file or does not follow the estimate layout
        (:func:`wildmotion.model.estimate.validate_estimate`: no
        ``position(frame, keypoint, space)``, or a variable with other dims).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"estimate file not found: {path}")
    try:
        with xr.open_dataset(
            path, engine="h5netcdf", decode_times=False, decode_timedelta=False
        ) as opened:
            ds = opened.load()
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is not a readable netCDF estimate file: {err}") from err
    validate_estimate(ds, str(path))
    ds.attrs = decode_attrs(ds.attrs, str(path))
    ds.attrs.pop(FORMAT_KEY, None)
    ds.attrs.pop(FORMAT_VERSION_KEY, None)
    for name in ds.variables:
        ds.variables[name].attrs = decode_attrs(ds.variables[name].attrs, f"{path}:{name}")
    return ds


def _is_floating_base(name: str) -> bool:
    """Whether a relative coordinate name is one of the floating-base coordinates."""
    return name in ("x", "y", "z") or (name.endswith("_base") and "-" not in name)


def _torque_components(names: np.ndarray, sizes: np.ndarray) -> list[str]:
    """Expand torque block names: a block of size n > 1 gives ``name[0]`` .. ``name[n-1]``."""
    out: list[str] = []
    for name, size in zip(names, sizes, strict=True):
        out.extend([str(name)] if int(size) == 1 else [f"{name}[{i}]" for i in range(int(size))])
    return out


def read_reference_npz(path: Path | str) -> xr.Dataset:
    """Read a shared reference solution (``reference/*.npz``) in the estimate layout.

    Node ``k`` of the solution becomes camera-1 frame ``start_frame + k``; ``time`` is
    ``frame / fps`` (the time base of the force-plate tables).

    Variables, where the file has the corresponding key:

    - ``position(frame, keypoint, space)`` in m (``positions``, ``marker_names``);
    - ``q``, ``dq``, ``ddq`` ``(frame, dof)`` (``q_names``: base x, y, z then absolute angles);
    - ``x(frame, x_dof)`` relative coordinates (``x_names``) and ``joint_angle(frame, joint)``,
      the entries of ``x`` other than the floating base (``x``, ``y``, ``z``, ``phi_base``,
      ``theta_base``, ``psi_base``), in rad;
    - ``reprojection_residual(frame, view, keypoint, uv)`` in px, views ``cam<c>`` from
      ``residual_cams``;
    - ``com_position(frame, space)``, ``com_velocity(frame, space)`` (NaN at the last frame: the
      file has one row fewer);
    - ``torque_bw(frame, torque_component)`` in N m per body weight (blocks expanded, see
      ``tau_names`` / ``tau_sizes``), ``grf_bw(frame, foot, space)`` and
      ``grf_polygon_bw(frame, foot, polygon)`` in body weights, ``foot_height_m(frame, foot)``
      (feet named by the file's ``feet`` without the suffix ``_foot``, else numbered).

    Parameters
    ----------
    path : pathlib.Path or str
        The ``.npz`` file.

    Returns
    -------
    xarray.Dataset
        The reference, with attrs ``method`` (file stem), ``fps``, ``start_frame``, ``objective``,
        ``solve_time_s``, ``source`` and ``trial`` (trial folder name).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"reference file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as err:
        raise ValueError(f"{path} is not a readable .npz file: {err}") from err
    for key in ("positions", "marker_names", "start_frame", "fps"):
        if key not in data:
            raise ValueError(f"{path} is not a reference solution: key {key!r} is missing")
    positions = np.asarray(data["positions"], dtype=float)
    n = positions.shape[0]
    fps = float(data["fps"])
    frame = int(data["start_frame"]) + np.arange(n)
    coords: dict[str, Any] = {
        "frame": frame,
        "time": ("frame", frame / fps),
        "keypoint": [str(m) for m in data["marker_names"]],
        "space": ["x", "y", "z"],
    }
    ds = xr.Dataset(coords=coords)
    ds["position"] = (("frame", "keypoint", "space"), positions, {"units": "m"})
    if "q" in data and "q_names" in data:
        ds = ds.assign_coords(dof=[str(s) for s in data["q_names"]])
        for key in ("q", "dq", "ddq"):
            if key in data:
                ds[key] = (("frame", "dof"), np.asarray(data[key], dtype=float))
    if "x" in data and "x_names" in data:
        x_names = [str(s) for s in data["x_names"]]
        x = np.asarray(data["x"], dtype=float)
        ds = ds.assign_coords(x_dof=x_names)
        ds["x"] = (("frame", "x_dof"), x)
        keep = [i for i, s in enumerate(x_names) if not _is_floating_base(s)]
        ds = ds.assign_coords(joint=[x_names[i] for i in keep])
        ds["joint_angle"] = (("frame", "joint"), x[:, keep], {"units": "rad"})
    if "residual_px" in data and "residual_cams" in data:
        ds = ds.assign_coords(view=[f"cam{int(c)}" for c in data["residual_cams"]], uv=["u", "v"])
        ds["reprojection_residual"] = (
            ("frame", "view", "keypoint", "uv"),
            np.asarray(data["residual_px"], dtype=float),
            {"units": "px", "definition": "projection - detection"},
        )
    if "com_pos" in data and np.ndim(data["com_pos"]) == 2:
        ds["com_position"] = (
            ("frame", "space"),
            np.asarray(data["com_pos"], float),
            {"units": "m"},
        )
    if "com_vel" in data and np.ndim(data["com_vel"]) == 2:
        vel = np.full((n, 3), np.nan)
        com_vel = np.asarray(data["com_vel"], dtype=float)
        vel[: com_vel.shape[0]] = com_vel
        ds["com_velocity"] = (("frame", "space"), vel, {"units": "m/s"})
    tau = np.asarray(data.get("tau", np.zeros((n, 0))), dtype=float)
    if tau.size and "tau_names" in data and "tau_sizes" in data:
        components = _torque_components(data["tau_names"], data["tau_sizes"])
        ds = ds.assign_coords(torque_component=components)
        ds["torque_bw"] = (("frame", "torque_component"), tau, {"units": "N m / body weight"})
    if "grf_bw" in data:
        grf_bw = np.asarray(data["grf_bw"], dtype=float)
        feet = (
            [str(f).removesuffix("_foot") for f in data["feet"]]
            if "feet" in data
            else [str(i) for i in range(grf_bw.shape[1])]
        )
        ds = ds.assign_coords(foot=feet)
        ds["grf_bw"] = (
            ("frame", "foot", "space"),
            grf_bw,
            {"units": "body weight"},
        )
        if "grf_polygon_bw" in data:
            ds = ds.assign_coords(polygon=list(_POLYGON))
            ds["grf_polygon_bw"] = (
                ("frame", "foot", "polygon"),
                np.asarray(data["grf_polygon_bw"], dtype=float),
                {"units": "body weight"},
            )
        if "foot_height_m" in data:
            ds["foot_height_m"] = (
                ("frame", "foot"),
                np.asarray(data["foot_height_m"], dtype=float),
                {"units": "m"},
            )
    ds["time"].attrs["units"] = "s"
    ds.attrs = {
        "trial": path.parent.parent.name if path.parent.name == "reference" else "",
        "method": path.stem,
        "fps": fps,
        "start_frame": int(data["start_frame"]),
    }
    if "obj_cost" in data:
        ds.attrs["objective"] = float(data["obj_cost"])
    if "processing_time_s" in data:
        ds.attrs["solve_time_s"] = float(data["processing_time_s"])
    if "source" in data:
        ds.attrs["source"] = str(data["source"])
    return ds

"""Read and write multi-camera calibrations.

Two formats are supported, both with the world-to-camera convention
``x_cam = R X_world + t`` (metres):

- AcinoSet scene JSON (``<C>_cam_scene_sba.json``)::

      {"camera_resolution": [W, H],
       "cameras": [{"k": 3x3, "d": 4x1, "r": 3x3, "t": 3x1}, ...]}

  fisheye cameras (``cv2.fisheye``, ``d = [k1, k2, k3, k4]``), one image size for all. The
  file has no camera names: they are given by the caller, in file order.
- Anipose TOML (``calibration.toml``, as written by ``aniposelib``): one table per camera
  (``[cam_0]``, ``[cam_1]``, ...) with ``name``, ``size = [W, H]``, ``matrix`` (3x3),
  ``distortions`` (``[k1, k2, p1, p2, k3]``; four fisheye coefficients where
  ``fisheye = true``), ``rotation`` (Rodrigues vector) and ``translation``. A
  ``[metadata]`` table is ignored.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from wildmotion.cameras import Camera, CameraRig
from wildmotion.errors import TrialError

#: Tolerance on ``R R^T = I`` for a calibration's rotation matrices.
ROTATION_TOLERANCE = 1e-6


def read_calibration(path: Path, camera_names: list[str] | None = None) -> CameraRig:
    """Read a calibration file, choosing the format by its suffix.

    Parameters
    ----------
    path : pathlib.Path
        AcinoSet scene file (``.json``) or Anipose calibration (``.toml``).
    camera_names : list of str, optional
        Camera names in the order wanted for the rig (e.g. the trial metadata order).
        For JSON files they name the cameras in file order (default ``cam1``, ``cam2``,
        ...); for TOML files they are matched to the ``name`` fields and the rig is
        reordered accordingly (default: file order).

    Returns
    -------
    CameraRig
        The cameras, in the order of ``camera_names`` where given.

    Raises
    ------
    TrialError
        If the file is missing, cannot be parsed, lacks a field or has a field of the
        wrong shape, or if its cameras do not match ``camera_names``.

    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".json":
        return read_acinoset_json(path, camera_names)
    if suffix == ".toml":
        return read_anipose_toml(path, camera_names)
    raise TrialError(
        f"{path}: unsupported calibration file type {path.suffix!r}; expected an AcinoSet "
        "scene '.json' or an Anipose '.toml' file"
    )


def read_acinoset_json(path: Path, camera_names: list[str] | None = None) -> CameraRig:
    """Read an AcinoSet scene JSON file as fisheye cameras.

    Parameters
    ----------
    path : pathlib.Path
        Scene file with ``camera_resolution`` and ``cameras`` (``k``, ``d``, ``r``, ``t``).
    camera_names : list of str, optional
        Names of the cameras in file order; their number must match the file. Default
        ``cam1``, ``cam2``, ...

    Returns
    -------
    CameraRig
        Fisheye cameras in file order.

    Raises
    ------
    TrialError
        If the file cannot be parsed, a field is missing or malformed, or the number of
        cameras differs from ``camera_names``.

    """
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, dict):
        raise TrialError(f"{path}: expected a JSON object at the top level")
    size = _image_size(_field(data, "camera_resolution", path, "camera_resolution"), path)
    cams = _field(data, "cameras", path, "cameras")
    if not isinstance(cams, list) or not cams:
        raise TrialError(f"{path}: field 'cameras': expected a non-empty list of cameras")
    if camera_names is None:
        camera_names = [f"cam{i + 1}" for i in range(len(cams))]
    if len(cams) != len(camera_names):
        raise TrialError(
            f"{path}: field 'cameras' has {len(cams)} cameras, but {len(camera_names)} camera "
            f"names were given ({list(camera_names)})"
        )
    cameras = []
    for i, (entry, name) in enumerate(zip(cams, camera_names, strict=True)):
        where = f"cameras[{i}]"
        if not isinstance(entry, dict):
            raise TrialError(f"{path}: field '{where}': expected an object with k, d, r, t")
        matrix = _intrinsics(_field(entry, "k", path, f"{where}.k"), path, f"{where}.k")
        dist = _array(_field(entry, "d", path, f"{where}.d"), path, f"{where}.d", (4,))
        rot = _rotation(_field(entry, "r", path, f"{where}.r"), path, f"{where}.r")
        trans = _array(_field(entry, "t", path, f"{where}.t"), path, f"{where}.t", (3,))
        cameras.append(Camera(name, "fisheye", matrix, dist, rot, trans, size))
    return CameraRig(cameras)


def read_anipose_toml(path: Path, camera_names: list[str] | None = None) -> CameraRig:
    """Read an Anipose calibration TOML file.

    Parameters
    ----------
    path : pathlib.Path
        Calibration with one table per camera; a ``[metadata]`` table is ignored.
    camera_names : list of str, optional
        Camera names in the order wanted; they must be exactly the ``name`` fields of the
        file. Default: file order.

    Returns
    -------
    CameraRig
        Pinhole cameras (fisheye where a table has ``fisheye = true``).

    Raises
    ------
    TrialError
        If the file cannot be parsed, a field is missing or malformed, or the camera
        names differ from ``camera_names``.

    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as err:
        raise TrialError(f"{path}: calibration file not found") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise TrialError(f"{path}: malformed TOML: {err}") from err
    tables = {k: v for k, v in data.items() if k != "metadata" and isinstance(v, dict)}
    if not tables:
        raise TrialError(f"{path}: no camera tables ([cam_0], [cam_1], ...) found")
    cameras = []
    for key, entry in tables.items():
        where = f"[{key}]"
        name = _field(entry, "name", path, f"{where}.name")
        if not isinstance(name, str) or not name:
            raise TrialError(f"{path}: field '{where}.name': expected a non-empty string")
        size = _image_size(_field(entry, "size", path, f"{where}.size"), path, f"{where}.size")
        fisheye = entry.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise TrialError(f"{path}: field '{where}.fisheye': expected true or false")
        matrix = _intrinsics(
            _field(entry, "matrix", path, f"{where}.matrix"), path, f"{where}.matrix"
        )
        dist_where = f"{where}.distortions"
        dist = np.asarray(
            _array(_field(entry, "distortions", path, dist_where), path, dist_where)
        ).ravel()
        allowed = (4,) if fisheye else (4, 5)
        if dist.size not in allowed:
            expected = "[k1, k2, k3, k4]" if fisheye else "[k1, k2, p1, p2, k3]"
            raise TrialError(
                f"{path}: field '{dist_where}': expected {expected}, got {dist.size} values"
            )
        rvec = _array(
            _field(entry, "rotation", path, f"{where}.rotation"), path, f"{where}.rotation", (3,)
        )
        rot, _ = cv2.Rodrigues(rvec.reshape(3, 1))
        trans = _array(
            _field(entry, "translation", path, f"{where}.translation"),
            path,
            f"{where}.translation",
            (3,),
        )
        model = "fisheye" if fisheye else "pinhole"
        cameras.append(Camera(name, model, matrix, dist, rot, trans, size))
    names = [c.name for c in cameras]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise TrialError(f"{path}: camera names {duplicated} appear more than once")
    if camera_names is None:
        return CameraRig(cameras)
    if sorted(names) != sorted(camera_names) or len(names) != len(camera_names):
        raise TrialError(
            f"{path}: the 'name' fields {names} differ from the expected cameras "
            f"{list(camera_names)}; missing: {[n for n in camera_names if n not in names]}, "
            f"unexpected: {[n for n in names if n not in camera_names]}"
        )
    by_name = {c.name: c for c in cameras}
    return CameraRig([by_name[n] for n in camera_names])


def write_anipose_toml(rig: CameraRig, path: Path) -> None:
    """Write a rig as an Anipose calibration TOML file.

    Parameters
    ----------
    rig : CameraRig
        Cameras to write, as tables ``[cam_0]``, ``[cam_1]``, ... in rig order. Fisheye
        cameras are written with ``fisheye = true`` (as ``aniposelib`` does).
    path : pathlib.Path
        Output file.

    """
    lines: list[str] = []
    for i, cam in enumerate(rig.cameras):
        rvec, _ = cv2.Rodrigues(np.asarray(cam.rotation, dtype=float))
        lines += [
            f"[cam_{i}]",
            f"name = {_toml_string(cam.name)}",
            f"size = {_toml_value([int(s) for s in cam.image_size])}",
            f"matrix = {_toml_value(cam.matrix.tolist())}",
            f"distortions = {_toml_value(cam.distortion.tolist())}",
            f"rotation = {_toml_value(rvec.ravel().tolist())}",
            f"translation = {_toml_value(cam.translation.tolist())}",
        ]
        if cam.model == "fisheye":
            lines.append("fisheye = true")
        lines.append("")
    Path(path).write_text("\n".join(lines), encoding="utf-8")


def write_acinoset_json(rig: CameraRig, path: Path, timestamp: str | None = None) -> None:
    """Write a rig of fisheye cameras as an AcinoSet scene JSON file.

    Parameters
    ----------
    rig : CameraRig
        Fisheye cameras sharing one image size, written in rig order (names are not
        stored by the format).
    path : pathlib.Path
        Output file.
    timestamp : str, optional
        Value of the ``timestamp`` field; omitted if not given.

    Raises
    ------
    ValueError
        If a camera is not fisheye or the cameras have different image sizes.

    """
    not_fisheye = [c.name for c in rig.cameras if c.model != "fisheye"]
    if not_fisheye:
        raise ValueError(
            f"AcinoSet scene files hold fisheye cameras only; not fisheye: {not_fisheye}"
        )
    sizes = {tuple(c.image_size) for c in rig.cameras}
    if len(sizes) > 1:
        raise ValueError(f"AcinoSet scene files hold one image size; the rig has {sorted(sizes)}")
    data: dict[str, Any] = {}
    if timestamp is not None:
        data["timestamp"] = timestamp
    data["camera_resolution"] = [int(s) for s in rig.cameras[0].image_size] if rig.cameras else []
    data["cameras"] = [
        {
            "k": c.matrix.tolist(),
            "d": c.distortion.reshape(4, 1).tolist(),
            "r": c.rotation.tolist(),
            "t": c.translation.reshape(3, 1).tolist(),
        }
        for c in rig.cameras
    ]
    Path(path).write_text(json.dumps(data), encoding="utf-8")


def _load_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise TrialError(f"{path}: calibration file not found") from err
    except UnicodeDecodeError as err:
        raise TrialError(f"{path}: not a UTF-8 text file: {err}") from err
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise TrialError(f"{path}: malformed JSON: {err}") from err


def _field(mapping: dict[str, Any], key: str, path: Path, where: str) -> Any:
    if key not in mapping:
        raise TrialError(f"{path}: missing field '{where}'")
    return mapping[key]


def _array(value: Any, path: Path, where: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Convert to a finite float array; with ``shape``, accept any layout of that many values.

    A 3x1 column, as AcinoSet writes ``t``, is accepted for shape ``(3,)``; 3x3 matrices
    must be 3x3.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise TrialError(f"{path}: field '{where}': expected numbers, got {value!r}") from err
    if shape is not None:
        accepted = {shape, (shape[0], 1), (1, shape[0])} if len(shape) == 1 else {shape}
        if arr.shape not in accepted:
            expected = "x".join(str(s) for s in shape) if len(shape) > 1 else f"{shape[0]} values"
            raise TrialError(f"{path}: field '{where}': expected {expected}, got shape {arr.shape}")
        arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise TrialError(f"{path}: field '{where}': non-finite values {arr.tolist()}")
    return arr


def _intrinsics(value: Any, path: Path, where: str) -> np.ndarray:
    k = _array(value, path, where, (3, 3))
    if k[0, 1] != 0 or k[1, 0] != 0 or not np.allclose(k[2], [0.0, 0.0, 1.0], rtol=0, atol=1e-12):
        raise TrialError(
            f"{path}: field '{where}': expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] "
            f"(zero skew), got {k.tolist()}"
        )
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise TrialError(
            f"{path}: field '{where}': focal lengths must be positive, got {k.tolist()}"
        )
    return k


def _rotation(value: Any, path: Path, where: str) -> np.ndarray:
    r = _array(value, path, where, (3, 3))
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > ROTATION_TOLERANCE or np.linalg.det(r) <= 0:
        raise TrialError(
            f"{path}: field '{where}': not a rotation matrix (|R R^T - I| = {err:.2g}, "
            f"det = {np.linalg.det(r):.6g})"
        )
    return r


def _image_size(value: Any, path: Path, where: str = "camera_resolution") -> tuple[int, int]:
    ok = (
        isinstance(value, Sequence)
        and not isinstance(value, str)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and all(float(v).is_integer() and v > 0 for v in value)
    )
    if not ok:
        raise TrialError(
            f"{path}: field '{where}': expected [width, height] in pixels, got {value!r}"
        )
    return int(value[0]), int(value[1])


def _toml_string(text: str) -> str:
    escapes = {'"': '\\"', "\\": "\\\\", "\n": "\\n", "\t": "\\t", "\r": "\\r"}
    out = []
    for ch in text:
        if ch in escapes:
            out.append(escapes[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    raise TypeError(f"cannot write {type(value).__name__} to TOML")

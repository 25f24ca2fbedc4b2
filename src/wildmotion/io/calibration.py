"""Read and write multi-camera calibrations.

Three formats are supported, all with the world-to-camera convention
``x_cam = R X_world + t`` (the rig is in metres):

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
- OpenCV FileStorage YAML as used by JARVIS (JARVIS-HybridNet / JARVIS AnnotationTool): a
  folder with one ``<camera>.yaml`` per camera, see :func:`read_opencv_yaml`.

Every format's translations are in the unit of its calibration board, converted to metres on
reading (``units``; a trial's metadata gives it as ``calibration_units``). Unless told, each
format is read in the unit it means by default (:data:`FORMAT_UNITS`): metres for Anipose TOML
and AcinoSet JSON, millimetres for JARVIS YAML. An Anipose file calibrated with a board given in
millimetres (as sleap-anipose writes them) holds millimetres: read it with ``units="mm"``.
"""

from __future__ import annotations

import json
import logging
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from wildmotion.errors import TrialError
from wildmotion.io.files import atomic_write
from wildmotion.model.cameras import Camera, CameraRig

#: Tolerance on ``R R^T = I`` for a calibration's rotation matrices.
ROTATION_TOLERANCE = 1e-6
#: File suffixes read as OpenCV YAML calibrations (one camera per file).
YAML_SUFFIXES = (".yaml", ".yml")
#: Length units understood by the readers and writers, in metres.
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: The unit of each format's translations where none is given: its meaning by default.
FORMAT_UNITS = {"Anipose TOML": "m", "AcinoSet JSON": "m", "OpenCV YAML (JARVIS)": "mm"}

log = logging.getLogger(__name__)


def calibration_format(path: Path) -> str:
    """The format of a calibration file or folder, a key of :data:`FORMAT_UNITS`.

    Parameters
    ----------
    path : pathlib.Path
        A ``.toml`` or ``.json`` file, a ``.yaml`` / ``.yml`` file or a folder of them.

    Returns
    -------
    str
        ``"Anipose TOML"``, ``"AcinoSet JSON"`` or ``"OpenCV YAML (JARVIS)"``.

    Raises
    ------
    TrialError
        If the suffix is none of these (and the path is not a folder).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if path.is_dir() or suffix in YAML_SUFFIXES:
        return "OpenCV YAML (JARVIS)"
    if suffix == ".json":
        return "AcinoSet JSON"
    if suffix == ".toml":
        return "Anipose TOML"
    raise TrialError(
        f"{path}: unsupported calibration file type {path.suffix!r}; expected an AcinoSet "
        "scene '.json', an Anipose '.toml' file, or OpenCV '.yaml' file(s) (JARVIS)"
    )


def default_units(path: Path) -> str:
    """The unit a calibration's translations are read in unless told (:data:`FORMAT_UNITS`).

    Parameters
    ----------
    path : pathlib.Path
        Calibration file or folder (see :func:`calibration_format`).

    Returns
    -------
    str
        ``"m"`` for Anipose TOML and AcinoSet JSON, ``"mm"`` for OpenCV YAML (JARVIS).

    Raises
    ------
    TrialError
        If the format is not known.
    """
    return FORMAT_UNITS[calibration_format(path)]


def length_scale(units: str | float) -> float:
    """Metres per unit of ``units``.

    Parameters
    ----------
    units : str or float
        A name of :data:`LENGTH_UNITS` (``"m"``, ``"cm"``, ``"mm"``) or a positive number of
        metres per unit.

    Returns
    -------
    float
        Metres per unit.

    Raises
    ------
    TrialError
        If ``units`` is neither.
    """
    return _length_scale(units)


def read_calibration(
    path: Path, camera_names: list[str] | None = None, units: str | float | None = None
) -> CameraRig:
    """Read a calibration file or folder, choosing the format by its suffix.

    Parameters
    ----------
    path : pathlib.Path
        AcinoSet scene file (``.json``), Anipose calibration (``.toml``), or OpenCV YAML
        as used by JARVIS: a folder of ``<camera>.yaml`` files or a single such file.
    camera_names : list of str, optional
        Camera names in the order wanted for the rig (e.g. the trial metadata order).
        For JSON files they name the cameras in file order (default ``cam1``, ``cam2``,
        ...); for TOML files they are matched to the ``name`` fields and the rig is
        reordered accordingly (default: file order); for YAML they select and order the
        files by stem (default: all files, sorted by name).
    units : str or float, optional
        Unit of the file's translations: ``"m"``, ``"cm"``, ``"mm"`` or metres per file unit.
        Default: the format's own (:func:`default_units`: metres for TOML and JSON, ``"mm"``
        for YAML, as JARVIS writes).

    Returns
    -------
    CameraRig
        The cameras, in the order of ``camera_names`` where given; translations in metres.

    Raises
    ------
    TrialError
        If the file is missing, cannot be parsed, lacks a field or has a field of the
        wrong shape, if its cameras do not match ``camera_names``, or if ``units`` is not a
        unit.

    """
    path = Path(path)
    kind = calibration_format(path)
    units = FORMAT_UNITS[kind] if units is None else units
    try:
        _length_scale(units)
    except TrialError as err:
        raise TrialError(f"{path}: {err}") from None
    if kind == "OpenCV YAML (JARVIS)":
        return read_opencv_yaml(path, camera_names, units=units)
    if kind == "AcinoSet JSON":
        return read_acinoset_json(path, camera_names, units=units)
    return read_anipose_toml(path, camera_names, units=units)


def read_acinoset_json(
    path: Path, camera_names: list[str] | None = None, units: str | float = "m"
) -> CameraRig:
    """Read an AcinoSet scene JSON file as fisheye cameras.

    Parameters
    ----------
    path : pathlib.Path
        Scene file with ``camera_resolution`` and ``cameras`` (``k``, ``d``, ``r``, ``t``).
    camera_names : list of str, optional
        Names of the cameras in file order; their number must match the file. Default
        ``cam1``, ``cam2``, ...
    units : str or float, optional
        Unit of ``t``: ``"m"`` (default, as AcinoSet writes), ``"cm"``, ``"mm"`` or metres
        per file unit.

    Returns
    -------
    CameraRig
        Fisheye cameras in file order.

    Raises
    ------
    TrialError
        If the file cannot be parsed, a field is missing or malformed, the number of
        cameras differs from ``camera_names``, or ``units`` is not a unit.

    """
    path = Path(path)
    scale = _length_scale(units)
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
        trans = _metres(trans, scale, path, f"{where}.t")
        cameras.append(Camera(name, "fisheye", matrix, dist, rot, trans, size))
    return CameraRig(cameras)


def read_anipose_toml(
    path: Path, camera_names: list[str] | None = None, units: str | float = "m"
) -> CameraRig:
    """Read an Anipose calibration TOML file.

    Parameters
    ----------
    path : pathlib.Path
        Calibration with one table per camera; a ``[metadata]`` table is ignored.
    camera_names : list of str, optional
        Camera names in the order wanted; they must be exactly the ``name`` fields of the
        file. Default: file order.
    units : str or float, optional
        Unit of ``translation``: ``"m"`` (default, as aniposelib writes with a board in
        metres), ``"cm"``, ``"mm"`` (sleap-anipose with a board in millimetres) or metres per
        file unit.

    Returns
    -------
    CameraRig
        Pinhole cameras (fisheye where a table has ``fisheye = true``).

    Raises
    ------
    TrialError
        If the file cannot be parsed, a field is missing or malformed, the camera names
        differ from ``camera_names`` (the message shows each table's name), or ``units`` is
        not a unit.

    """
    path = Path(path)
    scale = _length_scale(units)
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
        if not np.isfinite(rot).all():  # an angle too large for its norm to be computed
            raise TrialError(
                f"{path}: field '{where}.rotation': expected a Rodrigues vector (radians), got "
                f"{rvec.tolist()}, of no finite rotation"
            )
        trans = _array(
            _field(entry, "translation", path, f"{where}.translation"),
            path,
            f"{where}.translation",
            (3,),
        )
        model = "fisheye" if fisheye else "pinhole"
        trans = _metres(trans, scale, path, f"{where}.translation")
        cameras.append(Camera(name, model, matrix, dist, rot, trans, size))
    names = [c.name for c in cameras]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise TrialError(f"{path}: camera names {duplicated} appear more than once")
    if camera_names is None:
        return CameraRig(cameras)
    if sorted(names) != sorted(camera_names) or len(names) != len(camera_names):
        listing = ", ".join(
            f"[{key}] name = {c.name!r}" for key, c in zip(tables, cameras, strict=True)
        )
        raise TrialError(
            f"{path}: the 'name' fields {names} differ from the expected cameras "
            f"{list(camera_names)}; missing: {[n for n in camera_names if n not in names]}, "
            f"unexpected: {[n for n in names if n not in camera_names]}. The file's tables: "
            f"{listing}; rename the tables' 'name' fields (or the cameras expected, e.g. "
            "metadata.json 'cameras' and the pose files) so that they match"
        )
    by_name = {c.name: c for c in cameras}
    return CameraRig([by_name[n] for n in camera_names])


#: Output formats of :func:`write_calibration`, by the suffix of the output path.
CALIBRATION_FORMATS = {
    ".toml": "Anipose TOML",
    ".json": "AcinoSet scene JSON (fisheye cameras of one image size)",
    "": "a folder of OpenCV YAML files, one per camera (JARVIS; translations in mm)",
}


def check_calibration_path(path: Path) -> None:
    """Raise ``ValueError``, naming the formats, where :func:`write_calibration` cannot write."""
    if Path(path).suffix.lower() not in CALIBRATION_FORMATS:
        choices = "; ".join(f"{k or 'no suffix'}: {v}" for k, v in CALIBRATION_FORMATS.items())
        raise ValueError(f"{path}: unsupported calibration output ({choices})")


def write_calibration(rig: CameraRig, path: Path) -> None:
    """Write a rig in the format given by the path's suffix (:data:`CALIBRATION_FORMATS`).

    Parameters
    ----------
    rig : CameraRig
        The cameras, in rig order.
    path : pathlib.Path
        ``.toml`` (Anipose), ``.json`` (AcinoSet scene) or a folder without suffix
        (``<camera>.yaml`` files, as JARVIS reads them). Parent folders are created.

    Raises
    ------
    ValueError
        If the suffix is none of these, or the rig cannot be held by the format (AcinoSet:
        fisheye cameras of one image size; OpenCV YAML: pinhole cameras).
    """
    path = Path(path)
    check_calibration_path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            write_anipose_toml(rig, path)
        elif suffix == ".json":
            write_acinoset_json(rig, path)
        else:
            write_opencv_yaml(rig, path)
    except ValueError as err:
        raise ValueError(f"{path}: {err}; write a .toml file instead") from err


def write_anipose_toml(rig: CameraRig, path: Path, units: str | float = "m") -> None:
    """Write a rig as an Anipose calibration TOML file.

    Parameters
    ----------
    rig : CameraRig
        Cameras to write, as tables ``[cam_0]``, ``[cam_1]``, ... in rig order. Fisheye
        cameras are written with ``fisheye = true`` (as ``aniposelib`` does).
    path : pathlib.Path
        Output file.
    units : str or float, optional
        Unit of the translations written: ``"m"`` (default), ``"cm"``, ``"mm"`` or metres
        per unit (a file in another unit than metres reads right with that ``units``).

    Raises
    ------
    ValueError
        If ``units`` is not a unit.

    """
    scale = _length_scale(units, error=ValueError)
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
            f"translation = {_toml_value((cam.translation / scale).tolist())}",
        ]
        if cam.model == "fisheye":
            lines.append("fisheye = true")
        lines.append("")
    text = "\n".join(lines)
    atomic_write(Path(path), lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_acinoset_json(
    rig: CameraRig, path: Path, timestamp: str | None = None, units: str | float = "m"
) -> None:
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
    units : str or float, optional
        Unit of the translations written: ``"m"`` (default, as AcinoSet), ``"cm"``, ``"mm"``
        or metres per unit.

    Raises
    ------
    ValueError
        If a camera is not fisheye, the cameras have different image sizes, or ``units`` is
        not a unit.

    """
    scale = _length_scale(units, error=ValueError)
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
            "t": (c.translation / scale).reshape(3, 1).tolist(),
        }
        for c in rig.cameras
    ]
    text = json.dumps(data)
    atomic_write(Path(path), lambda tmp: tmp.write_text(text, encoding="utf-8"))


def read_opencv_yaml(
    path: Path,
    camera_names: list[str] | None = None,
    units: str | float = "mm",
    image_size: tuple[int, int] | None = None,
) -> CameraRig:
    """Read OpenCV FileStorage YAML calibrations in the JARVIS layout as pinhole cameras.

    One file per camera, named ``<camera>.yaml``, with ``!!opencv-matrix`` nodes:

    - ``intrinsicMatrix``: 3x3, the *transpose* of the usual ``K``, i.e.
      ``[[fx, 0, 0], [0, fy, 0], [cx, cy, 1]]`` (MATLAB convention);
    - ``distortionCoefficients``: 1x5 ``[k1, k2, p1, p2, k3]`` (4 values accepted);
    - ``R``: 3x3, the *transpose* of the world-to-camera rotation, so that
      ``x_cam = R_file^T X + T`` (row-vector convention ``x_cam^T = X^T R_file + T^T``);
    - ``T``: 3x1 world-to-camera translation in the unit of the calibration board.

    Confirmed from public JARVIS sources: the AnnotationTool's calibration
    (``JARVIS-MoCap/JARVIS-AnnotationTool``, ``src/calibrationtool/extrinsicscalibrator.cpp``)
    writes ``intrinsicMatrix`` as ``K.t()`` and ``R`` as ``R.t()`` with ``cv::FileStorage``;
    JARVIS-HybridNet (``jarvis/utils/reprojection.py``) reads the four keys with
    ``cv2.FileStorage`` and projects row vectors with ``[R_file; T^T] @ K_file``, taking
    ``cx, cy`` from row 3 of ``intrinsicMatrix``; its example calibration
    (``datasets/Example_Dataset/calib_params/12Cam_Ralph/Camera_B.yaml``) has ``T`` of
    about 1150, i.e. millimetres. ``dattalab-6-cam/multicam-calibration``
    (``multicam_calibration/io.py``, format ``"jarvis"``) writes the same keys and
    transposes to ``<camera>.yaml`` files. OpenCV stores no image size in these files:
    ``image_width`` and ``image_height`` integer nodes are read where present (as
    :func:`write_opencv_yaml` writes them; JARVIS ignores them), else ``image_size``, else
    it is taken as twice the principal point (logged as a warning).

    Parameters
    ----------
    path : pathlib.Path
        Folder of ``*.yaml`` / ``*.yml`` files (sub-folders such as JARVIS' ``Intrinsics/``
        and ``Extrinsics/`` are ignored), or a single file.
    camera_names : list of str, optional
        Cameras wanted, by file stem, in rig order; a subset of the files is allowed.
        Default: every file, sorted by name.
    units : str or float
        Unit of ``T``: ``"m"``, ``"cm"``, ``"mm"`` (default, as JARVIS writes) or a positive
        number of metres per file unit. The rig is in metres.
    image_size : tuple of int, optional
        ``(width, height)`` for files without ``image_width`` / ``image_height``.

    Returns
    -------
    CameraRig
        Pinhole cameras named after their files.

    Raises
    ------
    TrialError
        If the folder holds no YAML file, a camera of ``camera_names`` has no file, a file
        cannot be parsed, or a field is missing, of the wrong shape, not transposed as
        expected, or ``R`` is not a rotation.

    """
    path = Path(path)
    scale = _length_scale(units)
    files = _yaml_files(path)
    by_name = {f.stem: f for f in files}
    if len(by_name) != len(files):
        stems = [f.stem for f in files]
        twice = sorted({s for s in stems if stems.count(s) > 1})
        raise TrialError(f"{path}: cameras {twice} have more than one file (.yaml and .yml)")
    if camera_names is None:
        camera_names = sorted(by_name)
    missing = [n for n in camera_names if n not in by_name]
    if missing:
        raise TrialError(
            f"{path}: no calibration file for cameras {missing}; files found: "
            f"{sorted(f.name for f in files)}"
        )
    if len(set(camera_names)) != len(camera_names):
        raise TrialError(f"{path}: camera names {list(camera_names)} repeat a camera")
    return CameraRig([_read_yaml_camera(by_name[n], n, scale, image_size) for n in camera_names])


def write_opencv_yaml(rig: CameraRig, folder: Path, units: str | float = "mm") -> list[Path]:
    """Write a rig as OpenCV FileStorage YAML files in the JARVIS layout.

    Each camera goes to ``<folder>/<camera>.yaml`` with ``intrinsicMatrix`` (``K``
    transposed), ``distortionCoefficients`` (1x5), ``R`` (world-to-camera rotation
    transposed), ``T`` (3x1, in ``units``) and the image size as ``image_width`` and
    ``image_height``; see :func:`read_opencv_yaml`.

    Parameters
    ----------
    rig : CameraRig
        Pinhole cameras to write.
    folder : pathlib.Path
        Output folder, created if needed.
    units : str or float
        Unit of ``T``: ``"m"``, ``"cm"``, ``"mm"`` (default, as JARVIS expects) or metres
        per file unit.

    Returns
    -------
    list of pathlib.Path
        The files written, in rig order.

    Raises
    ------
    ValueError
        If a camera is fisheye (the format has the pinhole model only) or its name is not
        usable as a file name.

    """
    scale = _length_scale(units, error=ValueError)
    fisheye = [c.name for c in rig.cameras if c.model != "pinhole"]
    if fisheye:
        raise ValueError(f"OpenCV YAML (JARVIS) holds pinhole cameras only; not pinhole: {fisheye}")
    bad = [c.name for c in rig.cameras if not c.name or Path(c.name).name != c.name]
    if bad or any(c.name.startswith(".") for c in rig.cameras):
        raise ValueError(f"camera names must be plain file names, got {rig.names}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for cam in rig.cameras:
        out = folder / f"{cam.name}.yaml"
        atomic_write(out, lambda tmp, cam=cam: _write_yaml_camera(cam, scale, tmp))
        paths.append(out)
    return paths


def _write_yaml_camera(cam: Camera, scale: float, path: Path) -> None:
    """One camera as an OpenCV FileStorage YAML file (see :func:`write_opencv_yaml`)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("intrinsicMatrix", np.ascontiguousarray(cam.matrix.T))
        fs.write("distortionCoefficients", cam.distortion.reshape(1, 5))
        fs.write("R", np.ascontiguousarray(cam.rotation.T))
        fs.write("T", (cam.translation / scale).reshape(3, 1))
        fs.write("image_width", int(cam.image_size[0]))
        fs.write("image_height", int(cam.image_size[1]))
    finally:
        fs.release()


def _metres(values: np.ndarray, scale: float, path: Path, where: str) -> np.ndarray:
    """A translation in metres: ``values`` (in the file's unit) times ``scale``, finite."""
    with np.errstate(over="ignore"):
        metres = values * scale
    if not np.all(np.isfinite(metres)):
        raise TrialError(
            f"{path}: field '{where}': {values.tolist()} at {scale:g} m per unit is not a finite "
            "translation in metres"
        )
    return metres


def _length_scale(units: str | float, error: type[Exception] = TrialError) -> float:
    """Metres per unit of ``units`` (a name of :data:`LENGTH_UNITS` or a positive number)."""
    if isinstance(units, str):
        if units.lower() not in LENGTH_UNITS:
            raise error(
                f"unknown length unit {units!r}; expected one of {sorted(LENGTH_UNITS)} or "
                "metres per unit"
            )
        return LENGTH_UNITS[units.lower()]
    if isinstance(units, bool) or not isinstance(units, int | float):
        raise error(f"units: expected a unit name or a number, got {units!r}")
    if not math.isfinite(units) or units <= 0:
        raise error(f"units: expected a positive number of metres per unit, got {units!r}")
    return float(units)


def _yaml_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(
            p
            for p in path.iterdir()
            if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in YAML_SUFFIXES
        )
        if not files:
            raise TrialError(
                f"{path}: no OpenCV calibration files (*.yaml, one per camera) in this folder"
            )
        return files
    if not path.is_file():
        raise TrialError(f"{path}: calibration file not found")
    return [path]


def _open_storage(path: Path) -> Any:
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as err:
        cause = err.__cause__ if isinstance(err, SystemError) and err.__cause__ else err
        detail = str(cause).strip().splitlines()[-1] if str(cause).strip() else "empty file"
        raise TrialError(f"{path}: not an OpenCV FileStorage YAML file: {detail}") from err
    if not fs.isOpened():
        raise TrialError(f"{path}: cannot open as an OpenCV FileStorage YAML file")
    if not fs.root().isMap():
        fs.release()
        raise TrialError(f"{path}: expected a map of named matrices at the top level")
    return fs


def _yaml_matrix(fs: Any, key: str, path: Path) -> np.ndarray:
    node = fs.getNode(key)
    if node.isNone():
        raise TrialError(f"{path}: missing field '{key}'")
    if node.isSeq():
        values = [node.at(i) for i in range(node.size())]
        if all(v.isReal() or v.isInt() for v in values):
            return np.array([v.real() for v in values], dtype=float)
    elif node.isMap() and _is_opencv_matrix(node):
        try:
            mat = node.mat()
        except cv2.error:
            mat = None
        if mat is not None:
            return np.asarray(mat, dtype=float)
    raise TrialError(
        f"{path}: field '{key}': expected an !!opencv-matrix (rows, cols, dt, data) or a "
        "list of numbers"
    )


def _is_opencv_matrix(node: Any) -> bool:
    """Whether a map node is an !!opencv-matrix whose data fill its rows x cols (x channels).

    Checked before ``FileNode.mat()``, which writes all the data into a buffer of rows x cols
    before comparing the counts: a matrix without ``cols``, or with fewer than its data, used
    to corrupt the heap (and crash the interpreter later).
    """
    rows, cols, dt, data = (node.getNode(k) for k in ("rows", "cols", "dt", "data"))
    if not (rows.isInt() and cols.isInt() and dt.isString() and data.isSeq()):
        return False
    kind, channels = dt.string()[-1:], dt.string()[:-1] or "1"
    if kind not in "ucwsifdh" or not kind or not channels.isdigit() or int(channels) < 1:
        return False
    n = int(rows.real()) * int(cols.real()) * int(channels)
    values = [data.at(i) for i in range(data.size())]
    return (
        rows.real() > 0
        and cols.real() > 0
        and len(values) == n
        and all(v.isInt() or v.isReal() for v in values)
    )


def _yaml_int(fs: Any, key: str, path: Path) -> int | None:
    node = fs.getNode(key)
    if node.isNone():
        return None
    value = node.real() if node.isInt() or node.isReal() else float("nan")
    if not (math.isfinite(value) and value.is_integer() and value > 0):
        raise TrialError(f"{path}: field '{key}': expected a positive whole number of pixels")
    return int(value)


def _read_yaml_camera(
    path: Path, name: str, scale: float, image_size: tuple[int, int] | None
) -> Camera:
    fs = _open_storage(path)
    try:
        try:
            keys = set(fs.root().keys())
        except UnicodeDecodeError as err:
            raise TrialError(
                f"{path}: a field name is not UTF-8 text (byte {err.object[err.start]:#04x}); "
                "expected an OpenCV FileStorage YAML file"
            ) from None
        if "intrinsicMatrix" not in keys and keys & {"camera_matrix", "K"}:
            raise TrialError(
                f"{path}: missing field 'intrinsicMatrix'; this looks like a plain OpenCV "
                "intrinsics file (camera_matrix / K), which holds no JARVIS camera pose"
            )
        k_file = _array(_yaml_matrix(fs, "intrinsicMatrix", path), path, "intrinsicMatrix", (3, 3))
        if np.allclose(k_file[2], [0.0, 0.0, 1.0]) and (k_file[0, 2] != 0 or k_file[1, 2] != 0):
            raise TrialError(
                f"{path}: field 'intrinsicMatrix': expected K transposed (MATLAB convention, "
                f"[[fx, 0, 0], [0, fy, 0], [cx, cy, 1]]), got the untransposed {k_file.tolist()}"
            )
        matrix = _intrinsics(k_file.T, path, "intrinsicMatrix (transposed)")
        dist = _array(
            _yaml_matrix(fs, "distortionCoefficients", path), path, "distortionCoefficients"
        ).ravel()
        if dist.size not in (4, 5):
            raise TrialError(
                f"{path}: field 'distortionCoefficients': expected 1x5 [k1, k2, p1, p2, k3], "
                f"got {dist.size} values"
            )
        rotation = _rotation(_yaml_matrix(fs, "R", path), path, "R").T
        translation = _array(_yaml_matrix(fs, "T", path), path, "T", (3,))
        translation = _metres(translation, scale, path, "T")
        width, height = _yaml_int(fs, "image_width", path), _yaml_int(fs, "image_height", path)
    finally:
        fs.release()
    if (width is None) != (height is None):
        raise TrialError(f"{path}: image_width and image_height must be given together")
    if width is not None and height is not None:
        size = (width, height)
    elif image_size is not None:
        size = (int(image_size[0]), int(image_size[1]))
    else:
        size = (max(1, round(2 * matrix[0, 2])), max(1, round(2 * matrix[1, 2])))
        log.warning(
            "%s: no image_width/image_height; image size taken as twice the principal point, %dx%d",
            path,
            *size,
        )
    return Camera(name, "pinhole", matrix, dist, rotation, translation, size)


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

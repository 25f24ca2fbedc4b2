"""Readers and writers of calibration targets, their labels and the board observations.

- **Planar target** (``.toml``): named points on a plane, in metres::

      name = "wall"            # optional
      [points]
      A = [0.0, 0.0]
      B = [1.2, 0.0]
      C = [1.2, 0.8]
      D = [0.0, 0.8]

- **Target labels** (CSV ``image, point, x, y``): the target's points labelled in images (px).
- **World points** (CSV ``point, x, y, z``): known 3D points (metres, z up).
- **World labels** (CSV ``camera, point, x, y``): those points labelled in the cameras (px).
- **Observations** (``<rig>.observations.npz``, next to a rig file): every detected board point
  of every camera and frame, in the board's frame and in pixels, written by
  ``calibrate intrinsics`` and ``calibrate extrinsics`` and read back by ``calibrate report``.

In the CSV files a row with an empty ``x`` or ``y`` is skipped. Every error is a
:class:`~wildmotion.errors.CalibrationError` that names the file (and the line).
"""

from __future__ import annotations

import csv
import shutil
import tomllib
from pathlib import Path

import numpy as np

from wildmotion.errors import CalibrationError
from wildmotion.model.targets import (
    Detection,
    Detections,
    Observations,
    PlanarTarget,
    describe_image_sizes,
)

#: Fewest points in a hand-labelled view.
MIN_LABELLED_POINTS = 4


# --------------------------------------------------------------------------- planar target


def read_target(path: Path) -> PlanarTarget:
    """Read a planar target file (TOML: ``[points]`` of ``NAME = [x, y]`` in metres).

    Parameters
    ----------
    path : pathlib.Path
        Target file; see the module docstring.

    Returns
    -------
    PlanarTarget
        The target.

    Raises
    ------
    CalibrationError
        If the file is missing or malformed, has fewer than 4 points, or its points are
        collinear.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as err:
        raise CalibrationError(f"{path}: target file not found") from err
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise CalibrationError(f"{path}: malformed TOML: {err}") from err
    table = data.get("points")
    if not isinstance(table, dict) or not table:
        raise CalibrationError(
            f"{path}: expected a [points] table of NAME = [x, y] (metres on the target plane)"
        )
    names = [str(key) for key in table]
    points = np.array([_plane_point(key, value, path) for key, value in table.items()])
    if not np.all(np.isfinite(points)):
        raise CalibrationError(f"{path}: point coordinates must be finite")
    if len(names) < 4:
        raise CalibrationError(f"{path}: a planar target needs at least 4 points, got {names}")
    if _is_collinear(points):
        raise CalibrationError(f"{path}: the target points are collinear; they must span a plane")
    return PlanarTarget(tuple(names), points, str(data.get("name", path.stem)))


def _plane_point(key: str, value: object, path: Path) -> list[float]:
    """``[x, y]`` of one target point (a third coordinate, if given, must be 0)."""
    if (
        isinstance(value, list)
        and len(value) in (2, 3)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and (len(value) == 2 or value[2] == 0)
    ):
        return [float(value[0]), float(value[1])]
    raise CalibrationError(
        f"{path}: point {key!r}: expected [x, y] in metres on the plane, got {value!r}"
    )


def _is_collinear(points: np.ndarray, rel_tol: float = 1e-3) -> bool:
    """True if 2D points lie (nearly) on one line, relative to their extent."""
    centred = np.asarray(points, dtype=float) - np.mean(points, axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return bool(s.size < 2 or s[0] == 0 or s[1] / s[0] < rel_tol)


# --------------------------------------------------------------------------- target labels


def read_target_labels(
    path: Path,
    target: PlanarTarget,
    image_size: tuple[int, int] | None = None,
    images: Path | None = None,
) -> Detections:
    """Read hand-labelled target points (CSV with columns ``image, point, x, y``).

    Parameters
    ----------
    path : pathlib.Path
        Labels, one row per labelled point: image name, point name (as in the target file),
        pixel coordinates. Rows with an empty ``x`` or ``y`` are skipped.
    target : PlanarTarget
        The target the points belong to.
    image_size : tuple of int, optional
        ``(width, height)``; needed unless ``images`` is given.
    images : pathlib.Path, optional
        Folder holding the labelled images: the image size is read from them (they must
        all exist and have one size).

    Returns
    -------
    Detections
        One view per labelled image; images with fewer than 4 points, or collinear ones,
        are listed as failed.

    Raises
    ------
    CalibrationError
        If the file is malformed, names points the target does not have, labels a point
        twice in one image, or the image size is unknown or inconsistent.
    """
    path = Path(path)
    by_image = _labels_by_image(path, target)
    size = _labelled_image_size(sorted(by_image), image_size, images, path)
    obj = target.object_points()
    views, failed = [], {}
    for image in sorted(by_image):
        labelled = by_image[image]
        ids = np.array([target.index(p) for p in labelled], dtype=int)
        uv = np.array(list(labelled.values()), dtype=float)
        if len(ids) < MIN_LABELLED_POINTS:
            failed[image] = f"only {len(ids)} labelled points (need {MIN_LABELLED_POINTS})"
        elif _is_collinear(obj[ids, :2]):
            failed[image] = "the labelled points are collinear on the target"
        else:
            views.append(Detection(image, uv, ids, obj[ids]))
    return Detections(size, views, failed, f"target:{target.name}")


def _labels_by_image(path: Path, target: PlanarTarget) -> dict[str, dict[str, np.ndarray]]:
    """The labelled pixels of each image, by point name; refuses points the target lacks."""
    hint = " (one row per labelled point)"
    rows = _read_csv(path, {"image", "point", "x", "y"}, "labels file", hint)
    by_image: dict[str, dict[str, np.ndarray]] = {}
    unknown: dict[str, list[str]] = {}
    for line, row in enumerate(rows, start=2):
        image, point = (row["image"] or "").strip(), (row["point"] or "").strip()
        if not image or not point:
            raise CalibrationError(f"{path}: line {line}: empty image or point name")
        if _unlabelled(row):
            continue
        uv = _numbers(row, ("x", "y"), path, line)
        if point not in target.names:
            unknown.setdefault(point, []).append(image)
            continue
        view = by_image.setdefault(image, {})
        if point in view:
            raise CalibrationError(
                f"{path}: line {line}: point {point!r} labelled twice in {image}"
            )
        view[point] = uv
    if unknown:
        raise CalibrationError(
            f"{path}: labels name points that the target {target.name!r} does not have: "
            + ", ".join(f"{p!r} (in {', '.join(sorted(set(v))[:3])})" for p, v in unknown.items())
            + f"; the target's points are {list(target.names)}"
        )
    return by_image


def _labelled_image_size(
    names: list[str], image_size: tuple[int, int] | None, images: Path | None, path: Path
) -> tuple[int, int]:
    """The one size of the labelled images: given, or read from the images themselves."""
    if images is None:
        if image_size is None:
            raise CalibrationError(
                f"{path}: the image size is unknown; give the labelled images' folder or the "
                "image size"
            )
        return int(image_size[0]), int(image_size[1])
    sizes = _image_sizes(Path(images), names, path)
    if len(sizes) > 1:
        raise CalibrationError(f"{images}: inconsistent image sizes: {describe_image_sizes(sizes)}")
    size = next(iter(sizes))
    if image_size is not None and tuple(image_size) != size:
        raise CalibrationError(
            f"{images}: images are {size[0]}x{size[1]} but the image size given is "
            f"{image_size[0]}x{image_size[1]}"
        )
    return size


def _image_sizes(folder: Path, names: list[str], path: Path) -> dict[tuple[int, int], list[str]]:
    """The images ``names`` of ``folder`` grouped by ``(width, height)``; all must be readable."""
    import cv2

    sizes: dict[tuple[int, int], list[str]] = {}
    missing = []
    for name in names:
        file = folder / name
        img = cv2.imread(str(file), cv2.IMREAD_UNCHANGED) if file.is_file() else None
        if img is None:
            missing.append(name)
            continue
        sizes.setdefault((int(img.shape[1]), int(img.shape[0])), []).append(name)
    if missing:
        raise CalibrationError(
            f"{path}: labelled images not found (or unreadable) in {folder}: {missing[:10]}"
        )
    return sizes


# --------------------------------------------------------------------------- world points


def read_world_points(path: Path) -> dict[str, np.ndarray]:
    """Read known world points: CSV with columns ``point, x, y, z`` (metres, z up).

    Parameters
    ----------
    path : pathlib.Path
        The CSV file, one row per point.

    Returns
    -------
    dict of str to numpy.ndarray
        Point name to its ``(3,)`` world coordinates (m).

    Raises
    ------
    CalibrationError
        If the file is missing or malformed, or a point is unnamed or given twice.
    """
    rows = _read_csv(path, {"point", "x", "y", "z"})
    out: dict[str, np.ndarray] = {}
    for line, row in enumerate(rows, start=2):
        name = (row["point"] or "").strip()
        if not name:
            raise CalibrationError(f"{path}: line {line}: empty point name")
        if name in out:
            raise CalibrationError(f"{path}: line {line}: point {name!r} given twice")
        out[name] = _numbers(row, ("x", "y", "z"), path, line)
    return out


def read_world_labels(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """Read labelled world points: CSV with columns ``camera, point, x, y`` (pixels).

    Parameters
    ----------
    path : pathlib.Path
        The CSV file, one row per point and camera.

    Returns
    -------
    dict of str to dict of str to numpy.ndarray
        Camera name to point name to its ``(2,)`` pixel.

    Raises
    ------
    CalibrationError
        If the file is missing or malformed, or a point is labelled twice in one camera.
    """
    rows = _read_csv(path, {"camera", "point", "x", "y"})
    out: dict[str, dict[str, np.ndarray]] = {}
    for line, row in enumerate(rows, start=2):
        cam, name = (row["camera"] or "").strip(), (row["point"] or "").strip()
        if not cam or not name:
            raise CalibrationError(f"{path}: line {line}: empty camera or point name")
        if _unlabelled(row):
            continue
        per_cam = out.setdefault(cam, {})
        if name in per_cam:
            raise CalibrationError(f"{path}: line {line}: {name!r} labelled twice in {cam}")
        per_cam[name] = _numbers(row, ("x", "y"), path, line)
    return out


# --------------------------------------------------------------------------- CSV helpers


def _read_csv(
    path: Path, needed: set[str], what: str = "file", hint: str = ""
) -> list[dict[str, str]]:
    """The rows of a UTF-8 CSV file that has at least the columns ``needed``."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError as err:
        raise CalibrationError(f"{path}: {what} not found") from err
    except UnicodeDecodeError as err:
        raise CalibrationError(f"{path}: not a UTF-8 text file: {err}") from err
    columns = set(rows[0]) if rows else set()
    if not rows or not needed <= columns:
        raise CalibrationError(
            f"{path}: expected a CSV with columns {', '.join(sorted(needed))}{hint}; got "
            f"columns {sorted(c for c in columns if c)}"
        )
    return rows


def _unlabelled(row: dict[str, str]) -> bool:
    """True for a row whose ``x`` or ``y`` is empty (a point not labelled there)."""
    return not (row["x"] or "").strip() or not (row["y"] or "").strip()


def _numbers(row: dict[str, str], keys: tuple[str, ...], path: Path, line: int) -> np.ndarray:
    """The finite numbers in the columns ``keys`` of one CSV row."""
    try:
        values = np.array([float(row[k]) for k in keys])
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{path}: line {line}: {', '.join(keys)} must be numbers") from err
    if not np.all(np.isfinite(values)):
        raise CalibrationError(f"{path}: line {line}: {', '.join(keys)} must be finite")
    return values


# --------------------------------------------------------------------------- observations


def observations_path(rig_path: Path) -> Path:
    """Where the observations of a rig file are kept: ``rig.toml -> rig.observations.npz``."""
    rig_path = Path(rig_path)
    return rig_path.with_name(rig_path.stem + ".observations.npz")


def write_observations(observations: Observations, path: Path) -> None:
    """Write board observations to a ``.npz`` file (see :func:`observations_path`).

    Parameters
    ----------
    observations : Observations
        The observations.
    path : pathlib.Path
        Output file.
    """
    np.savez_compressed(
        Path(path),
        camera=observations.camera,
        frame=observations.frame,
        point=observations.point,
        object_points=observations.object_points,
        image_points=observations.image_points,
        board=np.array(observations.board),
    )


def read_observations(path: Path) -> Observations:
    """Read board observations written by :func:`write_observations`.

    Parameters
    ----------
    path : pathlib.Path
        The ``.npz`` file.

    Returns
    -------
    Observations
        The observations.

    Raises
    ------
    CalibrationError
        If the file is missing or not an observations file.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(
            f"{path}: observations file not found; it is written next to the rig by "
            "'calibrate extrinsics' or 'calibrate intrinsics'"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            return Observations(
                data["camera"],
                data["frame"],
                data["point"],
                data["object_points"],
                data["image_points"],
                str(data["board"]) if "board" in data else "",
            )
    except (OSError, ValueError, KeyError) as err:
        raise CalibrationError(f"{path}: not an observations file: {err}") from err


def copy_observations(rig_path: Path, out_path: Path) -> bool:
    """Copy the observations of the rig file ``rig_path`` to sit next to ``out_path``.

    Parameters
    ----------
    rig_path, out_path : pathlib.Path
        The rig file read and the rig file written (e.g. the same rig moved to a world frame).

    Returns
    -------
    bool
        True if there were observations to copy (and they were not already in place).
    """
    src, dst = observations_path(rig_path), observations_path(out_path)
    if not src.is_file() or src.resolve() == dst.resolve():
        return False
    shutil.copyfile(src, dst)
    return True

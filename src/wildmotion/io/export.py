"""Export an estimate to files that other tools open: OpenSim, C3D, Anipose and DeepLabCut CSV.

:func:`export_estimate` writes, into one folder:

- ``markers.trc``: marker positions (m) as OpenSim's TRC (``PathFileType 4``, X/Y/Z), which
  OpenSim and Pose2Sim read; ``Frame#`` is the camera-1 video frame;
- ``markers.c3d``: the same positions as a C3D file (mm, the estimate's z-up axes; written
  with ezc3d) for Visual3D, Mokka, Vicon Nexus and other C3D readers; its first frame is the
  camera-1 video frame;
- ``joint_angles.mot``: the joint angles (deg, ``inDegrees=yes``);
- ``joint_torques.sto`` (kinetic estimates): the joint torques (N m);
- ``grf.mot`` (kinetic estimates): OpenSim external loads, per foot
  ``<foot>_ground_force_v{x,y,z}`` (N), ``<foot>_ground_force_p{x,y,z}`` (m, the foot's contact
  point) and ``<foot>_ground_torque_{x,y,z}`` (N m, zero: the contacts are points);
- ``points3d.csv``: the marker positions as Anipose's 3D table (``<keypoint>_{x,y,z}`` in m,
  ``<keypoint>_error`` the mean reprojection error in px, ``_ncams`` the cameras with a
  detection above the likelihood threshold, ``_score`` their mean likelihood; ``fnum`` the
  camera-1 video frame; ``M_ij`` identity and ``center_i`` zero, as no alignment was applied),
  which Anipose's analysis scripts and ``movement.io.load_poses.from_anipose_file`` read;
- ``estimate.csv``: one row per frame, ``frame``, ``time``, ``<keypoint>_{x,y,z}`` (m),
  ``<joint>_deg`` and, for kinetic estimates, ``<joint>_torque_Nm`` and ``<foot>_grf_{x,y,z}_N``;
- ``reprojection/<camera>.csv``: every marker projected into each camera, as a DeepLabCut CSV
  numbered by that camera's own video frames (the trial's sync offsets applied), so that
  labelling and video tools can draw them over the video; likelihood 1 inside the image, 0
  outside it, and x, y NaN behind the camera.

The OpenSim files (``.trc``, ``.mot``, ``.sto``) are in OpenSim's axes, y up
(:data:`OPENSIM_AXES`: x stays, y is the estimate's z, z is its -y); the C3D and CSV files keep
the estimate's world axes (z up). Torques and GRF
exist at the interior frames only (central differences), so ``joint_torques.sto`` and
``grf.mot`` leave out the two end frames, and the CSV has NaN there.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import ezc3d
import numpy as np
import pandas as pd
import xarray as xr

from wildmotion.errors import OutputError
from wildmotion.io.files import check_output_folder
from wildmotion.io.keypoints import write_deeplabcut_csv
from wildmotion.model.estimate import frame_rate, reprojection_per_keypoint, rig_from_estimate

#: Rotation from the estimate's world frame (z up) to OpenSim's (y up): ``v_os = R @ v``.
OPENSIM_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

#: Files :func:`export_estimate` writes (the kinetic ones only for kinetic estimates).
EXPORT_FILES = ("markers.trc", "markers.c3d", "joint_angles.mot", "points3d.csv", "estimate.csv")
KINETIC_EXPORT_FILES = ("joint_torques.sto", "grf.mot")


def write_trc(
    path: Path,
    marker_names: list[str],
    positions: np.ndarray,
    frames: np.ndarray,
    time: np.ndarray,
    fps: float,
) -> None:
    """Write marker positions as an OpenSim TRC file (metres, axes as given).

    Parameters
    ----------
    path : pathlib.Path
        Destination ``.trc`` file.
    marker_names : list of str
        Marker names, one per column triple.
    positions : numpy.ndarray
        ``(n_frames, n_markers, 3)`` positions (m).
    frames, time : numpy.ndarray
        ``(n_frames,)`` frame numbers (``Frame#``) and times (s).
    fps : float
        Frame rate (Hz).
    """
    n_frames, n_markers, _ = positions.shape
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame"
        "\tOrigNumFrames",
        f"{fps:g}\t{fps:g}\t{n_frames}\t{n_markers}\tm\t{fps:g}\t{int(frames[0])}\t{n_frames}",
        "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in marker_names).rstrip("\t"),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, n_markers + 1)),
    ]
    table = pd.DataFrame(positions.reshape(n_frames, -1))
    table.insert(0, "time", np.asarray(time, dtype=float))
    table.insert(0, "frame", np.asarray(frames, dtype=int))
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(header) + "\n")
        table.to_csv(f, sep="\t", header=False, index=False, float_format="%.6f", na_rep="NaN")


def write_c3d(
    path: Path, marker_names: list[str], positions: np.ndarray, first_frame: int, fps: float
) -> None:
    """Write marker positions as a C3D file (stored in mm, axes as given), with ezc3d.

    Parameters
    ----------
    path : pathlib.Path
        Destination ``.c3d`` file.
    marker_names : list of str
        Point labels.
    positions : numpy.ndarray
        ``(n_frames, n_markers, 3)`` positions (m) of consecutive frames.
    first_frame : int
        Frame number of the first row (the header's first frame).
    fps : float
        Frame rate (Hz).
    """
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(fps)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = tuple(marker_names)
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["header"]["points"]["first_frame"] = int(first_frame)
    points = np.ones((4, positions.shape[1], positions.shape[0]))
    points[:3] = 1000.0 * np.transpose(positions, (2, 1, 0))
    c3d["data"]["points"] = points
    c3d.write(str(path))


def write_opensim_table(path: Path, table: pd.DataFrame, in_degrees: bool) -> None:
    """Write a table as an OpenSim storage file (``.mot`` / ``.sto``).

    Parameters
    ----------
    path : pathlib.Path
        Destination file.
    table : pandas.DataFrame
        Columns to write, indexed by time (s).
    in_degrees : bool
        Whether the angles in it are in degrees (the header's ``inDegrees``).
    """
    header = [
        Path(path).name,
        "version=1",
        f"nRows={len(table)}",
        f"nColumns={table.shape[1] + 1}",
        f"inDegrees={'yes' if in_degrees else 'no'}",
        "endheader",
    ]
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write("\n".join(header) + "\n")
        table.to_csv(f, sep="\t", index_label="time", float_format="%.6f", na_rep="NaN")


def _opensim(vectors: np.ndarray) -> np.ndarray:
    """``(..., 3)`` world vectors in OpenSim's axes."""
    return vectors @ OPENSIM_AXES.T


def _values(ds: xr.Dataset, name: str, *dims: str) -> np.ndarray:
    """Variable ``name`` of the estimate as an array with the axes ``dims``."""
    return ds[name].transpose(*dims).to_numpy()


def _xyz_columns(names: Sequence[str], vectors: np.ndarray, template: str) -> dict[str, np.ndarray]:
    """Columns ``template.format(name=, axis=)`` of ``vectors (frame, name, 3)``, name-major."""
    return {
        template.format(name=name, axis=axis): vectors[:, k, c]
        for k, name in enumerate(names)
        for c, axis in enumerate("xyz")
    }


def _estimate_table(ds: xr.Dataset) -> pd.DataFrame:
    """The per-frame CSV table of an estimate (world axes)."""
    columns = {"frame": ds["frame"].to_numpy(), "time": ds["time"].to_numpy()}
    position = _values(ds, "position", "frame", "keypoint", "space")
    columns |= _xyz_columns(ds["keypoint"].to_numpy(), position, "{name}_{axis}")
    joints = ds["joint"].to_numpy()
    angles = np.degrees(_values(ds, "joint_angle", "frame", "joint"))
    columns |= {f"{name}_deg": angles[:, j] for j, name in enumerate(joints)}
    if "torque" in ds:
        torque = _values(ds, "torque", "frame", "joint")
        columns |= {f"{name}_torque_Nm": torque[:, j] for j, name in enumerate(joints)}
        grf = _values(ds, "grf", "frame", "foot", "space")
        columns |= _xyz_columns(ds["foot"].to_numpy(), grf, "{name}_grf_{axis}_N")
    return pd.DataFrame(columns)


def _anipose_table(ds: xr.Dataset) -> pd.DataFrame:
    """The Anipose-style 3D table of an estimate (world axes)."""
    error, n_views, score = reprojection_per_keypoint(ds)
    position = _values(ds, "position", "frame", "keypoint", "space")
    columns: dict[str, np.ndarray] = {}
    for k, name in enumerate(ds["keypoint"].to_numpy()):
        columns |= _xyz_columns([name], position[:, k : k + 1], "{name}_{axis}")
        columns |= {f"{name}_error": error[:, k], f"{name}_ncams": n_views[:, k]}
        columns[f"{name}_score"] = score[:, k]
    n = len(position)
    columns |= {f"M_{i}{j}": np.full(n, float(i == j)) for i in range(3) for j in range(3)}
    columns |= {f"center_{i}": np.zeros(n) for i in range(3)}
    columns["fnum"] = ds["frame"].to_numpy()
    return pd.DataFrame(columns)


def _write_reprojections(ds: xr.Dataset, folder: Path) -> list[str]:
    """One DeepLabCut CSV per camera of the estimate's markers projected into it."""
    folder.mkdir()
    rig = rig_from_estimate(ds)
    offsets = ds.attrs.get("frame_offsets") or {}
    position = _values(ds, "position", "frame", "keypoint", "space")
    keypoints = [str(k) for k in ds["keypoint"].to_numpy()]
    names = []
    for camera in rig.cameras:
        uv = camera.project_in_front(position)
        inside = camera.in_image(uv)
        video_frames = ds["frame"].to_numpy() - int(offsets.get(camera.name, 0))
        name = f"reprojection/{camera.name}.csv"
        write_deeplabcut_csv(
            folder.parent / name, video_frames, keypoints, uv, inside.astype(float), "wildmotion"
        )
        names.append(name)
    return names


def _grf_table(ds: xr.Dataset, rows: np.ndarray) -> pd.DataFrame:
    """OpenSim external loads of the feet at ``rows`` (OpenSim axes)."""
    grf = _opensim(_values(ds, "grf", "frame", "foot", "space")[rows])
    point = _opensim(_values(ds, "foot_position", "frame", "foot", "space")[rows])
    columns: dict[str, np.ndarray] = {}
    for f, foot in enumerate(ds["foot"].to_numpy()):
        columns |= _xyz_columns([foot], grf[:, f : f + 1], "{name}_ground_force_v{axis}")
        columns |= _xyz_columns([foot], point[:, f : f + 1], "{name}_ground_force_p{axis}")
        columns |= {f"{foot}_ground_torque_{axis}": np.zeros(len(rows)) for axis in "xyz"}
    return pd.DataFrame(columns, index=ds["time"].to_numpy()[rows])


def export_estimate(ds: xr.Dataset, folder: Path, overwrite: bool = False) -> list[Path]:
    """Write an estimate's OpenSim and CSV files (see the module docstring) into ``folder``.

    All files are written to a temporary folder first and then moved into ``folder``, so an
    error leaves no partial set behind. An earlier export in ``folder`` is replaced as a whole
    set (its kinetic files too, where the new estimate has none) only with ``overwrite``;
    files of other names in ``folder`` are left alone.

    Parameters
    ----------
    ds : xarray.Dataset
        An estimate (:func:`wildmotion.io.estimate.read_estimate`).
    folder : pathlib.Path
        Output folder, created if needed.
    overwrite : bool
        Replace an earlier export in ``folder``.

    Returns
    -------
    list of pathlib.Path
        The files written.

    Raises
    ------
    ValueError
        If the estimate has no frame rate, or a kinetic estimate has no ``foot_position`` (the
        points of application in ``grf.mot``; estimates written before wildmotion wrote it).
    OutputError
        If ``folder`` cannot be written, or holds an earlier export and not ``overwrite``.
    """
    kinetic = "grf" in ds
    if kinetic:
        if "foot_position" not in ds:
            raise ValueError(
                "the estimate has GRF but no 'foot_position' (the feet's contact points, where "
                "grf.mot applies the forces): fit it again with this version of wildmotion"
            )
    fps = frame_rate(ds)
    if fps is None:
        raise ValueError("the estimate has no frame rate (attribute 'fps' or a 'time' coordinate)")
    folder = Path(folder)
    check_output_folder(folder)
    earlier = _earlier_export(folder)
    if earlier and not overwrite:
        raise OutputError(
            f"{folder}: holds an earlier export ({', '.join(p.name for p in earlier)}); pass "
            "--overwrite (overwrite=True) to replace the whole set"
        )
    folder.mkdir(parents=True, exist_ok=True)
    frames = ds["frame"].to_numpy()
    time = ds["time"].to_numpy()
    written = []
    with tempfile.TemporaryDirectory(dir=folder, prefix=".export-") as tmp:
        staging = Path(tmp)
        position = _values(ds, "position", "frame", "keypoint", "space")
        markers = [str(k) for k in ds["keypoint"].to_numpy()]
        write_trc(staging / "markers.trc", markers, _opensim(position), frames, time, fps)
        write_c3d(staging / "markers.c3d", markers, position, int(frames[0]), fps)
        angles = pd.DataFrame(
            np.degrees(_values(ds, "joint_angle", "frame", "joint")),
            index=time,
            columns=[str(j) for j in ds["joint"].to_numpy()],
        )
        write_opensim_table(staging / "joint_angles.mot", angles, in_degrees=True)
        _anipose_table(ds).to_csv(staging / "points3d.csv", index=False, float_format="%.6f")
        _estimate_table(ds).to_csv(staging / "estimate.csv", index=False, float_format="%.6f")
        names = list(EXPORT_FILES) + _write_reprojections(ds, staging / "reprojection")
        if kinetic:
            torque = _values(ds, "torque", "frame", "joint")
            rows = np.flatnonzero(np.isfinite(torque).all(axis=1))
            torques = pd.DataFrame(torque[rows], index=time[rows], columns=angles.columns)
            write_opensim_table(staging / "joint_torques.sto", torques, in_degrees=False)
            loads = _grf_table(ds, rows)
            write_opensim_table(staging / "grf.mot", loads, in_degrees=False)
            names += KINETIC_EXPORT_FILES
        for old in earlier:  # the new set is complete: the old one goes as a whole
            if old.is_dir():
                shutil.rmtree(old)
            else:
                old.unlink()
        (folder / "reprojection").mkdir(exist_ok=True)
        for name in names:
            os.replace(staging / name, folder / name)
            written.append(folder / name)
    return written


def _earlier_export(folder: Path) -> list[Path]:
    """The files and the reprojection folder of an export already in ``folder``."""
    if not folder.is_dir():
        return []
    names = [*EXPORT_FILES, *KINETIC_EXPORT_FILES, "reprojection"]
    return [folder / name for name in names if (folder / name).exists()]

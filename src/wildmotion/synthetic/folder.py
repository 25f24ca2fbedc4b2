"""Write trial folders: DeepLabCut CSV pose files and complete synthetic trials.

A trial folder written by :func:`write_synthetic_trial` has the layout that
:func:`wildmotion.io.trial.load_trial` reads, as the shared kinetic trials::

    metadata.json                    trial, subject, fps, frames, cameras, contacts, ...
    pose_2d/<cam>DLC_synthetic.csv   DeepLabCut CSV, one per camera
    calibration/calibration.toml     Anipose calibration
    truth/truth.npz                  ground truth, in the layout of ``reference/*.npz``
    truth/kinetics.npz               kinetic truth (:func:`write_kinetic_synthetic_trial`)
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from wildmotion.io.calibration import write_anipose_toml
from wildmotion.synthetic.gallop import SyntheticTrial

if TYPE_CHECKING:
    from wildmotion.synthetic.kinetics import KineticSyntheticTrial

#: Kinetic truth of a synthetic trial, relative to its folder.
KINETIC_TRUTH_FILE = Path("truth") / "kinetics.npz"

#: Body parts in the output order of the cheetah DeepLabCut network of the shared data.
DLC_BODYPARTS = (
    "r_eye",
    "l_eye",
    "r_shoulder",
    "r_front_knee",
    "r_front_ankle",
    "r_front_paw",
    "spine",
    "r_hip",
    "r_back_knee",
    "r_back_ankle",
    "r_back_paw",
    "tail1",
    "tail2",
    "l_shoulder",
    "l_front_knee",
    "l_front_ankle",
    "l_front_paw",
    "l_hip",
    "l_back_knee",
    "l_back_ankle",
    "l_back_paw",
    "tail_base",
    "nose",
    "neck_base",
)

#: Scorer (network name) written in the synthetic pose files.
SYNTHETIC_SCORER = "wildmotion_synthetic"


def _csv_number(value: float) -> str:
    """Shortest text that reads back as the same float; ``NaN`` for missing values."""
    value = float(value)
    return "NaN" if math.isnan(value) else repr(value)


def _csv_field(text: str) -> str:
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def write_deeplabcut_csv(
    path: Path,
    frames: np.ndarray,
    keypoint_names: Sequence[str],
    xy: np.ndarray,
    likelihood: np.ndarray,
    scorer: str = SYNTHETIC_SCORER,
) -> None:
    """Write single-animal 2D detections as a DeepLabCut CSV file.

    The layout is DeepLabCut's: three header rows ``scorer`` / ``bodyparts`` / ``coords``
    (coords ``x``, ``y``, ``likelihood`` for each body part), then one row per frame with the
    frame number in the first column. Numbers are written so that they read back exactly;
    missing values as ``NaN``.

    Parameters
    ----------
    path : pathlib.Path
        Output file; its folder must exist.
    frames : numpy.ndarray
        Frame numbers ``(n_frames,)`` (the camera's own video frames), unique integers.
    keypoint_names : sequence of str
        Body-part names, in column order.
    xy : numpy.ndarray
        Pixel coordinates ``(n_frames, n_keypoints, 2)``, NaN where missing.
    likelihood : numpy.ndarray
        Confidences ``(n_frames, n_keypoints)``.
    scorer : str, optional
        Network name written in the ``scorer`` row.

    Raises
    ------
    ValueError
        If the shapes disagree, or the frame numbers are not unique integers.
    """
    frames = np.asarray(frames)
    names = [str(k) for k in keypoint_names]
    xy = np.asarray(xy, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)
    n, m = frames.shape[0], len(names)
    if frames.ndim != 1 or xy.shape != (n, m, 2) or likelihood.shape != (n, m):
        raise ValueError(
            f"expected frames (n,), xy (n, {m}, 2) and likelihood (n, {m}) for {m} keypoints; "
            f"got {frames.shape}, {xy.shape} and {likelihood.shape}"
        )
    if not np.all(np.isfinite(frames.astype(float))) or np.any(frames != np.round(frames)):
        raise ValueError(f"frame numbers must be integers, got {frames[:5]}...")
    if len(np.unique(frames)) != n:
        raise ValueError("frame numbers must be unique")
    if len(set(names)) != m:
        raise ValueError(f"duplicated keypoint names in {names}")
    header = [
        ["scorer"] + [scorer] * (3 * m),
        ["bodyparts"] + [b for b in names for _ in range(3)],
        ["coords"] + ["x", "y", "likelihood"] * m,
    ]
    lines = [",".join(_csv_field(c) for c in row) for row in header]
    values = np.concatenate([xy, likelihood[..., None]], axis=-1).reshape(n, 3 * m)
    for frame, row in zip(frames, values, strict=True):
        lines.append(",".join([str(int(frame)), *(_csv_number(v) for v in row)]))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def synthetic_metadata(trial: SyntheticTrial) -> dict[str, Any]:
    """Build the ``metadata.json`` content of a synthetic trial (fields as in the shared trials)."""
    contacts = {
        foot: [
            {"start": int(w.start), "end": int(w.end), "role": None, "source": "synthetic"}
            for w in windows
        ]
        for foot, windows in trial.contacts.items()
    }
    return _json_ready(
        {
            "trial": trial.name,
            "subject": trial.subject,
            "fps": float(trial.fps),
            "start_frame": int(trial.start_frame),
            "end_frame": int(trial.end_frame),
            "n_frames": int(trial.n_frames),
            "cameras": list(trial.camera_names),
            "cam_sync": [{"cam": c, "frame_offset": 0} for c in trial.camera_names],
            "ground_plane_height_m": 0.0,
            "contacts": contacts,
            "body_weight_N": float(trial.body_weight_N),
            "body_mass_kg": float(trial.body_mass_kg),
            "notes": [
                f"Synthetic trial generated by wildmotion.synthetic.gallop (model "
                f"{trial.skeleton!r}, subject {trial.subject!r}); ground truth in truth/truth.npz.",
                "Contacts: frames where the true paw height is below 0.02 m.",
                "Likelihoods are synthetic: gross outliers carry likelihood 1, missing "
                "detections (NaN) likelihood 0.",
            ],
        }
    )


def write_synthetic_trial(trial: SyntheticTrial, folder: Path) -> Path:
    """Write a synthetic trial as a trial folder.

    Writes ``metadata.json``, ``pose_2d/<cam>DLC_synthetic.csv`` for every camera (body
    parts in the DeepLabCut network's order where the trial has exactly those keypoints),
    ``calibration/calibration.toml`` and ``truth/truth.npz`` (keys ``positions``,
    ``marker_names``, ``q``, ``q_names``, ``start_frame``, ``fps``, ``source``: the layout of
    the shared ``reference/*.npz`` files, readable with
    :func:`wildmotion.io.estimate.read_reference_npz`). Existing files of these names are
    replaced; other files in the folder are left alone.

    Parameters
    ----------
    trial : SyntheticTrial
        The trial (see :func:`wildmotion.synthetic.gallop.make_synthetic_trial`).
    folder : pathlib.Path
        Trial folder, created if needed.

    Returns
    -------
    pathlib.Path
        The trial folder.
    """
    folder = Path(folder)
    for sub in ("pose_2d", "calibration", "truth"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    meta = synthetic_metadata(trial)
    (folder / "metadata.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")

    names = list(trial.keypoint_names)
    order = list(DLC_BODYPARTS) if sorted(names) == sorted(DLC_BODYPARTS) else names
    columns = [names.index(b) for b in order]
    for j, cam in enumerate(trial.camera_names):
        write_deeplabcut_csv(
            folder / "pose_2d" / f"{cam}DLC_synthetic.csv",
            trial.frames,
            order,
            trial.detections[:, j][:, columns],
            trial.likelihood[:, j][:, columns],
        )
    write_anipose_toml(trial.rig, folder / "calibration" / "calibration.toml")
    np.savez(
        folder / "truth" / "truth.npz",
        positions=np.asarray(trial.positions_true, dtype=float),
        marker_names=np.array(names),
        q=np.asarray(trial.q_true, dtype=float),
        q_names=np.array(list(trial.q_names)),
        start_frame=np.int64(trial.start_frame),
        fps=np.float64(trial.fps),
        source=np.array(f"wildmotion.synthetic.gallop {trial.name}"),
    )
    return folder


def write_kinetic_synthetic_trial(trial: KineticSyntheticTrial, folder: Path) -> Path:
    """Write a kinetic synthetic trial as a trial folder.

    Writes everything :func:`write_synthetic_trial` writes (its
    ``metadata.json`` contacts are the trial's camera-rate stance windows, which the K-FTE
    reads), notes on the kinetic truth in ``metadata.json``, and ``truth/kinetics.npz`` with
    ``grf_N (frame, foot, xyz)``, ``torque_Nm (frame, joint)``, ``joint_names``,
    ``foot_names``, ``frames`` (camera-1 frame numbers), ``body_weight_N``, ``sim_fps`` and
    the simulation statistics (``stat_names``, ``stat_values``).

    Parameters
    ----------
    trial : KineticSyntheticTrial
        The trial (see :func:`wildmotion.synthetic.kinetics.make_kinetic_synthetic_trial`).
    folder : pathlib.Path
        Trial folder, created if needed.

    Returns
    -------
    pathlib.Path
        The trial folder.
    """
    folder = write_synthetic_trial(trial, Path(folder))
    meta_path = folder / "metadata.json"
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    meta["notes"] = [
        note
        for note in meta.get("notes", [])
        if not str(note).startswith("Contacts: frames where the true paw height")
    ] + [
        f"Kinetic truth simulated at {trial.sim_fps:g} Hz by wildmotion.synthetic.kinetics "
        "(balanced gallop tracked by the K-FTE under the equations of motion); GRF and joint "
        "torques in truth/kinetics.npz.",
        "Contacts: the camera frames at which a paw is in stance in the simulation (its true "
        "GRF may be non-zero there and is zero elsewhere).",
    ]
    meta_path.write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    names = sorted(trial.sim_stats)
    np.savez(
        folder / KINETIC_TRUTH_FILE,
        grf_N=np.asarray(trial.grf_true, dtype=float),
        torque_Nm=np.asarray(trial.torque_true, dtype=float),
        joint_names=np.array(list(trial.joint_names)),
        foot_names=np.array(list(trial.foot_names)),
        frames=np.asarray(trial.frames, dtype=np.int64),
        body_weight_N=np.float64(trial.body_weight_N),
        sim_fps=np.float64(trial.sim_fps),
        stat_names=np.array(names),
        stat_values=np.array([float(trial.sim_stats[k]) for k in names]),
    )
    return folder


def read_kinetic_truth(folder: Path | str) -> xr.Dataset:
    """Read the kinetic truth of a synthetic trial (:data:`KINETIC_TRUTH_FILE`).

    Parameters
    ----------
    folder : pathlib.Path or str
        The trial folder (written by :func:`write_kinetic_synthetic_trial`).

    Returns
    -------
    xarray.Dataset
        ``grf(frame, foot, space)`` in N and ``torque(frame, joint)`` in N m, ``frame`` the
        camera-1 frame; attrs ``body_weight_N`` and ``sim_fps``.

    Raises
    ------
    FileNotFoundError
        If the folder has no kinetic truth.
    """
    path = Path(folder) / KINETIC_TRUTH_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no kinetic truth: {path} does not exist")
    with np.load(path) as npz:
        frame = npz["frames"].astype(np.int64)
        return xr.Dataset(
            {
                "grf": (("frame", "foot", "space"), npz["grf_N"], {"units": "N"}),
                "torque": (("frame", "joint"), npz["torque_Nm"], {"units": "N m"}),
            },
            coords={
                "frame": frame,
                "foot": [str(f) for f in npz["foot_names"]],
                "space": ["x", "y", "z"],
                "joint": [str(j) for j in npz["joint_names"]],
            },
            attrs={
                "body_weight_N": float(npz["body_weight_N"]),
                "sim_fps": float(npz["sim_fps"]),
            },
        )

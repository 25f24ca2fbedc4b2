"""Recover cameras of the shared trials from the animal and compare with the shared calibration.

Usage::

    python benchmarks/calibrate_from_animal.py [--data DIR] [--no-fte] [--json out.json]

Runs ``calibrate from-animal`` the way the command does
(:func:`wildmotion.calibration.cameras_from_animal`: bundle adjustment, default options) for
the far-side cameras cam3 and cam4 of every kinetic trial and for each camera of every AcinoSet
trial in turn (the others fixed), and prints per recovery:

- the rotation (degrees) and centre distance (m) from the shared calibration, next to the
  recovery's own standard deviations (Gauss-Newton);
- the **data floor**: the same difference for each camera's pose fitted (robust least squares,
  from the shared pose) to its own detections of the *reference's* 3D solution
  (``reference/fte.npz``), i.e. what perfect 3D keypoints would give, with the median
  reprojection error of those detections at the shared and at the fitted pose; where the floor
  is degrees while the two medians agree, the keypoints cannot pin the camera closer than that;
- with ``--fte`` (the default), the FTE's MPE against the reference and its median
  reprojection residual with the recovered cameras in place of the given ones, next to the
  same with the given cameras.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import shutil  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from wildmotion.api import load_model, load_trial  # noqa: E402
from wildmotion.calibration import (  # noqa: E402
    RecoveryOptions,
    cameras_from_animal,
    pose_difference,
)
from wildmotion.errors import WildmotionError  # noqa: E402
from wildmotion.estimation.fte import fit_fte  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.model.cameras import Camera  # noqa: E402
from wildmotion.model.trial import Trial  # noqa: E402

THRESHOLD = 0.5


def floor_difference(
    camera: Camera, points: np.ndarray, uv: np.ndarray
) -> tuple[float, float, float, float]:
    """Pose of ``camera`` fitted to detections ``uv`` of known ``points``.

    Returns its rotation (degrees) and centre (m) difference from ``camera``, and the median
    reprojection error (px) of the detections at ``camera``'s pose and at the fitted one.
    """

    def moved(p: np.ndarray) -> Camera:
        rot = Rotation.from_rotvec(p[:3]).as_matrix() @ camera.rotation
        return replace(camera, rotation=rot, translation=camera.translation + p[3:])

    def errors(p: np.ndarray) -> np.ndarray:
        return (moved(p).project(points) - uv).ravel()

    sol = least_squares(errors, np.zeros(6), loss="soft_l1", f_scale=3.0)
    medians = [
        float(np.median(np.hypot(*errors(p).reshape(-1, 2).T))) for p in (np.zeros(6), sol.x)
    ]
    return (*pose_difference(moved(sol.x), camera), *medians)


def fte_summary(trial: Trial, skeleton, rig, ref: np.lib.npyio.NpzFile) -> tuple[float, float]:
    """MPE (mm) against the reference and median residual (px) of the FTE with ``rig``."""
    params = skeleton.parameters(trial.subject)
    det, lik = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    result = fit_fte(skeleton, params, rig, det, lik, trial.fps)
    uv = rig.project(result.positions).transpose(1, 0, 2, 3)
    res = np.linalg.norm(uv - det, axis=-1)[lik > THRESHOLD]
    return mpe(result.positions, ref["positions"]), float(np.median(res))


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--no-fte", dest="fte", action="store_false", help="skip the FTE columns")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=max(170, shutil.get_terminal_size().columns))
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    skeleton = load_model("cheetah")
    rows = []
    for entry in entries:
        folder = args.data / entry["dir"]
        trial = load_trial(folder, model=skeleton)
        ref = np.load(folder / "reference" / "fte.npz")
        det, lik = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
        kinetic = entry["dir"].startswith("kinetic")
        groups = [["cam3", "cam4"]] if kinetic else [[name] for name in trial.rig.names]
        given = fte_summary(trial, skeleton, trial.rig, ref) if args.fte else None
        for names in groups:
            t0 = time.perf_counter()
            row = {"trial": entry["dir"], "cameras": ",".join(names)}
            try:
                options = RecoveryOptions(likelihood_threshold=THRESHOLD)
                result = cameras_from_animal(trial, names, options=options)
                rig, report = result.rig, result.bundle
            except WildmotionError as err:
                row["error"] = str(err).splitlines()[0]
                rig = None
            row["time_s"] = time.perf_counter() - t0
            for name in names:
                c = trial.rig.names.index(name)
                width, height = trial.rig[name].image_size
                u, v = det[:, c, :, 0], det[:, c, :, 1]
                with np.errstate(invalid="ignore"):  # DeepLabCut's border predictions excluded
                    inside = (u >= 6) & (u <= width - 7) & (v >= 6) & (v <= height - 7)
                used = (lik[:, c] > THRESHOLD) & inside
                floor = floor_difference(trial.rig[name], ref["positions"][used], det[:, c][used])
                cam = dict(
                    zip(("floor_deg", "floor_m", "shared_px", "floor_px"), floor, strict=True)
                )
                if rig is not None:
                    angle, dist = pose_difference(rig[name], trial.rig[name])
                    rec = report.cameras[name]
                    cam |= {
                        "deg": angle,
                        "m": dist,
                        "sd_deg": rec.rotation_sd_deg,
                        "sd_m": rec.position_sd_m,
                        "median_px": rec.median_px,
                    }
                row[name] = cam
            if args.fte and rig is not None:
                row["fte_given"] = given
                row["fte_recovered"] = fte_summary(trial, skeleton, rig, ref)
            rows.append(row)
            console.print(f"{entry['dir']} {row['cameras']}: {row['time_s']:.1f} s")
    table = Table(title="cameras recovered from the animal vs the shared calibration")
    cols = [
        "trial",
        "camera",
        "deg",
        "m",
        "sd deg",
        "sd m",
        "floor deg",
        "floor m",
        "floor median px shared / fitted",
        "median px",
        "time s",
        "FTE MPE mm given / recovered",
        "FTE median px given / recovered",
    ]
    for col in cols:
        table.add_column(col, justify="left" if col in ("trial", "camera") else "right")
    for r in rows:
        for name in r["cameras"].split(","):
            c = r[name]
            cells = [r["trial"].split("/")[-1], name]
            if "deg" in c:
                cells += [f"{c[k]:.2f}" for k in ("deg", "m", "sd_deg", "sd_m")]
            else:
                cells += ["refused", "", "", ""]
            cells += [f"{c['floor_deg']:.2f}", f"{c['floor_m']:.2f}"]
            cells += [f"{c['shared_px']:.2f} / {c['floor_px']:.2f}"]
            cells += [f"{c['median_px']:.2f}" if "median_px" in c else "", f"{r['time_s']:.1f}"]
            if "fte_recovered" in r:
                (g_mpe, g_med), (r_mpe, r_med) = r["fte_given"], r["fte_recovered"]
                cells += [f"{g_mpe:.1f} / {r_mpe:.1f}", f"{g_med:.2f} / {r_med:.2f}"]
            else:
                cells += ["", ""]
            table.add_row(*cells)
    console.print(table)
    for label, kin in (("kinetic cam3/cam4", True), ("AcinoSet one camera", False)):
        cams = [
            r[n]
            for r in rows
            if r["trial"].startswith("kinetic") == kin
            for n in r["cameras"].split(",")
        ]
        done = [c for c in cams if "deg" in c]
        console.print(
            f"{label}: {len(done)}/{len(cams)} recovered; median difference "
            f"{np.median([c['deg'] for c in done]):.2f} deg, "
            f"{np.median([c['m'] for c in done]):.2f} m; data floor median "
            f"{np.median([c['floor_deg'] for c in cams]):.2f} deg "
            f"({np.min([c['floor_deg'] for c in cams]):.2f}-"
            f"{np.max([c['floor_deg'] for c in cams]):.2f}), "
            f"{np.median([c['floor_m'] for c in cams]):.2f} m"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

"""Joint torques from measured forces (``kfte-measured``) beside the reference's, and their floor.

Usage::

    python benchmarks/measured_torques.py [--data DIR] [--methods kfte-measured,...]
        [--no-synthetic]

For each shared kinetic trial the K-FTE is fitted with the force plates' GRF as inputs
(``kfte-measured``; by default also the blind ``kfte-sinusoidal`` and ``kfte-freeform``, whose
torques come with their own GRF), and its leg joint torques (body weights x metres) are
compared with the reference's K-FTE with the GRF fixed to the plates
(``reference/kfte_forceplate_grf.npz``), per joint group of the model file
(:func:`wildmotion.evaluation.torque_agreement`: mean per-joint correlation, pooled
correlation, RMSE in BW m and in % of the reference's peak).

The floor row is our own inverse dynamics applied to the reference's motion (its ``q``, turned
into our coordinates) and its GRF: what the two models' torques share when they are given the
same motion and forces. It is far from exact because the reference's motion is not consistent
with its forces (it keeps a dynamics slack), so no estimate can be expected to agree with the
reference's torques better than the floor does.

Sign convention: the reference's leg pitch torques (``kfte-reference.md`` section 2.1, its
motor-frame convention) are the negative of ours, so ours are multiplied by -1 before the
comparison (on the floor, the right hind ankle correlates at -0.99 before the flip).

``--synthetic`` (default on): the kinetic demo's gallop (1 kHz simulation, 4 cameras at
200 fps) fitted with its true GRF as the plates: torque RMSE in % of each group's true peak
(target 5 %).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import xarray as xr
from _common import benchmark_parser, shared_trials
from rich.console import Console
from rich.table import Table

from wildmotion.api import fit, load_trial
from wildmotion.estimation.kfte import KfteOptions
from wildmotion.evaluation import torque_agreement
from wildmotion.io.estimate import read_reference_npz
from wildmotion.io.forceplates import write_force_plates
from wildmotion.model.trial import Trial
from wildmotion.skeleton.dynamics import central_inverse_dynamics
from wildmotion.skeleton.kinematics import coordinates_from_euler_angles

#: The reference's leg motors (``tau_names`` of its solutions) by the cheetah model's joints.
REFERENCE_MOTORS = {
    "l_shoulder_pitch": "front-left-hip-pitch",
    "l_front_knee_pitch": "UFL_LFL_torque",
    "l_front_ankle_pitch": "LFL_HFL_torque",
    "r_shoulder_pitch": "front-right-hip-pitch",
    "r_front_knee_pitch": "UFR_LFR_torque",
    "r_front_ankle_pitch": "LFR_HFR_torque",
    "l_hip_pitch": "back-left-hip-pitch",
    "l_back_knee_pitch": "UBL_LBL_torque",
    "l_back_ankle_pitch": "LBL_HBL_torque",
    "r_hip_pitch": "back-right-hip-pitch",
    "r_back_knee_pitch": "UBR_LBR_torque",
    "r_back_ankle_pitch": "LBR_HBR_torque",
}
#: Our leg pitch torques times this are in the reference's sign convention (module docstring).
REFERENCE_SIGN = -1.0


def reference_torques(path: Path) -> xr.DataArray:
    """The reference's leg torques ``(frame, joint)`` in BW m, named by our joints."""
    ref = read_reference_npz(path)["torque_bw"]
    out = ref.sel(torque_component=list(REFERENCE_MOTORS.values()))
    return out.rename(torque_component="joint").assign_coords(joint=list(REFERENCE_MOTORS))


def floor_torques(trial: Trial, path: Path) -> xr.DataArray:
    """Our inverse dynamics of the reference's motion and GRF (BW m, reference sign)."""
    skeleton = trial.model
    params = skeleton.parameters(trial.subject)
    with np.load(path) as ref:
        q = coordinates_from_euler_angles(skeleton, ref["q"], list(ref["q_names"]))
        grf_bw = np.asarray(ref["grf_bw"], dtype=float)
        frames = int(ref["start_frame"]) + np.arange(q.shape[0])
    weight = params.total_mass * skeleton.gravity
    tau = central_inverse_dynamics(
        skeleton, q, grf_bw[1:-1] * weight, trial.fps, params.length, params.mass, params.radius
    )[:, 6:]
    names = skeleton.joint_angle_names
    torque = np.full((q.shape[0], len(names)), np.nan)
    torque[1:-1] = tau / weight
    return REFERENCE_SIGN * xr.DataArray(
        torque, dims=("frame", "joint"), coords={"frame": frames, "joint": names}
    )


def estimate_torques(estimate: xr.Dataset) -> xr.DataArray:
    """An estimate's torques in BW m, in the reference's sign convention."""
    weight = float(estimate.attrs["body_weight_N"])
    return REFERENCE_SIGN * estimate["torque"] / weight


def shared_rows(args, console: Console, methods: list[str]) -> list[dict]:
    """Agreement rows of every shared kinetic trial (floor, then each method)."""
    rows = []
    trials = shared_trials(args.data, console) or []
    for entry in trials:
        if entry["dataset"] != "kinetic":
            continue
        folder = args.data / entry["dir"]
        trial = load_trial(folder)
        groups = trial.model.joint_groups
        path = folder / "reference" / "kfte_forceplate_grf.npz"
        reference = reference_torques(path)
        series = {"floor: our ID of the reference's motion + GRF": (floor_torques(trial, path), 0)}
        for method in methods:
            with console.status(f"{trial.name}: {method}"):
                t0 = time.perf_counter()
                estimate = fit(trial, method)
                seconds = time.perf_counter() - t0
            series[method] = (estimate_torques(estimate), seconds)
        for label, (torque, seconds) in series.items():
            table = torque_agreement(torque, reference, groups)
            rows.append({"trial": trial.name, "series": label, "seconds": seconds, "table": table})
    return rows


def synthetic_row(console: Console) -> dict[str, float]:
    """Torque errors of ``kfte-measured`` given the true GRF of the kinetic demo's gallop."""
    from wildmotion.synthetic.demo import kinetic_errors
    from wildmotion.synthetic.folder import write_kinetic_synthetic_trial
    from wildmotion.synthetic.kinetics import make_kinetic_synthetic_trial

    with console.status("simulating the kinetic demo's gallop"):
        truth = make_kinetic_synthetic_trial()
    with tempfile.TemporaryDirectory() as tmp:
        folder = write_kinetic_synthetic_trial(truth, Path(tmp) / "trial")
        table = write_force_plates(truth.true_plates(), Path(tmp) / "grf.csv")
        trial = load_trial(folder)
        with console.status("synthetic: kfte-measured"):
            estimate = fit(trial, "kfte-measured", KfteOptions(force_plates=str(table)))
    return kinetic_errors(estimate, truth)


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--methods", default="kfte-measured,kfte-sinusoidal,kfte-freeform")
    parser.add_argument("--no-synthetic", dest="synthetic", action="store_false")
    args = parser.parse_args()
    console = Console(width=150)
    rows = shared_rows(args, console, args.methods.split(","))
    table = Table(title="leg joint torques against the reference's plate-driven K-FTE (BW m)")
    for column in ("trial", "torques", "group", "mean r", "pooled r", "RMSE", "% of peak", "s"):
        table.add_column(column, justify="right" if column not in ("trial", "torques") else "left")
    for row in rows:
        for group, values in row["table"].iterrows():
            table.add_row(
                row["trial"] if group == "all" else "",
                row["series"] if group == "all" else "",
                str(group),
                f"{values['mean_r']:+.2f}",
                f"{values['pooled_r']:+.2f}",
                f"{values['rmse']:.3f}",
                f"{values['rmse_pct_peak']:.0f}",
                f"{row['seconds']:.1f}" if group == "all" and row["seconds"] else "",
            )
        table.add_section()
    console.print(table)
    means = (
        pd.DataFrame([{"series": r["series"], **r["table"].loc["all"].to_dict()} for r in rows])
        .groupby("series", sort=False)[["mean_r", "pooled_r", "rmse"]]
        .mean()
    )
    console.print("mean over the trials (all leg joints):")
    console.print(means.round(3).to_string())
    if args.synthetic:
        errors = synthetic_row(console)
        groups = [k.removeprefix("torque_rmse_pct_") for k in errors if k.startswith("torque_rmse")]
        console.print(
            "synthetic gallop, true GRF as plates: torque RMSE "
            + ", ".join(f"{g} {errors[f'torque_rmse_pct_{g}']:.1f} %" for g in groups)
            + f" of peak (target 5 %); MPE {errors['mpe_mm']:.1f} mm"
        )


if __name__ == "__main__":
    main()

"""Fit every shared trial and print a table of times and accuracy per method.

Usage::

    python benchmarks/fit_shared_trials.py [--methods fte,kfte-sinusoidal,kfte-freeform]
        [--data DIR] [--warm] [--json out.json]

Each trial is fitted the way ``wildmotion fit`` does it. By default the solver cache is cleared
before every fit, so "build" is a cold build; ``--warm`` reuses solvers across trials of the same
structure (frame count and camera models), as a batch run would. For ``fte``, MPE is against the
reference FTE (``reference/fte.npz``) and "median" is the median reprojection residual over
detections with likelihood > 0.5, next to the reference FTE's median over the same detections.
For the K-FTE methods, MPE is against the project's own FTE (the initialisation) and the GRF
columns compare with the force plates where the trial has them; for the sinusoidal prior, the
last column is the share of stance frames whose vertical GRF lies on the floor / ceiling of the
prior's +-20 % band (there the prior, not the motion, set it). Times include the kinematic FTE
that initialises the K-FTE, the reading of the trial and the uncertainty, not the process's
one-time imports: the first trial is read once before the clock starts (xarray imports Dask's
array module at its first array where Dask is installed, about 0.5 s once per process).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import shutil  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, machine_speed, median_residuals, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, load_trial  # noqa: E402
from wildmotion.estimation.nlp import clear_solver_cache  # noqa: E402
from wildmotion.evaluation import align_grf, grf_errors, mpe  # noqa: E402
from wildmotion.io.skeleton import load_skeleton  # noqa: E402


def fit_row(folder: Path, name: str, method: str, skeleton, warm: bool) -> dict:
    if not warm:
        clear_solver_cache()
    t0 = time.perf_counter()
    trial = load_trial(folder, skeleton)
    ds = fit(trial, method)
    total = time.perf_counter() - t0
    ref = np.load(folder / "reference" / "fte.npz")
    median, ref_median = median_residuals(ds, ref)
    row = {
        "trial": name,
        "method": method,
        "cameras": trial.n_views,
        "frames": trial.n_frames,
        "build_s": ds.attrs["build_time_s"],
        "solve_s": ds.attrs["solve_time_s"],
        "total_s": total,
        "iterations": ds.attrs["iterations"],
        "median_px": median,
        "ref_median_px": ref_median,
    }
    if method == "fte":
        row["mpe_mm"] = mpe(ds["position"].to_numpy(), ref["positions"])
    else:
        row["mpe_mm"] = mpe(ds["position"].to_numpy(), ds["fte_position"].to_numpy())
        bounds = ds.attrs.get("grf_prior_bound_frames")
        if bounds:  # sinusoidal: share of stance frames with Fz on the band's floor / ceiling
            stance = sum(b["stance"] for b in bounds.values())
            row["band_floor_pct"] = 100 * sum(b["floor"] for b in bounds.values()) / stance
            row["band_ceiling_pct"] = 100 * sum(b["ceiling"] for b in bounds.values()) / stance
        if trial.force_plates is not None:
            est, meas = align_grf(ds["grf"], trial.force_plates)
            table = grf_errors(est.to_numpy(), meas.to_numpy(), trial.fps, list(est["foot"].values))
            row["grf_rmse_N"] = float(table.loc["all", "rmse_z_N"])
            row["grf_rmse_pct"] = float(table.loc["all", "rmse_z_pct_peak"])
            row["impulse_err_pct"] = float(table.loc["all", "impulse_err_pct"])
    return row


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--methods", default="fte")
    parser.add_argument("--warm", action="store_true", help="reuse solvers across trials")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=max(210, shutil.get_terminal_size().columns))
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    skeleton = load_skeleton("cheetah")
    load_trial(args.data / entries[0]["dir"], skeleton)  # the one-time imports, off the clock
    speed_before = machine_speed()
    rows = []
    for method in args.methods.split(","):
        for entry in entries:
            row = fit_row(args.data / entry["dir"], entry["dir"], method, skeleton, args.warm)
            rows.append(row)
            console.print(
                f"{method} {entry['dir']}: {row['total_s']:.1f} s, MPE {row['mpe_mm']:.1f}"
            )
    for method in args.methods.split(","):
        sub = [r for r in rows if r["method"] == method]
        kinetic = method != "fte"
        table = Table(title=f"{method} on the shared trials (this machine)")
        cols = [
            "trial",
            "cams",
            "frames",
            "build s",
            "solve s",
            "total s",
            "iter",
            "MPE vs own FTE mm" if kinetic else "MPE vs ref mm",
            "median px",
            "ref median px",
        ]
        if kinetic:
            cols += ["GRF RMSE N", "% peak", "impulse err %", "Fz on band floor / ceil %"]
        for col in cols:
            table.add_column(col, justify="left" if col == "trial" else "right")
        for r in sub:
            cells = [
                r["trial"],
                str(r["cameras"]),
                str(r["frames"]),
                f"{r['build_s']:.1f}",
                f"{r['solve_s']:.1f}",
                f"{r['total_s']:.1f}",
                str(r["iterations"]),
                f"{r['mpe_mm']:.1f}",
                f"{r['median_px']:.2f}",
                f"{r['ref_median_px']:.2f}",
            ]
            if kinetic:
                cells += [
                    f"{r[k]:.1f}" if k in r else "-"
                    for k in ("grf_rmse_N", "grf_rmse_pct", "impulse_err_pct")
                ]
                cells.append(
                    f"{r['band_floor_pct']:.0f} / {r['band_ceiling_pct']:.0f}"
                    if "band_floor_pct" in r
                    else "-"
                )
            table.add_row(*cells)
        table.add_section()
        mean = [
            "mean",
            "",
            "",
            "",
            "",
            f"{np.mean([r['total_s'] for r in sub]):.1f}",
            "",
            f"{np.mean([r['mpe_mm'] for r in sub]):.1f}",
            "",
            "",
        ]
        if kinetic:
            grf = [r["grf_rmse_N"] for r in sub if "grf_rmse_N" in r]
            mean += [f"{np.mean(grf):.1f}" if grf else "-", "", "", ""]
        table.add_row(*mean)
        console.print(table)
    speed_after = machine_speed()
    console.print(
        f"machine speed: a fixed pure-Python loop (20 million additions) took "
        f"{speed_before:.2f} s before and {speed_after:.2f} s after the fits; load average "
        f"{os.getloadavg()[0]:.2f}"
    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

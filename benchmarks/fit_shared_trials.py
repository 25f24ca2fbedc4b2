"""Fit every shared trial with the kinematic FTE and print a table of times and accuracy.

Usage::

    python benchmarks/fit_shared_trials.py [--data DIR] [--warm] [--json out.json]

Each trial is fitted the way ``wildmotion fit`` does it. By default the solver cache is cleared
before every trial, so "build" is a cold build; ``--warm`` reuses solvers across trials of the
same structure (same frame count and camera models), as a batch run would. MPE is against the
reference FTE (``reference/fte.npz``); "median" is the median reprojection residual over
detections with likelihood > 0.5, next to the reference FTE's median over the same detections.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.estimation import fte  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.pipeline import fit_trial  # noqa: E402
from wildmotion.skeleton.spec import load_skeleton  # noqa: E402
from wildmotion.trial import load_trial  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cheetah"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--warm", action="store_true", help="reuse solvers across trials")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console()
    index = args.data / "index.json"
    if not index.is_file():
        console.print(f"shared data not found at {args.data}: nothing to benchmark")
        return
    skeleton = load_skeleton("cheetah")
    rows = []
    for entry in json.loads(index.read_text())["trials"]:
        folder = args.data / entry["dir"]
        if not args.warm:
            fte._SOLVERS.clear()
        t0 = time.perf_counter()
        trial = load_trial(folder, skeleton.marker_names, 0.5, skeleton.foot_names)
        ds = fit_trial(trial, skeleton, "fte")
        total = time.perf_counter() - t0
        ref = np.load(folder / "reference" / "fte.npz")
        used = ds["likelihood"].to_numpy() > 0.5
        res = np.linalg.norm(ds["reprojection_residual"].to_numpy(), axis=-1)
        ref_res = np.linalg.norm(ref["residual_px"], axis=-1)
        rows.append(
            {
                "trial": entry["dir"],
                "cameras": trial.n_views,
                "frames": trial.n_frames,
                "build_s": ds.attrs["build_time_s"],
                "solve_s": ds.attrs["solve_time_s"],
                "total_s": total,
                "iterations": ds.attrs["iterations"],
                "mpe_mm": mpe(ds["position"].to_numpy(), ref["positions"]),
                "median_px": float(np.median(res[used])),
                "ref_median_px": float(np.median(ref_res[used])),
            }
        )
        console.print(f"{entry['dir']}: {total:.1f} s, MPE {rows[-1]['mpe_mm']:.1f} mm")
    table = Table(title="Kinematic FTE on the shared trials (this machine)")
    for col in (
        "trial",
        "cams",
        "frames",
        "build s",
        "solve s",
        "total s",
        "iter",
        "MPE mm",
        "median px",
        "ref median px",
    ):
        table.add_column(col, justify="left" if col == "trial" else "right")
    for r in rows:
        table.add_row(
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
        )
    mpes = [r["mpe_mm"] for r in rows]
    table.add_section()
    table.add_row(
        "mean",
        "",
        "",
        "",
        "",
        f"{np.mean([r['total_s'] for r in rows]):.1f}",
        "",
        f"{np.mean(mpes):.1f}",
        "",
        "",
    )
    console.print(table)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

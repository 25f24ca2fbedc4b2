"""Fit cuts of the shared trials: do the defaults hold on trials they were not checked on?

Usage::

    python benchmarks/cut_trials.py [--frames 6] [--methods kfte-sinusoidal,kfte-freeform]
        [--data DIR] [--json out.json]

Every shared trial is cut by ``--frames`` frames at its start and, separately, at its end, and
its metadata's contact windows are removed, so that the K-FTE detects them on the kinematic FTE
(the path of a trial without force plates or annotated contacts). Each cut is fitted the way
``wildmotion fit`` does it (solvers shared between cuts of one structure, as in a batch run) and
the table gives, per cut and method: whether IPOPT converged, iterations, total time, the MPE
against the project's own FTE, and the range of mean vertical GRF (body weights) that the
detected windows and the GRF bounds allow (about 1 for a plausible contact schedule).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from _common import benchmark_parser, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, load_trial  # noqa: E402
from wildmotion.errors import WildmotionError  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.io.skeleton import load_skeleton  # noqa: E402


def write_cut(source: Path, target: Path, at: str, frames: int) -> None:
    """A trial folder ``target`` with ``source``'s data, cut at its ``start`` or ``end``."""
    target.mkdir(parents=True)
    for sub in ("pose_2d", "calibration"):
        (target / sub).symlink_to(source / sub)
    meta = json.loads((source / "metadata.json").read_text())
    if at == "start":
        meta["start_frame"] += frames
    else:
        meta["end_frame"] -= frames
    meta["n_frames"] = meta["end_frame"] - meta["start_frame"] + 1
    meta.pop("contacts", None)
    (target / "metadata.json").write_text(json.dumps(meta, indent=1))


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--frames", type=int, default=6, help="frames cut at one end")
    parser.add_argument("--methods", default="kfte-sinusoidal,kfte-freeform")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=max(120, shutil.get_terminal_size().columns))
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    skeleton = load_skeleton("cheetah")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for entry in entries:
            for at in ("start", "end"):
                folder = Path(tmp) / f"{Path(entry['dir']).name}_cut_{at}"
                write_cut(args.data / entry["dir"], folder, at, args.frames)
                trial = load_trial(folder, skeleton)
                for method in args.methods.split(","):
                    row = {"trial": Path(entry["dir"]).name, "cut": at, "method": method}
                    t0 = time.perf_counter()
                    try:
                        ds = fit(trial, method)
                    except (WildmotionError, ValueError) as err:
                        row["error"] = str(err).splitlines()[0]
                    else:
                        support = [float(v) for v in ds.attrs["grf_weight_support_bw"]]
                        row |= {
                            "frames": trial.n_frames,
                            "iterations": int(ds.attrs["iterations"]),
                            "mpe_mm": mpe(ds["position"].to_numpy(), ds["fte_position"].to_numpy()),
                            "support_bw": support,
                        }
                    row["total_s"] = time.perf_counter() - t0
                    rows.append(row)
                    console.print(
                        f"{row['trial']} cut at {at}, {method}: "
                        + (row["error"] if "error" in row else f"MPE {row['mpe_mm']:.1f} mm")
                    )
    table = Table(title=f"shared trials cut by {args.frames} frames, contacts re-detected")
    for col in (
        "trial",
        "cut",
        "method",
        "frames",
        "iter",
        "total s",
        "MPE vs own FTE mm",
        "weight support BW",
    ):
        table.add_column(col, justify="left" if col in ("trial", "cut", "method") else "right")
    for r in rows:
        if "error" in r:
            table.add_row(r["trial"], r["cut"], r["method"], "failed: " + r["error"][:60])
            continue
        lo, hi = r["support_bw"]
        table.add_row(
            r["trial"],
            r["cut"],
            r["method"],
            str(r["frames"]),
            str(r["iterations"]),
            f"{r['total_s']:.1f}",
            f"{r['mpe_mm']:.1f}",
            f"{lo:.2f}-{hi:.2f}",
        )
    console.print(table)
    for method in args.methods.split(","):
        sub = [r for r in rows if r["method"] == method]
        done = [r for r in sub if "error" not in r]
        console.print(
            f"{method}: {len(done)}/{len(sub)} cuts fitted; MPE vs own FTE max "
            f"{max(r['mpe_mm'] for r in done):.1f} mm, total time max "
            f"{max(r['total_s'] for r in done):.1f} s"
            if done
            else f"{method}: none fitted"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, default=float))


if __name__ == "__main__":
    main()

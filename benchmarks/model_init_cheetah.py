"""``model init --template cheetah`` on each shared trial against the preset's subject values.

Usage::

    python benchmarks/model_init_cheetah.py [--data DIR] [--json out.json]

For every shared trial, a model is made from that trial alone (:func:`wildmotion.init_model`:
the lengths fitted to its detections, left = right) and compared with the preset's values for
the trial's subject: each length's ratio to the preset's (and how many are within 5 %), then
the FTE with each model: the MPE between the two fits (mm), each fit's median reprojection
residual (px, detections of likelihood > 0.5: how well each model explains the video) and each
fit's MPE against the reference FTE (``reference/fte.npz``). A made model that is 20-60 % off
the preset on some links yet fits the detections better says that the preset's values are not
this recording's geometry: the target "within 5 % of the preset" then asks the fit to explain
the video worse.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, median_px, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, init_model, load_model, load_trial  # noqa: E402
from wildmotion.estimation.fte import FteOptions  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.io.estimate import read_reference_npz  # noqa: E402


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=170)
    trials = shared_trials(args.data, console)
    if trials is None:
        return
    console.print(f"load average {os.getloadavg()}")
    preset = load_model("cheetah")
    options = FteOptions(uncertainty=False)
    rows = []
    for entry in trials:
        folder = args.data / entry["dir"]
        t0 = time.perf_counter()
        with console.status(f"{entry['dir']}: model init"):
            made = init_model("cheetah", [folder])
        init_s = time.perf_counter() - t0
        trial = load_trial(folder, preset)
        ours = preset.parameters(trial.subject).length
        theirs = made.skeleton.parameters(made.subject).length
        ratio = theirs / ours
        fits = {}
        for label, model in (("preset", preset), ("made", made.skeleton)):
            with console.status(f"{entry['dir']}: FTE with the {label} model"):
                fits[label] = fit(load_trial(folder, model), "fte", options)
        reference = read_reference_npz(folder / "reference" / "fte.npz")
        names = list(reference["keypoint"].values)
        positions = {k: ds["position"].sel(keypoint=names).to_numpy() for k, ds in fits.items()}
        residual = {
            k: median_px(ds["reprojection_residual"].to_numpy(), ds["likelihood"].to_numpy())
            for k, ds in fits.items()
        }
        ref_positions = reference["position"].to_numpy()
        row = {
            "trial": entry["dir"],
            "subject": trial.subject,
            "within_5pct": int(np.sum(np.abs(ratio - 1) <= 0.05)),
            "links": len(ratio),
            "ratio_min": float(ratio.min()),
            "ratio_max": float(ratio.max()),
            "fte_mpe_between_mm": mpe(positions["made"], positions["preset"]),
            "preset_px": residual["preset"],
            "made_px": residual["made"],
            "preset_vs_ref_mm": mpe(positions["preset"], ref_positions),
            "made_vs_ref_mm": mpe(positions["made"], ref_positions),
            "init_s": init_s,
        }
        console.print(row)
        rows.append(row)
    table = Table(title="model init --template cheetah, one trial each, against the preset")
    columns = ("trial", "links within 5 %", "length / preset", "FTE made vs preset mm")
    columns += ("median px preset / made", "MPE vs reference mm preset / made", "init s")
    for column in columns:
        table.add_column(column, justify="left" if column == "trial" else "right")
    for r in rows:
        table.add_row(
            r["trial"],
            f"{r['within_5pct']} of {r['links']}",
            f"{r['ratio_min']:.2f}-{r['ratio_max']:.2f}",
            f"{r['fte_mpe_between_mm']:.1f}",
            f"{r['preset_px']:.2f} / {r['made_px']:.2f}",
            f"{r['preset_vs_ref_mm']:.1f} / {r['made_vs_ref_mm']:.1f}",
            f"{r['init_s']:.0f}",
        )
    console.print(table)
    better = sum(r["made_px"] < r["preset_px"] for r in rows)
    console.print(f"the made model explains the detections better on {better} of {len(rows)}")
    console.print(f"load average {os.getloadavg()}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

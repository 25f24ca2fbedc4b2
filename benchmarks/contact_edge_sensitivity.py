"""How much the K-FTE's GRF depend on one frame of contact timing: the plate windows shifted.

Usage::

    python benchmarks/contact_edge_sensitivity.py [--data DIR]
        [--methods kfte-sinusoidal,kfte-freeform]

Per shared kinetic trial, each method is fitted with the plate windows of its metadata and
with every window's touchdown (TD) or lift-off (LO) moved by one frame earlier (-1) or later
(+1); the vertical GRF RMSE against the plates is printed with its ratio to that of the plate
windows. It is the floor of the contact issue's "vertical RMSE within 10 % of the plate
windows'" target: a detection whose edges are within the timing target (one frame) can still
move the RMSE by the largest of these ratios. The fits skip the uncertainty (it does not
change the GRF).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import copy  # noqa: E402
from dataclasses import replace  # noqa: E402

from _common import benchmark_parser, shared_trials  # noqa: E402
from contact_detection import _grf_row  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, load_trial  # noqa: E402
from wildmotion.estimation.fte import FteOptions  # noqa: E402
from wildmotion.estimation.kfte import KfteOptions  # noqa: E402
from wildmotion.model.trial import Trial  # noqa: E402

#: Edge shifts (frames) of every window: (touchdown, lift-off).
SHIFTS = {"plates": (0, 0), "TD -1": (-1, 0), "TD +1": (1, 0), "LO -1": (0, -1), "LO +1": (0, 1)}


def shifted(trial: Trial, touchdown: int, liftoff: int) -> Trial:
    """A copy of ``trial`` whose contact windows start and end the given frames later."""
    out = copy.copy(trial)
    out.contacts = {
        foot: [replace(w, start=w.start + touchdown, end=w.end + liftoff) for w in windows]
        for foot, windows in trial.contacts.items()
    }
    return out


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--methods", default="kfte-sinusoidal,kfte-freeform")
    args = parser.parse_args()
    console = Console(width=160)
    trials = shared_trials(args.data, console)
    if trials is None:
        return
    console.print(f"load average {os.getloadavg()}")
    options = KfteOptions(fte=FteOptions(uncertainty=False))
    methods = args.methods.split(",")
    table = Table(title="vertical GRF RMSE (N) with the plate windows' edges moved by one frame")
    table.add_column("trial")
    table.add_column("method")
    for label in SHIFTS:
        table.add_column(label, justify="right")
    worst = {m: 0.0 for m in methods}
    for entry in trials:
        if not entry["has_force_plates"]:
            continue
        trial = load_trial(args.data / entry["dir"])
        for method in methods:
            rmse = {}
            for label, (td, lo) in SHIFTS.items():
                with console.status(f"{trial.name} {method} {label}"):
                    ds = fit(shifted(trial, td, lo), method, options)
                rmse[label] = _grf_row(ds, trial)["rmse_N"]
            base = rmse["plates"]
            moved = list(rmse.values())[1:]
            cells = [f"{base:.1f}"] + [f"{v:.1f} (x{v / base:.3f})" for v in moved]
            worst[method] = max(worst[method], *(abs(v / base - 1) for v in rmse.values()))
            table.add_row(trial.name, method, *cells)
    console.print(table)
    for method, change in worst.items():
        console.print(f"{method}: one frame of timing moves the RMSE by up to {100 * change:.1f} %")


if __name__ == "__main__":
    main()

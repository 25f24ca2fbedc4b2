"""The learned GRF prior, held out trial by trial, against the sinusoidal and freeform priors.

Usage::

    python benchmarks/learned_prior.py [--data DIR] [--methods sinusoidal,learned-held-out,
        learned-default,freeform] [--contacts plates|detected|both] [--weight W]
        [--json out.json]

Per shared kinetic trial: ``learned-held-out`` is ``kfte-learned`` with a prior learned
(``learn_grf_prior``) from the force plates of the *other two* kinetic trials only;
``learned-default`` uses the package's prior, learned from all three (so it has seen the trial:
not a validation, shown for reference); ``sinusoidal`` and ``freeform`` as ``fit`` runs them.
``--contacts plates`` fits with the metadata's plate windows, ``detected`` with the trial's
contacts removed from a copy of its metadata (windows detected from the motion), ``both``
does both; ``--weight`` is the learned prior's ``KfteOptions.grf_prior_weight``. Columns:
vertical GRF RMSE (N and % of the plates' peak), vertical impulse error (%), the contact
edges' median absolute errors (frames) and the fit's time. Then, per method and contacts, the
means over the trials. Last, the floor of the impulse target (:func:`impulse_floor`): each
stance's impulse as the held-out prior's mean alone would give it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, shared_trials  # noqa: E402
from contact_detection import _grf_row, _without_contacts  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, load_trial  # noqa: E402
from wildmotion.estimation.kfte import KfteOptions  # noqa: E402
from wildmotion.estimation.learned_prior import learn_grf_prior  # noqa: E402
from wildmotion.evaluation import contact_timing, contact_timing_summary  # noqa: E402
from wildmotion.io.grf_prior import plate_stances, write_grf_prior  # noqa: E402

METHODS = ("sinusoidal", "learned-held-out", "learned-default", "freeform")


def impulse_floor(kinetic: list[Path]) -> Table:
    """The held-out prior's mean alone against each stance: the floor of the impulse target.

    Per complete plate stance, its mean vertical force over the stance (body weights) beside
    the mean of the other trials' stances of its limb class, which is what a prior learned on
    them expects over the same stance time: their ratio is the stance impulse error of the
    prior's mean. Where the motion does not decide the amplitude, no weight of the prior
    brings the impulse closer than this.
    """
    table = Table(title="stance impulse of the held-out prior's mean alone")
    for col in ("trial", "foot", "limb", "stance mean BW", "others' mean BW", "impulse error %"):
        table.add_column(col, justify="left" if col in ("trial", "foot", "limb") else "right")
    skeleton = load_trial(kinetic[0]).model
    stances = {f.name: plate_stances(f, skeleton) for f in kinetic}
    for name, own in stances.items():
        others = [s for other, group in stances.items() if other != name for s in group]
        for stance in own:
            expected = np.mean([np.mean(o.z) for o in others if o.limb == stance.limb])
            measured = float(np.mean(stance.z))
            table.add_row(
                name,
                stance.foot,
                stance.limb,
                f"{measured:.2f}",
                f"{expected:.2f}",
                f"{100 * (expected / measured - 1):+.0f}",
            )
    return table


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--contacts", choices=("plates", "detected", "both"), default="plates")
    parser.add_argument(
        "--weight",
        type=float,
        default=KfteOptions().grf_prior_weight,
        help="KfteOptions.grf_prior_weight (default the package's)",
    )
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=200)
    trials = shared_trials(args.data, console)
    if trials is None:
        return
    kinetic = [args.data / t["dir"] for t in trials if t["has_force_plates"]]
    methods = args.methods.split(",")
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        parser.error(f"unknown methods {unknown}; expected some of {', '.join(METHODS)}")
    contacts = ("plates", "detected") if args.contacts == "both" else (args.contacts,)
    console.print(f"load average {os.getloadavg()}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for folder in kinetic:
            trial = load_trial(folder)
            others = [f for f in kinetic if f != folder]
            samples = [s for f in others for s in plate_stances(f, trial.model)]
            held_out = write_grf_prior(learn_grf_prior(samples), Path(tmp) / f"{folder.name}.nc")
            blind = (
                load_trial(_without_contacts(folder, Path(tmp))) if "detected" in contacts else None
            )
            for method in methods:
                name, options = f"kfte-{method}", KfteOptions()
                if method.startswith("learned"):
                    name = "kfte-learned"
                    held = str(held_out) if method == "learned-held-out" else None
                    options = KfteOptions(grf_prior_file=held, grf_prior_weight=args.weight)
                for windows in contacts:
                    source = trial if windows == "plates" else blind
                    t0 = time.perf_counter()
                    ds = fit(source, name, options)
                    elapsed = time.perf_counter() - t0
                    timing = contact_timing_summary(
                        contact_timing(ds["contact"], trial.force_plates, trial.fps)
                    )
                    row = {
                        "trial": folder.name,
                        "method": method,
                        "contacts": windows,
                        **_grf_row(ds, trial),
                        "touchdown_frames": timing["median_touchdown_frames"],
                        "liftoff_frames": timing["median_liftoff_frames"],
                        "missed": timing["missed"],
                        "total_s": elapsed,
                        "load": os.getloadavg()[0],
                    }
                    console.print(row)
                    rows.append(row)
    table = Table(
        title="Vertical GRF against the plates (learned-held-out: learned on the other 2)"
    )
    for col in (
        "trial",
        "method",
        "contacts",
        "RMSE N",
        "RMSE %",
        "impulse %",
        "|td| fr",
        "|lo| fr",
        "missed",
        "s",
    ):
        table.add_column(col, justify="left" if col in ("trial", "method", "contacts") else "right")
    for r in rows:
        table.add_row(
            r["trial"],
            r["method"],
            r["contacts"],
            f"{r['rmse_N']:.1f}",
            f"{r['rmse_pct']:.1f}",
            f"{r['impulse_pct']:+.1f}",
            f"{r['touchdown_frames']:.1f}",
            f"{r['liftoff_frames']:.1f}",
            str(r["missed"]),
            f"{r['total_s']:.0f}",
        )
    for method in methods:
        for windows in contacts:
            sel = [r for r in rows if r["method"] == method and r["contacts"] == windows]
            if sel:
                table.add_row(
                    "mean",
                    method,
                    windows,
                    f"{np.mean([r['rmse_N'] for r in sel]):.1f}",
                    f"{np.mean([r['rmse_pct'] for r in sel]):.1f}",
                    f"{np.mean([abs(r['impulse_pct']) for r in sel]):.1f} (|.|)",
                    "",
                    "",
                    "",
                    "",
                )
    console.print(table)
    console.print(f"load average {os.getloadavg()}")
    console.print(impulse_floor(kinetic))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

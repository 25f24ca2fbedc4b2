"""Fit the shared trials with one camera fewer: do the defaults hold on a sparser rig?

Usage::

    python benchmarks/fewer_cameras.py [--methods fte,kfte-sinusoidal] [--data DIR]

For every shared trial, the camera with the most detections above the likelihood threshold is
left out (its detections get likelihood 0, so the solver ignores them), and the trial is fitted
the way ``wildmotion fit`` does it. The table gives, per trial and method: whether IPOPT
converged, its iterations, the total time, and the MPE against the project's FTE of the full
rig (how far losing that camera moves the answer). About 3 minutes on the 2-core VM.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import time  # noqa: E402
from pathlib import Path  # noqa: E402

from _common import benchmark_parser, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, load_trial  # noqa: E402
from wildmotion.errors import WildmotionError  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.io.skeleton import load_skeleton  # noqa: E402


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--methods", default="fte,kfte-sinusoidal")
    args = parser.parse_args()
    console = Console(width=140)
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    skeleton = load_skeleton("cheetah")
    table = Table(title="shared trials with their best-covered camera left out")
    for column in ("trial", "cameras", "left out", "method", "iter", "total s", "MPE mm"):
        table.add_column(column, justify="left" if column in ("trial", "method") else "right")
    for entry in entries:
        name = Path(entry["dir"]).name
        folder = args.data / entry["dir"]
        trial = load_trial(folder, skeleton)
        with console.status(f"{name}: full rig"):
            full = fit(trial, "fte")["position"].to_numpy()
        seen = trial.likelihood > trial.likelihood_threshold
        counts = seen.sum(dim=[d for d in seen.dims if d != "view"])
        camera = str(counts.idxmax().item())
        trial.likelihood.loc[{"view": camera}] = 0.0
        cameras = f"{trial.likelihood.sizes['view']} -> {trial.likelihood.sizes['view'] - 1}"
        for method in args.methods.split(","):
            t0 = time.perf_counter()
            with console.status(f"{name} without {camera}: {method}"):
                try:
                    ds = fit(trial, method)
                except (WildmotionError, ValueError) as err:
                    row = ["failed: " + str(err).splitlines()[0][:50], "", ""]
                else:
                    row = [
                        str(int(ds.attrs["iterations"])),
                        f"{time.perf_counter() - t0:.1f}",
                        f"{mpe(ds['position'].to_numpy(), full):.1f}",
                    ]
            table.add_row(name, cameras, camera, method, *row)
    console.print(table)
    console.print("MPE: against the FTE of the full rig; K-FTE times include their FTE")


if __name__ == "__main__":
    main()

"""How far the reference FTE solution is from an optimum of its own kind of cost.

Usage::

    python benchmarks/reference_floor.py [--data DIR]

For every shared trial, the FTE is solved three times and each result compared with the
reference FTE (``reference/fte.npz``) by MPE (mm):

- ``shipped``: the defaults, from the inverse kinematics of the triangulated points, as
  ``wildmotion fit`` runs them;
- ``shipped, from ref``: the same cost, started at the reference solution itself;
- ``ref settings, from ref``: the reference's settings for each dataset (those of
  ``benchmarks/fte_settings.py``'s ``reference`` variant: its keypoint sigmas, on the kinetic
  trials sigma 7 px, the far cameras weighted 0.6 and its tight yaw / roll limits) and no pose
  prior (the reference has none), started at the reference solution.

The last column is the floor: if the reference were an optimum of a cost like the one it
documents (``kfte-reference.md`` section 4.1), a local solve started there would stay there.
It does not: it moves as far from the reference as our own fits are, so the reference's
positions are not reproducible from the shared inputs to better than that. (The reference's
other documented differences, its logistic-blended loss on u and v separately and its prior
on absolute rather than joint angles, were checked in scratch scripts and move the floor by
less than 0.5 mm on the mean: 22.4-22.7 mm, shiraz 0907 37-40 mm.) The median reprojection
residual (px, detections of likelihood > 0.5) of each solution is printed beside the
reference's own.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, median_px, shared_trials  # noqa: E402
from fte_settings import variants  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import load_trial  # noqa: E402
from wildmotion.estimation.fte import FteOptions, FteResult, fit_fte  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.io.skeleton import load_skeleton  # noqa: E402
from wildmotion.model.skeleton import Skeleton  # noqa: E402
from wildmotion.model.trial import Trial  # noqa: E402
from wildmotion.skeleton.kinematics import coordinates_from_euler_angles  # noqa: E402

#: The solves compared, in table order (see the module docstring).
SOLVES = ("shipped", "shipped, from ref", "ref settings, from ref")


def median_residual(trial: Trial, positions: np.ndarray) -> float:
    """Median reprojection residual (px) of marker positions, detections of likelihood > 0.5."""
    residual = np.moveaxis(trial.rig.project(positions), 0, 1) - trial.keypoints.to_numpy()
    return median_px(residual, trial.likelihood.to_numpy())


def solve(
    trial: Trial, skeleton: Skeleton, options: FteOptions, start: np.ndarray | None
) -> FteResult:
    """The FTE of a trial, from ``start`` (coordinates) or from the inverse kinematics."""
    params = skeleton.parameters(trial.subject)
    det, lik = trial.keypoints.to_numpy(), trial.likelihood.to_numpy()
    return fit_fte(skeleton, params, trial.rig, det, lik, trial.fps, options, initial_q=start)


def main() -> None:
    parser = benchmark_parser(__doc__)
    args = parser.parse_args()
    console = Console(width=160)
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    preset = load_skeleton("cheetah")
    reference_variant = variants()["reference"]
    table = Table(title="FTE MPE vs the reference (mm); median residual px in brackets")
    table.add_column("trial")
    for name in SOLVES:
        table.add_column(name, justify="right")
    table.add_column("reference median px", justify="right")
    rows = []
    for entry in entries:
        folder = args.data / entry["dir"]
        kinetic = entry["dir"].startswith("kinetic")
        ref = np.load(folder / "reference" / "fte.npz")
        start = coordinates_from_euler_angles(preset, ref["q"], list(ref["q_names"]))
        ref_model = reference_variant.kinetic_model if kinetic else preset
        ref_options = reference_variant.kinetic if kinetic else reference_variant.acinoset
        ref_options = replace(ref_options, pose_prior_weight=0.0)
        setups = {
            "shipped": (preset, FteOptions(), None),
            "shipped, from ref": (preset, FteOptions(), start),
            "ref settings, from ref": (ref_model, ref_options, start),
        }
        trial = load_trial(folder, preset)
        cells, row = [], []
        for name, (model, options, q0) in setups.items():
            result = solve(trial, model, options, q0)
            error = mpe(result.positions, ref["positions"])
            cells.append(f"{error:.1f} ({median_residual(trial, result.positions):.2f})")
            row.append(error)
            console.print(f"{entry['dir']} {name}: MPE {error:.1f} mm")
        rows.append(row)
        table.add_row(entry["dir"], *cells, f"{median_residual(trial, ref['positions']):.2f}")
    errors = np.array(rows)
    table.add_section()
    table.add_row("mean", *(f"{v:.1f}" for v in errors.mean(axis=0)), "")
    table.add_row("max", *(f"{v:.1f}" for v in errors.max(axis=0)), "")
    table.add_row("trials > 30 mm", *(str(int(v)) for v in (errors > 30).sum(axis=0)), "")
    console.print(table)


if __name__ == "__main__":
    main()

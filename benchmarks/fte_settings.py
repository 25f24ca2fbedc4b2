"""How the kinematic FTE's agreement with the reference depends on its settings.

Usage::

    python benchmarks/fte_settings.py [--data DIR] [--variants shipped,sigma-2r,...]

Fits every shared trial with the FTE under several settings and prints, per setting, the MPE
against the reference FTE (``reference/fte.npz``) per trial, the mean and the largest MPE, how
many trials exceed 30 mm, and on how many trials the median reprojection residual (likelihood
> 0.5) exceeds the reference FTE's own median over the same detections (the foundation issue
asks for a mean MPE of at most 20 mm, at most 30 mm per trial, and no trial above the
reference's median). The settings:

- ``shipped``: the defaults, as ``wildmotion fit`` runs them.
- ``sigma-2r``: the reference's keypoint sigmas (2 R, the shipped model's sigmas / 0.65).
- ``wide-loss``: robust loss thresholds (3, 15, 30) sigma instead of (3, 10, 20).
- ``reference-kinetic``: on the kinetic trials only, the settings the reference used for that
  dataset alone: sigma 7 px for every keypoint, the far cameras (3 and 4) weighted 0.6, and
  tight yaw / roll limits (neck +-0.05 rad, trunk roll +-0.05, spine +-0.1, tail yaw +-0.1).
  Its ``psi_neck`` constant over time has no counterpart here. The AcinoSet trials keep the
  defaults.
- ``reference``: each dataset with the reference's own settings (``sigma-2r`` on AcinoSet,
  ``reference-kinetic`` on the kinetic trials).

Each variant is a set of options a user can give (``FteOptions``, a model file); none is a
default, since a default must hold for any trial and these are per-dataset choices.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import tomllib  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from importlib import resources  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _common import benchmark_parser, median_residuals, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import fit, load_trial  # noqa: E402
from wildmotion.estimation.fte import FteOptions  # noqa: E402
from wildmotion.evaluation import mpe  # noqa: E402
from wildmotion.io.skeleton import load_skeleton, skeleton_from_dict  # noqa: E402
from wildmotion.model.skeleton import Skeleton  # noqa: E402

#: Joint limits (rad) the reference imposed on the kinetic dataset only, by joint and axis.
KINETIC_LIMITS = {
    ("base", "x"): 0.05,
    ("neck", "z"): 0.05,
    ("neck", "x"): 0.05,
    ("spine", "z"): 0.1,
    ("spine", "x"): 0.1,
    ("tail_base", "z"): 0.1,
}


#: The settings compared, in table order (see the module docstring).
VARIANTS = ("shipped", "sigma-2r", "wide-loss", "reference-kinetic", "reference")


@dataclass(frozen=True)
class Variant:
    """FTE options and model of one setting, for AcinoSet and kinetic trials."""

    acinoset: FteOptions
    kinetic: FteOptions
    kinetic_model: Skeleton | None = None


def kinetic_limits_model() -> Skeleton:
    """The cheetah preset with the reference's kinetic-dataset yaw / roll limits."""
    text = (resources.files("wildmotion.presets") / "cheetah.toml").read_text()
    data = tomllib.loads(text)
    for link in data["links"]:
        joint = link["joint"]
        for k, axis in enumerate(joint["axes"]):
            bound = KINETIC_LIMITS.get((joint["name"], axis))
            if bound is not None:
                joint["limits"][k] = [-bound, bound]
    return skeleton_from_dict(data, "cheetah preset with the reference's kinetic limits")


def variants(cameras_far: tuple[str, ...] = ("cam3", "cam4")) -> dict[str, Variant]:
    """The settings compared (see the module docstring)."""
    default = FteOptions()
    sigma_2r = FteOptions(sigma_scale=1 / 0.65)
    wide = FteOptions(loss_thresholds=(3.0, 15.0, 30.0))
    kinetic = FteOptions(sigma_px=7.0, camera_weights={name: 0.6 for name in cameras_far})
    kinetic_model = kinetic_limits_model()
    return {
        "shipped": Variant(default, default),
        "sigma-2r": Variant(sigma_2r, sigma_2r),
        "wide-loss": Variant(wide, wide),
        "reference-kinetic": Variant(default, kinetic, kinetic_model),
        "reference": Variant(sigma_2r, kinetic, kinetic_model),
    }


def fit_one(folder: Path, skeleton: Skeleton, options: FteOptions) -> tuple[float, float, float]:
    """MPE vs the reference (mm), our median residual and the reference's (px)."""
    trial = load_trial(folder, skeleton)
    ds = fit(trial, "fte", options=options)
    ref = np.load(folder / "reference" / "fte.npz")
    return (mpe(ds["position"].to_numpy(), ref["positions"]), *median_residuals(ds, ref))


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args()
    console = Console(width=160)
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    preset = load_skeleton("cheetah")
    known = variants()
    chosen = {name: known[name] for name in args.variants.split(",")}
    results: dict[str, dict[str, tuple[float, float, float]]] = {name: {} for name in chosen}
    for entry in entries:
        folder = args.data / entry["dir"]
        kinetic = entry["dir"].startswith("kinetic")
        done: dict[tuple[int, str], tuple[float, float, float]] = {}
        for name, variant in chosen.items():
            options = variant.kinetic if kinetic else variant.acinoset
            model = variant.kinetic_model if kinetic and variant.kinetic_model else preset
            key = (id(model), repr(options))  # a setting equal to one already fitted
            if key not in done:
                done[key] = fit_one(folder, model, options)
            results[name][entry["dir"]] = row = done[key]
            console.print(
                f"{name} {entry['dir']}: MPE {row[0]:.1f} mm, median {row[1]:.2f} px "
                f"(reference {row[2]:.2f})"
            )
    table = Table(title="FTE MPE vs the reference (mm) per setting; median px ours / ref")
    table.add_column("trial")
    for name in chosen:
        table.add_column(name, justify="right")
    for entry in entries:
        cells = [
            f"{r[0]:.1f} ({r[1]:.2f}/{r[2]:.2f})"
            for r in (results[name][entry["dir"]] for name in chosen)
        ]
        table.add_row(entry["dir"], *cells)
    table.add_section()
    summary = {"mean MPE": [], "max MPE": [], "trials > 30 mm": [], "median > ref": []}
    for name in chosen:
        rows = np.array(list(results[name].values()))
        summary["mean MPE"].append(f"{rows[:, 0].mean():.1f}")
        summary["max MPE"].append(f"{rows[:, 0].max():.1f}")
        summary["trials > 30 mm"].append(str(int((rows[:, 0] > 30).sum())))
        summary["median > ref"].append(str(int((rows[:, 1] > rows[:, 2]).sum())))
    for label, cells in summary.items():
        table.add_row(label, *cells)
    console.print(table)


if __name__ == "__main__":
    main()

"""K-FTE torque and GRF errors against several synthetic truths, and what the GRF prior costs.

Usage::

    python benchmarks/synthetic_kinetics.py [--truths arabia:0,arabia:1,shiraz:0,jules:0]
        [--methods sinusoidal,freeform,learned,...] [--learned-weight W]

Each truth is the kinetic demo's gallop (:func:`wildmotion.synthetic.kinetics.
make_kinetic_synthetic_trial`, 1 kHz simulation, 4 cameras at 200 fps) of one subject's model
and seed; ``wildmotion demo`` shows arabia:0. Each is fitted three ways:

- ``sinusoidal``: the shipped sinusoidal K-FTE, peaks from the reference's speed regressions;
- ``sinusoidal, true peaks``: the same, with each foot's peak set to the truth's own peak
  vertical force (``KfteOptions.peak_grf_bw``): what the method gives when the regression is
  right about the peaks, so that what is left is the shape of its half-sine and Fx spline;
- ``freeform``: no GRF profile;
- ``learned``: ``kfte-learned`` with the package's prior (learned from the shared cheetah
  force plates, none of which these truths come from);
- ``learned-held-out``: ``kfte-learned`` with a prior learned
  (:func:`~wildmotion.estimation.learned_prior.learn_grf_prior`) from the true GRF of the
  *other* truths, as force plates: the method where the prior comes from the animals it is
  used on, as for a lab with its own plates (the shared plates' test, learned on two kinetic
  trials and tested on the third, for these truths).

Errors as the demo prints them (:func:`wildmotion.synthetic.demo.kinetic_errors`): vertical
GRF RMSE in % of the true peak, joint torque RMSE in % of each group's true peak, MPE in mm.
"floor" counts the stance frames whose vertical GRF the band's floor set (fore feet, hind
feet). About 2 minutes per truth on the 2-core VM.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import xarray as xr
from rich.console import Console
from rich.table import Table

from wildmotion.api import fit, load_trial
from wildmotion.estimation.kfte import KfteOptions
from wildmotion.estimation.learned_prior import StanceSample, learn_grf_prior, plate_stance_samples
from wildmotion.io.grf_prior import write_grf_prior
from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.skeleton import Skeleton
from wildmotion.synthetic.demo import kinetic_errors
from wildmotion.synthetic.folder import write_kinetic_synthetic_trial
from wildmotion.synthetic.kinetics import KineticSyntheticTrial, make_kinetic_synthetic_trial


def _floor_counts(estimate: xr.Dataset, fore: list[str]) -> str:
    """Stance frames on the sinusoidal band's floor, fore feet / hind feet."""
    counts = estimate.attrs.get("grf_prior_bound_frames")
    if not counts:
        return ""
    totals = [0, 0, 0, 0]  # fore floor, fore stance, hind floor, hind stance
    for foot, c in counts.items():
        k = 0 if foot in fore else 2
        totals[k] += c["floor"]
        totals[k + 1] += c["stance"]
    return f"{totals[0]}/{totals[1]}, {totals[2]}/{totals[3]}"


def _true_stances(
    truth: KineticSyntheticTrial, skeleton: Skeleton, source: str
) -> list[StanceSample]:
    """The complete stances of a truth's GRF, as if they were force plates."""
    return plate_stance_samples(truth.true_plates(), truth.body_weight_N, skeleton, source)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--truths", default="arabia:0,arabia:1,shiraz:0,jules:0", help="SUBJECT:SEED,..."
    )
    parser.add_argument("--methods", help="labels to run (default all), comma-separated")
    parser.add_argument(
        "--learned-weight",
        type=float,
        default=KfteOptions().grf_prior_weight,
        help="the learned prior's KfteOptions.grf_prior_weight (default the package's)",
    )
    args = parser.parse_args()
    console = Console(width=160)  # the table is wide; also when printed to a file
    skeleton = load_skeleton("cheetah")
    fore = [f.name for f in skeleton.feet if f.limb == "fore"]
    table = Table(title="K-FTE against synthetic truths (% of the true peaks; MPE in mm)")
    columns = ("truth", "method", "true peaks BW", "prior peaks BW", "GRF z %")
    columns += ("shoulder/hip %", "knee %", "ankle %", "MPE mm", "floor fore, hind")
    for column in columns:
        table.add_column(column, justify="right", no_wrap=True)
    truths = {}
    for item in args.truths.split(","):
        subject, seed = item.split(":")
        with console.status(f"simulating {subject} seed {seed}"):
            truths[item] = make_kinetic_synthetic_trial(seed=int(seed), subject=subject)
    stances = {item: _true_stances(truth, skeleton, item) for item, truth in truths.items()}
    for item, truth in truths.items():
        subject, seed = item.split(":")
        grf_bw = truth.grf_true[..., 2] / truth.body_weight_N
        true_peaks = {foot: float(grf_bw[:, j].max()) for j, foot in enumerate(truth.foot_names)}
        with tempfile.TemporaryDirectory() as tmp:
            folder = write_kinetic_synthetic_trial(truth, Path(tmp) / "trial")
            trial = load_trial(folder, skeleton)
            others = [s for other, samples in stances.items() if other != item for s in samples]
            held_out = Path(tmp) / "held_out_prior.nc"
            if len(truths) > 1:
                write_grf_prior(learn_grf_prior(others), held_out)
            runs = (
                ("sinusoidal", "kfte-sinusoidal", KfteOptions()),
                ("sinusoidal, true peaks", "kfte-sinusoidal", KfteOptions(peak_grf_bw=true_peaks)),
                ("freeform", "kfte-freeform", KfteOptions()),
                ("learned", "kfte-learned", KfteOptions(grf_prior_weight=args.learned_weight)),
                (
                    "learned-held-out",
                    "kfte-learned",
                    KfteOptions(grf_prior_file=str(held_out), grf_prior_weight=args.learned_weight),
                ),
            )
            wanted = args.methods.split(",") if args.methods else [r[0] for r in runs]
            if not held_out.exists():
                wanted = [w for w in wanted if w != "learned-held-out"]
            for label, method, options in (r for r in runs if r[0] in wanted):
                with console.status(f"{subject} seed {seed}: {label}"):
                    estimate = fit(trial, method, options)
                errors = kinetic_errors(estimate, truth)
                prior = ""
                if "grf_prior" in estimate:
                    peaks = estimate["grf_prior"].sel(space="z").max("frame").to_numpy()
                    prior = "/".join(f"{v:.2f}" for v in peaks / truth.body_weight_N)
                table.add_row(
                    f"{subject}:{seed}",
                    label,
                    "/".join(f"{true_peaks[f]:.2f}" for f in truth.foot_names),
                    prior,
                    f"{errors['grf_z_rmse_pct_peak']:.1f}",
                    f"{errors['torque_rmse_pct_shoulder_hip']:.1f}",
                    f"{errors['torque_rmse_pct_knee']:.1f}",
                    f"{errors['torque_rmse_pct_ankle']:.1f}",
                    f"{errors['mpe_mm']:.1f}",
                    _floor_counts(estimate, fore),
                )
        table.add_section()
    console.print(table)
    console.print(f"feet in the peak columns: {'/'.join(skeleton.foot_names)}")


if __name__ == "__main__":
    main()

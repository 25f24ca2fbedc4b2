"""Calibration of the estimates' standard deviations: synthetic truth and force plates.

Usage::

    python benchmarks/uncertainty_calibration.py [--seeds 10] [--quick] [--noise-px 3]
        [--no-plates] [--no-synthetic]

1. Synthetic truth: the kinetic demo's gallop (:func:`wildmotion.synthetic.kinetics.
   make_kinetic_synthetic_trial`, arabia, simulated once) seen by its 4 virtual cameras, with
   DeepLabCut-like detections drawn again for every seed (3 px noise, 5 % confident outliers,
   10 % missing: :func:`wildmotion.synthetic.gallop.dlc_like_detections`; ``--noise-px``
   sets the noise, e.g. 9 px, about the shared DeepLabCut detections' scatter), fitted by the FTE
   and both K-FTE methods. Per variable group (marker positions, joint angles, joint torques,
   GRF components in stance), the fraction of true values inside the estimate +-1 sd and
   +-2 sd (nominal 68 % and 95 %), pooled over the seeds.
2. The 3 shared kinetic trials: the fraction of stance frames whose measured vertical force
   lies within the K-FTE's +-2 sd, and the mean 2 sd over the plate's peak, per method; with
   the floor of the check: the median error over the peak, the frames whose error is within
   40 % of the peak (what a band of constant 2 sd = 40 % holds), what our bands hold when
   scaled to a mean 2 sd of 40 % (their shape, not their size), and the most frames any band
   of mean 2 sd = 40 % of the peak could contain, knowing the errors (:func:`best_coverage`), and
   for the sinusoidal method the stance frames whose measured force lies inside the prior's
   own band (``KfteOptions.sinusoidal_band`` around its profile): the method's GRF cannot leave
   that band (a constraint of its NLP), so its posterior gives the plates outside it no
   probability, and no interval honest to the method covers more than these frames plus the
   few just outside the band edge.

Every fit's uncertainty time over its fit time is printed too (the cost). ``--quick``: 3
seeds. Prints the load average with the timings (the machine is shared).
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import xarray as xr
from _common import DEFAULT_DATA, benchmark_parser, shared_trials
from rich.console import Console
from rich.table import Table

from wildmotion.api import fit, load_trial
from wildmotion.estimation.kfte import KfteOptions
from wildmotion.io.forceplates import load_force_plates
from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.trial import Trial
from wildmotion.synthetic.folder import write_kinetic_synthetic_trial
from wildmotion.synthetic.gallop import dlc_like_detections
from wildmotion.synthetic.kinetics import make_kinetic_synthetic_trial

METHODS = ("fte", "kfte-sinusoidal", "kfte-freeform")
GROUPS = ("positions", "joint angles", "torques", "GRF")


def _z_scores(estimate: xr.Dataset, truth, joint_idx: list[int]) -> dict[str, np.ndarray]:
    """(estimate - truth) / sd per variable group, where the sd is positive."""
    index = np.asarray(estimate["frame"].values) - truth.start_frame
    pairs = {
        "positions": (
            estimate["position"].transpose("frame", "keypoint", "space").to_numpy(),
            truth.positions_true[index],
            estimate["position_sd"].transpose("frame", "keypoint", "space").to_numpy(),
        ),
        "joint angles": (
            estimate["joint_angle"].transpose("frame", "joint").to_numpy(),
            truth.q_true[index][:, joint_idx],
            estimate["joint_angle_sd"].transpose("frame", "joint").to_numpy(),
        ),
    }
    if "torque" in estimate:
        pairs["torques"] = (
            estimate["torque"].transpose("frame", "joint").to_numpy(),
            truth.torque_true[index],
            estimate["torque_sd"].transpose("frame", "joint").to_numpy(),
        )
        contact = estimate["contact"].transpose("frame", "foot").to_numpy().astype(bool)
        grf = estimate["grf"].transpose("frame", "foot", "space").to_numpy()
        sd = estimate["grf_sd"].transpose("frame", "foot", "space").to_numpy()
        stance = np.repeat(contact[..., None], 3, axis=-1)
        pairs["GRF"] = (grf[stance], truth.grf_true[index][stance], sd[stance])
    out = {}
    for group, (est, true, sd) in pairs.items():
        ok = np.isfinite(est) & np.isfinite(true) & np.isfinite(sd) & (sd > 0)
        out[group] = ((est - true)[ok] / sd[ok]).ravel()
    return out


def in_prior_band(force: np.ndarray, profile: np.ndarray) -> np.ndarray:
    """Where ``force`` lies inside the sinusoidal prior's own band around its ``profile``."""
    band = KfteOptions().sinusoidal_band
    return (force >= (1 - band) * profile) & (force <= (1 + band) * profile)


def _true_fz_in_band(estimate: xr.Dataset, truth) -> np.ndarray:
    """Stance frames whose true vertical GRF lies inside the sinusoidal prior's own band."""
    index = np.asarray(estimate["frame"].values) - truth.start_frame
    contact = estimate["contact"].transpose("frame", "foot").to_numpy().astype(bool)
    prior = estimate["grf_prior"].sel(space="z").transpose("frame", "foot").to_numpy()
    true = truth.grf_true[index][..., 2]
    ok = contact & np.isfinite(prior)
    return in_prior_band(true[ok], prior[ok])


def _synthetic(seeds: int, noise_px: float, console: Console) -> tuple[Table, list[float]]:
    skeleton = load_skeleton("cheetah")
    joint_idx = [skeleton.dof_names.index(n) for n in skeleton.joint_angle_names]
    t0 = time.perf_counter()
    with console.status("simulating the true gallop (minutes)"):
        truth = make_kinetic_synthetic_trial(seed=0)
    console.print(
        f"truth simulated in {time.perf_counter() - t0:.0f} s, load {os.getloadavg()[0]:.1f}"
    )
    z: dict[str, dict[str, list[np.ndarray]]] = {m: {g: [] for g in GROUPS} for m in METHODS}
    costs: list[float] = []
    in_band: list[np.ndarray] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(seeds):
            det, lik = dlc_like_detections(
                truth.rig, truth.positions_true, noise_px=noise_px, seed=1000 + seed
            )
            trial_truth = replace(truth, detections=det, likelihood=lik)
            folder = write_kinetic_synthetic_trial(trial_truth, Path(tmp) / f"seed{seed}")
            trial = load_trial(folder, skeleton)
            for method in METHODS:
                estimate, cost = _timed_fit(trial, method, f"seed {seed} {method}", console)
                costs.append(cost)
                for group, values in _z_scores(estimate, truth, joint_idx).items():
                    z[method][group].append(values)
                if method == "kfte-sinusoidal":
                    in_band.append(_true_fz_in_band(estimate, truth))
    title = f"Synthetic truth, {seeds} seeds of {noise_px:g} px noise: % inside +-1 sd / +-2 sd"
    caption = None
    if in_band:
        share = 100 * np.mean(np.concatenate(in_band))
        caption = (
            f"kfte-sinusoidal: the true Fz lies inside the prior's own band on {share:.0f} % of "
            "stance frames (its GRF cannot leave the band: the floor of its GRF column)"
        )
    table = Table(title=title, caption=caption)
    table.add_column("method")
    for group in GROUPS:
        table.add_column(f"{group} (68 / 95)", justify="right")
    for method in METHODS:
        cells = []
        for group in GROUPS:
            if not z[method][group]:
                cells.append("-")
                continue
            values = np.abs(np.concatenate(z[method][group]))
            one, two = 100 * np.mean(values <= 1), 100 * np.mean(values <= 2)
            rms = float(np.sqrt(np.mean(values**2)))
            cells.append(f"{one:.0f} / {two:.0f} (rms z {rms:.2f})")
        table.add_row(method, *cells)
    return table, costs


def _timed_fit(trial: Trial, method: str, label: str, console: Console) -> tuple[xr.Dataset, float]:
    """The estimate of ``method`` and its uncertainty's time over the fit's, with a line."""
    with console.status(label):
        t1 = time.perf_counter()
        estimate = fit(trial, method)
        wall = time.perf_counter() - t1
    report = estimate.attrs["uncertainty"]
    u_time = report["time_s"]
    console.print(
        f"{label}: fit {wall - u_time:.1f} s, uncertainty {u_time:.2f} s, noise scale "
        f"{report['detection_noise_scale_median']:.2f}, prior scales {report['prior_scale']}, "
        f"load {os.getloadavg()[0]:.1f}"
    )
    return estimate, u_time / (wall - u_time)


def best_coverage(error: np.ndarray, budget: float) -> float:
    """The largest fraction of frames any band of mean width ``budget`` can contain.

    ``error`` the estimate's errors over the plate peak per frame; a band of half-width
    ``2 sd_k >= error_k`` contains frame ``k``, so the best use of a mean ``2 sd`` of
    ``budget`` covers the frames of smallest error until their errors sum to
    ``budget * n``: an upper bound of the coverage whatever the sd (the floor of the check).
    """
    total = np.cumsum(np.sort(error))
    return float(np.searchsorted(total, budget * error.size, side="right") / error.size)


def _plates(data: Path, console: Console) -> tuple[Table | None, list[float]]:
    trials = shared_trials(data, console)
    if trials is None:
        return None, []
    kinetic = [t for t in trials if t.get("has_force_plates")]
    table = Table(title="Shared kinetic trials: measured Fz inside the K-FTE's +-2 sd")
    columns = ("trial", "method", "stance frames", "inside %", "mean 2 sd / peak %")
    columns += ("median error / peak %", "error <= 40 % peak, %", "ours at 40 %: inside %")
    columns += ("best inside % at 40 %", "inside the prior's band %")
    for column in columns:
        table.add_column(column, justify="right")
    costs: list[float] = []
    skeleton = load_skeleton("cheetah")
    for entry in kinetic:
        trial = load_trial(data / entry["dir"], skeleton)
        plates = load_force_plates(trial.force_plate_file)
        for method in METHODS[1:]:
            estimate, cost = _timed_fit(trial, method, f"{trial.name} {method}", console)
            costs.append(cost)
            frames = estimate["frame"].to_numpy()
            measured = plates.sel(space="z").reindex(frame=frames).transpose("frame", "foot")
            fz = estimate["grf"].sel(space="z").transpose("frame", "foot")
            sd = estimate["grf_sd"].sel(space="z").transpose("frame", "foot")
            inside, widths, errors, in_band, n = [], [], [], [], 0
            prior = None
            if method == "kfte-sinusoidal":
                prior = estimate["grf_prior"].sel(space="z").transpose("frame", "foot")
            for foot in plates["foot"].values:
                m = measured.sel(foot=foot).to_numpy()
                e, s = fz.sel(foot=foot).to_numpy(), sd.sel(foot=foot).to_numpy()
                contact = estimate["contact"].sel(foot=foot).to_numpy().astype(bool)
                ok = contact & np.isfinite(m) & np.isfinite(e) & np.isfinite(s) & (m > 0)
                if not ok.any():
                    continue
                peak = float(np.nanmax(m))
                inside.append(np.abs(e[ok] - m[ok]) <= 2 * s[ok])
                widths.append(2 * s[ok] / peak)
                errors.append(np.abs(e[ok] - m[ok]) / peak)
                if prior is not None:
                    p = prior.sel(foot=foot).to_numpy()[ok]
                    in_band.append(in_prior_band(m[ok], p))
                n += int(ok.sum())
            if not inside:
                continue
            error, width = np.concatenate(errors), np.concatenate(widths)
            rescaled = width * 0.4 / np.mean(width)  # our sd's shape, mean 2 sd = 40 % of peak
            table.add_row(
                trial.name,
                method,
                str(n),
                f"{100 * np.mean(np.concatenate(inside)):.0f}",
                f"{100 * np.mean(width):.0f}",
                f"{100 * np.median(error):.0f}",
                f"{100 * np.mean(error <= 0.4):.0f}",
                f"{100 * np.mean(error <= rescaled):.0f}",
                f"{100 * best_coverage(error, 0.4):.0f}",
                f"{100 * np.mean(np.concatenate(in_band)):.0f}" if in_band else "",
            )
    return table, costs


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--seeds", type=int, default=10, help="detection-noise seeds")
    parser.add_argument("--quick", action="store_true", help="3 seeds")
    parser.add_argument("--noise-px", type=float, default=3.0, help="synthetic detection noise")
    parser.add_argument("--no-synthetic", action="store_true", help="only the force plates")
    parser.add_argument("--no-plates", action="store_true", help="only the synthetic truth")
    args = parser.parse_args()
    console = Console(width=160)
    seeds = 3 if args.quick else args.seeds
    t0 = time.perf_counter()
    tables, costs = [], []
    if not args.no_synthetic:
        table, c = _synthetic(seeds, args.noise_px, console)
        tables.append(table)
        costs += c
    if not args.no_plates:
        table, c = _plates(args.data or DEFAULT_DATA, console)
        if table is not None:
            tables.append(table)
        costs += c
    for table in tables:
        console.print(table)
    if costs:
        console.print(
            f"uncertainty time / fit time over {len(costs)} fits: median "
            f"{100 * np.median(costs):.0f} %, max {100 * np.max(costs):.0f} %"
        )
    console.print(
        f"total {time.perf_counter() - t0:.0f} s, load average "
        + ", ".join(f"{v:.1f}" for v in os.getloadavg())
    )


if __name__ == "__main__":
    main()

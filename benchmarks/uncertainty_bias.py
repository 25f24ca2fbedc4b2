"""Why the FTE's intervals are too narrow on synthetic truth: the priors' bias, unseen by the data.

Usage::

    python benchmarks/uncertainty_bias.py [--seeds 5]

The FTE's joint angles on the kinetic demo's synthetic gallop lie inside +-1 / +-2 sd on 47 /
74 % of frames (``benchmarks/uncertainty_calibration.py``; nominal 68 / 95). This script shows
where the rest of the error comes from. For each detection-noise seed it fits the FTE and
takes the precision ``H`` of its uncertainty (the final one, bounds' truncation included)
and the motion and pose priors ``P`` at the scales the uncertainty found. Then, per joint
angle and frame:

* ``oracle bias``: the bias the priors give a penalised estimate of the true motion ``q*``,
  linearised, ``b* = -H^-1 grad P(q*)``. Its rms over the sd, its correlation with the
  actual error, the rms z-score with ``sqrt(sd^2 + b*^2)`` in place of the sd, and the rms
  error left once ``b*`` is subtracted.
* ``plug-in bias``: the same with the estimate in place of the truth, ``b = -H^-1 grad
  P(q)``: all that any interval computed from the fit alone could know of it. Its size
  over the oracle's.

If the oracle bias explains the error and the plug-in sees a small part of it, the
narrowness is the prior's bias on a motion rougher than the prior, which the detections do
not reveal (the estimate is the smoothed motion): a floor of the method's intervals, lifted
only by knowing how rough the real motion is (a prior learned from motion capture of the
species) rather than by a different variance.

The script reaches into :mod:`wildmotion.estimation.uncertainty` (it wraps the covariance
and the priors' construction to keep them); it changes no result.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from _common import benchmark_parser
from rich.console import Console
from rich.table import Table
from scipy.sparse.linalg import spsolve

import wildmotion.estimation.uncertainty as uncertainty
from wildmotion.api import fit, load_trial
from wildmotion.io.skeleton import load_skeleton
from wildmotion.synthetic.folder import write_kinetic_synthetic_trial
from wildmotion.synthetic.gallop import dlc_like_detections
from wildmotion.synthetic.kinetics import make_kinetic_synthetic_trial


class _Kept:
    """The last precision (with its free variables) and priors the uncertainty built."""

    def __init__(self) -> None:
        self.precision: sp.spmatrix | None = None
        self.free: np.ndarray | None = None
        self.priors: list = []


def _keep_internals(kept: _Kept) -> None:
    covariance, priors = uncertainty.BandedCovariance, uncertainty._priors

    class Keeping(covariance):
        def __init__(self, precision, group, free) -> None:
            kept.precision, kept.free = precision, np.asarray(free, dtype=bool)
            super().__init__(precision, group, free)

    def keeping_priors(*args, **kwargs):
        kept.priors = priors(*args, **kwargs)
        return kept.priors

    uncertainty.BandedCovariance = Keeping
    uncertainty._priors = keeping_priors


def _bias(kept: _Kept, scales: dict[str, float], q: np.ndarray) -> np.ndarray:
    """``-H^-1 grad P(q)`` ``(N, n_dof)`` for the kept precision and priors."""
    x = q.ravel()
    grad = sum(p.hessian @ x / scales.get(p.name, 1.0) for p in kept.priors)
    free = kept.free
    out = np.zeros_like(x)
    out[free] = -spsolve(sp.csc_matrix(kept.precision)[free][:, free], grad[free])
    return out.reshape(q.shape)


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    console = Console()
    skeleton = load_skeleton("cheetah")
    joints = [skeleton.dof_names.index(n) for n in skeleton.joint_angle_names]
    t0 = time.perf_counter()
    with console.status("simulating the true gallop (minutes)"):
        truth = make_kinetic_synthetic_trial(seed=0)
    kept = _Kept()
    _keep_internals(kept)
    table = Table(title="FTE joint angles on synthetic truth: the priors' bias")
    columns = ("seed", "inside +-1 / +-2 sd %", "rms z", "oracle bias rms / sd")
    columns += ("corr(error, oracle bias)", "rms z with it", "rms error, without it (deg)")
    columns += ("plug-in / oracle rms",)
    for column in columns:
        table.add_column(column, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            det, lik = dlc_like_detections(truth.rig, truth.positions_true, seed=1000 + seed)
            folder = write_kinetic_synthetic_trial(
                replace(truth, detections=det, likelihood=lik), Path(tmp) / f"seed{seed}"
            )
            estimate = fit(load_trial(folder, skeleton), "fte")
            scales = estimate.attrs["uncertainty"]["prior_scale"]
            q = estimate["q"].transpose("frame", "dof").to_numpy()
            q_true = truth.q_true[estimate["frame"].to_numpy() - truth.start_frame]
            sd = estimate["joint_angle_sd"].transpose("frame", "joint").to_numpy()
            error = (q - q_true)[:, joints]
            oracle = _bias(kept, scales, q_true)[:, joints]
            plug_in = _bias(kept, scales, q)[:, joints]
            z = np.abs(error) / sd
            table.add_row(
                str(seed),
                f"{100 * np.mean(z <= 1):.0f} / {100 * np.mean(z <= 2):.0f}",
                f"{np.sqrt(np.mean(z**2)):.2f}",
                f"{np.sqrt(np.mean((oracle / sd) ** 2)):.2f}",
                f"{np.corrcoef(error.ravel(), oracle.ravel())[0, 1]:.2f}",
                f"{np.sqrt(np.mean(error**2 / (sd**2 + oracle**2))):.2f}",
                f"{np.degrees(np.sqrt(np.mean(error**2))):.2f}, "
                f"{np.degrees(np.sqrt(np.mean((error - oracle) ** 2))):.2f}",
                f"{np.sqrt(np.mean(plug_in**2) / np.mean(oracle**2)):.2f}",
            )
    console.print(table)
    console.print(
        f"total {time.perf_counter() - t0:.0f} s, load average "
        + ", ".join(f"{v:.1f}" for v in os.getloadavg())
    )


if __name__ == "__main__":
    main()

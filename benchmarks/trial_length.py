"""How fit time and memory grow with the length of a trial, on synthetic gallops.

Usage::

    python benchmarks/trial_length.py [--frames 50,100,200] [--methods fte,kfte-freeform]

Each length is a synthetic gallop of the cheetah model (12 m/s, 200 fps) seen by 6 virtual
cameras 16 m from the middle of the path, so that every camera sees the animal in every frame,
with DeepLabCut-like noise and outliers. The contact windows are the truth's. K-FTE times
exclude the FTE that initialises them. Memory is the process's peak resident size after each
fit (so it only grows down the table).
"""

from __future__ import annotations

import argparse
import resource
import time

from rich.console import Console
from rich.table import Table

from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.evaluation import mpe
from wildmotion.io.skeleton import load_skeleton
from wildmotion.skeleton.kinematics import foot_positions, marker_positions
from wildmotion.synthetic.gallop import (
    contact_windows,
    dlc_like_detections,
    gallop_trajectory,
    virtual_rig,
)

FPS, SPEED, CAMERAS, DISTANCE = 200.0, 12.0, 6, 16.0


def _peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="50,100,200", help="comma-separated trial lengths")
    parser.add_argument("--methods", default="fte,kfte-freeform,kfte-sinusoidal")
    args = parser.parse_args()
    methods = args.methods.split(",")
    skeleton = load_skeleton("cheetah")
    params = skeleton.parameters("arabia")
    table = Table(title=f"fit time against trial length ({FPS:g} fps, {CAMERAS} cameras)")
    for column in ("frames", "method", "build s", "solve s", "iterations", "MPE mm", "peak MB"):
        table.add_column(column, justify="right")
    for n_frames in (int(v) for v in args.frames.split(",")):
        q = gallop_trajectory(skeleton, params, n_frames, FPS, SPEED, 0.0, seed=2)
        truth = marker_positions(skeleton, q, params)
        centre = truth.reshape(-1, 3).mean(axis=0)
        rig = virtual_rig(centre, n_cameras=CAMERAS, distance=DISTANCE, seed=2)
        detections, likelihood = dlc_like_detections(rig, truth, seed=3)
        fte = fit_fte(skeleton, params, rig, detections, likelihood, FPS)
        rows = {"fte": (fte.timings, fte.stats.iterations, fte.positions, _peak_memory_mb())}
        windows = contact_windows(foot_positions(skeleton, q, params)[..., 2], skeleton.foot_names)
        stances = [Stance(w.foot, w.start, w.end) for ws in windows.values() for w in ws]
        for method in (m for m in methods if m.startswith("kfte-")):
            prior = method.removeprefix("kfte-")
            t0 = time.perf_counter()
            kin = fit_kfte(
                skeleton, params, rig, detections, likelihood, FPS, fte.q, stances, 0.0,
                KfteOptions(), prior=prior,
            )
            wall = time.perf_counter() - t0
            timings = {"build_s": kin.stats.build_time_s, "solve_s": wall - kin.stats.build_time_s}
            rows[method] = (timings, kin.stats.iterations, kin.positions, _peak_memory_mb())
        for method in methods:
            timings, iterations, positions, memory = rows[method]
            table.add_row(
                str(n_frames),
                method,
                f"{timings['build_s']:.1f}",
                f"{timings['solve_s']:.1f}",
                str(iterations),
                f"{mpe(positions, truth):.1f}",
                f"{memory:.0f}",
            )
    Console().print(table)
    print("MPE against the synthetic truth; the kinematic gallop is not dynamically consistent,")
    print("so K-FTE positions are expected to move away from it, most under the sinusoidal prior.")


if __name__ == "__main__":
    main()

"""How fit time and memory grow with the length of a trial, on synthetic gallops.

Usage::

    python benchmarks/trial_length.py [--frames 100,200,500,1000] [--cameras 4]
        [--methods fte,kfte-freeform,kfte-sinusoidal] [--window 400 --overlap 50]
        [--one-problem] [--json out.json]

Each length is a synthetic gallop of the cheetah model (12 m/s, 200 fps, about 4 strides a
second) seen by ``--cameras`` virtual cameras with DeepLabCut-like noise and outliers. The
cameras stand ``16 m x max(1, frames / 200)`` from the middle of the path with their focal
length and image size scaled alike, so that at every length every camera sees the whole path
and the animal spans as many pixels as at 200 frames (16 m, 1280 x 720 px): every frame is as
hard to fit at every length. The contact windows are the truth's.

Every length runs in its own process, so each row's solver builds are cold and its peak memory
(the process's peak resident size) is its own. "FTE" rows include the triangulation and the
inverse kinematics; K-FTE rows exclude the FTE that initialises them. ``cpu s`` is the
process's CPU time (all threads) for the fit, ``wall s`` its elapsed time: on a machine shared
with other work the two differ, and the load average is printed with each row. The fits are
those of ``wildmotion fit``: in overlapping windows (:mod:`wildmotion.estimation.windows`;
``--window`` and ``--overlap`` default to ``FteOptions``'); ``--one-problem`` fits every
length as one NLP instead.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import FteOptions, fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.nlp import one_blas_thread
from wildmotion.estimation.windows import fit_fte_windowed, fit_kfte_windowed
from wildmotion.evaluation import mpe
from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.skeleton.kinematics import foot_positions, marker_positions
from wildmotion.synthetic.gallop import (
    contact_windows,
    dlc_like_detections,
    gallop_trajectory,
    virtual_rig,
)

FPS, SPEED, DISTANCE, REFERENCE_FRAMES = 200.0, 12.0, 16.0, 200


def scaled_rig(centre: np.ndarray, n_cameras: int, n_frames: int) -> CameraRig:
    """Cameras that see the whole path of ``n_frames`` frames as a 200-frame rig sees its own.

    :func:`~wildmotion.synthetic.gallop.virtual_rig` at ``16 m x max(1, n_frames / 200)``,
    its focal lengths, principal points and image sizes multiplied by the same factor.
    """
    scale = max(1.0, n_frames / REFERENCE_FRAMES)
    rig = virtual_rig(centre, n_cameras=n_cameras, distance=DISTANCE * scale, seed=2)
    cameras = []
    for cam in rig.cameras:
        matrix = cam.matrix.copy()
        matrix[:2] *= scale
        width, height = cam.image_size
        cameras.append(
            Camera(
                name=cam.name,
                model=cam.model,
                matrix=matrix,
                distortion=cam.distortion,
                rotation=cam.rotation,
                translation=cam.translation,
                image_size=(round(width * scale), round(height * scale)),
            )
        )
    return CameraRig(cameras)


def synthetic_trial(n_frames: int, n_cameras: int) -> dict[str, Any]:
    """The benchmark's trial of ``n_frames`` frames: model, truth, rig, detections, stances."""
    skeleton = load_skeleton("cheetah")
    params = skeleton.parameters("arabia")
    q = gallop_trajectory(skeleton, params, n_frames, FPS, SPEED, 0.0, seed=2)
    truth = marker_positions(skeleton, q, params)
    rig = scaled_rig(truth.reshape(-1, 3).mean(axis=0), n_cameras, n_frames)
    detections, likelihood = dlc_like_detections(rig, truth, seed=3)
    windows = contact_windows(foot_positions(skeleton, q, params)[..., 2], skeleton.foot_names)
    stances = [Stance(w.foot, w.start, w.end) for ws in windows.values() for w in ws]
    return {
        "skeleton": skeleton,
        "params": params,
        "truth": truth,
        "rig": rig,
        "detections": detections,
        "likelihood": likelihood,
        "stances": stances,
    }


def _peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _timed(fn: Any) -> tuple[Any, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def run_length(
    n_frames: int, n_cameras: int, methods: list[str], fte_options: FteOptions, windowed: bool
) -> list[dict[str, Any]]:
    """Fit one length with every method (in this process); one row per method.

    ``windowed``: in the windows of ``fte_options``; otherwise as one problem.
    """
    trial = synthetic_trial(n_frames, n_cameras)
    sk, params, rig = trial["skeleton"], trial["params"], trial["rig"]
    det, lik = trial["detections"], trial["likelihood"]
    fte_fit, kfte_fit = (fit_fte_windowed, fit_kfte_windowed) if windowed else (fit_fte, fit_kfte)
    fte, wall, cpu = _timed(lambda: fte_fit(sk, params, rig, det, lik, FPS, fte_options))
    iterations = fte.stats.iterations + fte.ik_stats.iterations
    rows = [
        {
            "method": "fte",
            "build_s": fte.timings["build_s"],
            "solve_s": fte.timings["solve_s"],
            "wall_s": wall,
            "cpu_s": cpu,
            "iterations": iterations,
            "mpe_mm": mpe(fte.positions, trial["truth"]),
            "peak_mb": _peak_memory_mb(),
        }
    ]
    for method in (m for m in methods if m.startswith("kfte-")):
        kin, wall, cpu = _timed(
            lambda m=method: kfte_fit(
                sk,
                params,
                rig,
                det,
                lik,
                FPS,
                fte.q,
                trial["stances"],
                0.0,
                KfteOptions(fte=fte_options),
                prior=m.removeprefix("kfte-"),
            )
        )
        rows.append(
            {
                "method": method,
                "build_s": kin.stats.build_time_s,
                "solve_s": kin.stats.solve_time_s,
                "wall_s": wall,
                "cpu_s": cpu,
                "iterations": kin.stats.iterations,
                "mpe_mm": mpe(kin.positions, trial["truth"]),
                "peak_mb": _peak_memory_mb(),
            }
        )
    load = os.getloadavg()[0]
    for row in rows:
        row.update(frames=n_frames, cameras=n_cameras, load=load)
    return [r for r in rows if r["method"] in methods]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", default="100,200,500,1000", help="comma-separated lengths")
    parser.add_argument("--cameras", type=int, default=4)
    parser.add_argument("--methods", default="fte,kfte-freeform,kfte-sinusoidal")
    defaults = FteOptions()
    parser.add_argument("--window", type=int, default=defaults.window_frames)
    parser.add_argument("--overlap", type=int, default=defaults.window_overlap)
    parser.add_argument("--one-problem", action="store_true", help="no windows")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # child process
    args = parser.parse_args()
    methods = args.methods.split(",")
    options = FteOptions(window_frames=args.window, window_overlap=args.overlap)
    if args.one:
        with one_blas_thread():  # as wildmotion.fit
            rows = run_length(
                int(args.frames), args.cameras, methods, options, not args.one_problem
            )
        print(json.dumps(rows))
        return
    rows = []
    for n_frames in (int(v) for v in args.frames.split(",")):
        command = [sys.executable, __file__, "--one", "--frames", str(n_frames)]
        command += ["--cameras", str(args.cameras), "--methods", args.methods]
        command += ["--window", str(args.window), "--overlap", str(args.overlap)]
        command += ["--one-problem"] if args.one_problem else []
        out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        rows += json.loads(out.strip().splitlines()[-1])
        print(f"{n_frames} frames done (load {os.getloadavg()[0]:.1f})", file=sys.stderr)
    title = f"fit time against trial length ({FPS:g} fps, {args.cameras} cameras"
    title += ", one problem)" if args.one_problem else f", windows {args.window}/{args.overlap})"
    table = Table(title=title)
    columns = ("frames", "method", "build s", "solve s", "wall s", "cpu s", "iterations")
    for column in (*columns, "cpu s / iter", "MPE mm", "peak MB", "load"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(
            str(r["frames"]),
            r["method"],
            f"{r['build_s']:.1f}",
            f"{r['solve_s']:.1f}",
            f"{r['wall_s']:.1f}",
            f"{r['cpu_s']:.1f}",
            str(r["iterations"]),
            f"{r['cpu_s'] / max(r['iterations'], 1):.2f}",
            f"{r['mpe_mm']:.1f}",
            f"{r['peak_mb']:.0f}",
            f"{r['load']:.1f}",
        )
    Console(width=160).print(table)
    print("MPE against the synthetic truth; the kinematic gallop is not dynamically consistent,")
    print("so K-FTE positions are expected to move away from it, most under the sinusoidal prior.")
    print("FTE iterations count the inverse kinematics' too.")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()

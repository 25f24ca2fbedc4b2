"""Left-out-camera error of wildmotion's FTE and of Anipose on the shared trials.

Usage::

    python benchmarks/left_out_camera.py [--trials NAME,...] [--data DIR] [--model FILE]
        [--methods wildmotion,anipose] [--anipose-python PY] [--json out.json]

For every trial and camera, the camera is left out, the others are fitted, and the fitted 3D
keypoints are projected into the left-out camera (with wildmotion's projection, the same for
both methods) and compared with its detections of likelihood > 0.5: the median error in px.
For each trial the table gives the median over its cameras, and lists the cameras where a
method fails (median above ``--fail-px``, 50 px).

wildmotion: ``wildmotion.left_out_camera`` (the FTE with its defaults, or ``--model``;
``--length-scale LINK=FACTOR`` multiplies a link's length in every subject of the model;
``--measure-lengths`` fits each trial with lengths measured on its own detections, all cameras
included: an oracle floor; ``--fit-lengths`` measures them for each fit on the cameras it is
given, the left-out one not seen: ``wildmotion check-cameras --measure-lengths``, what a
per-trial length fit in the estimator would give).
Anipose: aniposelib 0.8 ``CameraGroup.triangulate_optim`` (soft_l1 loss at 15 px, smoothing 4,
length constraints 2 on the model's stick-figure segments, first-derivative smoothing, plain
triangulation to start) on the same detections, those at or below the threshold set to NaN;
the cameras are the trial's (AcinoSet fisheye cameras as aniposelib ``FisheyeCamera``). It runs
in an environment of its own, not a dependency of wildmotion (``--anipose-python``, default
``.anipose-env/bin/python`` of the repository, or ``WILDMOTION_ANIPOSE_PYTHON``)::

    python3.11 -m venv .anipose-env && .anipose-env/bin/pip install aniposelib==0.8.0

Without it the Anipose columns are left out, with a message.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import dataclasses  # noqa: E402
import fnmatch  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from _common import benchmark_parser, shared_trials  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.api import init_model, load_model, load_trial  # noqa: E402
from wildmotion.estimation.fte import FteOptions  # noqa: E402
from wildmotion.left_out import (  # noqa: E402
    keypoint_medians,
    left_out_camera,
    left_out_keypoint_errors,
    left_out_table,
)
from wildmotion.model.detections import used_detections  # noqa: E402
from wildmotion.model.skeleton import Skeleton  # noqa: E402
from wildmotion.model.trial import Trial  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).resolve().parent / "_anipose_worker.py"
DEFAULT_ANIPOSE_PYTHON = ROOT / ".anipose-env" / "bin" / "python"

#: Anipose's settings (keyword arguments of ``triangulate_optim``), as the issue measured them.
ANIPOSE_SETTINGS = {
    "init_ransac": False,
    "scale_smooth": 4.0,
    "scale_length": 2.0,
    "reproj_error_threshold": 15.0,
    "reproj_loss": "soft_l1",
    "n_deriv_smooth": 1,
}


def anipose_cameras(trial: Trial) -> list[dict[str, Any]]:
    """The trial's cameras as aniposelib camera parameters (Rodrigues rotation vectors)."""
    out = []
    for cam in trial.rig.cameras:
        rvec = cv2.Rodrigues(cam.rotation)[0].ravel()
        out.append(
            {
                "name": cam.name,
                "fisheye": cam.model == "fisheye",
                "matrix": cam.matrix.tolist(),
                "dist": cam.distortion.tolist(),
                "rvec": rvec.tolist(),
                "tvec": cam.translation.tolist(),
                "size": list(cam.image_size),
            }
        )
    return out


def anipose_positions(
    trial: Trial, subsets: list[list[str]], python: Path, threshold: float
) -> np.ndarray:
    """Anipose's ``triangulate_optim`` of each camera subset: ``(subset, frame, keypoint, 3)`` m.

    One worker process for all subsets (numba compiles aniposelib's cost once).
    """
    names = trial.keypoint_names
    constraints = [[names.index(a), names.index(b)] for a, b in trial.model.segments]
    detections = trial.keypoints.to_numpy()  # (N, C, M, 2)
    used = used_detections(detections, trial.likelihood.to_numpy(), threshold)
    points = np.where(used[..., None], detections, np.nan).transpose(1, 0, 2, 3)
    indices = [[trial.camera_names.index(c) for c in subset] for subset in subsets]
    with tempfile.TemporaryDirectory() as tmp:
        source, target = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            source,
            points=points,
            cameras=json.dumps(anipose_cameras(trial)),
            constraints=np.array(constraints, dtype=int).reshape(-1, 2),
            settings=json.dumps(ANIPOSE_SETTINGS),
            subsets=json.dumps(indices),
        )
        done = subprocess.run(
            [str(python), str(WORKER), str(source), str(target)],
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            raise RuntimeError(f"Anipose worker failed:\n{done.stderr[-2000:]}")
        return np.load(target)["p3ds"]


def anipose_left_out(
    trial: Trial, python: Path, threshold: float, cache: Path | None = None
) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """Per camera, the errors of Anipose's triangulation of the others projected into it.

    Returns the 1-D errors by camera and the ``(frame, keypoint)`` errors of each camera.
    With ``cache``, the triangulations are kept in ``cache/<trial>.npz`` and read from there.
    """
    cams = trial.camera_names
    stored = cache / f"{trial.name}.npz" if cache is not None else None
    if stored is not None and stored.is_file():
        points = np.load(stored)["p3ds"]
    else:
        subsets = [[c for c in cams if c != left_out] for left_out in cams]
        points = anipose_positions(trial, subsets, python, threshold)
        if stored is not None:
            stored.parent.mkdir(parents=True, exist_ok=True)
            np.savez(stored, p3ds=points)
    per_keypoint = [
        left_out_keypoint_errors(
            trial.rig[camera],
            points[view],
            trial.keypoints.to_numpy()[:, view],
            trial.likelihood.to_numpy()[:, view],
            threshold,
        )
        for view, camera in enumerate(cams)
    ]
    errors = {c: e[~np.isnan(e)] for c, e in zip(cams, per_keypoint, strict=True)}
    return errors, per_keypoint


def scaled_model(skeleton: Skeleton, scales: dict[str, float]) -> Skeleton:
    """The model with every subject's link lengths (and radii) multiplied by ``scales``.

    ``scales`` maps link names or shell patterns (``"UF*"``) to factors; the first pattern
    that matches a link applies, other links keep their dimensions. Masses are kept.
    """
    factor = np.ones(len(skeleton.link_names))
    for i, link in enumerate(skeleton.link_names):
        factor[i] = next((v for k, v in scales.items() if fnmatch.fnmatchcase(link, k)), 1.0)
    unused = [k for k in scales if not any(fnmatch.fnmatchcase(n, k) for n in skeleton.link_names)]
    if unused:
        raise SystemExit(f"--length-scale: no link matches {unused}; links: {skeleton.link_names}")
    subjects = {}
    for subject in skeleton.subjects:
        p = skeleton.parameters(subject)
        subjects[subject] = {
            link: (float(p.length[i] * factor[i]), float(p.mass[i]), float(p.radius[i] * factor[i]))
            for i, link in enumerate(skeleton.link_names)
        }
    return dataclasses.replace(skeleton, subjects=subjects)


def keypoint_table(keypoint_rows: list[dict[str, Any]], methods: list[str]) -> Table:
    """Per keypoint and dataset, the mean over the trials of its left-out median (px)."""
    datasets = sorted({r["dataset"] for r in keypoint_rows})
    table = Table(title="per keypoint: mean over the trials of its left-out median (px)")
    table.add_column("keypoint")
    for dataset in datasets:
        for method in methods:
            table.add_column(f"{dataset} {method}", justify="right")
    keypoints = list(dict.fromkeys(r["keypoint"] for r in keypoint_rows))
    for keypoint in keypoints:
        cells = []
        for dataset in datasets:
            chosen = [
                r for r in keypoint_rows if r["dataset"] == dataset and r["keypoint"] == keypoint
            ]
            for method in methods:
                values = np.array([r[f"{method}_median_px"] for r in chosen], dtype=float)
                finite = values[np.isfinite(values)]
                cells.append(f"{finite.mean():.1f}" if finite.size else "-")
        table.add_row(keypoint, *cells)
    return table


def main() -> None:
    parser = benchmark_parser(__doc__)
    parser.add_argument("--trials", help="comma-separated trial names (default: all shared)")
    parser.add_argument("--methods", default="wildmotion,anipose")
    parser.add_argument("--model", default="cheetah", help="body model of wildmotion's fit")
    parser.add_argument("--anipose-python", type=Path, default=None)
    parser.add_argument("--fail-px", type=float, default=50.0)
    parser.add_argument(
        "--length-scale",
        action="append",
        default=[],
        metavar="LINK=FACTOR",
        help="multiply a link's length (and radius) in every subject (LINK may be a pattern, "
        "UF*); repeatable",
    )
    parser.add_argument(
        "--measure-lengths",
        action="store_true",
        help="fit each trial with its own lengths, measured on its detections (all cameras: "
        "wildmotion.init_model, as 'wildmotion model init'); an oracle floor",
    )
    parser.add_argument(
        "--fit-lengths",
        action="store_true",
        help="measure the lengths for each fit on the cameras it is given (the left-out one "
        "not seen: left_out_camera(measure_lengths=True))",
    )
    parser.add_argument(
        "--anipose-cache", type=Path, help="keep Anipose's triangulations here and reuse them"
    )
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    console = Console(width=140)
    entries = shared_trials(args.data, console)
    if entries is None:
        return
    if args.trials:
        wanted = set(args.trials.split(","))
        entries = [e for e in entries if Path(e["dir"]).name in wanted]
    methods = args.methods.split(",")
    python = args.anipose_python or Path(
        os.environ.get("WILDMOTION_ANIPOSE_PYTHON", DEFAULT_ANIPOSE_PYTHON)
    )
    if "anipose" in methods and not python.is_file():
        console.print(f"no Anipose environment at {python}: Anipose left out (see --help)")
        methods.remove("anipose")
    skeleton = load_model(args.model)
    if args.length_scale:
        pairs = [item.partition("=") for item in args.length_scale]
        skeleton = scaled_model(skeleton, {k: float(v) for k, _, v in pairs})
    threshold = FteOptions().likelihood_threshold
    rows, trial_rows, keypoint_rows = [], [], []
    detail = Table(title="left-out camera: median error (px) of the others' fit projected into it")
    for column in ("trial", "camera", "n", *methods):
        detail.add_column(column, justify="left" if column in ("trial", "camera") else "right")
    t_start = time.perf_counter()
    for entry in entries:
        name = Path(entry["dir"]).name
        trial = load_trial(args.data / entry["dir"], skeleton)
        measured = None
        if args.measure_lengths:
            with console.status(f"{name}: measuring the lengths"):
                made = init_model(args.model, [args.data / entry["dir"]], subject=trial.subject)
            trial = load_trial(args.data / entry["dir"], made.skeleton)
            base = skeleton.parameters(trial.subject).length
            own = made.skeleton.parameters(trial.subject).length
            measured = dict(zip(skeleton.link_names, (own / base).round(3).tolist(), strict=True))
        tables, seconds = {}, {}
        for method in methods:
            t0 = time.perf_counter()
            with console.status(f"{name}: {method}"):
                if method == "wildmotion":
                    tables[method] = left_out_camera(trial, "fte", measure_lengths=args.fit_lengths)
                else:
                    errors, per_keypoint = anipose_left_out(
                        trial, python, threshold, args.anipose_cache
                    )
                    tables[method] = left_out_table(errors)
                    tables[method].attrs["keypoint_median_px"] = keypoint_medians(
                        per_keypoint, trial.keypoint_names
                    )
            seconds[method] = time.perf_counter() - t0
        for camera in trial.camera_names:
            row = {"trial": name, "camera": camera}
            for method, table in tables.items():
                row["n"] = int(table.loc[camera, "n"])
                row[f"{method}_median_px"] = float(table.loc[camera, "median_px"])
            rows.append(row)
            detail.add_row(
                name,
                camera,
                str(row["n"]),
                *(f"{row[f'{m}_median_px']:.1f}" for m in methods),
            )
        for keypoint in trial.keypoint_names:
            keypoint_rows.append(
                {
                    "trial": name,
                    "dataset": Path(entry["dir"]).parts[0],
                    "keypoint": keypoint,
                    **{
                        f"{m}_median_px": t.attrs["keypoint_median_px"][keypoint]
                        for m, t in tables.items()
                    },
                }
            )
        summary = {"trial": name, "cameras": trial.n_views}
        if measured is not None:
            summary["measured_length_factors"] = measured
        for method, table in tables.items():
            summary[f"{method}_median_px"] = table.attrs["median_px"]
            summary[f"{method}_failed"] = [
                str(c) for c in table.index[table["median_px"] > args.fail_px]
            ]
            summary[f"{method}_s"] = seconds[method]
        trial_rows.append(summary)
    console.print(detail)
    table = Table(title="per trial: median over the cameras of the left-out-camera medians (px)")
    for column in ("trial", *methods, *(["ours / Anipose"] if len(methods) == 2 else [])):
        table.add_column(column, justify="left" if column == "trial" else "right")
    table.add_column("cameras over the fail threshold")
    for summary in trial_rows:
        cells = [f"{summary[f'{m}_median_px']:.1f}" for m in methods]
        if len(methods) == 2:
            ratio = summary["wildmotion_median_px"] / summary["anipose_median_px"]
            summary["ratio"] = ratio
            cells.append(f"{ratio:.3f}")
        failed = "; ".join(f"{m}: {', '.join(summary[f'{m}_failed']) or '-'}" for m in methods)
        table.add_row(summary["trial"], *cells, failed)
    console.print(table)
    console.print(keypoint_table(keypoint_rows, methods))
    for method in methods:
        mean = np.mean([s[f"{method}_median_px"] for s in trial_rows])
        console.print(f"{method}: mean of the trial medians {mean:.2f} px")
    if len(methods) == 2:
        ratios = [s["ratio"] for s in trial_rows]
        wins = sum(r <= 1 for r in ratios)
        console.print(
            f"wildmotion / Anipose: mean ratio {np.mean(ratios):.3f} "
            f"({100 * (1 - np.mean(ratios)):.1f} % below); at or below on {wins} of {len(ratios)}"
        )
    console.print(
        f"total {time.perf_counter() - t_start:.0f} s, load average "
        f"{', '.join(f'{v:.1f}' for v in os.getloadavg())}"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {"cameras": rows, "trials": trial_rows, "keypoints": keypoint_rows}, indent=2
            )
        )
        console.print(f"wrote {args.json}")


if __name__ == "__main__":
    sys.exit(main())

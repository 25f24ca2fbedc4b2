"""What the benchmarks over the shared trials have in common: where the data are, and its index."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from rich.console import Console

from wildmotion.evaluation import reprojection_stats

#: The shared cheetah trials, beside the repository (``../shared/data/cheetah``).
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cheetah"


def shared_trials(data: Path, console: Console) -> list[dict[str, Any]] | None:
    """The trials listed in ``data/index.json``, or None (with a message) where it is absent."""
    index = data / "index.json"
    if not index.is_file():
        console.print(f"shared data not found at {data}: nothing to benchmark")
        return None
    return json.loads(index.read_text())["trials"]


def benchmark_parser(doc: str) -> argparse.ArgumentParser:
    """Argument parser of a benchmark script (its docstring's first line), with ``--data``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared trials")
    return parser


def median_px(residual: np.ndarray, likelihood: np.ndarray) -> float:
    """Median reprojection residual (px) over the detections of likelihood > 0.5.

    ``residual (frame, view, keypoint, 2)``, ``likelihood (frame, view, keypoint)``; the
    pooled median of :func:`wildmotion.evaluation.reprojection_stats`.
    """
    return float(reprojection_stats(residual, likelihood, 0.5).loc["all", "median"])


def median_residuals(estimate: xr.Dataset, reference: Any) -> tuple[float, float]:
    """Median reprojection residual (px) of an estimate and of the reference FTE (its npz).

    Both over the same detections: those the estimate used (likelihood > 0.5).
    """
    likelihood = estimate["likelihood"].to_numpy()
    ours = median_px(estimate["reprojection_residual"].to_numpy(), likelihood)
    return ours, median_px(reference["residual_px"], likelihood)


def machine_speed() -> float:
    """Seconds a fixed pure-Python loop takes (20 million additions): this hour's CPU speed.

    The 2-core VM's speed moves by up to 4x between hours with the host's load, at the same
    load average inside it; printed beside timings so that runs can be compared.
    """
    start = time.perf_counter()
    total = 0
    for i in range(20_000_000):
        total += i
    return time.perf_counter() - start

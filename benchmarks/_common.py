"""What the benchmarks over the shared trials have in common: where the data are, and its index."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from rich.console import Console

#: The shared cheetah trials, beside the repository (``../shared/data/cheetah``).
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cheetah"


def shared_trials(data: Path, console: Console) -> list[dict[str, Any]] | None:
    """The trials listed in ``data/index.json``, or None (with a message) where it is absent."""
    index = data / "index.json"
    if not index.is_file():
        console.print(f"shared data not found at {data}: nothing to benchmark")
        return None
    return json.loads(index.read_text())["trials"]


def median_residuals(estimate: xr.Dataset, reference: Any) -> tuple[float, float]:
    """Median reprojection residual (px) of an estimate and of the reference FTE (its npz).

    Both over the same detections: those the estimate used (likelihood > 0.5).
    """
    used = estimate["likelihood"].to_numpy() > 0.5
    ours = np.linalg.norm(estimate["reprojection_residual"].to_numpy(), axis=-1)
    theirs = np.linalg.norm(reference["residual_px"], axis=-1)
    return float(np.median(ours[used])), float(np.median(theirs[used]))

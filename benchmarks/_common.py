"""What the benchmarks over the shared trials have in common: where the data are, and its index."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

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

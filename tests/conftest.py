"""Shared fixtures: location of the shared cheetah data set and its trial folders."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

#: Every test sees a 200-column console, whatever the terminal that runs the suite: rich
#: reads COLUMNS once, when a console is made (at import), and tables are laid out to that
#: width by design. Messages and logs never wrap (tests/test_cli.py checks that at 40 columns).
os.environ["COLUMNS"] = "200"

#: The solvers' per-frame functions run on CasADi's virtual machine in the tests, whatever the
#: machine's compiler and kernel cache: the same results everywhere, and no background compiler
#: competing with the suite for the cores. tests/test_kernels.py compiles, in its own caches.
os.environ["WILDMOTION_COMPILE"] = "off"

#: The shared data set, next to the repository: <repo>/../shared/data/cheetah.
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cheetah"


def _index_trial_dirs() -> list[str]:
    """Trial folders (relative to SHARED_DATA) listed in index.json; empty if absent."""
    index = SHARED_DATA / "index.json"
    if not index.is_file():
        return []
    return [t["dir"] for t in json.loads(index.read_text())["trials"]]


#: Trial folders of the shared data set, relative to SHARED_DATA (for parametrisation).
TRIAL_DIRS = _index_trial_dirs()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of the shared cheetah data set; skips the test where it is absent."""
    if not (SHARED_DATA / "index.json").is_file():
        pytest.skip(f"shared cheetah data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def trial_dirs(shared_data: Path) -> list[Path]:
    """All trial folders of the shared data set, in index.json order."""
    return [shared_data / d for d in TRIAL_DIRS]


@pytest.fixture(params=TRIAL_DIRS or ["<no shared data>"])
def trial_dir(request: pytest.FixtureRequest, shared_data: Path) -> Path:
    """Each trial folder of the shared data set in turn (one test per trial)."""
    return shared_data / request.param

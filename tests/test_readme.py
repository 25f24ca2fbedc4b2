"""The README's Python session, run as it is written (against the shared trials)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_session() -> str:
    """The python block that follows the ``<!-- python-session -->`` marker."""
    text = README.read_text()
    match = re.search(r"<!-- python-session -->\n```python\n(.*?)```", text, re.S)
    assert match, "README.md has no <!-- python-session --> block"
    return match.group(1)


@pytest.mark.slow
def test_the_readme_python_session_runs(shared_data: Path, tmp_path: Path) -> None:
    """The session writes what it says, where it says, from a checkout beside ../shared."""
    session = readme_session()
    # the session's paths are relative to the repository root, whose ../shared is the data;
    # run it from a folder of the same shape so that its outputs land in tmp_path
    root = tmp_path / "checkout"
    root.mkdir()
    (tmp_path / "shared").symlink_to(shared_data.parents[1], target_is_directory=True)
    result = subprocess.run(
        [sys.executable, "-c", session],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "COLUMNS": "80"},
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    mpe, rmse = (float(v) for v in lines[0].split())
    assert 10 < mpe < 40  # mm from the reference FTE (README's table: 27.2)
    assert 50 < rmse < 150  # N against the plates (README's table: 97.0)
    assert lines[1].startswith("2009_09_07_arabia_trial06 ") and lines[1].endswith(" px")
    assert lines[2].startswith("2009_09_08_shiraz_trial04 ")
    out = root / "out"
    assert (out / "arabia-k" / "estimate.nc").is_file()
    assert (out / "arabia-k" / "report" / "grf.png").is_file()
    assert (out / "arabia-k" / "export" / "grf.mot").is_file()
    for name in ("2009_09_07_arabia_trial06", "2009_09_08_shiraz_trial04"):
        assert (out / "kinetic" / name / "estimate.nc").is_file()


def test_import_is_quick_and_leaves_the_environment_alone() -> None:
    """``import wildmotion`` loads no solver, sets no variable and takes well under 0.5 s."""
    code = (
        "import os, sys, time, json\n"
        "before = dict(os.environ)\n"
        "t = time.perf_counter()\n"
        "import wildmotion\n"
        "elapsed = time.perf_counter() - t\n"
        "heavy = sorted(m for m in ('numpy', 'casadi', 'cv2', 'xarray') if m in sys.modules)\n"
        "same = dict(os.environ) == before\n"
        "print(json.dumps({'s': elapsed, 'same': same, 'heavy': heavy}))\n"
    )
    runs = []
    for _ in range(3):  # the fastest of three, so that a busy machine does not decide it
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        runs.append((json.loads(out.stdout), time.perf_counter() - t0))
    first = runs[0][0]
    assert first["same"], "import wildmotion changed the environment"
    assert first["heavy"] == [], f"import wildmotion loaded {first['heavy']}"
    assert min(r["s"] for r, _ in runs) < 0.5


def test_the_api_names_resolve() -> None:
    import wildmotion as wm

    for name in wm.__all__:
        assert getattr(wm, name) is not None
    assert wm.fit.__module__ == "wildmotion.api"
    assert wm.fit_many.__module__ == "wildmotion.batch"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = wm.nope

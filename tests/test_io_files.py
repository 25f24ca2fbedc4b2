"""Outputs are written atomically: complete, or not at all."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from wildmotion.io.estimate import write_estimate
from wildmotion.io.files import atomic_write


def test_atomic_write_moves_a_complete_file_into_place(tmp_path: Path) -> None:
    seen = []

    def write(tmp: Path) -> None:
        seen.append(tmp)
        tmp.write_text("done")

    atomic_write(tmp_path / "sub" / "figure.png", write)
    assert (tmp_path / "sub" / "figure.png").read_text() == "done"
    assert seen[0].suffix == ".png" and seen[0].parent == tmp_path / "sub"
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["figure.png"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text("old")

    def fail(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, fail)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["rig.toml"]


def test_a_failed_estimate_write_keeps_the_previous_estimate(tmp_path: Path) -> None:
    path = tmp_path / "estimate.nc"
    good = xr.Dataset({"position": (("frame",), np.arange(3.0))})
    write_estimate(good, path)
    before = path.read_bytes()
    bad = xr.Dataset({"position": (("frame",), np.array([1.0, "x", None], dtype=object))})
    with pytest.raises(Exception):  # noqa: B017 - whatever the netCDF backend raises
        write_estimate(bad, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["estimate.nc"]

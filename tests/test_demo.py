"""The embedded example's output folder and progress reports (the runs: tests/test_cli.py)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

import wildmotion.synthetic.demo as demo
from wildmotion.cli.main import app
from wildmotion.synthetic.demo import DemoProgress, demo_folder, run_demo

runner = CliRunner()


@pytest.fixture
def system_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private system temporary directory, and a working directory apart from it."""
    tmp = tmp_path / "system-tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    return tmp


def test_demo_folder_default_is_a_new_temporary_folder(system_tmp: Path) -> None:
    first, second = demo_folder(), demo_folder()
    for folder in (first, second):
        assert folder.is_dir() and not any(folder.iterdir())
        assert folder.parent == system_tmp and folder.name.startswith("wildmotion-demo-")
        assert not folder.resolve().is_relative_to(Path.cwd().resolve())
    assert first != second
    assert not any(Path.cwd().iterdir())  # nothing written to the working directory


def test_demo_folder_given_is_created(tmp_path: Path) -> None:
    assert demo_folder(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b").is_dir()


class _Stop(Exception):
    pass


def test_demo_command_writes_to_a_temporary_folder_by_default(
    system_tmp: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    used: list[Path] = []

    def fake_run_demo(out: Path, **kwargs: object) -> None:
        used.append(Path(out))
        raise _Stop

    monkeypatch.setattr(demo, "run_demo", fake_run_demo)
    result = runner.invoke(app, ["demo", "--no-kinetics"])
    assert isinstance(result.exception, _Stop)
    (out,) = used
    assert out.parent == system_tmp and out.name.startswith("wildmotion-demo-")
    assert out.name in "".join(result.output.split())  # its path is printed
    assert not any(Path.cwd().iterdir())


def test_run_demo_reports_its_stages_and_solver_iterations(tmp_path: Path) -> None:
    seen: list[DemoProgress] = []
    messages: list[str] = []
    result = run_demo(tmp_path, n_frames=12, step=messages.append, progress=seen.append)
    assert result.estimate_path.is_file()
    starts = [p for p in seen if p.solve is None]
    assert [(p.number, p.total) for p in starts] == [(1, 3), (2, 3), (3, 3)]
    assert messages == [p.stage for p in starts]
    assert "12 frames" in starts[1].stage
    assert all(p.expected_s > 0 for p in starts)
    # the expectation of the fit grows with its frames
    assert starts[1].expected_s == pytest.approx(demo.EXPECTED_S["fte_per_frame"] * 12)
    solves = [p for p in seen if p.solve is not None]
    assert solves and all(p.number == 2 for p in solves)  # IPOPT iterates only in the fit
    assert {p.solve.stage for p in solves if p.solve} >= {"FTE"}

"""Compiled per-frame functions: the cache, its background compiles, and fits that use them.

The rest of the suite runs with ``WILDMOTION_COMPILE=off`` (conftest.py), so these tests are the
ones that compile; each uses its own cache folder.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from test_kfte_tiny import TINY, standing_still

from wildmotion.estimation import kernels
from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import fit_fte
from wildmotion.estimation.hessian import triu_hessian_function
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.nlp import clear_solver_cache
from wildmotion.estimation.scaling import TrialData, fit_segment_lengths
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.model.skeleton import SegmentParameters

pytestmark = pytest.mark.skipif(kernels.compiler() is None, reason="no C compiler (cc)")


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty kernel cache, with compiles enabled (background unless a test says so)."""
    folder = tmp_path / "kernels"
    monkeypatch.setenv("WILDMOTION_KERNEL_CACHE", str(folder))
    monkeypatch.setenv("WILDMOTION_COMPILE", "background")
    monkeypatch.setattr(kernels, "_LOADED", {})
    monkeypatch.setattr(kernels, "_PENDING", set())
    clear_solver_cache()
    yield folder
    clear_solver_cache()


def _function(scale: float = 1.0) -> ca.Function:
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    out = scale * ca.sin(x[0]) * x[1] * p[0] + x[2] ** 2 * p[1]
    return ca.Function("probe_cost", [x, p], [out])


def _kernel(scale: float = 1.0, reverse: bool = False) -> ca.Function:
    return kernels.function_kernel("probe_cost", (scale,), lambda: _function(scale), reverse)


def _wait_for(path: Path, seconds: float = 120.0) -> None:
    deadline = time.monotonic() + seconds
    while not path.exists():
        assert time.monotonic() < deadline, f"{path} was not compiled in {seconds:.0f} s"
        time.sleep(0.1)


def test_waiting_compile_gives_the_same_function_and_gradient(cache: Path):
    fn = _function()
    with kernels.compiling("wait"):
        fast = _kernel(reverse=True)
    assert fast.is_a("External")
    assert list(cache.glob("*.so")) and not list(cache.glob("*.c"))  # the source is removed
    x, p = ca.MX.sym("x", 3, 7), ca.MX.sym("p", 2)
    grads = [
        ca.Function("g", [x, p], [ca.gradient(ca.sum2(f.map(7, "thread", 2)(x, p)), x)])
        for f in (fn, fast)
    ]
    xv, pv = np.random.default_rng(0).random((3, 7)), np.array([0.3, -1.2])
    np.testing.assert_allclose(fast(xv[:, 0], pv), fn(xv[:, 0], pv), rtol=1e-14)
    np.testing.assert_allclose(grads[1](xv, pv), grads[0](xv, pv), rtol=1e-14)


def test_a_cached_kernel_is_loaded_without_building_it(cache: Path):
    with kernels.compiling("wait"):
        _kernel()
    kernels._LOADED.clear()  # as in a new process

    def build():
        raise AssertionError("built although the cache has it")

    assert kernels.function_kernel("probe_cost", (1.0,), build).is_a("External")


def test_a_hessian_kernel_keeps_its_rows_and_columns(cache: Path):
    hess, rows, cols = triu_hessian_function(_function(), 1)
    with kernels.compiling("wait"):
        kernels.hessian_kernel("probe_cost_hess", (), lambda: (hess, rows, cols))
    kernels._LOADED.clear()
    fast, fast_rows, fast_cols = kernels.hessian_kernel("probe_cost_hess", (), None)
    assert fast.is_a("External")
    np.testing.assert_array_equal(fast_rows, rows)
    np.testing.assert_array_equal(fast_cols, cols)


def test_background_compile_is_picked_up_once_it_is_ready(cache: Path):
    assert _kernel().is_a("SXFunction")  # a miss: the function as built, compiling meanwhile
    library = next(cache.glob("*.c")).with_suffix(".so")
    _wait_for(library)
    assert kernels.newly_ready() and not kernels.newly_ready()  # reported once
    assert _kernel().is_a("External")


def test_another_key_gets_another_library(cache: Path):
    with kernels.compiling("wait"):
        a, b = _kernel(1.0), _kernel(2.0)
    assert a.is_a("External") and b.is_a("External")
    assert len(list(cache.glob("*.so"))) == 2
    args = (np.array([0.5, 2.0, 1.0]), np.array([1.0, 0.0]))
    assert float(b(*args)) == pytest.approx(2 * float(a(*args)), rel=1e-12)


def test_a_damaged_library_is_not_used(cache: Path):
    with kernels.compiling("wait"):
        _kernel()
    library = next(cache.glob("*.so"))
    library.unlink()  # a new file: rewriting a loaded library in place would crash the process
    library.write_bytes(b"not a shared library")
    kernels._LOADED.clear()
    assert _kernel().is_a("SXFunction")


def test_a_failing_compiler_is_not_retried(cache: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    with kernels.compiling("wait"):
        assert _kernel().is_a("SXFunction")
    failed = list(cache.glob("*.failed"))
    assert len(failed) == 1 and not list(cache.glob("*.so")) and not list(cache.glob("*.c"))
    with kernels.compiling("wait"):
        assert _kernel().is_a("SXFunction")
    assert not list(cache.glob("*.c"))  # no second attempt


def test_off_and_bad_settings(cache: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("WILDMOTION_COMPILE", "off")
    assert _kernel().is_a("SXFunction") and not cache.exists()
    monkeypatch.setenv("WILDMOTION_COMPILE", "sometimes")
    with pytest.raises(ValueError, match="WILDMOTION_COMPILE must be one of background"):
        _kernel()
    with pytest.raises(ValueError, match="compile mode must be one of"):
        with kernels.compiling("now"):
            pass


def test_a_compile_under_way_elsewhere_is_not_repeated(cache: Path):
    stem = f"probe_cost_{kernels._digest('probe_cost', (1.0,), False, False)}"
    cache.mkdir(parents=True)
    lock = cache / f"{stem}.c"
    lock.write_text("/* another process is compiling this */")
    assert _kernel().is_a("SXFunction")
    assert lock.read_text().startswith("/* another") and not list(cache.glob("*.so*"))
    old = time.time() - 2 * kernels.STALE_COMPILE_S  # that process died long ago
    os.utime(lock, (old, old))
    with kernels.compiling("wait"):
        assert _kernel().is_a("External")


@pytest.mark.slow
def test_compiled_fits_equal_uncompiled_ones(cache: Path, monkeypatch: pytest.MonkeyPatch):
    """The tiny model's FTE and K-FTE, on the virtual machine and compiled: the same optimum."""
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    q, rig, truth, det, lik = standing_still(model, params, 12)
    stances = [Stance("L", 0, 11), Stance("R", 0, 11)]

    def fits():
        clear_solver_cache()
        kin = fit_fte(model, params, rig, det, lik, 100.0)
        options = KfteOptions()
        kinetic = fit_kfte(
            model, params, rig, det, lik, 100.0, kin.q, stances, 0.0, options, prior="freeform"
        )
        return kin, kinetic

    monkeypatch.setenv("WILDMOTION_COMPILE", "off")
    plain = fits()
    monkeypatch.setenv("WILDMOTION_COMPILE", "wait")
    fast = fits()
    names = sorted(p.name.rsplit("_", 1)[0] for p in cache.glob("*.so"))
    expected = ["dynamics_cost", "dynamics_cost_hess_u", "feet", "feet_lagrangian_hess"]
    expected += ["ik_cost", "ik_cost_hess"]
    expected += ["reprojection_cost", "reprojection_gn_hess", "reprojection_hess"]
    assert names == expected
    np.testing.assert_allclose(fast[0].q, plain[0].q, atol=1e-8)
    np.testing.assert_allclose(fast[1].q, plain[1].q, atol=1e-8)
    np.testing.assert_allclose(fast[1].grf, plain[1].grf, atol=1e-6)


def test_the_length_fit_runs_with_compiled_kernels(cache: Path):
    """``model init``'s length fit (CasADi's own Hessian) once the cache has the FTE's kernels.

    A compiled kernel has first derivatives only; the length fit differentiates its cost
    twice, so it must not be given one (it failed so after any fit had filled the cache).
    """
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    q, rig, _, det, lik = standing_still(model, params, 8)
    with kernels.compiling("wait"):
        fit_fte(model, params, rig, det, lik, 100.0)  # fills the cache, as a user's fits do
        assert list(cache.glob("reprojection_cost_*.so"))
        short = SegmentParameters(params.subject, 0.9 * params.length, params.mass, params.radius)
        fitted = fit_segment_lengths(
            model, short, params.radius / params.length, [TrialData(rig, det, lik, 100.0, q)]
        )
    group = next(g for g, links in enumerate(fitted.groups) if 0 in links)  # link 0's
    assert fitted.measured[group]
    np.testing.assert_allclose(fitted.length[0], params.length[0], rtol=0.02)


@pytest.mark.slow
def test_compile_command_prepares_a_trials_fits(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """``wildmotion compile TRIAL --method fte`` compiles what the FTE of that rig evaluates."""
    from typer.testing import CliRunner

    from wildmotion.cli.main import app
    from wildmotion.synthetic.folder import write_synthetic_trial
    from wildmotion.synthetic.gallop import make_synthetic_trial

    monkeypatch.setenv("WILDMOTION_KERNEL_CACHE", str(tmp_path / "kernels"))
    monkeypatch.setattr(kernels, "_LOADED", {})
    clear_solver_cache()
    trial = make_synthetic_trial(n_frames=10, n_cameras=2, model="human")
    folder = write_synthetic_trial(trial, tmp_path / "trial")
    args = ["compile", str(folder), "--model", "human", "--method", "fte"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    for name in ("ik_cost", "ik_cost_hess", "reprojection_cost", "reprojection_hess"):
        assert f"{name}: compiled" in lines
    assert "reprojection_gn_hess: compiled" in lines
    assert not any("dynamics" in line for line in lines)  # no K-FTE asked for
    assert len(list((tmp_path / "kernels").glob("*.so"))) == 5
    clear_solver_cache()


def test_an_unwritable_cache_runs_uncompiled(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
):
    """A cache folder that cannot be made (here: under a file) is reported once, not fatal."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("WILDMOTION_KERNEL_CACHE", str(blocker / "kernels"))
    monkeypatch.setattr(kernels, "_LOADED", {})
    monkeypatch.setattr(kernels, "_WARNED", set())
    with kernels.compiling("background"):
        assert _kernel().is_a("SXFunction")
        assert _kernel().is_a("SXFunction")
    warnings = [r for r in caplog.records if "not writable" in r.getMessage()]
    assert len(warnings) == 1 and "fits run uncompiled" in warnings[0].getMessage()

"""Per-frame CasADi functions compiled to machine code, kept in an on-disk cache.

The trajectory NLPs spend most of every iteration evaluating a few per-frame SX functions (the
equations of motion's Hessian above all) on CasADi's virtual machine. The same functions
generated as C and compiled with ``-O1`` run about ten times faster. Compiling a large one takes
about a minute, so it is done once per function and machine: :func:`cached_kernel` names each
function by what determines it (its kind, the body model's definition, the lens models and
thresholds, this package's source and CasADi's version) and looks that name up in the cache. On
a hit the library is loaded without building the symbolic function at all (a second for the
equations of motion); on a miss the function is built and returned as it is, and the compiler
runs in the background, so that a later fit (in this process or another) gets the compiled one.
Results do not change: a library is checked against the values its function gave at fixed
inputs before it is used.

Settings (environment variables):

``WILDMOTION_COMPILE``
    ``background`` (default): compile on a miss without waiting; ``wait``: compile on a miss
    and wait for it (what ``wildmotion compile`` does); ``off``: never compile or load.
``WILDMOTION_KERNEL_CACHE``
    The cache folder (default ``$XDG_CACHE_HOME/wildmotion/kernels``, else
    ``~/.cache/wildmotion/kernels``).
``CC``
    The C compiler (default ``cc``). Without one, functions run on the virtual machine.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

#: Compiler flags: ``-O1`` gives nearly all of ``-O2``'s speed on straight-line code at a
#: fraction of its compile time; no ``-march=native``, so a cache on a shared disk serves
#: every machine of a cluster.
COMPILE_FLAGS = ("-O1", "-fPIC", "-shared")

#: A compile that started longer ago than this (seconds) and left no library has failed.
STALE_COMPILE_S = 600.0

_MODES = ("background", "wait", "off")
#: Libraries compiling for functions this process was given uncompiled.
_PENDING: set[Path] = set()
#: A ``compile_mode`` set by :func:`compiling` (over the environment's).
_MODE: list[str] = []


@dataclass(frozen=True)
class Kernel:
    """A per-frame function, compiled or not, and the arrays that describe its output."""

    function: ca.Function
    arrays: dict[str, np.ndarray] = field(default_factory=dict)


_LOADED: dict[str, Kernel] = {}
_WARNED: set[str] = set()
log = logging.getLogger(__name__)


@contextmanager
def compiling(mode: str = "wait") -> Iterator[None]:
    """Within the block, :func:`cached_kernel` works in ``mode`` whatever the environment says."""
    if mode not in _MODES:
        raise ValueError(f"compile mode must be one of {', '.join(_MODES)}, got {mode!r}")
    _MODE.append(mode)
    try:
        yield
    finally:
        _MODE.pop()


def newly_ready() -> bool:
    """Whether a library this process was waiting for has been compiled since the last call.

    The solver caches rebuild what they hold when it has, so that a long batch in one process
    moves to the compiled functions as soon as they exist.
    """
    done = {p for p in _PENDING if p.exists() or p.with_suffix(".failed").exists()}
    _PENDING.difference_update(done)
    return any(p.exists() for p in done)


def compile_mode() -> str:
    """The ``WILDMOTION_COMPILE`` setting (``background`` when unset), or :func:`compiling`'s."""
    if _MODE:
        return _MODE[-1]
    mode = os.environ.get("WILDMOTION_COMPILE", "").strip().lower() or "background"
    if mode not in _MODES:
        raise ValueError(
            f"environment variable WILDMOTION_COMPILE must be one of {', '.join(_MODES)}, "
            f"got {mode!r}"
        )
    return mode


def cache_dir() -> Path:
    """The folder of compiled functions (``WILDMOTION_KERNEL_CACHE`` or the user's cache)."""
    given = os.environ.get("WILDMOTION_KERNEL_CACHE", "").strip()
    if given:
        return Path(given).expanduser()
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or str(Path.home() / ".cache")
    return Path(base) / "wildmotion" / "kernels"


def compiler() -> str | None:
    """The C compiler's path (``CC`` or ``cc``), or None if there is none."""
    return shutil.which(os.environ.get("CC", "").strip() or "cc")


def cached_kernel(
    name: str,
    key: tuple,
    build: Callable[[], tuple[ca.Function, dict[str, np.ndarray]]],
    reverse: bool = False,
    jacobian: bool = False,
) -> Kernel:
    """The function ``build`` makes, from the compiled cache where it holds it.

    Parameters
    ----------
    name : str
        The function's name (``build``'s function must have it).
    key : tuple
        Everything besides this package's source that determines the function, as values with
        an exact ``repr`` (see :func:`skeleton_key`).
    build : callable
        Makes the SX function (evaluated numerically or inside MX graphs, never differentiated
        twice) and the arrays that go with it (e.g. a Hessian's rows and columns).
    reverse, jacobian : bool
        Compile its first reverse derivative, its Jacobian, for graphs whose gradient or
        Jacobian CasADi forms.

    Returns
    -------
    Kernel
        The compiled library's function if the cache has it, else ``build``'s and, unless
        ``WILDMOTION_COMPILE=off``, a compile started (waited for in ``wait`` mode).
    """
    mode = compile_mode()
    if mode == "off" or compiler() is None:
        return Kernel(*build())
    stem = f"{name}_{_digest(name, key, reverse, jacobian)}"
    if stem in _LOADED:
        return _LOADED[stem]
    library = cache_dir() / f"{stem}.so"
    loaded = _load(name, library) if library.exists() else None
    if loaded is None:
        fn, arrays = build()
        if fn.name() != name:
            raise ValueError(f"kernel {name!r}: build made a function named {fn.name()!r}")
        if not library.exists() and not library.with_suffix(".failed").exists():
            try:
                _start_compile(fn, arrays, stem, mode == "wait", reverse, jacobian)
            except OSError as err:  # e.g. a read-only home: run uncompiled
                _warn_once(f"kernel cache {cache_dir()} not writable ({err}): fits run uncompiled")
                return Kernel(fn, arrays)
        loaded = _load(name, library) if library.exists() else None
        if loaded is None:
            if not library.exists():
                _PENDING.add(library)
            return Kernel(fn, arrays)
    _LOADED[stem] = loaded
    return loaded


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        log.warning(message)


def skeleton_key(skeleton: Any) -> str:
    """What of a body model determines its kinematic and dynamic functions, as text."""
    return repr((skeleton.links, skeleton.markers, skeleton.feet, skeleton.gravity))


def is_compiled(fn: ca.Function) -> bool:
    """Whether ``fn`` is a compiled library, or a graph that calls one."""
    if fn.is_a("External"):
        return True
    return fn.is_a("MXFunction") and any(f.is_a("External") for f in fn.find_functions())


@cache
def _source_digest() -> str:
    """A hash of this package's Python source (a change of code is a change of function)."""
    digest = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _digest(name: str, key: tuple, reverse: bool, jacobian: bool) -> str:
    text = repr((name, key, reverse, jacobian, COMPILE_FLAGS, ca.__version__, _source_digest()))
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def _probe_inputs(fn: ca.Function) -> list[list[ca.DM]]:
    """Two fixed pseudo-random input sets of ``fn`` (values in [0.1, 1.1))."""
    rng = np.random.default_rng(20261220)
    return [
        [ca.DM(fn.sparsity_in(i), rng.random(fn.nnz_in(i)) + 0.1) for i in range(fn.n_in())]
        for _ in range(2)
    ]


def _probe_outputs(fn: ca.Function) -> dict[str, np.ndarray]:
    """``fn``'s outputs at :func:`_probe_inputs`, by ``probe<k>_<output>``."""
    return {
        f"probe{k}_{i}": np.asarray(out, dtype=np.float64)
        for k, point in enumerate(_probe_inputs(fn))
        for i, out in enumerate(fn.call(point))
    }


def _load(name: str, library: Path) -> Kernel | None:
    """The library's kernel, if it loads and gives its function's values at the probe inputs."""
    try:
        with np.load(library.with_suffix(".npz")) as stored:
            arrays = {k: stored[k] for k in stored.files}
        loaded = ca.external(name, str(library))
        for key, value in _probe_outputs(loaded).items():
            expected = arrays.pop(key)
            close = np.allclose(value, expected, rtol=1e-9, atol=1e-12, equal_nan=True)
            if value.shape != expected.shape or not close:
                return None
    except (RuntimeError, OSError, KeyError, ValueError):
        return None
    return Kernel(loaded, arrays)


def _start_compile(
    fn: ca.Function,
    arrays: dict[str, np.ndarray],
    key: str,
    wait: bool,
    reverse: bool,
    jacobian: bool,
) -> None:
    """Write ``fn``'s C source to the cache and compile it (atomically) unless one is running."""
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    source = folder / f"{key}.c"
    try:  # the source file doubles as the lock of the compile that writes the library
        fd = os.open(source, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:  # another process compiles it
        try:
            started = source.stat().st_mtime
        except FileNotFoundError:  # finished meanwhile
            return
        while wait and source.exists() and time.time() - started < STALE_COMPILE_S:
            time.sleep(0.2)
        if time.time() - started < STALE_COMPILE_S:
            return
        source.unlink(missing_ok=True)
        return _start_compile(fn, arrays, key, wait, reverse, jacobian)
    with tempfile.NamedTemporaryFile(dir=folder, suffix=".npz", delete=False) as handle:
        np.savez(handle, **arrays, **_probe_outputs(fn))
    os.replace(handle.name, folder / f"{key}.npz")  # before the library: never one without it
    generator = ca.CodeGenerator(f"{key}.c")
    generator.add(fn)
    if reverse:
        generator.add(fn.reverse(1))
    if jacobian:
        generator.add(fn.jacobian())
    with os.fdopen(fd, "w") as handle:
        handle.write(generator.dump())
    partial = tempfile.NamedTemporaryFile(dir=folder, suffix=".so.part", delete=False).name
    library = folder / f"{key}.so"
    argv = [compiler(), *COMPILE_FLAGS, str(source), "-o", partial]
    failed = library.with_suffix(".failed")  # not tried again: delete it to retry
    partial_q, source_q = shlex.quote(partial), shlex.quote(str(source))
    command = (
        f"{{ {shlex.join(argv)} && mv -f {partial_q} {shlex.quote(str(library))}; }}"
        f" || touch {shlex.quote(str(failed))}; rm -f {partial_q} {source_q}"
    )
    # in the background at the lowest priority: the fits that go on meanwhile keep the cores
    polite = [] if wait or shutil.which("nice") is None else ["nice", "-n", "19"]
    process = subprocess.Popen(
        [*polite, "sh", "-c", command],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    if wait:
        process.wait()


def function_kernel(
    name: str,
    key: tuple,
    build: Callable[[], ca.Function],
    reverse: bool = False,
    jacobian: bool = False,
) -> ca.Function:
    """:func:`cached_kernel` of a function alone."""
    return cached_kernel(name, key, lambda: (build(), {}), reverse, jacobian).function


def hessian_kernel(
    name: str, key: tuple, build: Callable[[], tuple[ca.Function, np.ndarray, np.ndarray]]
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """:func:`cached_kernel` of a Hessian's nonzeros function and their rows and columns."""

    def with_arrays() -> tuple[ca.Function, dict[str, np.ndarray]]:
        fn, rows, cols = build()
        return fn, {"rows": np.asarray(rows), "cols": np.asarray(cols)}

    kernel = cached_kernel(name, key, with_arrays)
    return kernel.function, kernel.arrays["rows"], kernel.arrays["cols"]

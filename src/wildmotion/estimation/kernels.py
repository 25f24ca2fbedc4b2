"""Per-frame CasADi functions compiled to machine code, kept in an on-disk cache.

The trajectory NLPs spend most of every iteration evaluating a few per-frame SX functions (the
equations of motion's Hessian above all) on CasADi's virtual machine. The same functions
generated as C and compiled with ``-O1`` run about ten times faster. Compiling a large one takes
about a minute, so it is done once per function and machine: :func:`compiled` looks the function
up in the cache (a library named by a fingerprint of the function) and, on a miss, returns the
function as it is and starts the compiler in the background, so a later fit (in this process or
another) gets the compiled one. Nothing changes in the results: a loaded library is checked
against the function at fixed inputs before it is used.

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
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import casadi as ca
import numpy as np

#: Compiler flags: ``-O1`` gives nearly all of ``-O2``'s speed on straight-line code at a
#: fraction of its compile time; no ``-march=native``, so a cache on a shared disk serves
#: every machine of a cluster.
COMPILE_FLAGS = ("-O1", "-fPIC", "-shared")

#: A compile that started longer ago than this (seconds) and left no library has failed.
STALE_COMPILE_S = 600.0

_MODES = ("background", "wait", "off")
_LOADED: dict[str, ca.Function] = {}
#: Libraries compiling for functions this process was given uncompiled.
_PENDING: set[Path] = set()
#: A ``compile_mode`` set by :func:`compiling` (over the environment's).
_MODE: list[str] = []


@contextmanager
def compiling(mode: str = "wait") -> Iterator[None]:
    """Within the block, :func:`compiled` works in ``mode`` whatever the environment says."""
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


def compiled(fn: ca.Function, reverse: bool = False, jacobian: bool = False) -> ca.Function:
    """``fn`` as a compiled library when the cache has it, else ``fn`` itself.

    Parameters
    ----------
    fn : casadi.Function
        An SX function (evaluated numerically or inside MX graphs, never differentiated twice).
    reverse : bool
        Compile its first reverse derivative too, for graphs whose gradient CasADi forms.
    jacobian : bool
        Compile its Jacobian too, for graphs whose Jacobian CasADi forms.

    Returns
    -------
    casadi.Function
        A function with ``fn``'s inputs and outputs. On a cache miss ``fn`` is returned and,
        unless ``WILDMOTION_COMPILE=off``, the library is compiled in the background (or, with
        ``wait``, before returning).
    """
    mode = compile_mode()
    if mode == "off" or not fn.is_a("SXFunction") or compiler() is None:
        return fn
    key = fingerprint(fn, reverse, jacobian)
    if key in _LOADED:
        return _LOADED[key]
    library = cache_dir() / f"{key}.so"
    if not library.exists() and not library.with_suffix(".failed").exists():
        _start_compile(fn, key, wait=mode == "wait", reverse=reverse, jacobian=jacobian)
    loaded = _load(fn, library) if library.exists() else None
    if loaded is None:
        if not library.exists():
            _PENDING.add(library)
        return fn
    _LOADED[key] = loaded
    return loaded


def is_compiled(fn: ca.Function) -> bool:
    """Whether ``fn`` is a compiled library, or a graph that calls one."""
    if fn.is_a("External"):
        return True
    return fn.is_a("MXFunction") and any(f.is_a("External") for f in fn.find_functions())


def fingerprint(fn: ca.Function, reverse: bool = False, jacobian: bool = False) -> str:
    """A name for ``fn``'s library: its signature, size and values at fixed inputs, hashed.

    Generating the C source to hash it would take a second for the largest functions; two
    functions with the same operations count, sparsity and outputs at two pseudo-random points
    are the same function.
    """
    digest = hashlib.sha256()
    digest.update(f"{ca.__version__}|{COMPILE_FLAGS}|{reverse}|{jacobian}|{fn.name()}|".encode())
    digest.update(str(fn.n_instructions()).encode())
    for i in range(fn.n_in()):
        digest.update(fn.sparsity_in(i).serialize().encode())
    for point in _probe_inputs(fn):
        for out in fn.call(point):
            digest.update(np.asarray(out, dtype=np.float64).tobytes())
    return f"{fn.name()}_{digest.hexdigest()[:24]}"


def _probe_inputs(fn: ca.Function) -> list[list[ca.DM]]:
    """Two fixed pseudo-random input sets of ``fn`` (values in [0.1, 1.1))."""
    rng = np.random.default_rng(20261220)
    return [
        [ca.DM(fn.sparsity_in(i), rng.random(fn.nnz_in(i)) + 0.1) for i in range(fn.n_in())]
        for _ in range(2)
    ]


def _load(fn: ca.Function, library: Path) -> ca.Function | None:
    """The library's function, if it loads and equals ``fn`` at the probe inputs."""
    try:
        loaded = ca.external(fn.name(), str(library))
        for point in _probe_inputs(fn):
            for ours, theirs in zip(fn.call(point), loaded.call(point), strict=True):
                a, b = np.asarray(ours), np.asarray(theirs)
                close = np.allclose(a, b, rtol=1e-9, atol=1e-12, equal_nan=True)
                if a.shape != b.shape or not close:
                    return None
    except RuntimeError:
        return None
    return loaded


def _start_compile(fn: ca.Function, key: str, wait: bool, reverse: bool, jacobian: bool) -> None:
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
        return _start_compile(fn, key, wait, reverse, jacobian)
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
    process = subprocess.Popen(
        ["sh", "-c", command],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    if wait:
        process.wait()

"""NLP machinery shared by every trajectory optimisation: IPOPT settings, solver cache, threads."""

from __future__ import annotations

import contextvars
import functools
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
import threadpoolctl
from threadpoolctl import OpenBLASController, threadpool_limits

from wildmotion.errors import Interrupted
from wildmotion.estimation.kernels import newly_ready
from wildmotion.model.skeleton import Skeleton


@dataclass
class SolveStats:
    """What one IPOPT run reported."""

    status: str
    success: bool
    iterations: int
    objective: float
    build_time_s: float
    solve_time_s: float


@dataclass(frozen=True)
class Block:
    """One named block of an NLP vector: a ``(rows, cols)`` matrix, stacked as ``ca.vec``.

    ``ca.vec`` stacks column by column, so the numeric value of a block is its matrix raveled
    in Fortran order.
    """

    name: str
    rows: int = 1
    cols: int = 1

    @property
    def size(self) -> int:
        """Number of entries."""
        return self.rows * self.cols

    def check_shape(self, shape: tuple[int, ...]) -> None:
        """Raise ValueError unless ``shape`` is the block's ``(rows, cols)``."""
        if tuple(shape) != (self.rows, self.cols):
            raise ValueError(
                f"block {self.name!r}: expected shape ({self.rows}, {self.cols}), got {shape}"
            )


class VectorLayout:
    """The named blocks of one NLP vector (decision variables, parameters or constraints).

    The one definition of the vector's order: the symbolic side (:meth:`symbols`,
    :meth:`stack`) and the numeric side (:meth:`pack`, :meth:`split`, :meth:`indices`) both
    read it, so the two cannot drift apart. Layouts concatenate with ``+``.
    """

    def __init__(self, blocks: Iterable[Block]) -> None:
        self.blocks = tuple(blocks)
        names = [b.name for b in self.blocks]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(f"blocks {repeated} appear more than once in the layout")
        self._slices: dict[str, slice] = {}
        start = 0
        for b in self.blocks:
            self._slices[b.name] = slice(start, start + b.size)
            start += b.size
        self.size = start

    def __add__(self, other: VectorLayout) -> VectorLayout:
        """The blocks of ``self`` followed by those of ``other``."""
        return VectorLayout((*self.blocks, *other.blocks))

    def __repr__(self) -> str:
        blocks = ", ".join(f"{b.name} ({b.rows}, {b.cols})" for b in self.blocks)
        return f"VectorLayout({blocks})"

    @property
    def names(self) -> list[str]:
        """Block names in order."""
        return [b.name for b in self.blocks]

    def slice(self, name: str) -> slice:
        """Where block ``name`` lies in the vector."""
        return self._slices[name]

    def shape(self, name: str) -> tuple[int, int]:
        """``(rows, cols)`` of block ``name``."""
        b = self._block(name)
        return b.rows, b.cols

    def indices(self, name: str) -> np.ndarray:
        """``(rows, cols)`` positions in the vector of the entries of block ``name``."""
        sl = self._slices[name]
        return np.arange(sl.start, sl.stop).reshape(self.shape(name), order="F")

    def symbols(self, given: Mapping[str, ca.MX] | None = None) -> dict[str, ca.MX]:
        """One MX symbol per block, in order; blocks in ``given`` are taken from it."""
        given = given or {}
        out = {}
        for b in self.blocks:
            sym = given[b.name] if b.name in given else ca.MX.sym(b.name, b.rows, b.cols)
            b.check_shape(sym.shape)
            out[b.name] = sym
        return out

    def stack(self, parts: Mapping[str, Any]) -> Any:
        """The vector of symbolic ``parts`` (one ``(rows, cols)`` expression per block)."""
        self._check_names(parts)
        for b in self.blocks:
            b.check_shape(parts[b.name].shape)
        return ca.vertcat(*[ca.vec(parts[b.name]) for b in self.blocks])

    def pack(self, values: Mapping[str, Any]) -> np.ndarray:
        """The numeric vector of ``values``: per block its ``(rows, cols)`` matrix.

        A block of one column also takes a 1-D array, and a ``(1, 1)`` block a number.
        """
        self._check_names(values)
        parts = []
        for b in self.blocks:
            v = np.asarray(values[b.name], dtype=float)
            if b.cols == 1 and (v.ndim == 1 or (v.ndim == 0 and b.rows == 1)):
                v = v.reshape(b.rows if v.size == b.rows else -1, 1)
            b.check_shape(v.shape)
            parts.append(v.ravel(order="F"))
        return np.concatenate(parts)

    def split(self, vector: Any) -> dict[str, Any]:
        """The blocks of a vector (numeric or symbolic), each as its ``(rows, cols)`` matrix."""
        out = {}
        for b in self.blocks:
            part = vector[self._slices[b.name]]
            if isinstance(part, ca.MX | ca.SX | ca.DM):
                out[b.name] = ca.reshape(part, b.rows, b.cols)
            else:
                out[b.name] = np.asarray(part).reshape((b.rows, b.cols), order="F")
        return out

    def _block(self, name: str) -> Block:
        return self.blocks[self.names.index(name)]

    def _check_names(self, parts: Mapping[str, Any]) -> None:
        missing = [n for n in self.names if n not in parts]
        extra = sorted(set(parts) - set(self.names))
        if missing or extra:
            raise ValueError(f"layout {self.names}: missing blocks {missing}, unknown {extra}")


def combined_stats(stages: Sequence[SolveStats]) -> SolveStats:
    """Consecutive solves as one: the last one's status and objective, summed counts and times."""
    return replace(
        stages[-1],
        iterations=sum(st.iterations for st in stages),
        solve_time_s=sum(st.solve_time_s for st in stages),
        build_time_s=sum(st.build_time_s for st in stages),
    )


#: MUMPS's fill-reducing ordering for NLPs whose Hessian is banded in time and that have no
#: constraints (the FTE and its inverse kinematics): quasi-dense approximate minimum degree.
#: On the shared trials it halves the FTE's linear-algebra time against MUMPS's automatic
#: choice; for the K-FTE (with the contact constraints' Jacobian) the automatic one is faster.
BANDED_PIVOT_ORDER = 6


def ipopt_options(
    max_iter: int,
    tol: float,
    verbose: bool,
    pivot_order: int | None = None,
    mumps_scaling: bool = True,
) -> dict[str, Any]:
    """The IPOPT settings of the project's NLPs (``nlpsol`` options): MUMPS, adaptive mu.

    ``pivot_order`` is MUMPS's ordering (IPOPT's ``mumps_pivot_order``; None: its automatic
    choice), e.g. :data:`BANDED_PIVOT_ORDER`; ``mumps_scaling`` False turns MUMPS's scaling
    of the KKT matrix off (its ``mumps_permuting_scaling`` and ``mumps_scaling`` 0).
    """
    ordering = {} if pivot_order is None else {"mumps_pivot_order": pivot_order}
    if not mumps_scaling:
        ordering.update(mumps_permuting_scaling=0, mumps_scaling=0)
    return {
        "expand": False,
        "print_time": False,
        "ipopt": {
            "print_level": 5 if verbose else 0,
            "max_iter": max_iter,
            "tol": tol,
            "acceptable_tol": 1e-4,
            "acceptable_iter": 10,
            "linear_solver": "mumps",
            "mu_strategy": "adaptive",
            "sb": "yes",
            **ordering,
        },
    }


def _thread_count() -> int:
    """Threads for per-frame work: ``WILDMOTION_THREADS`` if set, else the usable CPU cores.

    Set ``WILDMOTION_THREADS=1`` when fitting several trials in parallel processes.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    text = os.environ.get("WILDMOTION_THREADS", "").strip()
    if not text:
        return max(1, cores or 1)
    try:
        value = int(text)
    except ValueError:
        raise ValueError(
            f"environment variable WILDMOTION_THREADS must be a whole number, got {text!r}"
        ) from None
    return max(1, value)


#: Threads over which per-frame functions are evaluated (see :func:`_thread_count`).
N_THREADS = _thread_count()


def use_threads(count: int) -> None:
    """Evaluate per-frame functions on ``count`` threads from now on (see :data:`N_THREADS`).

    For a process that loaded this module before its thread count was known (a worker forked
    from a run): the solvers built so far are forgotten where the count changes.
    """
    global N_THREADS
    count = max(1, int(count))
    if count != N_THREADS:
        N_THREADS = count
        clear_solver_cache()


def frame_map(fn: ca.Function, n_frames: int) -> ca.Function:
    """``fn`` mapped over ``n_frames`` columns, evaluated on :data:`N_THREADS` threads.

    The per-frame costs and their derivatives dominate the solve time (their Hessians most),
    so spreading frames over the cores about halves it on two.
    """
    return fn.map(n_frames, "thread", N_THREADS) if N_THREADS > 1 else fn.map(n_frames)


class CachedSolver:
    """An IPOPT solver of one problem structure, with its parameter layout."""

    def __init__(self, solver: ca.Function, build_time_s: float) -> None:
        self.solver = solver
        self.build_time_s = build_time_s
        self.uses = 0
        #: The solver's iteration reporter (see :func:`ipopt_solver`), if it has one.
        self.callback: _IterationCallback | None = getattr(solver, "iteration_callback", None)
        #: The multipliers ``(lam_x, lam_g)`` of the last solve (None before the first).
        self.multipliers: tuple[np.ndarray, np.ndarray] | None = None

    def solve(self, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, **bounds):
        """Solve from ``x0``; ``bounds`` may hold ``lbg`` and ``ubg``. Returns ``(x, stats)``.

        ``bounds`` may also hold ``lam_x0`` and ``lam_g0``, multipliers to start from (used by
        IPOPT where the solver was built with ``warm_start_init_point``). The solution's
        multipliers are kept as :attr:`multipliers` ``(lam_x, lam_g)``.

        Raises
        ------
        Interrupted
            If SIGINT or SIGTERM arrives during the solve (IPOPT is stopped at once).
        """
        t0 = time.perf_counter()
        if self.callback is not None:
            self.callback.iteration = 0
        with stop_on_signals():
            sol = self.solver(x0=x0, p=p, lbx=lbx, ubx=ubx, **bounds)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        status = str(st.get("return_status", "unknown"))
        stats = SolveStats(
            status=status,
            success=bool(st.get("success", False))
            or status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"),
            iterations=int(st.get("iter_count", -1)),
            objective=float(sol["f"]),
            build_time_s=self.build_time_s if self.uses == 0 else 0.0,
            solve_time_s=elapsed,
        )
        self.uses += 1
        self.multipliers = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
        return np.asarray(sol["x"]).ravel(), stats


@dataclass(frozen=True)
class SolveProgress:
    """One IPOPT iteration, as :func:`report_progress` callbacks receive it.

    Attributes
    ----------
    stage : str
        What is being solved: ``"inverse kinematics"``, ``"FTE"``, ``"K-FTE"`` or the NLP's
        own name.
    iteration : int
        IPOPT's iteration number within this solve (0: the starting point).
    objective : float
        The objective at this iteration.
    """

    stage: str
    iteration: int
    objective: float


#: Display names of the project's NLPs (their ``nlpsol`` names).
STAGE_NAMES = {"ik": "inverse kinematics", "fte": "FTE", "kfte": "K-FTE"}

_PROGRESS: contextvars.ContextVar[Callable[[SolveProgress], None] | None] = contextvars.ContextVar(
    "wildmotion_progress", default=None
)


#: Environment variables by which a user chooses the BLAS threads of a process.
BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class _CasadiOpenBLAS(OpenBLASController):
    """threadpoolctl's OpenBLAS controller for the OpenBLAS that CasADi bundles for MUMPS."""

    filename_prefixes = ("libcasadi-tp-openblas",)


threadpoolctl.register(_CasadiOpenBLAS)


@functools.cache
def _load_ipopt() -> None:
    """Load CasADi's IPOPT plugin, and with it MUMPS's BLAS, so that its threads can be set."""
    x = ca.SX.sym("x")
    ca.nlpsol("load_ipopt", "ipopt", {"x": x, "f": x**2}, {"print_time": False})


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with one BLAS thread, unless the user set the BLAS thread count.

    MUMPS factors these sparse KKT systems through BLAS; with a thread per core, BLAS threads
    wait for each other and for the per-frame threads, and on a busy machine a solve's wall
    time grows many times over its CPU time (the shared kinetic trial 2009_09_07 shiraz: an
    inverse kinematics solve of 0.8 s CPU took 6.9 s instead of 0.8 s at load 5). Where one of
    :data:`BLAS_THREAD_VARIABLES` is set, the user's choice stands.
    """
    if any(os.environ.get(name) for name in BLAS_THREAD_VARIABLES):
        yield
        return
    _load_ipopt()
    with threadpool_limits(limits=1, user_api="blas"):
        yield


@contextmanager
def report_progress(callback: Callable[[SolveProgress], None] | None) -> Iterator[None]:
    """Within the block, every IPOPT iteration of every solve is passed to ``callback``."""
    token = _PROGRESS.set(callback)
    try:
        yield
    finally:
        _PROGRESS.reset(token)


class _IterationCallback(ca.Callback):
    """IPOPT's per-iteration hook (nlpsol ``iteration_callback``): forwards to the reporter."""

    def __init__(self, name: str, sizes: dict[str, int]) -> None:
        ca.Callback.__init__(self)
        self.stage = STAGE_NAMES.get(name, name)
        self.sizes = sizes
        self.iteration = 0
        self.construct(f"{name}_iterations", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg: list) -> list:
        callback = _PROGRESS.get()
        if callback is not None:
            callback(SolveProgress(self.stage, self.iteration, float(arg[1])))
        self.iteration += 1
        return [0]


def ipopt_solver(name: str, nlp: dict[str, Any], options: dict[str, Any]) -> ca.Function:
    """``ca.nlpsol(name, "ipopt", nlp, options)`` that reports its iterations.

    Every iteration is passed to the callback of :func:`report_progress`, where one is set.
    """
    nx, ng, n_p = (nlp[k].numel() if k in nlp else 0 for k in ("x", "g", "p"))
    sizes = {"x": nx, "f": 1, "g": ng, "lam_x": nx, "lam_g": ng, "lam_p": n_p}
    callback = _IterationCallback(name, sizes)
    solver = ca.nlpsol(name, "ipopt", nlp, dict(options, iteration_callback=callback))
    solver.iteration_callback = callback  # CasADi does not keep the Python object alive
    return solver


#: The signals that stop a solve (see :func:`stop_on_signals`).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM abort a running IPOPT solve and raise Interrupted.

    CasADi polls Python's signal handlers during a solve and, when one raises, ends the solve
    early and returns normally (a Ctrl-C then looked like a converged or failed fit). Here the
    handler records the signal and raises, so that CasADi stops; on leaving the block the
    recorded signal becomes :class:`~wildmotion.errors.Interrupted`. Outside the main thread
    (where handlers cannot be set) the block does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def handler(signum: int, frame: Any) -> None:
        received.append(signum)
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield
    except BaseException:  # the interrupt, or CasADi's error about it (raised in a callback)
        if not received:
            raise
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)
    if received:
        raise Interrupted(received[0])


_SOLVERS: dict[tuple, tuple[Skeleton, CachedSolver]] = {}


def cached_solver(key: tuple, skeleton: Skeleton, build: Callable[[], ca.Function]) -> CachedSolver:
    """The solver of problem structure ``key`` for ``skeleton``, built by ``build`` once.

    Problems that differ only in numeric parameters (cameras, detections, weights, segment
    dimensions, frame rate) share a key, so a batch of trials builds each solver once.
    """
    _forget_on_new_kernels()
    entry = _SOLVERS.get(key)
    if entry is None or entry[0] is not skeleton:
        t0 = time.perf_counter()
        solver = build()
        entry = (skeleton, CachedSolver(solver, time.perf_counter() - t0))
        _SOLVERS[key] = entry
    return entry[1]


_FUNCTIONS: dict[tuple, tuple[Skeleton, Any]] = {}


def cached_function(key: tuple, skeleton: Skeleton, build: Callable[[], Any]) -> Any:
    """The per-frame function(s) of structure ``key`` for ``skeleton``, built by ``build`` once.

    For the symbolic pieces several solvers share (e.g. the reprojection Hessian of the FTE
    and of the K-FTE, for every frame count): they depend on the model and the cameras' lens
    models only. :func:`clear_solver_cache` forgets them too, so a cold build is cold.
    """
    _forget_on_new_kernels()
    entry = _FUNCTIONS.get(key)
    if entry is None or entry[0] is not skeleton:
        entry = (skeleton, build())
        _FUNCTIONS[key] = entry
    return entry[1]


def _forget_on_new_kernels() -> None:
    """Clear the caches once a library compiled in the background is ready (see kernels)."""
    if newly_ready():
        clear_solver_cache()


def clear_solver_cache() -> None:
    """Forget every built solver and per-frame function (the next fit builds them again)."""
    _SOLVERS.clear()
    _FUNCTIONS.clear()

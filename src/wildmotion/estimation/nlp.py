"""NLP machinery shared by every trajectory optimisation: IPOPT settings, solver cache, threads."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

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


def combined_stats(stages: Sequence[SolveStats]) -> SolveStats:
    """Consecutive solves as one: the last one's status and objective, summed counts and times."""
    return replace(
        stages[-1],
        iterations=sum(st.iterations for st in stages),
        solve_time_s=sum(st.solve_time_s for st in stages),
        build_time_s=sum(st.build_time_s for st in stages),
    )


def ipopt_options(max_iter: int, tol: float, verbose: bool) -> dict[str, Any]:
    """The IPOPT settings of the project's NLPs (``nlpsol`` options): MUMPS, adaptive mu."""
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

    def solve(self, x0: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray, **bounds):
        """Solve from ``x0``; ``bounds`` may hold ``lbg`` and ``ubg``. Returns ``(x, stats)``."""
        t0 = time.perf_counter()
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
        return np.asarray(sol["x"]).ravel(), stats


_SOLVERS: dict[tuple, tuple[Skeleton, CachedSolver]] = {}


def cached_solver(key: tuple, skeleton: Skeleton, build: Callable[[], ca.Function]) -> CachedSolver:
    """The solver of problem structure ``key`` for ``skeleton``, built by ``build`` once.

    Problems that differ only in numeric parameters (cameras, detections, weights, segment
    dimensions, frame rate) share a key, so a batch of trials builds each solver once.
    """
    entry = _SOLVERS.get(key)
    if entry is None or entry[0] is not skeleton:
        t0 = time.perf_counter()
        solver = build()
        entry = (skeleton, CachedSolver(solver, time.perf_counter() - t0))
        _SOLVERS[key] = entry
    return entry[1]


def clear_solver_cache() -> None:
    """Forget every built solver (the next fit of each structure builds it again)."""
    _SOLVERS.clear()

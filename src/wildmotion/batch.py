"""Many trials: fit a list of trial folders into one output folder, resumably, in parallel.

:func:`fit_many` fits each trial into ``out/<trial>/estimate.nc`` (read, fit, write atomically
with :func:`wildmotion.api.fit_and_save`) and keeps ``out/summary.csv`` up to date. The trials
run one after another in this process (``workers=1``), in a pool of ``workers`` processes, or
on a Dask distributed cluster (``scheduler``: an address, or ``"local"`` for a local cluster
of ``workers`` processes; ``pip install "wildmotion[dask]"``).

The unit of work is one trial; a worker returns only its small :class:`TrialFit`, never a
dataset. Each worker process fits with one thread for the per-frame work
(:data:`WORKER_ENVIRONMENT`, set before the estimation modules are imported there) and keeps
its solvers and body models across the trials it is given, so a problem structure is built
once per worker. The fits are deterministic: the estimates are the same whichever way the
trials run.

This module imports nothing of the estimation stack when imported (workers import it first,
then set their thread count, then load the solvers).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import multiprocessing
import os
import pickle
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from wildmotion.errors import Interrupted, OutputError, WildmotionError
from wildmotion.io.files import atomic_write, check_output_folder, output_lock

if TYPE_CHECKING:
    import xarray as xr

    from wildmotion.api import Options
    from wildmotion.estimation.nlp import SolveProgress
    from wildmotion.model.skeleton import Skeleton
    from wildmotion.model.trial import Trial

log = logging.getLogger(__name__)

#: Environment of a worker process: one thread for the per-frame work and for BLAS/OpenMP
#: (the processes are the parallelism). Set before ``wildmotion.estimation.nlp`` is imported,
#: which reads ``WILDMOTION_THREADS`` once.
WORKER_ENVIRONMENT = {
    "WILDMOTION_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

#: The batch table of a run, beside the trials' folders (see :func:`write_summary`).
SUMMARY_FILE = "summary.csv"

#: Columns of :data:`SUMMARY_FILE`.
SUMMARY_COLUMNS = (
    "trial",
    "status",
    "error",
    "method",
    "frames",
    "cameras",
    "solver_status",
    "iterations",
    "build_time_s",
    "solve_time_s",
    "total_time_s",
    "median_px",
    "grf_rmse_z_N",
    "estimate",
)

#: How often (s) a pool worker checks that the process that started it still runs.
_PARENT_POLL_S = 0.25


@dataclass
class TrialFit:
    """The outcome of one trial of :func:`fit_many`.

    Attributes
    ----------
    name : str
        Trial name (its folder's name).
    estimate_path : pathlib.Path
        Where its estimate is (or would have been) written.
    error : str or None
        Why it failed; None where it was fitted or skipped.
    skipped : bool
        Whether an existing estimate of the same inputs was kept (see :func:`fit_many`).
    summary : dict
        For a fitted or kept trial: ``frames``, ``cameras``, ``solver_status``,
        ``iterations``, ``build_time_s``, ``solve_time_s``, ``total_time_s``, ``median_px``
        and ``mean_px`` (reprojection residuals of the detections the fit used), and for a
        kinetic estimate of a trial with force plates ``grf_rmse_z_N`` (RMSE of the vertical
        GRF against the plates, N).
    """

    name: str
    estimate_path: Path
    error: str | None = None
    skipped: bool = False
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether the trial has its estimate (fitted now, or kept from an earlier run)."""
        return self.error is None

    @property
    def status(self) -> str:
        """``"fitted"``, ``"skipped"`` (an up-to-date estimate kept) or ``"failed"``."""
        if self.error is not None:
            return "failed"
        return "skipped" if self.skipped else "fitted"


def estimate_summary(estimate: xr.Dataset) -> dict[str, Any]:
    """The figures of an estimate a batch table shows (see :class:`TrialFit`)."""
    from wildmotion.evaluation import reprojection_stats

    stats = reprojection_stats(
        estimate["reprojection_residual"].to_numpy(),
        estimate["likelihood"].to_numpy(),
        estimate.attrs["likelihood_threshold"],
        list(estimate["view"].values),
    ).loc["all"]
    return {
        "frames": int(estimate.sizes["frame"]),
        "cameras": int(estimate.sizes["view"]),
        "solver_status": estimate.attrs["solver_status"],
        "iterations": int(estimate.attrs["iterations"]),
        "build_time_s": float(estimate.attrs["build_time_s"]),
        "solve_time_s": float(estimate.attrs["solve_time_s"]),
        "total_time_s": float(estimate.attrs["total_time_s"]),
        "median_px": float(stats["median"]),
        "mean_px": float(stats["mean"]),
        "camera_median_px": dict(estimate.attrs.get("camera_median_px") or {}),
    }


def _grf_rmse(estimate: xr.Dataset, trial: Trial) -> float | None:
    """RMSE (N) of the estimate's vertical GRF against the trial's force plates, if both exist."""
    if "grf" not in estimate or trial.force_plates is None:
        return None
    from wildmotion.evaluation import align_grf, grf_errors

    try:
        est, meas = align_grf(estimate["grf"], trial.force_plates)
    except ValueError as err:  # plates of other frames or feet: no figure, not a failure
        log.warning("%s: no GRF RMSE against its force plates (%s)", trial.name, err)
        return None
    table = grf_errors(est.to_numpy(), meas.to_numpy(), trial.fps, list(est["foot"].values))
    return float(table.loc["all", "rmse_z_N"])


def _trial_summary(estimate: xr.Dataset, trial: Trial) -> dict[str, Any]:
    summary = estimate_summary(estimate)
    rmse = _grf_rmse(estimate, trial)
    if rmse is not None:
        summary["grf_rmse_z_N"] = rmse
    return summary


#: The variables of an estimate that a kept trial's summary reads (see :func:`_keep_existing`).
_SUMMARY_VARIABLES = ("reprojection_residual", "likelihood", "grf")


def _keep_existing(
    outcome: TrialFit, loaded: Trial, method: str, options: Options, subject: str | None
) -> None:
    """Keep the estimate at ``outcome.estimate_path`` if it was fitted from the same inputs.

    Only its attributes and the variables of its summary are read (a run that skips every
    trial reads little).
    """
    import xarray as xr

    from wildmotion.api import inputs_hash
    from wildmotion.io.estimate import decode_attrs

    path = outcome.estimate_path
    try:
        with xr.open_dataset(
            path, engine="h5netcdf", decode_times=False, decode_timedelta=False
        ) as opened:
            if opened.attrs.get("inputs_hash") != inputs_hash(loaded, method, options, subject):
                raise OutputError(
                    f"{path}: holds an estimate fitted from other inputs or settings; pass "
                    "--force (force=True) to refit it"
                )
            existing = opened[[v for v in _SUMMARY_VARIABLES if v in opened]].load()
            existing.attrs = decode_attrs(opened.attrs, str(path))
    except (OSError, KeyError) as err:
        raise OutputError(f"{path}: is not a readable estimate ({err}); pass --force") from None
    outcome.skipped = True
    outcome.summary = _trial_summary(existing, loaded)


def _fit_or_keep(
    outcome: TrialFit,
    trial: str | Path | Trial,
    method: str,
    options: Options | None,
    skeleton: Skeleton,
    subject: str | None,
    verbose: bool,
    force: bool,
    progress: Callable[[SolveProgress], None] | None,
    source_defaults: bool = False,
) -> None:
    """Fit one trial of :func:`fit_many` into ``outcome``, or keep its up-to-date estimate."""
    from wildmotion.api import fit_and_save, load_trial, with_source_defaults
    from wildmotion.model.trial import Trial

    loaded = trial if isinstance(trial, Trial) else load_trial(trial, skeleton)
    if source_defaults:
        options = with_source_defaults(loaded, method, options)
    path = outcome.estimate_path
    if path.is_file() and not force:
        _keep_existing(outcome, loaded, method, options, subject)
        return
    estimate = fit_and_save(
        loaded, path, method, options, skeleton, subject, verbose, force, progress
    )
    outcome.summary = _trial_summary(estimate, loaded)


def _trial_name(trial: str | Path | Trial) -> str:
    from wildmotion.model.trial import Trial

    return trial.name if isinstance(trial, Trial) else Path(trial).resolve().name


# --- files of a run: the summary table, and what a killed run leaves ------------------------


def summary_rows(outcomes: Sequence[TrialFit], method: str) -> list[dict[str, Any]]:
    """The rows of :data:`SUMMARY_FILE`: one per trial, the columns :data:`SUMMARY_COLUMNS`.

    ``status`` is ``fitted``, ``skipped`` or ``failed``; ``error`` is empty unless failed;
    the figures (frames, cameras, solver status, iterations, build / solve / total times in
    s, median reprojection residual in px and, for kinetic estimates of trials with force
    plates, the vertical GRF RMSE in N) are those of the estimate, empty where there is none.
    """
    rows = []
    for o in outcomes:
        s = o.summary
        row: dict[str, Any] = {
            "trial": o.name,
            "status": o.status,
            "error": o.error or "",
            "method": method,
            "estimate": str(o.estimate_path),
        }
        for key in ("frames", "cameras", "solver_status", "iterations"):
            row[key] = s.get(key, "")
        for key in ("build_time_s", "solve_time_s", "total_time_s", "median_px", "grf_rmse_z_N"):
            row[key] = repr(float(s[key])) if key in s else ""
        rows.append(row)
    return rows


def write_summary(path: str | Path, outcomes: Sequence[TrialFit], method: str) -> Path:
    """Write the batch table of ``outcomes`` (:func:`summary_rows`) as CSV, atomically."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(summary_rows(outcomes, method))
    text = buffer.getvalue()
    atomic_write(Path(path), lambda tmp: tmp.write_text(text, encoding="utf-8"))
    return Path(path)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _clear_leftovers(path: Path, probes: bool = False) -> None:
    """Remove what a killed run left beside output ``path``: its stale lock and temporary files.

    Only where no other running process holds the lock of ``path`` (see
    :func:`wildmotion.io.files.output_lock`): the temporary files of an atomic write
    (``.<stem>.<hex>.tmp<suffix>``, see :func:`wildmotion.io.files.atomic_write`), the lock
    unless this process holds it, and with ``probes`` the files of a write check (for the
    folders that only this run writes into, while it holds the lock of their summary).
    """
    folder = path.parent
    if not folder.is_dir():
        return
    lock = folder / f".{path.name}.lock"
    if lock.exists():
        try:
            pid = int(lock.read_text().strip() or "0")
        except (OSError, ValueError):
            pid = 0
        if pid != os.getpid():
            if pid > 0 and _process_alive(pid):
                return
            lock.unlink(missing_ok=True)
    for tmp in folder.glob(f".{path.stem}.*.tmp{path.suffix}"):
        tmp.unlink(missing_ok=True)
    if probes:  # the empty files of a write check (wildmotion.io.files), left by a kill
        for probe in folder.glob(".wildmotion-write-test-*"):
            probe.unlink(missing_ok=True)


# --- workers --------------------------------------------------------------------------------


def _watch_parent(parent: int) -> None:
    """Leave the process once ``parent`` (the run that started it) is gone (killed)."""
    while os.getppid() == parent:
        time.sleep(_PARENT_POLL_S)
    os._exit(1)  # an unfinished estimate is never written: nothing is left but a stale lock


def _stop(signum: int, frame: object) -> None:
    raise Interrupted(signum)


def worker_setup(parent: int | None = None, forked: bool = False) -> None:
    """Prepare a worker process: one thread per fit (:data:`WORKER_ENVIRONMENT`).

    In a spawned worker this runs before anything of the package is imported; a ``forked``
    one (:func:`_pool_context`), which has the run's modules, is set to one thread here and
    leaves the run's log handlers (its console) to the run, as a spawned one has none. With
    ``parent`` (the process id of the run that started this pool worker), the worker leaves
    as soon as that process is gone, so that a killed run leaves no fit running, and SIGTERM
    (the run stopping its workers) stops the fit as in the command: nothing unfinished is
    written and the output's lock is released.
    """
    os.environ.update(WORKER_ENVIRONMENT)
    nlp = sys.modules.get("wildmotion.estimation.nlp")
    if nlp is not None:
        nlp.use_threads(int(WORKER_ENVIRONMENT["WILDMOTION_THREADS"]))
    if forked:
        from threadpoolctl import threadpool_limits

        # The run's numerical libraries started their thread pools before the environment
        # above was set; the limit holds for the process's life (fit's own limit defers to the
        # environment, so it would not step in)
        threadpool_limits(limits=1)
        root = logging.getLogger()
        for handler in list(root.handlers):
            root.removeHandler(handler)
        root.setLevel(logging.WARNING)
    if parent is not None:
        signal.signal(signal.SIGTERM, _stop)
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


@dataclass
class _Task:
    """One trial for a worker, pickled by the run (so that it unpickles after the setup)."""

    index: int
    name: str
    trial: str | Trial
    model: tuple[str, bytes]
    estimate_path: Path
    has_model: bool  # a Trial given with its model (else fitted without, as serially)
    method: str
    options: Options | None
    subject: str | None
    verbose: bool
    force: bool
    source_defaults: bool


#: Body models a worker has unpickled, by digest: the same object for every trial of a model,
#: so that its solvers (cached per model object) are built once per worker.
_MODELS: dict[str, Skeleton] = {}

#: One fit at a time in a worker process (a Dask worker may run tasks on several threads).
_FIT_LOCK = threading.Lock()


def _model_ref(skeleton: Skeleton) -> tuple[str, bytes]:
    data = pickle.dumps(skeleton)
    return hashlib.sha256(data).hexdigest(), data


def _worker_model(ref: tuple[str, bytes]) -> Skeleton:
    digest, data = ref
    if digest not in _MODELS:
        _MODELS[digest] = pickle.loads(data)
    return _MODELS[digest]


def run_task(payload: bytes) -> TrialFit:
    """Fit one trial of a parallel :func:`fit_many` run in a worker (a pickled task).

    Sets the worker's thread count (:func:`worker_setup`) before unpickling the task, whose
    options load the estimation modules. Returns the trial's :class:`TrialFit`; an error of
    the trial is in it, not raised.
    """
    if "wildmotion.estimation.nlp" not in sys.modules:
        worker_setup()
    task: _Task = pickle.loads(payload)
    skeleton = _worker_model(task.model)
    trial = task.trial
    if not isinstance(trial, str):
        trial.model = skeleton if task.has_model else None
    outcome = TrialFit(task.name, task.estimate_path)
    with _FIT_LOCK:
        try:
            _fit_or_keep(
                outcome,
                trial,
                task.method,
                task.options,
                skeleton,
                task.subject,
                task.verbose,
                task.force,
                None,
                task.source_defaults,
            )
        except (WildmotionError, ValueError) as err:
            outcome.error = str(err)
        except Exception as err:  # noqa: BLE001 (a bug in one trial must not stop the others)
            outcome.error = f"{type(err).__name__}: {err}"
    return outcome


def _payload(index: int, trial: str | Path | Trial, batch: _Batch) -> bytes:
    """The pickled :class:`_Task` of trial ``index`` (a folder, or a trial without its model)."""
    from wildmotion.model.trial import Trial

    name, path = batch.names[index], batch.paths[index].absolute()  # workers' cwd may differ
    if not isinstance(trial, Trial):
        folder = str(Path(trial).resolve())
        return pickle.dumps(
            _Task(index, name, folder, _model_ref(batch.skeleton), path, True, **batch.settings)
        )
    model = trial.model
    trial.model = None  # sent apart: the worker keeps one object per model
    try:
        ref = _model_ref(model if model is not None else batch.skeleton)
        return pickle.dumps(
            _Task(index, name, trial, ref, path, model is not None, **batch.settings)
        )
    finally:
        trial.model = model


def _expected_cost(trial: str | Path | Trial) -> float:
    """Frames x cameras of a trial (from its metadata.json for a folder; 0 if unreadable)."""
    from wildmotion.model.trial import Trial

    if isinstance(trial, Trial):
        return float(trial.n_frames * trial.n_views)
    try:
        meta = json.loads((Path(trial) / "metadata.json").read_text(encoding="utf-8"))
        frames = meta.get("n_frames") or int(meta["end_frame"]) - int(meta["start_frame"]) + 1
        return float(frames) * len(meta.get("cameras") or [1])
    except (OSError, ValueError, KeyError, TypeError):
        return 0.0


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """``values`` in ``os.environ`` within the block (processes started there inherit them)."""
    before = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _run_in_pool(
    payloads: list[tuple[int, Any]],
    workers: int,
    done: Callable[[int, Any], None],
    task: Callable[[Any], Any] = run_task,
) -> None:
    """Run ``task(payload)`` in ``workers`` processes; ``done(index, result or error)``.

    ``task`` is :func:`run_task` (a trial); another picklable callable serves the tests.
    """
    from concurrent.futures import ProcessPoolExecutor, as_completed

    context = _pool_context()
    # The workers are started by the first submit and inherit the environment: a spawned
    # one's thread count is set before anything of the package is imported there (even the
    # parent's __main__), a forked one's by worker_setup.
    with _environment(WORKER_ENVIRONMENT):
        pool = ProcessPoolExecutor(
            max_workers=min(workers, len(payloads)),
            mp_context=context,
            initializer=worker_setup,
            initargs=(os.getpid(), context.get_start_method() == "fork"),
        )
        futures = {pool.submit(task, data): index for index, data in payloads}
    try:
        for future in as_completed(futures):
            try:
                result = future.result()
            except Exception as err:  # noqa: BLE001 (a worker that died: BrokenProcessPool)
                result = f"its worker process stopped unexpectedly ({type(err).__name__}: {err})"
            done(futures[future], result)
    except BaseException:
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()  # a fit stops at once; nothing unfinished is written
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _pool_context() -> multiprocessing.context.BaseContext:
    """How worker processes start: forked on Linux, spawned elsewhere.

    A forked worker starts with this process's modules loaded; a spawned one imports the
    package again (about 1.5 s on a 2-core machine, as long as a one-second FTE fit). Forking
    is unsafe on macOS (its system libraries) and absent on Windows, where workers are
    spawned.
    """
    method = "fork" if sys.platform.startswith("linux") else "spawn"
    return multiprocessing.get_context(method)


def dask_client(scheduler: str, workers: int = 1) -> Any:
    """A Dask distributed client: of the cluster at ``scheduler``, or of a new local one.

    ``scheduler`` ``"local"`` starts a :class:`distributed.LocalCluster` of ``workers``
    processes of one thread each (:data:`WORKER_ENVIRONMENT`), closed with the client.

    Raises
    ------
    WildmotionError
        If Dask distributed is not installed (``pip install "wildmotion[dask]"``) or the
        scheduler cannot be reached.
    """
    try:
        import distributed
    except ImportError:
        raise WildmotionError(
            'running on a Dask cluster needs Dask distributed: pip install "wildmotion[dask]"'
        ) from None
    if scheduler == "local":
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            env=dict(WORKER_ENVIRONMENT),
            silence_logs=logging.ERROR,
        )
        client = distributed.Client(cluster)
        client._wildmotion_cluster = cluster  # closed with the client (see _close_dask)
        return client
    try:
        return distributed.Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as err:
        raise WildmotionError(
            f"cannot reach the Dask scheduler at {scheduler!r} ({type(err).__name__}: {err}); "
            "start one with 'dask scheduler' and workers with 'dask worker ADDRESS', or pass "
            "--scheduler local"
        ) from None


def _close_dask(client: Any) -> None:
    cluster = getattr(client, "_wildmotion_cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def _run_on_dask(
    payloads: list[tuple[int, bytes]],
    client: Any,
    done: Callable[[int, TrialFit | str], None],
) -> None:
    """Run the tasks on the Dask cluster of ``client``; ``done(index, fit or error)`` each."""
    import uuid

    from distributed import as_completed

    run = uuid.uuid4().hex[:8]
    futures = {
        client.submit(run_task, data, key=f"wildmotion-fit-{run}-{index}", pure=False): index
        for index, data in payloads
    }
    try:
        for future in as_completed(list(futures)):
            try:
                result: TrialFit | str = future.result()
            except Exception as err:  # noqa: BLE001 (a worker that died: KilledWorker)
                result = f"its Dask task failed ({type(err).__name__}: {err})"
            done(futures[future], result)
    except BaseException:
        client.cancel(list(futures))
        raise


def fit_many(
    trials: Iterable[str | Path | Trial],
    out: str | Path,
    method: str = "fte",
    options: Options | None = None,
    model: str | Path | Skeleton = "cheetah",
    subject: str | None = None,
    verbose: bool = False,
    on_result: Callable[[TrialFit], None] | None = None,
    force: bool = False,
    progress: Callable[[SolveProgress], None] | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    source_defaults: bool = False,
) -> list[TrialFit]:
    """Fit several trials, writing ``out/<trial>/estimate.nc`` for each and ``out/summary.csv``.

    A trial that fails (bad input, no convergence) is reported in its :class:`TrialFit` and
    the others are still fitted. Trials of the same structure (frame count, camera models)
    share one solver, built once (once per worker process in parallel). The run can be
    resumed: a trial whose estimate exists and records the :func:`~wildmotion.api.inputs_hash`
    it would be fitted with now (trial files, model, method, options, subject, package
    version) is skipped (unless ``force``); one whose estimate was fitted from other inputs or
    settings is refitted only with ``force``, and is otherwise reported as failed. Each
    estimate is written atomically, so a run killed at any moment leaves only complete
    estimates; the next run removes what the killed one left (stale locks, temporary files)
    and fits the rest.

    ``out/summary.csv`` (:func:`write_summary`; one row per finished trial, in the order
    given) is rewritten atomically after every trial, so a killed run leaves the table of what
    it finished. The run holds a lock on it: two runs into one folder cannot both go on.

    Parameters
    ----------
    trials : iterable of str, pathlib.Path or Trial
        Trial folders or trials read by :func:`~wildmotion.api.load_trial`; their names must
        differ.
    out : str or pathlib.Path
        Output folder.
    method, options, subject, verbose
        As for :func:`~wildmotion.api.fit`.
    model : str, pathlib.Path or Skeleton
        Body model of the trials given as folders.
    on_result : callable, optional
        Called in this process with each trial's :class:`TrialFit` as soon as it is done (in
        the order they finish where the trials run in parallel).
    force : bool
        Refit every trial, replacing existing estimates.
    progress : callable, optional
        Called at every IPOPT iteration (see :func:`~wildmotion.api.fit`); only where the
        trials run in this process (``workers=1`` and no ``scheduler``), ignored otherwise.
    workers : int
        Trials fitted at once: 1 fits them here, one after another; more fits them in as many
        processes (forked on Linux, else spawned), each with one thread for the per-frame
        work. With ``scheduler="local"``, the local cluster's worker count.
    scheduler : str, optional
        A Dask distributed scheduler's address (``"tcp://host:8786"``) to run the trials on
        that cluster, or ``"local"`` to start a local cluster of ``workers`` processes.
        Needs ``pip install "wildmotion[dask]"``; the trial folders and ``out`` must be
        reachable at the same paths from the workers. Run the workers with one thread each
        (``dask worker ADDRESS --nthreads 1``): a worker process fits one trial at a time.
        Spawned worker processes (macOS, Windows, Dask's) import the caller's script: in a
        script, call ``fit_many`` with ``workers > 1`` under ``if __name__ == "__main__":``.
    source_defaults : bool
        Give each trial the likelihood threshold and keypoint-noise scale of its own kind of
        detections (:func:`~wildmotion.api.with_source_defaults`), the rest of ``options`` as
        given, for a study whose trials come from several pose tools. Without ``options`` every
        trial gets its own source's defaults anyway (as :func:`~wildmotion.api.fit` does).

    Returns
    -------
    list of TrialFit
        One per trial, in the order given.

    Raises
    ------
    ValueError
        If two trials share a name or ``workers`` < 1.
    OutputError
        If ``out`` cannot be written or another run is writing into it.
    WildmotionError
        If the scheduler cannot be reached or Dask is not installed (before any work).
    """
    from wildmotion.api import load_model, method_options

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a whole number >= 1, got {workers!r}")
    trials = list(trials)
    names = [_trial_name(t) for t in trials]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"trials share the names {twice}; fit them into separate folders")
    out = Path(out)
    batch = _Batch(
        names=names,
        out=out,
        paths=[out / name / "estimate.nc" for name in names],
        method=method,
        skeleton=load_model(model),
        settings={
            "method": method,
            "options": None if options is None else method_options(method, options),
            "subject": subject,
            "verbose": verbose,
            "force": force,
            "source_defaults": source_defaults,
        },
        on_result=on_result,
    )
    check_output_folder(out)
    client = None
    if scheduler is not None and scheduler != "local":
        client = dask_client(scheduler, workers)  # an unreachable scheduler: before any work
    try:
        with output_lock(out / SUMMARY_FILE):
            _clear_leftovers(out / SUMMARY_FILE, probes=True)
            for path in batch.paths:
                _clear_leftovers(path, probes=True)
            if workers == 1 and scheduler is None:
                batch.run_here(trials, progress)
            else:
                batch.run_parallel(trials, workers, scheduler, client)
            return batch.finished()
    finally:
        if client is not None:
            _close_dask(client)


@dataclass
class _Batch:
    """The trials of one :func:`fit_many` run: their outcomes and the summary table."""

    names: list[str]
    out: Path
    paths: list[Path]
    method: str
    skeleton: Skeleton
    settings: dict[str, Any]
    on_result: Callable[[TrialFit], None] | None
    outcomes: dict[int, TrialFit] = field(default_factory=dict)

    def finished(self) -> list[TrialFit]:
        """The outcomes so far, in the order the trials were given."""
        return [self.outcomes[i] for i in sorted(self.outcomes)]

    def finish(self, index: int, outcome: TrialFit) -> None:
        """Record a trial's outcome: rewrite the summary, tell ``on_result``."""
        self.outcomes[index] = outcome
        write_summary(self.out / SUMMARY_FILE, self.finished(), self.method)
        if self.on_result is not None:
            self.on_result(outcome)

    def _fit_or_keep(
        self,
        index: int,
        trial: str | Path | Trial,
        progress: Callable[[SolveProgress], None] | None,
    ) -> TrialFit:
        outcome = TrialFit(self.names[index], self.paths[index])
        s = self.settings
        try:
            _fit_or_keep(
                outcome,
                trial,
                s["method"],
                s["options"],
                self.skeleton,
                s["subject"],
                s["verbose"],
                s["force"],
                progress,
                s["source_defaults"],
            )
        except (WildmotionError, ValueError) as err:
            outcome.error = str(err)
        return outcome

    def run_here(
        self,
        trials: list[str | Path | Trial],
        progress: Callable[[SolveProgress], None] | None,
    ) -> None:
        """Fit the trials in this process, one after another."""
        for index, trial in enumerate(trials):
            self.finish(index, self._fit_or_keep(index, trial, progress))

    def run_parallel(
        self, trials: list[str | Path | Trial], workers: int, scheduler: str | None, client: Any
    ) -> None:
        """Fit the trials in worker processes, or on the Dask cluster of ``client``."""
        from wildmotion.api import load_trial, with_source_defaults
        from wildmotion.model.trial import Trial

        s = self.settings
        todo = []
        for index, trial in enumerate(trials):
            if not self.paths[index].is_file() or s["force"]:
                todo.append(index)
                continue
            outcome = TrialFit(self.names[index], self.paths[index])  # kept or refused here
            try:
                loaded = trial if isinstance(trial, Trial) else load_trial(trial, self.skeleton)
                options = s["options"]
                if s["source_defaults"]:
                    options = with_source_defaults(loaded, s["method"], options)
                _keep_existing(outcome, loaded, s["method"], options, s["subject"])
            except (WildmotionError, ValueError) as err:
                outcome.error = str(err)
            self.finish(index, outcome)
        if not todo:
            return
        todo.sort(key=lambda i: -_expected_cost(trials[i]))  # longest first: the best packing
        payloads = [(i, _payload(i, trials[i], self)) for i in todo]
        if scheduler is None:
            _run_in_pool(payloads, workers, self.done)
            return
        own = client is None
        client = client if client is not None else dask_client(scheduler, workers)
        try:
            _run_on_dask(payloads, client, self.done)
        finally:
            if own:
                _close_dask(client)

    def done(self, index: int, result: TrialFit | str) -> None:
        """A worker's result: its :class:`TrialFit`, or why the worker could not give one."""
        if isinstance(result, str):
            result = TrialFit(self.names[index], self.paths[index], error=result)
        result.estimate_path = self.paths[index]  # as given (the worker's is absolute)
        self.finish(index, result)

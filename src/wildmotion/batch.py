"""Many trials: fit a list of trial folders into one output folder, resumably."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import xarray as xr

from wildmotion.api import (
    Options,
    fit_and_save,
    inputs_hash,
    load_model,
    load_trial,
    method_options,
)
from wildmotion.errors import OutputError, WildmotionError
from wildmotion.estimation.nlp import SolveProgress
from wildmotion.io.estimate import read_estimate
from wildmotion.io.files import check_output_folder
from wildmotion.model.skeleton import Skeleton
from wildmotion.model.trial import Trial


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
        For a fitted trial: ``frames``, ``cameras``, ``solver_status``, ``iterations``,
        ``build_time_s``, ``total_time_s`` and ``median_px`` (median reprojection residual of
        the detections the fit used).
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
    }


def _fit_or_keep(
    outcome: TrialFit,
    trial: str | Path | Trial,
    method: str,
    options: Options,
    skeleton: Skeleton,
    subject: str | None,
    verbose: bool,
    force: bool,
    progress: Callable[[SolveProgress], None] | None,
) -> None:
    """Fit one trial of :func:`fit_many` into ``outcome``, or keep its up-to-date estimate."""
    loaded = trial if isinstance(trial, Trial) else load_trial(trial, skeleton)
    path = outcome.estimate_path
    if path.is_file() and not force:
        existing = read_estimate(path)
        if existing.attrs.get("inputs_hash") != inputs_hash(loaded, method, options, subject):
            raise OutputError(
                f"{path}: holds an estimate fitted from other inputs or settings; pass "
                "--force (force=True) to refit it"
            )
        outcome.skipped = True
        outcome.summary = estimate_summary(existing)
        return
    estimate = fit_and_save(
        loaded, path, method, options, skeleton, subject, verbose, force, progress
    )
    outcome.summary = estimate_summary(estimate)


def _trial_name(trial: str | Path | Trial) -> str:
    return trial.name if isinstance(trial, Trial) else Path(trial).resolve().name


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
) -> list[TrialFit]:
    """Fit several trials, one after another, writing ``out/<trial>/estimate.nc`` for each.

    A trial that fails (bad input, no convergence) is reported in its :class:`TrialFit` and
    the others are still fitted. Trials of the same structure (frame count, camera models)
    share one solver, built once. The run can be resumed: a trial whose estimate exists and
    records the :func:`inputs_hash` it would be fitted with now is skipped (unless
    ``force``); one whose estimate was fitted from other inputs or settings is refitted only
    with ``force``, and is otherwise reported as failed. Each estimate is written atomically,
    so a run killed at any moment leaves only complete estimates.

    Parameters
    ----------
    trials : iterable of str, pathlib.Path or Trial
        Trial folders or trials read by :func:`load_trial`; their names must differ.
    out : str or pathlib.Path
        Output folder.
    method, options, subject, verbose
        As for :func:`fit`.
    model : str, pathlib.Path or Skeleton
        Body model of the trials given as folders.
    on_result : callable, optional
        Called with each trial's :class:`TrialFit` as soon as it is done (progress).
    force : bool
        Refit every trial, replacing existing estimates.
    progress : callable, optional
        Called at every IPOPT iteration (see :func:`fit`).

    Returns
    -------
    list of TrialFit
        One per trial, in the order given.
    """
    trials = list(trials)
    names = [_trial_name(t) for t in trials]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"trials share the names {twice}; fit them into separate folders")
    options = method_options(method, options)
    skeleton = load_model(model)
    outcomes = []
    check_output_folder(Path(out))
    for trial, name in zip(trials, names, strict=True):
        outcome = TrialFit(name, Path(out) / name / "estimate.nc")
        try:
            _fit_or_keep(
                outcome, trial, method, options, skeleton, subject, verbose, force, progress
            )
        except (WildmotionError, ValueError) as err:
            outcome.error = str(err)
        outcomes.append(outcome)
        if on_result is not None:
            on_result(outcome)
    return outcomes

"""The ``wildmotion`` command line."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from wildmotion.cli.terminal import MARKUP_MODE, bold, console, error_text, fail, setup_logging
from wildmotion.errors import Interrupted, WildmotionError

if TYPE_CHECKING:
    from wildmotion.synthetic.demo import DemoProgress, KineticDemoResult
    from wildmotion.viz.overlay import OverlayProgress

app = typer.Typer(
    help="wildmotion: 3D kinematics, joint torques and ground reaction forces of animals from "
    "multi-camera 2D keypoints.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=MARKUP_MODE,
)


def _mount_calibration() -> None:
    from wildmotion.cli.calibrate import calibrate_app

    app.add_typer(calibrate_app, name="calibrate")


_mount_calibration()


def _mount_model() -> None:
    from wildmotion.cli.model import model_app

    app.add_typer(model_app, name="model")


_mount_model()


def _mount_prior() -> None:
    from wildmotion.cli.prior import prior_app

    app.add_typer(prior_app, name="prior")


_mount_prior()


def _parse_named_values(items: list[str] | None, form: str) -> dict[str, float] | None:
    """``NAME=VALUE`` options as a dict (``form`` names them in the error, e.g. CAMERA=WEIGHT)."""
    if not items:
        return None
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            out[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise typer.BadParameter(f"expected {form}, got {item!r}")
    return out


def _summary_table(name: str, method: str, summary: dict) -> Table:
    """One fitted trial: size, solver, times and reprojection residuals."""
    table = Table(title=f"{name}: {method}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("frames x cameras", f"{summary['frames']} x {summary['cameras']}"),
        ("solver status", f"{summary['solver_status']} ({summary['iterations']} iterations)"),
        (
            "build / solve / total (s)",
            f"{summary['build_time_s']:.1f} / {summary['solve_time_s']:.1f} / "
            f"{summary['total_time_s']:.1f}",
        ),
        ("median reprojection (px)", f"{summary['median_px']:.2f}"),
        ("mean reprojection (px)", f"{summary['mean_px']:.2f}"),
    ]
    for k, v in rows:
        table.add_row(k, v)
    return table


def _batch_table(outcomes: list, method: str) -> Table:
    """One row per trial of a several-trial fit: size, solver, times, median reprojection."""
    done = sum(o.ok for o in outcomes)
    table = Table(title=f"{method}: {done} of {len(outcomes)} trials fitted")
    table.add_column("trial", no_wrap=True)
    for column in ("frames", "cams", "iter", "build s", "total s", "median px"):
        table.add_column(column, justify="right")
    for o in outcomes:
        if not o.ok:
            table.add_row(o.name, "[red]failed[/]", "", "", "", "", "")
            continue
        s = o.summary
        table.add_row(
            o.name,
            str(s["frames"]),
            str(s["cameras"]),
            str(s["iterations"]),
            f"{s['build_time_s']:.1f}",
            f"{s['total_time_s']:.1f}",
            f"{s['median_px']:.2f}",
        )
    return table


def _camera_line(summary: dict) -> str:
    """The per-camera median residuals of a fit's summary, on one line."""
    medians = summary.get("camera_median_px") or {}
    return "median residual per camera: " + ", ".join(
        f"{camera} {px:.1f} px" for camera, px in medians.items()
    )


@app.command()
def fit(
    trials: Annotated[
        list[Path],
        typer.Argument(
            help="Trial folder(s) (metadata.json; pose_2d/ with one DeepLabCut .h5/.csv or "
            "SLEAP .slp/.analysis.h5 file per camera; calibration/).",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="Output folder: OUT/estimate.nc for one trial, OUT/<trial>/estimate.nc for "
            "several.",
        ),
    ],
    method: Annotated[
        str,
        typer.Option(
            help="Estimator: 'fte' (kinematic full-trajectory estimation), 'kfte-sinusoidal' "
            "(joint torques and GRF with the half-sine GRF prior), 'kfte-freeform' (no GRF "
            "profile assumed), 'kfte-learned' (a GRF prior learned from force plates) or "
            "'kfte-measured' (the force plates' GRF as inputs: torques from measured forces)."
        ),
    ] = "fte",
    model: Annotated[
        str, typer.Option(help="Body model: preset name or .toml/.yaml file.")
    ] = "cheetah",
    subject: Annotated[
        str | None,
        typer.Option(
            help="Subject parameters (default: from metadata; 'default' for the generic animal)."
        ),
    ] = None,
    likelihood_threshold: Annotated[
        float | None,
        typer.Option(
            help="Ignore detections with likelihood at or below this (default: that of each "
            "trial's pose files' kind, with its keypoint-noise scale: 0.5 for DeepLabCut, SLEAP "
            "and Lightning Pose, 0.3 for OpenPose-style JSON)."
        ),
    ] = None,
    camera_weight: Annotated[
        list[str] | None, typer.Option(help="Per-camera weight, CAMERA=WEIGHT (repeatable).")
    ] = None,
    max_iter: Annotated[int, typer.Option(help="IPOPT iteration limit.")] = 1000,
    window: Annotated[
        int,
        typer.Option(
            help="Trials longer than this many frames are fitted in overlapping windows of "
            "this length, joined without seams (time and memory linear in the length)."
        ),
    ] = 400,
    window_overlap: Annotated[int, typer.Option(help="Frames neighbouring windows share.")] = 50,
    uncertainty: Annotated[
        bool,
        typer.Option(
            help="Also estimate the standard deviation of every variable (<variable>_sd; a "
            "Laplace approximation at the optimum)."
        ),
    ] = True,
    friction: Annotated[
        float, typer.Option(help="K-FTE: friction coefficient of the GRF pyramid.")
    ] = 1.3,
    peak_grf: Annotated[
        list[str] | None,
        typer.Option(
            help="kfte-sinusoidal: peak vertical GRF of a foot's profile in body weights, "
            "FOOT=BW (repeatable), in place of the cheetah speed regression (e.g. for another "
            "animal)."
        ),
    ] = None,
    grf_prior: Annotated[
        Path | None,
        typer.Option(
            help="kfte-learned: GRF prior file ('wildmotion prior learn'); default the "
            "package's, learned from the shared cheetah force plates."
        ),
    ] = None,
    grf_prior_weight: Annotated[
        float, typer.Option(help="kfte-learned: multiplier of the prior's Mahalanobis cost.")
    ] = 1e4,
    force_plates: Annotated[
        Path | None,
        typer.Option(
            help="kfte-measured: force-plate table (<foot>_Fx_N, _Fy_N, _Fz_N per camera-1 "
            "frame); default the trial's force_plates/grf.csv."
        ),
    ] = None,
    refine_contacts: Annotated[
        bool,
        typer.Option(
            help="K-FTE of a trial without contact windows: let a first freeform K-FTE place "
            "the touchdowns and lift-offs of the windows detected from the motion."
        ),
    ] = False,
    overwrite: Annotated[
        bool, typer.Option(help="One trial: replace an existing OUT/estimate.nc.")
    ] = False,
    force: Annotated[
        bool,
        typer.Option(
            help="Several trials: refit every trial (by default a trial whose estimate exists "
            "and was fitted from the same inputs and settings is skipped, so that a stopped "
            "run goes on where it stopped)."
        ),
    ] = False,
    verbose: Annotated[
        bool,
        typer.Option(
            "--verbose", "-v", help="Show progress and the solver log, one line per iteration."
        ),
    ] = False,
    workers: Annotated[
        int,
        typer.Option(
            help="Several trials: fit this many at once, each in its own process with one "
            "thread (with --scheduler local: the local Dask cluster's workers).",
            show_default=True,
        ),
    ] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option(
            help="Several trials: run them on the Dask cluster of this scheduler "
            "(tcp://HOST:8786; workers started with 'dask worker ADDRESS --nthreads 1'), or "
            "'local' to start a local cluster of --workers processes. Needs "
            'pip install "wildmotion[dask]".'
        ),
    ] = None,
) -> None:
    """Fit one or more trials and write OUT/estimate.nc (OUT/<trial>/estimate.nc for several).

    K-FTE methods use the contact windows of metadata.json ('contacts').
    Without them, they are found in the kinematic FTE's motion (each foot low and still,
    against the trial's own scales).
    Trials of the same structure (frame count, camera models) share one solver, built once;
    a trial that fails is reported and the others are still fitted. Several trials also
    write OUT/summary.csv (one row per trial: status, error, iterations, times, median
    residual, GRF RMSE against force plates), updated after each trial; a stopped run is
    resumed by running it again.
    """
    setup_logging(verbose)
    import wildmotion as wm

    if workers < 1:
        fail(ValueError(f"--workers must be 1 or more, got {workers}"))

    try:
        try:  # the defaults of the pose files' kind
            source = wm.source_options(trials[0], "fte")
        except WildmotionError:  # the fit reports what is wrong with the trial
            source = wm.FteOptions()
        options = wm.FteOptions(
            likelihood_threshold=source.likelihood_threshold
            if likelihood_threshold is None
            else likelihood_threshold,
            sigma_scale=source.sigma_scale,
            camera_weights=_parse_named_values(camera_weight, "CAMERA=WEIGHT"),
            max_iter=max_iter,
            window_frames=window,
            window_overlap=window_overlap,
            uncertainty=uncertainty,
        )
        if method.startswith("kfte"):
            options = wm.KfteOptions(
                fte=options,
                friction=friction,
                peak_grf_bw=_parse_named_values(peak_grf, "FOOT=BW"),
                grf_prior_file=None if grf_prior is None else str(grf_prior),
                grf_prior_weight=grf_prior_weight,
                refine_contacts=refine_contacts,
                force_plates=None if force_plates is None else str(force_plates),
            )
        skeleton = wm.load_model(model)
    except (WildmotionError, ValueError) as err:
        fail(err)
    if len(trials) == 1:
        path = out / "estimate.nc"
        try:
            with _FitProgress([trials[0].name], method, verbose) as shown:
                ds = wm.fit_and_save(
                    trials[0],
                    path,
                    method,
                    options,
                    skeleton,
                    subject,
                    verbose,
                    overwrite,
                    progress=shown.iteration,
                )
        except (WildmotionError, ValueError) as err:
            fail(err)
        summary = wm.estimate_summary(ds)
        console.print(_summary_table(ds.attrs["trial"], method, summary))
        console.print(_camera_line(summary))
        console.print(f"wrote {bold(path)}")
        return

    def show(outcome) -> None:
        if outcome.skipped:
            console.print(f"{outcome.name}: up to date, kept {bold(outcome.estimate_path)}")
        elif outcome.ok:
            console.print(_summary_table(outcome.name, method, outcome.summary))
            console.print(_camera_line(outcome.summary))
            console.print(f"wrote {bold(outcome.estimate_path)}")
        else:
            console.print(error_text(outcome.error))
        shown.trial_done()

    parallel = workers > 1 or scheduler is not None
    where = None
    if parallel:
        where = f"{workers} worker" + ("s" if workers > 1 else "")
        if scheduler not in (None, "local"):
            where = f"Dask at {scheduler}"
    try:
        with _FitProgress([t.name for t in trials], method, verbose, where) as shown:
            outcomes = wm.fit_many(
                trials,
                out,
                method,
                options,
                skeleton,
                subject,
                verbose,
                show,
                force,
                progress=shown.iteration,
                workers=workers,
                scheduler=scheduler,
                source_defaults=likelihood_threshold is None,
            )
    except (WildmotionError, ValueError) as err:
        fail(err)
    console.print(_batch_table(outcomes, method))
    console.print(f"wrote {bold(out / 'summary.csv')}")
    failed = [o.name for o in outcomes if not o.ok]
    if failed:
        console.print(
            f"[bold red]{len(failed)} of {len(trials)} trials failed:[/] {', '.join(failed)}"
        )
        raise typer.Exit(1)


class _FitProgress:
    """The live line of a fit: trial, stage, IPOPT iteration and objective, elapsed time.

    Over several trials it is a progress bar with the trials done and the time expected for
    the rest; trials fitted in parallel (``where``: the workers) show no iterations. With
    ``verbose`` (IPOPT's own log on the console) it shows nothing.
    """

    def __init__(
        self, names: list[str], method: str, verbose: bool, where: str | None = None
    ) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            SpinnerColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.names, self.method, self.verbose, self.done = names, method, verbose, 0
        self.where = where
        columns = [SpinnerColumn(), TextColumn("{task.description}")]
        if len(names) > 1:
            columns += [BarColumn(), MofNCompleteColumn(), TimeRemainingColumn()]
        self.bar = Progress(*columns, TimeElapsedColumn(), console=console, transient=True)
        self.task = self.bar.add_task(self._text("starting"), total=len(names))

    def _text(self, state: str) -> str:
        if self.where is not None:
            return escape(f"{self.method} on {self.where}")
        trial = self.names[min(self.done, len(self.names) - 1)]
        return escape(f"{trial} ({self.method}): {state}")

    def __enter__(self) -> _FitProgress:
        if not self.verbose:
            self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.stop()

    def iteration(self, step) -> None:
        """Show one IPOPT iteration (a ``SolveProgress``)."""
        state = f"{step.stage}, iteration {step.iteration}, objective {step.objective:.4g}"
        self.bar.update(self.task, description=self._text(state))

    def trial_done(self) -> None:
        """Count a trial of a batch as done."""
        self.done += 1
        self.bar.update(self.task, advance=1, description=self._text("starting"))


@app.command()
def evaluate(
    estimate: Annotated[Path, typer.Argument(help="An estimate.nc written by 'wildmotion fit'.")],
    reference: Annotated[
        Path | None,
        typer.Option(help="Reference estimate (.nc) or reference solution (.npz) for MPE/MPJPE."),
    ] = None,
    labels: Annotated[
        Path | None,
        typer.Option(
            help="Folder of hand-labelled 2D keypoints for PCK (DeepLabCut or SLEAP files "
            "named after the cameras, rows = each camera's video frames, synchronised with "
            "the trial's cam_sync offsets as the pose files are)."
        ),
    ] = None,
    force_plates: Annotated[
        Path | None,
        typer.Option(
            help="Force-plate table (force_plates/grf.csv) for GRF RMSE, % of peak and impulse."
        ),
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write the metrics as JSON.")
    ] = None,
    force: Annotated[
        bool,
        typer.Option(
            help="Compare even with a reference or force plates that seem to belong to another "
            "trial (another name, few shared frames, keypoints metres apart, unknown feet)."
        ),
    ] = False,
) -> None:
    """Evaluate an estimate: reprojection, PCK, MPE/MPJPE and GRF against force plates.

    Reprojection statistics per camera always; PCK with --labels; MPE/MPJPE with --reference;
    GRF RMSE, % of peak and impulse with --force-plates.
    """
    import wildmotion as wm

    try:
        report = wm.evaluate(estimate, reference, labels, force_plates, force)
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    from wildmotion.cli.tables import print_evaluation

    print_evaluation(console, report)
    if json_out is not None:
        from wildmotion.io.estimate import write_json

        write_json(report.to_dict(), json_out)
        console.print(f"wrote {bold(json_out)}")


@app.command("check-cameras")
def check_cameras(
    trial: Annotated[Path, typer.Argument(help="A trial folder (as for 'wildmotion fit').")],
    method: Annotated[
        str, typer.Option(help="Estimator: 'fte', 'kfte-sinusoidal' or 'kfte-freeform'.")
    ] = "fte",
    model: Annotated[
        str, typer.Option(help="Body model: preset name or .toml/.yaml file.")
    ] = "cheetah",
    subject: Annotated[
        str | None, typer.Option(help="Subject parameters (default: from metadata).")
    ] = None,
    likelihood_threshold: Annotated[
        float,
        typer.Option(help="Fit and compare only detections with likelihood above this."),
    ] = 0.5,
    camera: Annotated[
        list[str] | None,
        typer.Option(help="Leave out only this camera (repeatable; default: each in turn)."),
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write the table as JSON.")
    ] = None,
    measure_lengths: Annotated[
        bool,
        typer.Option(
            help="Fit the other cameras with link lengths measured on them, not the subject's."
        ),
    ] = False,
) -> None:
    """How well the fit predicts a camera it was not given: each camera left out in turn.

    For each camera, the trial is fitted with the other cameras, the fitted keypoints are
    projected into the camera left out and compared with its detections (likelihood above the
    threshold). Prints per camera the detections compared and the median, mean and 90th
    percentile error (px), the median over the cameras, and the camera predicted worst.
    With --measure-lengths each fit uses the lengths measured on its own cameras (as 'model
    init' measures them): whether this trial's own lengths predict its cameras better.
    """
    import wildmotion as wm

    try:
        options = wm.FteOptions(likelihood_threshold=likelihood_threshold)
        if method.startswith("kfte"):
            options = wm.KfteOptions(fte=options)
        loaded = wm.load_trial(trial, model)
        with _CameraProgress() as shown:
            table = wm.left_out_camera(
                loaded, method, options, camera, subject, shown, measure_lengths
            )
    except (WildmotionError, ValueError) as err:
        fail(err)
    shown_table = Table(title=f"{loaded.name}: {method}, each camera left out")
    for column in ("camera", "detections", "median px", "mean px", "p90 px", ""):
        shown_table.add_column(column, justify="left" if column in ("camera", "") else "right")
    for name, row in table.iterrows():
        shown_table.add_row(
            str(name),
            str(int(row["n"])),
            *(f"{row[c]:.1f}" for c in ("median_px", "mean_px", "p90_px")),
            "worst" if row["worst"] else "",
        )
    console.print(shown_table)
    console.print(f"median over the cameras: {table.attrs['median_px']:.1f} px")
    if json_out is not None:
        from wildmotion.io.estimate import write_json
        from wildmotion.left_out import left_out_record

        write_json({"trial": loaded.name, "method": method, **left_out_record(table)}, json_out)
        console.print(f"wrote {bold(json_out)}")


class _CountProgress:
    """A transient progress bar over a count (``at.done`` of ``at.total``), one task."""

    def __init__(self, label: str) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=True,
        )
        self.task = self.bar.add_task(label, total=None)

    def __enter__(self) -> _CountProgress:
        self.bar.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bar.stop()

    def show(self, done: int, total: int, description: str) -> None:
        self.bar.update(self.task, completed=done, total=total, description=escape(description))


class _CameraProgress(_CountProgress):
    """A progress bar over the cameras of a left-out-camera check."""

    def __init__(self) -> None:
        super().__init__("cameras")

    def __call__(self, at) -> None:
        """Show a ``LeftOutProgress``: cameras done of those to leave out."""
        self.show(at.done, at.total, f"fitting without {at.camera}")


@app.command()
def demo(
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Output folder (default: a new temporary folder, kept; its path is printed).",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed of the synthetic trials.")] = 0,
    kinetics: Annotated[
        bool,
        typer.Option(
            help="Also simulate a gallop with true joint torques and GRF and check both K-FTE "
            "methods against it (about 3 min more on 2 cores)."
        ),
    ] = True,
    sim_fps: Annotated[
        float,
        typer.Option(
            help="Rate (Hz) of the predictive simulation of the kinetic truth; a multiple of "
            "the 200 Hz cameras (200 is faster, coarser)."
        ),
    ] = 1000.0,
) -> None:
    """Run the embedded example: synthetic gallops -> fit -> accuracy against the known truth.

    The kinematic part fits the FTE to a synthetic gallop seen by 4 virtual cameras; the
    kinetic part fits both K-FTE methods to a physically consistent gallop and prints their
    GRF, torque and position errors.
    """
    setup_logging(False)
    from wildmotion.synthetic.demo import demo_folder, run_demo, run_kinetic_demo

    out = demo_folder(out)
    console.print(f"writing to {bold(out)}")
    with _DemoProgress() as shown:
        result = run_demo(out, seed=seed, progress=shown)
    report, t = result.report, result.timings
    table = Table(title="wildmotion demo: synthetic cheetah gallop, 4 cameras, 50 frames at 200 Hz")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("detections", "3 px noise, 5% gross outliers (likelihood 1), 10% missing"),
        ("MPE against the truth (mm)", f"{report.mpe_mm:.1f}"),
        ("MPJPE against the truth (mm)", f"{report.mpjpe_mm:.1f}"),
        ("median reprojection (px)", f"{report.reprojection.loc['all', 'median']:.2f}"),
        (
            "solver",
            f"{result.estimate.attrs['solver_status']} "
            f"({result.estimate.attrs['iterations']} iterations)",
        ),
        (
            "build / solve / fit total (s)",
            f"{t['build_s']:.1f} / {t['solve_s']:.1f} / {t['fit_s']:.1f}",
        ),
    ]
    for k, v in rows:
        table.add_row(k, v)
    console.print(table)
    console.print(
        f"trial folder: {bold(result.trial_folder)}, estimate: {bold(result.estimate_path)}"
    )
    if not kinetics:
        return
    with _DemoProgress() as shown:
        kin = run_kinetic_demo(out, seed=seed, sim_fps=sim_fps, progress=shown)
    _print_kinetic_demo(kin, sim_fps)


class _DemoProgress:
    """The demo's stages, one line each: number, elapsed and expected time, what it does.

    The running stage's line also shows IPOPT's iteration; finished lines keep their time.
    """

    def __init__(self) -> None:
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
        from rich.table import Column

        def fixed() -> Column:  # never squeezed: the description wraps instead
            return Column(no_wrap=True)

        self.bar = Progress(
            SpinnerColumn(finished_text="[green]done[/]", table_column=fixed()),
            TextColumn("{task.fields[number]}", table_column=fixed()),
            TimeElapsedColumn(table_column=fixed()),
            TextColumn("{task.fields[expected]}", table_column=fixed()),
            TextColumn("{task.description}", table_column=Column()),
            TextColumn("{task.fields[note]}", table_column=fixed()),
            console=console,
        )
        self.task: int | None = None

    def __enter__(self) -> _DemoProgress:
        self.bar.start()
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self._finish()
        self.bar.stop()

    def _finish(self) -> None:
        if self.task is not None:
            self.bar.update(self.task, completed=1, note="")

    def __call__(self, at: DemoProgress) -> None:
        """Show a ``DemoProgress``: a new line as a stage starts, else its IPOPT iteration."""
        if at.solve is None:
            self._finish()
            self.task = self.bar.add_task(
                escape(at.stage),
                total=1,
                number=f"{at.number}/{at.total}",
                expected=f"(about {max(at.expected_s, 1):.0f} s)",
                note="",
            )
        elif self.task is not None:
            note = f"{at.solve.stage}, iteration {at.solve.iteration}"
            self.bar.update(self.task, note=escape(note))


def _print_kinetic_demo(kin: KineticDemoResult, sim_fps: float) -> None:
    methods = list(kin.errors)
    table = Table(
        title=f"wildmotion demo, kinetics: gallop simulated at {sim_fps:g} Hz "
        f"({kin.timings['generate_s']:.0f} s), 4 cameras at 200 Hz, errors against the truth"
    )
    table.add_column("quantity")
    for method in methods:
        table.add_column(method, justify="right")
    rows = [
        ("vertical GRF RMSE (% of peak)", "grf_z_rmse_pct_peak", "{:.1f}"),
        ("GRF RMSE, all components (% of peak)", "grf_rmse_pct_peak", "{:.1f}"),
        ("vertical impulse, estimate / truth", "vertical_impulse_ratio", "{:.2f}"),
        ("shoulder/hip torque RMSE (% of peak)", "torque_rmse_pct_shoulder_hip", "{:.1f}"),
        ("knee torque RMSE (% of peak)", "torque_rmse_pct_knee", "{:.1f}"),
        ("ankle torque RMSE (% of peak)", "torque_rmse_pct_ankle", "{:.1f}"),
        ("MPE against the truth (mm)", "mpe_mm", "{:.1f}"),
    ]
    for label, key, fmt in rows:
        table.add_row(label, *[fmt.format(kin.errors[m][key]) for m in methods])
    table.add_row("fit total (s)", *[f"{kin.timings[f'fit_s_{m}']:.1f}" for m in methods])
    console.print(table)
    paths = ", ".join(str(p) for p in kin.estimate_paths.values())
    console.print(f"kinetic trial folder: {bold(kin.trial_folder)}, estimates: {bold(paths)}")
    figures = ", ".join(str(p) for p in kin.report_dirs.values())
    console.print(f"figures against the truth (GRF, joint torques): {bold(figures)}")
    exports = ", ".join(str(p) for p in kin.export_dirs.values())
    console.print(f"files for OpenSim, C3D readers and Anipose: {bold(exports)}")


@app.command()
def report(
    estimate: Annotated[Path, typer.Argument(help="An estimate.nc written by 'wildmotion fit'.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the figures.")],
    force_plates: Annotated[
        Path | None,
        typer.Option(
            help="Force-plate table to draw with the estimated GRF (grf.csv). Default: the "
            "fitted trial's force_plates/grf.csv, where it has one; for a synthetic trial its "
            "true GRF and torques (truth/kinetics.npz)."
        ),
    ] = None,
    frame: Annotated[
        int | None, typer.Option(help="Frame (camera-1 video frame) of the reprojection figure.")
    ] = None,
) -> None:
    """Draw the figures of an estimate as PNG and PDF.

    GRF per foot (with the force plates, or a synthetic trial's truth), total vertical GRF /
    body weight, joint angles and torques over stance, skeleton reprojection and reprojection
    errors per camera.
    """
    import wildmotion as wm

    try:
        ds = wm.open_estimate(estimate)
        if force_plates is None and "grf" in ds:
            found = wm.fitted_trial_data(ds)
            if found.force_plate_file is not None:
                console.print(f"force plates: {bold(found.force_plate_file)} (the fitted trial's)")
            elif found.kinetic_truth_file is not None:
                console.print(f"kinetic truth: {bold(found.kinetic_truth_file)}")
        with console.status("drawing figures", spinner="dots"):
            paths = wm.report(ds, out, force_plates=force_plates, frame=frame)
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    for path in paths:
        console.print(f"wrote {bold(path)}")


@app.command()
def export(
    estimate: Annotated[Path, typer.Argument(help="An estimate.nc written by 'wildmotion fit'.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the exported files.")],
    overwrite: Annotated[
        bool, typer.Option(help="Replace an earlier export in OUT (the whole set).")
    ] = False,
    formats: Annotated[
        list[str] | None,
        typer.Option(
            "--format",
            "-f",
            metavar="FORMAT",
            help="Format(s) to write (repeatable): opensim, c3d, anipose, csv, reprojection, "
            "nwb (needs pip install \"wildmotion\\[nwb]\"), movement; 'default' (the first "
            "five) or 'all'. Default: default.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Export an estimate for OpenSim, Pose2Sim, Anipose, movement, NWB and spreadsheets.

    Markers: markers.trc (OpenSim, y up), markers.c3d (mm, z up), points3d.csv (Anipose, z up).
    Joint angles: joint_angles.mot (deg). One row per frame of everything: estimate.csv.
    K-FTE estimates: joint_torques.sto (N m), grf.mot (OpenSim external loads, y up).
    The markers projected into each camera: reprojection/<camera>.csv (DeepLabCut CSV).
    --format nwb: estimate.nwb (NWB, ndx-pose); --format movement: movement_poses.nc.
    """
    import wildmotion as wm

    try:
        paths = wm.export(estimate, out, overwrite, formats=formats)
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    for path in paths:
        console.print(f"wrote {bold(path)}")


def _parse_videos(items: list[str]) -> dict[str, Path]:
    """``CAMERA=FILE`` options as a dict."""
    out: dict[str, Path] = {}
    for item in items:
        name, sep, file = item.partition("=")
        if not sep or not name or not file:
            raise typer.BadParameter(f"expected CAMERA=FILE, got {item!r}")
        out[name] = Path(file)
    return out


@app.command()
def overlay(
    trial: Annotated[Path, typer.Argument(help="The fitted trial folder.")],
    estimate: Annotated[Path, typer.Argument(help="Its estimate.nc ('wildmotion fit').")],
    video: Annotated[
        list[str],
        typer.Option(
            metavar="CAMERA=FILE",
            help="A camera's video, CAMERA=FILE (repeatable; any of the estimate's cameras).",
            show_default=False,
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the overlay videos.")],
    overwrite: Annotated[bool, typer.Option(help="Replace overlays already in OUT.")] = False,
    codec: Annotated[str, typer.Option(help="Video codec: mp4v (.mp4) or MJPG (.avi).")] = "mp4v",
    residual_px: Annotated[
        float, typer.Option(help="Reprojection residual (px) drawn fully red.")
    ] = 20.0,
) -> None:
    """Draw the reprojected skeleton and the detections on each camera's video.

    Writes OUT/<camera>_overlay.mp4 per video: the model's stick figure projected with the
    estimate's calibration, the detections coloured by residual (green small, red large; grey
    rings: not used) and a legend, on the frames the estimate covers (the trial's sync
    offsets applied: video frame = camera-1 frame - offset); other frames are copied
    unchanged.
    """
    import wildmotion as wm

    videos = _parse_videos(video)
    try:
        with _OverlayProgress() as shown:
            paths = wm.overlay(
                trial,
                estimate,
                videos,
                out,
                progress=shown,
                overwrite=overwrite,
                codec=codec,
                residual_px=residual_px,
            )
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    for path in paths:
        console.print(f"wrote {bold(path)}")


@app.command()
def view(
    estimate: Annotated[Path, typer.Argument(help="An estimate.nc written by 'wildmotion fit'.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The HTML file to write.")],
) -> None:
    """Write a 3D viewer of an estimate: one self-contained HTML file to open in a browser.

    It plays the skeleton over the ground with the cameras and, for K-FTE estimates, the
    ground reaction forces as arrows (with their +-2 sd box where the estimate has grf_sd):
    play / pause, a frame slider, the playback speed, drag to orbit, wheel to zoom, and a click
    on a keypoint, joint or foot shows its values. It needs no network to open.
    """
    import wildmotion as wm

    try:
        path = wm.view(estimate, out)
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    console.print(f"wrote {bold(path)}")


class _OverlayProgress(_CountProgress):
    """A progress bar over the video frames of an overlay, all cameras together."""

    def __init__(self) -> None:
        super().__init__("overlay")

    def __call__(self, at: OverlayProgress) -> None:
        """Show an ``OverlayProgress``: frames written of all the videos."""
        self.show(at.done, at.total, f"{at.camera} frames")


@app.command("compile")
def compile_kernels(
    trials: Annotated[list[Path], typer.Argument(help="Trial folders (their model and cameras).")],
    model: Annotated[str, typer.Option(help="Body model: a preset name or a model file.")] = (
        "cheetah"
    ),
    method: Annotated[
        list[str] | None,
        typer.Option(help="Methods to prepare (repeat; default: every method)."),
    ] = None,
) -> None:
    """Compile the solvers' per-frame functions for these trials' model and cameras.

    Fits compile them in the background by themselves (two to three minutes of one core for
    the cheetah and one camera set, once per machine and version), running uncompiled until
    they are ready; this compiles them now and waits. They are kept in the kernel cache
    (WILDMOTION_KERNEL_CACHE, default ~/.cache/wildmotion/kernels) for every later fit.
    Needs a C compiler (CC, default cc).
    """
    setup_logging(False)
    import wildmotion as wm
    from wildmotion.estimation.kernels import cache_dir, compiler

    if compiler() is None:
        fail(ValueError("no C compiler found (set CC or install cc): fits run uncompiled"))
    done: set[tuple] = set()
    try:
        for folder in trials:
            trial = wm.load_trial(folder, model)
            structure = (trial.rig.models, tuple(method or wm.METHODS))
            if structure in done:
                continue
            done.add(structure)
            with console.status(f"compiling for {escape(str(folder))}", spinner="dots"):
                kernels = wm.compile_kernels(trial, method or wm.METHODS)
            for kernel in kernels:
                state = "compiled" if kernel.compiled else "not compiled (see the cache folder)"
                console.print(f"{kernel.name}: {state}")
    except (WildmotionError, ValueError, TypeError) as err:
        fail(err)
    console.print(f"kernel cache: {bold(cache_dir())}")


@app.command()
def synth(
    out: Annotated[Path, typer.Option("--out", "-o", help="Trial folder to write.")],
    frames: Annotated[int, typer.Option(help="Camera frames (any number from 5).")] = 50,
    cameras: Annotated[int, typer.Option(help="Virtual cameras around the path.")] = 4,
    seed: Annotated[int, typer.Option(help="Random seed (motion, rig, detections).")] = 0,
    fps: Annotated[float, typer.Option(help="Frame rate (Hz).")] = 200.0,
    distance: Annotated[
        float | None,
        typer.Option(
            help="Cameras' horizontal distance from the middle of the path, m (default: the "
            "nearest from 8 m at which every camera sees the whole run)."
        ),
    ] = None,
    kinetic: Annotated[
        bool,
        typer.Option(
            help="Also simulate the true GRF and joint torques (a ~1 kHz K-FTE simulation: "
            "minutes; at most 200 frames)."
        ),
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing non-empty folder.")] = False,
    model: Annotated[
        str,
        typer.Option(
            help="Body model: cheetah (gallop), quadruped (trot), human (walk), or a model "
            "file with a [synthetic.gallop] section."
        ),
    ] = "cheetah",
) -> None:
    """Write a synthetic trial folder with its truth: a gait of any length.

    The model's gait (its file's [synthetic.gallop] section: the cheetah gallops, the
    quadruped trots, the human walks) seen by virtual cameras, with DeepLabCut-like detections
    (3 px noise, 5 % confident outliers, 10 % missing), for benchmarks and for checking a rig
    design.

    OUT gets metadata.json, pose_2d/ and calibration/ as 'wildmotion fit' reads them, and
    truth/truth.npz: the true 3D markers and coordinates, a reference for
    'wildmotion evaluate ESTIMATE --reference OUT/truth/truth.npz'.

    With --kinetic, also truth/kinetics.npz: the true GRF and joint torques.
    """
    setup_logging(False)
    from wildmotion.synthetic.folder import synthesise_trial

    try:
        with console.status("simulating the gallop" if kinetic else "rendering", spinner="dots"):
            made = synthesise_trial(
                out, frames, cameras, seed, fps, kinetic, distance, overwrite=overwrite, model=model
            )
    except (WildmotionError, ValueError) as err:
        fail(err)
    seconds = frames / fps
    console.print(
        f"wrote {bold(made.folder)}: {frames} frames at {fps:g} fps ({seconds:.2f} s), "
        f"{cameras} cameras {made.distance_m:.1f} m from the path's middle, "
        f"{100 * made.in_view:.0f}% of the markers in view"
    )
    truth = "truth/truth.npz" + (" and truth/kinetics.npz (GRF, torques)" if kinetic else "")
    console.print(f"truth: {truth}" + ("" if kinetic else "; kinematic only (no --kinetic)"))


#: BLAS/OpenMP thread variables: one thread per solve is fastest for these sparse problems
#: (fits parallelise over frames with their own threads, and over trials).
_BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _interrupt(signum: int, frame: object) -> None:
    raise Interrupted(signum)


def main() -> None:  # pragma: no cover (run as a process by the tests)
    """The ``wildmotion`` command: one BLAS thread (unless set), then the app.

    SIGINT (Ctrl-C) and SIGTERM stop a command promptly, solves included; what was not
    finished is not written (every output is written atomically), and the command exits with
    130 or 143 after one line saying so.
    """
    for var in _BLAS_THREAD_VARIABLES:
        os.environ.setdefault(var, "1")
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    try:
        app()
    except Interrupted as stop:
        console.print(
            f"[bold red]stopped:[/] {stop}; nothing unfinished was written "
            "(a batch keeps the estimates it had completed)"
        )
        sys.exit(128 + stop.signum)


if __name__ == "__main__":  # pragma: no cover
    main()

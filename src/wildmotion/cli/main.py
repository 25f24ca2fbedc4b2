"""The ``wildmotion`` command line."""

from __future__ import annotations

import os

# One BLAS/OpenMP thread per solve is fastest for these sparse problems; parallelise across
# trials instead. Must be set before numpy/CasADi load their libraries.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import contextlib  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import TYPE_CHECKING, Annotated  # noqa: E402

import typer  # noqa: E402
from rich.table import Table  # noqa: E402

from wildmotion.cli.terminal import bold, console, error_text, fail, setup_logging  # noqa: E402
from wildmotion.errors import WildmotionError  # noqa: E402

if TYPE_CHECKING:
    from wildmotion.synthetic.demo import KineticDemoResult

app = typer.Typer(
    help="wildmotion: 3D kinematics, joint torques and ground reaction forces of animals from "
    "multi-camera 2D keypoints.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _mount_calibration() -> None:
    from wildmotion.cli.calibrate import calibrate_app

    app.add_typer(calibrate_app, name="calibrate")


_mount_calibration()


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


def _reprojection_all(ds):
    """Reprojection statistics (px) over all cameras, for detections above the threshold."""
    from wildmotion.evaluation import reprojection_stats

    stats = reprojection_stats(
        ds["reprojection_residual"].to_numpy(),
        ds["likelihood"].to_numpy(),
        ds.attrs["likelihood_threshold"],
        list(ds["view"].values),
    )
    return stats.loc["all"]


def _summary_table(ds) -> Table:
    table = Table(title=f"{ds.attrs['trial']}: {ds.attrs['method']}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    stats = _reprojection_all(ds)
    rows = [
        ("frames x cameras", f"{ds.sizes['frame']} x {ds.sizes['view']}"),
        ("solver status", f"{ds.attrs['solver_status']} ({ds.attrs['iterations']} iterations)"),
        (
            "build / solve / total (s)",
            f"{ds.attrs['build_time_s']:.1f} / {ds.attrs['solve_time_s']:.1f} / "
            f"{ds.attrs['total_time_s']:.1f}",
        ),
        ("median reprojection (px)", f"{stats['median']:.2f}"),
        ("mean reprojection (px)", f"{stats['mean']:.2f}"),
    ]
    for k, v in rows:
        table.add_row(k, v)
    return table


def _batch_table(names: list[str], done: dict, failed: dict[str, str], method: str) -> Table:
    """One row per trial of a several-trial fit: size, solver, times, median reprojection."""
    table = Table(title=f"{method}: {len(done)} of {len(names)} trials fitted")
    table.add_column("trial", no_wrap=True)
    for column in ("frames", "cams", "iter", "build s", "total s", "median px"):
        table.add_column(column, justify="right")
    for name in names:
        if name in failed:
            table.add_row(name, "[red]failed[/]", "", "", "", "", "")
            continue
        ds = done[name]
        table.add_row(
            name,
            str(ds.sizes["frame"]),
            str(ds.sizes["view"]),
            str(ds.attrs["iterations"]),
            f"{ds.attrs['build_time_s']:.1f}",
            f"{ds.attrs['total_time_s']:.1f}",
            f"{_reprojection_all(ds)['median']:.2f}",
        )
    return table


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
            "(joint torques and GRF with the half-sine GRF prior) or 'kfte-freeform' (no GRF "
            "profile assumed)."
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
        float, typer.Option(help="Ignore detections with likelihood at or below this.")
    ] = 0.5,
    camera_weight: Annotated[
        list[str] | None, typer.Option(help="Per-camera weight, CAMERA=WEIGHT (repeatable).")
    ] = None,
    max_iter: Annotated[int, typer.Option(help="IPOPT iteration limit.")] = 1000,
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
    verbose: Annotated[
        bool,
        typer.Option(
            "--verbose", "-v", help="Show progress and the solver log, one line per iteration."
        ),
    ] = False,
) -> None:
    """Fit one or more trials and write OUT/estimate.nc (OUT/<trial>/estimate.nc for several).

    K-FTE methods use the contact windows of metadata.json ('contacts').
    Without them, the windows are detected on the kinematic FTE (foot within 5 cm of ground).
    Trials of the same structure (frame count, camera models) share one solver, built once;
    a trial that fails is reported and the others are still fitted.
    """
    setup_logging(verbose)
    from wildmotion.api import fit_trial
    from wildmotion.estimation.fte import FteOptions
    from wildmotion.estimation.kfte import KfteOptions
    from wildmotion.io.estimate import write_estimate
    from wildmotion.io.skeleton import load_skeleton
    from wildmotion.io.trial import load_trial

    names = [t.resolve().name for t in trials]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise typer.BadParameter(f"trial folders share the names {twice}; fit them separately")
    try:
        skeleton = load_skeleton(model)
        options = FteOptions(
            likelihood_threshold=likelihood_threshold,
            camera_weights=_parse_named_values(camera_weight, "CAMERA=WEIGHT"),
            max_iter=max_iter,
        )
        if method.startswith("kfte"):
            options = KfteOptions(
                fte=options,
                friction=friction,
                peak_grf_bw=_parse_named_values(peak_grf, "FOOT=BW"),
            )
    except (WildmotionError, ValueError) as err:
        fail(err)
    failed: dict[str, str] = {}
    done: dict = {}
    for trial, name in zip(trials, names, strict=True):
        path = out / "estimate.nc" if len(trials) == 1 else out / name / "estimate.nc"
        try:
            loaded = load_trial(
                trial, skeleton.marker_names, likelihood_threshold, skeleton.foot_names
            )
            with (
                console.status(f"fitting {loaded.name} ({method})", spinner="dots")
                if not verbose
                else contextlib.nullcontext()
            ):
                ds = fit_trial(loaded, skeleton, method, options, subject, verbose=verbose)
            write_estimate(ds, path)
        except (WildmotionError, ValueError) as err:
            if len(trials) == 1:
                fail(err)
            failed[name] = str(err)
            console.print(error_text(err))
            continue
        console.print(_summary_table(ds))
        console.print(f"wrote {bold(path)}")
        done[name] = ds
    if len(trials) > 1:
        console.print(_batch_table(names, done, failed, method))
    if failed:
        console.print(
            f"[bold red]{len(failed)} of {len(trials)} trials failed:[/] {', '.join(failed)}"
        )
        raise typer.Exit(1)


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
) -> None:
    """Evaluate an estimate: reprojection, PCK, MPE/MPJPE and GRF against force plates.

    Reprojection statistics per camera always; PCK with --labels; MPE/MPJPE with --reference;
    GRF RMSE, % of peak and impulse with --force-plates.
    """
    from wildmotion.evaluation import evaluate_estimate
    from wildmotion.io.estimate import read_estimate, read_reference_npz

    try:
        ds = read_estimate(estimate)
        ref = None
        if reference is not None:
            ref = (
                read_reference_npz(reference)
                if reference.suffix == ".npz"
                else read_estimate(reference)
            )
        label_da = None
        if labels is not None:
            from wildmotion.io.trial import read_labels

            label_da = read_labels(
                labels,
                [str(v) for v in ds["view"].values],
                [str(k) for k in ds["keypoint"].values],
                ds["frame"].to_numpy(),
                ds.attrs.get("frame_offsets"),
            )
        plates = None
        if force_plates is not None:
            from wildmotion.io.forceplates import load_force_plates

            if "grf" not in ds:
                raise ValueError(
                    f"{estimate}: has no 'grf' (method {ds.attrs.get('method')!r}); fit with "
                    "--method kfte-sinusoidal or kfte-freeform to compare with force plates"
                )
            plates = load_force_plates(force_plates)
        report = evaluate_estimate(
            ds, ref, label_da, ds.attrs.get("likelihood_threshold", 0.5), force_plates=plates
        )
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    report.render(console)
    if json_out is not None:
        from wildmotion.io.estimate import write_json

        write_json(report.to_dict(), json_out)
        console.print(f"wrote {bold(json_out)}")


@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path(
        "wildmotion-demo"
    ),
    seed: Annotated[int, typer.Option(help="Random seed of the synthetic trials.")] = 0,
    kinetics: Annotated[
        bool,
        typer.Option(
            help="Also simulate a gallop with true joint torques and GRF and check both K-FTE "
            "methods against it (about 1 min more)."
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
    from wildmotion.synthetic.demo import run_demo, run_kinetic_demo

    with console.status("starting", spinner="dots") as status:
        result = run_demo(out, seed=seed, step=lambda text: status.update(text))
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
    with console.status("starting", spinner="dots") as status:
        kin = run_kinetic_demo(
            out, seed=seed, sim_fps=sim_fps, step=lambda text: status.update(text)
        )
    _print_kinetic_demo(kin, sim_fps)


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
    from wildmotion.io.estimate import read_estimate
    from wildmotion.io.trial import FORCE_PLATE_FILE
    from wildmotion.synthetic.folder import KINETIC_TRUTH_FILE, read_kinetic_truth
    from wildmotion.viz.estimate import write_report

    try:
        ds = read_estimate(estimate)
        plates = truth = None
        trial_path = Path(ds.attrs["trial_path"]) if "trial_path" in ds.attrs else None
        if force_plates is None and "grf" in ds and trial_path is not None:
            if (trial_path / FORCE_PLATE_FILE).is_file():
                force_plates = trial_path / FORCE_PLATE_FILE
                console.print(f"force plates: {bold(force_plates)} (the fitted trial's)")
            elif (trial_path / KINETIC_TRUTH_FILE).is_file():
                truth = read_kinetic_truth(trial_path)
                console.print(f"kinetic truth: {bold(trial_path / KINETIC_TRUTH_FILE)}")
        if force_plates is not None:
            from wildmotion.io.forceplates import load_force_plates

            plates = load_force_plates(force_plates)
        with console.status("drawing figures", spinner="dots"):
            paths = write_report(ds, out, force_plates=plates, frame=frame, truth=truth)
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    for path in paths:
        console.print(f"wrote {bold(path)}")


@app.command()
def export(
    estimate: Annotated[Path, typer.Argument(help="An estimate.nc written by 'wildmotion fit'.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the exported files.")],
) -> None:
    """Export an estimate for OpenSim, Pose2Sim, Anipose/movement and spreadsheets.

    Markers: markers.trc (OpenSim, y up), markers.c3d (mm, z up), points3d.csv (Anipose, z up).
    Joint angles: joint_angles.mot (deg). One row per frame of everything: estimate.csv.
    K-FTE estimates: joint_torques.sto (N m), grf.mot (OpenSim external loads, y up).
    The markers projected into each camera: reprojection/<camera>.csv (DeepLabCut CSV).
    """
    from wildmotion.io.estimate import read_estimate
    from wildmotion.io.export import export_estimate

    try:
        paths = export_estimate(read_estimate(estimate), out)
    except (WildmotionError, ValueError, FileNotFoundError) as err:
        fail(err)
    for path in paths:
        console.print(f"wrote {bold(path)}")


def main() -> None:  # pragma: no cover
    """Entry point."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()

"""``wildmotion calibrate``: intrinsic, extrinsic and world-frame calibration, and its report.

A typer sub-application, mounted by the main command line as
``app.add_typer(calibrate_app, name="calibrate")``. Calibrations are written as Anipose
TOML files; next to each, ``<name>.observations.npz`` keeps the board observations for
``calibrate report``.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape
from rich.table import Table

from wildmotion.cli.terminal import MARKUP_MODE, bold, console, fail, setup_logging
from wildmotion.errors import WildmotionError
from wildmotion.model.cameras import CameraRig

if TYPE_CHECKING:
    from wildmotion.calibration.workflows import AnimalCalibration

calibrate_app = typer.Typer(
    help="Calibrate cameras: intrinsics from board or labelled views, rig extrinsics by "
    "bundle adjustment, a world frame from known points, and reprojection reports.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=MARKUP_MODE,
)

#: Failed frames listed in full before the rest are counted.
MAX_LISTED = 20


def _parse_size(text: str | None) -> tuple[int, int] | None:
    if text is None:
        return None
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        sep = ""
    if not sep or size[0] <= 0 or size[1] <= 0:
        raise typer.BadParameter(f"expected WIDTHxHEIGHT in pixels, got {text!r}")
    return size


def _print_failed(failed: dict[str, str], camera: str = "") -> None:
    if not failed:
        return
    where = f"{camera}: " if camera else ""
    table = Table(title=f"{where}{len(failed)} frames without detection")
    table.add_column("frame")
    table.add_column("reason")
    for name, reason in list(failed.items())[:MAX_LISTED]:
        table.add_row(name, reason)
    if len(failed) > MAX_LISTED:
        table.add_row(f"... and {len(failed) - MAX_LISTED} more", "")
    console.print(table)


def _default_camera_name(out: Path) -> str:
    stem = out.stem
    for suffix in ("_intrinsics", "-intrinsics", "_intrinsic", "_calibration", "_calib"):
        if stem.lower().endswith(suffix) and len(stem) > len(suffix):
            return stem[: -len(suffix)]
    return stem or "cam1"


#: Help of every --out that takes a calibration.
OUT_HELP = (
    "Output calibration: .toml (Anipose), .json (AcinoSet scene, fisheye cameras) or a "
    "folder without suffix (one OpenCV YAML per camera, as JARVIS reads them)."
)


def _check_out(out: Path) -> None:
    """Refuse an output calibration path that no writer takes, before any work is done."""
    from wildmotion.io.calibration import check_calibration_path

    try:
        check_calibration_path(out)
    except ValueError as err:
        raise typer.BadParameter(str(err), param_hint="--out") from err


def _write_rig(rig: CameraRig, out: Path) -> None:
    from wildmotion.io.calibration import write_calibration

    try:
        write_calibration(rig, out)
    except ValueError as err:
        fail(err)


@calibrate_app.command()
def intrinsics(
    out: Annotated[Path, typer.Option("--out", "-o", help=OUT_HELP)],
    images: Annotated[
        Path | None,
        typer.Option(
            help="Folder of images or a video file (frames are sampled); with --labels, the "
            "folder of the labelled images (for their size)."
        ),
    ] = None,
    board: Annotated[
        str | None,
        typer.Option(
            help="Board: checkerboard:COLSxROWS:SQUARE (inner corners, m) or "
            "charuco:COLSxROWS:SQUARE:MARKER[:DICT] (squares, m)."
        ),
    ] = None,
    target: Annotated[
        Path | None,
        typer.Option(
            help="Planar target file: TOML whose points table gives each point as "
            "NAME = x, y (a two-number list, in m)."
        ),
    ] = None,
    labels: Annotated[
        Path | None,
        typer.Option(help="Hand labels of the target (CSV: image, point, x, y)."),
    ] = None,
    image_size: Annotated[
        str | None, typer.Option(help="WIDTHxHEIGHT of labelled images, without --images.")
    ] = None,
    model: Annotated[str, typer.Option(help="Lens model: pinhole or fisheye.")] = "pinhole",
    name: Annotated[
        str | None,
        typer.Option(
            help="Camera name (default: from --out, cam1_intrinsics.toml -> cam1); it must "
            "match the camera's folder for 'calibrate extrinsics'."
        ),
    ] = None,
    every: Annotated[
        int | None, typer.Option(help="Video: take every N-th frame (default: evenly spread).")
    ] = None,
    max_frames: Annotated[int, typer.Option(help="Video: the most frames taken.")] = 60,
    reject_factor: Annotated[
        float, typer.Option(help="Reject views with RMS above this times the median.")
    ] = 3.0,
    distortion_terms: Annotated[
        int | None,
        typer.Option(
            help="Distortion terms fitted (the others are 0). Pinhole: 0 none, 1 k1, 2 k1 k2, "
            "4 k1 k2 p1 p2, 5 with k3; fisheye: 0-4 (k1..k4). Default: pinhole 4 (k3 = 0), "
            "fisheye 4."
        ),
    ] = None,
    fix_k3: Annotated[
        bool | None,
        typer.Option(
            "--fix-k3/--free-k3",
            help="Keep k3 at 0 (fisheye: k3 and k4), or fit it. Default: pinhole k3 = 0 (a "
            "few views near the image centre cannot pin it down, and it then moves the image "
            "corners far), fisheye fitted.",
        ),
    ] = None,
    fix_principal_point: Annotated[
        bool,
        typer.Option("--fix-principal-point", help="Keep the principal point at the image centre."),
    ] = False,
) -> None:
    """Calibrate one camera's intrinsics from board views or hand-labelled target views.

    After the fit it reports how far the board views reached towards the image corners and
    how far the distortion model moves points there; a model evaluated well beyond the views
    that is uncertain or runs off there is a warning, with advice.
    """
    _check_out(out)
    from wildmotion.calibration.boards import parse_board
    from wildmotion.calibration.intrinsics import (
        calibrate_intrinsics,
        detect_source,
        resolve_distortion_terms,
    )
    from wildmotion.io.targets import (
        observations_path,
        read_target,
        read_target_labels,
        write_observations,
    )
    from wildmotion.model.targets import Observations

    size = _parse_size(image_size)
    if model not in ("pinhole", "fisheye"):
        raise typer.BadParameter(f"--model must be pinhole or fisheye, got {model!r}")
    if (board is None) == (target is None):
        raise typer.BadParameter("give either --board (detected) or --target with --labels")
    if target is not None and labels is None:
        raise typer.BadParameter("--target needs --labels (CSV: image, point, x, y)")
    if board is not None and images is None:
        raise typer.BadParameter("--board needs --images (a folder of images or a video)")
    try:
        terms = resolve_distortion_terms(model, distortion_terms, fix_k3)
    except WildmotionError as err:
        raise typer.BadParameter(str(err), param_hint="--distortion-terms") from err
    setup_logging(False)
    try:
        if board is not None:
            assert images is not None
            spec = parse_board(board)
            with console.status(f"detecting {spec} in {images}", spinner="dots"):
                dets = detect_source(images, spec, every=every, max_frames=max_frames)
        else:
            assert target is not None and labels is not None
            dets = read_target_labels(labels, read_target(target), size, images)
        cam_name = name or _default_camera_name(out)
        _print_failed(dets.failed)
        camera, report = calibrate_intrinsics(
            dets,
            model,  # type: ignore[arg-type]
            cam_name,
            reject_factor=reject_factor,
            distortion_terms=terms,
            fix_principal_point=fix_principal_point,
        )
        _write_rig(CameraRig([camera]), out)
        write_observations(Observations.from_detections({cam_name: dets}), observations_path(out))
    except WildmotionError as err:
        fail(err)
    for line in report.lines(include_failed=False):
        console.print(line)
    if dets.failed:
        console.print(f"[yellow]{len(dets.failed)} frames without detection (listed above)[/]")
    k = camera.matrix
    console.print(
        f"fx {k[0, 0]:.2f}, fy {k[1, 1]:.2f}, cx {k[0, 2]:.2f}, cy {k[1, 2]:.2f} px; "
        f"distortion {[round(float(d), 5) for d in camera.distortion]}"
    )
    console.print(f"wrote {bold(out)}")


@calibrate_app.command()
def extrinsics(
    board: Annotated[str, typer.Option(help="Board seen by the cameras (as for intrinsics).")],
    images_dir: Annotated[
        Path,
        typer.Option(
            help="Folder with one subfolder of images (or one video) per camera, named after "
            "the cameras (or <camera>/calibration_images/). Frames of one instant share a file "
            "name, or the name without the camera's name (cam1/cam1-0001.png, "
            "cam2/cam2-0001.png), or the frame number in it."
        ),
    ],
    intrinsics_files: Annotated[
        list[Path],
        typer.Option(
            "--intrinsics",
            help="Intrinsics calibration(s) (.toml/.json), repeatable; camera order = rig order.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help=OUT_HELP)],
    camera: Annotated[
        list[str] | None,
        typer.Option(help="Use these cameras, in this order (repeatable); default: all."),
    ] = None,
    loss: Annotated[str, typer.Option(help="Robust loss: soft_l1, huber or cauchy.")] = "soft_l1",
    every: Annotated[int | None, typer.Option(help="Videos: take every N-th frame.")] = None,
    max_frames: Annotated[int, typer.Option(help="Videos: the most frames taken.")] = 100,
) -> None:
    """Calibrate the camera poses of a rig by bundle adjustment over board views."""
    _check_out(out)
    from wildmotion.calibration.boards import parse_board
    from wildmotion.calibration.extrinsics import calibrate_extrinsics, detect_rig, match_frames
    from wildmotion.calibration.workflows import cameras_for_rig
    from wildmotion.io.calibration import read_calibration
    from wildmotion.io.targets import observations_path, write_observations
    from wildmotion.model.targets import Observations

    if loss not in ("soft_l1", "huber", "cauchy", "linear"):
        raise typer.BadParameter(f"--loss must be soft_l1, huber, cauchy or linear, got {loss!r}")
    try:
        spec = parse_board(board)
        cams = cameras_for_rig([read_calibration(path) for path in intrinsics_files], camera)
        names = [c.name for c in cams]
        matching = match_frames(images_dir, names)
        if matching.rule != "name":
            console.print(escape(matching.describe()))
        with console.status(f"detecting {spec} in {images_dir}", spinner="dots"):
            dets = detect_rig(
                images_dir, names, spec, every=every, max_frames=max_frames, matching=matching
            )
        for name, d in dets.items():
            _print_failed(d.failed, name)
        with console.status("bundle adjustment", spinner="dots"):
            rig, report = calibrate_extrinsics(cams, dets, board=spec, loss=loss)
        _write_rig(rig, out)
        write_observations(Observations.from_detections(dets), observations_path(out))
    except WildmotionError as err:
        fail(err)
    for line in report.lines():
        console.print(line)
    console.print(f"wrote {bold(out)} (rig frame: {rig.names[0]}; run 'calibrate world' next)")


@calibrate_app.command()
def world(
    rig_file: Annotated[Path, typer.Argument(help="Rig calibration (.toml/.json).")],
    points: Annotated[
        Path, typer.Option(help="Known world points (CSV: point, x, y, z in m, z up).")
    ],
    labels: Annotated[
        Path, typer.Option(help="The points labelled in the cameras (CSV: camera, point, x, y).")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help=OUT_HELP)],
    method: Annotated[
        str, typer.Option(help="Initialisation: auto, triangulation or pnp.")
    ] = "auto",
) -> None:
    """Move a rig into the world frame of known 3D points (z up) labelled in the images."""
    _check_out(out)
    from wildmotion.calibration.extrinsics import world_frame
    from wildmotion.io.calibration import read_calibration
    from wildmotion.io.targets import copy_observations, read_world_labels, read_world_points

    try:
        rig = read_calibration(rig_file)
        new_rig, report = world_frame(
            rig, read_world_points(points), read_world_labels(labels), method=method
        )
        _write_rig(new_rig, out)
        copy_observations(rig_file, out)
    except WildmotionError as err:
        fail(err)
    for line in report.lines():
        console.print(line)
    console.print(f"wrote {bold(out)}")


@calibrate_app.command()
def report(
    rig_file: Annotated[
        Path,
        typer.Argument(help="Calibration (.toml/.json, or a folder of JARVIS <camera>.yaml)."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder for the report.")],
    observations: Annotated[
        Path | None,
        typer.Option(
            help="Board observations (default: <rig>.observations.npz next to it; without "
            "it only the camera layout is written)."
        ),
    ] = None,
    estimate: Annotated[
        Path | None,
        typer.Option(help="estimate.nc whose keypoint centroid is drawn in the camera layout."),
    ] = None,
    units: Annotated[
        str | None,
        typer.Option(
            help="Unit of the calibration's translations: m, cm or mm (default: the format's "
            "own, metres for Anipose TOML and AcinoSet JSON, mm for JARVIS YAML)."
        ),
    ] = None,
) -> None:
    """Write the camera layout (top view) and per-camera reprojection-error figures and tables."""
    from wildmotion.io.calibration import read_calibration
    from wildmotion.io.estimate import read_estimate
    from wildmotion.io.targets import observations_path, read_observations
    from wildmotion.viz.calibration import (
        LAYOUT_FILE,
        keypoint_centroid_track,
        write_calibration_report,
    )

    try:
        rig = read_calibration(rig_file, units=units)
        path_xyz = None
        if estimate is not None:
            try:
                ds = read_estimate(estimate)
            except (OSError, ValueError) as err:
                raise WildmotionError(f"{estimate}: cannot read the estimate: {err}") from err
            path_xyz = keypoint_centroid_track(ds)
        obs_file = observations or observations_path(rig_file)
        obs = read_observations(obs_file) if observations or obs_file.is_file() else None
        summary = write_calibration_report(rig, obs, out, path_xyz)
    except WildmotionError as err:
        fail(err)
    if obs is None:
        console.print(
            f"no board observations ({escape(obs_file.name)}): wrote the camera layout only, "
            f"{bold(out / LAYOUT_FILE)}"
        )
        return
    table = Table(title=f"reprojection error of {rig_file.name} (px)")
    for col in ("camera", "points", "RMS", "median", "95%", "max"):
        table.add_column(col, justify="right" if col != "camera" else "left")
    for name, s in summary.items():
        table.add_row(
            name,
            str(int(s["points"])),
            *(f"{s[k]:.3f}" for k in ("rms", "median", "p95", "max")),
        )
    console.print(table)
    console.print(f"wrote {bold(out)}")


@calibrate_app.command("from-animal")
def from_animal(
    trial_dir: Annotated[
        Path, typer.Argument(help="Trial folder (metadata.json, pose_2d/, calibration/).")
    ],
    cameras: Annotated[
        str,
        typer.Option(
            help="Cameras to recover, comma-separated (e.g. cam3,cam4); the others stay fixed. "
            "Only their intrinsics are taken from the trial's calibration, not their poses."
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help=OUT_HELP,
        ),
    ],
    estimate_focal: Annotated[
        bool, typer.Option("--estimate-focal", help="Also estimate their focal lengths.")
    ] = False,
    straight_line: Annotated[
        bool,
        typer.Option(
            "--straight-line", help="Prior: the body centroid runs along a straight line."
        ),
    ] = False,
    model: Annotated[
        str, typer.Option(help="Body model (preset or file) whose markers are the keypoints.")
    ] = "cheetah",
    likelihood_threshold: Annotated[
        float, typer.Option(help="Detections with a likelihood above this are used.")
    ] = 0.5,
    loss: Annotated[str, typer.Option(help="Robust loss: soft_l1, huber or cauchy.")] = "soft_l1",
    f_scale: Annotated[
        float, typer.Option(help="Residual (px) at which the robust loss sets in.")
    ] = 3.0,
    max_rotation_sd: Annotated[
        float,
        typer.Option(
            help="Refuse a camera whose orientation standard deviation exceeds this (degrees)."
        ),
    ] = 5.0,
    method: Annotated[
        str,
        typer.Option(
            help="bundle: PnP, then a robust bundle adjustment with free 3D keypoints. "
            "trajectory: then also refine the poses jointly with the full-trajectory "
            "estimation (rigid skeleton, smooth motion; FTE cost over all cameras), about 15 s "
            "more. On the shared data it helped with only two fixed cameras (kinetic far side) "
            "and hurt with five (AcinoSet); neither meets 1 deg there (see the README)."
        ),
    ] = "bundle",
    verbose: Annotated[
        bool,
        typer.Option("--verbose", "-v", help="Log each step (and the IPOPT log for trajectory)."),
    ] = False,
) -> None:
    """Recover camera poses (and focal lengths) from the animal's 2D detections.

    The other cameras stay fixed: the keypoints are triangulated from them, each camera to
    recover is placed by PnP, then its pose is adjusted jointly with the 3D keypoints
    (--method bundle), and optionally with the skeleton's full trajectory (--method
    trajectory).
    """
    from wildmotion.api import load_trial
    from wildmotion.calibration.from_animal import RecoveryOptions
    from wildmotion.calibration.workflows import FROM_ANIMAL_METHODS, cameras_from_animal

    _check_out(out)
    if loss not in ("soft_l1", "huber", "cauchy", "linear"):
        raise typer.BadParameter(f"--loss must be soft_l1, huber, cauchy or linear, got {loss!r}")
    if not 0 <= likelihood_threshold < 1:
        raise typer.BadParameter(
            f"--likelihood-threshold must be in [0, 1), got {likelihood_threshold}"
        )
    if verbose:
        setup_logging(True)
    if method not in FROM_ANIMAL_METHODS:
        raise typer.BadParameter(f"--method must be bundle or trajectory, got {method!r}")
    names = [c.strip() for c in cameras.split(",") if c.strip()]
    if not names:
        raise typer.BadParameter("--cameras needs at least one camera name, e.g. cam3,cam4")
    options = RecoveryOptions(
        estimate_focal=estimate_focal,
        straight_line_prior=straight_line,
        likelihood_threshold=likelihood_threshold,
        loss=loss,
        f_scale=f_scale,
        max_rotation_sd_deg=max_rotation_sd,
    )
    try:
        trial = load_trial(trial_dir, model=model)
        status = (
            console.status("recovering " + ", ".join(names), spinner="dots")
            if not verbose
            else contextlib.nullcontext()
        )
        with status:
            result = cameras_from_animal(trial, names, method, options, verbose=verbose)
        _write_rig(result.rig, out)
    except WildmotionError as err:
        fail(err)
    for line in result.lines():
        console.print(line)
    console.print(_comparison_table(result, trial.name))
    console.print(f"wrote {bold(out)} (all {len(result.rig)} cameras, {len(names)} recovered)")


def _comparison_table(result: AnimalCalibration, trial_name: str) -> Table:
    """The recovered cameras beside the trial's calibration, one row per camera."""
    refined, focal = result.refinement is not None, result.estimate_focal
    table = Table(title=f"recovered cameras: difference from the calibration of {trial_name}")
    columns = ["camera", "rotation (deg)", "position (m)"]
    columns += ["fx (px)", "given fx (px)"] if focal else []
    bundle = "bundle " if refined else ""
    columns += [f"{bundle}inliers", f"{bundle}median (px)", f"{bundle}RMS (px)"]
    columns += ["trajectory median (px)"] if refined else []
    for col in columns:
        table.add_column(col, justify="left" if col == "camera" else "right")
    for c in result.comparisons():
        row = [c.name, f"{c.rotation_deg:.3f}", f"{c.position_m:.3f}"]
        row += [f"{c.focal_px:.1f}", f"{c.given_focal_px:.1f}"] if focal else []
        row += [f"{c.inliers}/{c.observations}", f"{c.median_px:.2f}", f"{c.rms_px:.2f}"]
        row += [f"{c.trajectory_median_px:.2f}"] if refined else []
        table.add_row(*row)
    return table

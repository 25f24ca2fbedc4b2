from __future__ import annotations

import cv2
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from wildmotion.calibration import parse_board
from wildmotion.calibration.render import (
    board_in_camera,
    random_board_poses,
    random_world_board_poses,
    render_board,
    synthetic_rig,
)
from wildmotion.cli.calibrate import calibrate_app
from wildmotion.io.calibration import read_calibration, write_anipose_toml, write_opencv_yaml
from wildmotion.io.estimate import write_estimate
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.geometry import rotation_angle_deg

runner = CliRunner()
BOARD_SPEC = "checkerboard:9x6:0.05"
BOARD = parse_board(BOARD_SPEC)


def invoke(*args):
    result = runner.invoke(calibrate_app, [str(a) for a in args])
    return result, " ".join(result.output.split())


@pytest.fixture(scope="module")
def rig_scene(tmp_path_factory):
    """Synchronised frames of a 3-camera rig, its intrinsics files and the truth."""
    root = tmp_path_factory.mktemp("rig")
    rng = np.random.default_rng(21)
    rig = synthetic_rig(3, spread_deg=70, rng=rng)
    poses = random_world_board_poses(BOARD, rig, 10, rng)
    tex = BOARD.texture()
    intrinsics = []
    for cam in rig.cameras:
        folder = root / "frames" / cam.name
        folder.mkdir(parents=True)
        for i, pose in enumerate(poses):
            image = render_board(BOARD, cam, board_in_camera(cam, pose), texture=tex, rng=rng)
            cv2.imwrite(str(folder / f"{i:06d}.png"), image)
        path = root / f"{cam.name}_intrinsics.toml"
        only = Camera(
            cam.name, cam.model, cam.matrix, cam.distortion, np.eye(3), np.zeros(3), cam.image_size
        )
        write_anipose_toml(CameraRig([only]), path)
        intrinsics.append(path)
    return root, rig, intrinsics


def test_intrinsics_command(tmp_path):
    truth = Camera(
        "x",
        "pinhole",
        [[650, 0, 318], [0, 652, 243], [0, 0, 1]],
        [-0.2, 0.05, 0, 0, 0],
        np.eye(3),
        np.zeros(3),
        (640, 480),
    )
    rng = np.random.default_rng(22)
    folder = tmp_path / "cam1_frames"
    folder.mkdir()
    board = parse_board("checkerboard:9x6:0.04")
    for i, pose in enumerate(random_board_poses(board, truth, 12, rng)):
        cv2.imwrite(str(folder / f"f{i:02d}.png"), render_board(board, truth, pose, rng=rng))
    cv2.imwrite(str(folder / "f99_blank.png"), np.full((480, 640), 120, np.uint8))
    out = tmp_path / "cam1_intrinsics.toml"
    result, text = invoke(
        "intrinsics",
        "--board",
        "checkerboard:9x6:0.04",
        "--images",
        folder,
        "--model",
        "pinhole",
        "--name",
        "cam1",
        "--out",
        out,
    )
    assert result.exit_code == 0, text
    assert "f99_blank.png" in text  # the failed frame is reported
    cam = read_calibration(out)[0]
    assert cam.name == "cam1" and cam.model == "pinhole"
    assert abs(cam.matrix[0, 0] / 650 - 1) < 0.005
    assert abs(cam.matrix[0, 2] - 318) < 2
    assert (tmp_path / "cam1_intrinsics.observations.npz").is_file()
    result, text = invoke("report", out, "--out", tmp_path / "report")
    assert result.exit_code == 0, text
    assert (tmp_path / "report" / "cam1_reprojection.png").is_file()


@pytest.fixture(scope="module")
def central_frames(tmp_path_factory):
    """10 rendered views of a pinhole camera, the board near the image centre only."""
    from test_calibration_intrinsics import CAMERAS, central_poses

    folder = tmp_path_factory.mktemp("central") / "cam1_frames"
    folder.mkdir()
    truth = CAMERAS["pinhole"]
    rng = np.random.default_rng(0)
    tex = BOARD.texture()
    for i, pose in enumerate(central_poses(BOARD, truth, 10, rng)):
        image = render_board(BOARD, truth, pose, texture=tex, rng=rng)
        cv2.imwrite(str(folder / f"f{i:02d}.png"), image)
    return folder


def test_intrinsics_warns_when_the_distortion_is_extrapolated(central_frames, tmp_path):
    base = ["intrinsics", "--board", BOARD_SPEC, "--images", central_frames]
    result, text = invoke(*base, "--free-k3", "--name", "cam1", "--out", tmp_path / "free.toml")
    assert result.exit_code == 0, text
    assert "cam1: the pinhole distortion model (k1, k2, p1, p2, k3) is extrapolated" in text
    assert "--fix-k3" in text and "near the image corners" in text
    assert "fitted: fx, fy, cx, cy, k1, k2, p1, p2, k3" in text
    assert read_calibration(tmp_path / "free.toml")[0].distortion[4] != 0
    for k3 in ([], ["--fix-k3"]):
        result, text = invoke(*base, *k3, "--name", "cam1", "--out", tmp_path / "fixed.toml")
        assert result.exit_code == 0, text
        assert "extrapolated" not in text and "warning" not in text.lower()
        assert "fitted: fx, fy, cx, cy, k1, k2, p1, p2; fixed: k3 = 0" in text
        assert "board views reach" in text and "of the way to the image corners" in text
        assert read_calibration(tmp_path / "fixed.toml")[0].distortion[4] == 0
    result, text = invoke(
        *base, "--distortion-terms", "2", "--fix-principal-point", "--out", tmp_path / "c.toml"
    )
    assert result.exit_code == 0, text
    assert "fixed: cx, cy at the image centre, p1 = 0, p2 = 0, k3 = 0" in text
    cam = read_calibration(tmp_path / "c.toml")[0]
    np.testing.assert_allclose(cam.matrix[:2, 2], [319.5, 239.5])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--distortion-terms", "3"], "fits 0, 1, 2, 4, 5 distortion terms, not 3"),
        (["--distortion-terms", "5", "--fix-k3"], "fixing k3 contradicts fitting 5"),
        (["--model", "fisheye", "--distortion-terms", "5"], "fits 0, 1, 2, 3, 4"),
    ],
)
def test_bad_distortion_options_are_refused_before_any_work(tmp_path, args, message):
    result, text = invoke(
        "intrinsics",
        "--board",
        BOARD_SPEC,
        "--images",
        tmp_path / "missing",
        *args,
        "--out",
        tmp_path / "c.toml",
    )
    # A usage error is drawn in a box as wide as the terminal: read it without the box.
    text = " ".join(text.replace("│", " ").split())
    assert result.exit_code == 2 and message in text
    assert "no such image folder" not in text


def test_a_board_in_mm_is_refused(tmp_path):
    result, text = invoke(
        "intrinsics",
        "--board",
        "checkerboard:4x7:60",
        "--images",
        tmp_path,
        "--out",
        tmp_path / "c.toml",
    )
    assert result.exit_code == 1
    assert "square size 60 m is implausible" in text and "for 60 mm give 0.06" in text


def test_option_help_is_not_eaten_as_markup():
    """Brackets in the help (``[points]``, ``[x, y]``) survive rich's markup (issue 15)."""
    from rich.text import Text

    group = typer.main.get_command(calibrate_app)
    commands = group.commands  # type: ignore[attr-defined]
    assert {"intrinsics", "extrinsics", "world", "report", "from-animal"} <= set(commands)
    for name, command in commands.items():
        for param in command.params:
            raw = getattr(param, "help", None) or ""
            shown = Text.from_markup(raw).plain
            assert shown == raw.replace("\\[", "["), (name, param.name, shown)
    target = next(p for p in commands["intrinsics"].params if p.name == "target")
    assert "points table gives each point as NAME = x, y" in Text.from_markup(target.help).plain
    result = runner.invoke(calibrate_app, ["intrinsics", "--help"], env={"COLUMNS": "250"})
    assert "points table gives each point as NAME = x, y" in " ".join(result.output.split())


def test_intrinsics_from_labels(tmp_path):
    from test_calibration_intrinsics import CAMERAS, TARGET, target_poses, write_labels

    from wildmotion.io.targets import read_target

    (tmp_path / "target.toml").write_text(TARGET)
    target = read_target(tmp_path / "target.toml")
    rng = np.random.default_rng(23)
    truth = CAMERAS["pinhole"]
    write_labels(tmp_path / "labels.csv", target, truth, target_poses(target, truth, 12, rng), rng)
    out = tmp_path / "cam1.toml"
    result, text = invoke(
        "intrinsics",
        "--target",
        tmp_path / "target.toml",
        "--labels",
        tmp_path / "labels.csv",
        "--image-size",
        "640x480",
        "--out",
        out,
    )
    assert result.exit_code == 0, text
    cam = read_calibration(out)[0]
    assert abs(cam.matrix[0, 0] / truth.matrix[0, 0] - 1) < 0.005
    # A label naming a point that the target lacks is a clear error.
    with (tmp_path / "labels.csv").open("a") as f:
        f.write("img00.png,Q,1,2\n")
    result, text = invoke(
        "intrinsics",
        "--target",
        tmp_path / "target.toml",
        "--labels",
        tmp_path / "labels.csv",
        "--image-size",
        "640x480",
        "--out",
        out,
    )
    assert result.exit_code == 1
    assert "error:" in text and "'Q'" in text


def test_extrinsics_world_report(rig_scene, tmp_path):
    root, truth, intrinsics = rig_scene
    out = tmp_path / "rig.toml"
    args = ["extrinsics", "--board", BOARD_SPEC, "--images-dir", root / "frames", "--out", out]
    for path in intrinsics:
        args += ["--intrinsics", path]
    result, text = invoke(*args)
    assert result.exit_code == 0, text
    rig = read_calibration(out)
    assert rig.names == ["cam1", "cam2", "cam3"]
    np.testing.assert_allclose(rig[0].rotation, np.eye(3), atol=1e-12)

    # World frame from known points labelled in every camera.
    world = {
        "a": [-0.4, -0.3, 0],
        "b": [0.4, -0.3, 0],
        "c": [0.4, 0.4, 0],
        "d": [-0.4, 0.4, 0],
        "e": [0, 0, 0.8],
    }
    (tmp_path / "world.csv").write_text(
        "point,x,y,z\n" + "".join(f"{k},{x},{y},{z}\n" for k, (x, y, z) in world.items())
    )
    rows = ["camera,point,x,y"]
    for cam in truth.cameras:
        for k, xyz in world.items():
            u, v = cam.project(np.array(xyz, float))
            rows.append(f"{cam.name},{k},{u:.3f},{v:.3f}")
    (tmp_path / "labels.csv").write_text("\n".join(rows) + "\n")
    world_out = tmp_path / "rig_world.toml"
    result, text = invoke(
        "world",
        out,
        "--points",
        tmp_path / "world.csv",
        "--labels",
        tmp_path / "labels.csv",
        "--out",
        world_out,
    )
    assert result.exit_code == 0, text
    placed = read_calibration(world_out)
    for est, cam in zip(placed.cameras, truth.cameras, strict=True):
        assert rotation_angle_deg(est.rotation, cam.rotation) < 0.1
        assert np.linalg.norm(est.center - cam.center) < 0.003

    result, text = invoke("report", world_out, "--out", tmp_path / "report")
    assert result.exit_code == 0, text
    for name in rig.names:
        assert (tmp_path / "report" / f"{name}_reprojection.png").is_file()
    assert (tmp_path / "report" / "summary.csv").read_text().startswith("camera,points")
    assert (tmp_path / "report" / "camera_layout.png").stat().st_size > 1000


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["intrinsics", "--board", "checkerboard:9x6", "--images", ".", "--out", "x.toml"],
            "expected 'checkerboard",
        ),
        (
            [
                "intrinsics",
                "--board",
                "checkerboard:9x6:0.04",
                "--images",
                "nowhere",
                "--out",
                "x.toml",
            ],
            "no such image folder",
        ),
        (["report", "nowhere.toml", "--out", "rep"], "not found"),
    ],
)
def test_errors_exit_1(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    result, text = invoke(*args)
    assert result.exit_code == 1
    assert "error:" in text and message in text


def test_too_few_detections_exit_1(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"blank{i}.png"), np.full((480, 640), 100, np.uint8))
    result, text = invoke(
        "intrinsics",
        "--board",
        "checkerboard:9x6:0.04",
        "--images",
        folder,
        "--out",
        tmp_path / "c.toml",
    )
    assert result.exit_code == 1
    assert "too few detections" in text and "blank1.png" in text


def test_extrinsics_missing_camera_folder(rig_scene, tmp_path):
    root, _, intrinsics = rig_scene
    result, text = invoke(
        "extrinsics",
        "--board",
        BOARD_SPEC,
        "--images-dir",
        tmp_path,
        "--intrinsics",
        intrinsics[0],
        "--intrinsics",
        intrinsics[1],
        "--out",
        tmp_path / "rig.toml",
    )
    assert result.exit_code == 1
    assert "no frames for camera 'cam1'" in text


def test_extrinsics_with_the_camera_in_the_frame_names(rig_scene, tmp_path):
    """sleap-anipose's layout: <camera>/calibration_images/<camera>-<frame>.png."""
    import shutil

    root, truth, intrinsics = rig_scene
    frames = tmp_path / "session"
    for cam in truth.cameras:
        folder = frames / cam.name / "calibration_images"
        folder.mkdir(parents=True)
        for path in sorted((root / "frames" / cam.name).iterdir()):
            shutil.copy(path, folder / f"{cam.name}-{int(path.stem)}.png")
    out = tmp_path / "rig.toml"
    args = ["extrinsics", "--board", BOARD_SPEC, "--images-dir", frames, "--out", out]
    for path in intrinsics:
        args += ["--intrinsics", path]
    result, text = invoke(*args)
    assert result.exit_code == 0, text
    assert "frames matched by the file name without the camera's name" in text
    assert "(cam1/cam1-0.png is frame 0)" in text
    rig = read_calibration(out)
    first = truth.cameras[0]
    for est, cam in zip(rig.cameras[1:], truth.cameras[1:], strict=True):
        relative = cam.rotation @ first.rotation.T
        assert rotation_angle_deg(est.rotation, relative) < 0.1


def test_extrinsics_frames_matching_under_no_rule(rig_scene, tmp_path):
    intrinsics = rig_scene[2]
    files = {"cam1": ["a.png", "b.png"], "cam2": ["x1.png", "y2.png"]}
    for camera, names in files.items():
        (tmp_path / camera).mkdir()
        for name in names:
            cv2.imwrite(str(tmp_path / camera / name), np.zeros((4, 4), np.uint8))
    result, text = invoke(
        "extrinsics",
        "--board",
        BOARD_SPEC,
        "--images-dir",
        tmp_path,
        "--intrinsics",
        intrinsics[0],
        "--intrinsics",
        intrinsics[1],
        "--out",
        tmp_path / "rig.toml",
    )
    assert result.exit_code == 1
    assert "no frame is found in two camera folders" in text
    assert "Found cam1: a.png, b.png; cam2: x1.png, y2.png" in text
    assert "without the camera's name" in text and "frame number" in text


def test_report_layout_only_from_jarvis_yaml(tmp_path):
    import xarray as xr

    rig = synthetic_rig(3, spread_deg=70, rng=np.random.default_rng(5))
    write_opencv_yaml(rig, tmp_path / "jarvis", units="mm")
    position = np.zeros((4, 2, 3))
    position[:, :, 0] = np.arange(4)[:, None] * 0.1
    ds = xr.Dataset(
        {"position": (("frame", "keypoint", "space"), position)},
        coords={"frame": np.arange(4), "keypoint": ["a", "b"], "space": ["x", "y", "z"]},
    )
    write_estimate(ds, tmp_path / "estimate.nc")
    out = tmp_path / "report"
    result, text = invoke(
        "report", tmp_path / "jarvis", "--out", out, "--estimate", tmp_path / "estimate.nc"
    )
    assert result.exit_code == 0, text
    assert "camera layout only" in text
    assert sorted(p.name for p in out.iterdir()) == ["camera_layout.png"]
    # The decision is the library's: no observations, the camera layout only.
    from wildmotion.viz.calibration import write_calibration_report

    assert write_calibration_report(rig, None, tmp_path / "lib") == {}
    assert sorted(p.name for p in (tmp_path / "lib").iterdir()) == ["camera_layout.png"]
    result, text = invoke("report", tmp_path / "jarvis", "--out", out, "--units", "inch")
    assert result.exit_code == 1 and "unknown length unit 'inch'" in text
    result, text = invoke(
        "report", tmp_path / "jarvis", "--out", out, "--estimate", tmp_path / "none.nc"
    )
    assert result.exit_code == 1 and "none.nc: cannot read the estimate" in text


@pytest.mark.parametrize(
    "command",
    [
        ["intrinsics", "--board", "checkerboard:9x6:0.04", "--images", "missing_frames"],
        ["world", "missing_rig.toml", "--points", "p.csv", "--labels", "l.csv"],
    ],
)
def test_an_unwritable_out_is_refused_before_any_work(tmp_path, command):
    result = runner.invoke(calibrate_app, [*command, "--out", str(tmp_path / "rig.yaml")])
    assert result.exit_code == 2
    text = " ".join(result.output.split())
    assert "unsupported calibration output" in text and ".toml" in text
    assert "missing" not in text  # the inputs were not looked at yet

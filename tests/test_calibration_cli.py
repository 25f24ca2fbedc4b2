from __future__ import annotations

import cv2
import numpy as np
import pytest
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

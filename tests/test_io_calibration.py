from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from wildmotion.cameras import Camera, CameraRig
from wildmotion.errors import TrialError
from wildmotion.io.calibration import read_calibration, write_acinoset_json, write_anipose_toml


def make_rig(model: str, n: int = 3, seed: int = 0) -> CameraRig:
    rng = np.random.default_rng(seed)
    cameras = []
    for i in range(n):
        rotation, _ = cv2.Rodrigues(rng.normal(size=3))
        n_dist = 5 if model == "pinhole" else 4
        cameras.append(
            Camera(
                name=f"cam{i + 1}",
                model=model,
                matrix=[[1000 + i, 0, 640.5], [0, 1001 + i, 360.25], [0, 0, 1]],
                distortion=rng.normal(scale=0.05, size=n_dist),
                rotation=rotation,
                translation=rng.normal(size=3),
                image_size=(1280, 720),
            )
        )
    return CameraRig(cameras)


def assert_rigs_equal(a: CameraRig, b: CameraRig, atol: float = 1e-12) -> None:
    assert a.names == b.names
    assert a.models == b.models
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        assert ca.image_size == cb.image_size
        np.testing.assert_array_equal(ca.matrix, cb.matrix)
        np.testing.assert_array_equal(ca.distortion, cb.distortion)
        np.testing.assert_allclose(ca.rotation, cb.rotation, rtol=0, atol=atol)
        np.testing.assert_array_equal(ca.translation, cb.translation)


def test_anipose_round_trip(tmp_path: Path) -> None:
    rig = make_rig("pinhole")
    path = tmp_path / "calibration.toml"
    write_anipose_toml(rig, path)
    data = tomllib.loads(path.read_text())
    assert data["cam_0"]["name"] == "cam1"
    assert len(data["cam_0"]["distortions"]) == 5
    assert_rigs_equal(read_calibration(path), rig)


def test_anipose_fisheye_round_trip(tmp_path: Path) -> None:
    rig = make_rig("fisheye", n=2)
    path = tmp_path / "calibration.toml"
    write_anipose_toml(rig, path)
    assert tomllib.loads(path.read_text())["cam_1"]["fisheye"] is True
    assert_rigs_equal(read_calibration(path), rig)


def test_acinoset_round_trip(tmp_path: Path) -> None:
    rig = make_rig("fisheye", n=4)
    path = tmp_path / "4_cam_scene_sba.json"
    write_acinoset_json(rig, path, timestamp="2024-01-01")
    data = json.loads(path.read_text())
    assert np.shape(data["cameras"][0]["d"]) == (4, 1)
    assert np.shape(data["cameras"][0]["t"]) == (3, 1)
    assert_rigs_equal(read_calibration(path, camera_names=rig.names), rig, atol=0)


def test_acinoset_default_names(tmp_path: Path) -> None:
    path = tmp_path / "scene.json"
    write_acinoset_json(make_rig("fisheye", n=2), path)
    assert read_calibration(path).names == ["cam1", "cam2"]


def test_acinoset_writer_rejects_pinhole(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="fisheye"):
        write_acinoset_json(make_rig("pinhole"), tmp_path / "scene.json")


def test_anipose_reorders_by_name(tmp_path: Path) -> None:
    rig = make_rig("pinhole")
    path = tmp_path / "calibration.toml"
    write_anipose_toml(rig, path)
    out = read_calibration(path, camera_names=["cam3", "cam1", "cam2"])
    assert out.names == ["cam3", "cam1", "cam2"]
    np.testing.assert_array_equal(out["cam3"].translation, rig["cam3"].translation)


def test_anipose_metadata_ignored(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    write_anipose_toml(make_rig("pinhole", n=2), path)
    path.write_text(path.read_text() + '\n[metadata]\nunits = "m"\nnotes = ["a"]\n')
    assert read_calibration(path).names == ["cam1", "cam2"]


def test_anipose_names_differ(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    write_anipose_toml(make_rig("pinhole"), path)
    with pytest.raises(TrialError, match=r"calibration\.toml.*'name'.*missing: \['cam4'\]"):
        read_calibration(path, camera_names=["cam1", "cam2", "cam4"])


def test_acinoset_camera_count(tmp_path: Path) -> None:
    path = tmp_path / "3_cam_scene_sba.json"
    write_acinoset_json(make_rig("fisheye"), path)
    with pytest.raises(TrialError, match=r"3_cam_scene_sba\.json.*'cameras' has 3 cameras.*2"):
        read_calibration(path, camera_names=["cam1", "cam2"])


def test_malformed_json(tmp_path: Path) -> None:
    path = tmp_path / "scene.json"
    path.write_text('{"camera_resolution": [1920, 1080], "cameras": [')
    with pytest.raises(TrialError, match=r"scene\.json: malformed JSON"):
        read_calibration(path)


def test_malformed_toml(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    path.write_text('[cam_0]\nname = "cam1\n')
    with pytest.raises(TrialError, match=r"calibration\.toml: malformed TOML"):
        read_calibration(path)


@pytest.mark.parametrize(
    ("key", "field"),
    [("k", "cameras[1].k"), ("d", "cameras[1].d"), ("r", "cameras[1].r"), ("t", "cameras[1].t")],
)
def test_json_missing_camera_field(tmp_path: Path, key: str, field: str) -> None:
    path = tmp_path / "scene.json"
    write_acinoset_json(make_rig("fisheye", n=2), path)
    data = json.loads(path.read_text())
    del data["cameras"][1][key]
    path.write_text(json.dumps(data))
    with pytest.raises(TrialError, match=rf"scene\.json: missing field '{re.escape(field)}'"):
        read_calibration(path)


def test_json_missing_resolution(tmp_path: Path) -> None:
    path = tmp_path / "scene.json"
    write_acinoset_json(make_rig("fisheye", n=2), path)
    data = json.loads(path.read_text())
    del data["camera_resolution"]
    path.write_text(json.dumps(data))
    with pytest.raises(TrialError, match=r"scene\.json: missing field 'camera_resolution'"):
        read_calibration(path)


def test_json_wrong_matrix_shape(tmp_path: Path) -> None:
    path = tmp_path / "scene.json"
    write_acinoset_json(make_rig("fisheye", n=2), path)
    data = json.loads(path.read_text())
    data["cameras"][0]["k"] = data["cameras"][0]["k"][:2]
    data["cameras"][1]["d"] = [[0.1], [0.2]]
    path.write_text(json.dumps(data))
    with pytest.raises(
        TrialError, match=r"scene\.json: field 'cameras\[0\]\.k': expected 3x3, got shape \(2, 3\)"
    ):
        read_calibration(path)


def test_json_not_a_rotation(tmp_path: Path) -> None:
    path = tmp_path / "scene.json"
    write_acinoset_json(make_rig("fisheye", n=2), path)
    data = json.loads(path.read_text())
    data["cameras"][1]["r"] = (2 * np.eye(3)).tolist()
    path.write_text(json.dumps(data))
    with pytest.raises(TrialError, match=r"'cameras\[1\]\.r': not a rotation matrix"):
        read_calibration(path)


@pytest.mark.parametrize(
    "key", ["name", "size", "matrix", "distortions", "rotation", "translation"]
)
def test_toml_missing_field(tmp_path: Path, key: str) -> None:
    path = tmp_path / "calibration.toml"
    write_anipose_toml(make_rig("pinhole", n=2), path)
    lines = path.read_text().splitlines()
    index = [i for i, line in enumerate(lines) if line.startswith(f"{key} =")][1]
    del lines[index]
    path.write_text("\n".join(lines))
    with pytest.raises(TrialError, match=rf"calibration\.toml: missing field '\[cam_1\]\.{key}'"):
        read_calibration(path)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("matrix", "[[1.0, 0.0], [0.0, 1.0]]", r"'\[cam_0\]\.matrix': expected 3x3"),
        ("rotation", "[0.1, 0.2]", r"'\[cam_0\]\.rotation': expected 3 values"),
        ("translation", "[[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]", r"'\[cam_0\]\.translation'"),
        ("distortions", "[0.1, 0.2, 0.3]", r"'\[cam_0\]\.distortions': expected \[k1, k2, p1"),
        ("size", "[1280]", r"'\[cam_0\]\.size': expected \[width, height\]"),
        ("matrix", '"abc"', r"'\[cam_0\]\.matrix': expected numbers"),
    ],
)
def test_toml_wrong_shapes(tmp_path: Path, key: str, value: str, message: str) -> None:
    path = tmp_path / "calibration.toml"
    write_anipose_toml(make_rig("pinhole", n=2), path)
    lines = path.read_text().splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith(f"{key} ="))
    lines[index] = f"{key} = {value}"
    path.write_text("\n".join(lines))
    with pytest.raises(TrialError, match=rf"calibration\.toml: field {message}"):
        read_calibration(path)


def test_unsupported_suffix(tmp_path: Path) -> None:
    with pytest.raises(TrialError, match=r"calib\.yaml: unsupported calibration file type"):
        read_calibration(tmp_path / "calib.yaml")


def test_shared_calibrations(trial_dir: Path) -> None:
    meta = json.loads((trial_dir / "metadata.json").read_text())
    (path,) = list((trial_dir / "calibration").iterdir())
    rig = read_calibration(path, camera_names=meta["cameras"])
    assert rig.names == meta["cameras"]
    assert set(rig.models) == {"fisheye" if path.suffix == ".json" else "pinhole"}


def test_shared_calibration_round_trip(shared_data: Path, tmp_path: Path) -> None:
    acino = shared_data / "acinoset" / "2017_08_29_top_jules_run1_1" / "calibration"
    rig = read_calibration(next(acino.glob("*.json")))
    write_acinoset_json(rig, tmp_path / "scene.json")
    assert_rigs_equal(read_calibration(tmp_path / "scene.json"), rig, atol=0)
    kinetic = (
        shared_data / "kinetic" / "2009_09_07_arabia_trial06" / "calibration" / "calibration.toml"
    )
    rig = read_calibration(kinetic)
    write_anipose_toml(rig, tmp_path / "calibration.toml")
    assert_rigs_equal(read_calibration(tmp_path / "calibration.toml"), rig)

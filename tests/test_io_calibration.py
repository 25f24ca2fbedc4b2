from __future__ import annotations

import json
import re
import shutil
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from wildmotion.errors import TrialError
from wildmotion.io.calibration import (
    FORMAT_UNITS,
    default_units,
    read_acinoset_json,
    read_anipose_toml,
    read_calibration,
    read_opencv_yaml,
    write_acinoset_json,
    write_anipose_toml,
    write_calibration,
    write_opencv_yaml,
)
from wildmotion.model.cameras import Camera, CameraRig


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
    with pytest.raises(TrialError, match=r"calib\.xml: unsupported calibration file type"):
        read_calibration(tmp_path / "calib.xml")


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


# --- OpenCV YAML (JARVIS) ---------------------------------------------------------------


def scene_points(n: int = 50, seed: int = 3) -> np.ndarray:
    """World points (m) in front of the cameras of ``make_rig``."""
    rng = np.random.default_rng(seed)
    return rng.normal(scale=0.3, size=(n, 3))


def write_jarvis_file(path: Path, camera: Camera, mm: bool = True, **replace: object) -> None:
    """Write one camera as JARVIS does, with cv2.FileStorage: K^T, R^T, T in mm.

    ``replace`` overrides a node's value; ``None`` leaves the node out.
    """
    nodes: dict[str, object] = {
        "intrinsicMatrix": camera.matrix.T.copy(),
        "distortionCoefficients": camera.distortion.reshape(1, -1),
        "R": camera.rotation.T.copy(),
        "T": camera.translation.reshape(3, 1) * (1000.0 if mm else 1.0),
    }
    nodes.update(replace)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in nodes.items():
        if value is not None:
            fs.write(key, value)
    fs.release()


def pinhole_front_rig(n: int = 3) -> CameraRig:
    """Pinhole cameras about 3 m from the origin, looking at it."""
    cameras = []
    for i in range(n):
        angle = 2 * np.pi * i / n
        centre = np.array([3 * np.cos(angle), 3 * np.sin(angle), 1.0])
        forward = -centre / np.linalg.norm(centre)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rot = np.stack([right, down, forward])
        cameras.append(
            Camera(
                f"Camera_{i}",
                "pinhole",
                [[1200.0 + i, 0, 640.5], [0, 1199.0, 512.25], [0, 0, 1]],
                [-0.1, 0.05, 0.001, -0.002, 0.01],
                rot,
                -rot @ centre,
                (1280, 1024),
            )
        )
    return CameraRig(cameras)


def test_opencv_yaml_round_trip(tmp_path: Path) -> None:
    rig = pinhole_front_rig()
    folder = tmp_path / "calib"
    paths = write_opencv_yaml(rig, folder)
    assert [p.name for p in paths] == ["Camera_0.yaml", "Camera_1.yaml", "Camera_2.yaml"]
    assert paths[0].read_text().startswith("%YAML")
    fs = cv2.FileStorage(str(paths[1]), cv2.FILE_STORAGE_READ)
    # JARVIS layout: K and R transposed, T in millimetres
    np.testing.assert_allclose(fs.getNode("intrinsicMatrix").mat()[2, :2], [640.5, 512.25])
    np.testing.assert_allclose(fs.getNode("R").mat(), rig[1].rotation.T, atol=1e-15)
    np.testing.assert_allclose(fs.getNode("T").mat().ravel(), rig[1].translation * 1000)
    assert fs.getNode("distortionCoefficients").mat().shape == (1, 5)
    fs.release()
    back = read_calibration(folder)
    assert back.names == rig.names
    assert back.models == ("pinhole",) * 3
    assert [c.image_size for c in back.cameras] == [(1280, 1024)] * 3
    for a, b in zip(back.cameras, rig.cameras, strict=True):
        np.testing.assert_allclose(a.center, b.center, rtol=0, atol=1e-12)
    pts = scene_points()
    np.testing.assert_allclose(back.project(pts), rig.project(pts), rtol=0, atol=1e-6)


def test_opencv_yaml_units(tmp_path: Path) -> None:
    rig = pinhole_front_rig(2)
    write_opencv_yaml(rig, tmp_path / "m", units="m")
    write_opencv_yaml(rig, tmp_path / "cm", units=0.01)
    pts = scene_points()
    for folder, units in (("m", "m"), ("cm", "cm"), ("cm", 0.01)):
        back = read_calibration(tmp_path / folder, units=units)
        np.testing.assert_allclose(back.project(pts), rig.project(pts), rtol=0, atol=1e-6)
    wrong = read_calibration(tmp_path / "m")  # default mm: 1000 times too close
    np.testing.assert_allclose(wrong[0].center, rig[0].center / 1000, rtol=1e-12)
    with pytest.raises(TrialError, match="unknown length unit 'inch'"):
        read_calibration(tmp_path / "m", units="inch")
    with pytest.raises(TrialError, match="positive number"):
        read_opencv_yaml(tmp_path / "m", units=-1.0)


def test_jarvis_file_convention(tmp_path: Path) -> None:
    """A file written the JARVIS way projects as JARVIS' row-vector formula does."""
    cam = pinhole_front_rig(1)[0]
    cam = Camera(
        cam.name, "pinhole", cam.matrix, np.zeros(5), cam.rotation, cam.translation, (1, 1)
    )
    path = tmp_path / "Camera_T.yaml"
    write_jarvis_file(path, cam)
    rig = read_opencv_yaml(path)
    assert rig.names == ["Camera_T"]
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    k_file, r_file, t_file = (fs.getNode(k).mat() for k in ("intrinsicMatrix", "R", "T"))
    fs.release()
    pts_mm = scene_points() * 1000
    # JARVIS: [X, 1] @ [R_file; T^T] @ K_file, then divide by the third column
    h = np.hstack([pts_mm, np.ones((len(pts_mm), 1))]) @ np.vstack([r_file, t_file.T]) @ k_file
    expected = h[:, :2] / h[:, 2:]
    np.testing.assert_allclose(rig.project(pts_mm / 1000)[0], expected, rtol=0, atol=1e-6)


def test_opencv_yaml_image_size(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    cam = pinhole_front_rig(1)[0]
    path = tmp_path / "cam.yaml"
    write_jarvis_file(path, cam)
    assert read_opencv_yaml(path, image_size=(1280, 1024))[0].image_size == (1280, 1024)
    with caplog.at_level("WARNING"):
        # twice the principal point (640.5, 512.25), rounded
        assert read_opencv_yaml(path)[0].image_size == (1281, 1024)
    assert "twice the principal point" in caplog.text


def test_opencv_yaml_select_cameras(tmp_path: Path) -> None:
    rig = pinhole_front_rig()
    folder = tmp_path / "calib"
    write_opencv_yaml(rig, folder)
    (folder / "Extrinsics").mkdir()  # JARVIS' sub-folders are ignored
    (folder / "notes.txt").write_text("not a calibration")
    out = read_calibration(folder, camera_names=["Camera_2", "Camera_0"])
    assert out.names == ["Camera_2", "Camera_0"]
    np.testing.assert_allclose(out["Camera_2"].translation, rig["Camera_2"].translation)
    with pytest.raises(TrialError, match=r"calib: no calibration file for cameras \['cam9'\]"):
        read_calibration(folder, camera_names=["Camera_0", "cam9"])


def test_opencv_yaml_writer_rejects_fisheye(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="pinhole cameras only"):
        write_opencv_yaml(make_rig("fisheye", n=1), tmp_path)


def not_orthonormal(cam: Camera) -> np.ndarray:
    return cam.rotation.T * 1.01


@pytest.mark.parametrize(
    ("replace", "message"),
    [
        ({"R": None}, r"cam\.yaml: missing field 'R'"),
        ({"T": None}, r"cam\.yaml: missing field 'T'"),
        ({"intrinsicMatrix": None}, r"cam\.yaml: missing field 'intrinsicMatrix'"),
        ({"distortionCoefficients": None}, r"cam\.yaml: missing field 'distortionCoefficients'"),
        ({"T": np.ones((2, 1))}, r"cam\.yaml: field 'T': expected 3 values, got shape \(2, 1\)"),
        ({"R": np.eye(2)}, r"cam\.yaml: field 'R': expected 3x3, got shape \(2, 2\)"),
        ({"R": "not_orthonormal"}, r"cam\.yaml: field 'R': not a rotation matrix"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, r"cam\.yaml: field 'R': not a rotation matrix"),
        ({"distortionCoefficients": np.zeros((1, 8))}, r"'distortionCoefficients': expected 1x5"),
        ({"intrinsicMatrix": "untransposed"}, r"'intrinsicMatrix': expected K transposed"),
        ({"T": "a string"}, r"cam\.yaml: field 'T': expected an !!opencv-matrix"),
        ({"image_width": 1280}, r"image_width and image_height must be given together"),
        ({"image_width": -5, "image_height": 5}, r"'image_width': expected a positive whole"),
    ],
)
def test_opencv_yaml_errors(tmp_path: Path, replace: dict, message: str) -> None:
    cam = pinhole_front_rig(1)[0]
    derived = {"not_orthonormal": not_orthonormal(cam), "untransposed": cam.matrix}
    replace = {k: derived.get(v, v) if isinstance(v, str) else v for k, v in replace.items()}
    path = tmp_path / "cam.yaml"
    write_jarvis_file(path, cam, **replace)
    with pytest.raises(TrialError, match=message):
        read_calibration(tmp_path)


def test_opencv_yaml_bad_files(tmp_path: Path) -> None:
    with pytest.raises(TrialError, match=r"empty: no OpenCV calibration files \(\*\.yaml"):
        (tmp_path / "empty").mkdir()
        read_calibration(tmp_path / "empty")
    bad = tmp_path / "bad" / "cam1.yaml"
    bad.parent.mkdir()
    bad.write_text("%YAML:1.0\n---\nR: [1, 2\n")
    with pytest.raises(TrialError, match=r"cam1\.yaml: not an OpenCV FileStorage YAML file"):
        read_calibration(bad.parent)
    bad.write_text("")
    with pytest.raises(TrialError, match=r"cam1\.yaml: not an OpenCV FileStorage YAML file"):
        read_calibration(bad)
    plain = tmp_path / "plain.yaml"
    fs = cv2.FileStorage(str(plain), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", np.eye(3))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    with pytest.raises(TrialError, match=r"plain\.yaml: .*plain OpenCV intrinsics file"):
        read_calibration(plain)
    with pytest.raises(TrialError, match=r"nowhere\.yaml: calibration file not found"):
        read_calibration(tmp_path / "nowhere.yaml")


def test_write_calibration_chooses_the_format_by_suffix(tmp_path: Path) -> None:
    pinhole, fisheye = make_rig("pinhole"), make_rig("fisheye")
    points = np.random.default_rng(1).normal(size=(20, 3)) + [0.0, 0.0, 8.0]
    for rig, path in (
        (pinhole, tmp_path / "rig.toml"),
        (fisheye, tmp_path / "scene.json"),
        (pinhole, tmp_path / "jarvis"),  # a folder of <camera>.yaml files
    ):
        write_calibration(rig, path)
        back = read_calibration(path, rig.names)
        np.testing.assert_allclose(back.project(points), rig.project(points), atol=1e-6)
    assert sorted(p.name for p in (tmp_path / "jarvis").iterdir()) == [
        "cam1.yaml",
        "cam2.yaml",
        "cam3.yaml",
    ]
    with pytest.raises(ValueError, match="rig.json.*fisheye.*write a .toml"):
        write_calibration(pinhole, tmp_path / "rig.json")
    with pytest.raises(ValueError, match="unsupported calibration output.*.toml"):
        write_calibration(pinhole, tmp_path / "rig.yaml")
    assert not (tmp_path / "rig.json").exists() and not (tmp_path / "rig.yaml").exists()


# --- units of every format ------------------------------------------------------------------


def test_every_format_has_its_default_unit(tmp_path: Path) -> None:
    (tmp_path / "jarvis").mkdir()
    assert default_units(tmp_path / "calibration.toml") == "m"
    assert default_units(tmp_path / "4_cam_scene_sba.json") == "m"
    assert default_units(tmp_path / "jarvis") == default_units(tmp_path / "cam1.yaml") == "mm"
    assert set(FORMAT_UNITS.values()) <= {"m", "mm"}
    with pytest.raises(TrialError, match=r"calib\.xml: unsupported calibration file type"):
        default_units(tmp_path / "calib.xml")


@pytest.mark.parametrize(("units", "factor"), [("mm", 1000.0), ("cm", 100.0), (0.001, 1000.0)])
def test_anipose_units(tmp_path: Path, units: str | float, factor: float) -> None:
    rig = make_rig("pinhole")
    path = tmp_path / "calibration.toml"
    write_anipose_toml(rig, path, units=units)
    t_file = tomllib.loads(path.read_text())["cam_1"]["translation"]
    np.testing.assert_allclose(t_file, rig[1].translation * factor, rtol=1e-12)
    for back in (read_calibration(path, units=units), read_anipose_toml(path, units=units)):
        for a, b in zip(back.cameras, rig.cameras, strict=True):
            np.testing.assert_allclose(a.translation, b.translation, rtol=1e-12)
    # read in the format's own unit (metres), the rig is `factor` times too large
    wrong = read_calibration(path)
    np.testing.assert_allclose(wrong[0].center, rig[0].center * factor, rtol=1e-12)


def test_acinoset_units(tmp_path: Path) -> None:
    rig = make_rig("fisheye", n=2)
    path = tmp_path / "scene.json"
    write_acinoset_json(rig, path, units="mm")
    t_file = np.ravel(json.loads(path.read_text())["cameras"][0]["t"])
    np.testing.assert_allclose(t_file, rig[0].translation * 1000, rtol=1e-12)
    for back in (read_calibration(path, units="mm"), read_acinoset_json(path, units="mm")):
        np.testing.assert_allclose(back[1].translation, rig[1].translation, rtol=1e-12)
    np.testing.assert_allclose(
        read_calibration(path)[1].translation, rig[1].translation * 1000, rtol=1e-12
    )


def test_the_default_unit_reads_metres_exactly(tmp_path: Path) -> None:
    rig = make_rig("pinhole")
    write_anipose_toml(rig, tmp_path / "a.toml", units="m")
    assert_rigs_equal(read_calibration(tmp_path / "a.toml", units="m"), rig)
    assert_rigs_equal(read_calibration(tmp_path / "a.toml", units=None), rig)


def test_an_unknown_unit_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    write_anipose_toml(make_rig("pinhole"), path)
    with pytest.raises(TrialError, match=r"calibration\.toml: unknown length unit 'inch'"):
        read_calibration(path, units="inch")
    with pytest.raises(ValueError, match="unknown length unit"):
        write_anipose_toml(make_rig("pinhole"), path, units="inch")


def test_anipose_names_differ_shows_the_tables(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    write_anipose_toml(make_rig("pinhole", n=2), path)
    with pytest.raises(TrialError) as err:
        read_calibration(path, camera_names=["camA", "camB"])
    message = str(err.value)
    assert "[cam_0] name = 'cam1', [cam_1] name = 'cam2'" in message
    assert "metadata.json 'cameras'" in message


def test_trial_calibration_units_apply_to_anipose(shared_data: Path, tmp_path: Path) -> None:
    from wildmotion.io.trial import read_trial

    source = shared_data / "kinetic" / "2009_09_07_arabia_trial06"
    folder = Path(shutil.copytree(source, tmp_path / "trial"))
    metres = read_trial(folder).rig
    toml = folder / "calibration" / "calibration.toml"
    write_anipose_toml(read_anipose_toml(toml), toml, units="mm")
    meta = json.loads((folder / "metadata.json").read_text())
    meta["calibration_units"] = "mm"
    (folder / "metadata.json").write_text(json.dumps(meta))
    back = read_trial(folder).rig
    for a, b in zip(back.cameras, metres.cameras, strict=True):
        np.testing.assert_allclose(a.translation, b.translation, rtol=1e-12)

"""Calibration sanity before the fit: a calibration that cannot be right is an error."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from wildmotion.api import load_trial
from wildmotion.errors import TrialError
from wildmotion.estimation import rig_checks
from wildmotion.estimation.rig_checks import check_rig, rig_findings
from wildmotion.io.calibration import (
    FORMAT_UNITS,
    LENGTH_UNITS,
    read_anipose_toml,
    write_anipose_toml,
)
from wildmotion.io.trial import read_trial
from wildmotion.model.cameras import CameraRig
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import make_synthetic_trial


@pytest.fixture(scope="module")
def synthetic_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean five-camera synthetic trial folder (copied by each test before breaking it)."""
    trial = make_synthetic_trial(n_frames=20, n_cameras=5, seed=0)
    return write_synthetic_trial(trial, tmp_path_factory.mktemp("rig") / "synthetic")


@pytest.fixture
def folder(synthetic_folder: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(synthetic_folder, tmp_path / "trial"))


def calibration(folder: Path) -> Path:
    return folder / "calibration" / "calibration.toml"


def edit_rig(folder: Path, edit: Callable[[CameraRig], None], units: str = "m") -> None:
    rig = read_anipose_toml(calibration(folder))
    edit(rig)
    write_anipose_toml(rig, calibration(folder), units=units)


def edit_metadata(folder: Path, **changes: object) -> None:
    path = folder / "metadata.json"
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))


def turn(rig: CameraRig, name: str, degrees: float, axis: tuple[float, float, float]) -> None:
    """Turn a camera about its centre by ``degrees`` about ``axis`` (camera frame)."""
    cam = rig[name]
    centre = cam.center
    rotation, _ = cv2.Rodrigues(np.radians(degrees) * np.asarray(axis, dtype=float))
    cam.rotation = rotation @ cam.rotation
    cam.translation = -cam.rotation @ centre


def levels(folder: Path, **kwargs: object) -> list[tuple[str, str, tuple[str, ...]]]:
    return [(f.level, f.check, f.cameras) for f in rig_findings(load_trial(folder), **kwargs)]


def test_a_clean_synthetic_trial_passes(folder: Path) -> None:
    assert check_rig(load_trial(folder), 0.5) == []


def test_a_flipped_translation_is_an_error_naming_the_camera(folder: Path) -> None:
    def flip(rig: CameraRig) -> None:
        rig["cam3"].translation = -rig["cam3"].translation

    edit_rig(folder, flip)
    trial = load_trial(folder)
    with pytest.raises(TrialError) as err:
        check_rig(trial, 0.5)
    message = str(err.value)
    assert "camera cam3 disagrees with the other cameras" in message
    assert "behind the camera" in message
    assert "--camera-weight cam3=0" in message and "'cam_sync'" in message
    assert "cam3DLC_synthetic.csv" in message and "table named 'cam3'" in message
    assert [f.cameras for f in rig_findings(trial) if f.level == "error"] == [("cam3",)]


def test_a_camera_of_weight_zero_only_warns(folder: Path) -> None:
    def flip(rig: CameraRig) -> None:
        rig["cam3"].translation = -rig["cam3"].translation

    edit_rig(folder, flip)
    warnings = check_rig(load_trial(folder), 0.5, camera_weights={"cam3": 0.0})
    assert len(warnings) == 1 and "camera cam3 disagrees" in warnings[0]
    assert "camera weight 0" in warnings[0]


def test_a_camera_turned_by_two_degrees_is_a_warning_not_an_error(folder: Path) -> None:
    # ~50 px on this rig (8 m, f ~1400 px): beyond the 40 px warning, under the 100 px error
    edit_rig(folder, lambda rig: turn(rig, "cam2", 2.0, (0.6, 0.8, 0.0)))
    warnings = check_rig(load_trial(folder), 0.5)
    assert len(warnings) == 1
    assert "camera cam2 disagrees with the other cameras" in warnings[0]


def test_an_image_size_smaller_than_the_detections_is_an_error(folder: Path) -> None:
    def shrink(rig: CameraRig) -> None:
        rig["cam4"].image_size = (640, 360)

    edit_rig(folder, shrink)
    trial = load_trial(folder)
    detections = trial.keypoints.sel(view="cam4").to_numpy()
    beyond = int(
        (
            (trial.likelihood.sel(view="cam4").to_numpy() > 0.5)
            & ((detections[..., 0] > 640 * 1.02) | (detections[..., 1] > 360 * 1.02))
        ).sum()
    )
    assert beyond > 10
    with pytest.raises(TrialError) as err:
        check_rig(trial, 0.5)
    message = str(err.value)
    assert "cam4DLC_synthetic.csv: camera cam4" in message
    assert f"{beyond} of its" in message
    assert "image size 640x360 px" in message and "calibration.toml" in message
    assert "the worst is (" in message and "row " in message


def test_a_few_detections_just_outside_only_warn(folder: Path) -> None:
    trial = load_trial(folder)
    keypoints = trial.keypoints.copy()
    keypoints[0, 0, 0] = [trial.rig["cam1"].image_size[0] + 100.0, 10.0]
    trial.keypoints = keypoints
    trial.likelihood[0, 0, 0] = 1.0
    findings = rig_checks.detections_outside_image(trial, 0.5)
    assert [(f.level, f.cameras) for f in findings] == [("warning", ("cam1",))]


def test_two_cameras_with_the_same_pose_are_an_error(folder: Path) -> None:
    def copy(rig: CameraRig) -> None:
        rig["cam3"].rotation = rig["cam2"].rotation.copy()
        rig["cam3"].translation = rig["cam2"].translation.copy()

    edit_rig(folder, copy)
    with pytest.raises(TrialError, match="cameras cam2 and cam3 have the same pose"):
        check_rig(load_trial(folder), 0.5)
    assert ("error", "identical poses", ("cam2", "cam3")) in levels(folder)


def test_an_anipose_file_in_millimetres(folder: Path) -> None:
    metres = load_trial(folder).rig
    edit_rig(folder, lambda rig: None, units="mm")
    # read as metres (the format's default), the animal is 1000 times the cheetah's size
    with pytest.raises(TrialError) as err:
        check_rig(load_trial(folder), 0.5)
    message = str(err.value)
    assert "metadata.json" in message and "times the size of model 'cheetah'" in message
    assert 'set "calibration_units": "mm"' in message
    assert levels(folder) == [("error", "scale", ())]
    # without a body model, the far-camera check names the unit
    findings = rig_findings(read_trial(folder))
    assert [(f.level, f.check) for f in findings] == [("error", "far cameras")]
    assert 'set "calibration_units": "mm"' in findings[0].message
    assert "km from the triangulated animal" in findings[0].message
    # with calibration_units "mm" it reads right
    edit_metadata(folder, calibration_units="mm")
    trial = load_trial(folder)
    assert check_rig(trial, 0.5) == []
    for a, b in zip(trial.rig.cameras, metres.cameras, strict=True):
        np.testing.assert_allclose(a.translation, b.translation, rtol=1e-12)


def test_one_camera_in_millimetres_among_metres(folder: Path) -> None:
    def millimetres(rig: CameraRig) -> None:
        rig["cam5"].translation = rig["cam5"].translation * 1000

    edit_rig(folder, millimetres)
    with pytest.raises(TrialError) as err:
        check_rig(load_trial(folder), 0.5)
    message = str(err.value)
    assert "camera cam5 is" in message and "km from the triangulated animal" in message
    assert "1000 times too large" in message


def test_swapped_camera_names_are_an_error_showing_the_mapping(folder: Path) -> None:
    def swap(rig: CameraRig) -> None:
        first, fourth = rig["cam1"], rig["cam4"]
        first.name, fourth.name = "cam4", "cam1"

    edit_rig(folder, swap)
    with pytest.raises(TrialError) as err:
        check_rig(load_trial(folder), 0.5)
    message = str(err.value)
    assert "cameras cam1 and cam4 look swapped" in message
    assert "cam1: pose file cam1DLC_synthetic.csv, calibration calibration.toml table" in message
    assert levels(folder) == [("error", "swapped names", ("cam1", "cam4"))]


def test_swapped_cameras_of_an_acinoset_file_by_the_metadata_order(
    shared_data: Path, tmp_path: Path
) -> None:
    # an AcinoSet scene file has no names: metadata.json 'cameras' names them in file order
    source = shared_data / "acinoset" / "2017_08_29_top_phantom_run1_1"
    folder = Path(shutil.copytree(source, tmp_path / "trial"))
    cameras = json.loads((folder / "metadata.json").read_text())["cameras"]
    cameras[0], cameras[1] = cameras[1], cameras[0]
    edit_metadata(folder, cameras=cameras)
    with pytest.raises(TrialError) as err:
        check_rig(load_trial(folder), 0.5)
    message = str(err.value)
    assert f"cameras {cameras[0]} and {cameras[1]} look swapped" in message
    assert "cameras[0] (named by metadata.json 'cameras' order)" in message


def test_two_cameras_that_do_not_agree_at_all(folder: Path) -> None:
    trial = load_trial(folder)
    keep = ["cam1", "cam2"]
    trial.rig = CameraRig([trial.rig[c] for c in keep])
    trial.keypoints = trial.keypoints.sel(view=keep)
    trial.likelihood = trial.likelihood.sel(view=keep)
    assert check_rig(trial, 0.5) == []
    trial.rig["cam2"].translation = -trial.rig["cam2"].translation
    with pytest.raises(TrialError, match=r"only \d+ of the \d+ points .* triangulate"):
        check_rig(trial, 0.5)


def test_the_unit_tables_match_the_reader() -> None:
    assert rig_checks._UNITS == LENGTH_UNITS
    assert rig_checks._SUFFIX_UNITS == {
        ".toml": FORMAT_UNITS["Anipose TOML"],
        ".json": FORMAT_UNITS["AcinoSet JSON"],
    }
    assert rig_checks._YAML_UNITS == FORMAT_UNITS["OpenCV YAML (JARVIS)"]


def test_a_pose_file_of_an_unknown_camera_shows_the_mapping(folder: Path) -> None:
    pose = folder / "pose_2d"
    (pose / "cam2DLC_synthetic.csv").rename(pose / "camBDLC_synthetic.csv")
    with pytest.raises(TrialError) as err:
        read_trial(folder)
    message = str(err.value)
    assert "no pose file for cameras ['cam2']" in message
    assert "matched to cameras: {'cam1': ['cam1DLC_synthetic.csv'], 'cam2': []" in message


def test_shared_trials_pass_without_warnings(trial_dir: Path) -> None:
    trial = load_trial(trial_dir)
    assert rig_findings(trial, 0.5) == []
    assert check_rig(trial, 0.5) == []

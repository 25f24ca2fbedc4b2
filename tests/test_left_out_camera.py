"""The left-out-camera check: cameras removed from a trial, errors, the table, the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import wildmotion as wm
from wildmotion.cli.main import app
from wildmotion.left_out import (
    keypoint_medians,
    left_out_errors,
    left_out_keypoint_errors,
    left_out_record,
    left_out_table,
    with_measured_lengths,
    without_cameras,
)
from wildmotion.synthetic.folder import synthesise_trial

runner = CliRunner()


@pytest.fixture(scope="module")
def synthetic_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 30-frame, 4-camera synthetic gallop (3 px detection noise, 5 % outliers)."""
    folder = tmp_path_factory.mktemp("left_out") / "gallop"
    synthesise_trial(folder, n_frames=30, n_cameras=4, seed=3)
    return folder


def test_without_cameras_removes_every_trace(synthetic_trial: Path) -> None:
    trial = wm.load_trial(synthetic_trial)
    dropped = trial.camera_names[1]
    other = without_cameras(trial, [dropped])
    keep = [c for c in trial.camera_names if c != dropped]
    assert other.camera_names == keep
    assert list(other.keypoints["view"].values) == keep
    assert list(other.likelihood["view"].values) == keep
    assert set(other.frame_offsets) == set(keep) and set(other.pose_files) == set(keep)
    np.testing.assert_array_equal(
        other.keypoints.sel(view=keep[0]).to_numpy(), trial.keypoints.sel(view=keep[0]).to_numpy()
    )
    assert trial.n_views == 4  # the original is untouched
    assert other.model is trial.model


def test_without_cameras_refuses_unknown_or_all(synthetic_trial: Path) -> None:
    trial = wm.load_trial(synthetic_trial)
    with pytest.raises(ValueError, match="no camera \\['camX'\\]"):
        without_cameras(trial, ["camX"])
    with pytest.raises(ValueError, match="leaves no camera"):
        without_cameras(trial, trial.camera_names)


def test_left_out_errors_measure_pixels(synthetic_trial: Path) -> None:
    trial = wm.load_trial(synthetic_trial)
    camera = trial.rig[0]
    rng = np.random.default_rng(0)
    centre = -camera.rotation.T @ camera.translation + 8.0 * camera.rotation[2]  # 8 m ahead
    points = centre + rng.normal(scale=0.3, size=(5, 3, 3))
    detections = camera.project(points) + np.array([3.0, 4.0])  # 5 px off
    likelihood = np.full((5, 3), 0.9)
    likelihood[0, 0] = 0.5  # at the threshold: not counted
    errors = left_out_errors(camera, points, detections, likelihood, 0.5)
    assert errors.size == 14
    np.testing.assert_allclose(errors, 5.0, atol=1e-9)
    behind = points.copy()
    behind[1, 1] = 2 * camera.center - centre  # 8 m behind the camera
    errors = left_out_errors(camera, behind, detections, likelihood, 0.5)
    assert np.isinf(errors).sum() == 1  # counted, as an infinite error


def test_keypoint_errors_keep_the_layout(synthetic_trial: Path) -> None:
    trial = wm.load_trial(synthetic_trial)
    camera = trial.rig[0]
    centre = camera.center + 8.0 * camera.rotation[2]
    points = np.broadcast_to(centre, (2, 3, 3)).copy()
    detections = camera.project(points)
    detections[0, 1] += [0.0, 6.0]
    likelihood = np.ones((2, 3))
    likelihood[1, 2] = 0.0
    errors = left_out_keypoint_errors(camera, points, detections, likelihood, 0.5)
    assert errors.shape == (2, 3) and np.isnan(errors[1, 2])
    assert errors[0, 1] == pytest.approx(6.0) and errors[0, 0] == pytest.approx(0.0, abs=1e-9)
    medians = keypoint_medians([errors, errors], ["a", "b", "c"])
    assert medians == pytest.approx({"a": 0.0, "b": 3.0, "c": 0.0}, abs=1e-9)


def test_table_marks_the_worst_camera() -> None:
    table = left_out_table(
        {"a": np.array([1.0, 2.0, 3.0]), "b": np.array([10.0, 20.0]), "c": np.array([])}
    )
    assert table.loc["a", "median_px"] == pytest.approx(2.0)
    assert table.loc["b", "median_px"] == pytest.approx(15.0)
    assert table.loc["c", "n"] == 0 and np.isnan(table.loc["c", "median_px"])
    assert list(table.index[table["worst"]]) == ["b"]
    assert table.attrs["median_px"] == pytest.approx(8.5)  # over the cameras with detections
    record = left_out_record(table)
    assert record["cameras"][2]["median_px"] is None  # JSON has no NaN
    json.dumps(record, allow_nan=False)


def test_left_out_camera_on_a_synthetic_gallop(synthetic_trial: Path) -> None:
    trial = wm.load_trial(synthetic_trial)
    seen = []
    table = wm.left_out_camera(trial, progress=seen.append)
    assert list(table.index) == trial.camera_names
    assert [p.done for p in seen] == [0, 1, 2, 3, 4]
    # 3 px detection noise (median norm about 3.5 px) plus the fit's own error: a fit of the
    # other three cameras predicts each camera within a few px
    assert (table["median_px"] < 8.0).all(), table
    assert (table["n"] > 0.8 * 30 * len(trial.keypoint_names)).all()
    assert table["worst"].sum() == 1
    assert table.attrs["median_px"] == pytest.approx(float(table["median_px"].median()))
    per_keypoint = table.attrs["keypoint_median_px"]
    assert list(per_keypoint) == trial.keypoint_names
    assert all(0 < v < 10.0 for v in per_keypoint.values()), per_keypoint


def test_left_out_camera_drops_the_camera_weight(synthetic_trial: Path) -> None:
    trial = wm.load_trial(synthetic_trial)
    cam = trial.camera_names[0]
    options = wm.FteOptions(camera_weights={cam: 0.5})
    table = wm.left_out_camera(trial, options=options, cameras=[cam])
    assert list(table.index) == [cam] and table.loc[cam, "median_px"] < 8.0


def test_check_cameras_command(synthetic_trial: Path, tmp_path: Path) -> None:
    out = tmp_path / "cameras.json"
    cam = "cam2"
    result = runner.invoke(
        app, ["check-cameras", str(synthetic_trial), "--camera", cam, "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "median over the cameras" in result.output and cam in result.output
    written = json.loads(out.read_text())
    assert [c["camera"] for c in written["cameras"]] == [cam]
    assert written["cameras"][0]["worst"] is True and written["median_px"] < 8.0


def test_check_cameras_refuses_an_unknown_camera(synthetic_trial: Path) -> None:
    result = runner.invoke(app, ["check-cameras", str(synthetic_trial), "--camera", "nope"])
    assert result.exit_code != 0
    assert "no camera ['nope']" in result.output


def test_measured_lengths_come_from_the_cameras_fitted(synthetic_trial: Path) -> None:
    """Lengths measured without one camera: near the truth (the model's own), used by the fit."""
    trial = wm.load_trial(synthetic_trial)
    cam = trial.camera_names[0]
    fewer = with_measured_lengths(without_cameras(trial, [cam]))
    subject = trial.subject or trial.body_model().default_subject
    true = trial.body_model().parameters(subject)
    measured = fewer.body_model().parameters(subject)
    assert not np.allclose(measured.length, true.length)  # measured, not copied
    np.testing.assert_allclose(measured.length, true.length, rtol=0.15)  # 30 frames, 3 views
    np.testing.assert_allclose(measured.mass, true.mass)  # masses kept
    np.testing.assert_allclose(measured.radius / measured.length, true.radius / true.length)
    table = wm.left_out_camera(trial, cameras=[cam], measure_lengths=True)
    assert list(table.index) == [cam] and table.loc[cam, "median_px"] < 8.0

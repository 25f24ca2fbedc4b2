"""The movement export (io/movement.py, `wildmotion export --format movement`).

movement itself is checked in the side environment (.ci/run makes .sideenv): it opens the file
as movement opens a netCDF poses dataset, validates it and computes with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from test_io_export import _estimate, run_side
from typer.testing import CliRunner

import wildmotion as wm
from wildmotion.io.export import export_estimate
from wildmotion.io.movement import MOVEMENT_FILE, movement_dataset

runner = CliRunner()


def test_movement_dataset_has_the_poses_layout():
    ds = _estimate()
    poses = movement_dataset(ds)
    assert poses["position"].dims == ("time", "space", "keypoints", "individuals")
    assert poses["confidence"].dims == ("time", "keypoints", "individuals")
    assert poses["keypoints"].values.tolist() == ["nose", "paw"]
    assert poses["individuals"].values.tolist() == ["jules"]
    assert poses["space"].values.tolist() == ["x", "y", "z"]
    np.testing.assert_allclose(poses["time"], np.arange(100, 105) / 200.0)
    np.testing.assert_array_equal(poses["frame"], np.arange(100, 105))
    np.testing.assert_array_equal(
        poses["position"].sel(individuals="jules").transpose("time", "keypoints", "space"),
        ds["position"].transpose("frame", "keypoint", "space"),
    )
    # mean likelihood of the detections above the threshold: nose 1 (2 views), paw 0.8 (1 view)
    np.testing.assert_allclose(poses["confidence"].sel(keypoints="nose"), 1.0)
    np.testing.assert_allclose(poses["confidence"].sel(keypoints="paw"), 0.8)
    assert poses.attrs["ds_type"] == "poses" and poses.attrs["source_software"] == "wildmotion"
    assert poses.attrs["fps"] == 200.0 and poses.attrs["time_unit"] == "seconds"


def test_confidence_is_nan_where_no_camera_saw_the_marker():
    ds = _estimate()
    ds["likelihood"][2] = 0.1
    confidence = movement_dataset(ds)["confidence"].to_numpy()[..., 0]
    assert np.isnan(confidence[2]).all() and np.isfinite(np.delete(confidence, 2, axis=0)).all()
    assert np.isnan(movement_dataset(ds.drop_vars("likelihood"))["confidence"]).all()


def test_export_movement_writes_only_its_file(tmp_path: Path):
    written = export_estimate(_estimate(), tmp_path, formats=["movement"])
    assert written == [tmp_path / MOVEMENT_FILE]
    assert sorted(p.name for p in tmp_path.iterdir()) == [MOVEMENT_FILE]
    with xr.open_dataset(tmp_path / MOVEMENT_FILE, engine="h5netcdf") as back:
        xr.testing.assert_identical(back.load(), movement_dataset(_estimate()))


_MOVEMENT_OPENS = """
import json, sys
import numpy as np
import xarray as xr
import movement
from movement.io import load_poses
from movement.kinematics import compute_velocity
from movement.filtering import filter_by_confidence
from movement.validators.datasets import ValidPosesInputs

ds = xr.open_dataset(sys.argv[1])  # as movement opens its own netCDF files
assert ds.attrs["ds_type"] == "poses"
ValidPosesInputs.validate(ds)
position = ds["position"].to_numpy()
rebuilt = load_poses.from_numpy(  # movement's full validation of the arrays
    position_array=position,
    confidence_array=ds["confidence"].to_numpy(),
    individual_names=ds["individuals"].values.tolist(),
    keypoint_names=ds["keypoints"].values.tolist(),
    fps=float(ds.attrs["fps"]),
    source_software=ds.attrs["source_software"],
)
velocity = compute_velocity(ds["position"])
kept = filter_by_confidence(ds["position"], ds["confidence"], threshold=0.9)
print(json.dumps({
    "version": movement.__version__,
    "dims": list(ds["position"].dims),
    "rebuilt_equal": bool(np.array_equal(rebuilt["position"].to_numpy(), position, equal_nan=True)),
    "velocity_shape": list(velocity.shape),
    "paw_kept": int(np.isfinite(kept.sel(keypoints="paw").to_numpy()).sum()),
    "nose_kept": int(np.isfinite(kept.sel(keypoints="nose").to_numpy()).sum()),
    "position": np.nan_to_num(position).tolist(),
    "attrs": {k: str(v) for k, v in ds.attrs.items()},
}))
"""


def test_movement_opens_the_export(tmp_path: Path):
    """movement 0.15 (side environment) opens, validates and computes with the export."""
    ds = _estimate()
    export_estimate(ds, tmp_path, formats="movement")
    read = run_side(_MOVEMENT_OPENS, str(tmp_path / MOVEMENT_FILE))
    assert read["version"].startswith("0.15")
    assert read["dims"] == ["time", "space", "keypoints", "individuals"]
    assert read["rebuilt_equal"] and read["velocity_shape"] == [5, 3, 2, 1]
    assert read["nose_kept"] == 15 and read["paw_kept"] == 0  # confidence 1 and 0.8
    position = ds["position"].transpose("frame", "space", "keypoint").to_numpy()[..., None]
    np.testing.assert_allclose(read["position"], position, atol=1e-12)
    assert read["attrs"]["fps"] == "200.0" and read["attrs"]["time_unit"] == "seconds"


def test_export_command_and_api_write_movement(tmp_path: Path):
    from wildmotion.cli.main import app
    from wildmotion.io.estimate import write_estimate

    write_estimate(_estimate(), tmp_path / "estimate.nc")
    result = runner.invoke(
        app,
        [
            "export",
            str(tmp_path / "estimate.nc"),
            "--out",
            str(tmp_path / "a"),
            "--format",
            "movement",
        ],
    )
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [MOVEMENT_FILE]
    with xr.open_dataset(tmp_path / "a" / MOVEMENT_FILE, engine="h5netcdf") as back:
        assert back.attrs["source_file"] == str(tmp_path / "estimate.nc")
    paths = wm.export(tmp_path / "estimate.nc", tmp_path / "b", formats=["movement"])
    assert paths == [tmp_path / "b" / MOVEMENT_FILE]

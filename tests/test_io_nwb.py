"""The NWB export (io/nwb.py, `wildmotion export --format nwb`).

Read back with pynwb and ndx-pose here (the test extra); checked with nwbinspector and read by
movement's own NWB loader in the side environment (.ci/run makes .sideenv).
"""

from __future__ import annotations

import builtins
from pathlib import Path

import numpy as np
import pytest
from test_io_export import _estimate, run_side
from typer.testing import CliRunner

import wildmotion as wm
from wildmotion.io.export import export_estimate
from wildmotion.io.nwb import NWB_FILE, NwbUnavailableError
from wildmotion.model.estimate import rig_from_estimate

pynwb = pytest.importorskip("pynwb", reason="pynwb (the nwb extra) not installed")
ndx_pose = pytest.importorskip("ndx_pose", reason="ndx-pose (the nwb extra) not installed")

runner = CliRunner()


def test_nwb_holds_pose_cameras_kinetics_and_subject(tmp_path: Path):
    ds = _estimate()
    written = export_estimate(ds, tmp_path, formats=["nwb"])
    assert written == [tmp_path / NWB_FILE]
    assert sorted(p.name for p in tmp_path.iterdir()) == [NWB_FILE]
    rig = rig_from_estimate(ds)
    with pynwb.NWBHDF5IO(str(tmp_path / NWB_FILE), mode="r") as io:
        nwb = io.read()
        assert nwb.identifier == "jules" and nwb.session_id == "handmade"
        assert nwb.subject.subject_id == "jules"
        assert nwb.subject.species == "Acinonyx jubatus" and nwb.subject.weight == "37.5 kg"
        # the calibrated cameras
        assert sorted(nwb.devices) == ["cam1", "cam2"]
        for camera in rig.cameras:
            device = nwb.devices[camera.name]
            assert isinstance(device, ndx_pose.CalibratedCamera)
            np.testing.assert_allclose(device.intrinsic_matrix[:], camera.matrix)
            np.testing.assert_allclose(device.rotation_matrix[:], camera.rotation)
            np.testing.assert_allclose(device.translation_vector[:], camera.translation)
            np.testing.assert_allclose(device.distortion_coefficients[:], camera.distortion)
        assert "frame = camera-1 frame - 2" in nwb.devices["cam2"].description
        behavior = nwb.processing["behavior"]
        skeleton = behavior["Skeletons"]["skeleton"]
        assert list(skeleton.nodes[:]) == ["nose", "paw"]
        assert skeleton.edges[:].tolist() == [[0, 1]] and skeleton.subject is nwb.subject
        # the 3D positions
        pose = behavior["PoseEstimation"]
        assert isinstance(pose, ndx_pose.MultiCameraPoseEstimation)
        assert pose.skeleton is skeleton and pose.source_software == "wildmotion"
        paw = pose.pose_estimation_series["paw"]
        assert paw.unit == "meters" and paw.rate == 200.0 and paw.starting_time == 0.5
        np.testing.assert_allclose(paw.data[:], ds["position"].sel(keypoint="paw"))
        np.testing.assert_allclose(paw.confidence[:], 0.8)
        # each camera's detections and reprojections
        assert sorted(pose.pose_estimations) == [
            "cam1_detections",
            "cam1_reprojections",
            "cam2_detections",
            "cam2_reprojections",
        ]
        for j, camera in enumerate(rig.cameras):
            seen = pose.pose_estimations[f"{camera.name}_detections"]
            assert seen.device is nwb.devices[camera.name] and seen.skeleton is skeleton
            nose = seen.pose_estimation_series["nose"]
            assert nose.unit == "pixels"
            np.testing.assert_allclose(nose.data[:], ds["detection"][:, j, 0])
            np.testing.assert_allclose(nose.confidence[:], ds["likelihood"][:, j, 0])
            projected = pose.pose_estimations[f"{camera.name}_reprojections"]
            uv = projected.pose_estimation_series["nose"].data[:]
            np.testing.assert_allclose(uv, camera.project(ds["position"].to_numpy()[:, 0]))
            # the projection minus the detection is the fit's residual
            np.testing.assert_allclose(uv - nose.data[:], ds["reprojection_residual"][:, j, 0])
        # joint angles, torques, GRF and contact points
        knee = behavior["JointAngles"]["knee"]
        assert knee.unit == "radians" and knee.rate == 200.0
        np.testing.assert_allclose(knee.data[:], ds["joint_angle"][:, 1])
        torque = behavior["JointTorques"]["hip"]
        assert torque.unit == "newton meters"
        np.testing.assert_allclose(torque.data[:], ds["torque"][:, 0])  # NaN at the ends too
        grf = behavior["GroundReactionForces"]["HL"]
        assert grf.unit == "newtons" and grf.data.shape == (5, 3)
        np.testing.assert_allclose(grf.data[:], ds["grf"][:, 1])
        point = behavior["ContactPoints"]["FL"]
        np.testing.assert_allclose(point.data[:], ds["foot_position"][:, 0])


def test_kinematic_nwb_has_no_kinetics(tmp_path: Path):
    export_estimate(_estimate(kinetic=False), tmp_path, formats="nwb")
    with pynwb.NWBHDF5IO(str(tmp_path / NWB_FILE), mode="r") as io:
        behavior = io.read().processing["behavior"]
        assert sorted(behavior.data_interfaces) == ["JointAngles", "PoseEstimation", "Skeletons"]


def test_frames_not_evenly_spaced_get_timestamps(tmp_path: Path):
    ds = _estimate(kinetic=False)
    ds = ds.assign_coords(time=("frame", [0.5, 0.505, 0.51, 0.52, 0.525]))
    ds.attrs.pop("fps")
    export_estimate(ds, tmp_path, formats="nwb")
    with pynwb.NWBHDF5IO(str(tmp_path / NWB_FILE), mode="r") as io:
        series = io.read().processing["behavior"]["JointAngles"]["hip"]
        assert series.rate is None
        np.testing.assert_allclose(series.timestamps[:], ds["time"])


def test_without_the_nwb_extra_the_error_names_it(tmp_path: Path, monkeypatch):
    real_import = builtins.__import__

    def no_pynwb(name: str, *args, **kwargs):
        if name in ("pynwb", "ndx_pose"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pynwb)
    with pytest.raises(NwbUnavailableError, match=r"wildmotion\[nwb\]"):
        export_estimate(_estimate(), tmp_path / "out", formats=["default", "nwb"])
    assert not (tmp_path / "out").exists()  # refused before any file was written


_INSPECT_AND_LOAD = """
import json, sys, warnings
import numpy as np
from nwbinspector import inspect_nwbfile
from movement.io import load_poses

path = sys.argv[1]
messages = [
    {"importance": m.importance.name, "check": m.check_function_name, "location": m.location,
     "message": m.message}
    for m in inspect_nwbfile(nwbfile_path=path)
]
with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)  # from_file: movement 0.15 deprecates it
    ds = load_poses.from_file(path, source_software="NWB")
position = ds["position"].transpose("time", "keypoints", "space", "individuals").to_numpy()
print(json.dumps({
    "messages": messages,
    "keypoints": ds["keypoints"].values.tolist(),
    "individuals": ds["individuals"].values.tolist(),
    "fps": float(ds.attrs["fps"]),
    "position": np.nan_to_num(position[..., 0], nan=1e300).tolist(),
    "confidence": np.nan_to_num(ds["confidence"].to_numpy()[..., 0], nan=-1).tolist(),
}))
"""


def _positions_in_order(ds, keypoints: list[str]) -> np.ndarray:
    return ds["position"].sel(keypoint=keypoints).transpose("frame", "keypoint", "space").to_numpy()


def test_nwbinspector_and_movement_read_the_file(tmp_path: Path):
    """nwbinspector finds nothing critical; movement's NWB loader gets the 3D positions."""
    ds = _estimate()
    export_estimate(ds, tmp_path, formats="nwb")
    read = run_side(_INSPECT_AND_LOAD, str(tmp_path / NWB_FILE))
    critical = [m for m in read["messages"] if m["importance"] in ("CRITICAL", "ERROR")]
    assert critical == []
    assert read["individuals"] == ["jules"] and read["fps"] == 200.0
    np.testing.assert_allclose(
        read["position"], _positions_in_order(ds, read["keypoints"]), atol=1e-12
    )
    assert sorted(read["keypoints"]) == ["nose", "paw"]


def test_export_command_and_api_write_nwb(tmp_path: Path):
    from wildmotion.cli.main import app
    from wildmotion.io.estimate import write_estimate

    write_estimate(_estimate(), tmp_path / "estimate.nc")
    result = runner.invoke(
        app,
        ["export", str(tmp_path / "estimate.nc"), "--out", str(tmp_path / "a"), "-f", "nwb"],
    )
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [NWB_FILE]
    paths = wm.export(tmp_path / "estimate.nc", tmp_path / "b", formats=["nwb", "movement"])
    assert [p.name for p in paths] == [NWB_FILE, "movement_poses.nc"]
    result = runner.invoke(
        app, ["export", str(tmp_path / "estimate.nc"), "--out", str(tmp_path / "c"), "-f", "x"]
    )
    assert result.exit_code == 1
    assert "unknown export format 'x'" in " ".join(result.output.split())


@pytest.mark.slow
def test_a_shared_trial_exports_every_format(shared_data: Path, tmp_path: Path):
    """A shared AcinoSet trial: fit, `export --format all`, then the real tools on its files."""
    from wildmotion.cli.main import app

    trial = shared_data / "acinoset" / "2017_08_29_top_jules_run1_1"
    if not trial.is_dir():
        pytest.skip(f"{trial} not in the shared data")
    fit = runner.invoke(app, ["fit", str(trial), "--out", str(tmp_path / "fit")])
    assert fit.exit_code == 0, fit.output
    estimate = tmp_path / "fit" / "estimate.nc"
    result = runner.invoke(
        app, ["export", str(estimate), "--out", str(tmp_path / "x"), "-f", "all"]
    )
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in (tmp_path / "x").iterdir())
    assert names == sorted(
        ["markers.trc", "markers.c3d", "joint_angles.mot", "points3d.csv", "estimate.csv"]
        + ["reprojection", NWB_FILE, "movement_poses.nc"]
    )
    ds = wm.open_estimate(estimate)
    read = run_side(_INSPECT_AND_LOAD, str(tmp_path / "x" / NWB_FILE), timeout=600)
    assert [m for m in read["messages"] if m["importance"] in ("CRITICAL", "ERROR")] == []
    assert read["individuals"] == ["jules"] and read["fps"] == 90.0
    np.testing.assert_allclose(
        read["position"], _positions_in_order(ds, read["keypoints"]), atol=1e-12
    )
    with pynwb.NWBHDF5IO(str(tmp_path / "x" / NWB_FILE), mode="r") as io:
        pose = io.read().processing["behavior"]["PoseEstimation"]
        assert len(pose.pose_estimations) == 2 * 6  # detections and reprojections, 6 cameras

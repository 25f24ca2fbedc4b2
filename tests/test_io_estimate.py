import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from wildmotion.io.estimate import read_estimate, read_reference_npz, write_estimate
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.estimate import rig_from_attr, rig_to_attr

SHARED_CHEETAH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cheetah"


def make_rig() -> CameraRig:
    k = [[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]]
    return CameraRig(
        [
            Camera(
                "cam1", "pinhole", k, [0.1, -0.01, 0.0, 0.0, 0.0], np.eye(3), [0, 0, 5], (640, 480)
            ),
            Camera(
                "cam2",
                "fisheye",
                k,
                [0.01, 0.002, 0.0, 0.0],
                [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                [0.1, 0.2, 6.0],
                (1920, 1088),
            ),
        ]
    )


def make_estimate(n_frames: int = 3) -> xr.Dataset:
    rng = np.random.default_rng(0)
    frames = np.arange(10, 10 + n_frames)
    keypoints = ["nose", "r_eye", "l_eye"]
    views = ["cam1", "cam2"]
    residual = rng.normal(size=(n_frames, 2, 3, 2))
    residual[0, 1, 2] = np.nan
    ds = xr.Dataset(
        {
            "position": (("frame", "keypoint", "space"), rng.normal(size=(n_frames, 3, 3))),
            "q": (("frame", "dof"), rng.normal(size=(n_frames, 2))),
            "joint_angle": (("frame", "joint"), rng.normal(size=(n_frames, 1))),
            "reprojection_residual": (("frame", "view", "keypoint", "uv"), residual),
            "detection": (("frame", "view", "keypoint", "uv"), rng.normal(size=residual.shape)),
            "likelihood": (("frame", "view", "keypoint"), rng.uniform(size=(n_frames, 2, 3))),
        },
        coords={
            "frame": frames,
            "time": ("frame", frames / 90.0),
            "keypoint": keypoints,
            "space": ["x", "y", "z"],
            "view": views,
            "uv": ["u", "v"],
            "dof": ["base_x", "neck_theta"],
            "joint": ["neck"],
        },
        attrs={
            "trial": "2017_08_29/top/jules/run1_1",
            "subject": "jules",
            "fps": 90.0,
            "method": "fte",
            "options": {"n_iter": 3, "loss": "redescending", "weights": [1.0, 2.5], "hsl": None},
            "likelihood_threshold": 0.5,
            "solver_status": "Solve_Succeeded",
            "success": True,
            "iterations": 34,
            "objective": 1.25,
            "build_time_s": 1.0,
            "solve_time_s": 2.0,
            "total_time_s": 3.5,
            "versions": {"wildmotion": "0.1.0", "casadi": "3.8.2"},
            "cameras": rig_to_attr(make_rig()),
        },
    )
    ds["position"].attrs["units"] = "m"
    ds["joint_angle"].attrs["units"] = "rad"
    ds["reprojection_residual"].attrs["units"] = "px"
    return ds


def test_round_trip(tmp_path: Path) -> None:
    ds = make_estimate()
    path = tmp_path / "out" / "nested" / "estimate.nc"
    write_estimate(ds, path)
    assert path.is_file()
    back = read_estimate(path)
    xr.testing.assert_allclose(back, ds)
    assert back.attrs == ds.attrs
    assert back.attrs["success"] is True
    assert back.attrs["options"] == {
        "n_iter": 3,
        "loss": "redescending",
        "weights": [1.0, 2.5],
        "hsl": None,
    }
    assert back["position"].attrs == {"units": "m"}
    assert list(back["keypoint"].values) == ["nose", "r_eye", "l_eye"]
    assert np.isnan(back["reprojection_residual"].values[0, 1, 2]).all()
    # the input was not modified
    assert isinstance(ds.attrs["options"], dict)
    assert ds.attrs["success"] is True


def test_cameras_survive_round_trip(tmp_path: Path) -> None:
    ds = make_estimate()
    write_estimate(ds, tmp_path / "e.nc")
    rig = rig_from_attr(read_estimate(tmp_path / "e.nc").attrs["cameras"])
    points = np.array([[0.1, 0.2, 0.3], [-0.2, 0.1, 0.0]])
    np.testing.assert_allclose(rig.project(points), make_rig().project(points))


def test_file_is_closed_after_read(tmp_path: Path) -> None:
    path = tmp_path / "e.nc"
    write_estimate(make_estimate(), path)
    read_estimate(path)
    write_estimate(make_estimate(2), path)
    assert read_estimate(path).sizes["frame"] == 2


def _failing_to_netcdf(
    self: xr.Dataset, path: object = None, *args: object, **kwargs: object
) -> None:
    Path(str(path)).write_bytes(b"partial netCDF")
    raise RuntimeError("disk full")


def test_failed_write_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(xr.Dataset, "to_netcdf", _failing_to_netcdf)
    with pytest.raises(RuntimeError, match="disk full"):
        write_estimate(make_estimate(), tmp_path / "estimate.nc")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_existing_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "estimate.nc"
    original = make_estimate()
    write_estimate(original, path)
    before = path.read_bytes()
    monkeypatch.setattr(xr.Dataset, "to_netcdf", _failing_to_netcdf)
    with pytest.raises(RuntimeError):
        write_estimate(make_estimate(2), path)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["estimate.nc"]
    assert path.read_bytes() == before
    xr.testing.assert_allclose(read_estimate(path), original)


def test_read_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nothing.nc"
    with pytest.raises(FileNotFoundError, match="nothing.nc"):
        read_estimate(path)


def test_read_not_netcdf(tmp_path: Path) -> None:
    path = tmp_path / "text.nc"
    path.write_text("not netCDF")
    with pytest.raises(ValueError, match="text.nc"):
        read_estimate(path)


def test_read_netcdf_that_is_not_an_estimate(tmp_path: Path) -> None:
    path = tmp_path / "other.nc"
    xr.Dataset({"a": ("x", np.arange(3.0))}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValueError, match="other.nc.*not a wildmotion estimate"):
        read_estimate(path)


def test_rig_attr_round_trip() -> None:
    rig = make_rig()
    attr = rig_to_attr(rig)
    assert [c["name"] for c in attr] == ["cam1", "cam2"]
    assert set(attr[0]) == {
        "name",
        "model",
        "matrix",
        "distortion",
        "rotation",
        "translation",
        "image_size",
    }
    json.dumps(attr)  # plain JSON types only
    for back in (rig_from_attr(attr), rig_from_attr(json.dumps(attr))):
        assert back.names == rig.names
        assert back.models == rig.models
        assert back["cam2"].image_size == (1920, 1088)
        np.testing.assert_array_equal(back.params(), rig.params())


def test_rig_from_attr_missing_key() -> None:
    attr = rig_to_attr(make_rig())
    del attr[1]["rotation"]
    with pytest.raises(ValueError, match="camera 1.*rotation"):
        rig_from_attr(attr)


def test_read_reference_npz_synthetic(tmp_path: Path) -> None:
    n = 4
    rng = np.random.default_rng(1)
    names = np.array(["nose", "r_eye", "l_eye"])
    positions = rng.normal(size=(n, 3, 3))
    path = tmp_path / "trial_x" / "reference" / "kfte.npz"
    path.parent.mkdir(parents=True)
    np.savez(
        path,
        positions=positions,
        marker_names=names,
        start_frame=np.int64(20),
        fps=np.float64(200.0),
        q=np.ones((n, 2)),
        q_names=np.array(["base_x", "neck_theta"]),
        x=np.arange(n * 5, dtype=float).reshape(n, 5),
        x_names=np.array(["x", "y", "z", "phi_base", "theta_base-tail0"]),
        residual_px=np.full((n, 2, 3, 2), 2.0),
        residual_cams=np.array([1, 3]),
        com_vel=np.ones((n - 1, 3)),
        tau=np.ones((n, 3)),
        tau_names=np.array(["hip", "spine"]),
        tau_sizes=np.array([1, 2]),
        grf_bw=np.zeros((n, 4, 3)),
        feet=np.array(["HFL_foot", "HFR_foot", "HBL_foot", "HBR_foot"]),
        obj_cost=np.float64(1.5),
        processing_time_s=np.float64(12.0),
        source=np.array("somewhere"),
    )
    ds = read_reference_npz(path)
    np.testing.assert_array_equal(ds["frame"].values, [20, 21, 22, 23])
    np.testing.assert_allclose(ds["time"].values, np.array([20, 21, 22, 23]) / 200.0)
    assert ds["position"].dims == ("frame", "keypoint", "space")
    np.testing.assert_array_equal(ds["position"].values, positions)
    assert list(ds["keypoint"].values) == ["nose", "r_eye", "l_eye"]
    assert list(ds["view"].values) == ["cam1", "cam3"]
    assert ds["reprojection_residual"].dims == ("frame", "view", "keypoint", "uv")
    assert list(ds["joint"].values) == ["theta_base-tail0"]
    np.testing.assert_array_equal(ds["joint_angle"].values[:, 0], [4, 9, 14, 19])
    assert list(ds["torque_component"].values) == ["hip", "spine[0]", "spine[1]"]
    assert list(ds["foot"].values) == ["HFL", "HFR", "HBL", "HBR"]
    assert np.isnan(ds["com_velocity"].values[-1]).all()
    assert ds.attrs["trial"] == "trial_x"
    assert ds.attrs["method"] == "kfte"
    assert ds.attrs["start_frame"] == 20
    assert ds.attrs["objective"] == 1.5
    assert ds.attrs["solve_time_s"] == 12.0


def test_read_reference_npz_missing_key(tmp_path: Path) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, positions=np.zeros((2, 1, 3)))
    with pytest.raises(ValueError, match="bad.npz.*marker_names"):
        read_reference_npz(path)


def test_read_shared_reference_npz(tmp_path: Path) -> None:
    trial = SHARED_CHEETAH / "kinetic" / "2009_09_07_arabia_trial06"
    if not trial.is_dir():
        pytest.skip(f"shared cheetah data not found at {SHARED_CHEETAH}")
    fte = read_reference_npz(trial / "reference" / "fte.npz")
    kfte = read_reference_npz(trial / "reference" / "kfte_forceplate_grf.npz")
    for ds in (fte, kfte):
        assert ds.sizes["frame"] == 50
        assert ds.sizes["keypoint"] == 24
        assert int(ds["frame"][0]) == ds.attrs["start_frame"]
        assert list(ds["view"].values) == ["cam1", "cam2", "cam3", "cam4"]
        assert ds.attrs["fps"] == 200.0
        assert ds.sizes["joint"] == 22
        assert np.isfinite(ds["position"].values).all()
    assert "grf_bw" in kfte and "grf_bw" not in fte
    assert "torque_bw" in kfte and "torque_bw" not in fte
    assert kfte.sizes["torque_component"] == 22
    # a reference converted to the estimate layout can be written and read back
    write_estimate(kfte, tmp_path / "kfte.nc")
    xr.testing.assert_allclose(read_estimate(tmp_path / "kfte.nc"), kfte)

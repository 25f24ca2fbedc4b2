"""The estimate contract (model/estimate.py) and the one detection filter (model/detections.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from wildmotion.errors import ModelError
from wildmotion.io.estimate import read_estimate, write_estimate
from wildmotion.io.skeleton import load_skeleton, skeleton_from_dict
from wildmotion.model.detections import (
    detection_errors,
    keypoint_reprojection,
    used_detections,
    view_errors,
)
from wildmotion.model.estimate import (
    body_weight,
    foot_title,
    frame_rate,
    joint_limits,
    joint_panels,
    joint_positive,
    likelihood_threshold,
    pck_head_markers,
    reprojection_per_keypoint,
    rig_from_estimate,
    rig_to_attr,
    segments,
    skeleton_attrs,
    validate_estimate,
)
from wildmotion.synthetic.gallop import virtual_rig

NAN = np.nan


def test_used_detections_is_strict_and_needs_finite_pixels() -> None:
    pixels = np.array([[1.0, 2.0], [1.0, 2.0], [NAN, 2.0], [1.0, 2.0], [1.0, 2.0]])
    likelihood = np.array([0.9, 0.5, 0.9, NAN, 0.51])
    np.testing.assert_array_equal(
        used_detections(pixels, likelihood, 0.5), [True, False, False, False, True]
    )
    np.testing.assert_array_equal(
        used_detections(pixels, None, 0.5), [True, True, False, True, True]
    )
    with pytest.raises(ValueError, match="likelihood shape"):
        used_detections(pixels, likelihood[:3], 0.5)


def test_detection_errors_and_view_errors() -> None:
    residual = np.full((2, 2, 1, 2), NAN)  # frame, view, keypoint, uv
    residual[:, 0, 0] = [3.0, 4.0]
    residual[0, 1, 0] = [0.0, 2.0]
    residual[1, 1, 0] = [0.0, 7.0]
    likelihood = np.array([[[0.9], [0.9]], [[0.2], [0.9]]])
    errors, used = detection_errors(residual, likelihood, 0.5)
    np.testing.assert_allclose(errors[:, :, 0], [[5.0, 2.0], [5.0, 7.0]])
    np.testing.assert_array_equal(used[:, :, 0], [[True, True], [False, True]])
    per_view = view_errors(residual, likelihood, 0.5, ["a", "b"])
    np.testing.assert_allclose(per_view["a"], [5.0])
    np.testing.assert_allclose(per_view["b"], [2.0, 7.0])
    with pytest.raises(ValueError, match="shape"):
        detection_errors(residual[..., 0], likelihood, 0.5)
    with pytest.raises(ValueError, match="view names"):
        view_errors(residual, likelihood, 0.5, ["a"])


def test_keypoint_reprojection_counts_the_used_detections() -> None:
    residual = np.zeros((1, 3, 1, 2))
    residual[0, :, 0] = [[3.0, 4.0], [0.0, 1.0], [0.0, 9.0]]
    likelihood = np.array([[[0.8], [0.6], [0.5]]])  # the third is at the threshold: not used
    error, n_views, score = keypoint_reprojection(residual, likelihood, 0.5)
    assert n_views[0, 0] == 2
    np.testing.assert_allclose([error[0, 0], score[0, 0]], [3.0, 0.7])


def estimate(n_frames: int = 3) -> xr.Dataset:
    """A small estimate: 2 keypoints, 2 cameras, 100 fps from frame 10."""
    frames = np.arange(10, 10 + n_frames)
    rig = virtual_rig(np.zeros(3), n_cameras=2)
    residual = np.ones((n_frames, 2, 2, 2))
    return xr.Dataset(
        {
            "position": (("frame", "keypoint", "space"), np.zeros((n_frames, 2, 3))),
            "reprojection_residual": (("frame", "view", "keypoint", "uv"), residual),
            "likelihood": (("frame", "view", "keypoint"), np.full((n_frames, 2, 2), 0.9)),
        },
        coords={
            "frame": frames,
            "time": ("frame", frames / 100.0),
            "keypoint": ["nose", "tail"],
            "space": ["x", "y", "z"],
            "view": rig.names,
            "uv": ["u", "v"],
        },
        attrs={"fps": 100.0, "cameras": rig_to_attr(rig), "likelihood_threshold": 0.95},
    )


def test_validate_estimate_names_the_file_and_the_variable() -> None:
    ds = estimate()
    validate_estimate(ds, "e.nc")
    with pytest.raises(ValueError, match=r"e\.nc is not a wildmotion estimate.*'position'"):
        validate_estimate(ds.drop_vars("position"), "e.nc")
    bad = ds.assign(likelihood=(("frame", "view"), np.ones((3, 2))))
    with pytest.raises(ValueError, match=r"e\.nc: variable 'likelihood'.*missing \['keypoint'\]"):
        validate_estimate(bad, "e.nc")


def test_read_estimate_checks_the_layout(tmp_path: Path) -> None:
    ds = estimate().assign(grf=(("frame", "space"), np.zeros((3, 3))))
    write_estimate(ds, tmp_path / "e.nc")
    with pytest.raises(ValueError, match=r"e\.nc: variable 'grf'.*missing \['foot'\]"):
        read_estimate(tmp_path / "e.nc")


def test_frame_rate_from_fps_then_time() -> None:
    ds = estimate()
    assert frame_rate(ds) == 100.0
    del ds.attrs["fps"]
    assert frame_rate(ds) == pytest.approx(100.0)
    assert frame_rate(ds.drop_vars("time")) is None
    assert frame_rate(ds["position"]) == pytest.approx(100.0)  # a DataArray with a time too


def test_body_weight_from_the_estimate_alone() -> None:
    ds = estimate()
    assert body_weight(ds) is None
    ds.attrs["body_mass_kg"] = 40.0
    assert body_weight(ds) is None  # no gravity recorded: no guess
    ds.attrs["gravity_m_s2"] = 9.81
    assert body_weight(ds) == pytest.approx(392.4)
    ds.attrs["body_weight_N"] = 400.0
    assert body_weight(ds) == 400.0


def test_rig_from_estimate_and_threshold() -> None:
    ds = estimate()
    rig = rig_from_estimate(ds)
    assert rig.names == list(ds["view"].values)
    assert likelihood_threshold(ds) == 0.95
    assert likelihood_threshold(ds.drop_attrs()) == 0.5
    with pytest.raises(ValueError, match="'cameras'"):
        rig_from_estimate(ds.drop_attrs())


def test_reprojection_per_keypoint_reads_the_threshold() -> None:
    ds = estimate()
    assert (reprojection_per_keypoint(ds).n_views == 0).all()  # 0.9 is below 0.95
    ds.attrs["likelihood_threshold"] = 0.5
    result = reprojection_per_keypoint(ds)
    assert (result.n_views == 2).all()
    np.testing.assert_allclose(result.error, np.sqrt(2.0))


def test_skeleton_attrs_carry_the_model_through_a_file(tmp_path: Path) -> None:
    skeleton = load_skeleton("cheetah")
    attrs = skeleton_attrs(skeleton)
    json.dumps(attrs)  # plain data
    assert attrs["gravity_m_s2"] == 9.81
    assert attrs["pck_head_markers"] == ["nose", "r_eye", "l_eye"]
    assert ["neck_base", "nose"] in attrs["segments"] and len(attrs["segments"]) == 24
    assert attrs["foot_titles"]["HBR"] == "Hind right (HBR)"
    write_estimate(estimate().assign_attrs(attrs), tmp_path / "e.nc")
    ds = read_estimate(tmp_path / "e.nc")
    assert segments(ds) == list(skeleton.segments)
    assert foot_title(ds, "HFL") == "Fore left (HFL)"
    assert joint_panels(ds) == list(skeleton.joint_panels)
    assert [p.title for p in joint_panels(ds)] == [
        "Fore shoulder",
        "Fore knee",
        "Fore ankle",
        "Hind hip",
        "Hind knee",
        "Hind ankle",
    ]
    assert joint_limits(ds) == {k: tuple(v) for k, v in attrs["joint_limits"].items()}
    assert joint_positive(ds)["l_front_knee_pitch"] == "forward"
    assert pck_head_markers(ds) == ("nose", "r_eye", "l_eye")


def test_an_estimate_without_model_attrs_falls_back_to_nothing() -> None:
    ds = estimate()
    assert segments(ds) == []
    assert foot_title(ds, "HFL") == "HFL"
    assert joint_panels(ds) == []
    assert pck_head_markers(ds) == ()


def _model(**extra: object) -> dict:
    """A one-link model file's content, with ``extra`` sections."""
    return {
        "links": [{"name": "body", "joint": {"name": "base", "type": "free"}}],
        "markers": [{"name": m, "link": "body"} for m in ("nose", "eye", "tail")],
        "feet": [{"name": "paw", "link": "body"}],
        **extra,
    }


def test_model_without_display_parts() -> None:
    skeleton = skeleton_from_dict(_model())
    assert skeleton.segments == () and skeleton.joint_panels == ()
    assert skeleton.pck_head_markers == ()
    assert skeleton.foot_titles == {"paw": "paw"}


def test_model_display_parts_must_name_its_markers() -> None:
    ok = skeleton_from_dict(
        _model(
            display={"segments": [["nose", "tail"]]},
            evaluation={"pck_head_markers": ["nose", "eye"]},
        )
    )
    assert ok.segments == (("nose", "tail"),) and ok.pck_head_markers == ("nose", "eye")
    with pytest.raises(ModelError, match="unknown markers \\['ear'\\]"):
        skeleton_from_dict(_model(display={"segments": [["nose", "ear"]]}))
    with pytest.raises(ModelError, match="two names"):
        skeleton_from_dict(_model(display={"segments": [["nose", "eye", "tail"]]}))
    with pytest.raises(ModelError, match="pck_head_markers"):
        skeleton_from_dict(_model(evaluation={"pck_head_markers": ["nose"]}))
    panel = {"title": "Legs", "joints": ["hip", "knee"], "feet": ["paw", "paw"]}
    with pytest.raises(ModelError, match="unknown joints or feet \\['hip', 'knee'\\]"):
        skeleton_from_dict(_model(display={"joint_panels": [panel]}))

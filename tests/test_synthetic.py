"""Synthetic gallops, virtual rigs, DeepLabCut-like detections and synthetic trial folders."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from wildmotion.api import load_trial
from wildmotion.errors import ModelError
from wildmotion.io.estimate import read_reference_npz
from wildmotion.io.keypoints import (
    keypoints_from_deeplabcut,
    read_deeplabcut,
    write_deeplabcut_csv,
)
from wildmotion.io.skeleton import load_skeleton, skeleton_from_dict
from wildmotion.model.gait import Footfall
from wildmotion.model.skeleton import Skeleton
from wildmotion.skeleton.kinematics import foot_positions, marker_positions
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import (
    SyntheticTrial,
    dlc_like_detections,
    gallop_trajectory,
    make_synthetic_trial,
    virtual_rig,
)


@pytest.fixture(scope="module")
def skeleton():
    return load_skeleton("cheetah")


@pytest.fixture(scope="module")
def trial() -> SyntheticTrial:
    return make_synthetic_trial(start_frame=37)


def _paw_heights(skeleton, trial: SyntheticTrial) -> np.ndarray:
    return foot_positions(skeleton, trial.q_true, skeleton.parameters(trial.subject))[..., 2]


def test_trajectory_is_finite_and_within_joint_limits(skeleton, trial):
    q = trial.q_true
    assert q.shape == (50, skeleton.n_dof)
    assert np.all(np.isfinite(q))
    assert np.all(q >= skeleton.lower) and np.all(q <= skeleton.upper)
    assert np.all(np.isfinite(trial.positions_true))


@pytest.mark.parametrize("subject", ["arabia", "jules", "acinoset"])
@pytest.mark.parametrize("speed", [8.0, 14.0])
def test_paws_reach_the_ground_but_not_below(skeleton, subject, speed):
    params = skeleton.parameters(subject)
    q = gallop_trajectory(skeleton, params, speed=speed, heading=0.0)
    assert np.all((q >= skeleton.lower) & (q <= skeleton.upper))
    heights = foot_positions(skeleton, q, params)[..., 2]
    assert -0.02 <= heights.min() <= 0.03
    # every paw touches down once in a 50-frame stride, and lifts off again
    assert np.all(heights.min(axis=0) < skeleton.synthetic_gallop.contact_height)
    assert np.all(heights.max(axis=0) > 0.1)


def test_stance_paws_stay_put(skeleton, trial):
    paws = foot_positions(skeleton, trial.q_true, skeleton.parameters(trial.subject))
    for i in range(paws.shape[1]):
        stance = paws[:, i, 2] < 1e-3
        assert stance.sum() >= 5
        assert np.ptp(paws[stance, i], axis=0).max() < 1e-3


@pytest.mark.parametrize(
    ("heading", "direction"), [(0.0, (1, 0)), (np.pi, (-1, 0)), (np.pi / 2, (0, 1))]
)
def test_speed_and_heading(skeleton, heading, direction):
    params = skeleton.parameters("arabia")
    fps = 200.0
    q = gallop_trajectory(skeleton, params, fps=fps, speed=12.0, heading=heading)
    velocity = np.diff(q[:, :3], axis=0) * fps
    np.testing.assert_allclose(
        velocity[:, :2], np.broadcast_to(12.0 * np.array(direction), (49, 2)), atol=1e-9
    )
    # the animal faces where it runs: nose ahead of the tail base
    pos = marker_positions(skeleton, q, params)
    names = skeleton.marker_names
    ahead = (pos[:, names.index("nose"), :2] - pos[:, names.index("tail_base"), :2]) @ direction
    assert np.all(ahead > 0.5)


def test_make_synthetic_trial_directions():
    for direction in (1, -1):
        t = make_synthetic_trial(direction=direction)
        vx = (t.q_true[-1, 0] - t.q_true[0, 0]) / (t.n_frames - 1) * t.fps
        assert vx == pytest.approx(12.0 * direction)
    with pytest.raises(ValueError, match="direction"):
        make_synthetic_trial(direction=0)


def test_contact_windows_match_paw_heights(skeleton, trial):
    heights = _paw_heights(skeleton, trial)
    for i, foot in enumerate(skeleton.foot_names):
        windows = trial.contacts[foot]
        assert len(windows) == 1
        down = np.zeros(trial.n_frames, dtype=bool)
        for w in windows:
            down[w.start - trial.start_frame : w.end - trial.start_frame + 1] = True
        np.testing.assert_array_equal(
            down, heights[:, i] < skeleton.synthetic_gallop.contact_height
        )
        # a gallop: duty factor about 0.2-0.3
        assert 0.15 <= down.mean() <= 0.35


def test_truth_projects_inside_every_image(trial):
    assert len(trial.rig) == 4
    for cam in trial.rig.cameras:
        uv = cam.project(trial.positions_true)
        width, height = cam.image_size
        assert np.all((uv[..., 0] >= 0) & (uv[..., 0] < width))
        assert np.all((uv[..., 1] >= 0) & (uv[..., 1] < height))
        depth = trial.positions_true @ cam.rotation[2] + cam.translation[2]
        assert np.all(depth > 1.0)
        assert 0.5 <= cam.center[2] <= 2.0


def test_virtual_rig_looks_at_centre():
    centre = np.array([1.0, -2.0, 0.3])
    rig = virtual_rig(centre, n_cameras=6, distance=10.0, seed=4)
    assert rig.names == [f"cam{i}" for i in range(1, 7)]
    for cam in rig.cameras:
        np.testing.assert_allclose(cam.rotation @ cam.rotation.T, np.eye(3), atol=1e-12)
        u, v = cam.project(centre)
        assert abs(u - cam.matrix[0, 2]) < 1e-6 and abs(v - cam.matrix[1, 2]) < 1e-6
        # image y points down: a point above the centre is higher in the image
        assert cam.project(centre + [0, 0, 1.0])[1] < v


def test_outlier_and_missing_fractions(trial):
    truth = np.moveaxis(trial.rig.project(trial.positions_true), 0, 1)
    error = np.linalg.norm(trial.detections - truth, axis=-1)
    missing = np.isnan(trial.detections).any(axis=-1)
    assert missing.mean() == pytest.approx(0.10, abs=0.01)
    assert np.all(trial.likelihood[missing] == 0)
    outlier = trial.likelihood == 1.0
    assert outlier.mean() == pytest.approx(0.05, abs=0.01)
    assert np.all(error[outlier] > 20) and np.all(error[outlier] < 215)
    inlier = ~missing & ~outlier
    assert np.all(error[inlier] < 20)
    assert np.all((trial.likelihood[inlier] >= 0.7) & (trial.likelihood[inlier] < 1.0))


def test_custom_fractions_and_image_bounds(trial):
    det, lik = dlc_like_detections(
        trial.rig, trial.positions_true, outlier_fraction=0.2, missing_fraction=0.3, seed=5
    )
    assert np.isnan(det[..., 0]).mean() == pytest.approx(0.3, abs=0.02)
    assert (lik == 1.0).mean() == pytest.approx(0.2, abs=0.02)
    far = trial.positions_true + np.array([50.0, 0.0, 0.0])  # out of every view
    det, lik = dlc_like_detections(trial.rig, far, seed=5)
    assert np.all(np.isnan(det)) and np.all(lik == 0)


def test_determinism(trial):
    again = make_synthetic_trial(start_frame=37)
    for name in ("q_true", "positions_true", "detections", "likelihood"):
        np.testing.assert_array_equal(getattr(again, name), getattr(trial, name))
    np.testing.assert_array_equal(again.rig.params(), trial.rig.params())
    other = make_synthetic_trial(seed=1)
    assert not np.allclose(other.q_true, trial.q_true)
    assert not np.allclose(other.rig.params(), trial.rig.params())


def test_deeplabcut_csv_round_trip(tmp_path: Path):
    rng = np.random.default_rng(0)
    frames = np.arange(100, 106)
    names = ["nose", "tail_base", "l_eye"]
    xy = rng.uniform(0, 1000, (6, 3, 2))
    lik = rng.uniform(0, 1, (6, 3))
    xy[2, 1] = np.nan
    lik[2, 1] = 0.0
    path = tmp_path / "cam1DLC_test.csv"
    write_deeplabcut_csv(path, frames, names, xy, lik, scorer="net")
    head = path.read_text().splitlines()
    assert head[0].startswith("scorer,net,net") and head[1].startswith("bodyparts,nose,nose")
    assert head[2].startswith("coords,x,y,likelihood") and head[3].startswith("100,")
    assert "NaN" in head[5]
    df = read_deeplabcut(path)
    back_xy, back_lik = keypoints_from_deeplabcut(df, frames, names, path)
    np.testing.assert_array_equal(back_xy, xy)
    np.testing.assert_array_equal(back_lik, lik)
    with pytest.raises(ValueError, match="expected frames"):
        write_deeplabcut_csv(path, frames, names[:2], xy, lik)


def test_written_trial_loads_and_round_trips(tmp_path: Path, skeleton, trial):
    folder = write_synthetic_trial(trial, tmp_path / "synthetic_trial")
    loaded = load_trial(folder, skeleton)
    assert loaded.camera_names == trial.camera_names
    np.testing.assert_array_equal(loaded.frames, trial.frames)
    np.testing.assert_array_equal(loaded.keypoints.values, trial.detections)
    np.testing.assert_array_equal(loaded.likelihood.values, trial.likelihood)
    np.testing.assert_allclose(loaded.rig.params(), trial.rig.params(), rtol=0, atol=1e-12)
    assert loaded.fps == trial.fps and loaded.subject == "arabia"
    assert loaded.ground_height == 0.0
    assert loaded.body_weight_N == pytest.approx(trial.body_mass_kg * 9.81)
    for foot, windows in trial.contacts.items():
        assert [(w.start, w.end, w.source) for w in loaded.contacts[foot]] == [
            (w.start, w.end, "synthetic") for w in windows
        ]
    meta = json.loads((folder / "metadata.json").read_text())
    assert meta["end_frame"] == trial.start_frame + 49 and meta["n_frames"] == 50
    assert all(s["frame_offset"] == 0 for s in meta["cam_sync"])
    truth = read_reference_npz(folder / "truth" / "truth.npz")
    np.testing.assert_array_equal(truth["position"].values, trial.positions_true)
    np.testing.assert_array_equal(truth["q"].values, trial.q_true)
    assert list(truth["keypoint"].values) == skeleton.marker_names
    assert list(truth["dof"].values) == skeleton.dof_names
    np.testing.assert_array_equal(truth["frame"].values, trial.frames)


# --- the gait comes from the model file ([synthetic.gallop]) -----------------------------------


def _cheetah_tree() -> dict:
    import tomllib
    from importlib import resources

    return tomllib.loads((resources.files("wildmotion.presets") / "cheetah.toml").read_text())


def _model(tree: dict) -> Skeleton:
    return skeleton_from_dict(tree, "animal.toml")


def test_the_preset_gives_the_gallop(skeleton):
    gait = skeleton.synthetic_gallop
    assert gait.subject == "arabia" and gait.speed == 12.0 and gait.stride_frequency == 4.0
    assert gait.footfalls["HFR"] == Footfall(0.0, 0.18)
    assert gait.footfalls["HBR"] == Footfall(0.68, 0.20)
    assert set(gait.footfalls) == set(skeleton.foot_names)
    assert set(gait.limbs) == {"fore", "hind"}
    assert gait.limbs["hind"].swing_height == 0.22
    assert [v.name for v in gait.variation] == ["spine", "pitch", "bounce", "tail", "yaw", "roll"]
    neck = next(p for p in gait.profiles if p.coordinate == "neck_pitch")
    assert neck.follow == ("spine_pitch", "base_pitch") and neck.follow_gain == -0.8


def test_a_yaml_twin_gallops_bit_for_bit(tmp_path: Path, skeleton):
    import yaml

    path = tmp_path / "cheetah.yaml"
    path.write_text(yaml.safe_dump(_cheetah_tree()))  # keys sorted: order lives in lists
    twin = load_skeleton(path)
    assert twin.synthetic_gallop == skeleton.synthetic_gallop
    assert twin.joint_groups == skeleton.joint_groups
    params = skeleton.parameters("jules")
    np.testing.assert_array_equal(
        gallop_trajectory(twin, params, n_frames=20, seed=3),
        gallop_trajectory(skeleton, params, n_frames=20, seed=3),
    )


def test_a_model_without_the_section_has_no_gallop(skeleton):
    tree = _cheetah_tree()
    del tree["synthetic"]
    model = _model(tree)
    assert model.synthetic_gallop is None
    with pytest.raises(ModelError, match=r"animal.toml.*needs a \[synthetic.gallop\] section"):
        gallop_trajectory(model, model.parameters("arabia"))


def test_another_gait_is_a_model_file_change(skeleton):
    """Longer stances and a faster default speed, from the file alone."""
    tree = _cheetah_tree()
    gallop = tree["synthetic"]["gallop"]
    gallop["speed"] = 10.0
    for foot in gallop["footfalls"]:
        gallop["footfalls"][foot][1] = 0.3
    model = _model(tree)
    params = model.parameters("arabia")
    q = gallop_trajectory(model, params, heading=0.0)
    assert np.diff(q[:, 0]).mean() * 200.0 == pytest.approx(10.0)
    heights = foot_positions(model, q, params)[..., 2]
    stance = (heights < 1e-3).mean(axis=0)
    base = foot_positions(skeleton, gallop_trajectory(skeleton, params, heading=0.0), params)
    assert np.all(stance > (base[..., 2] < 1e-3).mean(axis=0) + 0.05)


@pytest.mark.parametrize(
    ("where", "value", "words"),
    [
        (("footfalls", "HFX"), [0.1, 0.2], ["synthetic.gallop.footfalls", "unknown feet ['HFX']"]),
        (("footfalls", "HFR", 0), 1.0, ["footfalls.HFR[0] (touchdown phase)", "[0.0, 1.0)"]),
        (("footfalls", "HFR", 0), -0.1, ["footfalls.HFR[0]", "[0.0, 1.0)"]),
        (("footfalls", "HBL", 1), 1.0, ["footfalls.HBL[1] (duty factor)", "(0.0, 1.0)"]),
        (("footfalls", "HBL"), [0.5], ["footfalls.HBL", "[touchdown phase, duty factor]"]),
        (("footfalls", "HFL"), "abc", ["footfalls.HFL", "expected a list"]),
        (("limbs", "tail"), {}, ["synthetic.gallop.limbs", "['tail'] have no feet"]),
        (("limbs", "fore", "swing_height"), -0.2, ["limbs.fore.swing_height", "> 0"]),
        (("limbs", "fore", "distal_swing", 0, 0), 1.0, ["distal_swing[0][0]", "(0.0, 1.0)"]),
        (("limbs", "hind", "distal_stance", 1, 0), 0.0, ["distal_stance", "must increase"]),
        (("swing", "ramp"), [0.6, 0.5], ["swing.ramp", "more than 1"]),
        (("swing", "retraction"), math.nan, ["swing.retraction", "finite"]),
        (("speed",), 0.0, ["synthetic.gallop.speed", "> 0"]),
        (("subject",), "zorro", ["synthetic.gallop.subject", "'zorro'"]),
        (("start_phase",), 1.5, ["synthetic.gallop.start_phase", "(-1, 1)"]),
        (("stride",), 4.0, ["synthetic.gallop", "unknown fields ['stride']"]),
        (("profiles", 0, "coordinate"), "nose_pitch", ["profiles[0]", "unknown coordinate"]),
        (("profiles", 0, "coordinate"), "base_x", ["'base_x' follows the running path"]),
        (("profiles", 4, "follow", 0), "tail_mid_pitch", ["profiles[4] (neck_pitch).follow"]),
        (("profiles", 1, "scale"), "wobble", ["profiles[1] (base_pitch).scale", "'wobble'"]),
        (("profiles", 1, "keys"), [[0.5, 0.1]], ["profiles[1] (base_pitch).keys", "at least 2"]),
        (("profiles", 2, "keys", 0, 0), 1.0, ["profiles[2] (spine_pitch).keys[0][0]"]),
        (("profiles", 3, "cosines", 0), [0.1, 1], ["cosines[0]", "[amplitude, cycles"]),
        (("variation", 1, "name"), "spine", ["variation[1]", "'spine' is given twice"]),
        (("variation", 0, "range"), [1.1, 0.9], ["variation[0].range", "low <= high"]),
    ],
)
def test_gait_fields_are_checked(where: tuple, value, words: list[str]):
    tree = _cheetah_tree()
    parent = tree["synthetic"]["gallop"]
    for key in where[:-1]:
        parent = parent[key]
    parent[where[-1]] = value
    with pytest.raises(ModelError) as err:
        _model(tree)
    for word in ["animal.toml", *words]:
        assert word in str(err.value)


def test_missing_gait_fields_are_named():
    tree = _cheetah_tree()
    del tree["synthetic"]["gallop"]["footfalls"]["HBR"]
    with pytest.raises(ModelError, match=r"footfalls: feet \['HBR'\] have no footfall"):
        _model(tree)
    tree = _cheetah_tree()
    del tree["synthetic"]["gallop"]["limbs"]["hind"]
    with pytest.raises(ModelError, match=r"limbs: missing limb 'hind' \(of foot 'HBL'\)"):
        _model(tree)
    tree = _cheetah_tree()
    del tree["synthetic"]["gallop"]["swing"]["lift"]
    with pytest.raises(ModelError, match=r"synthetic.gallop.swing: missing field 'lift'"):
        _model(tree)
    tree = _cheetah_tree()
    del tree["feet"][0]["limb"]
    with pytest.raises(ModelError, match="foot 'HFL' has no limb"):
        _model(tree)


def test_a_profile_of_a_leg_joint_is_refused():
    tree = _cheetah_tree()
    tree["synthetic"]["gallop"]["profiles"].append({"coordinate": "l_hip_pitch", "offset": 0.1})
    model = _model(tree)  # legs are found when galloping
    with pytest.raises(ModelError, match="'l_hip_pitch' is a leg joint"):
        gallop_trajectory(model, model.parameters("arabia"))


def test_joint_groups_are_checked():
    tree = _cheetah_tree()
    tree["evaluation"]["joint_groups"]["knee"].append("l_elbow_pitch")
    with pytest.raises(ModelError, match=r"animal.toml: evaluation.joint_groups.knee.*l_elbow"):
        _model(tree)
    tree["evaluation"]["joint_groups"] = {"knee": []}
    with pytest.raises(ModelError, match="non-empty list"):
        _model(tree)

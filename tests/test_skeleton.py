"""Body model loading and forward kinematics against the reference implementation."""

from __future__ import annotations

import json
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml

from wildmotion.errors import ModelError
from wildmotion.io.skeleton import load_skeleton
from wildmotion.model.skeleton import evaluate_expression
from wildmotion.skeleton.kinematics import (
    coordinates_from_euler_angles,
    foot_positions,
    link_rotations_from_euler_angles,
    marker_positions,
    marker_positions_from_rotations,
)

# Total masses (kg) of the reference parameter sets (kfte-reference.md section 1.3).
TOTAL_MASS = {
    "jules": 37.5016,
    "phantom": 33.5016,
    "arabia": 29.308,
    "shiraz": 34.308,
    "acinoset": 44.5016,
}


@pytest.fixture(scope="module")
def cheetah():
    return load_skeleton("cheetah")


def test_cheetah_preset_structure(cheetah):
    assert len(cheetah.links) == 17
    assert cheetah.n_dof == 28  # 54 absolute angles minus 26 joint constraints
    assert len(cheetah.markers) == 24
    assert cheetah.foot_names == ["HFL", "HFR", "HBL", "HBR"]
    assert cheetah.limb_pairs() == {"fore": ("HFL", "HFR"), "hind": ("HBL", "HBR")}
    assert len(cheetah.joint_angle_names) == 22
    assert np.all(cheetah.lower <= cheetah.upper)


@pytest.mark.parametrize("subject", sorted(TOTAL_MASS))
def test_subject_masses(cheetah, subject):
    assert cheetah.parameters(subject).total_mass == pytest.approx(TOTAL_MASS[subject], abs=1e-9)


def test_default_subject_is_generic(cheetah):
    assert cheetah.parameters("default").subject == "acinoset"
    assert cheetah.parameters(None).subject == "acinoset"


def test_unknown_subject_names_the_known_ones(cheetah):
    with pytest.raises(
        ModelError, match=r"unknown subject 'zorro'.*arabia, jules, phantom, shiraz"
    ):
        cheetah.parameters("zorro")


def test_yaml_model_equals_toml(tmp_path, cheetah):
    data = tomllib.loads((resources.files("wildmotion.presets") / "cheetah.toml").read_text())
    path = tmp_path / "cheetah.yaml"
    path.write_text(yaml.safe_dump(data))
    from_yaml = load_skeleton(path)
    q = np.random.default_rng(0).normal(scale=0.3, size=(3, cheetah.n_dof))
    params = cheetah.parameters("jules")
    np.testing.assert_allclose(
        marker_positions(from_yaml, q, from_yaml.parameters("jules")),
        marker_positions(cheetah, q, params),
        atol=1e-12,
    )


def test_rest_pose_geometry(cheetah):
    """At zero angles the animal faces -x, right side at +y, legs straight down."""
    params = cheetah.parameters("jules")
    pos = marker_positions(cheetah, np.zeros((1, cheetah.n_dof)), params)[0]
    names = cheetah.marker_names
    p = {n: pos[names.index(n)] for n in names}
    assert p["nose"][0] < p["spine"][0] < p["tail_base"][0] < p["tail2"][0]
    assert p["r_eye"][1] > 0 > p["l_eye"][1]
    hock, calf, thigh = params.length[cheetah.link_names.index("HFL")], 0.28, 0.24
    assert p["l_front_paw"][2] == pytest.approx(-(thigh + calf + hock), abs=1e-12)
    feet = foot_positions(cheetah, np.zeros((1, cheetah.n_dof)), params)[0]
    np.testing.assert_allclose(feet[0], p["l_front_paw"], atol=1e-12)


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("-length/2", -0.25),
        ("pi/6", np.pi / 6),
        ("-0.75*pi", -0.75 * np.pi),
        (3, 3.0),
        ("radius", 0.1),
    ],
)
def test_expressions(text, value):
    assert evaluate_expression(text, {"length": 0.5, "radius": 0.1}) == pytest.approx(value)


def test_expression_rejects_code():
    with pytest.raises(ModelError, match="unsupported expression"):
        evaluate_expression("__import__('os')", {})


def test_malformed_model_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[links]\nname = ")
    with pytest.raises(ModelError, match="bad.toml: malformed model file"):
        load_skeleton(bad)
    missing = tmp_path / "missing.toml"
    with pytest.raises(ModelError, match="model file not found"):
        load_skeleton(missing)
    with pytest.raises(ModelError, match="unknown model preset 'horse'"):
        load_skeleton("horse")


_ROOT_LINK = '[[links]]\nname = "a"\njoint = {type = "free"}\n'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            _ROOT_LINK
            + '[[links]]\nname = "b"\nparent = "c"\njoint = {type = "revolute", axes = ["y"]}\n',
            "link 'b' has parent 'c'",
        ),
        ('[[links]]\nname = "a"\njoint = {type = "hinge"}\n', "joint type 'hinge'"),
        (
            _ROOT_LINK + '[[feet]]\nname = "F"\nlink = "a"\nlimb = "front"\n',
            "foot 'F' has limb 'front'; expected one of fore, hind",
        ),
    ],
    ids=["orphan link", "unknown joint type", "unknown limb"],
)
def test_inconsistent_model_files(tmp_path, text, message):
    model = tmp_path / "model.toml"
    model.write_text(text)
    with pytest.raises(ModelError, match=message):
        load_skeleton(model)


def test_forward_kinematics_matches_reference(cheetah, trial_dir: Path):
    """From the reference's 54 absolute angles the model reproduces its markers to 1e-6 m.

    Converted to the model's 28 relative coordinates the markers agree to 1e-5 m: the
    reference satisfies its joint constraints only to IPOPT's tolerance (<= 3e-5 rad).
    """
    ref = np.load(trial_dir / "reference" / "fte.npz")
    meta = json.loads((trial_dir / "metadata.json").read_text())
    params = cheetah.parameters(meta["subject"])
    assert list(ref["marker_names"]) == cheetah.marker_names
    rotations = link_rotations_from_euler_angles(cheetah, ref["q"], list(ref["q_names"]))
    absolute = marker_positions_from_rotations(cheetah, ref["q"][:, :3], rotations, params)
    np.testing.assert_allclose(absolute, ref["positions"], rtol=0, atol=1e-6)
    q = coordinates_from_euler_angles(cheetah, ref["q"], list(ref["q_names"]))
    np.testing.assert_allclose(
        marker_positions(cheetah, q, params), ref["positions"], rtol=0, atol=1e-5
    )


def test_coordinates_from_euler_angles(cheetah):
    angles = ("phi", "theta", "psi")
    names = ["x", "y", "z"] + [f"{ln}_{a}" for ln in cheetah.link_names for a in angles]
    q_abs = np.zeros((2, len(names)))
    q_abs[:, 2] = 0.5
    q_abs[:, names.index("base_psi")] = 0.3  # the whole animal turned: only the base yaws
    for link in cheetah.link_names:
        q_abs[:, names.index(f"{link}_psi")] = 0.3
    q_abs[:, names.index("UFL_theta")] = 0.2  # the left upper foreleg pitched: the shoulder
    q = coordinates_from_euler_angles(cheetah, q_abs, names)
    expected = np.zeros(cheetah.n_dof)
    expected[2] = 0.5
    expected[cheetah.dof_names.index("base_yaw")] = 0.3
    expected[cheetah.dof_names.index("l_shoulder_pitch")] = 0.2
    expected[cheetah.dof_names.index("l_front_knee_pitch")] = -0.2  # the calf stays vertical
    np.testing.assert_allclose(q, np.tile(expected, (2, 1)), atol=1e-12)
    with pytest.raises(ValueError, match="no column 'neck_phi'"):
        coordinates_from_euler_angles(cheetah, q_abs, [n.replace("neck_phi", "?") for n in names])

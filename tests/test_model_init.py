"""model init: a body model measured on the animal's own recording; bodies without feet."""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import wildmotion as wm
from wildmotion.cli.main import app
from wildmotion.errors import ModelError
from wildmotion.estimation.scaling import mirror_groups
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.model_init import read_marker_map, render_model_text
from wildmotion.synthetic.folder import synthesise_trial, write_synthetic_trial
from wildmotion.synthetic.gallop import make_synthetic_trial

runner = CliRunner()


def _preset_text(name: str) -> str:
    return (resources.files("wildmotion.presets") / f"{name}.toml").read_text()


def test_mirror_groups_pair_left_and_right() -> None:
    names = ["base", "UFL", "UFR", "l_thigh", "r_thigh", "tail"]
    assert mirror_groups(names) == [(0,), (1, 2), (3, 4), (5,)]


def test_marker_map_from_text_and_file(tmp_path: Path) -> None:
    assert read_marker_map("kneeL=l_knee, kneeR = r_knee") == {"kneeL": "l_knee", "kneeR": "r_knee"}
    path = tmp_path / "map.toml"
    path.write_text('kneeL = "l_knee"\n')
    assert read_marker_map(path) == {"kneeL": "l_knee"}
    with pytest.raises(ModelError, match="KEYPOINT=MARKER"):
        read_marker_map("kneeL")


def test_written_model_renames_markers_and_has_one_subject() -> None:
    human = wm.load_model("human")
    keep = [m for m in human.marker_names if not m.endswith(("_heel", "_small_toe", "head_top"))]
    renames = {m: m.replace("l_", "left_").replace("r_", "right_") for m in keep}
    dims = {n: (0.5, 1.0, 0.05) for n in human.link_names}
    text = render_model_text(_preset_text("human"), renames, "ada", dims, ["# measured"])
    model = skeleton_from_dict(tomllib.loads(text), "made.toml")
    assert model.marker_names == list(renames.values())
    assert set(model.subjects) == {"ada"} and model.default_subject == "ada"
    assert model.synthetic_gallop.subject == "ada"
    assert all(a in renames.values() and b in renames.values() for a, b in model.segments)
    np.testing.assert_allclose(model.parameters().length, 0.5)
    # the template's comments are kept, the renamed markers say what they were
    assert "de Leva" in text and "# the template's 'l_knee'" in text
    assert re.search(r"^# measured$", text, re.M)


def test_footless_model_fits_kinematics_and_kfte_says_why_not(tmp_path: Path) -> None:
    text = _preset_text("cheetah")
    data = tomllib.loads(text)
    for key in ("feet", "kinetics", "synthetic"):
        data.pop(key)
    data["display"].pop("joint_panels")
    data["evaluation"].pop("joint_groups")
    model = skeleton_from_dict(data, "footless.toml")
    assert model.feet == []
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=20), tmp_path / "trial")
    trial = wm.load_trial(folder, model=model)  # its contacts name feet the model lacks
    estimate = wm.fit(trial, "fte")
    metrics = wm.evaluate(estimate, reference=folder / "truth" / "truth.npz")
    assert metrics.mpe_mm < 20.0
    assert estimate.sizes["foot"] == 0
    with pytest.raises(ModelError, match="has no feet; the kinetic methods"):
        wm.fit(trial, "kfte-sinusoidal")


def test_model_init_refuses_unknown_template_and_existing_output(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "model",
            "init",
            "--template",
            "horse",
            "--from",
            str(tmp_path),
            "--out",
            str(tmp_path / "m.toml"),
        ],
    )
    assert result.exit_code == 1 and "unknown template 'horse'" in result.output
    (tmp_path / "m.toml").write_text("")
    result = runner.invoke(
        app,
        [
            "model",
            "init",
            "--template",
            "human",
            "--from",
            str(tmp_path),
            "--out",
            str(tmp_path / "m.toml"),
        ],
    )
    assert result.exit_code == 1 and "already exists" in result.output


def _altered(name: str, tmp_path: Path, factors: dict[str, float]) -> tuple[Path, np.ndarray]:
    """The preset as a model file whose default subject's lengths are scaled by ``factors``."""
    model = wm.load_model(name)
    params = model.parameters()
    lengths = params.length * np.array([factors.get(n, 1.0) for n in model.link_names])
    subject = model.default_subject
    dims = {
        n: (
            float(lengths[i]),
            float(params.mass[i]),
            float(params.radius[i] * lengths[i] / params.length[i]),
        )
        for i, n in enumerate(model.link_names)
    }
    renames = {m: m for m in model.marker_names}
    text = render_model_text(_preset_text(name), renames, subject, dims, [])
    path = tmp_path / f"{name}_altered.toml"
    path.write_text(text)
    return path, lengths


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "factors"),
    [
        (
            "human",
            {"l_thigh": 1.08, "r_thigh": 1.08, "trunk": 0.94, "l_forearm": 1.1, "r_forearm": 1.1},
        ),
        ("quadruped", {"UBL": 1.1, "UBR": 1.1, "bodyF": 0.92, "neck": 1.06}),
    ],
)
def test_model_from_synthetic_detections_fits_the_truth(
    name: str, factors: dict[str, float], tmp_path: Path
) -> None:
    """synth (a body other than the template's), model init from the detections, fit, evaluate."""
    model_file, true_lengths = _altered(name, tmp_path, factors)
    frames, fps = (120, 100.0) if name == "human" else (80, 100.0)
    made_trial = synthesise_trial(
        tmp_path / "trial", frames, 4, seed=3, fps=fps, model=str(model_file)
    )
    # the quadruped's lengths are measured on it as on a static trial (--static)
    trials, static = ([made_trial.folder], None) if name == "human" else ([], made_trial.folder)
    made = wm.init_model(name, trials, static=static)
    assert made.trials == [str(made_trial.folder)]
    assert not made.match.missing and not made.match.unused
    measured = {n: i for i, n in enumerate(made.skeleton.link_names)}
    lengths = made.skeleton.parameters().length
    for row in made.rows:
        assert row.measured and row.n_frames > 0.8 * frames
        i = measured[row.links[0]]
        assert lengths[i] == pytest.approx(true_lengths[i], rel=0.05), row.links
    out = wm.write_model(made, tmp_path / "model.toml")
    trial = wm.load_trial(made_trial.folder, model=out)
    estimate = wm.fit(trial, "fte")
    metrics = wm.evaluate(estimate, reference=made_trial.folder / "truth" / "truth.npz")
    assert metrics.mpe_mm <= 15.0


@pytest.mark.slow
def test_lengths_measured_on_a_trial_without_one_camera_fit_the_truth(tmp_path: Path) -> None:
    """measure_lengths on a read trial, one camera left out: the altered lengths within 5 %."""
    factors = {"l_thigh": 1.08, "r_thigh": 1.08, "trunk": 0.94, "l_forearm": 1.1, "r_forearm": 1.1}
    model_file, true_lengths = _altered("human", tmp_path, factors)
    made_trial = synthesise_trial(
        tmp_path / "trial", 120, 4, seed=3, fps=100.0, model=str(model_file)
    )
    trial = wm.load_trial(made_trial.folder, model="human")  # the template's own lengths
    fewer = wm.without_cameras(trial, [trial.camera_names[0]])
    fit = wm.measure_lengths(fewer)
    template = trial.body_model().parameters().length
    changed = [i for i, n in enumerate(trial.body_model().link_names) if n in factors]
    assert np.max(np.abs(template[changed] / true_lengths[changed] - 1)) > 0.05  # a real change
    for i, link in enumerate(trial.body_model().link_names):
        group = next(g for g, links in enumerate(fit.groups) if i in links)
        assert fit.measured[group] or i not in changed, link  # the altered links are measured
        if fit.measured[group]:
            assert fit.length[i] == pytest.approx(true_lengths[i], rel=0.05), link


@pytest.mark.slow
def test_model_init_cli_on_a_shared_trial(shared_data: Path, tmp_path: Path) -> None:
    """On a shared cheetah trial the measured model fits the detections at least as well."""
    folder = shared_data / "acinoset" / "2017_08_29_top_jules_run1_1"
    out = tmp_path / "jules.toml"
    result = runner.invoke(
        app, ["model", "init", "--template", "cheetah", "--from", str(folder), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert "segment lengths of 'jules'" in result.output and "UFL/R" in result.output
    made = wm.load_model(out)
    assert made.default_subject == "jules" and made.parameters().total_mass == pytest.approx(
        wm.load_trial(folder).body_mass_kg, rel=1e-3
    )
    from wildmotion.model.detections import used_detections

    def median_px(model: str | Path) -> float:
        trial = wm.load_trial(folder, model=model)
        estimate = wm.fit(trial, "fte")
        used = used_detections(trial.keypoints.to_numpy(), trial.likelihood.to_numpy(), 0.5)
        return float(
            np.median(np.linalg.norm(estimate["reprojection_residual"].values, axis=-1)[used])
        )

    assert median_px(out) <= median_px("cheetah") + 0.1


def test_a_static_trial_measures_the_lengths(tmp_path: Path) -> None:
    """--static: a person standing still (one pose, 40 frames of detections) sets the lengths."""
    from dataclasses import replace

    from wildmotion.skeleton.kinematics import marker_positions
    from wildmotion.synthetic.folder import write_synthetic_trial
    from wildmotion.synthetic.gallop import dlc_like_detections, make_synthetic_trial

    factors = {"l_thigh": 1.08, "r_thigh": 1.08, "trunk": 0.94, "l_forearm": 1.1, "r_forearm": 1.1}
    model_file, true_lengths = _altered("human", tmp_path, factors)
    walk = make_synthetic_trial(n_frames=40, fps=100.0, seed=3, model=str(model_file))
    skeleton = wm.load_model(model_file)
    q = np.repeat(walk.q_true[20:21], 40, axis=0)  # mid-stride pose, held
    positions = marker_positions(skeleton, q, skeleton.parameters())
    detections, likelihood = dlc_like_detections(walk.rig, positions, seed=4)
    standing = replace(
        walk,
        q_true=q,
        positions_true=positions,
        detections=detections,
        likelihood=likelihood,
        contacts={},
    )
    folder = write_synthetic_trial(standing, tmp_path / "standing")
    made = wm.init_model("human", [], static=folder)
    measured = {n: i for i, n in enumerate(made.skeleton.link_names)}
    lengths = made.skeleton.parameters().length
    for row in made.rows:
        i = measured[row.links[0]]
        assert lengths[i] == pytest.approx(true_lengths[i], rel=0.05), row.links

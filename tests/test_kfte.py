"""K-FTE: GRF priors, contact schedule and an end-to-end kinetic fit on force-plate data."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wildmotion.errors import ModelError
from wildmotion.estimation.contact import (
    ContactSchedule,
    Stance,
    contact_mask,
    detect_stances,
    infer_limb_roles,
    retime_stance,
    stance_frames,
)
from wildmotion.estimation.kfte import KfteOptions
from wildmotion.estimation.priors import (
    GRF_PRIORS,
    FreeformPrior,
    SinusoidalPrior,
    grf_prior,
    sinusoidal_profile,
)
from wildmotion.io.skeleton import load_skeleton, skeleton_from_dict

PAIRS = {"fore": ("HFL", "HFR"), "hind": ("HBL", "HBR")}

CHEETAH = load_skeleton("cheetah")
KINETICS = CHEETAH.kinetics
STANCE_TIME = KINETICS.stance_time_s


def peak_vertical_force(speed: float, role: str, limb: str) -> float:
    return KINETICS.peak_vertical_grf(speed, role, limb)


def cheetah_profile(stances, n_frames, speed, fps, peaks=None):
    schedule = ContactSchedule(CHEETAH, stances, n_frames, fps, speed)
    return SinusoidalPrior(peaks_bw=peaks).profile(schedule)


def test_cheetah_model_file_carries_the_reference_regressions():
    """The [kinetics] lines of the preset are the reference's (kfte-reference.md 3.7)."""
    lines = {k: v.points for k, v in KINETICS.peak_vertical_grf_bw.items()}
    assert lines == {
        "leading_fore": ((9.0, 2.0), (15.0, 1.8)),
        "trailing_fore": ((9.5, 2.1), (15.0, 2.0)),
        "leading_hind": ((9.0, 2.1), (15.0, 2.6)),
        "trailing_hind": ((9.0, 1.7), (15.0, 2.5)),
    }
    assert STANCE_TIME.points == ((9.0, 0.09), (14.0, 0.06))


@pytest.mark.parametrize(
    ("kinetics", "message"),
    [
        ({"stance_time_s": [[9.0, 0.09]]}, "two \\[speed m/s, value\\] points"),
        ({"stance_time_s": [[9.0, 0.09], [9.0, 0.06]]}, "different speeds"),
        ({"peak_vertical_grf_bw": {"leading_front": [[9, 2], [15, 1.8]]}}, "lines named"),
        ({"stance_time": [[9.0, 0.09], [14.0, 0.06]]}, "expected a table with fields"),
    ],
)
def test_kinetics_section_of_a_model_file_is_checked(kinetics, message):
    import tomllib
    from importlib import resources

    data = tomllib.loads((resources.files("wildmotion.presets") / "cheetah.toml").read_text())
    with pytest.raises(ModelError, match=f"cheetah: kinetics.*{message}"):
        skeleton_from_dict({**data, "kinetics": kinetics}, "cheetah")
    del data["kinetics"]
    assert skeleton_from_dict(data, "cheetah").kinetics is None  # the section is optional


def test_priors_are_found_by_name_and_unknown_names_are_refused():
    options = KfteOptions(sinusoidal_band=0.3, peak_grf_bw={"HFL": 1.5}, max_grf_bw=4.0)
    assert list(GRF_PRIORS) == ["sinusoidal", "freeform", "learned", "measured"]
    assert grf_prior("sinusoidal", options) == SinusoidalPrior(0.3, 0.2, {"HFL": 1.5})
    assert grf_prior("freeform", options) == FreeformPrior(4.0)
    mine = FreeformPrior(2.0)
    assert grf_prior(mine, options) is mine
    with pytest.raises(ValueError, match="unknown GRF prior 'bogus'; known priors: sinusoidal"):
        grf_prior("bogus", options)


@pytest.mark.parametrize(
    ("speed", "role", "limb", "peak"),
    [
        (9.0, "leading", "fore", 2.0),
        (15.0, "leading", "fore", 1.8),
        (9.5, "trailing", "fore", 2.1),
        (15.0, "trailing", "fore", 2.0),
        (9.0, "leading", "hind", 2.1),
        (15.0, "leading", "hind", 2.6),
        (9.0, "trailing", "hind", 1.7),
        (12.0, "trailing", "hind", 2.1),
    ],
)
def test_peak_force_models(speed, role, limb, peak):
    assert peak_vertical_force(speed, role, limb) == pytest.approx(peak, abs=1e-12)


def test_peak_force_model_rejects_unknown_roles():
    with pytest.raises(ValueError, match="unknown limb role 'TBD'"):
        peak_vertical_force(10.0, "TBD", "fore")


def test_sinusoidal_profile_matches_the_reference_sample():
    """Reference 2019_03_07 phantom HFL (leading fore), contact frames 168-180 of 135-192.

    At 6.082 m/s its largest stored sample is 2.082 BW (kfte-reference.md 3.7): the leading
    fore line gives a 2.0973 BW peak, sampled at sin(6 pi / 13).
    """
    start, end, first = 168, 180, 135
    peak = peak_vertical_force(6.082, "leading", "fore")
    fz, fx = sinusoidal_profile(start - first, end - first, 58, peak, braking_sign=-1.0)
    nonzero = np.flatnonzero(np.abs(fz) > 1e-12)
    assert nonzero[0] == start - first and nonzero[-1] == end - first - 1  # frames c0..c1-1
    assert fz.max() == pytest.approx(peak * np.sin(6 * np.pi / 13), abs=1e-9)
    assert fz.max() == pytest.approx(2.082, abs=5e-4)
    # Fx: braking first (sign -1: running along +x), then propulsion, zero at the ends
    window = fx[start - first - 1 : end - first + 1]
    samples = window.size
    t = np.linspace(0, samples, samples)
    p = samples // 2
    assert window[0] == pytest.approx(0.0, abs=1e-12)
    assert np.interp(p // 2, t, window) == pytest.approx(-0.5 * peak, abs=0.05)
    assert window[-1] == pytest.approx(0.0, abs=1e-12)
    assert window[: samples // 2].mean() < 0 < window[samples // 2 + 1 :].mean()


def test_sinusoidal_profile_is_cut_to_the_trial():
    """A window past the trial is profiled whole, then cut (not squeezed into the trial)."""
    whole, _ = sinusoidal_profile(5, 11, 20, 2.0, 1.0)
    cut, _ = sinusoidal_profile(-5, 1, 10, 2.0, 1.0)
    assert cut.shape == (10,)
    np.testing.assert_allclose(cut[:2], whole[10:12])
    assert np.all(cut[2:] == 0.0)


def test_sinusoidal_prior_continues_stances_cut_by_the_trial():
    """A stance cut by the trial end gets the start of a full-length half-sine."""
    n, fps, speed = 40, 200.0, 12.0
    length = stance_frames(STANCE_TIME, speed, fps)
    profile = cheetah_profile([Stance("HBL", 36, 39, "leading")], n, speed, fps)
    peak = peak_vertical_force(speed, "leading", "hind")
    full, _ = sinusoidal_profile(36, 36 + length - 1, n + length, peak, 1.0)
    np.testing.assert_allclose(profile[:, CHEETAH.foot_names.index("HBL"), 2], full[:n])
    assert profile[:, CHEETAH.foot_names.index("HBL"), 2].max() < 0.8 * peak


def test_limb_roles_inferred_from_contact_order():
    stances = [
        Stance("HFL", 11, 20),
        Stance("HFR", 3, 12),
        Stance("HBL", 30, 40),
        Stance("HBR", 37, 47, "leading"),
    ]
    roles = {s.foot: s.role for s in infer_limb_roles(stances, PAIRS)}
    assert roles == {"HFL": "leading", "HFR": "trailing", "HBL": "trailing", "HBR": "leading"}


def test_limb_roles_of_contacts_under_way_at_the_start_are_ordered_by_their_ends():
    stances = [Stance("HFL", 0, 6), Stance("HFR", 0, 3)]
    roles = {s.foot: s.role for s in infer_limb_roles(stances, PAIRS)}
    assert roles == {"HFL": "leading", "HFR": "trailing"}
    same = infer_limb_roles([Stance("HFL", 0, 3), Stance("HFR", 0, 3)], PAIRS)
    assert [s.role for s in same] == [None, None]


def test_limb_role_of_a_foot_without_partner_comes_from_the_trial_edge():
    # the partner's contact lies before the trial (lonely contact at the start: leading) or
    # after it (at the end: trailing); in the middle of the trial nothing can be said
    stances = [Stance("HFL", 2, 11), Stance("HBR", 30, 38)]
    roles = {s.foot: s.role for s in infer_limb_roles(stances, PAIRS, n_frames=40)}
    assert roles == {"HFL": "leading", "HBR": "trailing"}
    middle = infer_limb_roles([Stance("HBL", 20, 29)], PAIRS, n_frames=60)
    assert middle[0].role is None
    assert infer_limb_roles([Stance("HFL", 2, 11)], PAIRS)[0].role is None  # no n_frames


def test_contact_mask():
    mask = contact_mask([Stance("HFL", 2, 4), Stance("HBR", 8, 12)], ["HFL", "HBR"], 10)
    assert mask[:, 0].tolist() == [0, 0, 1, 1, 1, 0, 0, 0, 0, 0]
    assert mask[:, 1].tolist() == [0] * 8 + [1, 1]


def test_retime_stance_moves_a_window_to_where_the_foot_is_down():
    height = np.full(20, 0.2)
    height[9:14] = [0.01, -0.01, 0.0, 0.02, 0.0]  # the foot is down at frames 9..13
    # a window 3 frames early moves onto the stance, keeping its length
    assert retime_stance(Stance("HFL", 6, 10, "leading"), height, 3) == Stance(
        "HFL", 9, 13, "leading"
    )
    # no further than max_shift
    assert retime_stance(Stance("HFL", 3, 7), height, 2) == Stance("HFL", 5, 9)
    # a window that already fits stays; ties keep the smallest shift
    assert retime_stance(Stance("HFL", 9, 13), height, 3) == Stance("HFL", 9, 13)
    assert retime_stance(Stance("HFL", 5, 9), np.zeros(20), 3) == Stance("HFL", 5, 9)
    # never beyond the trial
    assert retime_stance(Stance("HFL", 15, 19), height, 4).end <= 19


def test_only_auto_detected_contacts_are_retimed(tmp_path: Path):
    from wildmotion.api import load_trial
    from wildmotion.estimation.contact import kinematic_foot_heights, trial_stances
    from wildmotion.synthetic.folder import write_synthetic_trial
    from wildmotion.synthetic.gallop import make_synthetic_trial

    cheetah = load_skeleton("cheetah")
    synthetic = make_synthetic_trial(n_frames=30, seed=1)
    folder = write_synthetic_trial(synthetic, tmp_path / "t")
    meta = json.loads((folder / "metadata.json").read_text())
    trial0 = load_trial(folder, cheetah)
    params = cheetah.parameters(trial0.subject)
    foot, windows = next((f, w) for f, w in meta["contacts"].items() if w)
    true = windows[0]
    early = dict(true, start=true["start"] - 2, end=true["end"] - 2)
    for source, expected_start in (
        ("auto_detected", true["start"]),
        ("force_plate", early["start"]),
    ):
        meta["contacts"] = {foot: [dict(early, source=source)]}
        (folder / "metadata.json").write_text(json.dumps(meta))
        trial = load_trial(folder, cheetah)
        (stance,) = trial_stances(
            trial, kinematic_foot_heights(trial, cheetah, params, synthetic.q_true)
        )
        assert stance.start + trial.start_frame == expected_start
        assert stance.end - stance.start == true["end"] - true["start"]


def test_contacts_are_detected_only_with_the_models_stance_time(tmp_path: Path):
    """No windows in the metadata: detected with the model's stance time, or a clear error."""
    from dataclasses import replace

    from wildmotion.api import load_trial
    from wildmotion.estimation.contact import (
        DETECTED_SOURCE,
        kinematic_foot_heights,
        schedule_stances,
    )
    from wildmotion.synthetic.folder import write_synthetic_trial
    from wildmotion.synthetic.gallop import make_synthetic_trial

    synthetic = make_synthetic_trial(n_frames=30, seed=1)
    folder = write_synthetic_trial(synthetic, tmp_path / "t")
    meta = json.loads((folder / "metadata.json").read_text())
    meta["contacts"] = {}
    (folder / "metadata.json").write_text(json.dumps(meta))
    trial = load_trial(folder, CHEETAH)
    params = CHEETAH.parameters(trial.subject)
    heights = kinematic_foot_heights(trial, CHEETAH, params, synthetic.q_true)
    stances, source = schedule_stances(trial, heights, 12.0)
    assert source == DETECTED_SOURCE and stances
    assert all(s.end - s.start + 1 <= stance_frames(STANCE_TIME, 12.0, trial.fps) for s in stances)
    for kinetics in (None, replace(KINETICS, stance_time_s=None)):
        trial.model = replace(CHEETAH, kinetics=kinetics)
        with pytest.raises(ValueError, match="no stance-time model.*give the contact windows"):
            schedule_stances(trial, heights, 12.0)


@pytest.mark.slow
def test_kfte_on_force_plate_trial(
    shared_data: Path, caplog: pytest.LogCaptureFixture, tmp_path: Path
):
    """Kinetic T1: GRF against the force plates and every contact constraint at the solution.

    Then its report and its exports, as a user makes them from such an estimate.
    """
    from wildmotion.api import fit, load_trial
    from wildmotion.evaluation import mpe
    from wildmotion.skeleton.kinematics import foot_positions

    cheetah = load_skeleton("cheetah")
    folder = shared_data / "kinetic" / "2009_09_07_arabia_trial06"
    trial = load_trial(folder, cheetah)
    with caplog.at_level(logging.WARNING, logger="wildmotion"):
        ds = fit(trial, "kfte-sinusoidal")
    assert ds.attrs["success"]
    grf = ds["grf"].to_numpy()
    plates = trial.force_plates.sel(foot=cheetah.foot_names).to_numpy()
    both = np.isfinite(grf[..., 2]) & np.isfinite(plates[..., 2])
    rmse = np.sqrt(np.mean((grf[..., 2][both] - plates[..., 2][both]) ** 2))
    assert rmse <= 171.0  # the paper's sinusoidal K-FTE: 171 N
    inner = grf[1:-1]
    contact = ds["contact"].to_numpy()[1:-1].astype(bool)
    assert np.all(inner[~contact] == 0.0)  # forces only inside contact windows
    assert np.all(inner[..., 2] >= -1e-6)  # non-negative normal force
    mu = ds.attrs["options"]["friction"]
    hx, hy = ds.attrs["grf_track_direction"]  # the pyramid's axes: along and across the run
    along_across = inner[..., :2] @ np.array([[hx, -hy], [hy, hx]])
    assert np.all(np.abs(along_across) <= mu * inner[..., 2:3] + 1e-4)  # friction pyramid
    weight = ds.attrs["body_weight_N"]
    assert np.nanmax(np.abs(ds["dynamics_slack"].to_numpy()[:, :3])) < 0.1 * weight
    feet = foot_positions(cheetah, ds["q"].to_numpy(), cheetah.parameters("arabia"))
    opts = ds.attrs["options"]
    windows = ds.attrs["contacts"]
    for w in windows:
        j = cheetah.foot_names.index(w["foot"])
        k = np.arange(w["start"], w["end"] + 1) - trial.start_frame
        height = feet[k, j, 2] - trial.ground_height
        assert np.all(np.abs(height) <= opts["foot_band"] + 1e-5)  # on the ground in stance
        speed = np.abs(np.diff(feet[k, j, :2], axis=0)) * trial.fps
        assert np.all(speed <= opts["no_slip_speed"] + 1e-4)  # no slip
    assert np.all(feet[..., 2] - trial.ground_height >= -opts["foot_band"] - 1e-5)
    assert mpe(ds["position"].to_numpy(), ds["fte_position"].to_numpy()) <= 35.0
    # the plates' HFL peaks at 1.20 body weights, under the band's floor (80 % of the prior's
    # peak, 1.47 BW at this speed): the estimate lies on that floor
    bounds = ds.attrs["grf_prior_bound_frames"]
    prior = ds["grf_prior"].sel(space="z").to_numpy()[1:-1] / weight
    fz = inner[..., 2] / weight
    for j, foot in enumerate(cheetah.foot_names):
        on = contact[:, j]
        floor = np.sum(fz[on, j] <= 0.8 * prior[on, j] + 1e-3)
        assert bounds[foot] == {
            "floor": floor,
            "ceiling": np.sum(fz[on, j] >= 1.2 * prior[on, j] - 1e-3),
            "stance": on.sum(),
        }
    assert bounds["HFL"]["floor"] >= bounds["HFL"]["stance"] / 2
    assert "vertical GRF of HFL (floor," in caplog.text
    meta = json.loads((folder / "metadata.json").read_text())
    assert ds.attrs["body_weight_N"] == pytest.approx(meta["body_weight_N"], rel=1e-6)
    np.testing.assert_allclose(ds["foot_position"].to_numpy(), feet, atol=1e-12)

    from wildmotion.io.export import export_estimate
    from wildmotion.viz.estimate import write_report

    figures = write_report(ds, tmp_path / "report", trial.force_plates, formats=("png",))
    assert {p.stem for p in figures} >= {"grf", "joint_kinetics", "stick_figures"}
    assert all(p.stat().st_size > 10_000 for p in figures if p.suffix == ".png")
    timing = pd.read_csv(tmp_path / "report" / "contact_timing.csv", index_col="stance")
    assert len(timing) == len(windows)  # the plate windows: every stance timed against itself
    exported = {p.name for p in export_estimate(ds, tmp_path / "export")}
    assert {"markers.trc", "markers.c3d", "grf.mot", "joint_torques.sto", "cam3.csv"} <= exported
    loads = pd.read_csv(tmp_path / "export" / "grf.mot", sep="\t", skiprows=6, index_col="time")
    assert len(loads) == ds.sizes["frame"] - 2
    np.testing.assert_allclose(  # OpenSim's y is the world's z
        loads["HBR_ground_force_vy"], ds["grf"].sel(foot="HBR", space="z")[1:-1], atol=1e-5
    )


@pytest.mark.slow
def test_kfte_detects_contacts_when_the_metadata_has_none(shared_data: Path, tmp_path: Path):
    """Kinetic T1 without its contact windows: found on the FTE within 2 frames of the plates."""
    from wildmotion.api import fit, load_trial

    cheetah = load_skeleton("cheetah")
    source = shared_data / "kinetic" / "2009_09_07_arabia_trial06"
    folder = tmp_path / source.name
    folder.mkdir()
    for item in ("pose_2d", "calibration", "force_plates"):
        (folder / item).symlink_to(source / item)
    meta = json.loads((source / "metadata.json").read_text())
    plates = {foot: windows[0] for foot, windows in meta.pop("contacts").items()}
    (folder / "metadata.json").write_text(json.dumps(meta))
    trial = load_trial(folder, cheetah)
    assert not any(trial.contacts.values())
    ds = fit(trial, "kfte-freeform")
    assert ds.attrs["success"]
    assert ds.attrs["contact_source"] == "detected on the kinematic FTE"
    found = {w["foot"]: w for w in ds.attrs["contacts"]}
    assert sorted(found) == sorted(plates)
    for foot, window in plates.items():
        assert abs(found[foot]["start"] - window["start"]) <= 2
        assert abs(found[foot]["end"] - window["end"]) <= 2
    grf = ds["grf"].to_numpy()
    measured = trial.force_plates.sel(foot=cheetah.foot_names).to_numpy()
    both = np.isfinite(grf[..., 2]) & np.isfinite(measured[..., 2])
    rmse = np.sqrt(np.mean((grf[..., 2][both] - measured[..., 2][both]) ** 2))
    assert rmse <= 300.0  # the freeform target with the plates' own windows


def test_sinusoidal_bounds_are_well_posed_band():
    n = 30
    windows = [(1, 9, "trailing"), (6, 14, "leading"), (15, 24, "trailing"), (20, 29, "leading")]
    stances = [Stance(f, s, e, r) for f, (s, e, r) in zip(CHEETAH.foot_names, windows, strict=True)]
    schedule = ContactSchedule(CHEETAH, stances, n, 200.0, 12.0)
    bounds = SinusoidalPrior.from_options(KfteOptions()).bounds(schedule)
    profile, lo, hi = bounds.profile, bounds.lower, bounds.upper
    np.testing.assert_array_equal(profile, cheetah_profile(stances, n, 12.0, 200.0))
    assert np.all(lo <= hi)
    inside = schedule.mask & (profile[..., 2] > 0)
    np.testing.assert_array_equal(bounds.contact, inside)
    np.testing.assert_allclose(lo[..., 2][inside], 0.8 * profile[..., 2][inside])
    np.testing.assert_allclose(hi[..., 2][inside], 1.2 * profile[..., 2][inside])
    # horizontal: the reference's four polygon components, +-0.2 BW where their profile is 0
    fx = profile[..., 0][inside]
    np.testing.assert_allclose(lo[..., 0][inside], fx - 0.2 * np.abs(fx) - 0.2)
    np.testing.assert_allclose(hi[..., 0][inside], fx + 0.2 * np.abs(fx) + 0.2)
    np.testing.assert_allclose(lo[..., 1][inside], -0.4)
    np.testing.assert_allclose(hi[..., 1][inside], 0.4)
    assert np.all(lo[~inside] == 0) and np.all(hi[~inside] == 0)


def test_freeform_bounds_are_the_force_box_in_the_windows():
    stances = [Stance("HFL", 2, 5), Stance("HBR", 4, 9)]
    schedule = ContactSchedule(CHEETAH, stances, 10, 200.0, 12.0)
    bounds = FreeformPrior(3.0).bounds(schedule)
    assert bounds.profile is None
    np.testing.assert_array_equal(bounds.contact, schedule.mask)
    on = schedule.mask
    np.testing.assert_array_equal(bounds.lower[on], np.tile([-3.0, -3.0, 0.0], (on.sum(), 1)))
    np.testing.assert_array_equal(bounds.upper[on], np.full((on.sum(), 3), 3.0))
    assert np.all(bounds.lower[~on] == 0) and np.all(bounds.upper[~on] == 0)
    assert FreeformPrior().diagnose(np.zeros((10, 4)), bounds) is None


def test_weight_support_is_the_mean_summed_vertical_bound():
    from wildmotion.estimation.kfte import weight_support

    lo, hi = np.zeros((12, 4, 3)), np.zeros((12, 4, 3))
    lo[1:-1, :2, 2], hi[1:-1, :2, 2] = 0.4, 0.6  # two feet down on every interior frame
    hi[0], hi[-1] = 9.0, 9.0  # the end frames carry no GRF variables and do not count
    assert weight_support(lo, hi) == pytest.approx((0.8, 1.2))


def test_prior_bound_frames_counts_stance_frames_on_each_edge():
    from wildmotion.estimation.priors import prior_bound_frames

    lo, hi = np.full((6, 2), 0.8), np.full((6, 2), 1.2)
    mask = np.zeros((6, 2), dtype=bool)
    mask[1:5, 0] = True  # foot A: 4 stance frames; foot B never down
    fz = np.array([[0.0, 0], [0.8, 0], [0.8005, 0], [1.0, 0], [1.2, 0], [5.0, 0]])
    counts = prior_bound_frames(fz, lo, hi, mask, ["A", "B"])
    assert counts == {"A": {"floor": 2, "ceiling": 1, "stance": 4}}


def test_sinusoidal_prior_profiles_every_stance_of_a_foot():
    """Over several strides each stance gets its half-sine (the reference profiled the first)."""
    cheetah = CHEETAH
    stances = [
        Stance("HFL", 2, 9, "leading"),
        Stance("HFL", 30, 37, "leading"),
        Stance("HFR", 5, 12, "trailing"),
    ]
    profile = cheetah_profile(stances, 45, 12.0, 200.0)
    hfl = profile[:, cheetah.foot_names.index("HFL"), 2]
    one, _ = sinusoidal_profile(2, 9, 45, peak_vertical_force(12.0, "leading", "fore"), 1.0)
    two, _ = sinusoidal_profile(30, 37, 45, peak_vertical_force(12.0, "leading", "fore"), 1.0)
    np.testing.assert_allclose(hfl, one + two)
    assert hfl[30:38].max() > 1.5


def test_given_peak_forces_replace_the_speed_regression():
    """A foot's given peak sets its half-sine; a foot not given keeps the regression."""
    cheetah = CHEETAH
    stances = [Stance("HFL", 2, 9, None), Stance("HBL", 20, 29, "leading")]
    profile = cheetah_profile(stances, 40, 12.0, 200.0, peaks={"HFL": 1.1})
    hfl, _ = sinusoidal_profile(2, 9, 40, 1.1, -1.0)  # no role needed for a given peak
    hbl, _ = sinusoidal_profile(20, 29, 40, peak_vertical_force(12.0, "leading", "hind"), -1.0)
    np.testing.assert_allclose(profile[:, cheetah.foot_names.index("HFL"), 2], hfl)
    np.testing.assert_allclose(profile[:, cheetah.foot_names.index("HBL"), 2], hbl)
    with pytest.raises(ValueError, match=r"unknown feet \['HXX'\].*'HFL'"):
        cheetah_profile(stances, 40, 12.0, 200.0, peaks={"HXX": 1.0})
    with pytest.raises(ValueError, match="positive body weights.*HFL"):
        cheetah_profile(stances, 40, 12.0, 200.0, peaks={"HFL": -1.0})
    with pytest.raises(ValueError, match="no limb role"):
        cheetah_profile(stances, 40, 12.0, 200.0)


def test_stance_frames_follow_the_speed_model():
    assert stance_frames(STANCE_TIME, 9.0, 200.0) == 18  # 0.09 s
    assert stance_frames(STANCE_TIME, 14.0, 200.0) == 12  # 0.06 s
    assert stance_frames(STANCE_TIME, 40.0, 200.0) == 8  # clipped at 0.04 s
    assert stance_frames(STANCE_TIME, 9.0, 10.0) == 2  # at least 2 frames


def test_detect_stances_centres_a_speed_based_window_on_the_lowest_frame():
    n, fps, speed = 60, 200.0, 12.0
    length = stance_frames(STANCE_TIME, speed, fps)  # 14 frames
    heights = np.full((n, 2), 0.3)
    heights[10:30, 0] = 0.02  # a long low run: the window is centred on its lowest frame
    heights[17, 0] = 0.0
    heights[40:44, 0] = 0.04  # a second, short touch of the same foot
    heights[41, 0] = 0.03
    heights[55:, 1] = 0.01  # down at the end of the trial: cut to the trial
    heights[58, 1] = 0.0
    found = detect_stances(heights, ["HFL", "HBL"], speed, fps, STANCE_TIME)
    half = (length - 1) // 2
    assert found == [
        Stance("HFL", 17 - half, 17 - half + length - 1),
        Stance("HFL", 41 - half, 41 - half + length - 1),
        Stance("HBL", 58 - half, n - 1),
    ]
    assert detect_stances(np.full((n, 2), 0.3), ["HFL", "HBL"], speed, fps, STANCE_TIME) == []


def test_detect_stances_keeps_the_lower_of_two_overlapping_windows():
    heights = np.full((40, 1), 0.3)
    heights[10, 0], heights[14, 0] = 0.04, 0.01  # two runs, 4 frames apart
    found = detect_stances(heights, ["HFL"], 12.0, 200.0, STANCE_TIME)
    assert len(found) == 1 and found[0].start <= 14 <= found[0].end
    assert (found[0].start + found[0].end) // 2 in (13, 14)

"""Torques from measured forces (``kfte-measured``): the plates' GRF fixed, the rest free."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from test_kfte_tiny import TINY, standing_still

from wildmotion.errors import TrialError
from wildmotion.estimation.contact import ContactSchedule, Stance
from wildmotion.estimation.fte import fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.measured_grf import MeasuredPrior, plate_stances
from wildmotion.evaluation import torque_agreement
from wildmotion.io.forceplates import load_force_plates, write_force_plates
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.skeleton.dynamics import inverse_dynamics

N = 12


def _plates(weight: float) -> xr.DataArray:
    """Standing on two feet: each half the weight, equal and opposite fore-aft forces.

    L's lateral force was not recorded (NaN); R's fore-aft force at frame 6 lies outside the
    friction pyramid (mu 1.3). The end frames are unloaded.
    """
    f = np.zeros((N, 2, 3))
    f[1:-1, :, 2] = weight / 2
    f[1:-1, 0, 0] = 0.1 * weight
    f[1:-1, 1, 0] = -0.1 * weight
    f[1:-1, 0, 1] = np.nan
    f[6, 1, 0] = -0.9 * weight
    return xr.DataArray(
        f,
        dims=("frame", "foot", "space"),
        coords={"frame": 100 + np.arange(N), "foot": ["L", "R"], "space": ["x", "y", "z"]},
    )


@pytest.fixture(scope="module")
def tiny():
    model = skeleton_from_dict(TINY, "tiny")
    return model, model.parameters("s")


def test_measured_components_are_fixed_and_the_missing_one_bounded(tiny):
    model, params = tiny
    weight = params.total_mass * model.gravity
    prior = MeasuredPrior.from_plates(_plates(weight), 100 + np.arange(N), weight, KfteOptions())
    assert prior.clipped_frames == 1  # R at frame 6: 0.9 W against mu Fz = 0.65 W
    stances = plate_stances(prior)
    assert stances == [Stance("L", 1, N - 2), Stance("R", 1, N - 2)]
    bounds = prior.bounds(ContactSchedule(model, stances, N, 100.0, 0.0))
    inner = slice(1, N - 1)
    np.testing.assert_array_equal(bounds.lower[inner, :, 2], 0.5)
    np.testing.assert_array_equal(bounds.upper[inner, :, 2], 0.5)
    np.testing.assert_array_equal(bounds.lower[inner, 0, 0], 0.1)  # recorded: fixed
    np.testing.assert_array_equal(bounds.upper[inner, 0, 0], 0.1)
    np.testing.assert_allclose(bounds.lower[inner, 0, 1], -0.1)  # not recorded: |Fy| <= |Fx|
    np.testing.assert_allclose(bounds.upper[inner, 0, 1], 0.1)
    assert bounds.lower[6, 1, 0] == pytest.approx(-1.3 * 0.5)  # scaled onto the pyramid
    np.testing.assert_array_equal(bounds.lower[[0, -1]], 0.0)  # unloaded: no force
    np.testing.assert_array_equal(bounds.upper[[0, -1]], 0.0)
    assert np.isnan(bounds.profile[inner, 0, 1]).all()  # the free component has no input
    np.testing.assert_array_equal(bounds.profile[inner, 0, 0], 0.1)
    np.testing.assert_array_equal(bounds.profile[[0, -1]], 0.0)


def test_feet_without_plates_are_free_in_their_windows(tiny):
    model, params = tiny
    weight = params.total_mass * model.gravity
    plates = _plates(weight).sel(foot=["L"])
    prior = MeasuredPrior.from_plates(plates, 100 + np.arange(N), weight, KfteOptions())
    schedule = ContactSchedule(model, [Stance("L", 1, N - 2), Stance("R", 3, 8)], N, 100.0, 0.0)
    bounds = prior.bounds(schedule)
    big = KfteOptions().max_grf_bw
    np.testing.assert_array_equal(bounds.upper[3:9, 1], big)
    np.testing.assert_array_equal(bounds.lower[3:9, 1], np.tile([-big, -big, 0.0], (6, 1)))
    np.testing.assert_array_equal(bounds.upper[[1, 2, 9, 10], 1], 0.0)


def test_measured_prior_refuses_what_it_cannot_use(tiny):
    model, params = tiny
    weight = params.total_mass * model.gravity
    with pytest.raises(ValueError, match="needs force-plate forces"):
        MeasuredPrior.from_options(KfteOptions())
    plates = _plates(weight).assign_coords(foot=["L", "X"])
    prior = MeasuredPrior.from_plates(plates, 100 + np.arange(N), weight, KfteOptions())
    with pytest.raises(ValueError, match=r"feet \['X'\] that model 'tiny' does not have"):
        prior.check(model)
    later = MeasuredPrior.from_plates(_plates(weight), 500 + np.arange(N), weight, KfteOptions())
    with pytest.raises(ValueError, match="carry no load"):
        later.check(model)


def test_standing_on_measured_forces_gives_their_inverse_dynamics(tiny):
    """The K-FTE keeps the measured forces exactly; its torques are those forces' ID."""
    model, params = tiny
    weight = params.total_mass * model.gravity
    q, rig, truth, det, lik = standing_still(model, params, N)
    kin = fit_fte(model, params, rig, det, lik, 100.0)
    plates = _plates(weight)
    plates[6, 1, 0] = -0.1 * weight  # inside the pyramid everywhere
    prior = MeasuredPrior.from_plates(plates, 100 + np.arange(N), weight, KfteOptions())
    res = fit_kfte(
        model, params, rig, det, lik, 100.0, kin.q, plate_stances(prior), 0.0, prior=prior
    )
    measured = plates.to_numpy()[1:-1]
    grf = res.grf[1:-1]
    np.testing.assert_allclose(grf[..., 2], measured[..., 2], atol=1e-9)
    np.testing.assert_allclose(grf[..., 0], measured[..., 0], atol=1e-9)
    np.testing.assert_allclose(grf[:, 1, 1], 0.0, atol=1e-9)
    assert np.all(np.abs(grf[:, 0, 1]) <= 0.1 * weight + 1e-9)
    # oracle: inverse dynamics of the true (static) pose under the fitted forces
    zero = np.zeros((N - 2, model.n_dof))
    forces = np.transpose(grf, (0, 2, 1))
    tau = inverse_dynamics(
        model, q[1:-1], zero, zero, params.length, params.mass, params.radius, forces
    )
    hip = 0.1 * weight * 0.4  # fore-aft force times the leg's length: N m
    np.testing.assert_allclose(res.torque[1:-1], tau[:, 6:], atol=0.03 * hip)
    assert np.abs(res.torque[1:-1]).min() > 0.9 * hip
    np.testing.assert_allclose(res.positions, truth, atol=3e-3)


def test_force_plate_table_round_trips(tmp_path: Path, tiny):
    model, params = tiny
    plates = _plates(1.0).assign_coords(time=("frame", np.arange(N) / 100.0))
    path = write_force_plates(plates, tmp_path / "grf.csv")
    back = load_force_plates(path)
    np.testing.assert_array_equal(back.to_numpy(), plates.to_numpy())  # NaN kept
    np.testing.assert_array_equal(back["frame"], plates["frame"])
    np.testing.assert_allclose(back["time"], plates["time"])
    assert list(back["foot"].values) == ["L", "R"]


def test_torque_agreement_per_group():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(40, 3))
    coords = {"frame": np.arange(40), "joint": ["a", "b", "c"]}
    ref = xr.DataArray(values, dims=("frame", "joint"), coords=coords)
    groups = {"ab": ["a", "b"], "c": ["c"], "missing": ["z"]}
    same = torque_agreement(ref, ref, groups)
    np.testing.assert_allclose(same.loc[["ab", "c", "all"], "mean_r"], 1.0)
    np.testing.assert_allclose(same.loc[["ab", "c", "all"], "rmse"], 0.0, atol=1e-12)
    assert same.loc["missing", "joints"] == 0 and np.isnan(same.loc["missing", "mean_r"])
    flipped = torque_agreement(-ref, ref, groups)
    np.testing.assert_allclose(flipped.loc["all", "pooled_r"], -1.0)
    peak = np.abs(values[:, 2]).max()
    expected = 100 * 2 * np.sqrt(np.mean(values[:, 2] ** 2)) / peak
    assert flipped.loc["c", "rmse_pct_peak"] == pytest.approx(expected)
    shifted = torque_agreement(ref.isel(frame=slice(10, None)), ref, groups)
    assert shifted.loc["all", "frames"] == 30  # only the frames both have


def test_fit_kfte_measured_needs_plates(shared_data: Path):
    import wildmotion as wm

    folder = shared_data / "acinoset" / "2017_08_29_top_jules_run1_1"
    if not folder.is_dir():
        pytest.skip(f"shared trial not found at {folder}")
    trial = wm.load_trial(folder)
    with pytest.raises(TrialError, match="kfte-measured needs force plates.*--force-plates"):
        wm.fit(trial, "kfte-measured")
    missing = wm.KfteOptions(force_plates=str(folder / "nope.csv"))
    with pytest.raises(TrialError, match="nope.csv: force-plate file not found"):
        wm.fit(trial, "kfte-measured", missing)


def test_the_inputs_hash_reads_the_given_plate_table(tmp_path: Path, shared_data: Path):
    """A batch rerun refits a kfte-measured trial whose given plate table changed."""
    import wildmotion as wm
    from wildmotion.api import inputs_hash

    folder = shared_data / "kinetic" / "2009_09_07_arabia_trial06"
    if not folder.is_dir():
        pytest.skip(f"shared trial not found at {folder}")
    trial = wm.load_trial(folder)
    plates = load_force_plates(folder / "force_plates" / "grf.csv")
    table = write_force_plates(plates, tmp_path / "plates.csv")
    options = wm.KfteOptions(force_plates=str(table))
    before = inputs_hash(trial, "kfte-measured", options)
    assert inputs_hash(trial, "kfte-measured", options) == before
    write_force_plates(plates * 1.01, table)
    assert inputs_hash(trial, "kfte-measured", options) != before


@pytest.mark.slow
def test_cli_fits_a_kinetic_trial_on_its_plates(tmp_path: Path, shared_data: Path):
    """On the plates' frames the fit's forces are the plates'; its torques near the floor.

    The reference's plate-driven K-FTE (``kfte_forceplate_grf.npz``) and ours agree on the
    leg torques with mean per-joint r 0.49 on this trial; the floor (our inverse dynamics of
    the reference's own motion and forces) is 0.56 (``benchmarks/measured_torques.py``).
    """
    from typer.testing import CliRunner

    from wildmotion.cli.main import app

    folder = shared_data / "kinetic" / "2009_09_07_arabia_trial06"
    if not folder.is_dir():
        pytest.skip(f"shared trial not found at {folder}")
    plates = tmp_path / "plates.csv"
    write_force_plates(load_force_plates(folder / "force_plates" / "grf.csv"), plates)
    out = tmp_path / "out"
    args = ["fit", str(folder), "--method", "kfte-measured", "--force-plates", str(plates)]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    from wildmotion.api import open_estimate

    estimate = open_estimate(out / "estimate.nc")
    assert estimate.attrs["method"] == "kfte-measured"
    assert estimate.attrs["grf_track_direction"] == [1.0, 0.0]  # the plates' world axes
    assert estimate.attrs["running_direction"][0] < -0.99  # the run is along -x
    measured = load_force_plates(plates)
    fitted = estimate["grf"].sel(foot=measured["foot"], frame=measured["frame"])
    inner = slice(1, -1)
    loaded = (measured.sel(space="z") > 0).to_numpy()[inner]
    fz = fitted.sel(space="z").to_numpy()[inner]
    np.testing.assert_allclose(fz[loaded], measured.sel(space="z").to_numpy()[inner][loaded])
    assert np.all(fz[~loaded] == 0.0)
    weight = float(estimate.attrs["body_weight_N"])
    from wildmotion.io.estimate import read_reference_npz

    ref = read_reference_npz(folder / "reference" / "kfte_forceplate_grf.npz")["torque_bw"]
    pairs = {"l_front_knee_pitch": "UFL_LFL_torque", "r_back_ankle_pitch": "LBR_HBR_torque"}
    ours = -estimate["torque"].sel(joint=list(pairs)) / weight  # the reference's sign
    theirs = ref.sel(torque_component=list(pairs.values())).rename(torque_component="joint")
    table = torque_agreement(ours, theirs.assign_coords(joint=list(pairs)), {"two": list(pairs)})
    assert table.loc["two", "mean_r"] > 0.7  # measured 0.79 (0.58 and 0.99)

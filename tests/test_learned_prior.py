"""The GRF prior learned from force plates: learning, its file, its Mahalanobis cost."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from test_kfte_tiny import TINY, standing_still  # noqa: E402

from wildmotion.errors import TrialError
from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.learned_prior import (
    FORMAT,
    N_PHASES,
    LearnedPrior,
    learn_grf_prior,
    markov_precision,
    phases,
)
from wildmotion.estimation.priors import GRF_PRIORS
from wildmotion.io.grf_prior import plate_stances, read_grf_prior, write_grf_prior
from wildmotion.io.skeleton import load_skeleton, skeleton_from_dict


def test_markov_precision_inverts_a_markov_covariance_exactly():
    """An AR(1) covariance is Markov: its tridiagonal completion is its exact inverse."""
    n, rho = 8, 0.7
    sd = np.linspace(0.2, 0.5, n)
    cov = np.outer(sd, sd) * rho ** np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    diag, off = markov_precision(cov)
    q = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    np.testing.assert_allclose(q, np.linalg.inv(cov), rtol=1e-9, atol=1e-9)


def _plate_trial(folder: Path, peaks: dict[str, float], weight: float, length: int) -> Path:
    """A trial folder with force plates only: one half-sine stance per foot, Fx braking first."""
    folder.mkdir(parents=True)
    (folder / "force_plates").mkdir()
    n = 3 * length
    table = {"frame": np.arange(100, 100 + n)}
    for i, (foot, peak) in enumerate(peaks.items()):
        fz, fx = np.zeros(n), np.zeros(n)
        start = 2 + i * (length // 2)
        t = phases(length)
        fz[start : start + length] = peak * weight * np.sin(np.pi * t)
        fx[start : start + length] = 0.3 * peak * weight * np.sin(2 * np.pi * t)  # runs along -x
        table[f"{foot}_Fx_N"], table[f"{foot}_Fy_N"], table[f"{foot}_Fz_N"] = fx, 0 * fx, fz
    pd.DataFrame(table).to_csv(folder / "force_plates" / "grf.csv", index=False)
    (folder / "metadata.json").write_text(json.dumps({"body_weight_N": weight}))
    return folder


def test_learning_recovers_the_stance_profiles_per_limb(tmp_path: Path):
    cheetah = load_skeleton("cheetah")
    folders = [
        _plate_trial(tmp_path / f"t{i}", {"HFL": 1.5 + 0.1 * i, "HBL": 2.0 + 0.1 * i}, 300.0, 11)
        for i in range(3)
    ]
    samples = [s for f in folders for s in plate_stances(f, cheetah)]
    assert sorted({s.limb for s in samples}) == ["fore", "hind"] and len(samples) == 6
    prior = learn_grf_prior(samples)
    t = phases(N_PHASES)
    fore = prior["mean"].sel(limb="fore", component="z").to_numpy()
    sampled = 1.6 * np.sin(np.pi * phases(11))  # mean of 1.5, 1.6, 1.7 at the 11 plate frames
    np.testing.assert_allclose(fore, np.interp(t, phases(11), sampled), atol=0.02)
    fore_aft = prior["mean"].sel(limb="fore", component="x").to_numpy()
    assert fore_aft[: N_PHASES // 2].mean() < 0 < fore_aft[N_PHASES // 2 :].mean()  # brakes first
    sd_peak = np.sqrt(prior["covariance"].sel(limb="hind", component="z").to_numpy()[10, 10])
    assert sd_peak == pytest.approx(0.1, abs=0.03)  # peaks 2.0, 2.1, 2.2
    path = write_grf_prior(prior, tmp_path / "prior.nc")
    back = read_grf_prior(path)
    xr.testing.assert_allclose(back["covariance"], prior["covariance"])
    assert back.attrs["format"] == FORMAT and back.attrs["units"] == "body weights"


def test_a_file_that_is_not_a_prior_is_refused_with_its_name(tmp_path: Path):
    path = tmp_path / "other.nc"
    xr.Dataset({"a": ("x", [1.0])}).to_netcdf(path, engine="h5netcdf")
    with pytest.raises(TrialError, match="other.nc.*format"):
        read_grf_prior(path)
    with pytest.raises(TrialError, match="missing.nc"):
        read_grf_prior(tmp_path / "missing.nc")


def test_the_prior_comes_from_the_kfte_options():
    options = KfteOptions(grf_prior_file="lab.nc", grf_prior_weight=10.0, max_grf_bw=4.0)
    assert LearnedPrior.from_options(options) == LearnedPrior("lab.nc", 10.0, 4.0)
    with pytest.raises(ValueError, match="grf_prior_weight"):
        KfteOptions(grf_prior_weight=-1.0)


def test_the_default_prior_is_learned_from_cheetah_plates():
    prior = read_grf_prior()
    assert "learned" in GRF_PRIORS
    assert set(prior["limb"].values) == {"fore", "hind"}
    peaks = prior["mean"].sel(component="z").max("phase").to_numpy()
    assert np.all(
        (peaks > 1.3) & (peaks < 2.6)
    )  # body weights, as the plates of galloping cheetahs
    assert (prior["n_stances"].sel(component="z") >= 4).all()


def _uniform_prior(tmp_path: Path, mean_bw: float, sd_bw: float) -> Path:
    """A prior file for feet without a limb class: constant vertical mean, independent noise."""
    t = phases(N_PHASES)
    cov = np.eye(N_PHASES) * sd_bw**2
    prior = xr.Dataset(
        {
            "mean": (("limb", "component", "phase"), np.full((1, 2, N_PHASES), mean_bw)),
            "covariance": (("limb", "component", "phase", "phase2"), np.stack([[cov, cov]])),
        },
        coords={"limb": ["all"], "component": ["z", "x"], "phase": t, "phase2": t},
        attrs={"format": FORMAT, "units": "body weights"},
    )
    prior["mean"].loc[{"component": "x"}] = 0.0
    return write_grf_prior(prior, tmp_path / f"prior_{mean_bw}.nc")


def _standing_tiny():
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    _, rig, _, det, lik = standing_still(model, params, 12)
    kin = fit_fte(model, params, rig, det, lik, 100.0)
    return model, params, rig, det, lik, kin.q


def test_the_learned_cost_pulls_the_grf_but_the_motion_can_overrule_it(tmp_path: Path):
    """Standing still: a prior of half the weight per foot is met; one of 0.8 +- 0.5 BW per foot
    (1.6 BW in all) is a cost, not a bound: the motion keeps the force well below it."""
    model, params, rig, det, lik, q = _standing_tiny()
    n = q.shape[0]
    stances = [Stance("L", 1, n - 2), Stance("R", 1, n - 2)]
    weight = params.total_mass * model.gravity

    def fz(prior: LearnedPrior) -> np.ndarray:
        res = fit_kfte(
            model, params, rig, det, lik, 100.0, q, stances, 0.0, KfteOptions(), prior=prior
        )
        assert res.stats.success
        return res.grf[2:-2, :, 2] / weight  # frames with a whole prior

    agree = fz(LearnedPrior(str(_uniform_prior(tmp_path, 0.5, 0.1))))
    np.testing.assert_allclose(agree, 0.5, atol=0.02)
    unsure = str(_uniform_prior(tmp_path, 0.8, 0.5))  # 0.8 +- 0.5 BW
    heavy = fz(LearnedPrior(unsure))
    forced = fz(LearnedPrior(unsure, weight=1e4))
    total, forced_total = heavy.sum(axis=1).mean(), forced.sum(axis=1).mean()
    print(f"total vertical GRF: {total:.3f} BW (weight 1), {forced_total:.3f} BW (weight 1e4)")
    assert 1.0 < total < 1.45  # the prior asks for 1.6 BW; the motion holds it well below
    assert forced_total == pytest.approx(1.6, abs=0.1)  # a prior weighted far above the motion


def test_prior_learn_command_writes_a_prior_and_refuses_to_overwrite(tmp_path: Path):
    from typer.testing import CliRunner

    from wildmotion.cli.main import app

    runner = CliRunner()
    folders = [
        _plate_trial(tmp_path / f"t{i}", {"HFR": 1.6, "HBR": 2.0 + 0.1 * i}, 250.0, 12)
        for i in range(2)
    ]
    out = tmp_path / "prior.nc"
    args = ["prior", "learn", str(folders[0]), str(folders[1] / "force_plates" / "grf.csv")]
    result = runner.invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "4 stances of 2 trials" in result.output and out.is_file()
    assert set(read_grf_prior(out)["limb"].values) == {"fore", "hind"}
    again = runner.invoke(app, [*args, "--out", str(out)])
    assert again.exit_code == 1 and "already exists" in again.output
    shown = runner.invoke(app, ["prior", "show", str(out)])
    assert shown.exit_code == 0 and "hind" in shown.output
    bad = runner.invoke(
        app, ["prior", "learn", str(tmp_path / "none"), "--out", str(tmp_path / "x.nc")]
    )
    assert bad.exit_code == 1 and "metadata.json" in bad.output

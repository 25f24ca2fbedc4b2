"""Per-frame uncertainty (estimation/uncertainty.py): oracles, Monte Carlo, the estimate, bands."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.sparse as sp
import xarray as xr
from matplotlib.collections import PolyCollection
from test_kfte_tiny import TINY, _camera
from test_plots import make_estimate

import wildmotion as wm
from wildmotion.estimation.contact import Stance
from wildmotion.estimation.fte import fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte
from wildmotion.estimation.priors import GrfQuadratic
from wildmotion.estimation.uncertainty import (
    BandedCovariance,
    _quadrature_moment,
    fte_uncertainty,
    kfte_uncertainty,
    truncated_moment,
    truncated_second_moment,
)
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.model.cameras import CameraRig
from wildmotion.model.estimate import validate_estimate
from wildmotion.skeleton.kinematics import marker_positions
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import make_synthetic_trial
from wildmotion.viz.estimate import plot_grf, plot_joint_kinetics, plot_vertical_grf_bw


def _block_tridiagonal(rng: np.random.Generator, sizes: list[int]) -> np.ndarray:
    """A random SPD matrix coupling only neighbouring blocks of ``sizes``."""
    n = sum(sizes)
    edges = np.cumsum([0, *sizes])
    a = np.zeros((n, n))
    for i in range(len(sizes)):
        rows = slice(edges[i], edges[min(i + 2, len(sizes))])
        block = rng.normal(size=(edges[min(i + 2, len(sizes))] - edges[i], sizes[i] + 2))
        a[rows, rows] += block @ block.T
    return a + 0.1 * np.eye(n)


def test_selected_inverse_equals_the_dense_inverse_with_fixed_variables():
    rng = np.random.default_rng(3)
    sizes = [4, 3, 5, 4, 2, 6]
    h = _block_tridiagonal(rng, sizes)
    group = np.repeat(np.arange(len(sizes)), sizes)
    perm = rng.permutation(h.shape[0])  # variables in any order
    h, group = h[np.ix_(perm, perm)], group[perm]
    free = np.ones(h.shape[0], dtype=bool)
    free[[2, 7, 11]] = False
    cov = BandedCovariance(sp.csr_matrix(h), group, free)
    exact = np.zeros_like(h)
    keep = np.flatnonzero(free)
    exact[np.ix_(keep, keep)] = np.linalg.inv(h[np.ix_(keep, keep)])
    np.testing.assert_allclose(cov.variance(), np.diag(exact), rtol=1e-9, atol=1e-12)
    for g in range(len(sizes) - 1):
        index = np.flatnonzero((group == g) | (group == g + 1))
        np.testing.assert_allclose(cov.block(index), exact[np.ix_(index, index)], atol=1e-10)
    with pytest.raises(ValueError, match="more than one group apart"):
        cov.block(np.flatnonzero((group == 0) | (group == 2)))


def test_truncated_moment_limits_and_closed_form():
    # one-sided, at the bound: the closed form (half-normal to exponential)
    for x in (0.0, 0.3, 1.0, 3.0, 10.0, 200.0):
        s2 = 4.0
        got = truncated_moment(-x / np.sqrt(s2), s2, 0.0, np.inf)  # lower bound holds it
        assert got == pytest.approx(s2 * truncated_second_moment(x), rel=1e-4)
    assert truncated_second_moment(1e4) == pytest.approx(2e-8, rel=1e-6)
    # far from both bounds: the Gaussian; two close bounds: uniform about the estimate
    assert truncated_moment(0.0, 1.0, -50.0, 50.0) == pytest.approx(1.0, rel=1e-6)
    lo, hi = -0.01, 0.03
    uniform = (hi**3 - lo**3) / (3 * (hi - lo))
    assert truncated_moment(0.0, 1e6, lo, hi) == pytest.approx(uniform, rel=1e-4)
    # quadrature against a fine Riemann sum for a tilted, two-sided case
    t = np.linspace(-0.4, 1.5, 200001)
    p = np.exp(0.7 * t - t**2 / (2 * 0.8))
    assert truncated_moment(0.7, 0.8, -0.4, 1.5) == pytest.approx(
        np.sum(p * t**2) / np.sum(p), rel=1e-4
    )


def test_truncated_moment_far_from_its_bounds_is_the_gaussians_closed_form():
    """Bounds 8 sd or more from the mean: ``s2 + mu^2``, as the quadrature gives (1e-9)."""
    s2, lam = np.full(4, 2.0), np.array([0.0, 0.3, -0.2, 0.1])
    mu, sd = lam * s2, np.sqrt(s2)
    lo = mu - np.array([8.0, 9.0, 20.0, np.inf]) * sd
    hi = mu + np.array([8.5, 12.0, 8.0, 30.0]) * sd
    got = truncated_moment(lam, s2, lo, hi)
    np.testing.assert_allclose(got, s2 + mu**2, rtol=1e-12)
    np.testing.assert_allclose(got, _quadrature_moment(mu, s2, lo, hi), rtol=1e-9)


def _tiny_setup(n: int = 12):
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    t = np.arange(n) / 100.0
    q = np.zeros((n, model.n_dof))
    q[:, 2] = 0.4
    q[:, 0] = 0.3 * t  # a smooth motion: the motion prior holds
    q[:, 6], q[:, 7] = 0.2 * np.sin(8 * t), -0.2 * np.sin(8 * t)
    rig = CameraRig(
        [
            _camera("a", np.array([3.0, -3, 1])),
            _camera("b", np.array([-3.0, -3, 1.5])),
            _camera("c", np.array([0.0, 4, 1])),
        ]
    )
    return model, params, q, rig


def test_fte_sd_calibrated_by_monte_carlo_over_noise_seeds():
    """Tiny model, 2 px noise (the model's sigma), 20 seeds: the intervals hold what they say."""
    model, params, q, rig = _tiny_setup()
    truth = marker_positions(model, q, params)
    clean = rig.project(truth).transpose(1, 0, 2, 3)
    lik = np.ones(clean.shape[:3])
    z_pos, z_q = [], []
    for seed in range(20):
        det = clean + np.random.default_rng(seed).normal(0.0, 2.0, clean.shape)
        kin = fit_fte(model, params, rig, det, lik, 100.0)
        u = fte_uncertainty(
            model, params, rig, det, lik, 100.0, kin.q, kin.positions, None, kin.optimum
        )
        assert np.isfinite(u.position_sd).all() and np.isfinite(u.q_sd).all()
        assert 0.5 < np.median(u.noise_scale) < 2.0  # the residuals agree with sigma = 2 px
        ok = u.position_sd > 0
        z_pos.append((kin.positions - truth)[ok] / u.position_sd[ok])
        z_q.append(((kin.q - q) / u.q_sd).ravel())
    for z in (np.concatenate(z_pos), np.concatenate(z_q)):
        assert 0.85 < np.sqrt(np.mean(z**2)) < 1.15
        assert 0.60 < np.mean(np.abs(z) <= 1) < 0.76
        assert 0.90 < np.mean(np.abs(z) <= 2) < 0.98


def test_kfte_sd_of_two_feet_down_shows_their_indeterminate_squeeze():
    """Standing on two feet: the lateral force they squeeze each other with shows in the sd."""
    model, params, _, rig = _tiny_setup()
    n = 12
    q = np.zeros((n, model.n_dof))
    q[:, 2] = 0.4
    truth = marker_positions(model, q, params)
    clean = rig.project(truth).transpose(1, 0, 2, 3)
    det = clean + np.random.default_rng(0).normal(0.0, 2.0, clean.shape)
    lik = np.ones(det.shape[:3])
    kin = fit_fte(model, params, rig, det, lik, 100.0)
    stances = [Stance("L", 0, n - 1), Stance("R", 0, n - 1)]
    options = KfteOptions()
    res = fit_kfte(
        model, params, rig, det, lik, 100.0, kin.q, stances, 0.0, options, prior="freeform"
    )
    grf_bw = np.nan_to_num(res.grf / res.body_weight)  # heading +x: track axes are world axes
    fitted = (model, params, rig, det, lik, 100.0, res.q, res.positions, grf_bw, res.contact)
    fitted = (*fitted, res.heading, res.body_weight, options)
    u = kfte_uncertainty(*fitted, res.optimum)
    inner = slice(1, n - 1)
    assert np.isnan(u.grf_sd[[0, -1]]).all() and np.isnan(u.torque_sd[[0, -1]]).all()
    assert np.isfinite(u.grf_sd[inner]).all() and (u.grf_sd[inner] > 0).all()
    assert np.isfinite(u.torque_sd[inner]).all()
    # the lateral squeeze of the two feet is bounded by the friction pyramid only: its sd is
    # of the order of the pyramid's width, not unbounded
    weight = res.body_weight
    assert (u.grf_sd[inner, :, 1] < 1.3 * weight).all()
    assert (u.grf_sd[inner, :, 1] > 0.05 * weight).all()
    # without the optimum's multipliers and bounds the same covariance, less the constraints
    loose = kfte_uncertainty(*fitted, None)
    assert (loose.grf_sd[inner, :, 1] > u.grf_sd[inner, :, 1]).all()
    # a prior's quadratic GRF cost of precision 2 Q (its variance scale calibrated at the
    # estimate) bounds every force's sd by sqrt(scale / 2 Q)
    shape = grf_bw.shape
    tight = GrfQuadratic(np.full(shape, 1e4), np.zeros(shape), np.zeros(shape))
    held = kfte_uncertainty(*fitted, res.optimum, grf_quadratic=tight)
    limit = weight * np.sqrt(held.prior_scale["grf"] / 2e4)
    assert held.prior_scale["grf"] >= 1.0
    assert (held.grf_sd[inner] <= limit * (1 + 1e-6)).all()
    assert (held.grf_sd[inner] > 0.5 * limit).all()
    assert (held.grf_sd[inner] < u.grf_sd[inner]).all()
    # the two feet's opposite lateral forces cancel in their sum: its sd is a fraction of
    # theirs together (1 if they were independent)
    assert (u.grf_total_sd[inner, 1] < 0.5 * np.hypot(*u.grf_sd[inner, :, 1].T)).all()


def _with_sd(ds: xr.Dataset) -> xr.Dataset:
    """A hand-made estimate given constant sd of its joint angles, torques and GRF."""
    out = ds.copy()
    for name, value in (("joint_angle", 0.02), ("torque", 3.0), ("grf", 40.0)):
        out[f"{name}_sd"] = xr.full_like(ds[name], value)
    return out


def _bands(ax) -> list[PolyCollection]:
    return [c for c in ax.collections if c.get_gid() == "sd-band"]


def test_report_figures_draw_the_sd_bands():
    ds = _with_sd(make_estimate(kinetic=True))
    fig = plot_grf(ds)
    for ax in fig.axes:
        bands = _bands(ax)
        assert len(bands) == 2  # Fz and fore-aft
        fz = ds["grf"].sel(foot=ds["foot"].values[fig.axes.index(ax)], space="z").to_numpy()
        vertices = np.concatenate([p.vertices for p in bands[0].get_paths()])
        ok = np.isfinite(fz)
        assert vertices[:, 1].max() == pytest.approx(np.nanmax(fz) + 2 * 40.0)
        assert vertices[:, 1].min() == pytest.approx(np.nanmin(fz[ok]) - 2 * 40.0)
    assert "estimate +-2 sd" in [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any(_bands(ax) for ax in plot_grf(make_estimate(kinetic=True)).axes)
    ds["grf_total_sd"] = xr.full_like(ds["grf"].isel(foot=0, drop=True), 50.0)
    assert _bands(plot_vertical_grf_bw(ds).axes[0])
    fig = plot_joint_kinetics(ds)
    assert sum(len(_bands(ax)) for ax in fig.axes) > 0
    assert "estimate +-2 sd" in [t.get_text() for t in fig.legends[0].get_texts()]


def _fit_synthetic(tmp_path, method: str, n_frames: int) -> tuple[xr.Dataset, object]:
    folder = write_synthetic_trial(
        make_synthetic_trial(n_frames=n_frames, n_cameras=3, seed=1), tmp_path / "trial"
    )
    trial = wm.load_trial(folder, model="cheetah")
    return wm.fit(trial, method=method), trial


def _check_sd(estimate: xr.Dataset, names: tuple[str, ...]) -> None:
    for name in names:
        sd = estimate[f"{name}_sd"]
        assert sd.dims == estimate[name].dims
        assert sd.attrs["units"] == estimate[name].attrs["units"]
        values = sd.to_numpy()
        finite = np.isfinite(estimate[name].to_numpy())
        assert np.isfinite(values[finite]).all() and (values[finite] >= 0).all()
        if name != "grf":  # a foot in the air carries no force, exactly
            assert (values[finite] > 0).mean() > 0.5


def test_fte_estimate_has_finite_sd_that_survive_the_file_and_the_csv(tmp_path):
    estimate, _ = _fit_synthetic(tmp_path, "fte", 12)
    names = ("position", "q", "joint_angle", "foot_position")
    _check_sd(estimate, names)
    assert "torque_sd" not in estimate and "grf_sd" not in estimate
    summary = estimate.attrs["uncertainty"]
    assert summary["method"] == "laplace" and summary["time_s"] > 0
    validate_estimate(estimate, "fit")
    path = wm.save_estimate(estimate, tmp_path / "estimate.nc")
    again = wm.open_estimate(path)
    for name in names:
        np.testing.assert_allclose(again[f"{name}_sd"], estimate[f"{name}_sd"])
    assert again.attrs["uncertainty"]["effective_parameters"] == pytest.approx(
        summary["effective_parameters"]
    )
    wm.export(estimate, tmp_path / "export", formats="csv")
    table = pd.read_csv(tmp_path / "export" / "estimate.csv")
    np.testing.assert_allclose(
        table["nose_x_sd"], estimate["position_sd"].sel(keypoint="nose", space="x"), atol=1e-6
    )
    joint = str(estimate["joint"].values[0])
    np.testing.assert_allclose(
        table[f"{joint}_sd_deg"],
        np.degrees(estimate["joint_angle_sd"].sel(joint=joint)),
        atol=1e-5,
    )
    off = wm.fit(
        wm.load_trial(tmp_path / "trial", model="cheetah"),
        options=wm.FteOptions(uncertainty=False),
    )
    assert not [n for n in off.data_vars if str(n).endswith("_sd")]


@pytest.mark.slow
def test_kfte_estimates_have_finite_sd_of_torques_and_grf(tmp_path):
    estimate, _ = _fit_synthetic(tmp_path, "kfte-freeform", 24)
    _check_sd(estimate, ("position", "q", "joint_angle", "foot_position", "torque", "grf"))
    assert estimate["grf_total_sd"].dims == ("frame", "space")
    assert np.isfinite(estimate["grf_total_sd"].to_numpy()[1:-1]).all()
    contact = estimate["contact"].to_numpy().astype(bool)[1:-1]
    sd = estimate["grf_sd"].sel(space="z").to_numpy()[1:-1]
    assert (sd[contact] > 0).all() and (sd[~contact] == 0).all()  # no force in flight
    table_path = tmp_path / "export"
    wm.export(estimate, table_path, formats="csv")
    table = pd.read_csv(table_path / "estimate.csv")
    assert {"HFL_grf_z_sd_N", f"{estimate['joint'].values[0]}_torque_sd_Nm"} <= set(table)

"""The report's GRF figures: the learned prior's band, the plates' contact windows, the timing.

A tiny two-legged model standing still is fitted with ``kfte-learned`` (a prior file with a
known covariance) and ``kfte-freeform``; the estimate of each is built as ``wildmotion fit``
builds it, drawn, and reported with synthetic force plates whose stances differ from the
fit's windows by a frame.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from matplotlib.collections import PolyCollection
from matplotlib.patches import Rectangle
from test_kfte_tiny import TINY, standing_still

from wildmotion.estimation.contact import ContactSchedule, Stance
from wildmotion.estimation.dataset import estimate_dataset
from wildmotion.estimation.fte import FteOptions, fit_fte
from wildmotion.estimation.kfte import KfteOptions, fit_kfte, fit_kfte_setup
from wildmotion.estimation.learned_prior import FORMAT, N_PHASES, LearnedPrior, phases
from wildmotion.estimation.windows import fit_kfte_windowed
from wildmotion.evaluation import CONTACT_COLUMNS, contact_timing
from wildmotion.io.estimate import read_estimate, write_estimate
from wildmotion.io.grf_prior import read_grf_prior, write_grf_prior
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.model.estimate import validate_estimate
from wildmotion.model.trial import Trial
from wildmotion.viz.estimate import plot_grf, plot_vertical_grf_bw, write_report

FPS = 100.0
N = 12
FIRST = 100  # camera-1 frame of the first sample
STANCE = (1, N - 2)  # both feet, sample indices: a complete stance (inside the trial)
#: The plates' loaded samples per foot: L starts a frame late and ends a frame early.
PLATE = {"L": (2, N - 3), "R": (1, N - 2)}


def _prior_file(folder: Path) -> Path:
    """A prior for feet without a limb class, with a correlated, phase-varying covariance."""
    t = phases(N_PHASES)
    lag = np.abs(np.subtract.outer(np.arange(N_PHASES), np.arange(N_PHASES)))
    sd_z, sd_x = np.linspace(0.04, 0.16, N_PHASES), np.linspace(0.05, 0.02, N_PHASES)
    cov_z = np.outer(sd_z, sd_z) * 0.8**lag
    cov_x = np.outer(sd_x, sd_x) * 0.6**lag
    mean = np.stack([0.5 + 0.05 * np.sin(np.pi * t), -0.05 * np.sin(2 * np.pi * t)])
    prior = xr.Dataset(
        {
            "mean": (("limb", "component", "phase"), mean[None]),
            "covariance": (
                ("limb", "component", "phase", "phase2"),
                np.stack([cov_z, cov_x])[None],
            ),
        },
        coords={"limb": ["all"], "component": ["z", "x"], "phase": t, "phase2": t},
        attrs={"format": FORMAT, "units": "body weights"},
    )
    folder.mkdir(parents=True, exist_ok=True)
    return write_grf_prior(prior, folder / "prior.nc")


def _expected_sd(path: Path, component: str, length: int) -> np.ndarray:
    """The oracle: sd at a stance's frames, from the file's covariance interpolated by hand.

    A stance of ``length`` frames has its frame ``k`` at normalised time ``(k + 0.5) /
    length``; between the grid's phases ``i`` and ``i + 1`` at fraction ``a`` the linear
    interpolation's variance is ``(1-a)^2 C_ii + 2 a (1-a) C_i,i+1 + a^2 C_i+1,i+1``.
    """
    prior = read_grf_prior(path)
    cov = prior["covariance"].sel(limb="all", component=component).to_numpy()
    grid = prior["phase"].to_numpy()
    out = []
    for k in range(length):
        t = (k + 0.5) / length
        if t <= grid[0]:
            out.append(np.sqrt(cov[0, 0]))
            continue
        if t >= grid[-1]:
            out.append(np.sqrt(cov[-1, -1]))
            continue
        i = int(np.searchsorted(grid, t) - 1)
        a = (t - grid[i]) / (grid[i + 1] - grid[i])
        var = (1 - a) ** 2 * cov[i, i] + 2 * a * (1 - a) * cov[i, i + 1] + a**2 * cov[i + 1, i + 1]
        out.append(np.sqrt(var))
    return np.array(out)


def test_learned_prior_sd_is_the_covariance_diagonal_at_each_complete_stance(tmp_path: Path):
    model = skeleton_from_dict(TINY, "tiny")
    path = _prior_file(tmp_path)
    stances = [Stance("L", 3, 9), Stance("R", 2, 14), Stance("L", 15, 19)]  # last one cut
    schedule = ContactSchedule(model, stances, 20, FPS, 0.0)
    bounds = LearnedPrior(str(path)).bounds(schedule)
    sd = bounds.profile_sd
    assert sd is not None and sd.shape == (20, 2, 3)
    for foot, (a, b) in (("L", (3, 9)), ("R", (2, 14))):
        j = model.foot_names.index(foot)
        for comp, axis in (("z", 2), ("x", 0)):
            np.testing.assert_allclose(
                sd[a : b + 1, j, axis], _expected_sd(path, comp, b - a + 1), rtol=1e-12
            )
        assert np.isnan(sd[:, j, 1]).all()  # the lateral force is not modelled
        outside = np.ones(20, bool)
        outside[a : b + 1] = False
        if foot == "L":
            outside[15:] = True  # a stance cut by the trial's end has no band
        assert np.isnan(sd[outside, j]).all()
    np.testing.assert_array_equal(bounds.frames(slice(2, 8)).profile_sd, sd[2:8])


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The tiny model standing still, fitted with the learned prior and freeform."""
    folder = tmp_path_factory.mktemp("learned")
    model = skeleton_from_dict(TINY, "tiny")
    params = model.parameters("s")
    _, rig, _, det, lik = standing_still(model, params, N)  # feet on the ground
    frames = np.arange(FIRST, FIRST + N)
    dims = {"frame": frames, "view": rig.names, "keypoint": model.marker_names}
    trial = Trial(
        name="tiny_standing",
        path=folder,
        fps=FPS,
        start_frame=FIRST,
        end_frame=FIRST + N - 1,
        frames=frames,
        subject="s",
        rig=rig,
        keypoint_names=model.marker_names,
        keypoints=xr.DataArray(det, dims=("frame", "view", "keypoint", "uv"), coords=dims),
        likelihood=xr.DataArray(lik, dims=("frame", "view", "keypoint"), coords=dims),
        frame_offsets=dict.fromkeys(rig.names, 0),
        model=model,
    )
    fte_options = FteOptions(uncertainty=False)
    kin = fit_fte(model, params, rig, det, lik, FPS, fte_options)
    stances = [Stance("L", *STANCE), Stance("R", *STANCE)]
    prior_path = _prior_file(folder)
    options = KfteOptions(fte=fte_options, grf_prior_file=str(prior_path))
    out: dict[str, object] = {"model": model, "params": params, "prior": prior_path}
    out["inputs"] = (model, params, rig, det, lik, FPS, kin.q, stances, 0.0)
    for method in ("kfte-learned", "kfte-freeform"):
        res = fit_kfte(
            model, params, rig, det, lik, FPS, kin.q, stances, 0.0, options, prior=method[5:]
        )
        assert res.stats.success
        out[method] = estimate_dataset(trial, model, params, kin, method, options, 0.0, res)
        out[f"{method} result"] = res
    out["setup"] = fit_kfte_setup(model, params, kin.q, stances, FPS, options, "learned")
    return out


def _plates(ds: xr.Dataset) -> xr.DataArray:
    """Plates with the fit's GRF inside their own stances (:data:`PLATE`), Fx not recorded."""
    grf = ds["grf"].transpose("frame", "foot", "space").fillna(0.0).copy()
    for foot, (a, b) in PLATE.items():
        mask = np.zeros(N, bool)
        mask[a : b + 1] = True
        grf.loc[{"foot": foot}] = np.where(mask[:, None], grf.sel(foot=foot), 0.0)
    grf.loc[{"space": "x"}] = np.nan
    return grf.drop_vars("time")


def _frame_edges(frame_a: int, frame_b: int) -> tuple[float, float]:
    """The plotted x extent (ms) of frames ``a..b``: half a frame either side."""
    t = lambda f: (f / FPS) * 1e3  # noqa: E731 - time = frame / fps (the estimate's coord)
    half = 0.5 * 1e3 / FPS
    return t(frame_a) - half, t(frame_b) + half


def test_the_estimate_carries_the_learned_prior_sd_and_freeform_none(fitted, tmp_path: Path):
    ds, free = fitted["kfte-learned"], fitted["kfte-freeform"]
    assert "grf_prior_sd" not in free and "grf_prior" not in free
    sd = ds["grf_prior_sd"]
    assert sd.dims == ("frame", "foot", "space") and sd.attrs["units"] == "N"
    validate_estimate(ds, "tiny")
    weight = float(ds.attrs["body_weight_N"])
    np.testing.assert_allclose(ds.attrs["running_direction"], [1.0, 0.0])  # standing: +x
    a, b = STANCE
    inside = slice(a, b + 1)
    for foot in ("L", "R"):
        per = sd.sel(foot=foot).to_numpy()
        for comp, axis in (("z", 2), ("x", 0)):
            expected = _expected_sd(fitted["prior"], comp, b - a + 1) * weight
            np.testing.assert_allclose(per[inside, axis], expected, rtol=1e-9)
        assert np.isnan(per[:, 1]).all()  # heading +x: world y is the unmodelled lateral
        assert np.isnan(per[[0, N - 1]]).all()
    # the file keeps it
    write_estimate(ds, tmp_path / "estimate.nc")
    again = read_estimate(tmp_path / "estimate.nc")
    np.testing.assert_allclose(again["grf_prior_sd"], sd)


def test_the_prior_sd_rotates_to_world_axes_with_the_running_heading(fitted):
    """``|R| @ sd``: the fore-aft sd projected on world x and y, and recovered from them."""
    setup, res = fitted["setup"], fitted["kfte-learned result"]
    heading = np.array([0.6, -0.8])
    rotated = dataclasses.replace(setup, heading=heading).result(
        res.q, np.zeros((N, 2, 3)), res.stats, {}
    )
    track = setup.bounds.profile_sd * setup.body_weight
    world = rotated.profile_sd
    a, b = STANCE
    np.testing.assert_allclose(world[a : b + 1, :, 0], 0.6 * track[a : b + 1, :, 0])
    np.testing.assert_allclose(world[a : b + 1, :, 1], 0.8 * track[a : b + 1, :, 0])
    np.testing.assert_allclose(world[..., 2], track[..., 2])
    fore_aft = 0.6 * world[..., 0] + 0.8 * world[..., 1]  # what the figure draws
    np.testing.assert_allclose(fore_aft[a : b + 1], track[a : b + 1, :, 0])


def test_a_windowed_fit_keeps_the_whole_trials_prior_sd(fitted):
    """The windows share the whole trial's prior (fit_kfte_setup): the same sd comes out."""
    fte = FteOptions(uncertainty=False, window_frames=10, window_overlap=5)
    options = KfteOptions(fte=fte, grf_prior_file=str(fitted["prior"]))
    res = fit_kfte_windowed(*fitted["inputs"], options, prior="learned")
    assert res.stats.success and "2 windows" in res.stats.status
    np.testing.assert_array_equal(res.profile_sd, fitted["kfte-learned result"].profile_sd)


def _gid(ax, gid: str) -> list:
    return [a for a in [*ax.collections, *ax.patches] if a.get_gid() == gid]


def _x_extent(artist) -> tuple[float, float]:
    if isinstance(artist, Rectangle):
        return artist.get_x(), artist.get_x() + artist.get_width()
    vertices = np.concatenate([p.vertices for p in artist.get_paths()])
    return float(vertices[:, 0].min()), float(vertices[:, 0].max())


def test_grf_figure_draws_the_prior_band_and_the_plates_contacts(fitted):
    ds = fitted["kfte-learned"]
    plates = _plates(ds)
    fig = plot_grf(ds, plates)
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    for label in ("learned prior mean", "prior +-2 sd", "plate contact", "contact windows (fit)"):
        assert label in texts, texts
    t = ds["time"].to_numpy() * 1e3
    a, b = STANCE
    for ax, foot in zip(fig.axes, ("L", "R"), strict=True):
        bands = _gid(ax, "prior-band")
        assert len(bands) == 2 and all(isinstance(c, PolyCollection) for c in bands)
        mean = ds["grf_prior"].sel(foot=foot, space="z").to_numpy()
        sd = ds["grf_prior_sd"].sel(foot=foot, space="z").to_numpy()
        vertices = np.concatenate([p.vertices for p in bands[0].get_paths()])
        assert vertices[:, 1].max() == pytest.approx(np.nanmax(mean + 2 * sd), rel=1e-9)
        assert vertices[:, 1].min() == pytest.approx(np.nanmin(mean - 2 * sd), rel=1e-9)
        assert _x_extent(bands[0]) == pytest.approx((t[a], t[b]))  # the stance's frames only
        bars = _gid(ax, "plate-contact")
        assert len(bars) == 1
        pa, pb = PLATE[foot]
        assert _x_extent(bars[0]) == pytest.approx(_frame_edges(FIRST + pa, FIRST + pb))
    # without plates no bars; other methods name their dotted line as theirs
    assert not any(_gid(ax, "plate-contact") for ax in plot_grf(ds).axes)
    measured = plot_grf(ds.assign_attrs(method="kfte-measured"), plates)
    assert "measured input" in [t.get_text() for t in measured.legends[0].get_texts()]
    free = plot_grf(fitted["kfte-freeform"], plates)
    assert not any(_gid(ax, "prior-band") for ax in free.axes)
    assert "prior +-2 sd" not in [t.get_text() for t in free.legends[0].get_texts()]


def test_the_prior_is_drawn_only_where_it_has_something_to_say(fitted):
    """Outside the fit's windows, and on a stance the prior leaves free, no dotted profile."""
    ds = fitted["kfte-learned"]
    fig = plot_grf(ds)
    t = ds["time"].to_numpy() * 1e3
    a, b = STANCE
    for ax in fig.axes:
        dotted = [line for line in ax.lines if line.get_linestyle() == ":"]
        assert len(dotted) == 2
        for line in dotted:
            drawn = np.isfinite(np.asarray(line.get_ydata(), dtype=float))
            np.testing.assert_array_equal(np.asarray(line.get_xdata())[drawn], t[a : b + 1])
    free_r = ds.copy()
    free_r["grf_prior_sd"] = ds["grf_prior_sd"].where(ds["foot"] != "R")  # R: no prior
    fig = plot_grf(free_r)
    assert not [line for line in fig.axes[1].lines if line.get_linestyle() == ":"]
    assert not _gid(fig.axes[1], "prior-band") and len(_gid(fig.axes[0], "prior-band")) == 2
    # the total has no prior where a loaded foot has none (here: every stance frame)
    ax = plot_vertical_grf_bw(free_r).axes[0]
    assert "learned prior mean" not in ax.get_legend_handles_labels()[1]
    assert not _gid(ax, "prior-band")


def test_footfall_diagram_shows_the_fits_and_the_plates_windows(fitted):
    ds = fitted["kfte-learned"]
    fig = plot_vertical_grf_bw(ds, _plates(ds))
    ax, gait = fig.axes[:2]
    labels = ax.get_legend_handles_labels()[1]
    assert "learned prior mean" in labels and "prior +-2 sd" in labels
    band = _gid(ax, "prior-band")
    assert len(band) == 1
    # the feet's stances are independent: their variances add
    weight = float(ds.attrs["body_weight_N"])
    total_sd = np.sqrt((ds["grf_prior_sd"].sel(space="z") ** 2).sum("foot")).to_numpy() / weight
    total = ds["grf_prior"].sel(space="z").sum("foot").to_numpy() / weight
    vertices = np.concatenate([p.vertices for p in band[0].get_paths()])
    assert vertices[:, 1].max() == pytest.approx(np.nanmax(total + 2 * total_sd), rel=1e-9)
    for gid, windows in (("fit-contact", dict.fromkeys(PLATE, STANCE)), ("plate-contact", PLATE)):
        bars = _gid(gait, gid)
        assert len(bars) == 2, gid
        for row, (bar, foot) in enumerate(zip(bars, ("L", "R"), strict=True)):
            wa, wb = windows[foot]
            assert _x_extent(bar) == pytest.approx(_frame_edges(FIRST + wa, FIRST + wb))
            vertices = np.concatenate([p.vertices for p in bar.get_paths()])
            assert row - 0.5 < vertices[:, 1].min() < vertices[:, 1].max() < row + 0.5
    assert [t.get_text() for t in gait.get_legend().get_texts()] == [
        "contact windows (fit)",
        "plate contact",
    ]


def test_report_writes_the_contact_timing_table(fitted, tmp_path: Path):
    ds = fitted["kfte-learned"]
    plates = _plates(ds)
    paths = write_report(ds, tmp_path / "report", force_plates=plates, formats=("png",))
    names = [p.name for p in paths]
    assert "contact_timing.png" in names and names[-1] == "contact_timing.csv"
    table = pd.read_csv(tmp_path / "report" / "contact_timing.csv", index_col="stance")
    assert list(table.columns) == list(CONTACT_COLUMNS)
    expected = contact_timing(ds["contact"], plates, FPS)
    pd.testing.assert_frame_equal(table, expected, check_dtype=False)
    row = table.loc[f"L {FIRST + PLATE['L'][0]}-{FIRST + PLATE['L'][1]}"]
    assert row["status"] == "matched"
    assert (row["touchdown_frames"], row["liftoff_frames"]) == (-1, 1)  # early, late
    assert (row["touchdown_ms"], row["liftoff_ms"]) == pytest.approx((-10.0, 10.0))
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == sorted(names)
    # no plates: no table
    without = write_report(ds, tmp_path / "bare", formats=("png",))
    assert not [p for p in without if p.stem == "contact_timing"]

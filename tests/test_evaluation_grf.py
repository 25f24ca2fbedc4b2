import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from rich.console import Console

from wildmotion.cli.tables import print_evaluation
from wildmotion.evaluation import (
    GRF_COLUMNS,
    align_grf,
    evaluate_estimate,
    grf_errors,
)
from wildmotion.io.forceplates import load_force_plates

SHARED_CHEETAH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cheetah"

NAN = np.nan

# Two feet A, B; four frames; fps = 10 so dt = 0.1 s. The estimate is NaN at the first and
# last frame (dynamics not evaluated); the plates lose one horizontal component in contact
# and the last frame of foot A.
ESTIMATE = np.array(
    [
        [[NAN, NAN, NAN], [NAN, NAN, NAN]],
        [[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]],
        [[0.0, 0.0, 10.0], [1.0, 2.0, 2.0]],
        [[NAN, NAN, NAN], [NAN, NAN, NAN]],
    ]
)
MEASURED = np.array(
    [
        [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        [[6.0, NAN, 8.0], [0.0, 0.0, 0.0]],
        [[NAN, -6.0, 8.0], [NAN, 3.0, 4.0]],
        [[NAN, NAN, NAN], [0.0, 0.0, 0.0]],
    ]
)


def test_grf_errors_layout() -> None:
    table = grf_errors(ESTIMATE, MEASURED, fps=10.0, feet=["A", "B"])
    assert list(table.index) == ["A", "B", "all"]
    assert table.index.name == "foot"
    assert list(table.columns) == list(GRF_COLUMNS)
    assert table["n_z"].dtype.kind == "i" and table["n_xy"].dtype.kind == "i"
    assert list(grf_errors(ESTIMATE, MEASURED, fps=10.0).index) == ["0", "1", "all"]


def test_grf_errors_vertical_hand_computed() -> None:
    t = grf_errors(ESTIMATE, MEASURED, fps=10.0, feet=["A", "B"])
    # only frames 1 and 2 have both Fz finite
    assert list(t["n_z"]) == [2, 2, 4]
    # A: Fz 4, 10 vs 8, 8 -> errors -4, 2; B: 0, 2 vs 0, 4 -> 0, -2 (the zero counts)
    assert t.loc["A", "rmse_z_N"] == pytest.approx(math.sqrt(10.0))
    assert t.loc["B", "rmse_z_N"] == pytest.approx(math.sqrt(2.0))
    assert t.loc["all", "rmse_z_N"] == pytest.approx(math.sqrt(6.0))  # (16 + 4 + 0 + 4) / 4
    # peaks: per foot, and over all feet and frames for "all"
    np.testing.assert_allclose(t["peak_z_meas_N"], [8.0, 4.0, 8.0])
    np.testing.assert_allclose(t["peak_z_est_N"], [10.0, 2.0, 10.0])
    np.testing.assert_allclose(
        t["rmse_z_pct_peak"],
        [100 * math.sqrt(10) / 8, 100 * math.sqrt(2) / 4, 100 * math.sqrt(6) / 8],
    )
    # vertical impulse sum Fz dt with dt = 0.1
    np.testing.assert_allclose(t["impulse_z_est_Ns"], [1.4, 0.2, 1.6])
    np.testing.assert_allclose(t["impulse_z_meas_Ns"], [1.6, 0.4, 2.0])
    np.testing.assert_allclose(t["impulse_z_err_pct"], [-12.5, -50.0, -20.0])


def test_grf_errors_magnitude_impulse_nan_horizontal_as_zero() -> None:
    t = grf_errors(ESTIMATE, MEASURED, fps=10.0, feet=["A", "B"])
    # estimate |F|: A 5, 10; B 0, 3.  plates |F| (NaN component -> 0): A |(6,0,8)| = 10,
    # |(0,-6,8)| = 10; B 0, |(0,3,4)| = 5.  Frame 3 of A (NaN Fz) and the NaN estimate
    # frames are left out.
    np.testing.assert_allclose(t["impulse_est_Ns"], [1.5, 0.3, 1.8])
    np.testing.assert_allclose(t["impulse_meas_Ns"], [2.0, 0.5, 2.5])
    np.testing.assert_allclose(t["impulse_err_pct"], [-25.0, -40.0, -28.0])


def test_grf_errors_horizontal_only_where_measured() -> None:
    t = grf_errors(ESTIMATE, MEASURED, fps=10.0, feet=["A", "B"])
    # A: frame 1 x (3 vs 6), frame 2 y (0 vs -6).  B: frame 1 x and y (0 vs 0),
    # frame 2 y (2 vs 3).  The NaN components are not compared.
    assert list(t["n_xy"]) == [2, 3, 5]
    assert t.loc["A", "rmse_xy_N"] == pytest.approx(math.sqrt((9 + 36) / 2))
    assert t.loc["B", "rmse_xy_N"] == pytest.approx(math.sqrt(1 / 3))
    assert t.loc["all", "rmse_xy_N"] == pytest.approx(math.sqrt(46 / 5))
    # impulse of |F_c| over the same entries
    np.testing.assert_allclose(t["impulse_xy_est_Ns"], [0.3, 0.2, 0.5])
    np.testing.assert_allclose(t["impulse_xy_meas_Ns"], [1.2, 0.3, 1.5])
    np.testing.assert_allclose(t["impulse_xy_err_pct"], [-75.0, -100 / 3, -200 / 3])


def test_grf_errors_dt_scales_impulses_only() -> None:
    t10 = grf_errors(ESTIMATE, MEASURED, fps=10.0)
    t200 = grf_errors(ESTIMATE, MEASURED, fps=200.0)
    np.testing.assert_allclose(t200["impulse_est_Ns"], t10["impulse_est_Ns"] / 20)
    np.testing.assert_allclose(t200["rmse_z_N"], t10["rmse_z_N"])
    np.testing.assert_allclose(t200["impulse_z_err_pct"], t10["impulse_z_err_pct"])


def test_grf_errors_empty_and_unloaded() -> None:
    est = np.array([[[1.0, 0.0, 2.0], [NAN, NAN, NAN]], [[0.0, 0.0, 1.0], [NAN, NAN, NAN]]])
    meas = np.zeros_like(est)  # foot 0 never loaded; foot 1 has no estimate
    t = grf_errors(est, meas, fps=1.0, feet=["air", "none"])
    assert t.loc["air", "rmse_z_N"] == pytest.approx(math.sqrt(2.5))
    assert t.loc["air", "peak_z_meas_N"] == 0.0
    assert math.isnan(t.loc["air", "rmse_z_pct_peak"])  # peak not positive
    assert t.loc["air", "impulse_z_est_Ns"] == pytest.approx(3.0)
    assert math.isnan(t.loc["air", "impulse_z_err_pct"])  # measured impulse 0
    assert t.loc["none", "n_z"] == 0 and t.loc["none", "n_xy"] == 0
    assert t.loc["none", GRF_COLUMNS[1:11]].isna().all()
    assert t.loc["all", "n_z"] == 2


def test_grf_errors_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="shape"):
        grf_errors(ESTIMATE, MEASURED[:3], fps=10.0)
    with pytest.raises(ValueError, match="shape"):
        grf_errors(ESTIMATE[..., :2], MEASURED[..., :2], fps=10.0)
    with pytest.raises(ValueError, match="fps"):
        grf_errors(ESTIMATE, MEASURED, fps=0.0)
    with pytest.raises(ValueError, match="foot names"):
        grf_errors(ESTIMATE, MEASURED, fps=10.0, feet=["A"])


# --- alignment and evaluate_estimate --------------------------------------------------------


def measured_array() -> xr.DataArray:
    """Plates on frames 99..102, feet B, C, A (C not estimated), as from load_force_plates."""
    values = np.stack([MEASURED[:, 1], np.full((4, 3), 7.0), MEASURED[:, 0]], axis=1)
    frames = np.arange(99, 103)
    return xr.DataArray(
        values,
        dims=("frame", "foot", "space"),
        coords={
            "frame": frames,
            "foot": ["B", "C", "A"],
            "space": ["x", "y", "z"],
            "time": ("frame", frames / 10.0),
        },
    )


def kinetic_estimate() -> xr.Dataset:
    """Estimate on frames 100..101 only (the plates' frames 1 and 2), space order z, x, y."""
    grf = ESTIMATE[1:3][..., [2, 0, 1]]
    frames = np.array([100, 101])
    return xr.Dataset(
        {
            "reprojection_residual": (("frame", "view", "keypoint", "uv"), np.zeros((2, 1, 1, 2))),
            "grf": (("frame", "foot", "space"), grf, {"units": "N"}),
            "contact": (("frame", "foot"), np.array([[1, 0], [1, 1]])),
        },
        coords={
            "frame": frames,
            "time": ("frame", frames / 10.0),
            "view": ["cam1"],
            "keypoint": ["nose"],
            "uv": ["u", "v"],
            "foot": ["A", "B"],
            "space": ["z", "x", "y"],
        },
        attrs={"trial": "synthetic", "method": "kfte", "fps": 10.0, "body_weight_N": 100.0},
    )


def test_align_grf_on_frame_and_foot_labels() -> None:
    est, meas = align_grf(kinetic_estimate()["grf"], measured_array())
    assert est.dims == meas.dims == ("frame", "foot", "space")
    assert list(est["frame"].values) == list(meas["frame"].values) == [100, 101]
    assert list(est["foot"].values) == list(meas["foot"].values) == ["A", "B"]
    assert list(est["space"].values) == ["x", "y", "z"]
    np.testing.assert_array_equal(est.values, ESTIMATE[1:3])
    np.testing.assert_array_equal(meas.values, MEASURED[1:3])
    with pytest.raises(ValueError, match="no frame"):
        align_grf(kinetic_estimate()["grf"], measured_array().assign_coords(frame=np.arange(4)))
    with pytest.raises(ValueError, match="no foot"):
        align_grf(kinetic_estimate()["grf"], measured_array().assign_coords(foot=["x", "y", "z"]))
    with pytest.raises(ValueError, match="dims"):
        align_grf(kinetic_estimate()["grf"].isel(space=0), measured_array())


def test_evaluate_estimate_grf_aligned() -> None:
    report = evaluate_estimate(kinetic_estimate(), force_plates=measured_array())
    expected = grf_errors(ESTIMATE, MEASURED, fps=10.0, feet=["A", "B"])
    assert report.grf is not None
    assert list(report.grf.index) == ["A", "B", "all"]
    np.testing.assert_allclose(report.grf.to_numpy(float), expected.to_numpy(float))
    # fps from the time coordinate when the attr is missing
    est = kinetic_estimate()
    del est.attrs["fps"]
    other = evaluate_estimate(est, force_plates=measured_array())
    np.testing.assert_allclose(other.grf.to_numpy(float), expected.to_numpy(float))


def test_evaluate_estimate_without_grf() -> None:
    assert evaluate_estimate(kinetic_estimate()).grf is None
    kinematic = kinetic_estimate().drop_vars(["grf", "contact"])
    assert evaluate_estimate(kinematic, force_plates=measured_array()).grf is None


def test_report_grf_json_and_render() -> None:
    report = evaluate_estimate(kinetic_estimate(), force_plates=measured_array())
    d = json.loads(json.dumps(report.to_dict()))
    assert set(d["grf"]) == {"A", "B", "all"}
    assert set(d["grf"]["all"]) == set(GRF_COLUMNS)
    assert d["grf"]["all"]["rmse_z_N"] == pytest.approx(math.sqrt(6.0))
    assert d["grf"]["A"]["impulse_err_pct"] == pytest.approx(-25.0)
    console = Console(file=io.StringIO(), width=250)
    print_evaluation(console, report)
    text = console.file.getvalue()
    for header in ("RMSE Fz (N)", "RMSE Fz (% peak)", "peak Fz plates (N)", "RMSE Fxy (N)"):
        assert header in text
    for title in ("Impulse of |F|", "Impulse of Fz", "Impulse of |Fxy|"):
        assert title in text
    assert "2.45" in text  # sqrt(6)
    # at the 80 columns rich uses when the output is not a terminal, no number is cut short
    narrow = Console(file=io.StringIO(), width=80)
    print_evaluation(narrow, report)
    assert "\u2026" not in narrow.file.getvalue()


# --- shared kinetic trials --------------------------------------------------------------------


def _kinetic_trials() -> list[str]:
    root = SHARED_CHEETAH / "kinetic"
    if not root.is_dir():
        return []
    return sorted(
        p.name for p in root.iterdir() if (p / "reference" / "kfte_grf_estimate.npz").is_file()
    )


@pytest.mark.parametrize("trial", _kinetic_trials() or ["<no shared kinetic data>"])
def test_reference_grf_estimate_vs_force_plates(trial: str) -> None:
    folder = SHARED_CHEETAH / "kinetic" / trial
    npz = folder / "reference" / "kfte_grf_estimate.npz"
    plates = folder / "force_plates" / "grf.csv"
    if not (npz.is_file() and plates.is_file()):
        pytest.skip(f"shared kinetic trial data not found under {SHARED_CHEETAH / 'kinetic'}")
    body_weight = json.loads((folder / "metadata.json").read_text())["body_weight_N"]
    with np.load(npz) as data:
        grf = np.asarray(data["grf_bw"], dtype=float) * body_weight
        frames = int(data["start_frame"]) + np.arange(grf.shape[0])
        feet = [str(f).removesuffix("_foot") for f in data["feet"]]
        fps = float(data["fps"])
    estimate = xr.DataArray(
        grf,
        dims=("frame", "foot", "space"),
        coords={"frame": frames, "foot": feet, "space": ["x", "y", "z"]},
    )
    measured = load_force_plates(plates)
    est, meas = align_grf(estimate, measured)
    assert est.sizes["frame"] == len(frames) and est.sizes["foot"] == 4
    table = grf_errors(est.values, meas.values, fps, feet=[str(f) for f in est["foot"].values])
    rmse = table.loc["all", "rmse_z_N"]
    print(
        f"{trial}: vertical GRF RMSE {rmse:.1f} N ({table.loc['all', 'rmse_z_pct_peak']:.1f} % "
        f"of peak {table.loc['all', 'peak_z_meas_N']:.0f} N); |F| impulse "
        f"{table.loc['all', 'impulse_est_Ns']:.1f} vs {table.loc['all', 'impulse_meas_Ns']:.1f} N s"
    )
    assert math.isfinite(rmse) and rmse < 150.0
    assert table.loc["all", "n_z"] >= 4 * len(frames) - 4  # NaN plate rows at the last frame
    assert np.isfinite(table.loc["all", ["rmse_xy_N", "impulse_est_Ns", "impulse_meas_Ns"]]).all()
    if trial == "2009_09_07_arabia_trial06":
        # kfte-reference.md section 5: stored fte_grf vs the force-plate proxy, 19.7 N
        assert rmse == pytest.approx(19.7, abs=1.0)
    # the same through evaluate_estimate, with the reference's GRF and residuals as an estimate
    # (built by hand: read_reference_npz cannot read kfte_grf_estimate.npz, whose com_pos and
    # com_vel are scalar NaN)
    with np.load(npz) as data:
        residual = np.asarray(data["residual_px"], dtype=float)
        views = [f"cam{int(c)}" for c in data["residual_cams"]]
        markers = [str(m) for m in data["marker_names"]]
    ds = xr.Dataset(
        {
            "reprojection_residual": (("frame", "view", "keypoint", "uv"), residual),
            "grf": estimate,
        },
        coords={"view": views, "keypoint": markers, "uv": ["u", "v"]},
        attrs={"trial": trial, "method": "kfte_grf_estimate", "fps": fps},
    )
    report = evaluate_estimate(ds, force_plates=measured)
    assert report.grf is not None
    np.testing.assert_allclose(report.grf.to_numpy(float), table.to_numpy(float))

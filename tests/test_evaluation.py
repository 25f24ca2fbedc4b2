import io
import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from rich.console import Console

from wildmotion.cli.tables import print_evaluation
from wildmotion.evaluation import (
    EvaluationReport,
    align_frames,
    evaluate_estimate,
    keypoint_position_errors,
    mpe,
    mpjpe,
    pck,
    reprojection_stats,
)
from wildmotion.io.estimate import read_reference_npz
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.estimate import rig_to_attr

SHARED_CHEETAH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cheetah"

NAN = np.nan


# --- reprojection statistics ---------------------------------------------------------------


def test_reprojection_stats_hand_computed() -> None:
    # (frame=2, view=2, keypoint=3, uv)
    residual = np.array(
        [
            [[[3, 4], [0, 0], [NAN, NAN]], [[1, 0], [0, 2], [30, 40]]],
            [[[6, 8], [5, 12], [1, 1]], [[0, 0], [NAN, 1], [2, 0]]],
        ],
        dtype=float,
    )
    likelihood = np.array(
        [
            [[1.0, 0.9, 1.0], [1.0, 1.0, 0.5]],  # 0.5 is not > 0.5: (30, 40) is excluded
            [[1.0, 0.1, NAN], [1.0, 1.0, 1.0]],  # 0.1 and NaN excluded
        ]
    )
    table = reprojection_stats(residual, likelihood, threshold=0.5, views=["cam1", "cam2"])
    assert list(table.index) == ["cam1", "cam2", "all"]
    assert list(table.columns) == ["n", "mean", "median", "p90"]
    # cam1 norms: 5, 0, 10  -> mean 5, median 5, p90 = 5 + 0.8 * 5 = 9
    assert table.loc["cam1", "n"] == 3
    assert table.loc["cam1", "mean"] == pytest.approx(5.0)
    assert table.loc["cam1", "median"] == pytest.approx(5.0)
    assert table.loc["cam1", "p90"] == pytest.approx(9.0)
    # cam2 norms: 1, 2, 0, 2 (NaN residual skipped) -> mean 1.25, median 1.5, p90 2
    assert table.loc["cam2", "n"] == 4
    assert table.loc["cam2", "mean"] == pytest.approx(1.25)
    assert table.loc["cam2", "median"] == pytest.approx(1.5)
    assert table.loc["cam2", "p90"] == pytest.approx(2.0)
    # all: 0 0 1 2 2 5 10 -> mean 20/7, median 2, p90 at 5.4 -> 5 + 0.4 * 5 = 7
    assert table.loc["all", "n"] == 7
    assert table.loc["all", "mean"] == pytest.approx(20 / 7)
    assert table.loc["all", "median"] == pytest.approx(2.0)
    assert table.loc["all", "p90"] == pytest.approx(7.0)


def test_reprojection_stats_without_likelihood_and_empty_view() -> None:
    residual = np.full((2, 2, 1, 2), NAN)
    residual[:, 0, 0] = [[3, 4], [0, 1]]
    table = reprojection_stats(residual, None)
    assert list(table.index) == ["0", "1", "all"]
    assert table.loc["0", "n"] == 2
    assert table.loc["0", "mean"] == pytest.approx(3.0)
    assert table.loc["1", "n"] == 0
    assert np.isnan(table.loc["1", ["mean", "median", "p90"]].astype(float)).all()
    assert table.loc["all", "n"] == 2


def test_keypoint_reprojection_hand_computed() -> None:
    from wildmotion.model.detections import keypoint_reprojection

    residual = np.full((1, 3, 2, 2), np.nan)  # frame, view, keypoint, uv
    residual[0, 0, 0] = [3.0, 4.0]  # 5 px
    residual[0, 1, 0] = [6.0, 8.0]  # 10 px
    residual[0, 2, 0] = [0.0, 100.0]  # below the threshold: not counted
    likelihood = np.array([[[0.9, 0.9], [0.7, 0.9], [0.3, 0.9]]])
    error, n_views, score = keypoint_reprojection(residual, likelihood, 0.5)
    np.testing.assert_allclose(error[0, 0], 7.5)
    assert n_views[0].tolist() == [2, 0]  # keypoint 1 has no finite residual
    np.testing.assert_allclose(score[0, 0], 0.8)
    assert np.isnan(error[0, 1]) and np.isnan(score[0, 1])


def test_reprojection_stats_bad_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        reprojection_stats(np.zeros((2, 3, 2)), None)
    with pytest.raises(ValueError, match="likelihood"):
        reprojection_stats(np.zeros((2, 1, 3, 2)), np.zeros((2, 3)))


# --- MPE / MPJPE ---------------------------------------------------------------------------


def test_mpe_hand_computed() -> None:
    ref = np.zeros((2, 2, 3))
    est = ref.copy()
    est[:, 0] += [0.003, 0.004, 0.0]  # 5 mm in both frames
    est[0, 1] += [0.001, 0.0, 0.0]  # 1 mm
    est[1, 1] += [0.0, 0.0, -0.003]  # 3 mm
    np.testing.assert_allclose(keypoint_position_errors(est, ref), [5.0, 2.0])
    assert mpe(est, ref) == pytest.approx(3.5)


def test_mpe_ignores_nan() -> None:
    ref = np.zeros((2, 3, 3))
    est = ref.copy()
    est[:, 0] += [0.003, 0.004, 0.0]
    est[0, 1] += [0.001, 0.0, 0.0]
    est[1, 1] = NAN  # marker 1 only has frame 0: 1 mm
    ref[:, 2] = NAN  # marker 2 has no frame at all: left out
    errors = keypoint_position_errors(est, ref)
    np.testing.assert_allclose(errors[:2], [5.0, 1.0])
    assert np.isnan(errors[2])
    assert mpe(est, ref) == pytest.approx(3.0)
    assert np.isnan(mpe(np.full((1, 1, 3), NAN), np.zeros((1, 1, 3))))


def test_mpjpe_hand_computed() -> None:
    ref = np.zeros((3, 2, 3))
    ref[:, 1] = [1.0, 0.0, 0.0]
    est = ref + [0.0, 0.0, 0.01]  # 10 mm shift of the whole body
    est[:, 1, 0] += 0.002  # marker 1 2 mm further along x
    # MPE: marker 0 10 mm, marker 1 sqrt(2^2 + 10^2) mm
    assert mpe(est, ref) == pytest.approx((10.0 + np.sqrt(104.0)) / 2)
    # centred: the 2 mm are shared out, 1 mm error on each marker, the shift disappears
    np.testing.assert_allclose(keypoint_position_errors(est, ref, centred=True), [1.0, 1.0])
    assert mpjpe(est, ref) == pytest.approx(1.0)
    assert mpjpe(ref + [5.0, -2.0, 1.0], ref) == pytest.approx(0.0, abs=1e-9)


def test_mpjpe_centres_on_markers_valid_in_both() -> None:
    ref = np.zeros((1, 3, 3))
    ref[0, 1] = [1.0, 0.0, 0.0]
    ref[0, 2] = [0.0, 1.0, 0.0]
    est = ref + [0.0, 0.0, 0.01]
    ref[0, 2] = NAN  # marker 2 must not enter est's centre either
    est[0, 2] = [100.0, 100.0, 100.0]
    errors = keypoint_position_errors(est, ref, centred=True)
    np.testing.assert_allclose(errors[:2], [0.0, 0.0], atol=1e-9)
    assert np.isnan(errors[2])
    assert mpjpe(est, ref) == pytest.approx(0.0, abs=1e-9)


def test_position_errors_shape_mismatch() -> None:
    with pytest.raises(ValueError, match="shape"):
        mpe(np.zeros((2, 3, 3)), np.zeros((2, 2, 3)))


# --- PCK -----------------------------------------------------------------------------------


def test_pck_constructed() -> None:
    # keypoints: 0 nose, 1 r_eye, 2 l_eye, 3, 4, 5; three images
    labels = np.full((3, 6, 2), NAN)
    pred = np.full((3, 6, 2), NAN)
    # image 0: nose-eye lengths 5 and 10 -> L = 7.5
    labels[0, :4] = [[0, 0], [3, 4], [6, 8], [50, 50]]
    labels[0, 5] = [10, 10]
    pred[0, 0] = [7, 0]  # error 7 < 7.5: correct
    pred[0, 1] = [3, 11.5]  # error 7.5, not < 7.5: wrong
    pred[0, 2] = [6, 8]  # error 0: correct
    pred[0, 3] = [58, 50]  # error 8: wrong
    pred[0, 4] = [0, 0]  # not labelled: not evaluated
    # keypoint 5 labelled but not predicted (NaN): wrong
    # image 1: no nose label -> not evaluated at all
    labels[1, 1:4] = [[0, 0], [1, 1], [2, 2]]
    pred[1, 1:4] = labels[1, 1:4]
    # image 2: nose and l_eye only -> L = 10
    labels[2, [0, 2, 3]] = [[0, 0], [0, 10], [20, 20]]
    pred[2, [0, 2, 3]] = [[0, 9], [0, 10], [20, 30]]  # errors 9 (ok), 0 (ok), 10 (wrong)
    result = pck(pred, labels, nose=0, eyes=[1, 2])
    assert result.count == 5 + 3
    assert result.fraction == pytest.approx((2 + 2) / 8)
    fraction, count = result
    assert (fraction, count) == (result.fraction, result.count)


def test_pck_nothing_eligible() -> None:
    labels = np.full((1, 3, 2), NAN)
    labels[0, 1] = [1, 1]
    result = pck(labels.copy(), labels, nose=0, eyes=[1, 2])
    assert result.count == 0
    assert np.isnan(result.fraction)


def test_pck_bad_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        pck(np.zeros((2, 3, 2)), np.zeros((2, 4, 2)), nose=0, eyes=[1])


# --- datasets ------------------------------------------------------------------------------


def test_align_frames() -> None:
    a = xr.Dataset(
        {"position": (("frame", "keypoint", "space"), np.zeros((5, 3, 3)))},
        coords={"frame": np.arange(5), "keypoint": ["a", "b", "c"], "space": ["x", "y", "z"]},
    )
    b = xr.Dataset(
        {"position": (("frame", "keypoint", "space"), np.ones((5, 3, 3)))},
        coords={"frame": np.arange(2, 7), "keypoint": ["c", "d", "a"], "space": ["x", "y", "z"]},
    )
    a2, b2 = align_frames(a, b)
    for ds in (a2, b2):
        assert list(ds["frame"].values) == [2, 3, 4]
        assert list(ds["keypoint"].values) == ["a", "c"]
    with pytest.raises(ValueError, match="no frame"):
        align_frames(a, b.assign_coords(frame=np.arange(10, 15)))
    with pytest.raises(ValueError, match="no keypoint"):
        align_frames(a, b.assign_coords(keypoint=["x", "y", "z"]))


KEYPOINTS = ["nose", "r_eye", "l_eye", "spine"]


def make_rig() -> CameraRig:
    k = [[1000.0, 0.0, 320.0], [0.0, 1000.0, 240.0], [0.0, 0.0, 1.0]]
    return CameraRig(
        [
            Camera("cam1", "pinhole", k, np.zeros(5), np.eye(3), [0, 0, 5], (640, 480)),
            Camera("cam2", "pinhole", k, np.zeros(5), np.eye(3), [0, 0, 10], (640, 480)),
        ]
    )


def make_estimate() -> xr.Dataset:
    """Three frames; nose at the origin, eyes 5 cm along x and y, spine 20 cm along x."""
    base = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.2, 0.0, 0.0]])
    position = np.stack([base + [0.01 * k, 0.0, 0.0] for k in range(3)])
    residual = np.zeros((3, 2, 4, 2))
    residual[:, 0, :, 0] = 3.0
    residual[:, 0, :, 1] = 4.0  # cam1: 5 px everywhere
    residual[:, 1] = NAN
    residual[0, 1, 0] = [0.0, 1.0]  # cam2: one detection of 1 px
    likelihood = np.ones((3, 2, 4))
    likelihood[2, 0, :] = 0.0  # frame 2 of cam1 is not counted
    frames = np.array([100, 101, 102])
    return xr.Dataset(
        {
            "position": (("frame", "keypoint", "space"), position),
            "reprojection_residual": (("frame", "view", "keypoint", "uv"), residual),
            "likelihood": (("frame", "view", "keypoint"), likelihood),
        },
        coords={
            "frame": frames,
            "time": ("frame", frames / 100.0),
            "keypoint": KEYPOINTS,
            "space": ["x", "y", "z"],
            "view": ["cam1", "cam2"],
            "uv": ["u", "v"],
        },
        attrs={
            "trial": "synthetic",
            "method": "fte",
            "cameras": rig_to_attr(make_rig()),
            "pck_head_markers": ["nose", "r_eye", "l_eye"],
        },
    )


def test_evaluate_reprojection_only() -> None:
    report = evaluate_estimate(make_estimate())
    assert isinstance(report, EvaluationReport)
    assert report.trial == "synthetic"
    assert report.n_frames == 3
    rep = report.reprojection
    assert rep.loc["cam1", "n"] == 8
    assert rep.loc["cam1", "mean"] == pytest.approx(5.0)
    assert rep.loc["cam2", "n"] == 1
    assert rep.loc["cam2", "median"] == pytest.approx(1.0)
    assert rep.loc["all", "n"] == 9
    assert rep.loc["all", "mean"] == pytest.approx(41 / 9)
    assert report.mpe_mm is None and report.pck is None
    d = report.to_dict()
    assert d["position"] is None and d["pck"] is None and d["grf"] is None
    assert d["grf_prior_bound"] is None
    assert d["reprojection"]["cam1"]["n"] == 8


def test_evaluate_reports_the_sinusoidal_prior_band_edges() -> None:
    from io import StringIO

    from rich.console import Console

    est = make_estimate()
    est.attrs["grf_prior_bound_frames"] = {
        "HFL": {"floor": 9, "ceiling": 0, "stance": 9},
        "HBL": {"floor": 0, "ceiling": 8, "stance": 10},
    }
    report = evaluate_estimate(est)
    table = report.grf_prior_bound
    assert list(table.index) == ["HFL", "HBL"] and table.index.name == "foot"
    assert table.loc["HFL"].tolist() == [9, 9, 0] and table.loc["HBL"].tolist() == [10, 0, 8]
    assert report.to_dict()["grf_prior_bound"]["HBL"] == {"stance": 10, "floor": 0, "ceiling": 8}
    out = StringIO()
    print_evaluation(Console(file=out, width=120), report)
    assert "prior band's edge" in out.getvalue()


def test_evaluate_with_reference() -> None:
    est = make_estimate()
    # reference: frames 101..103, keypoints in another order, one extra; 3 mm off along z
    ref_pos = est["position"].sel(frame=[101, 102]).values + [0.0, 0.0, 0.003]
    ref_pos = np.concatenate([ref_pos, np.zeros((1, 4, 3))])
    ref = xr.Dataset(
        {"position": (("frame", "keypoint", "space"), ref_pos)},
        coords={"frame": [101, 102, 103], "keypoint": KEYPOINTS, "space": ["x", "y", "z"]},
        attrs={"method": "fte_reference"},
    )
    ref = ref.sel(keypoint=["spine", "l_eye", "nose", "r_eye"])
    ref["position"].loc[{"frame": 102, "keypoint": "spine"}] = [0.22, 0.0, 0.013]  # 13 mm in z
    report = evaluate_estimate(est, reference=ref)
    assert report.n_frames_compared == 2
    assert report.reference_method == "fte_reference"
    table = report.position_per_keypoint
    assert list(table.index) == KEYPOINTS
    np.testing.assert_allclose(table["mpe_mm"], [3.0, 3.0, 3.0, 8.0])
    assert list(table["n_frames"]) == [2, 2, 2, 2]
    assert report.mpe_mm == pytest.approx((9.0 + 8.0) / 4)
    # centred: frame 101 exact; frame 102 mean z offset 5.5 mm: spine 7.5 mm, the others 2.5 mm
    np.testing.assert_allclose(table["mpjpe_mm"], [1.25, 1.25, 1.25, 3.75])
    assert report.mpjpe_mm == pytest.approx(1.875)
    d = report.to_dict()
    assert d["position"]["mpe_mm"] == pytest.approx(4.25)
    assert d["position"]["per_keypoint"]["spine"]["mpe_mm"] == pytest.approx(8.0)


def test_evaluate_with_labels() -> None:
    est = make_estimate()
    rig = make_rig()
    pos = est["position"].values
    projected = np.stack([rig[v].project(pos) for v in ["cam1", "cam2"]], axis=1)
    # cam1: nose-eye lengths 10 px; cam2: 1000 * 0.05 / 10 = 5 px
    labels = projected.copy()
    labels[:, 0, 3] += [15.0, 0.0]  # spine wrong in cam1 (15 px > 10 px)
    labels[:, 1, 3] += [0.0, 4.0]  # spine right in cam2 (4 px < 5 px)
    labels[0, 1, 0] = NAN  # frame 100, cam2: no nose, image not evaluated
    labels[1, 0, 1] = NAN  # frame 101, cam1: one eye only, still evaluated
    da = xr.DataArray(
        labels,
        dims=("frame", "view", "keypoint", "uv"),
        coords={
            "frame": est["frame"].values,
            "view": ["cam1", "cam2"],
            "keypoint": KEYPOINTS,
            "uv": ["u", "v"],
        },
    )
    # labels in another keypoint order, with a frame the estimate does not have
    da = da.sel(keypoint=["spine", "nose", "l_eye", "r_eye"])
    extra = da.isel(frame=[0]).assign_coords(frame=[99])
    da = xr.concat([extra, da], dim="frame")
    report = evaluate_estimate(est, labels=da)
    # images: cam1 x 3 frames, cam2 x 2 frames = 5
    # evaluated keypoints: cam1 4 + 3 + 4, cam2 4 + 4 = 19; wrong: cam1 spine x 3
    assert report.pck_images == 5
    assert report.pck_count == 19
    assert report.pck == pytest.approx(16 / 19)
    per_kp = report.pck_per_keypoint
    assert per_kp.loc["spine", "n"] == 5
    assert per_kp.loc["spine", "fraction"] == pytest.approx(2 / 5)
    assert per_kp.loc["nose", "fraction"] == pytest.approx(1.0)
    d = report.to_dict()
    assert d["pck"]["count"] == 19
    assert d["pck"]["per_keypoint"]["r_eye"]["n"] == 4
    # the head markers come from the estimate (the model's), or are given
    del est.attrs["pck_head_markers"]
    with pytest.raises(ValueError, match="pck_head_markers"):
        evaluate_estimate(est, labels=da)
    given = evaluate_estimate(est, labels=da, nose="nose", eyes=["r_eye", "l_eye"])
    assert given.pck == report.pck and given.pck_count == report.pck_count
    one_eye = evaluate_estimate(est, labels=da, nose="nose", eyes=["r_eye"])
    assert one_eye.pck_images == 4  # frame 101, cam1 has no r_eye label


def test_evaluate_labels_need_cameras() -> None:
    est = make_estimate()
    del est.attrs["cameras"]
    labels = xr.DataArray(
        np.zeros((3, 2, 4, 2)),
        dims=("frame", "view", "keypoint", "uv"),
        coords={"frame": est["frame"].values, "view": ["cam1", "cam2"], "keypoint": KEYPOINTS},
    )
    with pytest.raises(ValueError, match="cameras"):
        evaluate_estimate(est, labels=labels)


def test_report_json_and_render() -> None:
    est = make_estimate()
    ref = est[["position"]].copy(deep=True)
    ref["position"][:] = NAN  # nothing to compare: NaN metrics
    report = evaluate_estimate(est, reference=ref)
    text = json.dumps(report.to_dict(), allow_nan=False)
    assert json.loads(text)["position"]["mpe_mm"] is None
    report = evaluate_estimate(est, reference=est)
    console = Console(file=io.StringIO(), width=120, record=True)
    print_evaluation(console, report)
    out = console.export_text()
    assert "Reprojection error" in out
    assert "MPE 0.00" in out
    assert "spine" in out


def test_evaluate_shared_reference_against_itself() -> None:
    path = SHARED_CHEETAH / "kinetic" / "2009_09_07_arabia_trial06" / "reference"
    if not path.is_dir():
        pytest.skip(f"shared cheetah data not found at {SHARED_CHEETAH}")
    fte = read_reference_npz(path / "fte.npz")
    kfte = read_reference_npz(path / "kfte_forceplate_grf.npz")
    same = evaluate_estimate(fte, reference=fte)
    assert same.mpe_mm == pytest.approx(0.0)
    other = evaluate_estimate(kfte, reference=fte)
    assert other.n_frames_compared == 50
    assert 0.0 < other.mpjpe_mm and np.isfinite(other.mpe_mm)
    assert other.reprojection.loc["all", "n"] == 50 * 4 * 24
    json.dumps(other.to_dict(), allow_nan=False)

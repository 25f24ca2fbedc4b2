from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wildmotion.errors import TrialError
from wildmotion.io.keypoints import (
    deeplabcut_bodyparts,
    keypoints_from_deeplabcut,
    read_deeplabcut,
)

SCORER = "DLC_resnet50_testOct1shuffle1_1000"


def dlc_frame(
    bodyparts: list[str],
    frames: np.ndarray,
    seed: int = 0,
    coords: tuple = ("x", "y", "likelihood"),
) -> pd.DataFrame:
    """A DeepLabCut-style frame with random values."""
    rng = np.random.default_rng(seed)
    columns = pd.MultiIndex.from_product(
        [[SCORER], bodyparts, list(coords)], names=["scorer", "bodyparts", "coords"]
    )
    values = rng.uniform(0, 1000, size=(len(frames), len(columns)))
    df = pd.DataFrame(values, index=pd.Index(frames), columns=columns)
    if "likelihood" in coords:
        df.loc[:, (SCORER, slice(None), "likelihood")] = rng.uniform(
            0, 1, (len(frames), len(bodyparts))
        )
    return df


def write_dlc(df: pd.DataFrame, path: Path) -> Path:
    if path.suffix == ".h5":
        df.to_hdf(path, key="df_with_missing", mode="w")
    else:
        df.to_csv(path)
    return path


@pytest.mark.parametrize("suffix", [".h5", ".csv"])
def test_read_round_trip(tmp_path: Path, suffix: str) -> None:
    frames = np.arange(100, 110)
    df = dlc_frame(["nose", "tail", "paw"], frames)
    df.iloc[2, 0] = np.nan
    out = read_deeplabcut(write_dlc(df, tmp_path / f"cam1DLC{suffix}"))
    assert out.columns.names == ["bodyparts", "coords"]
    assert deeplabcut_bodyparts(out) == ["nose", "tail", "paw"]
    np.testing.assert_array_equal(out.index.to_numpy(), frames)
    np.testing.assert_allclose(out.to_numpy(), df.to_numpy(), rtol=1e-15)


def test_read_h5_only_key(tmp_path: Path) -> None:
    path = tmp_path / "cam1.h5"
    dlc_frame(["a"], np.arange(3)).to_hdf(path, key="predictions", mode="w")
    assert deeplabcut_bodyparts(read_deeplabcut(path)) == ["a"]


def test_read_h5_ambiguous_keys(tmp_path: Path) -> None:
    path = tmp_path / "cam1.h5"
    dlc_frame(["a"], np.arange(3)).to_hdf(path, key="one", mode="w")
    dlc_frame(["a"], np.arange(3)).to_hdf(path, key="two", mode="a")
    with pytest.raises(TrialError, match=r"cam1\.h5.*df_with_missing.*\['one', 'two'\]"):
        read_deeplabcut(path)


def test_select_by_name_not_position(tmp_path: Path) -> None:
    frames = np.arange(5, 15)
    df = dlc_frame(["a", "b", "c", "extra"], frames)
    out = read_deeplabcut(write_dlc(df, tmp_path / "cam1.csv"))
    xy, lik = keypoints_from_deeplabcut(out, np.array([12, 7]), ["c", "a"], tmp_path / "cam1.csv")
    assert xy.shape == (2, 2, 2)
    assert lik.shape == (2, 2)
    np.testing.assert_allclose(xy[0, 0], df.loc[12, (SCORER, "c", ["x", "y"])].to_numpy())
    np.testing.assert_allclose(xy[1, 1], df.loc[7, (SCORER, "a", ["x", "y"])].to_numpy())
    np.testing.assert_allclose(lik[0, 1], df.loc[12, (SCORER, "a", "likelihood")])


def test_nan_handling(tmp_path: Path) -> None:
    df = dlc_frame(["a", "b"], np.arange(3))
    df.loc[0, (SCORER, "a", "x")] = np.nan  # x NaN, likelihood finite: missing
    df.loc[1, (SCORER, "a", slice(None))] = np.nan  # all NaN: missing
    df.loc[2, (SCORER, "b", "likelihood")] = np.nan  # finite xy, NaN likelihood: 0
    xy, lik = keypoints_from_deeplabcut(
        df.droplevel(0, axis=1), np.arange(3), ["a", "b"], Path("f")
    )
    assert np.isnan(xy[0, 0]).all() and lik[0, 0] == 0
    assert np.isnan(xy[1, 0]).all() and lik[1, 0] == 0
    assert np.isfinite(xy[2, 1]).all() and lik[2, 1] == 0
    assert not np.isnan(lik).any()


def test_missing_bodyparts(tmp_path: Path) -> None:
    path = write_dlc(dlc_frame(["a", "b"], np.arange(3)), tmp_path / "cam2.csv")
    df = read_deeplabcut(path)
    with pytest.raises(TrialError, match=r"cam2\.csv.*\['nose', 'z'\].*available: \['a', 'b'\]"):
        keypoints_from_deeplabcut(df, np.arange(3), ["a", "nose", "z"], path)


def test_frames_not_in_file(tmp_path: Path) -> None:
    path = write_dlc(dlc_frame(["a"], np.arange(10, 20)), tmp_path / "cam2.h5")
    df = read_deeplabcut(path)
    with pytest.raises(TrialError, match=r"cam2\.h5: frames 15\.\.24 .*rows 10\.\.19"):
        keypoints_from_deeplabcut(df, np.arange(15, 25), ["a"], path)


@pytest.mark.parametrize("suffix", [".h5", ".csv"])
def test_missing_coords(tmp_path: Path, suffix: str) -> None:
    df = dlc_frame(["a", "b"], np.arange(3), coords=("x", "y"))
    path = write_dlc(df, tmp_path / f"cam1{suffix}")
    with pytest.raises(TrialError, match=r"cam1.*missing: a \(likelihood\), b \(likelihood\)"):
        read_deeplabcut(path)


def test_non_integer_index(tmp_path: Path) -> None:
    df = dlc_frame(["a"], np.arange(3))
    df.index = ["labeled-data/img0.png", "labeled-data/img1.png", "labeled-data/img2.png"]
    path = write_dlc(df, tmp_path / "cam1.csv")
    with pytest.raises(TrialError, match=r"cam1\.csv: the row index must hold integer frame"):
        read_deeplabcut(path)


def test_fractional_index(tmp_path: Path) -> None:
    df = dlc_frame(["a"], np.arange(3))
    df.index = [0.0, 1.5, 2.0]
    with pytest.raises(TrialError, match="integer frame numbers"):
        read_deeplabcut(write_dlc(df, tmp_path / "cam1.h5"))


def test_duplicated_index(tmp_path: Path) -> None:
    df = dlc_frame(["a"], np.array([0, 1, 1]))
    with pytest.raises(TrialError, match=r"cam1\.csv: duplicated frame numbers.*\[1\]"):
        read_deeplabcut(write_dlc(df, tmp_path / "cam1.csv"))


def test_non_numeric_values(tmp_path: Path) -> None:
    path = write_dlc(dlc_frame(["a"], np.arange(2)), tmp_path / "cam1.csv")
    text = path.read_text().splitlines()
    text[3] = text[3].split(",")[0] + ",abc,1.0,0.5"
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(TrialError, match=r"cam1\.csv: non-numeric"):
        read_deeplabcut(path)


def test_bad_csv_header(tmp_path: Path) -> None:
    path = tmp_path / "cam1.csv"
    path.write_text("frame,x,y,likelihood\n0,1,2,0.5\n")
    with pytest.raises(TrialError, match=r"cam1\.csv: expected the DeepLabCut header rows"):
        read_deeplabcut(path)


def test_multi_animal_csv(tmp_path: Path) -> None:
    path = tmp_path / "cam1.csv"
    path.write_text(
        f"scorer,{SCORER},{SCORER},{SCORER}\nindividuals,m1,m1,m1\nbodyparts,a,a,a\n"
        "coords,x,y,likelihood\n0,1,2,0.5\n"
    )
    with pytest.raises(TrialError, match="multi-animal"):
        read_deeplabcut(path)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(TrialError, match="not found"):
        read_deeplabcut(tmp_path / "nope.h5")
    bad = tmp_path / "cam1.h5"
    bad.write_bytes(b"not an hdf5 file")
    with pytest.raises(TrialError, match=r"cam1\.h5: cannot read"):
        read_deeplabcut(bad)
    other = tmp_path / "cam1.json"
    other.write_text("{}")
    with pytest.raises(TrialError, match="unsupported pose file type"):
        read_deeplabcut(other)


def test_shared_files_both_formats(shared_data: Path) -> None:
    h5 = next(
        (shared_data / "acinoset" / "2017_08_29_top_jules_run1_1" / "pose_2d").glob("cam1*.h5")
    )
    csv = next(
        (shared_data / "kinetic" / "2009_09_07_arabia_trial06" / "pose_2d").glob("cam4*.csv")
    )
    for path, first in ((h5, 53), (csv, 67 + 48)):
        df = read_deeplabcut(path)
        assert len(deeplabcut_bodyparts(df)) == 24
        assert df.index[0] == first
        assert df.index.dtype == np.int64
        # NaN detections come with NaN likelihood; read as missing with likelihood 0
        xy, lik = keypoints_from_deeplabcut(df, df.index.to_numpy(), deeplabcut_bodyparts(df), path)
        missing = df.xs("x", axis=1, level="coords").isna().to_numpy()
        assert np.isnan(xy[missing]).all()
        assert (lik[missing] == 0).all()
        assert set(np.unique(lik)) <= {0.0, 1.0}


def test_a_first_frame_without_detections_is_kept(tmp_path: Path) -> None:
    """``0,,,`` right under the header rows is frame 0 with no detection, not index names."""
    from wildmotion.io.keypoints import read_deeplabcut

    path = tmp_path / "cam1DLC.csv"
    path.write_text(
        "scorer,s,s,s\nbodyparts,nose,nose,nose\ncoords,x,y,likelihood\n"
        "0,,,\n1,1.0,2.0,0.9\n2,3.0,4.0,0.8\n"
    )
    df = read_deeplabcut(path)
    assert list(df.index) == [0, 1, 2]
    assert df.iloc[0].isna().all()
    assert df.iloc[2].tolist() == [3.0, 4.0, 0.8]

"""Read 2D keypoints from DeepLabCut and SLEAP pose files, and write DeepLabCut CSV files.

DeepLabCut writes its predictions with pandas: a DataFrame with MultiIndex columns
``(scorer, bodyparts, coords)``, ``coords`` being ``x``, ``y`` and ``likelihood``, saved as
``.h5`` (key ``"df_with_missing"``) and/or as ``.csv`` (three header rows, the frame number as
first column). The files are read here with pandas rather than with ``movement``'s loader
because the row index (the frame number in that camera's own video) must be kept: cameras are
synchronised by frame offsets and a pose file may hold only part of a video, whereas
``movement`` renumbers the rows from 0 and discards the index.

SLEAP files (``.slp`` projects and ``.analysis.h5`` exports) are read with ``sleap-io``, an
optional dependency (``pip install "wildmotion[sleap]"``), into the same table, so that every
later step treats both tools alike; the row index is SLEAP's ``frame_idx``, the frame number in
the video.

Body parts are always selected by name, never by column position.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wildmotion.errors import TrialError

log = logging.getLogger(__name__)

#: Coordinates that every body part of a DeepLabCut file must have.
DLC_COORDS = ("x", "y", "likelihood")

#: HDF5 key under which DeepLabCut stores its predictions.
DLC_HDF_KEY = "df_with_missing"

#: Datasets that mark an HDF5 file as a SLEAP analysis export.
SLEAP_ANALYSIS_DATASETS = ("tracks", "node_names")


def read_deeplabcut(path: Path) -> pd.DataFrame:
    """Read a single-animal DeepLabCut pose file (``.h5`` or ``.csv``).

    Parameters
    ----------
    path : pathlib.Path
        DeepLabCut output file. ``.h5`` files are read with :func:`pandas.read_hdf` (key
        ``"df_with_missing"``, or the only key of the file); ``.csv`` files must have the
        three header rows ``scorer`` / ``bodyparts`` / ``coords`` and the frame number as
        first column.

    Returns
    -------
    pandas.DataFrame
        Float columns with a ``(bodyparts, coords)`` MultiIndex (the scorer level dropped),
        body parts in file order, and an integer index: the frame numbers of the camera's
        own video, in file order.

    Raises
    ------
    TrialError
        If the file is missing or cannot be parsed, if it is not a single-animal
        DeepLabCut table, if a body part lacks one of ``x``, ``y``, ``likelihood``, if a
        value is not numeric, if a likelihood is outside [0, 1] (NaN is allowed: missing), or
        if the index is not made of unique integers.

    """
    path = Path(path)
    if not path.is_file():
        raise TrialError(f"{path}: pose file not found")
    suffix = path.suffix.lower()
    if suffix in (".h5", ".hdf5"):
        df = _read_hdf(path)
    elif suffix == ".csv":
        df = _read_csv(path)
    else:
        raise TrialError(
            f"{path}: unsupported pose file type {path.suffix!r}; expected a DeepLabCut "
            "'.h5' or '.csv' file"
        )
    return _normalise_deeplabcut(df, path)


def read_pose_file(path: Path) -> pd.DataFrame:
    """Read a single-animal pose file into the DeepLabCut table.

    ``.slp`` files and ``.h5`` files laid out as SLEAP analysis exports (datasets ``tracks``
    and ``node_names``) go to :func:`read_sleap`; ``.nwb`` files to movement's loader
    (:func:`wildmotion.io.movement_input.read_with_movement`, the ``movement`` extra); other
    ``.h5`` and ``.csv`` files (DeepLabCut, Lightning Pose) to :func:`read_deeplabcut`.

    Parameters
    ----------
    path : pathlib.Path
        Pose file of one camera.

    Returns
    -------
    pandas.DataFrame
        As :func:`read_deeplabcut` returns.
    """
    path = Path(path)
    if path.suffix.lower() == ".slp" or is_sleap_analysis_file(path):
        return read_sleap(path)
    from wildmotion.io.movement_input import MOVEMENT_SOURCES, read_with_movement

    if path.suffix.lower() in MOVEMENT_SOURCES:
        return read_with_movement(path)
    return read_deeplabcut(path)


def is_sleap_analysis_file(path: Path) -> bool:
    """Whether ``path`` is an HDF5 file with the datasets of a SLEAP analysis export."""
    if Path(path).suffix.lower() not in (".h5", ".hdf5") or not Path(path).is_file():
        return False
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return all(isinstance(f.get(k), h5py.Dataset) for k in SLEAP_ANALYSIS_DATASETS)
    except OSError:
        return False


def read_sleap(path: Path) -> pd.DataFrame:
    """Read a single-animal SLEAP file (``.slp`` or ``.analysis.h5``) with ``sleap-io``.

    In each labelled frame a user (hand-labelled) instance is taken where there is one, else
    the predicted instance; its point scores are the likelihoods (1 for user points; a score
    above 1, as confidence-map peaks may be, is taken as 1 and logged). Points marked invisible
    are missing. Frames without an instance are rows of missing points, up
    to the end of the video where the file records the video's shape, else up to the last
    labelled frame.

    Parameters
    ----------
    path : pathlib.Path
        SLEAP project (``.slp``) or analysis export (``.h5``) of one camera's video.

    Returns
    -------
    pandas.DataFrame
        As :func:`read_deeplabcut` returns: ``(bodyparts, coords)`` columns (the skeleton's
        nodes; ``x``, ``y``, ``likelihood``) and the video frame numbers ``0 ..`` the last
        labelled frame (or the video's last frame) as index.

    Raises
    ------
    TrialError
        If ``sleap-io`` is not installed, the file cannot be read, it holds several videos
        or skeletons, a frame holds more than one instance of the same kind (several
        animals), a frame index is negative, or a point's score is negative or infinite.
    """
    path = Path(path)
    if not path.is_file():
        raise TrialError(f"{path}: pose file not found")
    try:
        import sleap_io
    except ImportError as err:
        raise TrialError(
            f"{path}: reading SLEAP files needs the package sleap-io; install it with "
            'pip install "wildmotion[sleap]" (or export DeepLabCut .h5/.csv files)'
        ) from err
    try:
        if path.suffix.lower() == ".slp":
            labels = sleap_io.load_slp(str(path))
        else:
            labels = sleap_io.load_analysis_h5(str(path))
    except Exception as err:  # sleap-io / h5py raise many types for unreadable files
        raise TrialError(f"{path}: cannot read as a SLEAP file: {err}") from err
    if len(labels.videos) != 1 or len(labels.skeletons) != 1:
        raise TrialError(
            f"{path}: a SLEAP file of one camera must hold one video and one skeleton; it "
            f"holds {len(labels.videos)} videos and {len(labels.skeletons)} skeletons"
        )
    nodes = [str(n) for n in labels.skeletons[0].node_names]
    if not nodes or len(set(nodes)) != len(nodes):
        raise TrialError(f"{path}: the skeleton's node names must be unique, got {nodes}")
    points: dict[int, np.ndarray] = {}
    for frame in labels.labeled_frames:
        user = [i for i in frame.instances if not isinstance(i, sleap_io.PredictedInstance)]
        candidates = user or list(frame.instances)
        if len(candidates) > 1:
            raise TrialError(
                f"{path}: frame {frame.frame_idx} holds {len(candidates)} "
                f"{'user' if user else 'predicted'} instances; only single-animal files are "
                "supported"
            )
        if not candidates:
            continue
        inst = candidates[0]
        if user:
            xy, score = inst.numpy(), np.ones(len(nodes))
        else:
            values = inst.numpy(scores=True)
            xy, score = values[:, :2], values[:, 2]
        if int(frame.frame_idx) < 0:
            raise TrialError(f"{path}: frame index {frame.frame_idx}: expected a frame number >= 0")
        points[int(frame.frame_idx)] = np.column_stack([xy, score])
    if not points:
        raise TrialError(f"{path}: no labelled frame with an instance")
    _check_scores(points, nodes, path)
    n_rows = max(max(points) + 1, _video_frames(labels.videos[0]))
    table = np.full((n_rows, len(nodes), 3), np.nan)
    for index, values in points.items():
        table[index] = values
    missing = ~np.isfinite(table[..., :2]).all(axis=-1)
    table[missing] = [np.nan, np.nan, 0.0]
    columns = pd.MultiIndex.from_product([nodes, list(DLC_COORDS)], names=["bodyparts", "coords"])
    frames = pd.Index(np.arange(table.shape[0], dtype=np.int64), name="frame")
    return pd.DataFrame(table.reshape(table.shape[0], -1), index=frames, columns=columns)


def _check_scores(points: dict[int, np.ndarray], nodes: list[str], path: Path) -> None:
    """SLEAP point scores (confidence-map peaks) must be >= 0; above 1 they are taken as 1.

    Peaks may pass 1 a little: those scores are clipped to 1 (logged), as a likelihood is at
    most 1. A negative or infinite score of a point that is there is refused.
    """
    above, high = 0, 1.0
    for index, values in points.items():
        present = np.isfinite(values[:, :2]).all(axis=-1)
        score = values[:, 2]
        bad = present & ~(np.isnan(score) | ((score >= 0) & np.isfinite(score)))
        if bad.any():
            node = nodes[int(np.flatnonzero(bad)[0])]
            raise TrialError(
                f"{path}: point score of {node!r} in frame {index}: expected a score >= 0 "
                f"(SLEAP's confidence), got {score[bad][0]}"
            )
        over = present & (score > 1)
        if over.any():
            above, high = above + int(over.sum()), max(high, float(score[over].max()))
        score[over] = 1.0
    if above:
        log.warning("%s: %d point scores above 1 (up to %.6g) taken as 1", path, above, high)


def _video_frames(video: Any) -> int:
    """Frame count of a SLEAP video as recorded in the file (0 where it is not recorded)."""
    shape = getattr(video, "backend_metadata", {}).get("shape")
    try:
        return max(int(shape[0]), 0)
    except (TypeError, ValueError, IndexError):
        return 0


def deeplabcut_bodyparts(df: pd.DataFrame) -> list[str]:
    """Body parts of a frame returned by :func:`read_deeplabcut`, in file order.

    Parameters
    ----------
    df : pandas.DataFrame
        DeepLabCut frame with ``(bodyparts, coords)`` columns.

    Returns
    -------
    list of str
        Body-part names, each once, in column order.

    """
    return [str(b) for b in df.columns.get_level_values("bodyparts").unique()]


def keypoints_from_deeplabcut(
    df: pd.DataFrame, frames: np.ndarray, keypoint_names: list[str], source: Path
) -> tuple[np.ndarray, np.ndarray]:
    """Select the given frames and body parts (by name) of a DeepLabCut frame.

    Parameters
    ----------
    df : pandas.DataFrame
        Frame returned by :func:`read_deeplabcut`.
    frames : numpy.ndarray
        Row labels (frame numbers of this camera's video) to select, in output order.
    keypoint_names : list of str
        Body parts to select, in output order. Body parts of the file that are not
        requested are ignored.
    source : pathlib.Path
        File the frame was read from (used in error messages).

    Returns
    -------
    xy : numpy.ndarray
        Pixel coordinates, shape ``(n_frames, n_keypoints, 2)``; NaN where missing.
    likelihood : numpy.ndarray
        Detection confidence, shape ``(n_frames, n_keypoints)``. A detection with a
        non-finite ``x`` or ``y`` is missing (``xy`` NaN, likelihood 0); a NaN likelihood
        with finite ``x``, ``y`` becomes 0.

    Raises
    ------
    TrialError
        If a requested body part or frame is not in the file (the message lists what
        the file has).

    """
    available = deeplabcut_bodyparts(df)
    missing = [k for k in keypoint_names if k not in available]
    if missing:
        raise TrialError(
            f"{source}: body parts {missing} requested but not in the file; "
            f"body parts available: {available}"
        )
    frames = np.asarray(frames, dtype=np.int64).ravel()
    index = np.asarray(df.index, dtype=np.int64)
    absent = np.setdiff1d(frames, index)
    if absent.size:
        raise TrialError(
            f"{source}: frames {_describe_frames(frames)} requested, but the file has rows "
            f"{_describe_frames(index)}; missing: {_head(absent)}"
        )
    rows = df.index.get_indexer(frames)  # (the index is unique and holds every frame)
    values = df.to_numpy(dtype=float)
    x, y, likelihood = (
        values[np.ix_(rows, df.columns.get_indexer([(k, c) for k in keypoint_names]))]
        for c in DLC_COORDS
    )
    xy = np.stack([x, y], axis=-1)
    missing_xy = ~np.isfinite(xy).all(axis=-1)
    xy[missing_xy] = np.nan
    likelihood[missing_xy | np.isnan(likelihood)] = 0.0
    return xy, likelihood


def _check_hdf5_names(path: Path) -> None:
    """Refuse an HDF5 file whose object or attribute names are not UTF-8 (a corrupted file).

    PyTables (under :class:`pandas.HDFStore`) crashes the interpreter on such names, so the
    file is first walked with ``h5py``, which reports them as bytes.
    """
    import h5py

    odd: list[str] = []

    def visit(name: str | bytes, obj: Any) -> None:
        if isinstance(name, bytes):
            odd.append(f"object {name!r}")
        odd.extend(f"attribute {k!r} of {name!r}" for k in obj.attrs if isinstance(k, bytes))

    try:
        with h5py.File(path, "r") as f:
            visit("/", f)
            f.visititems(visit)
    except Exception as err:  # h5py raises OSError, RuntimeError, KeyError... on damaged files
        raise TrialError(f"{path}: cannot read as a DeepLabCut HDF5 file: {err}") from err
    if odd:
        raise TrialError(
            f"{path}: cannot read as a DeepLabCut HDF5 file: names that are not UTF-8 text "
            f"(a damaged file): {', '.join(odd[:3])}"
        )


def _read_hdf(path: Path) -> pd.DataFrame:
    _check_hdf5_names(path)
    try:
        with pd.HDFStore(path, mode="r") as store:
            keys = [k.lstrip("/") for k in store.keys()]
            if DLC_HDF_KEY in keys:
                key = DLC_HDF_KEY
            elif len(keys) == 1:
                key = keys[0]
            else:
                raise TrialError(
                    f"{path}: expected the HDF5 key {DLC_HDF_KEY!r} or a single key, "
                    f"found keys {keys}"
                )
            df = store.get(key)
    except TrialError:
        raise
    except Exception as err:  # pytables / pandas raise many types for unreadable files
        raise TrialError(f"{path}: cannot read as a DeepLabCut HDF5 file: {err}") from err
    if not isinstance(df, pd.DataFrame):
        raise TrialError(f"{path}: key {key!r} holds a {type(df).__name__}, not a DataFrame")
    return df


def _read_csv(path: Path) -> pd.DataFrame:
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        lines = [f.readline() for _ in range(3)]
    head = [line.split(",", 1)[0].strip().lower() for line in lines]
    if head[1] == "individuals":
        raise TrialError(
            f"{path}: multi-animal DeepLabCut file (an 'individuals' header row); "
            "only single-animal files are supported"
        )
    if head != ["scorer", "bodyparts", "coords"]:
        raise TrialError(
            f"{path}: expected the DeepLabCut header rows 'scorer', 'bodyparts', 'coords', "
            f"found {head}"
        )
    try:
        return _csv_with_three_header_rows(path, list(csv.reader(lines)))
    except Exception as err:  # pandas raises ParserError, ValueError, UnicodeDecodeError...
        raise TrialError(f"{path}: cannot parse as a DeepLabCut CSV file: {err}") from err


def _csv_with_three_header_rows(path: Path, header: list[list[str]]) -> pd.DataFrame:
    """A DeepLabCut CSV as a frame with (scorer, bodyparts, coords) columns, every row kept.

    ``header`` is the file's three header rows, as cells. ``pandas.read_csv(header=[0, 1, 2],
    index_col=0)`` reads a first data row without values (a frame with no detection:
    ``0,,,``) as the row of index names and drops that frame, so the header rows are read
    apart, and the rest here as numbers (empty and ``NaN`` cells missing; a cell that is not
    a number leaves its column as text).
    """
    width = len(header[0])
    if width < 2 or any(len(row) != width for row in header):
        raise ValueError(f"header rows of {[len(row) for row in header]} cells, expected equal")
    data = pd.read_csv(
        path,
        header=None,
        skiprows=3,
        index_col=0,
        names=range(width),
        dtype={0: str},  # frame numbers (or image paths) as written, checked by the caller
        keep_default_na=False,
        na_values=["", "NaN", "nan"],
        encoding_errors="replace",
    )
    data.columns = pd.MultiIndex.from_arrays(
        [row[1:] for row in header], names=[row[0] for row in header]
    )
    try:
        data = data.astype(float)  # (all at once where every column is numbers: faster)
    except ValueError:
        for column in data.columns:  # a column that is not numbers is left as text, and
            try:  # refused by the caller with the file, the body part and the value
                data[column] = data[column].astype(float)
            except ValueError:
                continue
    try:
        data.index = data.index.astype(np.int64)
    except (TypeError, ValueError):  # labelled-data files index by image path
        pass
    return data.rename_axis(index=None)


def _normalise_deeplabcut(df: pd.DataFrame, path: Path) -> pd.DataFrame:
    columns = df.columns
    names = [str(n).lower() if n is not None else None for n in columns.names]
    if "individuals" in names:
        raise TrialError(
            f"{path}: multi-animal DeepLabCut file (an 'individuals' column level); "
            "only single-animal files are supported"
        )
    if columns.nlevels == 3:
        scorers = columns.get_level_values(0).unique()
        if len(scorers) != 1:
            raise TrialError(f"{path}: expected one scorer, found {list(scorers)}")
        df = df.droplevel(0, axis=1)
    elif columns.nlevels != 2:
        raise TrialError(
            f"{path}: expected DeepLabCut columns (scorer, bodyparts, coords), "
            f"found {columns.nlevels} column level(s) {columns.names}"
        )
    df.columns = df.columns.set_names(["bodyparts", "coords"])
    if df.columns.has_duplicates:
        dup = sorted({str(c) for c in df.columns[df.columns.duplicated()]})
        raise TrialError(f"{path}: duplicated columns {dup}")
    bodyparts = deeplabcut_bodyparts(df)
    if not bodyparts:
        raise TrialError(f"{path}: no body parts in the file")
    present = set(df.columns)
    incomplete = {
        b: [c for c in DLC_COORDS if (b, c) not in present]
        for b in bodyparts
        if any((b, c) not in present for c in DLC_COORDS)
    }
    if incomplete:
        raise TrialError(
            f"{path}: coords {list(DLC_COORDS)} expected for every body part; missing: "
            + ", ".join(f"{b} ({', '.join(c)})" for b, c in incomplete.items())
        )
    df = df.loc[:, [(b, c) for b in bodyparts for c in DLC_COORDS]]
    try:
        df = df.astype(float)
    except (TypeError, ValueError) as err:
        raise TrialError(f"{path}: non-numeric values in the coordinates: {err}") from err
    df.index = _integer_index(df.index, path)
    _check_likelihoods(df, path)
    return df


def _check_likelihoods(df: pd.DataFrame, path: Path) -> None:
    """DeepLabCut likelihoods are probabilities: in [0, 1], or NaN where a point is missing."""
    likelihood = df.xs("likelihood", axis=1, level="coords")
    values = likelihood.to_numpy()
    bad = ~(np.isnan(values) | ((values >= 0) & (values <= 1)))
    if bad.any():
        rows, cols = np.nonzero(bad)
        examples = ", ".join(
            f"{likelihood.columns[c]} in frame {df.index[r]}: {values[r, c]}"
            for r, c in zip(rows[:3], cols[:3], strict=True)
        )
        raise TrialError(
            f"{path}: field 'likelihood': expected values in [0, 1] (NaN where missing); "
            f"{int(bad.sum())} are not ({examples})"
        )


#: Frame numbers must be below this (floats hold integers exactly up to 2**53).
_MAX_FRAME = 2.0**53


def _integer_index(index: pd.Index, path: Path) -> pd.Index:
    values = index.to_numpy()
    if pd.api.types.is_integer_dtype(values.dtype) and bool(
        np.all(values.astype(float) < _MAX_FRAME)
    ):
        frames = values.astype(np.int64)
    elif pd.api.types.is_float_dtype(values.dtype) and bool(
        np.all(np.abs(values) < _MAX_FRAME) and np.all(values == np.round(values))
    ):
        frames = values.astype(np.int64)
    else:
        raise TrialError(
            f"{path}: the row index must hold integer frame numbers (below 2**53), found "
            f"{_head(values)} (dtype {values.dtype})"
        )
    if len(np.unique(frames)) != len(frames):
        uniq, counts = np.unique(frames, return_counts=True)
        raise TrialError(
            f"{path}: duplicated frame numbers in the index: {_head(uniq[counts > 1])}"
        )
    return pd.Index(frames, name="frame")


def _describe_frames(frames: np.ndarray) -> str:
    if frames.size == 0:
        return "none"
    lo, hi = int(frames.min()), int(frames.max())
    contiguous = frames.size == hi - lo + 1 and len(np.unique(frames)) == frames.size
    return f"{lo}..{hi} ({frames.size} {'frames' if contiguous else 'frames, with gaps'})"


def _head(values: np.ndarray, n: int = 5) -> str:
    items = [str(v) for v in np.asarray(values).ravel()[:n]]
    more = "" if len(values) <= n else f", ... ({len(values)} in all)"
    return "[" + ", ".join(items) + more + "]"


#: Scorer (network name) written by :func:`write_deeplabcut_csv` unless told otherwise.
DEFAULT_SCORER = "wildmotion"


def _csv_number(value: float) -> str:
    """Shortest text that reads back as the same float; ``NaN`` for missing values."""
    value = float(value)
    return "NaN" if np.isnan(value) else repr(value)


def _csv_field(text: str) -> str:
    """A CSV field, quoted where it holds a comma, a quote or a line break."""
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


def write_deeplabcut_csv(
    path: Path,
    frames: np.ndarray,
    keypoint_names: Sequence[str],
    xy: np.ndarray,
    likelihood: np.ndarray,
    scorer: str = DEFAULT_SCORER,
) -> None:
    """Write single-animal 2D detections as a DeepLabCut CSV file.

    The layout is DeepLabCut's: three header rows ``scorer`` / ``bodyparts`` / ``coords``
    (coords ``x``, ``y``, ``likelihood`` for each body part), then one row per frame with the
    frame number in the first column. Numbers are written so that they read back exactly;
    missing values as ``NaN``.

    Parameters
    ----------
    path : pathlib.Path
        Output file; its folder must exist.
    frames : numpy.ndarray
        Frame numbers ``(n_frames,)`` (the camera's own video frames), unique integers.
    keypoint_names : sequence of str
        Body-part names, in column order.
    xy : numpy.ndarray
        Pixel coordinates ``(n_frames, n_keypoints, 2)``, NaN where missing.
    likelihood : numpy.ndarray
        Confidences ``(n_frames, n_keypoints)``.
    scorer : str, optional
        Network name written in the ``scorer`` row.

    Raises
    ------
    ValueError
        If the shapes disagree, or the frame numbers are not unique integers.
    """
    frames = np.asarray(frames)
    names = [str(k) for k in keypoint_names]
    xy = np.asarray(xy, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)
    n, m = frames.shape[0], len(names)
    if frames.ndim != 1 or xy.shape != (n, m, 2) or likelihood.shape != (n, m):
        raise ValueError(
            f"expected frames (n,), xy (n, {m}, 2) and likelihood (n, {m}) for {m} keypoints; "
            f"got {frames.shape}, {xy.shape} and {likelihood.shape}"
        )
    if not np.all(np.isfinite(frames.astype(float))) or np.any(frames != np.round(frames)):
        raise ValueError(f"frame numbers must be integers, got {frames[:5]}...")
    if len(np.unique(frames)) != n:
        raise ValueError("frame numbers must be unique")
    if len(set(names)) != m:
        raise ValueError(f"duplicated keypoint names in {names}")
    header = [
        ["scorer"] + [scorer] * (3 * m),
        ["bodyparts"] + [b for b in names for _ in range(3)],
        ["coords"] + ["x", "y", "likelihood"] * m,
    ]
    lines = [",".join(_csv_field(c) for c in row) for row in header]
    values = np.concatenate([xy, likelihood[..., None]], axis=-1).reshape(n, 3 * m)
    for frame, row in zip(frames, values, strict=True):
        lines.append(",".join([str(int(frame)), *(_csv_number(v) for v in row)]))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")

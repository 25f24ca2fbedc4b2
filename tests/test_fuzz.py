"""Fuzzed input files: every loader either loads sane data or raises a named error.

Issue 15 ("nothing silently wrong"): the loaders of pose files (DeepLabCut CSV and HDF5, SLEAP
analysis HDF5), calibrations (Anipose TOML, AcinoSet JSON, JARVIS / OpenCV YAML), model files
(TOML and YAML) and whole trial folders are given valid files written here, then seeded
mutations of them:

- text: bytes flipped, the file cut at a random byte, lines deleted or duplicated, two tokens
  swapped, a number replaced by a string, its negative, NaN, infinity, a huge or tiny value,
  zero, ``null``, a boolean, a list or a table (in the spelling of the file's syntax);
- structure (files parsed, changed and written back): a key, table or list item removed, a
  list item duplicated, a value replaced by one of another type (a list where a table is
  expected, a string where a number is, ...); for HDF5 files, datasets and table columns
  removed, reshaped, renamed, retyped or given impossible values.

One or two mutations a case. Each case must either load, and then hold sane data (finite
positive focal lengths, rotations, positive image sizes; likelihoods in [0, 1]; integer unique
frames; a model whose offsets evaluate), or raise a :class:`WildmotionError` whose message names
the file; anything else fails the test with the case's seed and mutations. Seeds are
``numpy.random.default_rng(seed)``, ``seed = FIRST_SEED[target] + i`` for ``i < N_CASES[target]``
(920 cases in all), then each number of metadata.json is given extreme values in turn. The
``test_found_*`` tests keep one case of each kind of failure the fuzzing found (raw exceptions,
impossible data that loaded, two interpreter crashes in PyTables and OpenCV).
"""

from __future__ import annotations

import json
import math
import re
import shutil
import warnings
from collections.abc import Callable, Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from wildmotion.errors import WildmotionError
from wildmotion.io.calibration import read_calibration, write_acinoset_json, write_opencv_yaml
from wildmotion.io.keypoints import DLC_HDF_KEY, read_deeplabcut, read_pose_file
from wildmotion.io.skeleton import load_skeleton
from wildmotion.io.trial import read_trial
from wildmotion.model.cameras import Camera, CameraRig
from wildmotion.model.skeleton import Skeleton, evaluate_expression
from wildmotion.model.trial import Trial
from wildmotion.synthetic.folder import write_synthetic_trial
from wildmotion.synthetic.gallop import make_synthetic_trial

#: Cases per fuzz target.
N_CASES = {
    "deeplabcut_csv": 150,
    "deeplabcut_h5": 50,
    "sleap_analysis": 40,
    "anipose_toml": 150,
    "acinoset_json": 150,
    "jarvis_yaml": 150,
    "model": 150,
    "trial": 80,
}
#: Seed of each target's first case (cases use consecutive seeds).
FIRST_SEED = {name: 1000 * (i + 1) for i, name in enumerate(N_CASES)}

Rng = np.random.Generator
#: A mutation of a file's bytes: (bytes, rng) -> (bytes, description).
TextMutation = Callable[[bytes, Rng], tuple[bytes, str]]

# ---------------------------------------------------------------------------------------------
# Text mutations
# ---------------------------------------------------------------------------------------------

NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![\w.])")
TOKEN = re.compile(r"[A-Za-z_]\w*|[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|\S")


def _negated(number: str) -> str:
    return number[1:] if number.startswith("-") else "-" + number.lstrip("+")


#: What a number may be replaced by, in each syntax.
REPLACEMENTS: dict[str, dict[str, Callable[[str], str]]] = {
    "csv": {
        "string": lambda v: "abc",
        "negative": _negated,
        "nan": lambda v: "nan",
        "inf": lambda v: "inf",
        "huge": lambda v: "1e308",
        "tiny": lambda v: "1e-320",
        "zero": lambda v: "0",
        "empty": lambda v: "",
        "fraction": lambda v: v + ".5" if "." not in v else v + "7",
    },
    "json": {
        "string": lambda v: '"abc"',
        "negative": _negated,
        "nan": lambda v: "NaN",
        "inf": lambda v: "-Infinity",
        "huge": lambda v: "1e308",
        "overflow": lambda v: "1e999",
        "zero": lambda v: "0",
        "null": lambda v: "null",
        "bool": lambda v: "true",
        "list": lambda v: "[]",
        "table": lambda v: '{"a": 1}',
        "fraction": lambda v: v + ".5" if "." not in v else v + "7",
    },
    "toml": {
        "string": lambda v: '"abc"',
        "negative": _negated,
        "nan": lambda v: "nan",
        "inf": lambda v: "-inf",
        "huge": lambda v: "1e308",
        "zero": lambda v: "0",
        "bool": lambda v: "true",
        "list": lambda v: "[]",
        "table": lambda v: "{a = 1}",
        "fraction": lambda v: v + ".5" if "." not in v else v + "7",
    },
    "yaml": {
        "string": lambda v: "abc",
        "negative": _negated,
        "nan": lambda v: ".nan",
        "inf": lambda v: "-.inf",
        "huge": lambda v: "1e308",
        "zero": lambda v: "0",
        "null": lambda v: "null",
        "bool": lambda v: "true",
        "list": lambda v: "[]",
        "table": lambda v: "{a: 1}",
        "fraction": lambda v: v + ".5" if "." not in v else v + "7",
    },
}


def _text(data: bytes) -> str:
    return data.decode("utf-8", errors="surrogateescape")


def _bytes(text: str) -> bytes:
    return text.encode("utf-8", errors="surrogateescape")


def flip_bytes(data: bytes, rng: Rng) -> tuple[bytes, str]:
    out = bytearray(data)
    if not out:
        return data, "flip no byte (empty file)"
    at = sorted(int(p) for p in rng.integers(0, len(out), int(rng.integers(1, 9))))
    for p in at:
        out[p] ^= int(rng.integers(1, 256))
    return bytes(out), f"flip bytes at {at}"


def truncate(data: bytes, rng: Rng) -> tuple[bytes, str]:
    n = int(rng.integers(0, max(len(data), 1)))
    return data[:n], f"truncate to {n} of {len(data)} bytes"


def delete_lines(data: bytes, rng: Rng) -> tuple[bytes, str]:
    lines = data.split(b"\n")
    i, k = int(rng.integers(0, len(lines))), int(rng.integers(1, 4))
    del lines[i : i + k]
    return b"\n".join(lines), f"delete lines {i + 1}..{i + k}"


def duplicate_line(data: bytes, rng: Rng) -> tuple[bytes, str]:
    lines = data.split(b"\n")
    i, j = int(rng.integers(0, len(lines))), int(rng.integers(0, len(lines) + 1))
    lines.insert(j, lines[i])
    return b"\n".join(lines), f"copy line {i + 1} before line {j + 1}"


def swap_tokens(data: bytes, rng: Rng) -> tuple[bytes, str]:
    text = _text(data)
    tokens = list(TOKEN.finditer(text))
    if len(tokens) < 2:
        return data, "swap no tokens (fewer than two)"
    a, b = sorted(int(i) for i in rng.choice(len(tokens), 2, replace=False))
    ta, tb = tokens[a], tokens[b]
    text = (
        text[: ta.start()]
        + tb.group()
        + text[ta.end() : tb.start()]
        + ta.group()
        + text[tb.end() :]
    )
    return _bytes(text), f"swap tokens {ta.group()!r} and {tb.group()!r}"


def replace_number(syntax: str) -> TextMutation:
    """A mutation replacing one number of the text by a value of :data:`REPLACEMENTS`."""

    def mutate(data: bytes, rng: Rng) -> tuple[bytes, str]:
        text = _text(data)
        numbers = list(NUMBER.finditer(text))
        if not numbers:
            return data, "replace no number (none left)"
        m = numbers[int(rng.integers(0, len(numbers)))]
        kind = str(rng.choice(sorted(REPLACEMENTS[syntax])))
        new = REPLACEMENTS[syntax][kind](m.group())
        line = text.count("\n", 0, m.start()) + 1
        return (
            _bytes(text[: m.start()] + new + text[m.end() :]),
            f"number {m.group()!r} on line {line} -> {new!r} ({kind})",
        )

    mutate.__name__ = f"replace_number_{syntax}"
    return mutate


def text_mutations(syntax: str) -> list[TextMutation]:
    """The text mutations, replacement numbers weighted up (they test the checks of values)."""
    number = replace_number(syntax)
    return [flip_bytes, truncate, delete_lines, duplicate_line, swap_tokens, number, number, number]


# ---------------------------------------------------------------------------------------------
# Structural mutations of parsed files (JSON, TOML, YAML)
# ---------------------------------------------------------------------------------------------

#: Values put where another type is expected.
WRONG_VALUES: list[Any] = [
    [1.0, 2.0, 3.0],
    [],
    {"a": 1.0},
    {},
    "abc",
    "",
    7,
    -1.5,
    0,
    math.nan,
    math.inf,
    1e308,
    True,
    None,
    [[0.0, 1.0], "x"],
]


def _nodes(tree: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Paths of every node below the root."""
    items = (
        tree.items()
        if isinstance(tree, dict)
        else enumerate(tree)
        if isinstance(tree, list)
        else ()
    )
    for key, child in items:
        yield (*path, key)
        yield from _nodes(child, (*path, key))


def _parent(tree: Any, path: tuple[Any, ...]) -> Any:
    for key in path[:-1]:
        tree = tree[key]
    return tree


def _where(path: tuple[Any, ...]) -> str:
    return "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in path).lstrip(".")


def remove_node(tree: Any, rng: Rng) -> str:
    paths = list(_nodes(tree))
    if not paths:
        return "remove nothing (empty)"
    path = paths[int(rng.integers(0, len(paths)))]
    del _parent(tree, path)[path[-1]]
    return f"remove {_where(path)}"


def duplicate_item(tree: Any, rng: Rng) -> str:
    paths = [p for p in _nodes(tree) if isinstance(p[-1], int)]
    if not paths:
        return remove_node(tree, rng)
    path = paths[int(rng.integers(0, len(paths)))]
    items = _parent(tree, path)
    items.insert(path[-1], json.loads(json.dumps(items[path[-1]])))
    return f"duplicate {_where(path)}"


def wrong_type(tree: Any, rng: Rng, allow_none: bool = True) -> str:
    paths = list(_nodes(tree))
    if not paths:
        return "retype nothing (empty)"
    path = paths[int(rng.integers(0, len(paths)))]
    old = _parent(tree, path)[path[-1]]
    values = [v for v in WRONG_VALUES if type(v) is not type(old) and (allow_none or v is not None)]
    new = json.loads(json.dumps(values[int(rng.integers(0, len(values)))]))
    _parent(tree, path)[path[-1]] = new
    return f"{_where(path)} ({type(old).__name__}) -> {new!r}"


def mutate_tree(tree: Any, rng: Rng, allow_none: bool = True) -> str:
    kind = int(rng.integers(0, 4))
    if kind == 0:
        return remove_node(tree, rng)
    if kind == 1:
        return duplicate_item(tree, rng)
    return wrong_type(tree, rng, allow_none)


def toml_text(tree: dict[str, Any]) -> str:
    """TOML of a tree of tables, arrays and scalars (each top-level key on one line)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return (
                "nan"
                if math.isnan(v)
                else ("inf" if v > 0 else "-inf")
                if math.isinf(v)
                else repr(v)
            )
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v if x is not None) + "]"
        if isinstance(v, dict):
            pairs = (f"{json.dumps(str(k))} = {value(x)}" for k, x in v.items() if x is not None)
            return "{" + ", ".join(pairs) + "}"
        raise TypeError(f"no TOML for {v!r}")

    return "".join(f"{json.dumps(str(k))} = {value(v)}\n" for k, v in tree.items() if v is not None)


def yaml_text(tree: Any) -> str:
    return yaml.safe_dump(tree, sort_keys=False)  # (pure Python: the same text everywhere)


def json_text(tree: Any) -> str:
    return json.dumps(tree, indent=1)


# ---------------------------------------------------------------------------------------------
# Running the cases
# ---------------------------------------------------------------------------------------------


def mutate_text(data: bytes, rng: Rng, mutations: list[TextMutation]) -> tuple[bytes, list[str]]:
    """One or two text mutations of ``data``."""
    done = []
    for _ in range(int(rng.integers(1, 3))):
        mutation = mutations[int(rng.integers(0, len(mutations)))]
        data, what = mutation(data, rng)
        done.append(f"{mutation.__name__}: {what}")
    return data, done


def outcome(load: Callable[[], Any], named: Path, sane: Callable[[Any], list[str]]) -> str | None:
    """None where ``load`` loads sane data or raises a WildmotionError naming ``named``."""
    try:
        result = load()
    except WildmotionError as err:
        if str(named) not in str(err):
            return f"{type(err).__name__} not naming {named.name}: {err}"
        return None
    except Exception as err:  # what the fuzzing looks for
        return f"raw {type(err).__name__}: {err}"
    problems = sane(result)
    return f"loaded impossible data: {'; '.join(problems)}" if problems else None


def fuzz(
    target: str,
    case: Callable[[Rng], tuple[Callable[[], Any], Path, list[str]]],
    sane: Callable[[Any], list[str]],
    restore: Callable[[], None] = lambda: None,
) -> None:
    """Run the target's cases; fail listing every case that neither loaded sanely nor refused."""
    failures = []
    for seed in range(FIRST_SEED[target], FIRST_SEED[target] + N_CASES[target]):
        rng = np.random.default_rng(seed)
        try:
            load, named, done = case(rng)
            bad = outcome(load, named, sane)
        finally:
            restore()
        if bad is not None:
            failures.append(f"seed {seed} [{' + '.join(done)}]: {bad}")
    assert not failures, (
        f"{target}: {len(failures)} of {N_CASES[target]} cases failed:\n" + "\n".join(failures)
    )


# ---------------------------------------------------------------------------------------------
# What loaded data must be
# ---------------------------------------------------------------------------------------------


def sane_pose(df: pd.DataFrame) -> list[str]:
    problems = []
    index = df.index.to_numpy()
    if index.dtype != np.int64 or len(np.unique(index)) != index.size:
        problems.append(f"frames not unique integers: {index[:5]} ({index.dtype})")
    values = df.to_numpy()
    if values.dtype != float:
        problems.append(f"values of dtype {values.dtype}")
        return problems
    likelihood = df.xs("likelihood", axis=1, level="coords").to_numpy()
    finite = likelihood[np.isfinite(likelihood)]
    if finite.size and not (finite.min() >= 0 and finite.max() <= 1):
        problems.append(f"likelihoods outside [0, 1]: {finite.min()}..{finite.max()}")
    if np.isinf(likelihood).any():
        problems.append("infinite likelihoods")
    return problems


def sane_rig(rig: CameraRig) -> list[str]:
    problems = []
    for cam in rig.cameras:
        k, r = cam.matrix, cam.rotation
        if not (np.isfinite(k).all() and k[0, 0] > 0 and k[1, 1] > 0):
            problems.append(f"{cam.name}: intrinsics {k.tolist()}")
        if not (np.isfinite(r).all() and np.allclose(r @ r.T, np.eye(3), atol=1e-6)):
            problems.append(f"{cam.name}: rotation {r.tolist()}")
        elif np.linalg.det(r) <= 0:
            problems.append(f"{cam.name}: rotation with det {np.linalg.det(r)}")
        if not np.isfinite(cam.translation).all() or not np.isfinite(cam.distortion).all():
            problems.append(f"{cam.name}: translation {cam.translation}, {cam.distortion}")
        if not (cam.image_size[0] > 0 and cam.image_size[1] > 0):
            problems.append(f"{cam.name}: image size {cam.image_size}")
    if len(set(rig.names)) != len(rig.names):
        problems.append(f"camera names repeat: {rig.names}")
    return problems


def sane_skeleton(skeleton: Skeleton) -> list[str]:
    problems = []
    if not np.all(skeleton.lower <= skeleton.upper):
        problems.append("joint limits not ordered")
    for what, names in (
        ("links", skeleton.link_names),
        ("markers", skeleton.marker_names),
        ("feet", skeleton.foot_names),
        ("coordinates", skeleton.dof_names),
    ):
        if len(set(names)) != len(names):
            problems.append(f"{what} repeat: {names}")
    if any(lk.attach is None for lk in skeleton.links[1:]):
        problems.append("a link with a parent and no attachment")
    for item in [*[lk.attach for lk in skeleton.links if lk.attach], *skeleton.markers]:
        for value in item.offset:
            try:
                number = evaluate_expression(value, {"length": 1.0, "radius": 0.1})
            except Exception as err:
                problems.append(f"offset {value!r} does not evaluate: {err!r}")
                continue
            if not math.isfinite(number):
                problems.append(f"offset {value!r} is {number}")
    for subject in skeleton.subjects:
        if not np.isfinite(skeleton.parameters(subject).total_mass):
            problems.append(f"subject {subject}: total mass not finite")
    if skeleton.default_subject is not None and skeleton.default_subject not in skeleton.subjects:
        problems.append(f"default subject {skeleton.default_subject!r} unknown")
    return problems


def sane_trial(trial: Trial) -> list[str]:
    problems = sane_rig(trial.rig)
    likelihood = trial.likelihood.to_numpy()
    if not (np.all(likelihood >= 0) and np.all(likelihood <= 1)):
        problems.append(f"likelihoods {np.nanmin(likelihood)}..{np.nanmax(likelihood)}")
    xy = trial.keypoints.to_numpy()
    if np.isinf(xy).any():
        problems.append("infinite pixels")
    if not (math.isfinite(trial.fps) and trial.fps > 0):
        problems.append(f"fps {trial.fps}")
    return problems


# ---------------------------------------------------------------------------------------------
# Valid files to start from
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A synthetic trial folder, and every other valid file, under one folder."""
    root = tmp_path_factory.mktemp("fuzz_base")
    folder = write_synthetic_trial(make_synthetic_trial(n_frames=10), root / "trial")
    rig = read_calibration(folder / "calibration" / "calibration.toml")
    fisheye = CameraRig(
        [
            Camera(
                c.name,
                "fisheye",
                c.matrix,
                [0.01, -0.002, 0.0, 0.0],
                c.rotation,
                c.translation,
                c.image_size,
            )
            for c in rig.cameras
        ]
    )
    write_acinoset_json(fisheye, root / "scene.json")
    write_opencv_yaml(rig, root / "jarvis")
    csv = next((folder / "pose_2d").glob("cam1*.csv"))
    read_deeplabcut(csv).to_hdf(root / "cam1DLC.h5", key=DLC_HDF_KEY, mode="w")
    (root / "cheetah.toml").write_text(
        (resources.files("wildmotion.presets") / "cheetah.toml").read_text(encoding="utf-8"),
        encoding="utf-8",
    )
    return root


def _cameras(base: Path) -> list[str]:
    return json.loads((base / "trial" / "metadata.json").read_text())["cameras"]


def test_the_valid_files_load(base: Path) -> None:
    names = _cameras(base)
    trial = read_trial(base / "trial")
    assert not sane_trial(trial)
    for path in (base / "scene.json", base / "jarvis", base / "trial/calibration/calibration.toml"):
        assert not sane_rig(read_calibration(path, camera_names=names))
    assert not sane_pose(read_pose_file(base / "cam1DLC.h5"))
    assert not sane_skeleton(load_skeleton(base / "cheetah.toml"))


# ---------------------------------------------------------------------------------------------
# The targets
# ---------------------------------------------------------------------------------------------


def test_fuzz_deeplabcut_csv(base: Path, tmp_path: Path) -> None:
    original = next((base / "trial" / "pose_2d").glob("cam1*.csv")).read_bytes()
    path = tmp_path / "cam1DLC_fuzz.csv"
    mutations = text_mutations("csv")

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        data, done = mutate_text(original, rng, mutations)
        path.write_bytes(data)
        return lambda: read_pose_file(path), path, done

    fuzz("deeplabcut_csv", case, sane_pose)


def _mutate_table(df: pd.DataFrame, rng: Rng) -> tuple[Any, str]:
    """A DeepLabCut table with one structural or value mutation."""
    df = df.copy()
    n_rows, n_cols = df.shape
    row, col = int(rng.integers(0, n_rows)), int(rng.integers(0, n_cols))
    kind = int(rng.integers(0, 12))
    label = df.columns[col]
    if kind == 0:
        return df.drop(columns=[label]), f"drop column {label}"
    if kind == 1:
        names = [list(level) for level in df.columns.levels]
        level = int(rng.integers(0, len(names)))
        df.columns = df.columns.set_levels(
            [f"{v}_x" if i == 0 else v for i, v in enumerate(names[level])], level=level
        )
        return df, f"rename the first label of column level {level}"
    if kind == 2:
        df = df.astype(object)
        df.iat[row, col] = "abc"
        return df, f"cell ({row}, {label}) -> 'abc'"
    if kind == 3:
        value = float(rng.choice([np.nan, -np.inf, np.inf, -5.0, 1e308, 2.0, -1e-3]))
        df.iat[row, col] = value
        return df, f"cell ({row}, {label}) -> {value}"
    if kind == 4:
        coords = ["x", "y", "likelihood"][int(rng.integers(0, 3))]
        value = float(rng.choice([1.5, -0.5, np.nan, np.inf]))
        cols = [c for c in df.columns if c[-1] == coords]
        df[cols[int(rng.integers(0, len(cols)))]] = value
        return df, f"a {coords} column -> {value}"
    if kind == 5:
        index = df.index.to_numpy().copy()
        index[row] = index[(row + 1) % n_rows]
        df.index = index
        return df, f"duplicate frame number at row {row}"
    if kind == 6:
        df.index = df.index.to_numpy() + 0.5
        return df, "fractional frame numbers"
    if kind == 7:
        df.index = [f"f{i}" for i in range(n_rows)]
        return df, "string frame numbers"
    if kind == 8:
        return df.iloc[:0], "no rows"
    if kind == 9:
        return df.iloc[:, :0], "no columns"
    if kind == 10:
        return df.iloc[:, 0], "a Series"
    df.columns = pd.MultiIndex.from_tuples(
        [("extra", *c) for c in df.columns], names=["x", *df.columns.names]
    )
    return df, "an extra column level"


def test_fuzz_deeplabcut_h5(base: Path, tmp_path: Path) -> None:
    table = pd.read_hdf(base / "cam1DLC.h5", key=DLC_HDF_KEY)
    columns = pd.MultiIndex.from_tuples(
        [("scorer", *c) for c in table.columns], names=["scorer", "bodyparts", "coords"]
    )
    table = pd.DataFrame(table.to_numpy(), index=table.index, columns=columns)
    original = (base / "cam1DLC.h5").read_bytes()
    path = tmp_path / "cam1DLC_fuzz.h5"

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        if rng.random() < 0.3:
            data, done = mutate_text(original, rng, [flip_bytes, truncate])
            path.write_bytes(data)
        else:
            mutated, what = _mutate_table(table, rng)
            key = DLC_HDF_KEY if rng.random() < 0.8 else "other"
            path.unlink(missing_ok=True)
            with warnings.catch_warnings():  # (PyTables pickles the columns of text)
                warnings.simplefilter("ignore", pd.errors.PerformanceWarning)
                mutated.to_hdf(path, key=key, mode="w")
            if rng.random() < 0.1:
                table.to_hdf(path, key="second", mode="a")
                what += ", with a second key"
            done = [f"table: {what} (key {key!r})"]
        return lambda: read_pose_file(path), path, done

    fuzz("deeplabcut_h5", case, sane_pose)


def _sleap_file(base: Path, path: Path) -> None:
    import h5py

    table = read_deeplabcut(base / "cam1DLC.h5")
    nodes = list(dict.fromkeys(table.columns.get_level_values("bodyparts")))
    xy = table.to_numpy().reshape(len(table), len(nodes), 3)
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "analysis"
        f["tracks"] = np.transpose(xy[..., :2], (2, 1, 0))[None]
        f["point_scores"] = xy[..., 2].T[None]
        f["instance_scores"] = np.ones((1, len(table)))
        f["tracking_scores"] = np.ones((1, len(table)))
        f["track_occupancy"] = np.ones((len(table), 1), dtype=np.uint8)
        f["track_names"] = np.array([b"track_0"])
        f["node_names"] = np.array([n.encode() for n in nodes])
        f["edge_names"] = np.zeros((0,))
        f["edge_inds"] = np.zeros((0,))
        f["video_path"] = "cam1.mp4"
        f["video_ind"] = 0
        f["labels_path"] = ""
        f["provenance"] = "{}"


def test_fuzz_sleap_analysis(base: Path, tmp_path: Path) -> None:
    pytest.importorskip("sleap_io", reason="sleap-io (the 'sleap' extra) is not installed")
    import h5py

    source = tmp_path / "cam1.analysis_base.h5"
    _sleap_file(base, source)
    assert not sane_pose(read_pose_file(source))
    original = source.read_bytes()
    path = tmp_path / "cam1.analysis.h5"
    datasets = ["tracks", "point_scores", "track_occupancy", "node_names", "instance_scores"]

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        path.write_bytes(original)
        if rng.random() < 0.25:
            data, done = mutate_text(original, rng, [flip_bytes, truncate])
            path.write_bytes(data)
            return lambda: read_pose_file(path), path, done
        name = datasets[int(rng.integers(0, len(datasets)))]
        kind = int(rng.integers(0, 5))
        with h5py.File(path, "r+") as f:
            values = f[name][()]
            del f[name]
            if kind == 0:
                what = "removed"
            elif kind == 1:
                f[name] = values.reshape(-1)
                what = "flattened"
            elif kind == 2:
                f[name] = (
                    np.full(values.shape, b"x")
                    if values.dtype.kind != "S"
                    else np.ones(values.shape)
                )
                what = "retyped"
            elif kind == 3 and values.dtype.kind == "f":
                new = float(rng.choice([np.nan, -1.0, 2.0, np.inf, 1e308]))
                values.flat[int(rng.integers(0, values.size))] = new
                f[name] = values
                what = f"one value -> {new}"
            elif values.dtype.kind == "S":
                f[name] = np.concatenate([values[:1], values[:-1]])
                what = "first name repeated"
            else:
                f[name] = values[..., :1] if values.ndim > 1 else values[:1]
                what = "cut"
        return lambda: read_pose_file(path), path, [f"dataset {name}: {what}"]

    fuzz("sleap_analysis", case, sane_pose)


def _parsed_case(
    original: bytes,
    path: Path,
    syntax: str,
    parse: Callable[[str], Any],
    write: Callable[[Any], str],
    load: Callable[[], Any],
) -> Callable[[Rng], tuple[Callable[[], Any], Path, list[str]]]:
    """Cases mutating ``original`` as text (half of them) or as parsed data."""
    mutations = text_mutations(syntax)
    parsed = json.dumps(parse(original.decode("utf-8")))  # a copy of the tree to change

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        if rng.random() < 0.5:
            data, done = mutate_text(original, rng, mutations)
            path.write_bytes(data)
        else:
            tree = json.loads(parsed)
            done = [
                mutate_tree(tree, rng, allow_none=syntax != "toml")
                for _ in range(int(rng.integers(1, 3)))
            ]
            path.write_text(write(tree), encoding="utf-8")
        return load, path, done

    return case


def test_fuzz_anipose_toml(base: Path, tmp_path: Path) -> None:
    import tomllib

    names = _cameras(base)
    original = (base / "trial" / "calibration" / "calibration.toml").read_bytes()
    assert tomllib.loads(toml_text(tomllib.loads(original.decode()))) == tomllib.loads(
        original.decode()
    )
    path = tmp_path / "calibration.toml"
    case = _parsed_case(
        original,
        path,
        "toml",
        tomllib.loads,
        toml_text,
        lambda: read_calibration(path, camera_names=names),
    )
    fuzz("anipose_toml", case, sane_rig)


def test_fuzz_acinoset_json(base: Path, tmp_path: Path) -> None:
    names = _cameras(base)
    original = (base / "scene.json").read_bytes()
    path = tmp_path / "scene.json"
    case = _parsed_case(
        original,
        path,
        "json",
        json.loads,
        json_text,
        lambda: read_calibration(path, camera_names=names),
    )
    fuzz("acinoset_json", case, sane_rig)


def test_fuzz_jarvis_yaml(base: Path, tmp_path: Path) -> None:
    names = _cameras(base)
    folder = tmp_path / "jarvis"
    shutil.copytree(base / "jarvis", folder)
    originals = {p.name: p.read_bytes() for p in sorted(folder.iterdir())}
    mutations = text_mutations("yaml")

    def restore() -> None:
        for name, data in originals.items():
            (folder / name).write_bytes(data)

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        name = sorted(originals)[int(rng.integers(0, len(originals)))]
        if rng.random() < 0.03:
            (folder / name).unlink()
            done = [f"{name}: removed"]
        else:
            data, done = mutate_text(originals[name], rng, mutations)
            (folder / name).write_bytes(data)
            done = [f"{name}: {d}" for d in done]
        return lambda: read_calibration(folder, camera_names=names), folder, done

    fuzz("jarvis_yaml", case, sane_rig, restore)


def test_fuzz_model_file(base: Path, tmp_path: Path) -> None:
    import tomllib

    original = (base / "cheetah.toml").read_bytes()
    tree = tomllib.loads(original.decode())
    toml_path, yaml_path = tmp_path / "animal.toml", tmp_path / "animal.yaml"
    (tmp_path / "check.yaml").write_text(yaml_text(tree), encoding="utf-8")
    (tmp_path / "check.toml").write_text(toml_text(tree), encoding="utf-8")
    for check in ("check.yaml", "check.toml"):
        assert not sane_skeleton(load_skeleton(tmp_path / check))
    text_cases = _parsed_case(
        original, toml_path, "toml", tomllib.loads, toml_text, lambda: load_skeleton(toml_path)
    )
    yaml_original = _bytes(yaml_text(tree))
    yaml_cases = _parsed_case(
        yaml_original,
        yaml_path,
        "yaml",
        yaml.safe_load,
        yaml_text,
        lambda: load_skeleton(yaml_path),
    )

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        if rng.random() < 0.75:  # (YAML files parse 3 times slower)
            return text_cases(rng)
        load, path, done = yaml_cases(rng)
        return load, path, ["yaml", *done]

    fuzz("model", case, sane_skeleton)


def test_fuzz_trial_folder(base: Path, tmp_path: Path) -> None:
    import tomllib

    folder = tmp_path / "trial"
    shutil.copytree(base / "trial", folder)
    files = {
        "metadata": folder / "metadata.json",
        "pose": next((folder / "pose_2d").glob("cam2*.csv")),
        "calibration": folder / "calibration" / "calibration.toml",
    }
    originals = {k: p.read_bytes() for k, p in files.items()}
    load = lambda: read_trial(folder)  # noqa: E731
    cases = {
        "metadata": _parsed_case(
            originals["metadata"], files["metadata"], "json", json.loads, json_text, load
        ),
        "calibration": _parsed_case(
            originals["calibration"],
            files["calibration"],
            "toml",
            tomllib.loads,
            toml_text,
            load,
        ),
    }
    csv_mutations = text_mutations("csv")

    def restore() -> None:
        for key, path in files.items():
            path.write_bytes(originals[key])

    def case(rng: Rng) -> tuple[Callable[[], Any], Path, list[str]]:
        which = str(rng.choice(["metadata", "metadata", "pose", "calibration"]))
        if which == "pose":
            data, done = mutate_text(originals["pose"], rng, csv_mutations)
            files["pose"].write_bytes(data)
        else:
            _, _, done = cases[which](rng)
        return load, folder, [f"{files[which].name}: {d}" for d in done]

    fuzz("trial", case, sane_trial, restore)


#: Values each chosen metadata field is given in turn (after the random cases above).
EXTREMES: list[Any] = [1e308, 1e15, -1, 0.5, math.nan, "7", None, {}]


def test_trial_metadata_extremes(base: Path, tmp_path: Path) -> None:
    """Each number of metadata.json, one at a time, replaced by each of :data:`EXTREMES`."""
    folder = tmp_path / "trial"
    shutil.copytree(base / "trial", folder)
    meta_path = folder / "metadata.json"
    meta = json.loads(meta_path.read_text())
    foot = next(f for f, windows in meta["contacts"].items() if windows)
    fields: list[tuple[Any, ...]] = [
        ("fps",),
        ("start_frame",),
        ("end_frame",),
        ("n_frames",),
        ("cam_sync", 1, "frame_offset"),
        ("ground_plane_height_m",),
        ("body_mass_kg",),
        ("contacts", foot, 0, "start"),
        ("contacts", foot, 0, "end"),
        ("calibration_units",),
    ]
    failures = []
    for field in fields:
        for value in EXTREMES:
            tree = json.loads(json.dumps(meta))
            _parent(tree, field)[field[-1]] = value
            meta_path.write_text(json_text(tree), encoding="utf-8")
            bad = outcome(lambda: read_trial(folder), folder, sane_trial)
            if bad is not None:
                failures.append(f"{_where(field)} = {value!r}: {bad}")
    assert not failures, "\n".join(failures)


# ---------------------------------------------------------------------------------------------
# What the fuzzing found, one case each
# ---------------------------------------------------------------------------------------------


def _refused(load: Callable[[], Any], named: Path, *words: str) -> str:
    with pytest.raises(WildmotionError) as err:
        load()
    message = str(err.value)
    assert str(named) in message
    for word in words:
        assert word in message
    return message


def test_found_a_damaged_hdf5_name_is_refused_not_a_crash(base: Path, tmp_path: Path) -> None:
    """PyTables used to crash the interpreter on an attribute name that is not UTF-8."""
    data = bytearray((base / "cam1DLC.h5").read_bytes())
    at = data.find(b"pandas_type")
    assert at > 0
    data[at + 2] = 0xFF
    path = tmp_path / "cam1DLC.h5"
    path.write_bytes(bytes(data))
    _refused(lambda: read_pose_file(path), path, "not UTF-8")


@pytest.mark.parametrize("value", ["-0.25", "1.5", "inf"])
def test_found_a_likelihood_outside_0_1(base: Path, tmp_path: Path, value: str) -> None:
    lines = next((base / "trial" / "pose_2d").glob("cam1*.csv")).read_text().splitlines()
    row = lines[5].split(",")
    row[3] = value  # the first body part's likelihood, frame 1
    lines[5] = ",".join(row)
    path = tmp_path / "cam1DLC.csv"
    path.write_text("\n".join(lines) + "\n")
    _refused(lambda: read_pose_file(path), path, "'likelihood'", "[0, 1]", value)


def test_found_a_huge_frame_number(base: Path, tmp_path: Path) -> None:
    """A frame number of 1e308 used to load as -9223372036854775808."""
    lines = next((base / "trial" / "pose_2d").glob("cam1*.csv")).read_text().splitlines()
    lines[4] = "1e308" + lines[4][lines[4].index(",") :]
    path = tmp_path / "cam1DLC.csv"
    path.write_text("\n".join(lines) + "\n")
    _refused(lambda: read_pose_file(path), path, "integer frame numbers")


def test_found_sleap_scores(base: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """Scores above 1 (confidence-map peaks) are taken as 1; a negative score is refused."""
    pytest.importorskip("sleap_io", reason="sleap-io (the 'sleap' extra) is not installed")
    import h5py

    path = tmp_path / "cam1.analysis.h5"
    _sleap_file(base, path)
    with h5py.File(path, "r+") as f:
        scores = f["point_scores"][()]
        scores[0, 0, 2] = 1.25
        f["point_scores"][...] = scores
    with caplog.at_level("WARNING"):
        table = read_pose_file(path)
    assert table[("nose", "likelihood")].max() == 1.0
    assert "1 point scores above 1 (up to 1.25) taken as 1" in caplog.text
    with h5py.File(path, "r+") as f:
        scores[0, 0, 2] = -0.5
        f["point_scores"][...] = scores
    _refused(lambda: read_pose_file(path), path, "score", "-0.5")


def test_found_a_huge_rotation_vector(base: Path, tmp_path: Path) -> None:
    """A Rodrigues vector of 1e308 used to load as a NaN rotation."""
    text = (base / "trial" / "calibration" / "calibration.toml").read_text()
    start = text.index("rotation = [") + len("rotation = [")
    path = tmp_path / "calibration.toml"
    path.write_text(text[:start] + "1e308, " + text[text.index(",", start) + 2 :])
    _refused(lambda: read_calibration(path), path, "[cam_0].rotation", "Rodrigues")


def test_found_units_that_overflow(base: Path, tmp_path: Path) -> None:
    path = base / "trial" / "calibration" / "calibration.toml"
    _refused(lambda: read_calibration(path, units=1e308), path, "translation", "not a finite")


def test_found_a_yaml_field_name_not_utf8(base: Path, tmp_path: Path) -> None:
    folder = tmp_path / "jarvis"
    shutil.copytree(base / "jarvis", folder)
    path = folder / "cam2.yaml"
    path.write_bytes(path.read_bytes().replace(b"image_width", b"image\xafwidth"))
    _refused(lambda: read_calibration(folder), path, "not UTF-8")


@pytest.mark.parametrize(
    ("where", "value", "words"),
    [
        (("links", 7, "joint", "type"), {}, ["links[7] (HFL)", "joint type"]),
        (("links", 5, "joint", "motion_sd", 0), "abc", ["links[5] (UFL)", "motion_sd[0]"]),
        (("links", 1, "joint", "limits", 2), [1], ["links[1] (bodyF)", "[lower, upper]"]),
        (("links", 1, "joint", "limits", 2, 1), "pi/abc", ["limits[2][1]", "unsupported"]),
        (("links", 1, "joint", "limits", 2, 1), "pi/0", ["limits[2][1]", "divides by zero"]),
        (("links", 14, "joint", "axes"), 0, ["links[14]", "joint axes", "expected a list"]),
        (("links", 15, "alignment"), ["+x"], ["links[15]", "alignment"]),
        (("links", 7), 1e308, ["links[7]", "expected a table"]),
        (("links",), [], ["links", "at least one"]),
        (("markers", 12, "offset", 0), {}, ["marker", "offset[0]", "expected a number"]),
        (("markers", 12, "offset", 0), "-inf", ["marker", "offset[0]", "finite"]),
        (("markers", 12, "offset", 0), "1/(length-length)", ["offset[0]", "divides by zero"]),
        (("subjects", "jules", "UF*"), [0.24, 0.2], ["subjects.jules.UF*", "[length m"]),
        (("subjects", "jules", "bodyF"), 1e308, ["subjects.jules.bodyF", "expected a list"]),
        (("subjects", "jules", "UF*", 1), 1e308, ["jules", "total mass"]),
        (("display", "joint_panels", 1), "", ["joint_panels[1]", "expected a table"]),
        (("display", "segments", 0), 7, ["display.segments", "two names"]),
        (("evaluation", "pck_head_markers"), 1e308, ["pck_head_markers", "expected a list"]),
        (("model",), [[0.0, 1.0], "x"], ["model", "expected a table"]),
        (("model", "default_subject"), "zorro", ["default_subject 'zorro'"]),
        (("kinetics", "stance_time_s", 0, 0), math.nan, ["stance_time_s", "finite"]),
    ],
)
def test_found_model_fields(
    base: Path, tmp_path: Path, where: tuple[Any, ...], value: Any, words: list[str]
) -> None:
    import tomllib

    tree = tomllib.loads((base / "cheetah.toml").read_text())
    _parent(tree, where)[where[-1]] = value
    path = tmp_path / "animal.yaml"
    path.write_text(yaml_text(tree))
    _refused(lambda: load_skeleton(path), path, *words)


def test_found_a_yaml_model_that_is_not_a_table(tmp_path: Path) -> None:
    path = tmp_path / "animal.yaml"
    path.write_text("links\n")
    _refused(lambda: load_skeleton(path), path, "top level", "expected a table")


def test_found_duplicated_model_names(base: Path, tmp_path: Path) -> None:
    import tomllib

    tree = tomllib.loads((base / "cheetah.toml").read_text())
    tree["markers"].insert(3, dict(tree["markers"][3]))
    path = tmp_path / "animal.toml"
    path.write_text(toml_text(tree))
    _refused(lambda: load_skeleton(path), path, "marker names must be unique")
    tree = tomllib.loads((base / "cheetah.toml").read_text())
    del tree["links"][3]["attach"]
    path.write_text(toml_text(tree))
    _refused(lambda: load_skeleton(path), path, "links[3] (tail0)", "'attach'")


@pytest.mark.parametrize(
    ("where", "value", "words"),
    [
        (("end_frame",), 1e308, ["'end_frame'", "2**53"]),
        (("cam_sync", 1, "frame_offset"), 1e20, ["'cam_sync[1].frame_offset'", "2**53"]),
        (("cam_sync", 1, "cam"), ["cam2"], ["'cam_sync[1].cam'", "unknown camera"]),
        (("calibration_units",), 1e308, ["calibration.toml", "not a finite"]),
    ],
)
def test_found_trial_metadata(
    base: Path, tmp_path: Path, where: tuple[Any, ...], value: Any, words: list[str]
) -> None:
    folder = tmp_path / "trial"
    shutil.copytree(base / "trial", folder)
    meta = json.loads((folder / "metadata.json").read_text())
    _parent(meta, where)[where[-1]] = value
    (folder / "metadata.json").write_text(json_text(meta))
    _refused(lambda: read_trial(folder), folder, *words)


def test_found_a_trial_of_a_billion_frames(base: Path, tmp_path: Path) -> None:
    """end_frame 1e15 without n_frames used to raise a raw MemoryError (7 PiB of frames)."""
    folder = tmp_path / "trial"
    shutil.copytree(base / "trial", folder)
    meta = json.loads((folder / "metadata.json").read_text())
    del meta["n_frames"]
    meta["end_frame"] = 10**15
    (folder / "metadata.json").write_text(json_text(meta))
    _refused(lambda: read_trial(folder), folder / "metadata.json", "span", "at most 1000000")


@pytest.mark.parametrize("cols", ["", "   cols: abc\n", "   cols: 2\n"])
def test_found_an_opencv_matrix_of_the_wrong_size(base: Path, tmp_path: Path, cols: str) -> None:
    """FileNode.mat() used to write 9 values into a smaller matrix: a heap corruption."""
    folder = tmp_path / "jarvis"
    shutil.copytree(base / "jarvis", folder)
    path = folder / "cam1.yaml"
    path.write_text(path.read_text().replace("   cols: 3\n", cols, 1))
    _refused(lambda: read_calibration(folder), path, "'intrinsicMatrix'", "!!opencv-matrix")

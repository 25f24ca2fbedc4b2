"""A body model built from the animal's own recording: ``wildmotion model init``.

A template (a model file: ``cheetah``, ``quadruped``, ``human`` or any other TOML model file)
gives the body plan: links, joints and their limits, markers, feet, and the shares of the body
mass and the radius fractions of its links (its ``[template]`` section, with their published
source; without one, those of its default subject). :func:`init_model` matches the
recording's keypoint names to the template's markers (by name, by the markers' ``aliases``, or
by the user's map), triangulates the trials, fits the links' lengths to the 3D keypoints
(:func:`wildmotion.estimation.scaling.fit_segment_lengths`: left and right equal) and gives
the links their masses (the shares of the total mass) and radii (the fractions of their
lengths). :func:`write_model` writes the result as the template's own commented file, with
the recording's keypoint names as marker names and one new subject, ready to edit.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from wildmotion.errors import ModelError, TrialError
from wildmotion.estimation.fte import FteOptions, fit_fte
from wildmotion.estimation.initialise import triangulate
from wildmotion.estimation.scaling import (
    LengthFit,
    TrialData,
    fit_segment_lengths,
    initial_scale,
)
from wildmotion.io.files import atomic_write, check_output_file
from wildmotion.io.skeleton import skeleton_from_dict
from wildmotion.io.trial import read_trial
from wildmotion.model.skeleton import SegmentParameters, Skeleton
from wildmotion.model.template import KeypointMatch, match_keypoints, template_segment_of
from wildmotion.model.trial import Trial

#: Likelihood above which a detection is used for the triangulation (DeepLabCut's default).
LIKELIHOOD_THRESHOLD = 0.5


@dataclass(frozen=True)
class LengthRow:
    """One measured length (a link, or a mirror pair of links) of :class:`ModelInit`.

    Attributes
    ----------
    links : tuple of str
        The link, or the left and right links that share the length.
    template_m : float
        The template's length (its default subject's), m.
    length_m : float
        The length of the new model (m).
    frame_median_m, spread_m : float
        Median and robust spread (1.4826 MAD) of the frames' own best lengths (m); NaN where
        no frame measures it.
    n_frames : int
        Frames that measure it.
    measured : bool
        False where no marker measures the link: it keeps the template's proportion.
    """

    links: tuple[str, ...]
    template_m: float
    length_m: float
    frame_median_m: float
    spread_m: float
    n_frames: int
    measured: bool


@dataclass
class ModelInit:
    """A model made from a template and recordings (:func:`init_model`).

    Attributes
    ----------
    skeleton : Skeleton
        The new model (its markers named as the recording's keypoints, its default subject the
        measured one).
    text : str
        The model file (TOML, the template's comments kept), as :func:`write_model` writes it.
    subject : str
        The new subject's name.
    rows : list of LengthRow
        Each length and how well the recording determines it.
    match : KeypointMatch
        How the keypoints were matched to the template's markers.
    mass_kg : float
        Total body mass (kg).
    mass_source : str
        Where the mass comes from (``--mass``, the trials' metadata, or the template scaled).
    fit : LengthFit
        The length fit (residual, frames, iterations).
    trials : list of str
        The trials measured.
    """

    skeleton: Skeleton
    text: str
    subject: str
    rows: list[LengthRow]
    match: KeypointMatch
    mass_kg: float
    mass_source: str
    fit: LengthFit
    trials: list[str]


def template_text(template: str | Path) -> tuple[str, str]:
    """The TOML text of a template (preset name or ``.toml`` file) and its source label.

    Raises
    ------
    ModelError
        If the template is unknown, not TOML, or cannot be read.
    """
    path = Path(template)
    if path.suffix.lower() in (".yaml", ".yml"):
        raise ModelError(
            f"{path}: model init needs a TOML template (it writes the template's own TOML "
            "text); convert the YAML model to TOML"
        )
    if path.suffix.lower() == ".toml":
        if not path.is_file():
            raise ModelError(f"{path}: template file not found")
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except (OSError, UnicodeDecodeError) as err:
            raise ModelError(f"{path}: cannot read the template ({err})") from None
    preset = resources.files("wildmotion.presets") / f"{template}.toml"
    if not preset.is_file():
        names = sorted(  # the presets that are body models (other preset files are not)
            Path(p.name).stem
            for p in resources.files("wildmotion.presets").iterdir()
            if p.name.endswith(".toml") and "[[links]]" in p.read_text(encoding="utf-8")
        )
        raise ModelError(
            f"unknown template {str(template)!r}; expected one of {names} or a .toml model file"
        )
    return preset.read_text(encoding="utf-8"), f"preset {template}"


def read_marker_map(value: str | Path | dict[str, str] | None) -> dict[str, str]:
    """A keypoint -> template marker map, from text, a file or a dict.

    The text is ``"KP=MARKER,KP=MARKER"``; a ``.toml``, ``.json`` or ``.yaml`` file holds a
    table of ``KP = "MARKER"`` pairs.

    Raises
    ------
    ModelError
        If the text or the file is not such a map.
    """
    if value is None:
        return {}
    if isinstance(value, dict):
        raw: Any = value
        where = "--markers"
    else:
        path = Path(value)
        where = str(path)
        if path.suffix.lower() in (".toml", ".json", ".yaml", ".yml") and path.is_file():
            text = path.read_text(encoding="utf-8")
            try:
                raw = (
                    tomllib.loads(text)
                    if path.suffix.lower() == ".toml"
                    else json.loads(text)
                    if path.suffix.lower() == ".json"
                    else yaml.safe_load(text)
                )
            except (tomllib.TOMLDecodeError, json.JSONDecodeError, yaml.YAMLError) as err:
                raise ModelError(f"{path}: cannot parse the marker map: {err}") from None
        else:
            where = "--markers"
            raw = {}
            for item in str(value).split(","):
                kp, sep, marker = item.partition("=")
                if not sep or not kp.strip() or not marker.strip():
                    raise ModelError(
                        f"--markers: expected KEYPOINT=MARKER pairs separated by commas (or a "
                        f".toml/.json/.yaml file of them), got {item!r}"
                    )
                raw[kp.strip()] = marker.strip()
    if not isinstance(raw, dict) or not all(
        isinstance(k, str) and isinstance(v, str) and k and v for k, v in raw.items()
    ):
        raise ModelError(f'{where}: expected a table of keypoint = "template marker" names')
    return dict(raw)


def _renamed_data(data: dict[str, Any], renames: dict[str, str], keep: set[str]) -> dict[str, Any]:
    """The template's parsed file with its markers renamed and reduced to ``keep``."""
    out = dict(data)
    out["markers"] = [
        dict(m, name=renames[m["name"]]) for m in data.get("markers", []) if m["name"] in keep
    ]
    display = dict(data.get("display", {}))
    if "segments" in display:
        display["segments"] = _segments(display["segments"], renames, keep)
    out["display"] = display
    evaluation = dict(data.get("evaluation", {}))
    if "pck_head_markers" in evaluation:
        head = _pck(evaluation["pck_head_markers"], renames, keep)
        if head:
            evaluation["pck_head_markers"] = head
        else:
            evaluation.pop("pck_head_markers")
    out["evaluation"] = evaluation
    return out


def _segments(segments: list, renames: dict[str, str], keep: set[str]) -> list[list[str]]:
    return [[renames[a], renames[b]] for a, b in segments if a in keep and b in keep]


def _pck(head: list, renames: dict[str, str], keep: set[str]) -> list[str]:
    # the nose and at least one eye; else no PCK head size
    if not head or head[0] not in keep:
        return []
    kept = [renames[m] for m in head if m in keep]
    return kept if len(kept) >= 2 else []


def _trial_keypoints(path: Path) -> list[str]:
    """The keypoint names of a trial's pose files (the first camera's)."""
    return list(read_trial(path).keypoint_names)


def init_model(
    template: str | Path,
    trials: list[str | Path],
    mass: float | None = None,
    markers: str | Path | dict[str, str] | None = None,
    static: str | Path | None = None,
    subject: str | None = None,
    likelihood_threshold: float = LIKELIHOOD_THRESHOLD,
) -> ModelInit:
    """Make a body model from a template and the animal's own recordings.

    Parameters
    ----------
    template : str or pathlib.Path
        A preset (``"cheetah"``, ``"quadruped"``, ``"human"``) or a TOML model file.
    trials : list of str or pathlib.Path
        Trial folders of the animal (their pose files' keypoints are matched to the template's
        markers; their triangulated keypoints measure the lengths, unless ``static``).
    mass : float, optional
        Total body mass (kg); default the trials' ``body_mass_kg`` (their median), else the
        template's typical mass scaled by the cube of the measured size.
    markers : str, pathlib.Path or dict, optional
        Keypoint -> template marker names (see :func:`read_marker_map`), before the names and
        aliases.
    static : str or pathlib.Path, optional
        A static trial (the animal standing still): the lengths are measured on it alone.
    subject : str, optional
        The new subject's name; default the trials' subject where they share one, else
        ``"measured"``.
    likelihood_threshold : float
        Detections above it are triangulated.

    Returns
    -------
    ModelInit
        The model, its file text, and how well each length is determined.

    Raises
    ------
    ModelError
        If the template is unknown or malformed, or no keypoint matches its markers.
    TrialError
        If a trial cannot be read.
    ValueError
        If no trial is given, the mass is not positive, or no frame can be triangulated.
    """
    paths = [Path(t) for t in trials]
    if static is not None:
        paths_fit = [Path(static)]
    else:
        paths_fit = paths
    if not paths and static is None:
        raise ValueError("model init needs at least one trial (--from) or a static trial")
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be a number of kg > 0, got {mass}")
    text, source = template_text(template)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ModelError(f"{source}: malformed model file: {err}") from None
    base_model = skeleton_from_dict(data, source)
    all_paths = paths + ([Path(static)] if static is not None else [])
    keypoints = _trial_keypoints(all_paths[0])
    for other in all_paths[1:]:
        names = _trial_keypoints(other)
        if set(names) != set(keypoints):
            raise TrialError(
                f"{other}: its pose files have keypoints {names}, those of {all_paths[0]} "
                f"are {keypoints}; expected trials of one keypoint set"
            )
    aliases = {m.name: m.aliases for m in base_model.markers}
    match = match_keypoints(
        base_model.marker_names, aliases, keypoints, read_marker_map(markers), source
    )
    renames = match.markers
    working = skeleton_from_dict(_renamed_data(data, renames, set(renames)), source)
    loaded = [_load(p, working) for p in all_paths]
    fit_trials = [t for t, p in zip(loaded, all_paths, strict=True) if p in paths_fit]
    base = working.parameters("default")
    info = working.template
    names = working.link_names
    mass_share, radius_fraction = _fractions(working)
    fit, scale = _measure(working, base, radius_fraction, fit_trials, likelihood_threshold)
    total_mass, mass_source = _total_mass(mass, loaded, info, base, scale)
    subject = subject or _subject_name(loaded)
    rows = [
        LengthRow(
            links=tuple(names[i] for i in group),
            template_m=float(base.length[group[0]]),
            length_m=float(fit.length[group[0]]),
            frame_median_m=float(fit.frame_median[g]),
            spread_m=float(fit.spread[g]),
            n_frames=int(fit.n_frames[g]),
            measured=bool(fit.measured[g]),
        )
        for g, group in enumerate(fit.groups)
    ]
    dims = {
        n: (
            float(fit.length[i]),
            float(mass_share[i] * total_mass),
            float(radius_fraction[i] * fit.length[i]),
        )
        for i, n in enumerate(names)
    }
    header = _subject_header(
        subject,
        source,
        [str(p) for p in paths_fit],
        rows,
        fit,
        total_mass,
        mass_source,
        static is not None,
    )
    new_text = render_model_text(text, renames, subject, dims, header)
    try:
        skeleton = skeleton_from_dict(tomllib.loads(new_text), f"model made from {source}")
    except (tomllib.TOMLDecodeError, ModelError) as err:  # a template this writer cannot edit
        raise ModelError(f"{source}: the model made from it does not load: {err}") from None
    return ModelInit(
        skeleton,
        new_text,
        subject,
        rows,
        match,
        total_mass,
        mass_source,
        fit,
        [str(p) for p in paths_fit],
    )


def _fractions(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Each link's mass over the total and radius over its length (template, else default)."""
    base = skeleton.parameters("default")
    info = skeleton.template
    segs = [template_segment_of(info.segments, n) if info else None for n in skeleton.link_names]
    if all(s is not None for s in segs):
        mass_share = np.array([s.mass_fraction for s in segs])  # type: ignore[union-attr]
        radius_fraction = np.array([s.radius_fraction for s in segs])  # type: ignore[union-attr]
        return mass_share, radius_fraction
    return base.mass / base.total_mass, base.radius / base.length


def measure_lengths(trial: Trial, likelihood_threshold: float = 0.5) -> LengthFit:
    """The links' lengths fitted to one trial's detections, with the trial's own body model.

    As :func:`init_model` measures them (the model's default subject scaled as a whole to the
    triangulated keypoints, the FTE with those lengths, then the lengths and every frame's
    pose together), for a trial already read: for example one with a camera left out
    (:func:`wildmotion.left_out.without_cameras`), so that the lengths owe nothing to it.

    Parameters
    ----------
    trial : Trial
        A trial read by :func:`wildmotion.load_trial`; its model's markers are its keypoints.
    likelihood_threshold : float
        Detections above it are used.

    Returns
    -------
    LengthFit
        ``.length`` ``(n_links,)`` in m, in the model's link order, and how well each is
        determined.
    """
    skeleton = trial.body_model()
    _, radius_fraction = _fractions(skeleton)
    base = skeleton.parameters("default")
    return _measure(skeleton, base, radius_fraction, [trial], likelihood_threshold)[0]


def _measure(
    skeleton: Skeleton,
    base: SegmentParameters,
    radius_fraction: np.ndarray,
    trials: list,
    threshold: float,
) -> tuple[LengthFit, float]:
    """The length fit and the overall scale from the template's lengths.

    The template is scaled as a whole to the triangulated keypoints
    (:func:`~wildmotion.estimation.scaling.initial_scale`), each trial fitted with those
    lengths (the kinematic FTE), then the lengths and poses together from there.
    """
    options = FteOptions(likelihood_threshold=threshold)
    points = [
        triangulate(t.rig, t.keypoints.to_numpy(), t.likelihood.to_numpy(), threshold)
        for t in trials
    ]
    scale = initial_scale(skeleton, base, points)
    length = base.length * scale
    params = SegmentParameters(base.subject, length, base.mass, radius_fraction * length)
    data = [
        TrialData(
            t.rig,
            t.keypoints.to_numpy(),
            t.likelihood.to_numpy(),
            t.fps,
            fit_fte(
                skeleton,
                params,
                t.rig,
                t.keypoints.to_numpy(),
                t.likelihood.to_numpy(),
                t.fps,
                options,
            ).q,
        )
        for t in trials
    ]
    fit = fit_segment_lengths(skeleton, params, radius_fraction, data, options)
    return fit, float(np.exp(np.median(np.log(fit.length / base.length))))


def _load(path: Path, skeleton: Skeleton):
    from wildmotion.api import load_trial

    return load_trial(path, model=skeleton)


def _total_mass(mass, trials, info, base, scale) -> tuple[float, str]:
    if mass is not None:
        return float(mass), "given (--mass)"
    known = [t.body_mass_kg for t in trials if t.body_mass_kg]
    if known:
        return float(np.median(known)), "the trials' metadata (body_mass_kg)"
    typical = info.mass_kg if info is not None and info.mass_kg else base.total_mass
    return float(typical * scale**3), (
        f"the template's {typical:g} kg scaled by the measured size cubed ({scale:.3f}^3); "
        "give --mass"
    )


def _subject_name(trials) -> str:
    names = {t.subject for t in trials}
    return names.pop() if len(names) == 1 else "measured"


def _subject_header(subject, source, trials, rows, fit, mass, mass_source, static) -> list[str]:
    lines = [
        f"# Subject {subject!r}, measured by `wildmotion model init` from {source} on "
        f"{'the static trial' if static else 'the trials'} {', '.join(trials)}:",
        f"# {fit.frames_used} frames, median reprojection residual {fit.residual_px:.2f} px; "
        f"total mass {mass:.3f} kg from {mass_source}.",
        "# [length m, mass kg, radius m] per link. How well each length is determined: the",
        "# frames' own best lengths (median, robust spread = 1.4826 MAD, frames that see it);",
        "# 'template' where no marker measures it (it keeps the template's proportion).",
    ]
    for row in rows:
        what = (
            f"median {row.frame_median_m:.3f}, spread {1000 * row.spread_m:.1f} mm, "
            f"{row.n_frames} frames"
            if row.measured
            else "template"
        )
        lines.append(f"#   {'/'.join(row.links)}: {row.length_m:.3f} m ({what})")
    return lines


_HEADER = re.compile(r"^\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")


def _blocks(text: str) -> list[tuple[str | None, list[str], list[str]]]:
    """``(table name, leading comment lines, lines)`` of each table of a TOML text."""
    lines = text.splitlines()
    heads = [i for i, line in enumerate(lines) if _HEADER.match(line)]
    starts = []
    for i in heads:
        j = i
        while j > 0 and lines[j - 1].startswith("#"):
            j -= 1
        starts.append((j, i))
    out: list[tuple[str | None, list[str], list[str]]] = []
    first = starts[0][0] if starts else len(lines)
    out.append((None, [], lines[:first]))
    for k, (lead_start, head) in enumerate(starts):
        end = starts[k + 1][0] if k + 1 < len(starts) else len(lines)
        match = _HEADER.match(lines[head])
        name = match.group(1) if match else None
        out.append((name, lines[lead_start:head], lines[head:end]))
    return out


def _toml_string(value: str) -> str:
    return json.dumps(value)


def _key(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else _toml_string(name)


def _replace_line(lines: list[str], key: str, value: str) -> list[str]:
    """Replace the ``key = ...`` line (the first), keeping a trailing comment."""
    pattern = re.compile(rf"^{re.escape(key)}\s*=")
    for i, line in enumerate(lines):
        if pattern.match(line):
            comment = re.search(r"\s+#.*$", line.split("=", 1)[1])
            tail = comment.group(0) if comment and '"' not in comment.group(0) else ""
            lines = [*lines[:i], f"{key} = {value}{tail}", *lines[i + 1 :]]
            return lines
    return lines


def _replace_array(lines: list[str], key: str, items: list[list[str]]) -> list[str]:
    """Replace a (possibly multi-line) ``key = [...]`` array of name pairs."""
    pattern = re.compile(rf"^{re.escape(key)}\s*=")
    for i, line in enumerate(lines):
        if pattern.match(line):
            end = i
            if line.rstrip().endswith("[") or line.count("[") > line.count("]"):
                end = next(k for k in range(i, len(lines)) if lines[k].startswith("]"))
            body = (
                [f"{key} = ["]
                + [f"  [{_toml_string(a)}, {_toml_string(b)}]," for a, b in items]
                + ["]"]
            )
            return [*lines[:i], *body, *lines[end + 1 :]]
    return lines


def render_model_text(
    text: str,
    renames: dict[str, str],
    subject: str,
    dims: dict[str, tuple[float, float, float]],
    header: list[str],
) -> str:
    """The template's TOML text as the new model's: markers renamed and reduced, one subject.

    Parameters
    ----------
    text : str
        The template's file.
    renames : dict of str to str
        Template marker -> the new marker name (markers not in it are left out).
    subject : str
        The new subject, made the default (and the synthetic gait's).
    dims : dict of str to (float, float, float)
        ``[length m, mass kg, radius m]`` of each link.
    header : list of str
        Comment lines written above the subject's table.

    Returns
    -------
    str
        The model file.
    """
    keep = set(renames)
    out: list[str] = []
    for name, lead, lines in _blocks(text):
        if name is not None and name.startswith("subjects."):
            continue  # the template's subjects give way to the measured one
        if name == "markers":
            marker = tomllib.loads("\n".join(lines))["markers"][0]["name"]
            if marker not in keep:
                out += lead
                continue
            if renames[marker] != marker:
                lines = _replace_line(
                    lines, "name", f"{_toml_string(renames[marker])}  # the template's {marker!r}"
                )
        elif name == "model":
            lines = _replace_line(lines, "default_subject", _toml_string(subject))
            if not any(line.startswith("default_subject") for line in lines):
                lines = [lines[0], f"default_subject = {_toml_string(subject)}", *lines[1:]]
        elif name == "display":
            data = tomllib.loads("\n".join(lines)).get("display", {})
            if "segments" in data:
                lines = _replace_array(
                    lines, "segments", _segments(data["segments"], renames, keep)
                )
        elif name == "evaluation":
            data = tomllib.loads("\n".join(lines)).get("evaluation", {})
            if "pck_head_markers" in data:
                head = _pck(data["pck_head_markers"], renames, keep)
                if head:
                    lines = _replace_line(
                        lines, "pck_head_markers", "[" + ", ".join(map(_toml_string, head)) + "]"
                    )
                else:
                    lines = [ln for ln in lines if not ln.startswith("pck_head_markers")]
        elif name == "synthetic.gallop":
            lines = _replace_line(lines, "subject", _toml_string(subject))
        out += lead + lines
    while out and not out[-1].strip():
        out.pop()
    out += ["", *header, f"[subjects.{_key(subject)}]"]
    out += [f"{_key(n)} = [{v[0]:.4f}, {v[1]:.4f}, {v[2]:.4f}]" for n, v in dims.items()]
    return "\n".join(out) + "\n"


def write_model(made: ModelInit, path: str | Path, overwrite: bool = False) -> Path:
    """Write the model file of :func:`init_model` (atomically).

    Raises
    ------
    OutputError
        If ``path`` is a folder, or exists and not ``overwrite``, or cannot be written.
    """
    path = Path(path)
    check_output_file(path, overwrite)
    atomic_write(path, lambda tmp: tmp.write_text(made.text, encoding="utf-8"))
    return path

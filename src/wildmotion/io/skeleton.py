"""Body-model description: links, joints, markers and feet, loaded from TOML or YAML.

A model file describes the topology once and per-subject segment dimensions, so that a new
animal needs a file, not code. See ``presets/cheetah.toml`` for the format.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from wildmotion.errors import ModelError
from wildmotion.model.skeleton import (
    _N_AXES,
    AXES,
    LIMBS,
    ROLES,
    Anchor,
    Attachment,
    Foot,
    Joint,
    JointPanel,
    KineticsRegressions,
    Link,
    Marker,
    Skeleton,
    SpeedLine,
    evaluate_expression,
)


def _alignment(text: str, where: str) -> tuple[float, float, float]:
    if len(text) != 2 or text[0] not in "+-" or text[1] not in AXES:
        raise ModelError(f"{where}: alignment {text!r} must be one of +x, -x, +y, -y, +z, -z")
    vec = [0.0, 0.0, 0.0]
    vec[AXES[text[1]]] = 1.0 if text[0] == "+" else -1.0
    return (vec[0], vec[1], vec[2])


def _parse_joint(raw: dict[str, Any], where: str) -> Joint:
    jtype = raw.get("type")
    if jtype not in _N_AXES:
        raise ModelError(f"{where}: joint type {jtype!r} must be one of {list(_N_AXES)}")
    axes = tuple(raw.get("axes", ["z", "y", "x"] if jtype in ("free", "ball") else []))
    if len(axes) != _N_AXES[jtype] or any(a not in AXES for a in axes):
        raise ModelError(f"{where}: a {jtype} joint needs {_N_AXES[jtype]} axes from x, y, z")
    n = len(axes) + (3 if jtype == "free" else 0)
    limits = raw.get("limits", [["-inf", "inf"]] * len(axes))
    if len(limits) != len(axes):
        raise ModelError(f"{where}: joint limits need one [lower, upper] per axis ({len(axes)})")
    bounds = [(-math.inf, math.inf)] * (n - len(axes)) + [
        (evaluate_expression(lo, {}), evaluate_expression(hi, {})) for lo, hi in limits
    ]
    sd = [float(v) for v in raw.get("motion_sd", [0.0] * n)]
    pose_sd = [float(v) for v in raw.get("pose_sd", [0.0] * n)]
    if len(sd) != n or len(pose_sd) != n:
        raise ModelError(f"{where}: motion_sd and pose_sd need {n} values each")
    return Joint(
        name=str(raw.get("name", where)),
        type=jtype,
        axes=axes,
        lower=tuple(b[0] for b in bounds),
        upper=tuple(b[1] for b in bounds),
        motion_sd=tuple(sd),
        pose_sd=tuple(pose_sd),
    )


def _offset(raw: Any, where: str) -> tuple[Any, Any, Any]:
    off = raw if raw is not None else [0.0, 0.0, 0.0]
    if len(off) != 3:
        raise ModelError(f"{where}: offset must have 3 entries")
    return tuple(o if isinstance(o, str) else float(o) for o in off)  # type: ignore[return-value]


def _anchor(raw: Any, where: str) -> Anchor:
    if raw not in ("top", "com", "bottom"):
        raise ModelError(f"{where}: anchor {raw!r} must be 'top', 'com' or 'bottom'")
    return raw


def skeleton_from_dict(data: dict[str, Any], source: str = "<dict>") -> Skeleton:
    """Build a :class:`Skeleton` from the parsed contents of a model file."""
    try:
        model = data.get("model", {})
        links = []
        for i, raw in enumerate(data["links"]):
            where = f"{source}: links[{i}] ({raw.get('name', '?')})"
            attach = raw.get("attach")
            links.append(
                Link(
                    name=str(raw["name"]),
                    parent=raw.get("parent"),
                    alignment=_alignment(raw.get("alignment", "-z"), where),
                    joint=_parse_joint(raw["joint"], where),
                    attach=None
                    if attach is None
                    else Attachment(
                        _anchor(attach.get("anchor", "bottom"), where),
                        _offset(attach.get("offset"), where),
                    ),
                )
            )
        markers = [
            Marker(
                name=str(m["name"]),
                link=str(m["link"]),
                anchor=_anchor(m.get("anchor", "com"), f"{source}: marker {m['name']}"),
                offset=_offset(m.get("offset"), f"{source}: marker {m['name']}"),
                sigma_px=float(m.get("sigma_px", 5.0)),
            )
            for m in data.get("markers", [])
        ]
        feet = [
            Foot(
                str(f["name"]),
                str(f["link"]),
                _anchor(f.get("anchor", "bottom"), source),
                None if f.get("limb") is None else str(f["limb"]),
                None if f.get("title") is None else str(f["title"]),
            )
            for f in data.get("feet", [])
        ]
        display = data.get("display", {})
        segments = tuple(
            _pair(p, f"{source}: display.segments") for p in display.get("segments", [])
        )
        panels = tuple(
            JointPanel(
                str(p["title"]),
                _pair(p["joints"], f"{source}: display.joint_panels {p['title']!r} joints"),
                _pair(p["feet"], f"{source}: display.joint_panels {p['title']!r} feet"),
            )
            for p in display.get("joint_panels", [])
        )
        head = tuple(str(m) for m in data.get("evaluation", {}).get("pck_head_markers", []))
        subjects = {
            str(name): {str(k): tuple(float(x) for x in v) for k, v in table.items()}
            for name, table in data.get("subjects", {}).items()
        }
    except KeyError as err:
        raise ModelError(f"{source}: missing field {err.args[0]!r}") from err
    skeleton = Skeleton(
        name=str(model.get("name", Path(source).stem)),
        links=links,
        markers=markers,
        feet=feet,
        subjects=subjects,  # type: ignore[arg-type]
        default_subject=model.get("default_subject", next(iter(subjects), None)),
        gravity=float(model.get("gravity", 9.81)),
        source=source,
        segments=segments,
        joint_panels=panels,
        pck_head_markers=head,
        kinetics=_kinetics(data.get("kinetics"), source),
    )
    _check_display(skeleton)
    return skeleton


def _speed_line(raw: Any, where: str) -> SpeedLine:
    """Two ``[speed m/s, value]`` points at different speeds."""
    try:
        (v0, y0), (v1, y1) = ((float(v), float(y)) for v, y in raw)
    except (TypeError, ValueError):
        raise ModelError(f"{where}: expected two [speed m/s, value] points, got {raw!r}") from None
    if v0 == v1:
        raise ModelError(f"{where}: the two points need different speeds, got {raw!r}")
    return SpeedLine(((v0, y0), (v1, y1)))


def _kinetics(raw: Any, source: str) -> KineticsRegressions | None:
    """The ``[kinetics]`` section: peak vertical GRF lines by limb role, the stance-time line."""
    if raw is None:
        return None
    where = f"{source}: kinetics"
    fields = {"peak_vertical_grf_bw", "stance_time_s"}
    if not isinstance(raw, dict) or set(raw) - fields:
        raise ModelError(f"{where}: expected a table with fields {sorted(fields)}, got {raw!r}")
    peaks = raw.get("peak_vertical_grf_bw", {})
    keys = [f"{role}_{limb}" for role in ROLES for limb in LIMBS]
    if not isinstance(peaks, dict) or set(peaks) - set(keys):
        raise ModelError(
            f"{where}.peak_vertical_grf_bw: expected lines named {keys}, got {peaks!r}"
        )
    stance = raw.get("stance_time_s")
    return KineticsRegressions(
        {k: _speed_line(v, f"{where}.peak_vertical_grf_bw.{k}") for k, v in peaks.items()},
        None if stance is None else _speed_line(stance, f"{where}.stance_time_s"),
    )


def _pair(raw: Any, where: str) -> tuple[str, str]:
    """Two names (a stick-figure segment, or a panel's left and right joint or foot)."""
    if isinstance(raw, str) or len(raw) != 2:
        raise ModelError(f"{where}: expected two names, got {raw!r}")
    return (str(raw[0]), str(raw[1]))


def _check_display(skeleton: Skeleton) -> None:
    """Check that the segments, joint panels and PCK markers name parts of the model."""
    where = skeleton.source
    markers, joints = set(skeleton.marker_names), set(skeleton.joint_angle_names)
    unknown = sorted({m for pair in skeleton.segments for m in pair} - markers)
    if unknown:
        raise ModelError(f"{where}: display.segments name unknown markers {unknown}")
    for panel in skeleton.joint_panels:
        bad = [j for j in panel.joints if j not in joints]
        bad += [f for f in panel.feet if f not in skeleton.foot_names]
        if bad:
            raise ModelError(
                f"{where}: display.joint_panels {panel.title!r} names unknown joints or feet {bad}"
            )
    head = skeleton.pck_head_markers
    if head and (len(head) < 2 or set(head) - markers):
        raise ModelError(
            f"{where}: evaluation.pck_head_markers must be known markers, the nose then one or "
            f"two eyes; got {list(head)}"
        )


def load_skeleton(model: str | Path = "cheetah") -> Skeleton:
    """Load a body model: a preset name (``"cheetah"``) or a ``.toml`` / ``.yaml`` file.

    Raises
    ------
    ModelError
        If the file is missing, malformed or inconsistent.
    """
    path = Path(model)
    if path.suffix.lower() in (".toml", ".yaml", ".yml"):
        if not path.is_file():
            raise ModelError(f"{path}: model file not found")
        source = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError as err:
            raise ModelError(
                f"{path}: not a text model file (byte {err.start} is not UTF-8); expected TOML "
                "or YAML text"
            ) from None
        except OSError as err:
            raise ModelError(f"{path}: cannot read the model file ({err.strerror})") from None
    else:
        preset = resources.files("wildmotion.presets") / f"{model}.toml"
        if not preset.is_file():
            raise ModelError(
                f"unknown model preset {str(model)!r}; give a .toml or .yaml model file"
            )
        text, source = preset.read_text(), f"preset {model}"
        path = Path(f"{model}.toml")
    try:
        data = (
            yaml.safe_load(text)
            if path.suffix.lower() in (".yaml", ".yml")
            else tomllib.loads(text)
        )
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as err:
        raise ModelError(f"{source}: malformed model file: {err}") from err
    return skeleton_from_dict(data, source)


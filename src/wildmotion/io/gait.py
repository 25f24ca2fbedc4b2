"""Parse and check a model file's gait sections: ``[synthetic.gallop]`` and joint groups.

``[synthetic.gallop]`` (optional) is what :mod:`wildmotion.synthetic.gallop` needs to make a
synthetic gallop of the model (:class:`~wildmotion.model.gait.SyntheticGallop`);
``[evaluation] joint_groups`` (optional) groups joint angles for the torque errors of
:func:`wildmotion.synthetic.demo.kinetic_errors`. Both are checked against the rest of the
model: every error is a :class:`~wildmotion.errors.ModelError` naming the file and the field.
"""

from __future__ import annotations

import math
from typing import Any

from wildmotion.errors import ModelError
from wildmotion.io.skeleton import _list, _name, _number, _table
from wildmotion.model.gait import (
    CoordinateProfile,
    Footfall,
    GallopLimb,
    GallopSwing,
    Keys,
    ProfileVariation,
    SyntheticGallop,
)
from wildmotion.model.skeleton import Skeleton

_GALLOP_REQUIRED = ("speed", "stride_frequency", "start_phase", "contact_height")
_GALLOP_FIELDS = (
    "subject",
    *_GALLOP_REQUIRED,
    "variation",
    "footfalls",
    "limbs",
    "swing",
    "profiles",
)
_LIMB_FIELDS = ("swing_height", "foothold_offset", "distal_stance", "distal_swing")
_SWING_FIELDS = ("retraction", "ramp", "lift", "touchdown_descent")
_PROFILE_FIELDS = ("coordinate", "offset", "follow", "follow_gain", "keys", "cosines", "scale")


def _fields(raw: dict[str, Any], allowed: tuple[str, ...], where: str) -> None:
    """Refuse fields the section does not have."""
    unknown = sorted(str(k) for k in raw if k not in allowed)
    if unknown:
        raise ModelError(f"{where}: unknown fields {unknown}; expected some of {list(allowed)}")


def _get(raw: dict[str, Any], key: str, where: str) -> Any:
    if key not in raw or raw[key] is None:
        raise ModelError(f"{where}: missing field {key!r}")
    return raw[key]


def _finite(raw: Any, where: str, unit: str = "") -> float:
    value = _number(raw, where)
    if not math.isfinite(value):
        raise ModelError(f"{where}: expected a finite number{unit}, got {value}")
    return value


def _positive(raw: Any, where: str, unit: str = "") -> float:
    value = _finite(raw, where, unit)
    if not value > 0:
        raise ModelError(f"{where}: expected a number > 0{unit}, got {value}")
    return value


def _in_range(raw: Any, where: str, lo: float, hi: float, closed: str = "[)") -> float:
    """A number in an interval; ``closed`` says which ends belong to it (``"[)"``, ``"()"``...)."""
    value = _finite(raw, where)
    above = value >= lo if closed[0] == "[" else value > lo
    below = value <= hi if closed[1] == "]" else value < hi
    if not (above and below):
        raise ModelError(
            f"{where}: expected a number in {closed[0]}{lo}, {hi}{closed[1]}, got {value}"
        )
    return value


def _row(raw: Any, n: int, where: str, what: str) -> list[Any]:
    row = _list(raw, where)
    if len(row) != n:
        raise ModelError(f"{where}: expected {what}, got {raw!r}")
    return row


def _keys(raw: Any, where: str, what: str, closed: str, minimum: int) -> Keys:
    """``[[fraction, value], ...]`` with strictly increasing fractions in ``[0, 1]`` or so."""
    keys = []
    rows = _list(raw, where)
    if len(rows) < minimum:
        raise ModelError(f"{where}: expected at least {minimum} [{what}, value] keys, got {raw!r}")
    for i, pair in enumerate(rows):
        at = f"{where}[{i}]"
        fraction, value = _row(pair, 2, at, f"[{what}, value]")
        key = (
            _in_range(fraction, f"{at}[0] ({what})", 0.0, 1.0, closed),
            _finite(value, f"{at}[1]"),
        )
        if keys and not key[0] > keys[-1][0]:
            raise ModelError(f"{where}: the {what}s must increase, got {raw!r}")
        keys.append(key)
    return tuple(keys)


def _fraction_pair(raw: Any, where: str, what: str) -> tuple[float, float]:
    a, b = _row(raw, 2, where, f"two fractions of the swing ({what})")
    pair = (
        _in_range(a, f"{where}[0]", 0.0, 1.0, "()"),
        _in_range(b, f"{where}[1]", 0.0, 1.0, "()"),
    )
    if pair[0] + pair[1] > 1.0:
        raise ModelError(f"{where}: the two fractions of the swing add up to more than 1: {raw!r}")
    return pair


def _footfalls(raw: Any, skeleton: Skeleton, where: str) -> dict[str, Footfall]:
    table = _table(raw, where)
    feet = skeleton.foot_names
    unknown = sorted(str(k) for k in table if k not in feet)
    if unknown:
        raise ModelError(f"{where}: unknown feet {unknown}; the model's feet are {feet}")
    missing = [f for f in feet if f not in table]
    if missing:
        raise ModelError(
            f"{where}: feet {missing} have no footfall; every foot of the model needs "
            "[touchdown phase, duty factor]"
        )
    out = {}
    for foot in feet:
        at = f"{where}.{foot}"
        touchdown, duty = _row(table[foot], 2, at, "[touchdown phase, duty factor]")
        out[foot] = Footfall(
            _in_range(touchdown, f"{at}[0] (touchdown phase)", 0.0, 1.0, "[)"),
            _in_range(duty, f"{at}[1] (duty factor)", 0.0, 1.0, "()"),
        )
    return out


def _limbs(raw: Any, skeleton: Skeleton, where: str) -> dict[str, GallopLimb]:
    table = _table(raw, where)
    used = {f.limb for f in skeleton.feet}
    for foot in skeleton.feet:
        if foot.limb is None:
            raise ModelError(
                f"{where}: foot {foot.name!r} has no limb; the synthetic gallop takes its leg "
                "geometry from synthetic.gallop.limbs.<its limb> (give the foot a limb)"
            )
        if foot.limb not in table:
            raise ModelError(f"{where}: missing limb {foot.limb!r} (of foot {foot.name!r})")
    unknown = sorted(str(k) for k in table if k not in used)
    if unknown:
        raise ModelError(
            f"{where}: limbs {unknown} have no feet; the feet's limbs are {sorted(used)}"
        )
    out = {}
    for limb in sorted(used):  # type: ignore[type-var]
        at = f"{where}.{limb}"
        row = _table(table[limb], at)
        _fields(row, _LIMB_FIELDS, at)
        out[str(limb)] = GallopLimb(
            swing_height=_positive(_get(row, "swing_height", at), f"{at}.swing_height", " (m)"),
            foothold_offset=_finite(
                _get(row, "foothold_offset", at), f"{at}.foothold_offset", " (m)"
            ),
            distal_stance=_keys(
                _get(row, "distal_stance", at), f"{at}.distal_stance", "stance fraction", "[]", 1
            ),
            distal_swing=_keys(
                _get(row, "distal_swing", at), f"{at}.distal_swing", "swing fraction", "()", 1
            ),
        )
    return out


def _swing(raw: Any, where: str) -> GallopSwing:
    row = _table(raw, where)
    _fields(row, _SWING_FIELDS, where)
    return GallopSwing(
        retraction=_in_range(_get(row, "retraction", where), f"{where}.retraction", 0.0, 1.0, "[]"),
        ramp=_fraction_pair(_get(row, "ramp", where), f"{where}.ramp", "speed-up, slow-down"),
        lift=_fraction_pair(_get(row, "lift", where), f"{where}.lift", "rise, descent"),
        touchdown_descent=_in_range(
            _get(row, "touchdown_descent", where), f"{where}.touchdown_descent", 0.0, math.inf
        ),
    )


def _variation(raw: Any, where: str) -> tuple[ProfileVariation, ...]:
    out: list[ProfileVariation] = []
    for i, item in enumerate(_list(raw, where)):
        at = f"{where}[{i}]"
        row = _table(item, at)
        _fields(row, ("name", "range"), at)
        name = _name(_get(row, "name", at), f"{at}.name")
        low, high = _row(_get(row, "range", at), 2, f"{at}.range", "[low, high]")
        low, high = _finite(low, f"{at}.range[0]"), _finite(high, f"{at}.range[1]")
        if not low <= high:
            raise ModelError(
                f"{at}.range: expected [low, high] with low <= high, got {[low, high]}"
            )
        if name in [v.name for v in out]:
            raise ModelError(f"{at}: variation {name!r} is given twice")
        out.append(ProfileVariation(name, low, high))
    return tuple(out)


def _profiles(
    raw: Any, skeleton: Skeleton, variation: tuple[ProfileVariation, ...], where: str
) -> tuple[CoordinateProfile, ...]:
    names = skeleton.dof_names
    root = skeleton.links[0].joint
    travel = [names[0], names[1], f"{root.name}_yaw"]
    scales = [v.name for v in variation]
    out: list[CoordinateProfile] = []
    for i, item in enumerate(_list(raw, where)):
        at = f"{where}[{i}]"
        row = _table(item, at)
        _fields(row, _PROFILE_FIELDS, at)
        coordinate = _name(_get(row, "coordinate", at), f"{at}.coordinate")
        at = f"{where}[{i}] ({coordinate})"
        if coordinate not in names:
            raise ModelError(f"{at}: unknown coordinate {coordinate!r}; the model's are {names}")
        if coordinate in travel:
            raise ModelError(
                f"{at}: {coordinate!r} follows the running path (the base's along-path position "
                f"and yaw: {travel}); it takes no profile"
            )
        earlier = [p.coordinate for p in out]
        if coordinate in earlier:
            raise ModelError(f"{at}: coordinate {coordinate!r} has a profile already")
        follow = tuple(
            _name(v, f"{at}.follow[{k}]")
            for k, v in enumerate(_list(row.get("follow", []), f"{at}.follow"))
        )
        bad = [f for f in follow if f not in earlier]
        if bad:
            raise ModelError(
                f"{at}.follow: {bad} are not coordinates of earlier profiles ({earlier})"
            )
        scale = row.get("scale")
        if scale is not None and _name(scale, f"{at}.scale") not in scales:
            raise ModelError(
                f"{at}.scale: {scale!r} is not one of synthetic.gallop.variation ({scales})"
            )
        offset = row.get("offset")
        cosines = []
        for k, cos in enumerate(_list(row.get("cosines", []), f"{at}.cosines")):
            c = f"{at}.cosines[{k}]"
            amplitude, cycles, peak = _row(cos, 3, c, "[amplitude, cycles per stride, peak phase]")
            cosines.append(
                (
                    _finite(amplitude, f"{c}[0] (amplitude)"),
                    _finite(cycles, f"{c}[1] (cycles per stride)"),
                    _finite(peak, f"{c}[2] (peak phase)"),
                )
            )
        profile = CoordinateProfile(
            coordinate=coordinate,
            offset=None if offset is None else _finite(offset, f"{at}.offset"),
            follow=follow,
            follow_gain=_finite(row.get("follow_gain", 1.0), f"{at}.follow_gain"),
            keys=_keys(row.get("keys", []), f"{at}.keys", "stride phase", "[)", 0),
            cosines=tuple(cosines),
            scale=None if scale is None else str(scale),
        )
        if len(profile.keys) == 1:
            raise ModelError(f"{at}.keys: a periodic spline needs at least 2 keys, got 1")
        if profile.offset is None and not (profile.follow or profile.keys or profile.cosines):
            raise ModelError(f"{at}: a profile needs an offset, follow, keys or cosines; got none")
        out.append(profile)
    return tuple(out)


def synthetic_gallop(raw: Any, skeleton: Skeleton) -> SyntheticGallop | None:
    """The model file's ``[synthetic]`` section (its ``gallop`` table), checked against the model.

    Parameters
    ----------
    raw : Any
        The parsed ``synthetic`` table, or None where the file has none.
    skeleton : Skeleton
        The rest of the model (feet, limbs, coordinates, subjects; ``source`` names the file).

    Returns
    -------
    SyntheticGallop or None
        The gallop, or None without a ``[synthetic.gallop]`` section.

    Raises
    ------
    ModelError
        If a field is missing, unknown, of the wrong type or out of range, or names a foot,
        limb, coordinate, subject or variation the model does not have.
    """
    if raw is None:
        return None
    source = skeleton.source
    synthetic = _table(raw, f"{source}: synthetic")
    _fields(synthetic, ("gallop",), f"{source}: synthetic")
    if synthetic.get("gallop") is None:
        return None
    where = f"{source}: synthetic.gallop"
    gallop = _table(synthetic["gallop"], where)
    _fields(gallop, _GALLOP_FIELDS, where)
    root = skeleton.links[0].joint
    if "z" not in root.axes:
        raise ModelError(
            f"{where}: the root joint {root.name!r} needs a yaw (z) axis, which the synthetic "
            "gallop turns to the running direction"
        )
    subject = gallop.get("subject", skeleton.default_subject)
    if subject is None or _name(subject, f"{where}.subject") not in skeleton.subjects:
        raise ModelError(
            f"{where}.subject: {subject!r} is not one of the model's subjects "
            f"{sorted(skeleton.subjects)}"
        )
    variation = _variation(gallop.get("variation", []), f"{where}.variation")
    start = _finite(_get(gallop, "start_phase", where), f"{where}.start_phase")
    if not -1.0 < start < 1.0:
        raise ModelError(f"{where}.start_phase: expected a stride phase in (-1, 1), got {start}")
    return SyntheticGallop(
        subject=str(subject),
        speed=_positive(_get(gallop, "speed", where), f"{where}.speed", " (m/s)"),
        stride_frequency=_positive(
            _get(gallop, "stride_frequency", where), f"{where}.stride_frequency", " (Hz)"
        ),
        start_phase=start,
        contact_height=_positive(
            _get(gallop, "contact_height", where), f"{where}.contact_height", " (m)"
        ),
        footfalls=_footfalls(_get(gallop, "footfalls", where), skeleton, f"{where}.footfalls"),
        limbs=_limbs(_get(gallop, "limbs", where), skeleton, f"{where}.limbs"),
        swing=_swing(_get(gallop, "swing", where), f"{where}.swing"),
        variation=variation,
        profiles=_profiles(gallop.get("profiles", []), skeleton, variation, f"{where}.profiles"),
    )


def joint_groups(raw: Any, skeleton: Skeleton) -> dict[str, tuple[str, ...]]:
    """The model file's ``[evaluation.joint_groups]``: joint angles by group, checked.

    Parameters
    ----------
    raw : Any
        The parsed table (group name to a list of joint angle names), or None.
    skeleton : Skeleton
        The rest of the model (``source`` names the file).

    Returns
    -------
    dict of str to tuple of str
        The groups (empty without the table).

    Raises
    ------
    ModelError
        If a group is not a non-empty list of the model's joint angles.
    """
    if raw is None:
        return {}
    where = f"{skeleton.source}: evaluation.joint_groups"
    joints = skeleton.joint_angle_names
    out = {}
    for group, names in _table(raw, where).items():
        at = f"{where}.{group}"
        members = tuple(_name(n, f"{at}[{k}]") for k, n in enumerate(_list(names, at)))
        bad = [n for n in members if n not in joints]
        if not members or bad:
            raise ModelError(
                f"{at}: expected a non-empty list of the model's joint angles; unknown: {bad} "
                f"(the joint angles are {joints})"
            )
        out[str(group)] = members
    return out

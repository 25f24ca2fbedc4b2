"""Checks of option and parameter values, each with the message a user needs to fix them."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Rule:
    """A condition a value must meet, and how the message describes it (``expected``)."""

    test: Callable[[Any], bool]
    expected: str


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


POSITIVE = Rule(lambda v: _number(v) and v > 0, "a finite number > 0")
NON_NEGATIVE = Rule(lambda v: _number(v) and v >= 0, "a finite number >= 0")
FRACTION = Rule(lambda v: _number(v) and 0 <= v < 1, "a number in [0, 1)")
COUNT = Rule(lambda v: _whole(v) and v >= 0, "a whole number >= 0")
AT_LEAST_ONE = Rule(lambda v: _whole(v) and v >= 1, "a whole number >= 1")


def optional(rule: Rule) -> Rule:
    """``rule``, or None."""
    return Rule(lambda v: v is None or rule.test(v), f"None or {rule.expected}")


def check_fields(owner: object, rules: Mapping[str, Rule]) -> None:
    """Check fields of ``owner`` (an options object) against ``rules``.

    Raises
    ------
    ValueError
        Naming the class, the field, what was expected and what was given.
    """
    for name, rule in rules.items():
        value = getattr(owner, name)
        if not rule.test(value):
            raise ValueError(
                f"{type(owner).__name__}.{name}: expected {rule.expected}, got {value!r}"
            )

"""Ranges declared on config fields, and the number rules the loader applies.

A numeric field declares the values it may take as metadata, ``field(metadata=POSITIVE)`` or
``field(metadata=within(0, 1))``; :func:`voke.config.loading.config_from_dict` checks every
number where it enters (finite, inside the field's :class:`Range`, each entry of a list too),
and :func:`check_config` applies the same rules to a config built or changed in Python.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from voke.errors import ConfigError


@dataclass(frozen=True)
class Range:
    """The values a numeric field (or each entry of a list field) may take.

    Attributes:
        low: the smallest value, or None for no lower bound.
        high: the largest value, or None for no upper bound.
        low_open: ``low`` itself is excluded (``> low`` instead of ``>= low``).
        high_open: ``high`` itself is excluded.
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        low_ok = self.low is None or (value > self.low if self.low_open else value >= self.low)
        high_ok = self.high is None or (value < self.high if self.high_open else value <= self.high)
        return low_ok and high_ok

    def __str__(self) -> str:
        low, high = _number(self.low), _number(self.high)
        if self.low is not None and self.high is not None:
            opening, closing = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"in {opening}{low}, {high}{closing}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {low}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {high}"
        return "any value"


def _number(value: float | None) -> str:
    """A number as a message shows it: an integer exactly, any other in ``%g`` form."""
    return str(value) if isinstance(value, int) else f"{value:g}" if value is not None else ""


def within(low: float | None = None, high: float | None = None, **open_ends: bool) -> dict:
    """Field metadata declaring a :class:`Range`: ``field(metadata=within(0, 1))``."""
    return {"range": Range(low, high, **open_ends)}


#: Common ranges as field metadata.
POSITIVE = within(0, low_open=True)
NON_NEGATIVE = within(0)
UNIT_INTERVAL = within(0, 1)
#: A length in metres: positive and at most 100 m (larger is a unit mistake).
LENGTH_M = within(0, 100, low_open=True)
#: A position in metres: at most 1 km from the origin on each axis.
POSITION_M = within(-1000, 1000)
#: An angle in radians: at most ten turns.
ANGLE_RAD = within(-20 * math.pi, 20 * math.pi)
#: An image edge in pixels, as image libraries handle it.
IMAGE_EDGE_PX = within(8, 16384)


def check_number(value: Any, allowed: Range | None, where: str) -> None:
    """Raise ConfigError naming ``where`` unless ``value`` is finite and in ``allowed``.

    ``value`` may be a number, a tuple of them (each entry is checked) or anything else (left
    alone: None, strings, nested configs).
    """
    if isinstance(value, tuple):
        for i, item in enumerate(value):
            check_number(item, allowed, f"{where}[{i}]")
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        return
    if not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {value}")
    if allowed is not None and value not in allowed:
        raise ConfigError(f"{where}: expected a number {allowed}, got {_number(value)}")


def check_config(cfg: Any, where: str = "") -> None:
    """Apply the loader's number rules (finite, each field's :class:`Range`) to a config.

    For configs built or changed in Python (``dataclasses.replace`` with a flag's value).

    Args:
        cfg: A config dataclass (nested ones are checked too).
        where: The prefix of the key paths in messages (a file name).

    Raises:
        ConfigError: ``"<where>: <dotted.key>: expected ..."``.
    """
    prefix = f"{where}: " if where else ""
    try:
        _check_fields(cfg, "")
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err}") from None


def _check_fields(cfg: Any, where: str) -> None:
    for f in dataclasses.fields(cfg):
        key = f"{where}.{f.name}" if where else f.name
        value = getattr(cfg, f.name)
        check_number(value, f.metadata.get("range"), key)
        items = value if isinstance(value, tuple) else (value,)
        for i, item in enumerate(items):
            if dataclasses.is_dataclass(item):
                _check_fields(item, f"{key}[{i}]" if isinstance(value, tuple) else key)

"""Ranges of the numeric configuration keys, written as data beside each dataclass field.

A numeric field is declared with :func:`ranged`, which stores a :class:`Bound` in the field's
metadata; :func:`check_bounds` (called first in every ``__post_init__``) checks every bounded
field of an instance in one loop, and docs/configuration.md shows the same bounds (its table is
generated from them). A value outside its range, not finite (TOML allows ``nan`` and ``inf``),
of the wrong type, or an array of the wrong length raises :class:`~vdyn.errors.ConfigError`
naming the key::

    key "body_mass" must be a positive number, not -1.0
    key "sample_time" must be in [0.0005, 0.1] s, not 1.0

:func:`vdyn.config.load_config` adds the file and the table to the name.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from dataclasses import dataclass
from typing import Any

from vdyn.errors import ConfigError

Limit = float | tuple[float, ...]  # one limit, or one per entry of an array key


@dataclass(frozen=True)
class Bound:
    """The range of a numeric key, or of each entry of an array key.

    ``low``/``high``: the limits (a tuple: one per entry); ``open_low``/``open_high``: the limit
    itself excluded; ``unit``: for messages and the docs; ``length``: (min, max) entries of an
    array key."""

    low: Limit
    high: Limit
    open_low: bool = False
    open_high: bool = False
    unit: str | tuple[str, ...] = ""
    length: tuple[int, int] | None = None

    def limits(self, k: int) -> tuple[float, float]:
        """(low, high) of entry ``k`` (any entry of a scalar key: 0)."""
        lo = self.low[k] if isinstance(self.low, tuple) else self.low
        hi = self.high[k] if isinstance(self.high, tuple) else self.high
        return lo, hi

    def interval(self, k: int = 0) -> str:
        """``(0, 5000] kg``: the range of entry ``k`` as text."""
        lo, hi = self.limits(k)
        unit = self.unit[k] if isinstance(self.unit, tuple) else self.unit
        unit = f" {unit}" if unit else ""
        return (f"{'(' if self.open_low else '['}{_num(lo)}, {_num(hi)}"
                f"{')' if self.open_high else ']'}{unit}")

    def text(self) -> str:
        """The whole range as text (the docs' column): per entry for a tuple of limits, and
        the length of an array key."""
        n = len(self.low) if isinstance(self.low, tuple) else (
            len(self.high) if isinstance(self.high, tuple) else 1)
        ranges = [self.interval(k) for k in range(n)]
        text = ranges[0] if n == 1 else "[" + "; ".join(ranges) + "]"
        if self.length is not None:
            lo, hi = self.length
            text += f", {lo} entries" if lo == hi else f", {lo}..{hi} entries"
        return text

    def inside(self, value: float, k: int = 0) -> bool:
        lo, hi = self.limits(k)
        above = value > lo if self.open_low else value >= lo
        below = value < hi if self.open_high else value <= hi
        return above and below


def _num(x: float) -> str:
    if isinstance(x, int) or (isinstance(x, float) and x.is_integer() and abs(x) < 1e15):
        return str(int(x))
    return repr(x)


def ranged(default: Any, low: Limit, high: Limit, *, unit: str | tuple[str, ...] = "",
           open_low: bool = False, open_high: bool = False,
           length: tuple[int, int] | None = None) -> Any:
    """A dataclass field with ``default`` and its range (see :class:`Bound`)."""
    bound = Bound(low, high, open_low, open_high, unit, length)
    return dataclasses.field(default=default, metadata={"bound": bound})


def bound_of(f: dataclasses.Field) -> Bound | None:
    """The :class:`Bound` of a dataclass field, or None."""
    return f.metadata.get("bound")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def is_numeric(tp: Any) -> bool:
    """True for ``int``/``float`` and tuples of them (bool is not numeric)."""
    if tp in (int, float):
        return True
    if typing.get_origin(tp) is tuple:
        return any(a in (int, float) for a in typing.get_args(tp))
    return False


def _item_type(tp: Any, k: int) -> Any:
    args = typing.get_args(tp)
    return args[0] if len(args) == 2 and args[1] is Ellipsis else args[k]


def _check_number(name: str, value: Any, tp: Any, bound: Bound, k: int | None) -> None:
    key = f'key "{name}"' if k is None else f'key "{name}" entry {k}'
    if tp is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise ConfigError(f"{key} must be an integer, not {value!r}", name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{key} must be a number, not {value!r}", name)
    if not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number, not {value!r}", name)
    if bound.inside(value, k or 0):
        return
    lo, _ = bound.limits(k or 0)
    if lo == 0 and bound.open_low and value <= 0:
        raise ConfigError(f"{key} must be a positive number, not {value!r}", name)
    raise ConfigError(f"{key} must be in {bound.interval(k or 0)}, not {value!r}", name)


def check_bounds(obj: Any) -> None:
    """Check every bounded field of the dataclass instance ``obj`` (type, finite, range,
    length); raises :class:`~vdyn.errors.ConfigError` naming the first bad key."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        bound = bound_of(f)
        if bound is None:
            continue
        value, tp = getattr(obj, f.name), hints[f.name]
        if typing.get_origin(tp) is not tuple:
            _check_number(f.name, value, tp, bound, None)
            continue
        if not isinstance(value, tuple | list):
            raise ConfigError(f'key "{f.name}" must be an array, not {value!r}', f.name)
        n = len(value)
        if bound.length is not None and not bound.length[0] <= n <= bound.length[1]:
            lo, hi = bound.length
            want = str(lo) if lo == hi else f"{lo}..{hi}"
            raise ConfigError(f'key "{f.name}" must have {want} entries, not {n}', f.name)
        for k, item in enumerate(value):
            _check_number(f.name, item, _item_type(tp, k), bound, k)


__all__ = ["Bound", "ranged", "bound_of", "is_numeric", "check_bounds"]

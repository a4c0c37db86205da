"""The one check of every numeric argument of a task and of a :class:`~gitsr.envs.sumo.Departure`.

Each task declares what each of its numeric arguments may be (a :class:`Number`: an integer or a
real, finite, within bounds) in one table, and checks them all with :func:`check_numbers` first
thing in its constructor: before a road is built, SUMO is started or a run folder is made. NaN
passes every ``x <= 0`` test and libsumo hangs or crashes on it, so finiteness is checked
explicitly; booleans are not numbers here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

__all__ = ["Number", "check_number", "check_numbers", "POSITIVE", "NON_NEGATIVE", "REAL", "COUNT"]


@dataclass(frozen=True)
class Number:
    """What one numeric argument may be.

    Args:
        low, high: inclusive bounds (default none).
        low_open: ``low`` itself is excluded (``low=0, low_open=True``: positive).
        integer: only integers (Python or NumPy ints; not ``4.0``, not ``True``).
        optional: ``None`` is allowed too (it then means the argument's documented default).
        each: the argument is a sequence (e.g. ``exits``), and each of its elements is such a number.
    """

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    integer: bool = False
    optional: bool = False
    each: bool = False

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        bounds = []
        if self.low > -math.inf:
            bounds.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high < math.inf:
            bounds.append(f"<= {self.high:g}")
        return " ".join([kind, " and ".join(bounds)]).strip()


POSITIVE = Number(low=0.0, low_open=True)
NON_NEGATIVE = Number(low=0.0)
REAL = Number()
COUNT = Number(low=0, integer=True)


def check_number(name: str, value: Any, rule: Number) -> int | float | None:
    """``value`` as an ``int`` (integer rules) or ``float``, if ``rule`` allows it; else ``ValueError``
    naming ``name``, the rule and the value."""
    if value is None and rule.optional:
        return None
    if rule.integer:
        ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
        number: int | float | None = int(value) if ok else None
    else:
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
        number = float(value) if ok else None
        ok = ok and math.isfinite(number)  # type: ignore[arg-type]
    if ok and number is not None:
        below = number <= rule.low if rule.low_open else number < rule.low
        ok = not below and number <= rule.high
    if not ok:
        raise ValueError(f"{name} must be {rule.describe()}, got {value!r}")
    return number


def check_numbers(rules: Mapping[str, Number], values: Mapping[str, Any]) -> dict[str, int | float | None]:
    """Check every argument named in ``rules`` (``values`` may hold more, e.g. a constructor's
    ``locals()``); returns them converted (a sequence argument as a tuple)."""
    out: dict[str, Any] = {}
    for name, rule in rules.items():
        value = values[name]
        if not rule.each:
            out[name] = check_number(name, value, rule)
        elif value is None and rule.optional:
            out[name] = None
        elif isinstance(value, (list, tuple, np.ndarray)):
            out[name] = tuple(check_number(f"{name}[{k}]", v, rule) for k, v in enumerate(value))
        else:
            raise ValueError(f"{name} must be a list of numbers, each {rule.describe()}, got {value!r}")
    return out

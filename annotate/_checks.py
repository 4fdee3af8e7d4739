"""Checks of arguments shared by the annotation modules: a count of the wrong type or below its least value is
refused with a ``ValueError`` naming the argument, ``"NAME: expected ..., got ..."``."""

from __future__ import annotations

import numpy as np


def check_count(name: str, value, low: int, *, expected: str | None = None) -> int:
    """``value`` as an int, or a ValueError naming ``name`` where it is no integer (a bool is none) >= ``low``;
    ``expected`` words what is expected (default ``"an integer >= LOW"``)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
        raise ValueError(f"{name}: expected {expected or f'an integer >= {low}'}, got {value!r}")
    return int(value)

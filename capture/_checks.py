"""Checks of arguments shared by the capture modules: a frame rate that is not a positive, finite number is
refused with a ``ValueError`` naming the argument, ``"NAME: expected ..., got ..."``."""

from __future__ import annotations

import math

import numpy as np


def check_rate(value, name: str = "fps") -> float:
    """``value`` as a float, or a ``ValueError`` naming ``name`` where it is no positive, finite number of frames
    per second (a bool or a string is none)."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not (ok and math.isfinite(float(value)) and float(value) > 0):
        raise ValueError(f"{name}: expected a positive rate, got {value!r}")
    return float(value)

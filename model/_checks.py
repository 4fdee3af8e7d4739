"""Checks of arguments shared by the model's modules: a numeric one of the wrong type or outside its range is
refused with a ``ValueError`` naming the argument, ``"NAME: expected ..., got ..."``; an output file whose
folder is missing, or that is a folder, with ``FileNotFoundError`` / ``IsADirectoryError`` naming it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def check_number(name: str, value, *, integer: bool = False, low: float = -np.inf, high: float = np.inf,
                 inclusive: tuple = (True, True), infinite: bool = False, kind: str | None = None):
    """``value`` as an ``int`` (``integer``) or a ``float``, refused unless it is a number (not a bool) from
    ``low`` to ``high`` (``inclusive``: whether each bound is allowed), finite unless ``infinite``.

    ``kind`` is what the message says is expected (default: "an integer" or "a number").
    """
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    v = _as_float(value) if isinstance(value, kinds) and not isinstance(value, (bool, np.bool_)) else np.nan
    ok = not math.isnan(v) and (infinite or math.isfinite(v))
    if not (ok and (v > low or (inclusive[0] and v == low)) and (v < high or (inclusive[1] and v == high))):
        what = kind or ("an integer" if integer else "a number")
        raise ValueError(f"{name}: expected {_within(what, low, high, inclusive)}, got {value!r}")
    return int(value) if integer else float(value)


def _as_float(value) -> float:
    """A number as a float (inf for an integer too large for one)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _within(what: str, low: float, high: float, inclusive: tuple) -> str:
    """``what`` with its range: "a number >= 0", "a number in [0, 1)"..."""
    if high == np.inf:
        return what if low == -np.inf else f"{what} {'>=' if inclusive[0] else '>'} {low:g}"
    if low == -np.inf:
        return f"{what} {'<=' if inclusive[1] else '<'} {high:g}"
    return f"{what} in {'[' if inclusive[0] else '('}{low:g}, {high:g}{']' if inclusive[1] else ')'}"


#: The most frames an animation's segment may have (400 s at 25 fps): a larger count is a mistake, not a film.
MAX_FRAMES_PER_SEGMENT = 10_000


def check_frames_per_segment(value) -> int:
    """The frames of each segment of an animation's path, an integer from 1 to :data:`MAX_FRAMES_PER_SEGMENT`."""
    return check_number("frames_per_segment", value, integer=True, low=1, high=MAX_FRAMES_PER_SEGMENT)


#: The largest side (pixels) of an image the model renders or of a reference frame it is trained in: 4K. OpenCV's
#: remap takes sides under 32767, and a face drawn larger than a 4K frame is a typo, not a request.
MAX_SIDE = 4096


def check_image_size(size, name: str = "size") -> tuple[int, int]:
    """``size`` as ``(height, width)``: two whole numbers of pixels from 1 to :data:`MAX_SIDE`, or a
    ``ValueError`` naming ``name``."""
    try:
        hw = tuple(size)
    except TypeError:
        hw = ()
    numbers = (int, float, np.integer, np.floating)
    if not (len(hw) == 2 and all(isinstance(v, numbers) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v)
                                 and v == int(v) and 1 <= v <= MAX_SIDE for v in hw)):
        raise ValueError(f"{name}: expected (height, width), whole pixels from 1 to {MAX_SIDE}, got {size!r}")
    return int(hw[0]), int(hw[1])


def check_output_file(path) -> Path:
    """``path`` as a ``Path``, refused before any work when it is a folder or its folder does not exist."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder; expected a file name in it")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path.parent}: no such folder (for {path.name})")
    return path

"""Arguments as people type them: the value types the command modules share.

Each type raises ``ValueError`` (or argparse's ``ArgumentTypeError``) naming the option, what
was expected and what came, so :func:`facedisk.cli.main` prints one line.
"""

from __future__ import annotations


def parse_point(text: str, name: str = "--at"):
    """``"X,Y"`` -> ``(x, y)`` floats; a ValueError naming the option otherwise."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name}: expected a disk point X,Y (e.g. 0.6,0.2), got {text!r}") from None
    return x, y


def parse_points(text: str, name: str = "--path", *, min_points: int = 2):
    """``"X1,Y1:X2,Y2:..."`` (``;`` also separates) -> a list of ``(x, y)``."""
    pts = [parse_point(p, name) for p in text.replace(";", ":").split(":") if p.strip()]
    if len(pts) < min_points:
        count = {1: "one point", 2: "two points"}.get(min_points, f"{min_points} points")
        raise ValueError(f"{name}: expected at least {count} X1,Y1:X2,Y2, got {text!r}")
    return pts

"""Arguments as people type them: the parser and the value types the command modules share.

- :class:`Parser` prints a bad argument as one line (``facedisk synth: error: argument --size:
  expected a positive integer, got 0``), never a usage block or a traceback;
- :func:`normalise_argv` lets disk points with negative coordinates follow their option
  (``--at -0.5,0.5``, ``--path -0.9,0:0,0.9``), which argparse alone takes for options;
- the ``type=`` functions refuse 0, negatives, NaN and infinities where they are meaningless,
  naming what was expected and what came;
- :func:`default_of` reads a default from the library function that owns it, so each default
  has one home and ``--help`` shows it with ``%(default)s``.
"""

from __future__ import annotations

import argparse
import inspect
import logging
import math
import os
import re
import sys
from pathlib import Path

#: A number, or a list of numbers separated by ``,`` ``:`` ``;`` that starts with a minus sign:
#: a value (a disk point, a path), never an option.
_NEGATIVE_VALUE = re.compile(r"^-(\d+\.?\d*|\.\d+)(e[-+]?\d+)?([,:;]\s*-?(\d+\.?\d*|\.\d+)(e[-+]?\d+)?)*$", re.I)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr (exit status 2)."""

    def error(self, message):  # noqa: D401 - argparse's hook
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (libraries such as h5py put line breaks in theirs); an
    ``OSError`` made of an errno and a text shows the text alone."""
    text = str(exc)
    if isinstance(exc, OSError) and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}" if exc.filename else exc.strerror
    return " ".join(text.split())


class _NoteHandler(logging.Handler):
    """The library's notes as one line each on stderr: ``facedisk CMD: note: ...``."""

    def __init__(self, command: str):
        super().__init__(logging.WARNING)
        self.command = command

    def emit(self, record):
        print(f"facedisk {self.command}: note: {record.getMessage()}", file=sys.stderr, flush=True)


def show_notes(command: str | None) -> None:
    """Print what the library says to the person (logger ``facedisk``, warnings and up) as notes of
    ``command``, one line each (a lock taken over, a damaged journal record kept aside)."""
    log = logging.getLogger("facedisk")
    for h in [h for h in log.handlers if isinstance(h, _NoteHandler)]:
        log.removeHandler(h)
    log.addHandler(_NoteHandler(command or "facedisk"))


def normalise_argv(argv: list[str]) -> list[str]:
    """``[..., "--at", "-0.5,0.5"]`` -> ``[..., "--at=-0.5,0.5"]`` for every negative-number value.

    Parameters
    ----------
    argv : list of str
        The arguments after the program name.

    Returns
    -------
    argv : list of str
        The same arguments, each ``--option`` followed by a value that starts with a minus sign
        and is made only of numbers (``-0.5,0.5``, ``-1e-3``, ``-0.9,0:0,0.9``) joined to it with
        ``=``, so argparse does not take the value for an option. Nothing after ``--`` changes.
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--":
            return out + argv[i:]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a.startswith("--") and "=" not in a and nxt is not None and _NEGATIVE_VALUE.match(nxt):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _number(text: str, kind, what: str):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = _number(text, int, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0."""
    value = _number(text, int, "a non-negative integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def finite_float(text: str) -> float:
    """Any finite number (not NaN, not infinite)."""
    return _number(text, float, "a finite number")


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _number(text, float, "a positive number")
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def checked_by(options, name: str):
    """An argparse type: an integer that the options class ``options`` (e.g. ``BuildOptions``) takes for its
    field ``name``, refused in its words (its bounds' one home) at parsing."""
    def parse(text: str) -> int:
        value = _number(text, int, "an integer")
        try:
            return getattr(options(**{name: value}), name)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix(f"{name}: ")) from None

    parse.__name__ = name  # argparse names a type by it in its messages
    return parse


def image_size(text: str) -> int:
    """A side in pixels, 16 to 4096."""
    value = _number(text, int, "a size in pixels (16 to 4096)")
    if not 16 <= value <= 4096:
        raise argparse.ArgumentTypeError(f"expected a size in pixels from 16 to 4096, got {text!r}")
    return value


def even_video_size(size: int, out) -> int:
    """``size`` for a video file ``out``: rounded up to even (codecs need even sides) with a note; a
    ``.gif`` keeps any size."""
    if size % 2 == 0 or Path(out).suffix.lower() == ".gif":
        return size
    print(f"note: --size {size} rounded to {size + 1}: video codecs need an even size (a .gif keeps {size})",
          file=sys.stderr)
    return size + 1


def output_file(*suffixes: str):
    """``type=`` for a file to write whose name ends in one of ``suffixes`` (``".png"``...), that is not a
    folder, and whose nearest existing folder can be written (checked while parsing, before any work)."""

    def check(text: str) -> Path:
        path = Path(text)
        if path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"expected a file ending in {', '.join(suffixes)}, got {text!r}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"expected a file name, got the folder {text!r}")
        why = _unwritable(path)
        if why:
            raise argparse.ArgumentTypeError(f"cannot write {text!r}: {why}")
        return path

    check.__name__ = "output_file"
    return check


def output_folder(text: str) -> Path:
    """``type=`` for a folder to write into (made where missing): not an existing file, and it or its
    nearest existing folder can be written (checked while parsing, before any work)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"expected a folder, got the file {text!r}")
    if path.is_dir():
        why = None if os.access(path, os.W_OK | os.X_OK) else "the folder is read-only"
    else:
        why = _unwritable(path)
    if why:
        raise argparse.ArgumentTypeError(f"cannot write into {text!r}: {why}")
    return path


def _unwritable(path: Path) -> str | None:
    """Why this user cannot write the file ``path`` (its folders made where missing), or None."""
    if path.exists():
        return None if os.access(path, os.W_OK) else "the file is read-only"
    folder = next(p for p in (path.parent, *path.parent.parents) if p.exists())
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        return f"{folder} is not a folder this user can write in"
    return None


def default_of(function, name: str):
    """The default of keyword ``name`` in ``function``'s signature (the default's one home)."""
    param = inspect.signature(function).parameters.get(name)
    if param is None or param.default is inspect.Parameter.empty:
        raise TypeError(f"{function.__qualname__} has no default for {name!r}")
    return param.default


def truth_arrays(path, keys, *, option: str) -> dict:
    """The arrays ``keys`` of a ground-truth ``.npz`` (such as ``sample_videos/sample_actor_truth.npz``), read
    without pickles; ``option`` (``"--truth"``) names the argument in the one-line errors."""
    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such truth file ({option})")
    want = " and ".join(repr(k) for k in keys)
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{path}: not a truth file with {want} ({exc})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: is one array (.npy); {option} expects an .npz with {want}, "
                         f"such as sample_videos/sample_actor_truth.npz")
    with z:
        try:
            return {k: np.asarray(z[k]) for k in keys}
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"{path}: not a truth file with {want} ({exc})") from None


#: The largest disk coordinate a command takes.
DISK_POINT_LIMIT = 1e3


def disk_point(text: str):
    """``type=`` for one disk point ``X,Y`` of finite numbers (negative coordinates too: ``-0.5,0.5``)."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a disk point X,Y (e.g. 0.6,0.2 or -0.5,0.5), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"expected finite coordinates X,Y, got {text!r}")
    if max(abs(x), abs(y)) > DISK_POINT_LIMIT:  # (further out, the rim's projection overflows)
        raise argparse.ArgumentTypeError(f"expected |X|, |Y| <= {DISK_POINT_LIMIT:g} (a point outside the unit disk "
                                         f"is projected onto its rim), got {text!r}")
    return x, y


def _disk_points(text: str, *, min_points: int):
    """``"X1,Y1:X2,Y2:..."`` (``;`` also separates) -> a list of at least ``min_points`` ``(x, y)``."""
    pts = [disk_point(p) for p in text.replace(";", ":").split(":") if p.strip()]
    if len(pts) < min_points:
        count = {1: "one point", 2: "two points"}[min_points]
        raise argparse.ArgumentTypeError(f"expected at least {count} X1,Y1:X2,Y2, got {text!r}")
    return pts


def disk_path(text: str):
    """``type=`` for a path of at least two disk points ``X1,Y1:X2,Y2:...``."""
    return _disk_points(text, min_points=2)


def disk_waypoints(text: str):
    """``type=`` for one or more disk points ``X1,Y1:X2,Y2:...``."""
    return _disk_points(text, min_points=1)

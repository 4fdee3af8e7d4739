"""Landmark files: iBUG ``.pts``, menpo ``.ljson``, IMM ``.asf`` and CSV.

All readers return ``(n_points, 2)`` float64 arrays of **(x, y)** pixel
coordinates in the project's convention: x = column, y = row, origin at the
*centre* of the top-left pixel (0-based). Each format's own convention is
converted at the file boundary:

- ``.pts``: read and written **as-is** by default (``origin=0``): the numbers in
  the file are taken to be 0-based pixel-centre coordinates, which is what this
  project writes (the sample actor's ``bootstrap/*.pts``, ``landmarks export``)
  and how ``../shared/data/talking-face-dev`` describes its files ("pixel
  coordinates, origin at the top-left"). The iBUG 300-W / 300-VW annotations are
  1-based, Matlab style, and menpo subtracts 1 from every ``.pts`` it reads; pass
  ``origin=1`` (``--pts-origin 1`` on the command line) to convert such files the
  way menpo does. The conversion is ``x_ours = x_file - origin`` on read and
  the inverse on write, so any origin round-trips exactly.
- ``.ljson`` (menpo, version 1-3): menpo's own 0-based (y, x) order; the
  reader swaps to (x, y), ``null`` points are missing.
- ``.asf`` (IMM face database): coordinates relative to the image size; the
  pixel coordinate is ``rel * width`` / ``rel * height`` (the IMM note's rule),
  so ``image_size`` is needed (else the host image beside the file is read).
- CSV: one row per frame, ``frame,x0,y0,x1,y1,...``; empty cells are missing.

Bad files (wrong point count, missing values, garbage) raise ``ValueError``
naming the file and the problem.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

import numpy as np

__all__ = [
    "read_pts", "write_pts", "read_ljson", "write_ljson", "read_asf", "write_asf",
    "read_csv", "write_csv", "read_landmarks", "write_landmarks",
]


def _check_points(points, name="points", *, allow_missing=False, n_points=None):
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] == 0:
        raise ValueError(f"{name}: expected an (n_points, 2) array, got shape {p.shape}")
    if n_points is not None and p.shape[0] != n_points:
        raise ValueError(f"{name}: expected {n_points} points, got {p.shape[0]}")
    if np.isinf(p).any():
        raise ValueError(f"{name}: infinite coordinates")
    if not allow_missing and np.isnan(p).any():
        raise ValueError(f"{name}: missing (NaN) coordinates at points "
                         f"{np.flatnonzero(np.isnan(p).any(1)).tolist()}")
    return p


def _read_text(path) -> str:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such landmark file") from None
    if not raw.strip():
        raise ValueError(f"{path}: the landmark file is empty")
    if b"\0" in raw[:65536]:  # (a video, an image, an archive: latin-1 would decode it)
        raise ValueError(f"{path}: not a UTF-8 or Latin-1 text file (it holds NUL bytes)")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        try:
            return raw.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes anything
            raise ValueError(f"{path}: not a text file") from None


def _finish(path, p, *, allow_missing, n_points):
    if n_points is not None and p.shape[0] != n_points:
        raise ValueError(f"{path}: expected {n_points} points, the file has {p.shape[0]}")
    if np.isinf(p).any():
        raise ValueError(f"{path}: infinite coordinates")
    if not allow_missing and np.isnan(p).any():
        bad = np.flatnonzero(np.isnan(p).any(1)).tolist()
        raise ValueError(f"{path}: missing (NaN) coordinates at points {bad}")
    return p


def _atomic_write_text(path, text: str) -> None:
    path = Path(path)
    if path.is_dir() or not path.name or path.name == "..":
        raise ValueError(f"path: expected a file name, got the folder {path}")
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


# --------------------------------------------------------------------------- .pts


def _pts_header(path, lines):
    """The point count a ``.pts`` file's header declares, and the index of the ``{`` line after it."""
    header = {}
    i = 0
    while i < len(lines) and lines[i] != "{":
        ln = lines[i]
        if ln and not ln.startswith("//"):
            if ":" not in ln:
                raise ValueError(f"{path}: not a .pts file: line {i + 1} {ln[:40]!r} is "
                                 "neither a 'key: value' header nor '{'")
            k, v = ln.split(":", 1)
            header[k.strip().lower()] = v.strip()
        i += 1
    if i == len(lines):
        raise ValueError(f"{path}: not a .pts file: no '{{' opening the points")
    if "n_points" not in header:
        raise ValueError(f"{path}: not a .pts file: no 'n_points:' header")
    try:
        declared = int(header["n_points"])
    except ValueError:
        raise ValueError(f"{path}: bad n_points header {header['n_points']!r}") from None
    if "version" in header and header["version"] not in ("1", "1.0"):
        raise ValueError(f"{path}: unsupported .pts version {header['version']!r} (expected 1)")
    return declared, i


def _pts_points(path, lines, start):
    """The ``(x, y)`` rows of a ``.pts`` file's points block, from the line after ``start`` (its ``{``)."""
    rows = []
    j = start + 1
    while j < len(lines) and lines[j] != "}":
        ln = lines[j]
        if ln:
            parts = ln.replace(",", " ").split()
            if len(parts) != 2:
                raise ValueError(f"{path}: line {j + 1}: expected 'x y', got {ln[:40]!r}")
            try:
                rows.append((float(parts[0]), float(parts[1])))
            except ValueError:
                raise ValueError(f"{path}: line {j + 1}: not numbers: {ln[:40]!r}") from None
        j += 1
    if j == len(lines):
        raise ValueError(f"{path}: truncated .pts file: no closing '}}'")
    return rows


def _origin(origin) -> float:
    """A ``.pts`` origin (:func:`read_pts`) as a float; a ValueError naming it where it is no finite number."""
    if not isinstance(origin, (int, float, np.number)) or isinstance(origin, bool) or not np.isfinite(origin):
        raise ValueError(f"origin: expected a finite number (0, or 1 for 1-based files), got {origin!r}")
    return float(origin)


def read_pts(path, *, n_points=None, origin=0.0, allow_missing=False) -> np.ndarray:
    """Read an iBUG ``.pts`` file (version 1).

    Parameters
    ----------
    path : str or Path
    n_points : int, optional
        Expected number of points (checked).
    origin : float, optional
        The file's coordinate of the centre of the top-left pixel, subtracted from
        every value: 0 (default) reads the numbers as they are (this project's
        files, talking-face-dev); 1 converts 1-based iBUG 300-W / 300-VW files as
        menpo does.
    allow_missing : bool, optional
        Accept ``nan`` entries (default: they are an error).

    Returns
    -------
    points : (n_points, 2) float64 array
        (x, y), 0-based pixel centres.
    """
    path = Path(path)
    lines = [ln.strip() for ln in _read_text(path).splitlines()]
    declared, start = _pts_header(path, lines)
    rows = _pts_points(path, lines, start)
    if len(rows) != declared:
        raise ValueError(f"{path}: header says {declared} points, the file has {len(rows)}")
    if not rows:
        raise ValueError(f"{path}: no points")
    p = np.asarray(rows, dtype=np.float64) - _origin(origin)
    return _finish(path, p, allow_missing=allow_missing, n_points=n_points)


def write_pts(path, points, *, origin=0.0) -> None:
    """Write an iBUG ``.pts`` file (version 1).

    Parameters
    ----------
    path : str or Path
    points : (n_points, 2) array_like
        (x, y), 0-based pixel centres; no NaN (the format cannot say "missing").
    origin : float, optional
        Added to every coordinate: 0 (default) writes them as they are, 1 writes
        1-based iBUG/menpo-style files; see :func:`read_pts`.
    """
    p = _check_points(points) + _origin(origin)
    body = "\n".join(f"{x:.6f} {y:.6f}" for x, y in p)
    _atomic_write_text(path, f"version: 1\nn_points: {len(p)}\n{{\n{body}\n}}\n")


# --------------------------------------------------------------------------- .ljson


def _ljson_points(path, pts):
    try:
        arr = [[math.nan if v is None else float(v) for v in pt] for pt in pts]
    except (TypeError, ValueError):
        raise ValueError(f"{path}: points are not numbers") from None
    if not arr:
        raise ValueError(f"{path}: no points")
    if any(len(r) != 2 for r in arr):
        raise ValueError(f"{path}: expected 2-D points (y, x)")
    a = np.asarray(arr, dtype=np.float64)
    return a[:, ::-1].copy()  # menpo (y, x) -> (x, y)


def _ljson_v1(d):
    """Points, labels and connectivity of a version 1 file: one entry per group, the points numbered in order."""
    pts, labels, conn, off = [], {}, [], 0
    for grp in d["groups"]:
        lm = grp["landmarks"]
        labels[grp["label"]] = list(range(off, off + len(lm)))
        pts += [p["point"] for p in lm]
        conn += [[off + a, off + b] for a, b in grp.get("connectivity", [])]
        off += len(lm)
    return pts, labels, conn


def _ljson_group(grp, pts):
    """``pts`` with the labels and connectivity of ``grp`` (a version 2 file, or a version 3 group)."""
    conn = grp["landmarks"].get("connectivity", [])
    labels = {lb["label"]: list(lb["mask"]) for lb in grp.get("labels", [])}
    return pts, labels, conn


def _ljson_v2(d):
    """Points, labels and connectivity of a version 2 file."""
    return _ljson_group(d, [p["point"] for p in d["landmarks"]["points"]])


def _ljson_v3(d):
    """Points, labels and connectivity of a version 3 file's first group."""
    groups = d["groups"]
    if not isinstance(groups, dict) or not groups:
        raise KeyError("groups: an object of named groups")
    grp = groups[next(iter(groups))]
    return _ljson_group(grp, grp["landmarks"]["points"])


_LJSON_VERSIONS = {1: _ljson_v1, 2: _ljson_v2, 3: _ljson_v3}


def _ljson_version(path, version) -> int:
    """An LJSON file's ``version`` entry as an int."""
    try:
        return int(version)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: not a menpo LJSON landmark file (version {version!r} is not a number)") from None


def _ljson_shape(path, d):
    """Points (menpo's (y, x), ``None`` missing), labels and connectivity of the parsed LJSON ``d``."""
    try:
        v = _ljson_version(path, d.get("version", 1)) if isinstance(d, dict) else None
        if v is None:
            raise KeyError("top level is not an object")
        if v not in _LJSON_VERSIONS:
            raise ValueError(f"{path}: unsupported LJSON version {v}")
        return _LJSON_VERSIONS[v](d)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"{path}: not a menpo LJSON landmark file (missing {exc})") from None


def read_ljson(path, *, n_points=None, allow_missing=False, return_labels=False):
    """Read a menpo ``.ljson`` landmark file (versions 1, 2, 3).

    Parameters
    ----------
    path : str or Path
    n_points : int, optional
        Expected number of points.
    allow_missing : bool, optional
        Return ``null`` points as NaN instead of raising.
    return_labels : bool, optional
        Also return the labels, ``{label: indices}``, and the connectivity.

    Returns
    -------
    points : (n_points, 2) float64 array
        (x, y), 0-based pixel centres (menpo's convention, axes swapped).
    labels : dict of str to list of int
        Only with ``return_labels``.
    connectivity : (E, 2) int array
        Only with ``return_labels``.
    """
    path = Path(path)
    text = _read_text(path)
    try:
        d = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{path}: not JSON: {exc}") from None
    pts, labels, conn = _ljson_shape(path, d)
    p = _finish(path, _ljson_points(path, pts), allow_missing=allow_missing, n_points=n_points)
    if return_labels:
        return p, labels, np.asarray(conn, dtype=np.int64).reshape(-1, 2)
    return p


def write_ljson(path, points, *, labels=None, connectivity=None, group="LJSON") -> None:
    """Write a menpo ``.ljson`` file (version 3), NaN points as ``null``.

    Parameters
    ----------
    path : str or Path
    points : (n_points, 2) array_like
        (x, y), 0-based pixel centres.
    labels : dict of str to sequence of int, optional
        Semantic groups (e.g. ``LandmarkScheme.groups``).
    connectivity : (E, 2) array_like of int, optional
        Edges (e.g. ``LandmarkScheme.edges``).
    """
    p = _check_points(points, allow_missing=True)
    yx = [[None if math.isnan(v) else float(v) for v in (y, x)] for x, y in p]
    conn = [] if connectivity is None else np.asarray(connectivity, np.int64).reshape(-1, 2).tolist()
    labs = [{"label": str(k), "mask": [int(i) for i in v]} for k, v in (labels or {}).items()]
    d = {"version": 3, "groups": {group: {"landmarks": {"points": yx, "connectivity": conn},
                                           "labels": labs}}}
    _atomic_write_text(path, json.dumps(d, indent=1) + "\n")


# --------------------------------------------------------------------------- .asf


def _image_size_beside(path, host):
    import cv2

    cand = []
    if host:
        cand.append(path.with_name(host))
    cand += [path.with_suffix(s) for s in (".jpg", ".png", ".bmp")]
    for c in cand:
        if c.is_file():
            img = cv2.imread(str(c), cv2.IMREAD_UNCHANGED)
            if img is not None:
                return img.shape[1], img.shape[0]
    raise ValueError(f"{path}: .asf coordinates are relative to the image size; pass "
                     "image_size=(width, height) (no host image found beside the file)")


def _image_size(image_size):
    """``(width, height)`` as floats, checked positive."""
    try:
        w, h = (float(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size: expected (width, height), got {image_size!r}") from None
    if not (0 < w < np.inf and 0 < h < np.inf):
        raise ValueError(f"image_size: expected positive (width, height), got {image_size}")
    return w, h


def _asf_lines(path, text):
    """An ``.asf`` file's data lines (comments and blank lines dropped) and the point count the first declares."""
    data = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    data = [ln for ln in data if ln]
    if not data:
        raise ValueError(f"{path}: not an .asf file: no data lines")
    try:
        declared = int(data[0])
    except ValueError:
        raise ValueError(f"{path}: not an .asf file: first data line {data[0][:40]!r} is not "
                         "the number of points") from None
    if declared < 1:
        raise ValueError(f"{path}: not an .asf file: it declares {declared} points")
    if len(data) < 1 + declared:
        raise ValueError(f"{path}: header says {declared} points, the file has {len(data) - 1} lines")
    return data, declared


def _asf_fields(path, lines):
    """The ``(n_points, k)`` float array of an ``.asf`` file's point lines (7 fields or more, as many on each)."""
    rows = []
    for k, ln in enumerate(lines):
        parts = ln.split()
        if len(parts) < 7 or (rows and len(parts) != len(rows[0])):
            raise ValueError(f"{path}: point {k}: expected 7 fields "
                             f"'<path> <type> <x> <y> <point> <from> <to>', got {ln[:60]!r}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            raise ValueError(f"{path}: point {k}: not numbers: {ln[:60]!r}") from None
    r = np.asarray(rows, dtype=np.float64)
    if np.isnan(r).any() or np.isinf(r).any():
        raise ValueError(f"{path}: NaN or infinite values")
    return r


def read_asf(path, *, image_size=None, n_points=None, return_info=False):
    """Read an IMM ``.asf`` shape file.

    Parameters
    ----------
    path : str or Path
    image_size : (int, int), optional
        ``(width, height)`` of the image; by default the host image named in the
        file (or beside it) is opened to get it.
    n_points : int, optional
        Expected number of points.
    return_info : bool, optional
        Also return a dict with ``paths``, ``types``, ``connects_from``,
        ``connects_to`` (``(n_points,)`` int arrays), ``host_image`` and ``extra``
        (``(n_points, k)`` float array of any columns after the seventh; some IMM
        files carry three).

    Returns
    -------
    points : (n_points, 2) float64 array
        (x, y) = (x_rel * width, y_rel * height).
    info : dict
        Only with ``return_info``.
    """
    path = Path(path)
    data, declared = _asf_lines(path, _read_text(path))
    r = _asf_fields(path, data[1:1 + declared])
    host = data[1 + declared] if len(data) > 1 + declared else None
    if image_size is None:
        image_size = _image_size_beside(path, host)
    w, h = _image_size(image_size)
    p = _finish(path, r[:, 2:4] * [w, h], allow_missing=False, n_points=n_points)
    if return_info:
        info = {"paths": r[:, 0].astype(np.int64), "types": r[:, 1].astype(np.int64),
                "connects_from": r[:, 5].astype(np.int64), "connects_to": r[:, 6].astype(np.int64),
                "host_image": host, "extra": r[:, 7:]}
        return p, info
    return p


def write_asf(path, points, *, image_size, paths=None, types=None, connects_from=None,
              connects_to=None, host_image=None, extra=None) -> None:
    """Write an IMM ``.asf`` shape file.

    Parameters
    ----------
    path : str or Path
    points : (n_points, 2) array_like
        (x, y) pixel coordinates; written relative to ``image_size``.
    image_size : (int, int)
        ``(width, height)``.
    paths, types, connects_from, connects_to : (n_points,) array_like of int, optional
        The ASF per-point fields (see :func:`read_asf`'s ``info``); default: one
        open path 0, type 0, each point joined to its neighbours.
    host_image : str, optional
        The image file name written at the end.
    extra : (n_points, k) array_like, optional
        Extra columns written after the seventh (see :func:`read_asf`).
    """
    p = _check_points(points)
    n = len(p)
    w, h = _image_size(image_size)
    idx = np.arange(n)

    def field(v, default, name):
        a = np.asarray(default if v is None else v, dtype=np.int64)
        if a.shape != (n,):
            raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
        return a

    pa = field(paths, np.zeros(n), "paths")
    ty = field(types, np.zeros(n), "types")
    cf = field(connects_from, np.maximum(idx - 1, 0), "connects_from")
    ct = field(connects_to, np.minimum(idx + 1, n - 1), "connects_to")
    ex = np.zeros((n, 0)) if extra is None else np.asarray(extra, dtype=np.float64).reshape(n, -1)
    rel = p / [w, h]
    out = io.StringIO()
    out.write("######################################################################\n#\n"
              "#    AAM Shape File  -  written by facedisk\n#\n"
              "######################################################################\n\n"
              f"#\n# number of model points\n#\n{n}\n\n#\n# model points\n#\n"
              "# format: <path#> <type> <x rel.> <y rel.> <point#> <connects from> <connects to>\n#\n")
    for i in range(n):
        tail = "".join(f"\t{v:.2f}" for v in ex[i])
        out.write(f"{pa[i]} \t{ty[i]} \t{rel[i, 0]:.8f} \t{rel[i, 1]:.8f} \t{i} \t{cf[i]} \t{ct[i]}"
                  f"{tail}\n")
    out.write("\n#\n# host image\n#\n")
    if host_image:
        out.write(f"{host_image}\n")
    _atomic_write_text(path, out.getvalue())


# --------------------------------------------------------------------------- CSV


def read_csv(path, *, n_points=None, allow_missing=False):
    """Read a landmark CSV: a ``frame,x0,y0,x1,y1,...`` header then one row per frame.

    Parameters
    ----------
    path : str or Path
    n_points : int, optional
        Expected number of points per row.
    allow_missing : bool, optional
        Accept empty / ``nan`` cells (NaN); by default they are an error.

    Returns
    -------
    frames : (K,) int64 array
        The frame of each row.
    landmarks : (K, n_points, 2) float64 array
        (x, y), 0-based pixel centres.
    """
    path = Path(path)
    text = _read_text(path)
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise ValueError(f"{path}: not a landmark CSV ({exc})") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    head = [c.strip().lower() for c in rows[0]]
    if len(head) < 3 or head[0] != "frame" or (len(head) - 1) % 2:
        raise ValueError(f"{path}: not a landmark CSV: expected a header 'frame,x0,y0,x1,y1,...', "
                         f"got {','.join(rows[0])[:60]!r}")
    n = (len(head) - 1) // 2
    if n_points is not None and n != n_points:
        raise ValueError(f"{path}: expected {n_points} points, the header has {n}")
    frames, vals = [], []
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != len(head):
            raise ValueError(f"{path}: line {k}: expected {len(head)} fields, got {len(r)}")
        try:
            frames.append(int(r[0]))
            vals.append([float(c) if c.strip() else math.nan for c in r[1:]])
        except ValueError:
            raise ValueError(f"{path}: line {k}: not numbers: {','.join(r)[:60]!r}") from None
        if abs(frames[-1]) >= 2**63:
            raise ValueError(f"{path}: line {k}: the frame number is too large ({len(r[0].strip())} digits)")
    if not frames:
        raise ValueError(f"{path}: no rows after the header")
    f = np.asarray(frames, dtype=np.int64)
    if len(np.unique(f)) != len(f):
        raise ValueError(f"{path}: repeated frame numbers")
    lm = np.asarray(vals, dtype=np.float64).reshape(len(f), n, 2)
    if np.isinf(lm).any():
        raise ValueError(f"{path}: infinite coordinates")
    if not allow_missing and np.isnan(lm).any():
        bad = f[np.isnan(lm).any(axis=(1, 2))].tolist()
        raise ValueError(f"{path}: missing (NaN or empty) coordinates in frames {bad[:10]}")
    return f, lm


def write_csv(path, landmarks, *, frames=None) -> None:
    """Write a landmark CSV (see :func:`read_csv`); NaN as empty cells.

    Parameters
    ----------
    path : str or Path
    landmarks : (K, n_points, 2) or (n_points, 2) array_like
    frames : (K,) array_like of int, optional
        Frame of each row; default ``0 .. K-1``.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim == 2:
        lm = lm[None]
    if lm.ndim != 3 or lm.shape[2] != 2 or lm.shape[1] == 0:
        raise ValueError(f"landmarks: expected a (K, n_points, 2) array, got shape {lm.shape}")
    if np.isinf(lm).any():
        raise ValueError("landmarks: infinite coordinates")
    f = np.arange(len(lm)) if frames is None else np.asarray(frames, dtype=np.int64)
    if f.shape != (len(lm),):
        raise ValueError(f"frames: expected shape ({len(lm)},), got {f.shape}")
    n = lm.shape[1]
    out = io.StringIO()
    out.write("frame," + ",".join(f"x{i},y{i}" for i in range(n)) + "\n")
    for k, shape in zip(f, lm.reshape(len(lm), -1)):
        out.write(f"{int(k)}," + ",".join("" if math.isnan(v) else repr(float(v)) for v in shape) + "\n")
    _atomic_write_text(path, out.getvalue())


# --------------------------------------------------------------------------- by suffix


def read_landmarks(path, **kwargs) -> np.ndarray:
    """Read one shape from a ``.pts``, ``.ljson`` or ``.asf`` file (by suffix)."""
    suffix = Path(path).suffix.lower()
    readers = {".pts": read_pts, ".ljson": read_ljson, ".asf": read_asf}
    if suffix not in readers:
        raise ValueError(f"{path}: unsupported landmark format {suffix!r} "
                         "(expected .pts, .ljson or .asf)")
    return readers[suffix](path, **kwargs)


def write_landmarks(path, points, **kwargs) -> None:
    """Write one shape to a ``.pts``, ``.ljson`` or ``.asf`` file (by suffix)."""
    suffix = Path(path).suffix.lower()
    writers = {".pts": write_pts, ".ljson": write_ljson, ".asf": write_asf}
    if suffix not in writers:
        raise ValueError(f"{path}: unsupported landmark format {suffix!r} "
                         "(expected .pts, .ljson or .asf)")
    writers[suffix](path, points, **kwargs)

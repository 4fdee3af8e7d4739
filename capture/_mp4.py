"""The frames an MP4/QuickTime file presents: its video sample table read through its edit list.

A phone's mp4 often holds more video samples than it shows: the edit list (``elst``) starts
presentation a few frames in (B-frame delay) or ends it early. Players, and FFmpeg's decoder
behind OpenCV, show only the samples inside the edits, while the container's sample count
(what ``CAP_PROP_FRAME_COUNT`` reports) includes them all. :func:`presented_frame_count` counts
the frames as players do, so that a complete file is not mistaken for a truncated one.

Only the ``moov`` box is read (ISO/IEC 14496-12: ``mvhd``, ``trak/edts/elst``,
``mdia/mdhd``, ``mdia/hdlr``, ``stbl/stts``, ``stbl/ctts``).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

__all__ = ["presented_frame_count"]

#: The largest ``moov`` box read (bytes); larger ones are not parsed.
MAX_MOOV = 256 * 1024 * 1024


def _boxes(data: bytes, start: int, end: int):
    """``(type, payload_start, box_end)`` of the boxes in ``data[start:end]``."""
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack_from(">I4s", data, pos)
        head = 8
        if size == 1:
            if pos + 16 > end:
                return
            size, head = struct.unpack_from(">Q", data, pos + 8)[0], 16
        elif size == 0:
            size = end - pos
        if size < head or pos + size > end:
            return
        yield kind, pos + head, pos + size
        pos += size


def _child(data: bytes, start: int, end: int, kind: bytes):
    for k, a, b in _boxes(data, start, end):
        if k == kind:
            return a, b
    return None


def _path(data: bytes, start: int, end: int, *kinds: bytes):
    span = (start, end)
    for kind in kinds:
        span = _child(data, span[0], span[1], kind)
        if span is None:
            return None
    return span


def _read_moov(path: Path):
    """The ``moov`` box's bytes (or None: absent, too large, or a fragmented file)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        pos = 0
        while pos + 8 <= size:
            f.seek(pos)
            head = f.read(16)
            n, kind = struct.unpack_from(">I4s", head)
            hl = 8
            if n == 1 and len(head) >= 16:
                n, hl = struct.unpack_from(">Q", head, 8)[0], 16
            elif n == 0:
                n = size - pos
            if n < hl:
                return None
            if kind == b"moof":
                return None  # fragmented: the sample tables are spread over fragments
            if kind == b"moov":
                if n > MAX_MOOV:
                    return None
                f.seek(pos)
                data = f.read(n)
                return data if len(data) == n else None
            pos += n
    return None


def _timescale(data: bytes, span) -> int:
    """The timescale of an ``mvhd`` or ``mdhd`` box (version 0 or 1)."""
    a = span[0]
    return struct.unpack_from(">I", data, a + (20 if data[a] == 1 else 12))[0]


def _sample_times(data: bytes, stbl) -> np.ndarray:
    """The presentation time of every sample, in the media's timescale."""
    a, _ = _child(data, *stbl, b"stts")
    (n,) = struct.unpack_from(">I", data, a + 4)
    runs = np.frombuffer(data, ">u4", 2 * n, a + 8).reshape(n, 2).astype(np.int64)
    dur = np.repeat(runs[:, 1], runs[:, 0])
    dts = np.concatenate([[0], np.cumsum(dur)[:-1]])
    ctts = _child(data, *stbl, b"ctts")
    if ctts is not None:
        c = ctts[0]
        (m,) = struct.unpack_from(">I", data, c + 4)
        crun = np.frombuffer(data, ">u4", 2 * m, c + 8).reshape(m, 2)
        offsets = np.repeat(crun[:, 1].astype(np.uint32).view(np.int32).astype(np.int64), crun[:, 0])
        if len(offsets) == len(dts):
            dts = dts + offsets
    return dts


def _edits(data: bytes, trak):
    """``(segment_duration, media_time)`` of each edit (movie and media timescales), or None."""
    span = _path(data, *trak, b"edts", b"elst")
    if span is None:
        return None
    a = span[0]
    version = data[a]
    (n,) = struct.unpack_from(">I", data, a + 4)
    fmt, step = (">Qq", 20) if version == 1 else (">Ii", 12)
    return [struct.unpack_from(fmt, data, a + 8 + i * step) for i in range(n)]


def _video_trak(data: bytes, moov):
    for kind, a, b in _boxes(data, *moov):
        if kind != b"trak":
            continue
        hdlr = _path(data, a, b, b"mdia", b"hdlr")
        if hdlr is not None and data[hdlr[0] + 8:hdlr[0] + 12] == b"vide":
            return a, b
    return None


def _count(data: bytes) -> int | None:
    moov = (8, len(data))
    if _child(data, *moov, b"mvex") is not None:
        return None  # fragmented
    trak = _video_trak(data, moov)
    if trak is None:
        return None
    mdia = _child(data, *trak, b"mdia")
    stbl = _path(data, *mdia, b"minf", b"stbl")
    pts = _sample_times(data, stbl)
    edits = _edits(data, trak)
    if not edits:
        return len(pts)
    movie_scale = _timescale(data, _child(data, *moov, b"mvhd"))
    media_scale = _timescale(data, _child(data, *mdia, b"mdhd"))
    shown = np.zeros(len(pts), bool)
    for seg, start in edits:
        if start < 0:
            continue  # an empty edit: a pause before the media starts
        end = start + seg * media_scale / movie_scale if seg > 0 else np.inf
        shown |= (pts >= start) & (pts < end)  # as FFmpeg: a frame that starts before the edit is not shown
    return int(shown.sum())


def presented_frame_count(path) -> int | None:
    """The number of video frames an MP4/MOV presents (its edit list applied), or None.

    Parameters
    ----------
    path : str or Path
        An ``.mp4``, ``.mov``, ``.m4v`` or ``.3gp`` file.

    Returns
    -------
    count : int or None
        None when the file cannot be read this way (no ``moov``, a fragmented file, no
        video track, a damaged table): the caller then relies on the container's count.
    """
    try:
        data = _read_moov(Path(path))
        return None if data is None else _count(data)
    except (OSError, struct.error, ValueError, TypeError, IndexError):
        return None

"""The session store: one crash-safe HDF5 file per recorded or imported video.

A session keeps everything known about the frames of one video: the video
reference (path, sha256, frame count, rate, size), per-frame timestamps, the
landmarks ``(n_frames, n_points, 2)`` float32 (NaN for none), a per-frame
status (:class:`Status`), confidence and who/what set it when, the landmark
scheme, an append-only history of edits, a "to review" set, free-form JSON
metadata and the tracker's iterations. The layout is in ``docs/session_format.md``.

Crash safety
------------
HDF5 files are not crash-safe, so the ``.h5`` file is only ever written whole
(to a temporary file, fsynced, then renamed over the old one). Edits go to an
append-only journal beside it (``SESSION.h5.journal``): each edit is one
checksummed record, fsynced before the mutating call returns. Opening replays
the journal over the ``.h5`` file (a torn last record, from a crash in the
middle of a write, is ignored: it was never acknowledged); closing compacts the
journal into a new ``.h5`` file. A SIGKILL at any moment therefore leaves the
session readable with every edit whose call returned. ``with session.batch():``
groups edits into one journal write (acknowledged when the block exits).

One process at a time may open a session for writing (``mode="r+"``); readers
(``mode="r"``) see the state as of their opening.
"""

from __future__ import annotations

import base64
import contextlib
import enum
import errno
import hashlib
import io
import json
import logging
import os
import re
import struct
import time
import uuid
import weakref
import zlib
from pathlib import Path

import numpy as np

from ._checks import check_rate

__all__ = ["Session", "Status", "SCHEMA_VERSION", "SessionExistsError", "check_replaceable", "sha256_of",
           "remove_stale_temp", "temp_path"]

SCHEMA_VERSION = 1
_JOURNAL_MAGIC = b"FDJ1"
_JOURNAL_HEADER = struct.Struct("<4s16sQ")  # magic, session uuid, generation
_RECORD = struct.Struct("<II")  # payload length, crc32
#: After the HDF5 bytes of a session file: magic and the crc32 of everything before it (HDF5
#: ignores bytes past its end), so that a damaged file is refused instead of read wrong.
_TRAILER = struct.Struct("<4sI")
_TRAILER_MAGIC = b"FDCK"
#: Compact automatically when the journal grows past this many bytes.
COMPACT_BYTES = 32 * 1024 * 1024
#: Test hook: ``_crash_hook(point, **info)`` is called at the crash-critical points
#: ("journal_write" with fd and data, "h5_written", "h5_replaced"); None in normal use.
_crash_hook = None
#: Notes for the person at the keyboard (a lock taken over, a quarantined journal record);
#: the command line prints them as ``facedisk CMD: note: ...``.
_log = logging.getLogger("facedisk.capture")
#: Sessions this process holds open for writing (their lock and journal descriptors are
#: closed in forked children, which must never keep a session locked after their parent died).
_WRITERS: "weakref.WeakSet[Session]" = weakref.WeakSet()


class Status(enum.IntEnum):
    """Per-frame landmark status, stored as uint8."""

    NONE = 0
    MANUAL = 1
    TRACKED = 2
    CORRECTED = 3
    REJECTED = 4
    #: A generic landmarker's proposal (``facedisk prelabel``): never training data, never
    #: written over MANUAL/CORRECTED frames; accepting it makes the frame MANUAL.
    PROPOSED = 5


#: Statuses a person set: automatic writers may not overwrite them unless forced.
PROTECTED = (Status.MANUAL, Status.CORRECTED)
#: Statuses automatic writers set.
AUTOMATIC = (Status.TRACKED, Status.REJECTED, Status.PROPOSED)


# --------------------------------------------------------------------------- helpers


def sha256_of(path, *, progress=None) -> str:
    """SHA-256 hex digest of a file, or of a folder's images (names and contents)."""
    from ._sources import list_image_files

    path = Path(path)
    h = hashlib.sha256()
    if path.is_dir():
        for p in list_image_files(path):
            h.update(p.name.encode() + b"\0")
            h.update(bytes.fromhex(sha256_of(p)))
        return h.hexdigest()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(str(path), os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


#: Temporary names of facedisk's atomic writers: ``.NAME.tmp-PID-HEX`` (sessions, journals),
#: ``.NAME.tmp-PID`` (bundles), ``.NAME.tmpPID`` (landmark files), ``.NAME.tmp-PID.npy``
#: (exports) and the PID-less ``.NAME.tmp.npy`` of older exports.
_TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.tmp(?:-?(?P<pid>\d+)(?:-[0-9a-z]{1,32})?(?:\.npy)?|\.npy)$")


def temp_path(path, suffix: str = "") -> Path:
    """A temporary name beside ``path`` that carries this process's PID (``.NAME.tmp-PID-HEX``).

    :func:`remove_stale_temp` removes such files once their process has ended.
    """
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}{suffix}")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def _open_anywhere(path: Path) -> bool:
    """Whether a process we can see has ``path`` open (Linux ``/proc``; elsewhere: assume so)."""
    proc = Path("/proc")
    if not (proc / "self" / "fd").is_dir():
        return True
    target = str(path.resolve())
    for fd_dir in proc.glob("[0-9]*/fd"):
        try:
            if any(os.readlink(fd) == target for fd in fd_dir.iterdir()):
                return True
        except OSError:
            continue
    return False


def remove_stale_temp(folder) -> list:
    """Remove the temporary files that ended facedisk processes left in ``folder``.

    A file named as facedisk's writers name their temporary files (``.S.h5.tmp-PID-HEX``,
    ``.S.h5.journal.tmp-PID-HEX``, ``.B.h5.tmp-PID``, ``.X.npy.tmp-PID.npy``) is removed when
    process PID no longer exists; one without a PID (``.X.npy.tmp.npy``) when no process has it
    open. Files of live processes are left alone.

    Parameters
    ----------
    folder : str or Path

    Returns
    -------
    removed : list of Path
    """
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _TEMP_NAME.match(p.name)
        if m is None or p.is_symlink() or not p.is_file():
            continue
        pid = m.group("pid")
        if (_pid_alive(int(pid)) if pid is not None else _open_anywhere(p)):
            continue
        with contextlib.suppress(OSError):
            p.unlink()
            removed.append(p)
    if removed:
        _log.info("%s: removed %d temporary file(s) of ended processes: %s", folder, len(removed),
                  ", ".join(p.name for p in removed))
    return removed


def _b64(a: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")


def _unb64(s: str, dtype, shape) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype=dtype).reshape(shape).copy()


#: The metadata key of the frames a person marked occluded (:meth:`Session.set_occluded`).
OCCLUDED_KEY = "occluded"


def _ranges(frames: np.ndarray) -> list:
    """Sorted unique frames as half-open runs ``[[start, stop], ...]``."""
    f = np.unique(frames)
    if f.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(f) != 1)
    starts = np.r_[f[0], f[breaks + 1]]
    stops = np.r_[f[breaks], f[-1]] + 1
    return [[int(a), int(b)] for a, b in zip(starts, stops)]


def _unranges(r) -> np.ndarray:
    if not r:
        return np.zeros(0, np.int64)
    return np.concatenate([np.arange(a, b, dtype=np.int64) for a, b in r])


def _confidences(values, shape, name: str, *, broadcast: bool = True) -> np.ndarray:
    """``values`` as float32 of ``shape`` (broadcast from a scalar where ``broadcast``), each in [0, 1] or NaN
    (none); a ValueError naming ``name`` otherwise."""
    try:
        c = np.asarray(values, dtype=np.float32)
        c = np.broadcast_to(c, shape) if broadcast else c
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers in [0, 1] of shape {shape}, got "
                         f"{np.shape(values)} {type(values).__name__}") from None
    if c.shape != tuple(shape):
        raise ValueError(f"{name}: expected shape {tuple(shape)}, got {c.shape}")
    bad = ~np.isnan(c) & ~((c >= 0) & (c <= 1))
    if bad.any():
        raise ValueError(f"{name}: expected values in [0, 1] (NaN: none), got {float(c[bad][0]):g}")
    return c


def _frames_list(frames, limit=20) -> str:
    f = [int(v) for v in frames]
    s = ", ".join(map(str, f[:limit]))
    return s + (f", ... ({len(f)} frames)" if len(f) > limit else "")


def _json_ok(obj, name):
    try:
        return json.loads(json.dumps(obj, allow_nan=True))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected JSON-serialisable data, got {exc}") from None


def _replace_file(path: Path, data: bytes, *, hooks: bool) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync it, rename it over ``path``."""
    tmp = temp_path(path)
    try:
        fd = os.open(str(tmp), os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        if hooks and _crash_hook is not None:
            _crash_hook("h5_written")
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        if hooks and _crash_hook is not None:
            _crash_hook("h5_replaced")
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _disk_full(exc: OSError, message: str) -> OSError:
    """``exc`` itself, or, when the disk is full, an ``OSError`` saying ``message`` (its errno kept)."""
    if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
        return exc
    full = OSError(message)
    full.errno = exc.errno
    return full


def _read_pid(fd: int):
    """The PID written in a lock file, or None."""
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _holder_text(pid) -> str:
    if pid is None:
        return ""
    if _pid_alive(pid):
        return f" (process {pid}{_command_of(pid)})"
    return (f" (process {pid} has ended, but a process it started still holds the lock; "
            "the lock is free once that one ends)")


def _command_of(pid: int) -> str:
    """``": facedisk track S.h5"``: what process ``pid`` runs (Linux), or ``""``."""
    try:
        words = Path(f"/proc/{pid}/cmdline").read_bytes().decode("utf-8", "replace").split("\0")
    except OSError:
        return ""
    words = [w for w in words if w]
    names = [Path(w).name for w in words]
    if "facedisk" in names:  # the console script, or python -m facedisk
        words = words[names.index("facedisk"):]
        words[0] = "facedisk"
    elif words:
        words[0] = names[0]
    text = " ".join(words)
    return f": {text[:80]}{'...' if len(text) > 80 else ''}" if text else ""


def _forget_writers_in_child() -> None:
    """After ``fork``: the child must not keep its parent's sessions locked or write to them."""
    for s in list(_WRITERS):
        s._release_in_child()


if hasattr(os, "register_at_fork"):  # POSIX
    os.register_at_fork(after_in_child=_forget_writers_in_child)


# --------------------------------------------------------------------------- state


class _State:
    """In-memory content of a session (what the .h5 file plus journal describe)."""

    def __init__(self):
        self.uuid = b""
        self.generation = 0
        self.video = {}
        self.timestamps = np.zeros(0)
        self.frame_numbers = None
        self.pts = None
        self.monotonic = None
        self.scheme_json = ""
        self.landmarks = np.zeros((0, 0, 2), np.float32)
        self.status = np.zeros(0, np.uint8)
        self.confidence = np.zeros(0, np.float32)
        self.point_confidence = None  # (n_frames, n_points) float32 once a tracker stores any
        self.set_by = []
        self.set_at = np.zeros(0)
        self.history = []
        self.review = {}
        self.metadata = {}
        self.iterations = []
        self.created = 0.0

    def _set_point_confidence(self, frames, encoded) -> None:
        """The per-point confidence of ``frames`` from a record (NaN where the record has none)."""
        if encoded is None and self.point_confidence is None:
            return
        if self.point_confidence is None:
            self.point_confidence = np.full(self.landmarks.shape[:2], np.nan, np.float32)
        self.point_confidence[frames] = (np.nan if encoded is None else
                                         _unb64(encoded, "<f4", (len(frames), self.landmarks.shape[1])))

    # -- records (one per edit; replayed from the journal)
    def apply(self, rec: dict) -> None:
        """Apply one journal record to the state (its ``op``'s change, who set the frames and when, the
        history entry)."""
        op = rec["op"]
        frames = _unranges(rec["frames"]) if "frames" in rec else None
        change = getattr(self, f"_apply_{op}", None)
        if change is None:
            raise ValueError(f"unknown journal record {op!r}")
        change(rec, frames)
        if frames is not None and op in ("landmarks", "status", "clear"):
            for f in frames.tolist():
                self.set_by[f] = rec["source"]
            self.set_at[frames] = rec["time"]
        self.history.append(_history_entry(rec))

    def _apply_landmarks(self, rec, frames):
        n_p = self.landmarks.shape[1]
        self.landmarks[frames] = _unb64(rec["points"], "<f4", (len(frames), n_p, 2))
        self.status[frames] = rec["status"]
        if rec.get("confidence") is not None:
            self.confidence[frames] = _unb64(rec["confidence"], "<f4", (len(frames),))
        else:
            self.confidence[frames] = np.nan
        self._set_point_confidence(frames, rec.get("point_confidence"))

    def _apply_status(self, rec, frames):
        self.status[frames] = rec["status"]

    def _apply_clear(self, rec, frames):
        self.landmarks[frames] = np.nan
        self.status[frames] = Status.NONE
        self.confidence[frames] = np.nan
        self._set_point_confidence(frames, None)

    def _apply_review(self, rec, frames):
        for f, r in zip(frames.tolist(), rec["reasons"]):
            self.review[f] = r

    def _apply_unreview(self, rec, frames):
        for f in frames.tolist():
            self.review.pop(f, None)

    def _apply_metadata(self, rec, frames):
        self.metadata.update(rec["update"])
        for k in rec.get("remove", []):
            self.metadata.pop(k, None)

    def _apply_iteration(self, rec, frames):
        self.iterations.append(rec["data"])

    def _apply_scheme(self, rec, frames):
        self.scheme_json = rec["scheme"]
        n_p = len(json.loads(rec["scheme"])["point_names"])
        if n_p != self.landmarks.shape[1]:
            n = self.landmarks.shape[0]
            self.landmarks = np.full((n, n_p, 2), np.nan, np.float32)
            self.point_confidence = None

    # -- HDF5
    def h5_image(self) -> bytes:
        """The whole HDF5 file of this state, made in memory (HDF5 never writes to the disk)."""
        import h5py

        with h5py.File(f"facedisk-session-{uuid.uuid4().hex}.h5", "w", driver="core",
                       backing_store=False, libver="earliest") as f:
            self._write_into(f)
            f.flush()
            image = f.id.get_file_image()
        return image + _TRAILER.pack(_TRAILER_MAGIC, zlib.crc32(image))

    def _write_into(self, f) -> None:
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["format"] = SESSION_FORMAT
        f.attrs["uuid"] = self.uuid.hex()
        f.attrs["generation"] = self.generation
        f.attrs["created"] = self.created
        f.attrs["modified"] = time.time()
        self._write_video(_group(f, "video"))
        self._write_frames(_group(f, "frames"))
        _json_lines(_group(f, "history"), "entries", self.history)
        r = _group(f, "review")
        keys = sorted(self.review)
        r.create_dataset("frames", data=np.array(keys, dtype=np.int64))
        _strings(r, "reasons", [self.review[k] for k in keys])
        _group(f, "metadata").create_dataset("json", data=json.dumps(self.metadata), dtype=_str_t())
        _json_lines(_group(f, "iterations"), "entries", self.iterations)

    def _write_video(self, v) -> None:
        for k, val in self.video.items():
            v.attrs[k] = val
        v.create_dataset("timestamps", data=self.timestamps.astype(np.float64))
        if self.monotonic is not None:
            v.create_dataset("monotonic", data=self.monotonic.astype(np.float64))
        if self.pts is not None:
            v.create_dataset("pts", data=self.pts.astype(np.float64))
        if self.frame_numbers is not None:
            v.create_dataset("frame_numbers", data=self.frame_numbers.astype(np.int64))

    def _write_frames(self, g) -> None:
        g.create_dataset("scheme", data=self.scheme_json, dtype=_str_t())
        g.attrs["scheme_name"] = json.loads(self.scheme_json)["name"]
        chunks = (min(256, max(1, len(self.status))),) + self.landmarks.shape[1:]
        g.create_dataset("landmarks", data=self.landmarks, chunks=chunks,
                         compression="gzip", compression_opts=1)
        g.create_dataset("status", data=self.status)
        g.create_dataset("confidence", data=self.confidence)
        if self.point_confidence is not None:
            g.create_dataset("point_confidence", data=self.point_confidence.astype(np.float16), chunks=chunks[:2],
                             compression="gzip", compression_opts=1)
        _strings(g, "set_by", self.set_by)
        g.create_dataset("set_at", data=self.set_at)

    @classmethod
    def read_h5(cls, path: Path) -> "_State":
        """The state saved in ``path``; a damaged or foreign file is a ``ValueError`` naming it (and,
        for a damaged one, the dataset or attribute that is wrong)."""
        import h5py

        s = cls()
        try:
            f = h5py.File(io.BytesIO(_checked_bytes(path)), "r")
        except OSError as exc:
            raise ValueError(f"{path}: not a readable HDF5 session file ({exc})") from None
        with f:
            _check_header(f, path)
            try:
                s._read_from(f)
            except _Bad as exc:
                raise ValueError(f"{path}: {exc}") from None
            except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes h5py or numpy raise
                raise ValueError(f"{path}: damaged or incomplete session file ({exc})") from None
        n = len(s.status)
        if (s.landmarks.ndim != 3 or s.landmarks.shape[0] != n or s.timestamps.shape != (n,)
                or len(s.set_by) != n or s.confidence.shape != (n,) or s.set_at.shape != (n,)
                or int(s.video.get("n_frames", -1)) != n):
            raise ValueError(f"{path}: damaged session file: per-frame arrays disagree in length")
        return s

    def _read_from(self, f) -> None:
        """Read every dataset and attribute a session relies on, each checked (kind, dtype, shape):
        a wrong one is a :class:`_Bad` naming it, before anything is done with the session."""
        s = self
        uid = _attr(f, "uuid", str)
        try:
            s.uuid = bytes.fromhex(uid)
            if len(s.uuid) != 16:
                raise ValueError
        except ValueError:
            raise _Bad(f"/: attribute 'uuid': expected 32 hex digits, got {uid!r:.60}") from None
        s.generation = _attr(f, "generation", int)
        s.created = _attr(f, "created", float)
        dims = s._read_video(f)
        s._read_frames(f, dims)
        s._read_notes(f, dims)

    def _read_video(self, f) -> dict:
        """``/video``: its attributes and per-frame times; returns the sizes ``{"n_frames": n}``."""
        s = self
        v = _node(f, "video", group=True)
        s.video = {k: _attr_value(val) for k, val in v.attrs.items() if k != "schema_version"}
        for key, kind in _VIDEO_ATTRS:
            _attr(v, key, kind, optional=key == "metadata_frame_count")
        if s.video["kind"] not in ("file", "folder"):
            raise _Bad(f"/video: attribute 'kind': expected 'file' or 'folder', got {s.video['kind']!r:.60}")
        for key in ("n_frames", "size_bytes", "width", "height"):
            if s.video[key] < 0:
                raise _Bad(f"/video: attribute {key!r}: expected a count >= 0, got {s.video[key]}")
        if not (np.isfinite(s.video["fps"]) and s.video["fps"] > 0):
            raise _Bad(f"/video: attribute 'fps': expected a positive rate, got {s.video['fps']}")
        dims = {"n_frames": s.video["n_frames"]}
        s.timestamps = _numbers(f, "video/timestamps", "float64", "n_frames", dims)
        s.frame_numbers = _numbers(f, "video/frame_numbers", "int64", "n_frames", dims, optional=True)
        s.pts = _numbers(f, "video/pts", "float64", "n_frames", dims, optional=True)
        s.monotonic = _numbers(f, "video/monotonic", "float64", "n_frames", dims, optional=True)
        return dims

    def _read_frames(self, f, dims) -> None:
        """``/frames``: the scheme and the per-frame arrays (``dims`` gains ``n_points``)."""
        s = self
        g = _node(f, "frames", group=True)
        if "scheme" in g:
            s.scheme_json = _text(f, "frames/scheme")
        else:  # files of the first hour
            s.scheme_json = _attr(g, "scheme", str)
        dims["n_points"] = _scheme_points(s.scheme_json)
        s.landmarks = _numbers(f, "frames/landmarks", "float32", "n_frames,n_points,2", dims)
        s.status = _numbers(f, "frames/status", "uint8", "n_frames", dims)
        bad = s.status[~np.isin(s.status, [int(x) for x in Status])]
        if bad.size:
            raise _Bad(f"/frames/status: expected Status codes 0..{int(max(Status))}, got {bad[0]}")
        s.confidence = _numbers(f, "frames/confidence", "float32", "n_frames", dims)
        s.point_confidence = _numbers(f, "frames/point_confidence", "float32", "n_frames,n_points", dims,
                                      optional=True)  # sessions before per-point confidences
        s.set_by = _texts(f, "frames/set_by", "n_frames", dims)
        s.set_at = _numbers(f, "frames/set_at", "float64", "n_frames", dims)

    def _read_notes(self, f, dims) -> None:
        """The history, the frames to review, the metadata and the tracker's iterations."""
        s = self
        s.history = _json_objects(f, "history/entries")
        keys = _numbers(f, "review/frames", "int64", "n_review", {})
        dims["n_review"] = len(keys)
        outside = keys[(keys < 0) | (keys >= dims["n_frames"])]
        if outside.size:
            raise _Bad(f"/review/frames: expected frames 0 <= k < {dims['n_frames']}, got {outside[0]}")
        reasons = _texts(f, "review/reasons", "n_review", dims)
        s.review = dict(zip(keys.tolist(), reasons))
        m = _node(f, "metadata", group=True)
        meta = _text(f, "metadata/json") if "json" in m else _attr(m, "json", str)
        try:
            s.metadata = json.loads(meta)
        except ValueError:
            s.metadata = None
        if not isinstance(s.metadata, dict):
            raise _Bad("/metadata/json: expected a JSON object")
        s.iterations = _json_objects(f, "iterations/entries")


class _Bad(ValueError):
    """One dataset or attribute of a session file is missing or wrong (:meth:`_State.read_h5` adds the
    file's name)."""


#: The attributes of ``/video`` and their kinds (``metadata_frame_count`` may be absent).
_VIDEO_ATTRS = (("path", str), ("relpath", str), ("sha256", str), ("kind", str), ("size_bytes", int),
                ("n_frames", int), ("fps", float), ("width", int), ("height", int),
                ("metadata_frame_count", int))


def _attr_value(val):
    """An HDF5 attribute as a Python value (numpy scalars unwrapped, bytes decoded)."""
    if isinstance(val, np.ndarray) and val.ndim == 0 or isinstance(val, np.generic):
        val = val.item()
    return val.decode("utf-8", "replace") if isinstance(val, bytes) else val


def _attr(node, key, kind, *, optional=False):
    """Attribute ``key`` of ``node`` (a group or the file), checked to be of ``kind`` (str, int or float)."""
    where = node.name
    if key not in node.attrs:
        if optional:
            return None
        raise _Bad(f"{where}: attribute {key!r} missing")
    val = _attr_value(node.attrs[key])
    ok = (isinstance(val, str) if kind is str else
          isinstance(val, int) and not isinstance(val, bool) if kind is int else
          isinstance(val, (int, float)) and not isinstance(val, bool))
    if not ok:
        name = {str: "a string", int: "an integer", float: "a number"}[kind]
        raise _Bad(f"{where}: attribute {key!r}: expected {name}, got {val!r:.60}")
    return kind(val)


def _node(f, name, *, group=False, optional=False):
    """The group or dataset ``/name``; missing (or a dataset where a group belongs) is a :class:`_Bad`."""
    import h5py

    if name not in f:
        if optional:
            return None
        raise _Bad(f"/{name}: missing")
    node = f[name]
    if isinstance(node, h5py.Group) != group:
        raise _Bad(f"/{name}: expected {'a group' if group else 'a dataset'}, got "
                   f"{'a group' if isinstance(node, h5py.Group) else 'a dataset'}")
    return node


def _got(ds) -> str:
    kind = "strings" if _is_text(ds) else str(ds.dtype)
    return f"{kind} {ds.shape}"


def _shape_of(ds, name, expected: str, spec: str, dims: dict):
    """Check that dataset ``/name`` has the shape ``spec`` ("n_frames,n_points,2"; names from ``dims``,
    one not in ``dims`` any length); the message says ``expected`` (its dtype) and the shape."""
    want = [int(d) if d.isdigit() else dims.get(d) for d in spec.split(",")]
    if len(ds.shape) != len(want) or any(w is not None and w != g for w, g in zip(want, ds.shape)):
        sizes = ", ".join(f"{d} = {dims[d]}" for d in spec.split(",") if d in dims)
        raise _Bad(f"/{name}: expected {expected} ({spec}{',' if len(want) == 1 else ''})"
                   f"{f' ({sizes})' if sizes else ''}, got {_got(ds)}")


def _numbers(f, name, dtype: str, spec: str, dims: dict, *, optional=False):
    """Dataset ``/name`` as a ``dtype`` array, checked to hold numbers (an integer ``dtype``: integers)
    of the shape ``spec`` (see :func:`_shape_of`); None when ``optional`` and absent."""
    ds = _node(f, name, optional=optional)
    if ds is None:
        return None
    kinds = "iu" if np.dtype(dtype).kind in "iu" else "fiu"
    if _is_text(ds) or ds.dtype.kind not in kinds:
        raise _Bad(f"/{name}: expected {dtype} ({spec}{',' if ',' not in spec else ''}), got {_got(ds)}")
    _shape_of(ds, name, dtype, spec, dims)
    a = ds[()]
    if np.dtype(dtype).kind in "iu" and a.size and (a.min() < np.iinfo(dtype).min or a.max() > np.iinfo(dtype).max):
        raise _Bad(f"/{name}: values outside the range of {dtype} ({a.min()}..{a.max()})")
    return a.astype(dtype)


def _is_text(ds) -> bool:
    import h5py

    return h5py.check_string_dtype(ds.dtype) is not None


def _text(f, name) -> str:
    """Scalar string dataset ``/name``."""
    ds = _node(f, name)
    if not _is_text(ds) or ds.shape != ():
        raise _Bad(f"/{name}: expected a string (scalar), got {_got(ds)}")
    return ds.asstr()[()]


def _texts(f, name, spec: str, dims: dict) -> list:
    """1-D string dataset ``/name`` of the length ``spec`` names (see :func:`_shape_of`)."""
    ds = _node(f, name)
    if not _is_text(ds):
        raise _Bad(f"/{name}: expected strings ({spec},), got {_got(ds)}")
    _shape_of(ds, name, "strings", spec, dims)
    return ds.asstr()[()].tolist()


def _json_objects(f, name) -> list:
    """1-D string dataset ``/name`` of JSON objects, one each."""
    out = []
    for i, text in enumerate(_texts(f, name, "n", {})):
        try:
            obj = json.loads(text)
        except ValueError:
            obj = None
        if not isinstance(obj, dict):
            raise _Bad(f"/{name}: entry {i} is not a JSON object ({text!r:.40})")
        out.append(obj)
    return out


def _scheme_points(scheme_json: str) -> int:
    """The number of points of a session's stored scheme (checked to be a valid scheme)."""
    from ._schemes import LandmarkScheme

    try:
        d = json.loads(scheme_json)
    except ValueError as exc:
        raise _Bad(f"/frames/scheme: not a JSON scheme ({exc})") from None
    try:
        return LandmarkScheme.from_dict(d, source="/frames/scheme").n_points
    except ValueError as exc:
        msg = str(exc)
        raise _Bad(msg if msg.startswith("/frames/scheme") else f"/frames/scheme: {msg}") from None


def _checked_bytes(path: Path) -> bytes:
    """The bytes of a session file, its checksum verified (files without one are taken as they are)."""
    data = Path(path).read_bytes()
    if len(data) > _TRAILER.size and data[-_TRAILER.size:-4] == _TRAILER_MAGIC:
        (crc,) = struct.unpack_from("<I", data, len(data) - 4)
        if zlib.crc32(memoryview(data)[:-_TRAILER.size]) != crc:
            raise ValueError(f"{path}: damaged session file: its checksum does not match (the file changed "
                             "after facedisk wrote it)")
    return data


#: The ``format`` attribute of each kind of facedisk file, and what it is called.
SESSION_FORMAT = "facedisk-session"
_KINDS = {"facedisk-bundle": "a facedisk bundle", "facedisk-database": "a facedisk database"}


def _format_of(f):
    """The ``format`` attribute of an open HDF5 file as a string (None when it has none)."""
    fmt = f.attrs.get("format")
    return _attr_value(fmt) if fmt is not None else None


def _not_a_session(path, fmt) -> str:
    """Why a file whose ``format`` attribute is ``fmt`` is not a session (a one-line message naming it)."""
    if fmt is None:
        return f"{path}: not a facedisk session (no 'format' attribute)"
    if isinstance(fmt, str) and fmt.startswith("facedisk-"):
        kind = _KINDS.get(fmt, f"a facedisk file of another kind ({fmt!r})")
        return f"{path}: is {kind}, not a session"
    return f"{path}: not a facedisk session (its 'format' attribute is {fmt!r:.60})"


def _file_format(path):
    """``(True, format)`` of an HDF5 file (format None when it has none), ``(False, why)`` of another file."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return True, _format_of(f)
    except OSError as exc:
        return False, str(exc)


def _check_header(f, path) -> None:
    """Refuse a file that is not a facedisk session, or one of a newer schema."""
    fmt = _format_of(f)
    if fmt != SESSION_FORMAT:
        raise ValueError(_not_a_session(path, fmt))
    raw = f.attrs.get("schema_version")
    ver = np.asarray(raw).item() if np.ndim(raw) == 0 and raw is not None else None
    if not isinstance(ver, int) or isinstance(ver, bool):
        raise ValueError(f"{path}: damaged session file: schema_version is {raw!r}, expected an "
                         "integer")
    if ver > SCHEMA_VERSION:
        raise ValueError(f"{path}: session schema_version {ver} is newer than this "
                         f"facedisk understands ({SCHEMA_VERSION})")


class _Journal:
    """What a journal file holds: its header, the valid records, and where it is damaged.

    ``end`` is the offset after the last valid record (what follows is a torn tail, never
    acknowledged); ``damaged`` the byte ranges ``(start, stop)`` before ``end`` that are not
    valid records (corruption: later valid records exist, so these were once acknowledged).
    """

    def __init__(self, header, records, spans, end, size):
        self.header = header
        magic, self.uid, self.generation = _JOURNAL_HEADER.unpack(header)
        self.magic_ok = magic == _JOURNAL_MAGIC
        self.records, self.spans, self.end, self.size = records, spans, end, size
        self.header_damaged = False
        self.damaged = [(a, b) for (_, a), (b, _) in zip(spans[:-1], spans[1:]) if b > a]
        if spans and spans[0][0] > _JOURNAL_HEADER.size:
            self.damaged.insert(0, (_JOURNAL_HEADER.size, spans[0][0]))


def _record_at(data: bytes, pos: int):
    """The record starting at ``pos`` and the offset after it, or None when none is there."""
    if pos + _RECORD.size > len(data):
        return None
    length, crc = _RECORD.unpack_from(data, pos)
    start = pos + _RECORD.size
    payload = data[start:start + length]
    if len(payload) != length or zlib.crc32(payload) != crc or not payload.startswith(b'{"op": '):
        return None
    try:
        rec = json.loads(payload.decode("utf-8"))
    except ValueError:
        return None
    return (rec, start + length) if isinstance(rec, dict) else None


def _next_record(data: bytes, pos: int):
    """The first valid record after a damaged one at ``pos``: ``(offset, record, end)`` or None."""
    marker = b'{"op": '
    q = data.find(marker, pos + _RECORD.size + 1)
    while q != -1:
        hit = _record_at(data, q - _RECORD.size)
        if hit is not None:
            return (q - _RECORD.size,) + hit
        q = data.find(marker, q + 1)
    return None


def _read_journal(path: Path):
    """The :class:`_Journal` of ``path``, or None when absent or not a journal."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    if len(data) < _JOURNAL_HEADER.size:
        return None
    records, spans = [], []
    pos = _JOURNAL_HEADER.size
    while pos < len(data):
        hit = _record_at(data, pos)
        if hit is None:  # a torn tail, unless valid records follow (then: corruption)
            found = _next_record(data, pos)
            if found is None:
                break
            pos, *hit = found
        rec, stop = hit
        records.append(rec)
        spans.append((pos, stop))
        pos = stop
    end = spans[-1][1] if spans else _JOURNAL_HEADER.size
    journal = _Journal(data[:_JOURNAL_HEADER.size], records, spans, end, len(data))
    return journal if journal.magic_ok or records else None


def _header_damaged(journal: _Journal, state) -> bool:
    """Whether a journal whose header is not its session's (``state``) is that session's journal with
    one damaged header byte: its records are then not yet in the file (a stale journal's are)."""
    expected = _JOURNAL_HEADER.pack(_JOURNAL_MAGIC, state.uuid, state.generation)
    if sum(a != b for a, b in zip(journal.header, expected)) != 1 or not journal.records:
        return False
    saved = {(e.get("time"), e.get("op")) for e in state.history}
    return any((r.get("time"), r.get("op")) not in saved for r in journal.records)


# --------------------------------------------------------------------------- Session


class Session:
    """One session file (``.h5``) with its journal. Use :meth:`create` or :meth:`open`.

    Attributes
    ----------
    path : Path
        The ``.h5`` file.
    mode : str
        ``"r"`` or ``"r+"``.

    Examples
    --------
    >>> with Session.open("actor.h5", mode="r+") as s:          # doctest: +SKIP
    ...     s.set_landmarks([10], pts[None], status=Status.MANUAL, source="user:anna")
    """

    def __init__(self, path, state: _State, mode: str, lock_fd=None, *, unsaved=False):
        self.path = Path(path)
        self.mode = mode
        self._s = state
        #: Whether the state holds edits the .h5 file does not (replayed from the journal, or made
        #: since opening): only then does close() compact. A session opened and closed without a
        #: change leaves its file as it was, byte for byte.
        self._unsaved = unsaved
        self._lock_fd = lock_fd
        self._journal_fd = None
        self._batch = None
        self._closed = False
        self._broken = None
        self._scheme = None
        self._file = self._real(self.path)  # what the lock, the journal and the replace act on
        if mode == "r+":
            self._open_journal_for_append()
            _WRITERS.add(self)

    def _release_in_child(self) -> None:
        """In a forked child: close the inherited descriptors (the parent keeps its lock) and
        refuse edits here."""
        for name in ("_lock_fd", "_journal_fd"):
            fd = getattr(self, name)
            setattr(self, name, None)
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._broken = "this process is a fork of the one that opened the session for writing"

    # ------------------------------------------------------------ opening / creating
    @staticmethod
    def _journal_path(path: Path) -> Path:
        return path.with_name(path.name + ".journal")

    @staticmethod
    def _lock_path(path: Path) -> Path:
        return path.with_name(path.name + ".lock")

    @staticmethod
    def _real(path) -> Path:
        """The file itself, links resolved: the lock, the journal and the atomic replace are its."""
        return Path(os.path.realpath(path))

    @classmethod
    def _lock(cls, path: Path):
        """Lock ``path`` for writing (flock); the lock file names the holder's PID."""
        import fcntl

        lp = cls._lock_path(path)
        fd = os.open(str(lp), os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OSError(f"{path}: the session is open for writing in another process"
                              f"{_holder_text(holder)}") from None
            raise
        previous = _read_pid(fd)
        if previous is not None and previous != os.getpid() and not _pid_alive(previous):
            _log.warning("%s: took over the lock of process %d, which ended without closing the "
                         "session; its journal is replayed (every acknowledged edit is kept)",
                         path, previous)
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd

    @staticmethod
    def _unlock(fd) -> None:
        """Release a lock taken by :meth:`_lock` (the PID is wiped: a clean close)."""
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        os.close(fd)

    @classmethod
    def _load(cls, path: Path):
        """State from the .h5 file plus its journal (a :class:`_Journal`, or None when stale or
        absent); retries over a concurrent compaction."""
        for attempt in range(20):
            state = _State.read_h5(path)
            j = _read_journal(cls._journal_path(path))
            if j is None:
                return state, None
            if not (j.magic_ok and j.uid == state.uuid and j.generation == state.generation):
                newer = j.magic_ok and j.uid == state.uuid and j.generation > state.generation
                if newer and attempt < 19:
                    time.sleep(0.01)  # a writer compacted between our two reads
                    continue
                if not _header_damaged(j, state):
                    if newer:
                        break
                    return state, None  # stale journal (compacted, or of an older file)
                j.header_damaged = True
                _log.warning("%s: the journal's header is damaged (one byte); its %d records are the "
                             "session's and are kept", cls._journal_path(path), len(j.records))
            cls._replay(path, state, j)
            return state, j
        raise OSError(f"{path}: the session keeps changing under the reader; try again")

    @classmethod
    def _replay(cls, path: Path, state, journal) -> None:
        for i, rec in enumerate(journal.records):
            try:
                state.apply(rec)
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise ValueError(f"{cls._journal_path(path)}: journal record {i} cannot be "
                                 f"applied ({exc!r}); the file may come from a newer "
                                 "facedisk") from None

    @classmethod
    def open(cls, path, mode="r") -> "Session":
        """Open an existing session.

        Parameters
        ----------
        path : str or Path
            The ``.h5`` session file (a symbolic link is followed: the lock, the journal and
            the saved file are those of the file it points to).
        mode : {"r", "r+"}
            Read only, or read and write (one writer at a time).

        Raises
        ------
        OSError
            ``"r+"`` while another process writes the session (the message names it), or when
            the disk is full.
        ValueError
            A damaged file (its checksum, or its content), or ``"r+"`` on a file with several
            hard links.

        Notes
        -----
        A writer's opening takes over the lock of a process that ended without closing the
        session, keeps the valid records of a damaged journal (the bad bytes are set aside) and
        removes the temporary files of ended processes in the folder; each is said in a note
        (logger ``facedisk``, which the command line prints).
        """
        if mode not in ("r", "r+"):
            raise ValueError(f"mode: expected 'r' or 'r+', got {mode!r}")
        path = Path(path)
        if path.is_dir():
            raise IsADirectoryError(f"{path}: is a folder, not a session file")
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such session file")
        real = cls._real(path)
        if mode == "r+":
            cls._refuse_hard_links(path, real)
            _refuse_other_files(path)  # before the lock: no SESSION.lock beside a file that is no session
        lock = cls._lock(real) if mode == "r+" else None
        try:
            state, journal = cls._load(real)
            if journal is not None and journal.damaged:
                cls._report_damage(real, journal, repair=mode == "r+")
            if mode == "r+":
                remove_stale_temp(real.parent)
                try:
                    cls._renew_journal(real, state, journal)
                except OSError as exc:
                    raise _disk_full(exc, f"{path}: no space left on the device to open the session "
                                          "for writing (nothing was changed)") from None
            return cls(path, state, mode, lock, unsaved=journal is not None and bool(journal.records))
        except BaseException:
            if lock is not None:
                cls._unlock(lock)
            raise

    @staticmethod
    def _refuse_hard_links(path: Path, real: Path) -> None:
        """Two hard-linked names would take two locks, and each save replaces only its own name."""
        links = real.stat().st_nlink
        if links > 1:
            raise ValueError(f"{path}: the file has {links} hard links; a session is written through one name "
                             "(saving replaces the file under that name only): copy it, or use a symbolic link")

    @classmethod
    def _renew_journal(cls, real: Path, state, journal) -> None:
        """Leave the journal holding exactly its valid records (a writer's opening)."""
        jp = cls._journal_path(real)
        if journal is None:
            cls._write_journal_header(jp, state.uuid, state.generation)
        elif journal.damaged or journal.header_damaged:
            data = jp.read_bytes()
            body = b"".join(data[a:b] for a, b in journal.spans)
            cls._write_journal_file(jp, _JOURNAL_HEADER.pack(_JOURNAL_MAGIC, state.uuid, state.generation)
                                    + body)
        elif journal.end < journal.size:
            with open(jp, "r+b") as f:  # drop the torn tail: it was never acknowledged
                f.truncate(journal.end)
                f.flush()
                os.fsync(f.fileno())

    @classmethod
    def _report_damage(cls, real: Path, journal, *, repair: bool) -> None:
        """Say that the journal is damaged before valid records; a writer keeps the bad bytes aside."""
        jp = cls._journal_path(real)
        where = ", ".join(f"{a}-{b}" for a, b in journal.damaged[:5])
        index = sum(1 for _, stop in journal.spans if stop <= journal.damaged[0][0])
        later = sum(1 for start, _ in journal.spans if start >= journal.damaged[0][1])
        kept = ""
        if repair:
            side = jp.with_name(f"{jp.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}")
            data = jp.read_bytes()
            with open(side, "wb") as f:
                for a, b in journal.damaged:
                    f.write(struct.pack("<QQ", a, b) + data[a:b])
                f.flush()
                os.fsync(f.fileno())
            kept = f"; the damaged bytes are kept in {side}"
        _log.warning("%s: damaged journal: bytes %s fail their checksum (record %d and maybe more "
                     "lost); the %d valid records after them are kept%s", jp, where, index, later, kept)

    @classmethod
    def create(cls, path, *, video, scheme="ibug68", fps=None, timestamps=None, metadata=None,
               overwrite=False, progress=None, allow_truncated=False,
               monotonic=None) -> "Session":
        """Make a new session for a video file or an image folder, opened ``"r+"``.

        Parameters
        ----------
        path : str or Path
            The ``.h5`` file to write.
        video : str or Path
            A video file or a folder of numbered images. It is decoded once to
            count its frames and take their timestamps, and hashed (sha256).
        scheme : str, Path or LandmarkScheme, optional
            The landmark scheme (see :func:`get_scheme`); default ``"ibug68"``.
        fps : float, optional
            Image folders: the rate (default 25). Video files: overrides the container's.
        timestamps : (n_frames,) array_like, optional
            Per-frame times in seconds (e.g. from a capture); must match the frame count.
        monotonic : (n_frames,) array_like, optional
            Per-frame monotonic clock of a capture (seconds), kept beside the timestamps.
        metadata : dict, optional
            Free-form JSON metadata.
        overwrite : bool, optional
            Replace an existing session file (its journal is discarded), or a file that is no
            facedisk file; a bundle or a database is never replaced.
        progress : bool or None, optional
            tqdm bar while counting frames.
        allow_truncated : bool, optional
            See :class:`VideoFileSource`.

        Raises
        ------
        FileExistsError
            When ``path`` exists and ``overwrite`` is false (a :class:`SessionExistsError`), or
            when it is a facedisk bundle or database. A folder is an ``IsADirectoryError``.
        ValueError
            When the video cannot be read (the message names it). Nothing is
            written in that case.
        """
        from ._schemes import get_scheme

        path, video = Path(path), Path(video)
        _check_new_session(path, video, overwrite=overwrite)
        fps = None if fps is None else check_rate(fps)
        sch = get_scheme(scheme)
        meta = {} if metadata is None else _json_ok(dict(metadata), "metadata")
        probe = _probe_video(video, fps=fps, progress=progress, allow_truncated=allow_truncated)
        n = probe["n_frames"]
        ts = probe["timestamps"] if timestamps is None else _per_frame(timestamps, n, "timestamps", video)
        mono = None if monotonic is None else _per_frame(monotonic, n, "monotonic", video)
        if not probe["fps"] > 0:
            raise ValueError(f"fps: expected a positive rate, got {probe['fps']}")
        state = _new_state(path, video, probe, ts, mono, sch, meta)
        path.parent.mkdir(parents=True, exist_ok=True)
        return cls._write_new(path, state)

    @classmethod
    def _write_new(cls, path, state):
        """Write a new session's ``state`` to ``path`` (an old journal there discarded), opened ``"r+"``."""
        real = cls._real(path)
        remove_stale_temp(real.parent)
        lock = cls._lock(real)
        try:
            jp = cls._journal_path(real)
            if jp.exists():
                jp.unlink()
            try:
                cls._atomic_h5(real, state)
            except OSError as exc:
                raise _disk_full(exc, f"{path}: no space left on the device to create the session") from None
            return cls.open_locked(path, lock)
        except BaseException:
            cls._unlock(lock)
            raise

    @classmethod
    def open_locked(cls, path, lock):
        """Open ``path`` for writing with the lock ``lock`` already taken (see :meth:`create`)."""
        state, journal = cls._load(cls._real(path))
        cls._renew_journal(cls._real(path), state, journal)
        return cls(path, state, "r+", lock, unsaved=journal is not None and bool(journal.records))

    # ------------------------------------------------------------ file plumbing
    @classmethod
    def _atomic_h5(cls, path: Path, state: _State) -> None:
        """Replace ``path`` by the state's HDF5 file, made whole in memory first (so that a full
        disk is a plain ``OSError`` from ``os.write``, never a failure inside HDF5)."""
        _replace_file(path, state.h5_image(), hooks=True)

    @classmethod
    def _write_journal_header(cls, jp: Path, uid: bytes, gen: int) -> None:
        cls._write_journal_file(jp, _JOURNAL_HEADER.pack(_JOURNAL_MAGIC, uid, gen))

    @staticmethod
    def _write_journal_file(jp: Path, data: bytes) -> None:
        _replace_file(jp, data, hooks=False)

    def _open_journal_for_append(self):
        if self._journal_fd is not None:
            os.close(self._journal_fd)
        self._journal_fd = os.open(str(self._journal_path(self._file)),
                                   os.O_WRONLY | os.O_APPEND)

    def _commit(self, rec: dict) -> None:
        """Make one edit durable, then apply it in memory (in a batch: apply, queue)."""
        payload = json.dumps(rec, allow_nan=True).encode("utf-8")
        blob = _RECORD.pack(len(payload), zlib.crc32(payload)) + payload
        if self._batch is not None:
            self._s.apply(rec)
            self._unsaved = True
            self._batch.append(blob)
            return
        self._write_blobs([blob])  # raises: nothing applied, nothing acknowledged
        self._s.apply(rec)
        self._unsaved = True
        self._maybe_compact()

    def _write_blobs(self, blobs):
        """Append records to the journal and fsync; on failure cut the journal back."""
        data = b"".join(blobs)
        fd = self._journal_fd
        start = os.lseek(fd, 0, os.SEEK_END)
        try:
            if _crash_hook is not None:
                _crash_hook("journal_write", fd=fd, data=data)
            view = memoryview(data)
            while view:
                k = os.write(fd, view)
                view = view[k:]
            os.fsync(fd)
        except BaseException as exc:
            try:  # a partial record must not stay in front of later ones
                os.ftruncate(fd, start)
                os.fsync(fd)
            except OSError:
                self._broken = f"the journal could not be repaired after a failed write ({exc})"
            if isinstance(exc, OSError):
                raise _disk_full(exc, f"{self._journal_path(self.path)}: no space left on the device: "
                                      "this edit was not saved (every earlier one is)") from None
            raise

    def _maybe_compact(self):
        if os.fstat(self._journal_fd).st_size > COMPACT_BYTES:
            self.compact()

    def _writable(self):
        if self._closed:
            raise ValueError(f"{self.path}: the session is closed")
        if self.mode != "r+":
            raise ValueError(f"{self.path}: the session is open read-only (use mode='r+')")
        if self._broken:
            raise OSError(f"{self.path}: {self._broken}; close and reopen the session "
                          "(every acknowledged edit is on disk)")

    # ------------------------------------------------------------ durability API
    @contextlib.contextmanager
    def batch(self):
        """Group edits into one journal write, fsynced once when the block exits.

        Edits inside the block are applied at once in memory; they are durable
        (acknowledged) only when the block exits, even when it exits by an exception.
        """
        self._writable()
        if self._batch is not None:  # nested: the outer block writes
            yield self
            return
        self._batch = []
        try:
            yield self
        finally:
            blobs, self._batch = self._batch, None
            if blobs:
                try:
                    self._write_blobs(blobs)
                except BaseException:
                    # the edits are in memory but not on disk: refuse to go on with them
                    self._broken = "a batch of edits could not be written"
                    raise
                self._maybe_compact()

    def reload(self) -> None:
        """Re-read the file and journal (a reader catching up with a writer)."""
        if self.mode != "r":
            raise ValueError(f"{self.path}: reload() is for sessions opened read-only")
        self._s, _ = self._load(self._file)

    def flush(self) -> None:
        """Nothing to do outside a batch: every edit is already on disk."""

    def compact(self) -> None:
        """Fold the journal into a new ``.h5`` file (atomically) and empty the journal."""
        self._writable()
        if self._batch:
            blobs, self._batch = self._batch, []
            try:
                self._write_blobs(blobs)
            except BaseException:
                self._broken = "a batch of edits could not be written"
                raise
        s = self._s
        s.generation += 1
        try:
            self._atomic_h5(self._file, s)
        except BaseException as exc:
            s.generation -= 1
            if isinstance(exc, OSError):
                raise _disk_full(exc, f"{self.path}: no space left on the device to save the session "
                                      f"whole; nothing was lost: every edit is in "
                                      f"{self._journal_path(self.path)}, and the session opens as "
                                      "before once there is room") from None
            raise
        self._unsaved = False
        # Crash here: the new .h5 has generation g+1, the old journal g: it is ignored.
        try:
            self._write_journal_header(self._journal_path(self._file), s.uuid, s.generation)
            self._open_journal_for_append()
        except BaseException:
            # Everything is in the new .h5, but edits appended to the old journal would be
            # ignored: accept no more.
            self._broken = "the journal could not be renewed after compaction"
            raise

    def close(self) -> None:
        """Compact (when writable and changed) and release the session.

        A session opened for writing that holds no edit the file lacks is not rewritten: its file
        stays byte-identical (a failed or empty operation changes nothing)."""
        if self._closed:
            return
        try:
            if self.mode == "r+" and not self._broken and self._unsaved:
                self.compact()
        finally:
            self._closed = True
            if self._journal_fd is not None:
                os.close(self._journal_fd)
                self._journal_fd = None
            if self._lock_fd is not None:
                self._unlock(self._lock_fd)
                self._lock_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - without close(): journal kept, nothing lost
        try:
            if self._journal_fd is not None:
                os.close(self._journal_fd)
            if self._lock_fd is not None:
                os.close(self._lock_fd)
        except Exception:
            pass

    def __repr__(self):
        return (f"<Session {self.path.name}: {self.n_frames} frames, {self.scheme.name}, "
                f"{int((self._s.status == Status.MANUAL).sum())} manual, "
                f"{int((self._s.status == Status.TRACKED).sum())} tracked, mode={self.mode!r}>")

    # ------------------------------------------------------------ properties
    def _ro(self, a):
        v = a.view()
        v.setflags(write=False)
        return v

    @property
    def n_frames(self) -> int:
        return int(self._s.video["n_frames"])

    @property
    def n_points(self) -> int:
        return int(self._s.landmarks.shape[1])

    @property
    def fps(self) -> float:
        return float(self._s.video["fps"])

    @property
    def frame_size(self) -> tuple[int, int]:
        """``(width, height)`` of the frames."""
        return int(self._s.video["width"]), int(self._s.video["height"])

    @property
    def scheme(self):
        """The :class:`LandmarkScheme` of the landmarks."""
        from ._schemes import LandmarkScheme

        if self._scheme is None or self._scheme.to_json() != self._s.scheme_json:
            self._scheme = LandmarkScheme.from_dict(json.loads(self._s.scheme_json),
                                                    source=str(self.path))
        return self._scheme

    @property
    def video_sha256(self) -> str:
        return str(self._s.video["sha256"])

    @property
    def video_info(self) -> dict:
        """The video reference (path, relpath, sha256, kind, size_bytes, n_frames, fps, ...)."""
        return dict(self._s.video)

    @property
    def video_path(self) -> Path:
        """The video, relative to the session file when they moved together, else as recorded."""
        rel = self.path.resolve().parent / self._s.video["relpath"]
        if rel.exists():
            return rel.resolve()
        return Path(self._s.video["path"])

    @property
    def timestamps(self) -> np.ndarray:
        """``(n_frames,)`` float64 time of each frame in seconds."""
        return self._ro(self._s.timestamps)

    @property
    def monotonic(self):
        """``(n_frames,)`` float64 monotonic clock of a recorded capture, or None."""
        return None if self._s.monotonic is None else self._ro(self._s.monotonic)

    @property
    def is_image_folder(self) -> bool:
        """True when the frames are an image folder's files (``frame_numbers`` are their numbers)."""
        return self._s.frame_numbers is not None

    @property
    def frame_numbers(self) -> np.ndarray:
        """``(n_frames,)`` int64 file number of each frame (image folders), else ``0..n-1``."""
        if self._s.frame_numbers is None:
            return np.arange(self.n_frames, dtype=np.int64)
        return self._ro(self._s.frame_numbers)

    @property
    def file_numbers(self) -> np.ndarray | None:
        """``(n_frames,)`` int64 file number of each frame where the frames are image files numbered otherwise
        than ``0..n-1`` in order (a frame's index and its file's number, which ``landmarks import`` and
        ``export`` use, then differ), else None. Read-only view."""
        fn = self._s.frame_numbers
        return None if fn is None or np.array_equal(fn, np.arange(len(fn))) else self._ro(fn)

    @property
    def landmarks(self) -> np.ndarray:
        """``(n_frames, n_points, 2)`` float32 (x, y), NaN where none. Read-only view."""
        return self._ro(self._s.landmarks)

    @property
    def status(self) -> np.ndarray:
        """``(n_frames,)`` uint8 :class:`Status` codes. Read-only view."""
        return self._ro(self._s.status)

    @property
    def confidence(self) -> np.ndarray:
        """``(n_frames,)`` float32, NaN where none. Read-only view."""
        return self._ro(self._s.confidence)

    @property
    def point_confidence(self) -> np.ndarray:
        """``(n_frames, n_points)`` float32: the tracker's confidence in each point (low where something
        covers it), NaN where none. Read-only."""
        pc = self._s.point_confidence
        return self._ro(np.full(self._s.landmarks.shape[:2], np.nan, np.float32) if pc is None else pc)

    @property
    def set_by(self) -> list:
        """Per frame, who or what set its landmarks/status last (``""``: never)."""
        return list(self._s.set_by)

    @property
    def set_at(self) -> np.ndarray:
        """``(n_frames,)`` float64 Unix time of the last change of each frame (NaN: never)."""
        return self._ro(self._s.set_at)

    @property
    def history(self) -> list:
        """The append-only edit history, oldest first (a copy).

        Each entry is a dict with ``time``, ``op``, ``source`` and, for edits of
        frames, ``frames`` as half-open runs ``[[start, stop], ...]`` and ``status``.
        """
        return [dict(e) for e in self._s.history]

    @property
    def review_frames(self) -> np.ndarray:
        """Sorted int64 frames marked "to review"."""
        return np.array(sorted(self._s.review), dtype=np.int64)

    @property
    def review_reasons(self) -> dict:
        """``{frame: reason}`` of the frames to review."""
        return dict(self._s.review)

    @property
    def metadata(self) -> dict:
        """Free-form JSON metadata (a copy; change it with :meth:`update_metadata`)."""
        return json.loads(json.dumps(self._s.metadata))

    @property
    def occluded(self) -> np.ndarray:
        """(n_frames,) bool: frames a person marked occluded (kept as runs in ``metadata["occluded"]``)."""
        out = np.zeros(self.n_frames, bool)
        f = _unranges(self._s.metadata.get(OCCLUDED_KEY) or [])
        out[f[(f >= 0) & (f < self.n_frames)]] = True
        return out

    @property
    def iterations(self) -> list:
        """The recorded tracker iterations (copies of the dicts given to :meth:`append_iteration`)."""
        return json.loads(json.dumps(self._s.iterations))

    def frames_with(self, *statuses) -> np.ndarray:
        """Sorted frames whose status is one of ``statuses``."""
        return np.flatnonzero(np.isin(self._s.status, [int(s) for s in statuses]))

    def frame_info(self, frame: int) -> dict:
        """Status, confidence, source and time of one frame."""
        k = self._frames(frame)[0]
        return {"frame": int(k), "status": Status(int(self._s.status[k])),
                "confidence": float(self._s.confidence[k]), "set_by": self._s.set_by[k],
                "set_at": float(self._s.set_at[k]), "review": self._s.review.get(int(k))}

    # ------------------------------------------------------------ validation
    def _frames(self, frames) -> np.ndarray:
        f = np.atleast_1d(np.asarray(frames))
        if f.ndim != 1 or (f.size and not np.issubdtype(f.dtype, np.integer)):
            raise ValueError(f"frames: expected an int or a 1-D sequence of ints, got {frames!r:.60}")
        f = f.astype(np.int64)
        bad = f[(f < 0) | (f >= self.n_frames)]
        if bad.size:
            raise ValueError(f"frames: expected 0 <= frame < {self.n_frames}, got {_frames_list(bad)}")
        if len(np.unique(f)) != len(f):
            raise ValueError("frames: repeated frames")
        return f

    @staticmethod
    def _source(source) -> str:
        if not isinstance(source, str) or not source.strip():
            raise ValueError(f"source: expected a non-empty string naming who or what sets it "
                             f"(e.g. 'user:anna', 'tracker'), got {source!r}")
        return source

    @staticmethod
    def _status(status) -> Status:
        try:
            return Status(int(status))
        except (ValueError, TypeError):
            raise ValueError(f"status: expected a Status (NONE..PROPOSED), got {status!r}") from None

    def _check_protected(self, f, new_status, force, what):
        if force or new_status in PROTECTED:
            return
        cur = self._s.status[f]
        hit = f[np.isin(cur, [int(s) for s in PROTECTED])]
        if hit.size:
            raise ValueError(
                f"{self.path}: refusing to {what} manual/corrected landmarks of frames "
                f"{_frames_list(np.sort(hit))} with {new_status.name} ones (pass force=True)")

    def _replaced(self, f) -> dict:
        """``{status name: count}`` of the frames an edit replaces (NONE left out)."""
        vals, counts = np.unique(self._s.status[f], return_counts=True)
        return {Status(int(v)).name: int(c) for v, c in zip(vals, counts) if v != Status.NONE}

    # ------------------------------------------------------------ edits
    def set_landmarks(self, frames, points, *, status, source, confidence=None, force=False,
                      point_confidence=None):
        """Set the landmarks of some frames.

        Parameters
        ----------
        frames : int or (K,) array_like of int
        points : (n_points, 2) or (K, n_points, 2) array_like
            (x, y) pixel coordinates; NaN for a point that is not placed.
        status : Status
            ``MANUAL``, ``TRACKED``, ``CORRECTED`` or ``REJECTED``.
        source : str
            Who or what sets them (``"user:anna"``, ``"tracker:aam"``, ``"import:DIR"``).
        confidence : float or (K,) array_like, optional
            In [0, 1]; NaN (none) by default.
        force : bool, optional
            Allow ``TRACKED``/``REJECTED`` landmarks to replace ``MANUAL``/``CORRECTED`` ones.
        point_confidence : (K, n_points) array_like, optional
            The tracker's confidence in each point, in [0, 1] (NaN, none, by default).

        Raises
        ------
        ValueError
            When an automatic status would overwrite a person's landmarks without
            ``force`` (the message names the frames), or on bad arguments.
        """
        self._writable()
        f = self._frames(frames)
        st = self._status(status)
        if st == Status.NONE:
            raise ValueError("status: NONE is not a landmark status (use clear())")
        src = self._source(source)
        p = np.asarray(points, dtype=np.float64)
        if p.ndim == 2:
            p = p[None]
        want = (len(f), self.n_points, 2)
        if p.shape != want:
            raise ValueError(f"points: expected shape {want} ({self.scheme.name}), got {p.shape}")
        if np.isinf(p).any():
            raise ValueError("points: infinite coordinates")
        if confidence is not None:
            c = _confidences(confidence, (len(f),), "confidence")
        if point_confidence is not None:
            pc = _confidences(point_confidence, want[:2], "point_confidence", broadcast=False)
        self._check_protected(f, st, force, "overwrite")
        if not f.size:
            return
        order = np.argsort(f)  # records store sorted runs
        rec = {"op": "landmarks", "time": time.time(), "frames": _ranges(f), "status": int(st),
               "source": src, "points": _b64(p[order].astype("<f4")), "forced": bool(force),
               "replaced": self._replaced(f)}
        if confidence is not None:
            rec["confidence"] = _b64(np.asarray(c)[order].astype("<f4"))
        if point_confidence is not None:
            rec["point_confidence"] = _b64(pc[order].astype("<f4"))
        self._commit(rec)

    def set_status(self, frames, status, *, source, force=False):
        """Change the status of frames, keeping their landmarks (e.g. accept or reject).

        Changing ``MANUAL``/``CORRECTED`` frames to another status needs ``force``.
        """
        self._writable()
        f = self._frames(frames)
        st = self._status(status)
        src = self._source(source)
        if st in PROTECTED:
            empty = f[np.isnan(self._s.landmarks[f]).all(axis=(1, 2))]
            if empty.size:
                raise ValueError(f"{self.path}: frames {_frames_list(np.sort(empty))} have no landmarks to mark "
                                 f"{st.name.lower()} (set them with set_landmarks)")
        if not force:
            cur = self._s.status[f]
            hit = f[np.isin(cur, [int(s) for s in PROTECTED]) & (cur != int(st))]
            if hit.size and st not in PROTECTED:
                raise ValueError(f"{self.path}: refusing to change manual/corrected frames "
                                 f"{_frames_list(np.sort(hit))} to {st.name} (pass force=True)")
        if f.size:
            self._commit({"op": "status", "time": time.time(), "frames": _ranges(f),
                          "status": int(st), "source": src, "forced": bool(force), "replaced": self._replaced(f)})

    def clear(self, frames, *, source, force=False):
        """Remove the landmarks of frames (NaN, status NONE); manual ones need ``force``."""
        self._writable()
        f = self._frames(frames)
        src = self._source(source)
        self._check_protected(f, Status.NONE, force, "clear")
        if f.size:
            self._commit({"op": "clear", "time": time.time(), "frames": _ranges(f),
                          "source": src, "forced": bool(force), "replaced": self._replaced(f)})

    def set_review(self, frames, reasons="", *, source="facedisk"):
        """Mark frames "to review", with a reason each (or one for all)."""
        self._writable()
        f = np.sort(self._frames(frames))
        if isinstance(reasons, str):
            rs = [reasons] * len(f)
        else:
            order = np.argsort(self._frames(frames))
            rs = [str(r) for r in reasons]
            if len(rs) != len(f):
                raise ValueError(f"reasons: expected one reason per frame ({len(f)}), got {len(rs)}")
            rs = [rs[i] for i in order]
        if f.size:
            self._commit({"op": "review", "time": time.time(), "frames": _ranges(f),
                          "reasons": rs, "source": self._source(source)})

    def clear_review(self, frames=None, *, source="facedisk"):
        """Unmark frames (all of them by default)."""
        self._writable()
        f = self.review_frames if frames is None else self._frames(frames)
        if f.size:
            self._commit({"op": "unreview", "time": time.time(), "frames": _ranges(f),
                          "source": self._source(source)})

    def update_metadata(self, update=None, *, remove=(), source="facedisk", **kwargs):
        """Merge keys into the free-form JSON metadata (and remove ``remove`` keys)."""
        self._writable()
        upd = dict(update or {}, **kwargs)
        upd = _json_ok(upd, "update")
        self._commit({"op": "metadata", "time": time.time(), "update": upd,
                      "remove": [str(k) for k in remove], "source": self._source(source)})

    def set_occluded(self, frames, occluded: bool = True, *, source="facedisk"):
        """Mark ``frames`` occluded (a hand, hair, an object in front of the face), or clear the mark.

        The marks are the truth the database's occlusion gate reads (:attr:`occluded`).
        """
        if not isinstance(occluded, (bool, np.bool_)):
            raise ValueError(f"occluded: expected True or False (one mark for all the frames), got "
                             f"{type(occluded).__name__} {np.shape(occluded)}")
        f = self._frames(frames)
        marks = self.occluded
        marks[f] = bool(occluded)
        self.update_metadata({OCCLUDED_KEY: _ranges(np.flatnonzero(marks))}, source=source)

    def append_iteration(self, data: dict, *, source="tracker"):
        """Record one tracker iteration (any JSON-able dict: settings, errors, counts)."""
        self._writable()
        if not isinstance(data, dict):
            raise ValueError(f"data: expected a dict, got {type(data).__name__}")
        self._commit({"op": "iteration", "time": time.time(), "data": _json_ok(data, "data"),
                      "source": self._source(source)})

    def set_scheme(self, scheme, *, source="facedisk", force=False):
        """Change the landmark scheme.

        Allowed while no frame has landmarks. With landmarks, only to a scheme of
        the same number of points and with ``force`` (renaming/regrouping the
        points of the existing landmarks); otherwise a ``ValueError``.
        """
        from ._schemes import get_scheme

        self._writable()
        sch = get_scheme(scheme)
        if sch == self.scheme:
            return
        if np.isfinite(self._s.landmarks).any():
            if sch.n_points != self.n_points or not force:
                raise ValueError(
                    f"{self.path}: cannot change the scheme from {self.scheme.name} "
                    f"({self.n_points} points) to {sch.name} ({sch.n_points} points): the "
                    "session already has landmarks"
                    + (" (same point count: pass force=True to relabel them)"
                       if sch.n_points == self.n_points else ""))
        self._commit({"op": "scheme", "time": time.time(), "scheme": sch.to_json(),
                      "source": self._source(source), "forced": bool(force)})

    # ------------------------------------------------------------ the video
    def source(self, *, verify=False, progress=None):
        """Open the referenced video as a :class:`FrameSource`.

        The video is looked up relative to the session file first (when both
        moved together), then at its recorded absolute path. Its size is checked
        against the recorded one, and with ``verify=True`` its sha256.
        """
        from ._sources import ImageFolderSource, VideoFileSource

        v = self._s.video
        p = self.video_path
        if not p.exists():
            raise FileNotFoundError(f"{self.path}: the session's video is missing: neither "
                                    f"{self.path.parent / v['relpath']} nor {v['path']} exists")
        if v["kind"] == "file" and p.stat().st_size != v["size_bytes"]:
            raise ValueError(f"{p}: the video changed since the session {self.path} was made "
                             f"({p.stat().st_size} bytes, expected {v['size_bytes']})")
        if verify and sha256_of(p) != v["sha256"]:
            raise ValueError(f"{p}: sha256 differs from the one recorded in {self.path}")
        if v["kind"] == "folder":
            src = ImageFolderSource(p, fps=self.fps)
            if len(src) != self.n_frames:
                raise ValueError(f"{p}: has {len(src)} images, the session {self.path} "
                                 f"expects {self.n_frames}")
            return src
        return VideoFileSource(p, n_frames=self.n_frames, timestamps=self._s.pts,
                               progress=progress)


class SessionExistsError(FileExistsError):
    """:meth:`Session.create`'s refusal to replace an existing session without ``overwrite`` (the
    command line words it with its ``--force``). ``path`` is the session file."""

    def __init__(self, path):
        super().__init__(f"{path}: the session file exists (pass overwrite=True to replace it)")
        self.path = Path(path)


def _refuse_other_files(path: Path) -> None:
    """Refuse ``path`` when it is an HDF5 file that is no session (a bundle, a database, another HDF5
    file), or no HDF5 file at all, in one line naming it; before any lock or write."""
    hdf5, fmt = _file_format(path)
    if not hdf5:
        raise ValueError(f"{path}: not a readable HDF5 session file ({fmt})")
    if fmt != SESSION_FORMAT:
        raise ValueError(_not_a_session(path, fmt))


def check_replaceable(path, *, overwrite) -> None:
    """Whether a new session may be written at ``path``: refuse a folder, a facedisk file of another kind
    (a bundle, a database: ``overwrite`` never replaces those) and, without ``overwrite``, an existing
    file (:class:`SessionExistsError`). Nothing is locked or written."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder, not a session file")
    if not path.exists():
        return
    hdf5, fmt = _file_format(path)
    if hdf5 and fmt != SESSION_FORMAT and isinstance(fmt, str) and fmt.startswith("facedisk-"):
        raise FileExistsError(f"{_not_a_session(path, fmt)}: refusing to replace it with a new session")
    if not overwrite:
        raise SessionExistsError(path)


def _check_new_session(path: Path, video: Path, *, overwrite) -> None:
    """The checks of :meth:`Session.create`'s paths before anything is read or written."""
    if path.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"path: expected a session file name ending in .h5, got {path}")
    folder = next(p for p in path.absolute().parents if p.exists())
    if not folder.is_dir():
        raise NotADirectoryError(f"{path}: cannot be made: {folder} is a file, not a folder")
    check_replaceable(path, overwrite=overwrite)
    if not video.exists():
        raise FileNotFoundError(f"{video}: no such video file or image folder")
    if str(video).startswith("/dev/"):
        raise ValueError(f"video: expected a recorded file or folder, got the device {video}")


def _probe_video(video: Path, *, fps, progress, allow_truncated) -> dict:
    """What a new session records of ``video``, decoded once: ``n_frames``, ``size`` ``(W, H)``, ``fps``
    (``fps`` where given), per-frame ``timestamps`` (at ``fps`` where given for a video file), the
    container's ``pts`` (None for an image folder), the folder's file ``numbers`` (or None) and the
    container's ``metadata_frame_count``."""
    from ._sources import ImageFolderSource, open_source

    with open_source(video, fps=fps, progress=progress, allow_truncated=allow_truncated) as src:
        folder = isinstance(src, ImageFolderSource)
        if folder:
            src.check_all(progress=progress)
        n = len(src)
        rate = float(fps) if fps is not None else float(src.fps)
        ts = src.timestamps.astype(np.float64)
        pts = None if folder else ts.copy()
        if fps is not None and not folder:
            ts = np.arange(n, dtype=np.float64) / rate
        return {"n_frames": n, "size": src.size, "fps": rate, "timestamps": ts, "pts": pts,
                "numbers": getattr(src, "numbers", None),
                "metadata_frame_count": getattr(src, "metadata_frame_count", n)}


def _per_frame(values, n, name, video) -> np.ndarray:
    """``values`` as ``(n,)`` float64 times, one per frame of ``video``."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (n,):
        raise ValueError(f"{name}: expected ({n},) times for the {n} frames of {video}, got shape {v.shape}")
    return v


def _new_state(path: Path, video: Path, probe, timestamps, monotonic, scheme, metadata) -> _State:
    """The state of a new session of ``video`` (:func:`_probe_video`'s ``probe``) at ``path``: no landmarks."""
    s = _State()
    s.uuid = uuid.uuid4().bytes
    s.created = time.time()
    vabs = video.resolve()
    try:
        rel = os.path.relpath(vabs, path.resolve().parent)
    except ValueError:  # pragma: no cover - other drive on Windows
        rel = str(vabs)
    n, (w, h) = probe["n_frames"], probe["size"]
    s.video = {"path": str(vabs), "relpath": rel, "sha256": sha256_of(video),
               "kind": "folder" if video.is_dir() else "file",
               "size_bytes": 0 if video.is_dir() else video.stat().st_size,
               "n_frames": n, "fps": probe["fps"], "width": int(w), "height": int(h),
               "metadata_frame_count": int(probe["metadata_frame_count"])}
    s.timestamps, s.pts, s.monotonic = timestamps, probe["pts"], monotonic
    numbers = probe["numbers"]
    if numbers is not None and not np.array_equal(numbers, np.arange(n)):
        s.frame_numbers = np.asarray(numbers, np.int64)
    s.scheme_json = scheme.to_json()
    s.landmarks = np.full((n, scheme.n_points, 2), np.nan, np.float32)
    s.status = np.zeros(n, np.uint8)
    s.confidence = np.full(n, np.nan, np.float32)
    s.set_by = [""] * n
    s.set_at = np.full(n, np.nan)
    s.metadata = metadata
    s.history = [{"time": s.created, "op": "create", "source": "facedisk", "video": str(vabs), "n_frames": n}]
    return s


def _history_entry(rec: dict) -> dict:
    """The history's entry of a journal record: when, what, who, the frames and the status it set."""
    entry = {"time": rec["time"], "op": rec["op"], "source": rec.get("source", "")}
    if "frames" in rec:
        entry["frames"] = rec["frames"]
    for k in ("status", "forced", "replaced", "note"):
        if k in rec:
            entry[k] = rec[k]
    if rec["op"] in ("status", "landmarks"):
        entry["status_name"] = Status(rec["status"]).name
    return entry


def _str_t():
    import h5py

    return h5py.string_dtype("utf-8")


def _group(f, name):
    """A new group of the session file, stamped with the schema version."""
    g = f.create_group(name)
    g.attrs["schema_version"] = SCHEMA_VERSION
    return g


def _strings(g, name, values) -> None:
    """A UTF-8 string dataset of ``values``."""
    g.create_dataset(name, data=np.array(list(values), dtype=object), dtype=_str_t())


def _json_lines(g, name, entries) -> None:
    """A string dataset of ``entries``, one JSON text each."""
    _strings(g, name, [json.dumps(e) for e in entries])

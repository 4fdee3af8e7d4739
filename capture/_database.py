"""The curated expression database: every frame of some sessions, its gate values and whether it is in.

A database (``DB.h5``, HDF5, no pickle; layout in ``docs/database.md``) refers to its sessions
by path and sha256 and holds, for every frame of each: its landmarks, status, confidence and
provenance (who set them, when), the measurements of :func:`facedisk.model.frame_features`,
each gate's value and decision (:func:`facedisk.model.run_gates`), a person's override, and
whether it is included and why not. A build takes the included frames
(:meth:`Database.training_samples`).

A session that changed after the database was made (its landmarks, statuses, confidences or
occlusion marks) makes :meth:`Database.open` refuse, naming it, until :meth:`Database.refresh`
recomputes; a person's overrides are kept across refreshes.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._session import Session, _attr_value, sha256_of, temp_path

__all__ = ["Database", "DatabaseChanged", "is_database", "parse_frames", "DB_FORMAT"]

DB_FORMAT = "facedisk-database"
SCHEMA_VERSION = 1
#: Override codes of ``/frames/override``.
_INCLUDE, _NONE, _EXCLUDE = 1, 0, -1
#: Frames measured by one task when a ``map_chunks`` spreads the measurements (a Dask cluster, local processes).
_CHUNK_FRAMES = 256
#: Sessions with at least this many frames to measure are measured by local processes, one per core (up to
#: :data:`_MAX_PROCESSES`): the measurements hold the GIL most of the time, so threads would not share them.
_PROCESS_FRAMES = 1024
_MAX_PROCESSES = 4
#: The occlusion thresholds' defaults while the measurements had 12 regions (another score scale): a database
#: measured then that kept them gets today's defaults when it is re-measured.
_OCCLUSION_DEFAULTS_12_REGIONS = (4.0, 3.0)
#: What ``/frames`` holds, one row per frame: each dataset's kind and its shape after the row axis (a name: any
#: length, the same for every dataset naming it). Opening checks every one of them (:func:`_read`).
_ROWS = {"session": ("integer", ()), "frame": ("integer", ()), "landmarks": ("float", ("points", 2)),
         "status": ("integer", ()), "confidence": ("float", ()), "set_at": ("float", ()),
         "occluded_mark": ("bool", ()), "features": ("float", ("features",)), "override": ("integer", ()),
         "override_at": ("float", ()), "clamped": ("bool", ()), "included": ("bool", ()),
         "set_by": ("string", ()), "override_by": ("string", ())}
#: The numeric ones (the strings are lists in memory).
_ARRAYS = tuple(k for k, (kind, _) in _ROWS.items() if kind != "string")
_STRINGS = tuple(k for k in _ROWS if k not in _ARRAYS)
#: Each session's entry of ``/sessions/json``: key and type.
_SESSION_KEYS = {"path": str, "sha256": str, "state_sha256": str, "video_sha256": str, "scheme": str,
                 "n_frames": int, "width": int, "height": int, "scheme_groups": dict}


class DatabaseChanged(ValueError):
    """A session of the database changed after the database was made (run ``facedisk db refresh``)."""


def is_database(path) -> bool:
    """Whether ``path`` is a facedisk database file (an HDF5 file with ``format = facedisk-database``)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == DB_FORMAT
    except (OSError, ValueError):
        return False


def parse_frames(spec: str, n_frames: int | None = None) -> np.ndarray:
    """Frames of a spec such as ``"3,10-20,40"`` (ranges inclusive), sorted and unique.

    Parameters
    ----------
    spec : str
    n_frames : int, optional
        Refuse frames at or past it.
    """
    out = []
    for part in str(spec).replace(" ", "").split(","):
        if not part:
            continue
        a, sep, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise ValueError(f"frames: expected numbers and ranges like 3,10-20, got {spec!r}") from None
        if lo < 0 or hi < lo:
            raise ValueError(f"frames: expected increasing non-negative ranges, got {part!r}")
        if n_frames is not None and hi >= n_frames:  # (before the range is made: 0-999999999 is 8 GB)
            raise ValueError(f"frames: expected frames below {n_frames}, got {hi}")
        out.append(np.arange(lo, hi + 1))
    if not out:
        raise ValueError(f"frames: expected at least one frame, got {spec!r}")
    return np.unique(np.concatenate(out))


def _state_digest(s: Session) -> str:
    """sha256 of what the gates read of a session: landmarks, statuses, confidences, occlusion marks, video."""
    h = hashlib.sha256()
    for a in (s.landmarks, s.status, s.confidence, s.occluded):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(str(s.video_sha256).encode())
    return h.hexdigest()


@dataclass(eq=False)
class Database:
    """A curated expression database in memory (see the module's docstring).

    Build with :meth:`create` or :meth:`open`; change with :meth:`add`, :meth:`refresh` and
    :meth:`set_override`; write with :meth:`save`.

    Attributes
    ----------
    path : Path
    sessions : list of dict
        ``path`` (absolute), ``sha256`` (of the file), ``state_sha256`` (of what the gates read),
        ``video_sha256``, ``scheme``, ``n_frames``, ``width``, ``height``.
    arrays : dict of str to ndarray
        One row per frame: ``session``, ``frame``, ``landmarks (N, P, 2)``, ``status``,
        ``confidence``, ``set_at``, ``occluded_mark``, ``features (N, F)``, ``override`` (+1 include,
        -1 exclude, 0 none), ``override_at``, ``clamped``, ``included``; and ``set_by``,
        ``override_by`` (lists of str).
    values, failed : dict of str to ndarray
        Each gate's value and decision per row.
    options : GateOptions
    """

    path: Path
    sessions: list
    arrays: dict
    values: dict
    failed: dict
    options: object = None
    created: float = field(default_factory=time.time)

    # ------------------------------------------------------------------ making
    @classmethod
    def create(cls, path, sessions, *, options=None, overwrite: bool = False, progress=None,
               map_chunks=None) -> "Database":
        """Measure every frame of ``sessions``, apply the gates and write the database to ``path``.

        Parameters
        ----------
        path : str or Path
            The ``.h5`` to write; an existing database is replaced only with ``overwrite``, any
            other file never.
        sessions : sequence of str or Path
            Session files (the same number of landmarks per frame).
        options : GateOptions, optional
            The gates' thresholds.
        overwrite : bool, optional
        progress : bool or None, optional
            Progress bars (None: on a terminal).
        map_chunks : callable, optional
            ``map_chunks(fn, items) -> iterable of (item, fn(item))``, in any order (e.g.
            :class:`facedisk.annotate.ClusterMap` over a Dask cluster): the frames are measured by
            ``fn`` over chunks of frames of a session, each opening the session's video by path;
            this process writes the database alone. The measurements are the serial ones. Without
            it, a session with 1024 frames or more to measure is measured by local processes, one
            per core (up to 4), a shorter one here on two threads.
        """
        from facedisk.model import GateOptions

        path = _check_target(path, overwrite=overwrite)
        paths = _check_sessions(sessions)
        db = cls(path=path, sessions=[], arrays={}, values={}, failed={}, options=options or GateOptions())
        for p in paths:
            db._append(p, progress=progress, map_chunks=map_chunks)
        db.apply_gates()
        db.save()
        return db

    @classmethod
    def open(cls, path, *, check: bool = True) -> "Database":
        """Read a database; with ``check``, refuse one whose sessions changed (:class:`DatabaseChanged`).

        Every dataset and attribute the database relies on is checked first (present, its dtype, a row per frame
        of its sessions): a damaged or foreign file is one ``ValueError`` naming the file and what is wrong."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such database file")
        db = _read(path)
        if check:
            changed = db.changed_sessions()
            if changed:
                raise DatabaseChanged(f"{path}: {len(changed)} of its sessions changed since it was made ("
                                      + "; ".join(f"{c['path']}: {c['why']}" for c in changed)
                                      + f"); run 'facedisk db refresh {path}'")
        return db

    def add(self, session, *, progress=None, map_chunks=None) -> int:
        """Measure the frames of one more session and re-apply the gates; returns its number
        (``map_chunks`` as :meth:`create`)."""
        p = _check_sessions([session])[0]
        if any(Path(s["path"]) == p for s in self.sessions):
            raise ValueError(f"{session}: is already in the database {self.path}")
        self._append(p, progress=progress, map_chunks=map_chunks)
        self.apply_gates()
        return len(self.sessions) - 1

    def refresh(self, *, progress=None, map_chunks=None) -> list:
        """Re-measure the sessions that changed, re-apply the gates, keep every override
        (``map_chunks`` as :meth:`create`).

        Returns
        -------
        changed : list of dict
            The sessions that were re-measured (``path``, ``why``).
        """
        changed = self.changed_sessions()
        for c in changed:
            if c["why"].startswith("missing"):
                raise FileNotFoundError(f"{c['path']}: the database's session is missing ({self.path})")
        if self._stale_measurements():
            self._renew_measurements()
        for c in changed:
            self._replace(c["index"], progress=progress, map_chunks=map_chunks)
        self.apply_gates()
        return changed

    def changed_sessions(self) -> list:
        """Sessions whose file is gone, whose content the gates read differs from the database's, or that were
        measured by an earlier facedisk (other measurements)."""
        out = []
        stale = self._stale_measurements()
        for i, s in enumerate(self.sessions):
            p = Path(s["path"])
            if not p.is_file():
                out.append({"index": i, "path": str(p), "why": "missing"})
                continue
            if stale:
                out.append({"index": i, "path": str(p), "why": "measured by an earlier facedisk (other measurements)"})
                continue
            if sha256_of(p) == s["sha256"]:
                continue
            with Session.open(p, mode="r") as sess:
                digest = _state_digest(sess)
            if digest != s["state_sha256"]:
                out.append({"index": i, "path": str(p), "why": "its landmarks, statuses or marks changed "
                                                               "(sha256 differs)"})
        return out

    def _stale_measurements(self) -> bool:
        """Whether the frames were measured by an earlier facedisk (another length of ``frame_features``)."""
        from facedisk.model import feature_size

        return bool(self.sessions) and self.arrays["features"].shape[1] != feature_size(self.layout())

    def _renew_measurements(self) -> None:
        """Forget the earlier measurements (every session is then re-measured) and their occlusion defaults."""
        from dataclasses import replace

        from facedisk.model import GateOptions, feature_size

        self.arrays["features"] = np.full((len(self.arrays["frame"]), feature_size(self.layout())), np.nan, np.float32)
        if (self.options.occlusion, self.options.occlusion_low) == _OCCLUSION_DEFAULTS_12_REGIONS:
            self.options = replace(self.options, occlusion=GateOptions.occlusion,
                                   occlusion_low=GateOptions.occlusion_low)

    def _append(self, path: Path, *, progress=None, map_chunks=None) -> None:
        info, rows = _measure_session(path, len(self.sessions), progress=progress, map_chunks=map_chunks)
        if self.sessions and rows["landmarks"].shape[1] != self.arrays["landmarks"].shape[1]:
            raise ValueError(f"{path}: has {rows['landmarks'].shape[1]} landmarks per frame, the database "
                             f"{self.arrays['landmarks'].shape[1]}")
        if self.sessions and info["scheme_groups"] != self.sessions[0]["scheme_groups"]:
            raise ValueError(f"{path}: its landmark scheme {info['scheme']} differs from the database's "
                             f"{self.sessions[0]['scheme']}")
        self.sessions.append(info)
        self.arrays = _concat(self.arrays, rows)

    def _replace(self, index: int, *, progress=None, map_chunks=None) -> None:
        """Re-measure session ``index``, carrying its overrides over by frame number."""
        path = Path(self.sessions[index]["path"])
        info, rows = _measure_session(path, index, progress=progress, map_chunks=map_chunks)
        mine = self.arrays["session"] == index
        old = {k: (v[mine] if isinstance(v, np.ndarray) else [x for x, m in zip(v, mine) if m])
               for k, v in self.arrays.items()}
        by_frame = {int(f): j for j, f in enumerate(old["frame"])}
        for j, f in enumerate(rows["frame"]):
            k = by_frame.get(int(f))
            if k is not None:
                rows["override"][j] = old["override"][k]
                rows["override_at"][j] = old["override_at"][k]
                rows["override_by"][j] = old["override_by"][k]
        keep = {k: (v[~mine] if isinstance(v, np.ndarray) else [x for x, m in zip(v, mine) if not m])
                for k, v in self.arrays.items()}
        merged = _concat(keep, rows)
        order = np.lexsort((merged["frame"], merged["session"]))
        self.arrays = {k: (v[order] if isinstance(v, np.ndarray) else [v[i] for i in order])
                       for k, v in merged.items()}
        self.sessions[index] = info

    # ------------------------------------------------------------------ gates and overrides
    def layout(self):
        from facedisk.model import FaceLayout

        s0 = self.sessions[0]
        groups = {g: tuple(v) for g, v in s0["scheme_groups"].items()}
        return FaceLayout.from_groups(groups, self.arrays["landmarks"].shape[1])

    def apply_gates(self, options=None) -> None:
        """Run the gates over every frame (``options`` replaces the database's thresholds)."""
        from facedisk.model import run_gates

        if options is not None:
            self.options = options
        a = self.arrays
        size = np.array([(self.sessions[i]["width"], self.sessions[i]["height"]) for i in a["session"]], float)
        r = run_gates(a["features"], a["landmarks"], a["status"], a["confidence"], size.reshape(-1, 2),
                      layout=self.layout(), session=a["session"], frame=a["frame"],
                      marked_occluded=a["occluded_mark"], options=self.options)
        self.values, self.failed = r.values, r.failed
        a["clamped"] = r.clamped
        gated = r.excluded()
        a["included"] = np.where(a["override"] == _INCLUDE, True, np.where(a["override"] == _EXCLUDE, False, ~gated))

    def reasons(self) -> list:
        """Each row's reasons for being out (gate names, then ``manual``); empty for an included row."""
        from facedisk.model import GATES

        names = [g for g in GATES if g != "lighting" or self.options.lighting_excludes]
        stack = np.stack([self.failed[g] for g in names], axis=1)
        inc, ov = self.arrays["included"], self.arrays["override"]
        out = []
        for i in range(len(inc)):
            if inc[i]:
                out.append([])
            elif ov[i] == _EXCLUDE:
                out.append(["manual"])
            else:
                out.append([names[j] for j in np.flatnonzero(stack[i])])
        return out

    def rows_of(self, frames, *, session=None) -> np.ndarray:
        """Rows of ``frames`` (ints) of ``session`` (a path or number; needed when there are several)."""
        idx = self.session_index(session)
        f = np.asarray(frames, np.int64)
        mine = np.flatnonzero(self.arrays["session"] == idx)
        pos = {int(fr): r for r, fr in zip(mine, self.arrays["frame"][mine])}
        missing = [int(x) for x in f if int(x) not in pos]
        if missing:
            raise ValueError(f"frames: {self.sessions[idx]['path']} has no frame {missing[0]} "
                             f"({self.sessions[idx]['n_frames']} frames)")
        return np.array([pos[int(x)] for x in f], np.int64)

    def session_index(self, session=None) -> int:
        if session is None:
            if len(self.sessions) > 1:
                raise ValueError(f"session: {self.path} has {len(self.sessions)} sessions; name one (--session)")
            return 0
        if isinstance(session, (int, np.integer)) and not isinstance(session, bool):
            if not 0 <= session < len(self.sessions):
                raise ValueError(f"session: expected 0..{len(self.sessions) - 1}, got {session}")
            return int(session)
        want = Path(session)
        for i, s in enumerate(self.sessions):
            p = Path(s["path"])
            if p == want.resolve() or p.name == want.name and not want.parent.name:
                return i
        raise ValueError(f"session: {session} is not in {self.path} (it has "
                         f"{', '.join(Path(s['path']).name for s in self.sessions)})")

    def set_override(self, rows, include, *, source: str = "user") -> None:
        """A person's decision on ``rows``: ``True`` include, ``False`` exclude, ``None`` back to the gates."""
        rows = np.asarray(rows, np.int64)
        code = _NONE if include is None else (_INCLUDE if include else _EXCLUDE)
        a = self.arrays
        a["override"][rows] = code
        a["override_at"][rows] = time.time() if code else np.nan
        for r in rows:
            a["override_by"][int(r)] = str(source) if code else ""
        gated = np.zeros(len(rows), bool)
        for g in self.failed:
            if g != "lighting" or self.options.lighting_excludes:
                gated |= self.failed[g][rows]
        a["included"][rows] = ~gated if code == _NONE else code == _INCLUDE

    # ------------------------------------------------------------------ reading out
    def summary(self) -> dict:
        """The ``db show --json`` object: ``frames`` (session, frame, included, reasons), ``gates``, ``sessions``."""
        from facedisk.model import GATES

        a = self.arrays
        reasons = self.reasons()
        frames = [{"session": self.sessions[int(s)]["path"], "frame": int(f), "included": bool(i), "reasons": r}
                  for s, f, i, r in zip(a["session"], a["frame"], a["included"], reasons)]
        th = self.options.thresholds()
        gates = [{"name": g, "threshold": th[g], "count": int(self.failed[g].sum()),
                  "excludes": g != "lighting" or bool(self.options.lighting_excludes)} for g in GATES]
        gates.append({"name": "manual", "threshold": None, "count": int((a["override"] == _EXCLUDE).sum()),
                      "excludes": True})
        return {"path": str(self.path), "schema_version": SCHEMA_VERSION,
                "sessions": [{k: s[k] for k in ("path", "sha256", "video_sha256", "scheme", "n_frames")}
                             for s in self.sessions],
                "n_frames": len(frames), "n_included": int(a["included"].sum()),
                "n_clamped": int((a["clamped"] & a["included"]).sum()),
                "n_overrides": int((a["override"] != _NONE).sum()), "gates": gates, "frames": frames}

    def training_samples(self):
        """The included frames as :class:`TrainingSamples` (landmarks a little outside clamped)."""
        from facedisk.model import clamp_outside

        from ._samples import TrainingSamples

        a = self.arrays
        rows = np.flatnonzero(a["included"] & np.isfinite(a["landmarks"]).all(axis=(1, 2)))
        L = a["landmarks"][rows].astype(np.float64)
        for i, s in enumerate(self.sessions):
            m = a["session"][rows] == i
            if m.any():
                L[m] = clamp_outside(L[m], (s["width"], s["height"]), margin=np.inf)[0]
        return TrainingSamples(paths=tuple(Path(s["path"]) for s in self.sessions), session=a["session"][rows],
                               frame=a["frame"][rows], landmarks=L, sha256=tuple(s["sha256"] for s in self.sessions),
                               video_sha256=tuple(s["video_sha256"] for s in self.sessions),
                               schemes=tuple(s["scheme"] for s in self.sessions))

    # ------------------------------------------------------------------ writing
    def save(self) -> Path:
        """Write the database (a temporary file beside it, then renamed into place)."""
        import h5py

        tmp = temp_path(self.path)
        try:
            with h5py.File(tmp, "w") as f:
                _write(f, self)
            os.replace(tmp, self.path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return self.path


# --------------------------------------------------------------------------- measuring a session
def _check_target(path, *, overwrite: bool) -> Path:
    path = Path(path)
    if path.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"{path}: expected a database file name ending in .h5")
    if path.exists():
        if not is_database(path):
            raise FileExistsError(f"{path}: exists and is not a facedisk database; refusing to overwrite it")
        if not overwrite:
            raise FileExistsError(f"{path}: the database exists (add sessions with 'facedisk db add', or "
                                  f"--force to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _check_sessions(sessions) -> list:
    paths = [Path(p).resolve() for p in sessions]
    if not paths:
        raise ValueError("sessions: expected at least one session file, got none")
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such session file")
    if len(set(paths)) != len(paths):
        raise ValueError("sessions: a session is given twice")
    return paths


def _measure_session(path: Path, number: int, *, progress=None, map_chunks=None):
    """One session's rows (every frame) with the measurements of its frames with landmarks."""
    from facedisk.model import FaceLayout, feature_size

    with Session.open(path, mode="r") as s:
        scheme = s.scheme
        layout = FaceLayout.from_groups(dict(scheme.groups), s.n_points)
        L = np.asarray(s.landmarks, np.float32)
        n = s.n_frames
        w, h = s.frame_size
        info = {"path": str(path), "sha256": sha256_of(path), "state_sha256": _state_digest(s),
                "video_sha256": str(s.video_sha256), "scheme": str(scheme.name), "n_frames": int(n),
                "width": int(w), "height": int(h), "scheme_groups": {g: list(map(int, v))
                                                                    for g, v in scheme.groups.items()}}
        rows = {"session": np.full(n, number, np.int32), "frame": np.arange(n, dtype=np.int64), "landmarks": L,
                "status": np.asarray(s.status, np.uint8).copy(), "confidence": np.asarray(s.confidence, np.float32),
                "set_at": np.asarray(s.set_at, np.float64), "set_by": list(s.set_by),
                "occluded_mark": s.occluded, "override": np.zeros(n, np.int8), "override_at": np.full(n, np.nan),
                "override_by": [""] * n, "clamped": np.zeros(n, bool), "included": np.zeros(n, bool)}
        rows["features"] = np.full((n, feature_size(layout)), np.nan, np.float32)
        want = np.flatnonzero(np.isfinite(L).all(axis=(1, 2)))
        cores = _cores()
        if map_chunks is None and len(want) >= _PROCESS_FRAMES and cores > 1:
            map_chunks = _LocalProcesses(min(cores, _MAX_PROCESSES))
        if map_chunks is None:
            _features_into(rows["features"], s, L, want, layout, progress=progress, name=path.name)
        else:
            _features_mapped(rows["features"], path, L, want, layout, map_chunks, progress=progress)
    return info, rows


def _features_into(out, session: Session, L, want, layout, *, progress, name: str) -> None:
    """Decode ``want`` frames in order and measure them on two threads (OpenCV releases the GIL); the oldest
    measurements are collected as the decoding goes on, so that neither side waits for the other."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from tqdm.auto import tqdm

    from facedisk.model import frame_features

    if not len(want):
        return
    import cv2

    wanted = np.zeros(session.n_frames, bool)
    wanted[want] = True
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one frame per thread: OpenCV's own threads would only wait on each other
    src = session.source()
    bar = tqdm(total=len(want), desc=f"measuring {name}", unit="frame", disable=True if progress is False else None)
    try:
        with ThreadPoolExecutor(max_workers=2) as pool:
            pending = deque()
            for index, _t, image in src:
                if not wanted[index]:
                    continue
                pending.append((index, pool.submit(frame_features, image, L[index], layout)))
                if len(pending) >= 64:
                    _drain(out, pending, bar, keep=32)
            _drain(out, pending, bar)
    finally:
        bar.close()
        src.close()
        cv2.setNumThreads(threads)


class _FeatureChunk:
    """``(session path, frames (M,), landmarks (M, P, 2)) -> features (M, F)``: picklable, for workers.

    Opens the session's video by path and measures the frames (increasing) with one OpenCV
    thread, as the serial measurement does.
    """

    def __init__(self, layout):
        self.layout = layout

    def __call__(self, item):
        import cv2

        from facedisk.model import frame_features

        path, frames, L = item
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            with Session.open(path, mode="r") as s, s.source() as src:
                return np.stack([frame_features(src.read(int(k)), L[i], self.layout) for i, k in enumerate(frames)])
        finally:
            cv2.setNumThreads(threads)


def _cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class _LocalProcesses:
    """A ``map_chunks`` over local processes (spawned: no state of this process is shared)."""

    def __init__(self, workers: int):
        self.workers = int(workers)

    def __call__(self, fn, items):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(fn, item): item for item in items}
            for fut in as_completed(futures):
                yield futures[fut], fut.result()


def _features_mapped(out, path: Path, L, want, layout, map_chunks, *, progress) -> None:
    """Measure the ``want`` frames by ``map_chunks`` over chunks of :data:`_CHUNK_FRAMES` (any order)."""
    from tqdm.auto import tqdm

    items = [(str(path), want[a : a + _CHUNK_FRAMES], L[want[a : a + _CHUNK_FRAMES]])
             for a in range(0, len(want), _CHUNK_FRAMES)]
    done = 0
    with tqdm(total=len(want), desc=f"measuring {path.name}", unit="frame",
              disable=True if progress is False else None) as bar:
        for (_, frames, _), features in map_chunks(_FeatureChunk(layout), items):
            out[frames] = features
            done += len(frames)
            bar.update(len(frames))
    if done != len(want):
        raise ValueError(f"map_chunks: returned the measurements of {done} of the {len(want)} frames of {path}")


def _drain(out, pending, bar, *, keep: int = 0) -> None:
    """Collect the oldest measurements of the deque ``pending`` until ``keep`` are left."""
    n = len(pending) - keep
    for _ in range(n):
        index, fut = pending.popleft()
        out[index] = fut.result()
    bar.update(n)


def _concat(a: dict, b: dict) -> dict:
    if not a:
        return b
    return {k: (np.concatenate([a[k], b[k]]) if isinstance(b[k], np.ndarray) else list(a[k]) + list(b[k]))
            for k in b}


# --------------------------------------------------------------------------- HDF5
def _write(f, db: Database) -> None:
    import h5py

    from facedisk.model import GATES

    str_t = h5py.string_dtype()
    f.attrs.update({"format": DB_FORMAT, "schema_version": SCHEMA_VERSION, "created": db.created,
                    "modified": time.time(), "options": json.dumps(db.options.to_dict())})
    g = f.create_group("sessions")
    g.attrs["schema_version"] = SCHEMA_VERSION
    g.create_dataset("json", data=json.dumps(db.sessions), dtype=str_t)
    fr = f.create_group("frames")
    fr.attrs["schema_version"] = SCHEMA_VERSION
    for k in _ARRAYS:
        v = db.arrays[k]
        fr.create_dataset(k, data=v, compression="gzip", compression_opts=1) if v.ndim > 1 else \
            fr.create_dataset(k, data=v)
    for k in _STRINGS:
        fr.create_dataset(k, data=np.array(db.arrays[k], dtype=object), dtype=str_t)
    gates = f.create_group("gates")
    gates.attrs["schema_version"] = SCHEMA_VERSION
    gates.attrs["names"] = json.dumps(list(GATES))
    for name in GATES:
        gates.create_dataset(f"value_{name}", data=np.asarray(db.values[name], np.float32))
        gates.create_dataset(f"failed_{name}", data=np.asarray(db.failed[name], bool))


def _read(path: Path) -> Database:
    """The database saved in ``path``, every dataset and attribute it relies on checked before it is used: a
    damaged or foreign file is one ``ValueError`` naming the file and what in it is wrong."""
    import h5py

    from facedisk.model import GATES

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not an HDF5 file ({exc})") from None
    with f:
        r = _Reader(f, path)
        fmt = r.value("/", "format")
        if fmt != DB_FORMAT:
            raise ValueError(f"{path}: not a facedisk database (format={fmt!r})")
        v = r.attr("/", "schema_version", int)
        if v != SCHEMA_VERSION:
            raise ValueError(f"{path}: database schema_version {v} is not supported (expected {SCHEMA_VERSION})")
        for g in ("/sessions", "/frames", "/gates"):
            r.group(g)
        sessions = r.sessions()
        n = sum(s["n_frames"] for s in sessions)
        sizes = {}
        arrays = {k: r.dataset(f"/frames/{k}", kind, (n, *tail), sizes) for k, (kind, tail) in _ROWS.items()}
        names = r.attr("/gates", "names", list)
        missing = [g for g in GATES if g not in names]
        if missing:
            raise ValueError(f"{path}: the database lacks the gates {', '.join(missing)}")
        values = {g: r.dataset(f"/gates/value_{g}", "float", (n,), sizes).astype(np.float64) for g in names}
        failed = {g: r.dataset(f"/gates/failed_{g}", "bool", (n,), sizes) for g in names}
        options = r.options()
        created = r.attr("/", "created", float, default=0.0)
    _check_rows(path, sessions, arrays)
    db = Database(path=path, sessions=sessions, arrays=arrays, values=values, failed=failed, options=options,
                  created=created)
    try:
        db.layout()
    except ValueError as exc:
        raise ValueError(f"{path}: damaged database file: /sessions/json: the landmark scheme of session 0 does "
                         f"not fit {arrays['landmarks'].shape[1]} points ({exc})") from None
    return db


class _Reader:
    """Reads one database file's attributes and datasets, each checked; whatever fails (a missing object, another
    type or shape, a read that h5py refuses on a damaged file) is one ``ValueError`` naming the file and it."""

    def __init__(self, f, path: Path):
        self.f, self.path = f, path

    def fail(self, what: str, problem: str):
        raise ValueError(f"{self.path}: damaged database file: {what}: {problem}")

    def _get(self, what: str, fn):
        """``fn()``, a damaged file's failure in it told as ``what`` that cannot be read."""
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes h5py raise
            missing = isinstance(exc, KeyError) and any(w in str(exc) for w in ("doesn't exist", "can't locate",
                                                                                  "not found"))
            why = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc  # a KeyError's str() is quoted
            self.fail(what, "missing" if missing else f"cannot be read ({why})")

    def group(self, name: str) -> None:
        import h5py

        if not isinstance(self._get(name, lambda: self.f[name]), h5py.Group):
            self.fail(name, "expected a group, got a dataset")

    def value(self, where: str, key: str):
        """Attribute ``key`` of ``where`` as a Python value (text decoded), or None when it is absent."""
        what = _attr_name(where, key)
        attrs = self._get(where, lambda: self.f[where].attrs)
        if not self._get(what, lambda: key in attrs):
            return None
        return _attr_value(self._get(what, lambda: attrs[key]))

    def attr(self, where: str, key: str, kind, *, default=...):
        """Attribute ``key`` of ``where``: ``int``, ``float``, ``str``, or ``list`` (of names, stored as JSON);
        ``default`` when it is absent, given one."""
        what = _attr_name(where, key)
        value = self.value(where, key)
        if value is None:
            if default is ...:
                self.fail(what, "missing")
            return default
        if kind is list:
            try:
                names = json.loads(value)
            except (TypeError, ValueError):
                names = None
            if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
                self.fail(what, f"expected a JSON list of names, got {value!r}")
            return names
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not (isinstance(value, str) if kind is str else number and (kind is float or isinstance(value, int))):
            words = {int: "an integer", float: "a number", str: "text"}[kind]
            self.fail(what, f"expected {words}, got {value!r}")
        return kind(value)

    def dataset(self, name: str, kind: str, shape: tuple, sizes: dict) -> np.ndarray:
        """Dataset ``name`` of ``kind`` (bool, integer, float, string) and ``shape`` (a name: any length, the
        same in every dataset of ``sizes``, which collects them), read whole (strings as a list)."""
        import h5py

        d = self._get(name, lambda: self.f[name])
        if not isinstance(d, h5py.Dataset):
            self.fail(name, "expected a dataset, got a group")
        got = (_kind_of(d.dtype), tuple(d.shape or ()))
        want = tuple(sizes.get(x, x) for x in shape)
        fits = (got[0] == kind and len(got[1]) == len(want)
                and all(w == g if isinstance(w, int) else g > 0 for w, g in zip(want, got[1])))
        if not fits:
            self.fail(name, f"expected {kind} {_shape_text(want)}, got {got[0]} {_shape_text(got[1])}")
        sizes.update({w: g for w, g in zip(want, got[1]) if not isinstance(w, int)})
        if kind == "string":
            text = self._get(name, lambda: d.asstr()[()])
            return text if isinstance(text, str) else list(text)
        return self._get(name, lambda: d[()])

    def sessions(self) -> list:
        what = "/sessions/json"
        text = self.dataset(what, "string", (), {})
        try:
            sessions = json.loads(text)
        except (TypeError, ValueError):
            sessions = None
        if not isinstance(sessions, list) or not sessions:
            self.fail(what, "expected the JSON list of the database's sessions (at least one)")
        for i, s in enumerate(sessions):
            if not isinstance(s, dict):
                self.fail(what, f"session {i}: expected a JSON object, got {s!r}")
            for key, kind in _SESSION_KEYS.items():
                v, low = s.get(key), 0 if key == "n_frames" else 1
                if not isinstance(v, kind) or isinstance(v, bool) or kind is int and v < low:
                    words = {str: "text", dict: "an object", int: f"an integer of at least {low}"}[kind]
                    self.fail(what, f"session {i}: expected {key!r} {words}, got {v!r}")
            groups = s["scheme_groups"]
            if not all(isinstance(ix, list) and all(isinstance(x, int) and x >= 0 for x in ix)
                       for ix in groups.values()):
                self.fail(what, f"session {i}: expected 'scheme_groups' to name lists of point numbers")
        return sessions

    def options(self):
        from facedisk.model import GateOptions

        text = self.attr("/", "options", str)
        try:
            return GateOptions(**json.loads(text))
        except (TypeError, ValueError) as exc:
            self.fail(_attr_name("/", "options"), f"expected the gate options as JSON ({exc})")


def _attr_name(where: str, key: str) -> str:
    return f"attribute {key!r}" + (f" of {where}" if where != "/" else "")


def _kind_of(dtype) -> str:
    """``bool``, ``integer``, ``float``, ``string`` or the dtype itself, of an HDF5 dataset."""
    import h5py

    if h5py.check_string_dtype(dtype) is not None:
        return "string"
    return {"b": "bool", "i": "integer", "u": "integer", "f": "float"}.get(dtype.kind, str(dtype))


def _shape_text(shape) -> str:
    return "(" + ", ".join(map(str, shape)) + ("," if len(shape) == 1 else "") + ")"


def _check_rows(path: Path, sessions: list, a: dict) -> None:
    """The rows are every frame of each session once, the overrides are codes, the scheme fits the points."""
    def fail(what, problem):
        raise ValueError(f"{path}: damaged database file: {what}: {problem}")

    s, f = a["session"], a["frame"]
    if len(s) and not (s.min() >= 0 and s.max() < len(sessions)):
        fail("/frames/session", f"expected session numbers 0..{len(sessions) - 1}, got {int(s.min())}..{int(s.max())}")
    for i, info in enumerate(sessions):
        if not np.array_equal(np.sort(f[s == i]), np.arange(info["n_frames"])):
            fail("/frames/frame", f"expected each of the {info['n_frames']} frames of session {i} once")
    if not np.isin(a["override"], (_INCLUDE, _NONE, _EXCLUDE)).all():
        fail("/frames/override", f"expected {_EXCLUDE}, {_NONE} or {_INCLUDE} (exclude, none, include)")
    points = a["landmarks"].shape[1]
    for i, info in enumerate(sessions):
        if any(x >= points for ix in info["scheme_groups"].values() for x in ix):
            fail("/sessions/json", f"session {i}: its scheme names points past the {points} of /frames/landmarks")

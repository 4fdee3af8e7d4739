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

from ._session import Session, sha256_of, temp_path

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
_ARRAYS = ("session", "frame", "landmarks", "status", "confidence", "set_at", "occluded_mark", "features", "override",
           "override_at", "clamped", "included")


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
        out.append(np.arange(lo, hi + 1))
    if not out:
        raise ValueError(f"frames: expected at least one frame, got {spec!r}")
    f = np.unique(np.concatenate(out))
    if n_frames is not None and f[-1] >= n_frames:
        raise ValueError(f"frames: expected frames below {n_frames}, got {int(f[-1])}")
    return f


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
        """Read a database; with ``check``, refuse one whose sessions changed (:class:`DatabaseChanged`)."""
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
    for k in ("set_by", "override_by"):
        fr.create_dataset(k, data=np.array(db.arrays[k], dtype=object), dtype=str_t)
    gates = f.create_group("gates")
    gates.attrs["schema_version"] = SCHEMA_VERSION
    gates.attrs["names"] = json.dumps(list(GATES))
    for name in GATES:
        gates.create_dataset(f"value_{name}", data=np.asarray(db.values[name], np.float32))
        gates.create_dataset(f"failed_{name}", data=np.asarray(db.failed[name], bool))


def _read(path: Path) -> Database:
    import h5py

    from facedisk.model import GATES, GateOptions

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not an HDF5 file ({exc})") from None
    with f:
        if f.attrs.get("format") != DB_FORMAT:
            raise ValueError(f"{path}: not a facedisk database (format={f.attrs.get('format')!r})")
        v = int(f.attrs.get("schema_version", -1))
        if v != SCHEMA_VERSION:
            raise ValueError(f"{path}: database schema_version {v} is not supported (expected {SCHEMA_VERSION})")
        try:
            sessions = json.loads(f["sessions/json"].asstr()[()])
            arrays = {k: f["frames"][k][()] for k in _ARRAYS}
            for k in ("set_by", "override_by"):
                arrays[k] = list(f["frames"][k].asstr()[()])
            names = json.loads(f["gates"].attrs["names"])
            values = {g: f["gates"][f"value_{g}"][()].astype(np.float64) for g in names}
            failed = {g: f["gates"][f"failed_{g}"][()] for g in names}
            options = GateOptions(**json.loads(f.attrs["options"]))
            created = float(f.attrs.get("created", 0.0))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{path}: a damaged or incomplete database ({exc})") from None
    missing = [g for g in GATES if g not in values]
    if missing:
        raise ValueError(f"{path}: the database lacks the gates {', '.join(missing)}")
    return Database(path=path, sessions=sessions, arrays=arrays, values=values, failed=failed, options=options,
                    created=created)

"""Training samples: the frames of sessions whose landmarks are usable, and their images.

A frame is a sample when its status is one of :data:`USABLE_STATUSES` and all
its points are finite. :class:`TrainingSamples` holds their landmarks and where
each comes from (session, frame, file hashes, schemes), and decodes their
images on demand, in row order, so that a build streams a long video once.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ._session import Session, Status, sha256_of

__all__ = ["TrainingSamples", "Truth", "USABLE_STATUSES"]

#: Session statuses whose landmarks are used.
USABLE_STATUSES = ("MANUAL", "TRACKED", "CORRECTED")
#: Below this share of a session's frames, its wanted frames are read by seeking, above it by decoding in order.
_SEEK_SHARE = 0.2


def _tqdm(iterable=None, **kw):
    from tqdm.auto import tqdm

    return tqdm(iterable, disable=None, **kw)


class Truth(NamedTuple):
    """Known expression activations of the samples (the sample actor's), from a ``.npz``.

    Attributes
    ----------
    activations : (N, n_expr) ndarray or None
        One row per sample; ``None`` when the file describes other frames
        (the samples come from more than one session).
    names : list of str or None
        The expressions' names, when the file has them.
    path : Path or None
        The file (``None``: none was found).
    """

    activations: np.ndarray | None
    names: list | None
    path: Path | None


@dataclass(frozen=True, eq=False)
class TrainingSamples:
    """The usable frames of sessions, in session then frame order.

    Build with :meth:`from_sessions`.

    Attributes
    ----------
    paths : tuple of Path
        The session files, as given.
    session : (N,) int ndarray
        Each sample's session (index into ``paths``).
    frame : (N,) int ndarray
        Each sample's frame in its session.
    landmarks : (N, P, 2) float64 ndarray
        Each sample's landmarks (x, y).
    sha256 : tuple of str
        Each session file's hash.
    video_sha256 : tuple of str
        Each session's video hash.
    schemes : tuple of str
        Each session's landmark scheme.
    statuses : tuple of str
        The statuses whose frames were taken.
    """

    paths: tuple
    session: np.ndarray
    frame: np.ndarray
    landmarks: np.ndarray
    sha256: tuple
    video_sha256: tuple
    schemes: tuple
    statuses: tuple = USABLE_STATUSES

    @classmethod
    def from_sessions(cls, session_paths, *, statuses=USABLE_STATUSES) -> "TrainingSamples":
        """The frames of ``session_paths`` whose landmarks are usable.

        Parameters
        ----------
        session_paths : sequence of str or Path
            Session files, all with the same number of landmarks per frame.
        statuses : sequence of str, optional
            Status names (see :class:`Status`) whose landmarks are used.

        Returns
        -------
        samples : TrainingSamples
        """
        paths = tuple(Path(p) for p in session_paths)
        if not paths:
            raise ValueError("sessions: expected at least one session file, got none")
        usable = [int(getattr(Status, s)) for s in statuses]
        parts = [_read_session(p, i, usable) for i, p in enumerate(paths)]
        for p, part in zip(paths[1:], parts[1:]):
            if part["landmarks"].shape[1] != parts[0]["landmarks"].shape[1]:
                raise ValueError(f"{p}: has {part['landmarks'].shape[1]} landmarks per frame, {paths[0]} has "
                                 f"{parts[0]['landmarks'].shape[1]}")
        return cls(paths=paths, **{k: np.concatenate([q[k] for q in parts]) for k in ("session", "frame", "landmarks")},
                   **{k: tuple(q[k] for q in parts) for k in ("sha256", "video_sha256", "schemes")},
                   statuses=tuple(statuses))

    def __len__(self) -> int:
        return len(self.frame)

    def find(self, frame: int, *, session: int = 0) -> int | None:
        """The row of ``frame`` of session number ``session``, or ``None`` when it is not a sample."""
        hit = np.flatnonzero((self.session == session) & (self.frame == int(frame)))
        return int(hit[0]) if len(hit) else None

    def inputs(self) -> list[dict]:
        """Each session's path, hashes, scheme and number of samples (JSON-able)."""
        return [{"path": str(p), "sha256": h, "video_sha256": v, "scheme": sc,
                 "frames_used": int((self.session == i).sum())}
                for i, (p, h, v, sc) in enumerate(zip(self.paths, self.sha256, self.video_sha256, self.schemes))]

    def provenance(self, **parameters) -> dict:
        """The samples' provenance for :func:`facedisk.model.build_bundle`.

        Parameters
        ----------
        **parameters
            More parameters of the build to record (e.g. ``neutral_frame``).

        Returns
        -------
        provenance : dict
            ``inputs`` (:meth:`inputs`), ``parameters`` (these and ``statuses``)
            and ``samples`` (``session`` and ``frame`` of every sample).
        """
        return {"inputs": self.inputs(), "parameters": {**parameters, "statuses": list(self.statuses)},
                "samples": {"session": self.session, "frame": self.frame}}

    def images(self, rows=None, *, desc: str = "decoding frames"):
        """The decoded images of ``rows``, in the order of ``rows``.

        Each session's video is read once, in order: sparse frames by seeking,
        dense ones by decoding through.

        Parameters
        ----------
        rows : (M,) array_like of int, optional
            Sample rows (default: all, in order). Unsorted rows are decoded in
            order, then returned in the order asked.
        desc : str, optional
            The progress bar's label.

        Returns
        -------
        images : iterator of (H, W, 3) uint8 ndarray
            BGR images, as the video gives them.
        """
        rows = self._check_rows(rows)
        if np.all(np.diff(rows) >= 0):
            return self._decode(rows, desc)
        order = np.argsort(rows, kind="stable")
        out = [None] * len(rows)
        for i, image in zip(order, self._decode(rows[order], desc)):
            out[i] = image
        return iter(out)

    def truth(self, path=None) -> Truth:
        """Known activations of the samples from a ``.npz`` with ``activations (n_frames, n_expr)``.

        Parameters
        ----------
        path : str or Path, optional
            The file (and its ``expressions`` names, when present) of the first
            session's frames. Default: ``<video stem>_truth.npz`` beside the
            first session's video, when it exists.

        Returns
        -------
        truth : Truth
        """
        if path is None:
            with Session.open(self.paths[0], mode="r") as s:
                video = Path(s.video_path)
            path = video.with_name(video.stem + "_truth.npz")
            if not path.is_file():
                return Truth(None, None, None)
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                act = np.asarray(z["activations"], dtype=np.float64)
                names = [str(s) for s in z["expressions"]] if "expressions" in z else None
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not a truth file with 'activations' ({exc})") from None
        if self.session.max() > 0:
            return Truth(None, None, path)  # the truth describes the first session only
        if act.ndim != 2 or act.shape[0] <= self.frame.max():
            raise ValueError(f"{path}: activations of shape {act.shape} do not cover the session's frames")
        return Truth(act[self.frame], names, path)

    # ------------------------------------------------------------------ decoding
    def _check_rows(self, rows) -> np.ndarray:
        n = len(self)
        if rows is None:
            return np.arange(n)
        r = np.asarray(rows)
        if r.ndim != 1 or (r.size and r.dtype.kind not in "iu"):
            raise ValueError(f"rows: expected a 1-D array of sample rows, got shape {r.shape}, dtype {r.dtype}")
        r = r.astype(np.int64)
        if r.size and (r.min() < 0 or r.max() >= n):
            raise ValueError(f"rows: expected rows in [0, {n}), got {r.min()}..{r.max()}")
        return r

    def _decode(self, rows: np.ndarray, desc: str):
        """Yield the images of the increasing ``rows``, one session after the other."""
        bar = _tqdm(total=len(rows), desc=desc, unit="frame")
        try:
            for i, path in enumerate(self.paths):
                want = self.frame[rows[self.session[rows] == i]]
                if len(want):
                    for image in _session_frames(path, want):
                        yield image
                        bar.update(1)
        finally:
            bar.close()


def _read_session(path: Path, number: int, usable) -> dict:
    """One session's usable frames, their landmarks, and its hashes and scheme."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such session file")
    with Session.open(path, mode="r") as s:
        L = np.asarray(s.landmarks, dtype=np.float64)
        ok = np.isin(np.asarray(s.status), usable) & np.isfinite(L).all(axis=(1, 2))
        idx = np.flatnonzero(ok)
        part = {"session": np.full(len(idx), number), "frame": idx, "landmarks": L[idx],
                "video_sha256": s.video_sha256, "schemes": str(getattr(s.scheme, "name", s.scheme))}
    part["sha256"] = sha256_of(path)
    return part


def _session_frames(path: Path, want: np.ndarray):
    """Yield the frames ``want`` (increasing, repeats allowed) of the session's video."""
    with Session.open(path, mode="r") as s:
        src = s.source()
        try:
            if len(want) < _SEEK_SHARE * s.n_frames:  # sparse: seek
                for f in want:
                    yield src.read(int(f))
                return
            got = 0
            for index, _t, image in src:
                while got < len(want) and want[got] == index:
                    yield image
                    got += 1
                if got == len(want):
                    break
            if got != len(want):
                raise ValueError(f"{path}: the video ended after {got} of the {len(want)} frames with landmarks")
        finally:
            src.close()

"""Qt-free logic of the annotation workstation.

Everything the napari widget does that is not drawing lives here, on plain arrays and a
:class:`capture.Session`, so that it is tested without a viewer:

- converting between session landmarks ``(n_frames, n_points, 2)`` in **(x, y)** order and
  napari Points data ``(M, 3)`` rows ``(frame, y, x)`` (napari uses row/column order);
- the order in which the user visits frames (next flagged / unannotated / low-confidence);
- per-point colours from the landmark scheme and the frame's status, and the scheme's edges
  as napari Vectors data;
- the mean shape placed on a new frame;
- :class:`EditController`: applying a user's edit to the session (``MANUAL`` on a frame that
  had no landmarks, ``CORRECTED`` otherwise) with who and when, never overwriting a human's
  landmarks without an explicit confirmation, and undoing the last edits.
"""

from __future__ import annotations

import getpass
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = [
    "ConfirmationRequired",
    "EditController",
    "Edit",
    "NAVIGATION_KINDS",
    "edge_vectors",
    "frame_rows",
    "landmarks_to_points",
    "mean_shape",
    "navigation_mask",
    "next_frame",
    "place_shape",
    "point_colours",
    "points_to_landmarks",
    "scheme_colours",
    "scheme_edges",
    "template_shape",
]

#: What "next" can mean in the widget's navigation buttons.
NAVIGATION_KINDS = ("flagged", "unannotated", "low_confidence", "annotated")


def _status_enum():
    from facedisk.capture import Status

    return Status


# --------------------------------------------------------------------------------------------
# landmarks <-> napari Points
# --------------------------------------------------------------------------------------------


def _as_landmarks(landmarks, name="landmarks") -> np.ndarray:
    arr = np.asarray(landmarks, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 2:
        raise ValueError(f"{name}: expected an (n_frames, n_points, 2) array of (x, y), got shape {arr.shape}")
    return arr


def landmarks_to_points(landmarks):
    """Session landmarks to napari Points rows.

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
        ``(x, y)`` pixel coordinates, NaN where a frame (or a point) has none.

    Returns
    -------
    data : (M, 3) ndarray of float64
        One row ``(frame, y, x)`` per finite landmark, ordered by frame then point.
    frames : (M,) ndarray of int64
        The frame of each row.
    points : (M,) ndarray of int64
        The point index (in the scheme) of each row.
    """
    lm = _as_landmarks(landmarks)
    ok = np.all(np.isfinite(lm), axis=-1)
    frames, points = np.nonzero(ok)
    xy = lm[frames, points]
    data = np.column_stack([frames.astype(np.float64), xy[:, 1], xy[:, 0]])
    return data, frames.astype(np.int64), points.astype(np.int64)


def points_to_landmarks(data, frames, points, *, n_frames, n_points):
    """napari Points rows back to session landmarks.

    Parameters
    ----------
    data : (M, 3) array_like
        ``(frame, y, x)`` rows (the frame coordinate is ignored: ``frames`` says where a row
        belongs, so a point dragged in 2-D keeps its frame).
    frames, points : (M,) array_like of int
        Frame and point index of each row (the layer's ``features``).
    n_frames, n_points : int
        Shape of the result.

    Returns
    -------
    landmarks : (n_frames, n_points, 2) ndarray of float64
        ``(x, y)``, NaN where no row gives a point.
    """
    d = np.asarray(data, dtype=np.float64).reshape(-1, 3) if len(data) else np.zeros((0, 3))
    f = np.asarray(frames, dtype=np.int64).ravel()
    p = np.asarray(points, dtype=np.int64).ravel()
    if not (len(d) == len(f) == len(p)):
        raise ValueError(
            f"frames, points: expected one entry per data row ({len(d)}), got {len(f)} and {len(p)}"
        )
    if len(f) and (f.min() < 0 or f.max() >= n_frames or p.min() < 0 or p.max() >= n_points):
        raise ValueError(
            f"frames, points: expected frames in [0, {n_frames}) and points in [0, {n_points}), "
            f"got frames [{f.min()}, {f.max()}] and points [{p.min()}, {p.max()}]"
        )
    out = np.full((n_frames, n_points, 2), np.nan)
    out[f, p, 0] = d[:, 2]
    out[f, p, 1] = d[:, 1]
    return out


def frame_rows(frames, frame: int) -> np.ndarray:
    """Indices of the Points rows that belong to ``frame``; ``frames`` is ``(M,)`` int."""
    return np.flatnonzero(np.asarray(frames) == int(frame))


# --------------------------------------------------------------------------------------------
# navigation
# --------------------------------------------------------------------------------------------


def navigation_mask(status, *, kind, review=None, confidence=None, threshold=0.5):
    """Frames a "next ..." button stops at.

    Parameters
    ----------
    status : (n_frames,) array_like of int
        :class:`capture.Status` codes.
    kind : {"flagged", "unannotated", "low_confidence", "annotated"}
        ``flagged``: frames marked for review (``review``) and not yet checked by a human
        (not ``MANUAL``/``CORRECTED``); ``unannotated``: status ``NONE``; ``low_confidence``:
        tracked frames whose confidence is below ``threshold`` (or unknown);
        ``annotated``: ``MANUAL`` or ``CORRECTED``.
    review : (n_frames,) array_like of bool, or (K,) array_like of int, optional
        Frames flagged for review, as a mask or as frame indices.
    confidence : (n_frames,) array_like of float, optional
        Tracker confidence (NaN where none).
    threshold : float
        Confidence below which a tracked frame counts as low.

    Returns
    -------
    mask : (n_frames,) ndarray of bool
    """
    S = _status_enum()
    st = np.asarray(status).astype(np.int64).ravel()
    n = len(st)
    human = np.isin(st, [int(S.MANUAL), int(S.CORRECTED)])
    if kind == "flagged":
        flags = np.zeros(n, dtype=bool)
        if review is not None:
            r = np.asarray(review)
            if r.dtype == bool:
                if r.shape != (n,):
                    raise ValueError(f"review: expected a ({n},) bool mask, got shape {r.shape}")
                flags = r.copy()
            elif r.size:
                idx = r.astype(np.int64).ravel()
                if idx.min() < 0 or idx.max() >= n:
                    raise ValueError(f"review: expected frame indices in [0, {n}), got [{idx.min()}, {idx.max()}]")
                flags[idx] = True
        return flags & ~human
    if kind == "unannotated":
        return st == int(S.NONE)
    if kind == "annotated":
        return human
    if kind == "low_confidence":
        tracked = st == int(S.TRACKED)
        if confidence is None:
            return tracked
        c = np.asarray(confidence, dtype=np.float64).ravel()
        if c.shape != (n,):
            raise ValueError(f"confidence: expected ({n},) values, got shape {c.shape}")
        with np.errstate(invalid="ignore"):
            return tracked & ~(c >= threshold)
    raise ValueError(f"kind: expected one of {NAVIGATION_KINDS}, got {kind!r}")


def next_frame(current: int, mask, *, direction: int = 1, wrap: bool = True):
    """The next frame after ``current`` (``direction=-1``: before it) where ``mask`` is true.

    Parameters
    ----------
    current : int
        The frame shown now (never returned unless it is the only candidate and ``wrap``).
    mask : (n_frames,) array_like of bool
        Candidate frames (see :func:`navigation_mask`).
    direction : {1, -1}
    wrap : bool
        Continue from the other end of the video.

    Returns
    -------
    int or None
        None when no frame qualifies.
    """
    m = np.asarray(mask, dtype=bool).ravel()
    if direction not in (1, -1):
        raise ValueError(f"direction: expected 1 or -1, got {direction!r}")
    idx = np.flatnonzero(m)
    if idx.size == 0:
        return None
    cur = int(current)
    if direction == 1:
        after = idx[idx > cur]
        if after.size:
            return int(after[0])
        return int(idx[0]) if wrap else None
    before = idx[idx < cur]
    if before.size:
        return int(before[-1])
    return int(idx[-1]) if wrap else None


# --------------------------------------------------------------------------------------------
# colours and edges
# --------------------------------------------------------------------------------------------

_PALETTE = np.array(
    [
        [0.894, 0.102, 0.110],
        [0.216, 0.494, 0.722],
        [0.302, 0.686, 0.290],
        [0.596, 0.306, 0.639],
        [1.000, 0.498, 0.000],
        [1.000, 1.000, 0.200],
        [0.651, 0.337, 0.157],
        [0.969, 0.506, 0.749],
        [0.400, 0.761, 0.647],
    ]
)


def _to_rgba(colour) -> np.ndarray:
    """One colour (name, '#rrggbb', RGB/RGBA floats in [0, 1] or ints in [0, 255]) to RGBA."""
    if isinstance(colour, str):
        from matplotlib.colors import to_rgba

        return np.asarray(to_rgba(colour), dtype=np.float64)
    c = np.asarray(colour, dtype=np.float64).ravel()
    if c.size not in (3, 4):
        raise ValueError(f"colour: expected 3 or 4 components, got {c.size}")
    if c.max() > 1.0:
        c = c / 255.0
    return np.append(c, 1.0) if c.size == 3 else c


def scheme_colours(scheme, n_points: int) -> np.ndarray:
    """Per-point RGBA colours of a landmark scheme.

    The scheme's own colours are used when it has them (per point, or per group); points
    outside every coloured group get a palette colour by group, and a scheme with neither
    gets one colour.

    Parameters
    ----------
    scheme : capture.LandmarkScheme or None
    n_points : int

    Returns
    -------
    colours : (n_points, 4) ndarray of float64
    """
    out = np.tile([1.0, 0.85, 0.0, 1.0], (n_points, 1))
    if scheme is None:
        return out
    groups = _scheme_groups(scheme, n_points)
    for gi, (_, idx) in enumerate(groups.items()):
        out[idx] = np.append(_PALETTE[gi % len(_PALETTE)], 1.0)
    per_point = None
    for attr in ("point_colours", "point_colors"):
        v = getattr(scheme, attr, None)
        if callable(v):
            v = v()
        if v is not None:
            per_point = v
            break
    if per_point is not None:
        arr = [_to_rgba(c) for c in per_point]
        if len(arr) == n_points:
            return np.asarray(arr)
    colours = getattr(scheme, "colours", None) or getattr(scheme, "colors", None)
    if isinstance(colours, dict):
        for name, c in colours.items():
            if name in groups:
                out[groups[name]] = _to_rgba(c)
    elif colours is not None and len(colours) == n_points:
        return np.asarray([_to_rgba(c) for c in colours])
    return out


def _scheme_groups(scheme, n_points: int) -> dict:
    groups = getattr(scheme, "groups", None) or {}
    out = {}
    if isinstance(groups, dict):
        for name, idx in groups.items():
            idx = np.asarray(list(idx) if not isinstance(idx, slice) else range(n_points)[idx], dtype=np.int64)
            out[name] = idx[(idx >= 0) & (idx < n_points)]
    return out


def scheme_edges(scheme, n_points: int) -> np.ndarray:
    """The scheme's connections as an ``(E, 2)`` int array of point indices (may be empty)."""
    e = getattr(scheme, "edges", None) if scheme is not None else None
    if callable(e):
        e = e()
    if e is None:
        return np.zeros((0, 2), dtype=np.int64)
    e = np.asarray(e, dtype=np.int64).reshape(-1, 2)
    keep = np.all((e >= 0) & (e < n_points), axis=1)
    return e[keep]


#: How a frame's status changes the look of its points: (face alpha, border RGBA).
_STATUS_STYLE = {
    "NONE": (0.35, (0.75, 0.75, 0.75, 1.0)),  # placed, not yet saved
    "MANUAL": (1.0, (1.0, 1.0, 1.0, 1.0)),
    "TRACKED": (0.7, (0.1, 0.1, 0.1, 1.0)),
    "CORRECTED": (1.0, (0.2, 1.0, 0.2, 1.0)),
    "REJECTED": (0.5, (1.0, 0.0, 0.0, 1.0)),
}


def point_colours(point_rgba, frame_status, frames, points):
    """Face and border colours of Points rows from the scheme and the frame's status.

    The face keeps the scheme's colour (so groups stay recognisable) with an opacity that
    says how much to trust it (tracked points are translucent); the border says the status
    (white manual, green corrected, dark tracked, red rejected, grey placed-not-saved).

    Parameters
    ----------
    point_rgba : (n_points, 4) array_like
        Per-point colours (:func:`scheme_colours`).
    frame_status : (n_frames,) array_like of int
        :class:`capture.Status` of every frame.
    frames, points : (M,) array_like of int
        Frame and point of each row.

    Returns
    -------
    face, border : (M, 4) ndarray of float64
    """
    S = _status_enum()
    rgba = np.asarray(point_rgba, dtype=np.float64)
    st = np.asarray(frame_status).astype(np.int64)
    f = np.asarray(frames, dtype=np.int64)
    p = np.asarray(points, dtype=np.int64)
    face = rgba[p].copy()
    border = np.zeros((len(f), 4))
    row_status = st[f]
    for name, (alpha, bcol) in _STATUS_STYLE.items():
        sel = row_status == int(S[name])
        face[sel, 3] = alpha
        border[sel] = bcol
    return face, border


def edge_vectors(landmarks_frame, edges, frame: int, *, return_index: bool = False):
    """One frame's scheme edges as napari Vectors data.

    Parameters
    ----------
    landmarks_frame : (n_points, 2) array_like
        ``(x, y)`` of the frame's points (NaN where none; edges touching them are dropped).
    edges : (E, 2) array_like of int
    frame : int
    return_index : bool
        Also return which edges were kept.

    Returns
    -------
    vectors : (E', 2, 3) ndarray
        ``[[frame, y0, x0], [0, y1 - y0, x1 - x0]]`` per edge (napari's start + projection).
    kept : (E',) ndarray of int
        Rows of ``edges`` drawn (with ``return_index``).
    """
    xy = np.asarray(landmarks_frame, dtype=np.float64)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if e.size == 0:
        empty = np.zeros((0, 2, 3))
        return (empty, np.zeros(0, np.int64)) if return_index else empty
    a, b = xy[e[:, 0]], xy[e[:, 1]]
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    a, b = a[ok], b[ok]
    out = np.zeros((len(a), 2, 3))
    out[:, 0, 0] = frame
    out[:, 0, 1] = a[:, 1]
    out[:, 0, 2] = a[:, 0]
    out[:, 1, 1] = b[:, 1] - a[:, 1]
    out[:, 1, 2] = b[:, 0] - a[:, 0]
    return (out, np.flatnonzero(ok)) if return_index else out


# --------------------------------------------------------------------------------------------
# mean shape
# --------------------------------------------------------------------------------------------


def _human_frames(status) -> np.ndarray:
    S = _status_enum()
    st = np.asarray(status).astype(np.int64)
    return np.flatnonzero(np.isin(st, [int(S.MANUAL), int(S.CORRECTED)]))


def mean_shape(landmarks, status, *, template=None):
    """Mean shape of the human-annotated frames (generalized Procrustes).

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
    status : (n_frames,) array_like of int
    template : (n_points, 2) array_like, optional
        Used when no frame is annotated by a human yet (e.g. the scheme's reference shape).

    Returns
    -------
    mean : (n_points, 2) ndarray
        Centred on the origin, unit Frobenius norm (the scale comes from :func:`place_shape`).
    """
    from facedisk.model._procrustes import generalized_procrustes

    lm = _as_landmarks(landmarks)
    human = [k for k in _human_frames(status) if np.all(np.isfinite(lm[k]))]
    if len(human) >= 2:
        return generalized_procrustes(lm[human]).mean
    shape = lm[human[0]] if human else None
    if shape is None:
        if template is None:
            raise ValueError(
                "landmarks: no frame is annotated yet and the scheme has no template shape; "
                "place the first frame's points by hand"
            )
        shape = np.asarray(template, dtype=np.float64)
        if shape.shape != lm.shape[1:]:
            raise ValueError(f"template: expected shape {lm.shape[1:]}, got {shape.shape}")
    c = shape - shape.mean(axis=0)
    return c / np.linalg.norm(c)


def template_shape(scheme, n_points: int) -> np.ndarray:
    """A starting shape for a session with no annotated frame yet.

    The iBUG 68 scheme uses the sample actor's base face (``capture/data/astronaut_ibug68.pts``);
    any other scheme gets its points on an ellipse, group after group, to drag into place.

    Returns
    -------
    shape : (n_points, 2) ndarray of (x, y)
    """
    from pathlib import Path

    if scheme is not None and getattr(scheme, "name", None) == "ibug68" and n_points == 68:
        from facedisk import capture

        pts = Path(capture.__file__).with_name("data") / "astronaut_ibug68.pts"
        if pts.is_file():
            from facedisk.capture import read_pts

            return np.asarray(read_pts(pts, n_points=68), dtype=np.float64)
    t = np.linspace(0.0, 2.0 * np.pi, n_points, endpoint=False)
    return np.column_stack([0.8 * np.sin(t), -np.cos(t)])


def place_shape(mean, landmarks, status, frame: int, *, image_size):
    """Where to put the mean shape on ``frame``: aligned to the nearest frame with landmarks.

    The mean is mapped by the similarity that best fits it to the nearest frame (any status)
    that has a full set of landmarks, so it starts near the face; with none, it is centred
    in the image with a height of half the image's.

    Parameters
    ----------
    mean : (n_points, 2) array_like
    landmarks : (n_frames, n_points, 2) array_like
    status : (n_frames,) array_like of int
        Unused but for symmetry with :func:`mean_shape` (every frame with points counts).
    frame : int
    image_size : (int, int)
        ``(width, height)`` of the video.

    Returns
    -------
    shape : (n_points, 2) ndarray of (x, y)
    """
    from facedisk.model._procrustes import apply_similarity, similarity_align

    m = np.asarray(mean, dtype=np.float64)
    lm = _as_landmarks(landmarks)
    full = np.flatnonzero(np.all(np.isfinite(lm), axis=(1, 2)))
    full = full[full != frame]
    if full.size:
        near = int(full[np.argmin(np.abs(full - frame))])
        return apply_similarity(similarity_align(m, lm[near]), m)
    w, h = image_size
    span = np.ptp(m[:, 1]) or 1.0
    return m * (0.5 * h / span) + np.array([w / 2.0, h / 2.0])


# --------------------------------------------------------------------------------------------
# edits
# --------------------------------------------------------------------------------------------


class ConfirmationRequired(RuntimeError):
    """An edit would replace a human's landmarks and was not confirmed."""


@dataclass
class Edit:
    """One applied edit, enough to undo it.

    Attributes
    ----------
    frame : int
    before : (n_points, 2) ndarray
        The frame's landmarks before (NaN where none).
    status_before : int
    confidence_before : float
    review_before : str or None
        The frame's "to review" reason before (None: not marked).
    after : (n_points, 2) ndarray
    status_after : int
    who : str
    when : float
        ``time.time()`` of the edit.
    """

    frame: int
    before: np.ndarray
    status_before: int
    confidence_before: float
    review_before: str | None
    after: np.ndarray
    status_after: int
    who: str
    when: float = field(default_factory=time.time)


class EditController:
    """Applies a user's edits to a session, with a confirmation path and undo.

    The controller keeps working copies of the session's ``landmarks``, ``status``,
    ``confidence`` and review flags (what the viewer shows) and writes every accepted edit
    through ``session.set_landmarks`` at once (the session store journals it, so an edit
    that returned is never lost).

    Parameters
    ----------
    session : capture.Session
        Opened for writing.
    user : str, optional
        Who edits (default: the login name); recorded as ``source="user:<user>"``.
    """

    def __init__(self, session, *, user: str | None = None):
        self.session = session
        self.user = user or _login()
        self.undo_stack: list[Edit] = []
        self.reload()

    # -- state -------------------------------------------------------------------------------
    def reload(self) -> None:
        """Re-read the working copies from the session (after tracking, say)."""
        s = self.session
        self.landmarks = np.array(s.landmarks, dtype=np.float64)
        self.status = np.array(s.status).astype(np.int64)
        conf = getattr(s, "confidence", None)
        self.confidence = (
            np.full(len(self.status), np.nan) if conf is None else np.array(conf, dtype=np.float64)
        )
        self.review = np.zeros(len(self.status), dtype=bool)
        self.reasons = {int(k): str(v) for k, v in dict(getattr(s, "review_reasons", {}) or {}).items()}
        rf = np.asarray(getattr(s, "review_frames", []), dtype=np.int64)
        if rf.size:
            self.review[rf] = True

    @property
    def n_frames(self) -> int:
        return self.landmarks.shape[0]

    @property
    def n_points(self) -> int:
        return self.landmarks.shape[1]

    @property
    def source(self) -> str:
        return f"user:{self.user}"

    def _check_frame(self, frame) -> int:
        k = int(frame)
        if not 0 <= k < self.n_frames:
            raise ValueError(f"frame: expected an index in [0, {self.n_frames}), got {frame}")
        return k

    def needs_confirmation(self, frame: int) -> bool:
        """Whether editing ``frame`` would replace landmarks a human placed or checked."""
        S = _status_enum()
        return int(self.status[self._check_frame(frame)]) in (int(S.MANUAL), int(S.CORRECTED))

    def describe(self, frame: int) -> str:
        """A sentence on who set ``frame`` and how (for a confirmation dialog)."""
        S = _status_enum()
        k = self._check_frame(frame)
        name = S(int(self.status[k])).name.lower()
        who, when = _frame_source(self.session, k)
        text = f"frame {k} has {name} landmarks"
        if who:
            text += f" set by {who}"
        if when:
            text += f" on {when}"
        return text

    # -- edits -------------------------------------------------------------------------------
    def apply_edit(self, frame: int, points, *, confirm: Callable[[str], bool] | None = None) -> Edit:
        """Write the user's landmarks for one frame.

        Status: ``MANUAL`` on a frame that had none (``NONE``), ``MANUAL`` stays ``MANUAL``,
        anything else (tracked, rejected, corrected) becomes ``CORRECTED``.

        Parameters
        ----------
        frame : int
        points : (n_points, 2) array_like
            ``(x, y)``, all finite.
        confirm : callable, optional
            ``confirm(message) -> bool``, asked when the frame holds a human's landmarks;
            without it (or when it returns False) such an edit raises and nothing changes.

        Returns
        -------
        Edit

        Raises
        ------
        ConfirmationRequired
            The frame is ``MANUAL``/``CORRECTED`` and the edit was not confirmed.
        """
        S = _status_enum()
        k = self._check_frame(frame)
        xy = np.asarray(points, dtype=np.float64)
        if xy.shape != (self.n_points, 2) or not np.all(np.isfinite(xy)):
            raise ValueError(
                f"points: expected ({self.n_points}, 2) finite (x, y) values, got shape {xy.shape}"
                + ("" if xy.shape != (self.n_points, 2) else " with NaN")
            )
        old = int(self.status[k])
        force = False
        if old in (int(S.MANUAL), int(S.CORRECTED)):
            msg = f"{self.describe(k)}. Replace them with your edit?"
            if confirm is None or not confirm(msg):
                raise ConfirmationRequired(msg)
            force = True
        new = int(S.MANUAL) if old in (int(S.NONE), int(S.MANUAL)) else int(S.CORRECTED)
        return self._write(k, xy, new, force=force)

    def accept(self, frame: int):
        """The user checked ``frame``'s landmarks and keeps them.

        Tracked or rejected landmarks become ``CORRECTED`` (kept as they are; they become
        training data for the next tracking); a frame already ``MANUAL``/``CORRECTED`` is
        left alone (returns None); landmarks placed on a frame without any (the mean
        shape) are written as ``MANUAL``.

        Returns
        -------
        Edit or None
        """
        S = _status_enum()
        k = self._check_frame(frame)
        old = int(self.status[k])
        xy = self.landmarks[k]
        if not np.all(np.isfinite(xy)):
            raise ValueError(f"frame: {k} has no complete set of landmarks to accept")
        if old in (int(S.MANUAL), int(S.CORRECTED)):
            return None
        if old == int(S.NONE):
            return self._write(k, xy.copy(), int(S.MANUAL), force=False)
        return self._write(k, None, int(S.CORRECTED), force=False)

    def _write(self, k: int, xy, new_status: int, *, force: bool) -> Edit:
        """Write one frame: new landmarks (``xy``) or, with ``xy=None``, a status change only."""
        s = self.session
        edit = Edit(
            frame=k,
            before=self.landmarks[k].copy(),
            status_before=int(self.status[k]),
            confidence_before=float(self.confidence[k]),
            review_before=self.reasons.get(k) if self.review[k] else None,
            after=self.landmarks[k].copy() if xy is None else np.asarray(xy, dtype=np.float64).copy(),
            status_after=new_status,
            who=self.user,
        )
        with _batch(s):
            if xy is None:
                s.set_status([k], new_status, source=self.source, force=force)
            else:
                s.set_landmarks([k], edit.after[None], status=new_status, source=self.source, force=force)
            if edit.review_before is not None:
                s.clear_review([k], source=self.source)
        self.landmarks[k] = edit.after
        self.status[k] = new_status
        if xy is not None:
            self.confidence[k] = np.nan  # a person's landmarks carry no tracker confidence
        self.review[k] = False
        self.reasons.pop(k, None)
        self.undo_stack.append(edit)
        return edit

    @property
    def can_undo(self) -> bool:
        return bool(self.undo_stack)

    def undo(self):
        """Revert the last edit (the session's history records the undo as an edit too).

        Returns
        -------
        Edit or None
            The edit undone; None when there is nothing to undo.
        """
        if not self.undo_stack:
            return None
        S = _status_enum()
        e = self.undo_stack[-1]
        s = self.session
        src = f"{self.source}:undo"
        with _batch(s):
            if e.status_before == int(S.NONE) or not np.all(np.isfinite(e.before)):
                s.clear([e.frame], source=src, force=True)
            elif np.array_equal(e.before, e.after, equal_nan=True):
                s.set_status([e.frame], e.status_before, source=src, force=True)
            else:
                s.set_landmarks(
                    [e.frame], e.before[None], status=e.status_before, source=src,
                    confidence=np.float32(e.confidence_before), force=True,
                )  # fmt: skip
            if e.review_before is not None:
                s.set_review([e.frame], e.review_before, source=src)
        self.undo_stack.pop()
        k = e.frame
        self.landmarks[k] = e.before
        self.status[k] = e.status_before
        self.confidence[k] = e.confidence_before
        self.review[k] = e.review_before is not None
        if e.review_before is not None:
            self.reasons[k] = e.review_before
        return e


def _batch(session):
    """``session.batch()`` when the session has it (one durable write), else a no-op."""
    import contextlib

    b = getattr(session, "batch", None)
    return b() if callable(b) else contextlib.nullcontext()


def _frame_source(session, k: int):
    """``(who, when)`` last set frame ``k`` (``""`` where unknown)."""
    try:
        who = session.set_by[k]
        at = float(session.set_at[k])
    except (AttributeError, IndexError, TypeError):
        return "", ""
    when = time.strftime("%Y-%m-%d %H:%M", time.localtime(at)) if np.isfinite(at) else ""
    return str(who or ""), when


def _login() -> str:
    try:
        return getpass.getuser()
    except Exception:  # noqa: BLE001 - no login name in some containers
        return "user"

"""Qt-free logic of the annotation workstation: what the dock widget does, but drawing.

The widget (:mod:`annotate._widget`) talks to the session only through an
:class:`EditController`, so everything here is tested without a viewer:

- the order in which the user visits frames (next flagged / unannotated / low-confidence);
- the mean shape placed on a new frame (the scheme's :attr:`~capture.LandmarkScheme.template_shape`
  until a frame is annotated, put on the face a detector finds when no frame has landmarks);
- proposals (status ``PROPOSED``, ``facedisk prelabel``): walked like any kind of frame, accepted one
  by one or all those the user has looked at, and the person-specific AAM fitted on the shown
  frame from its placed or proposed points (:meth:`EditController.fit_frame`);
- :class:`EditController`: applying a user's edit to the session (``MANUAL`` on a frame that
  had no landmarks, ``CORRECTED`` otherwise) with who and when, never overwriting a human's
  landmarks without an explicit confirmation, undoing the last edits; saving, closing and
  reopening the session; the retrain-and-track and frame-suggestion jobs (the widget runs
  them in a napari worker thread); the texts the panel shows.

The napari layers (points, colours, edges) are built in :mod:`annotate._layers`.
"""

from __future__ import annotations

import getpass
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = [
    "ConfirmationRequired",
    "EditController",
    "Edit",
    "NAVIGATION_KINDS",
    "NAVIGATION_LABELS",
    "mean_shape",
    "navigation_mask",
    "next_frame",
    "place_shape",
    "status_name",
]

#: What "next" can mean in the widget's navigation buttons, and how the panel says it.
NAVIGATION_LABELS = {
    "flagged": "flagged for review",
    "unannotated": "without landmarks",
    "low_confidence": "low confidence",
    "annotated": "annotated by hand",
    "proposed": "proposed (to check)",
}
NAVIGATION_KINDS = tuple(NAVIGATION_LABELS)


def _status_enum():
    from facedisk.capture import Status

    return Status


def _human(status) -> np.ndarray:
    """``(n_frames,)`` bool: frames a person placed or checked (``MANUAL``/``CORRECTED``)."""
    S = _status_enum()
    return np.isin(np.asarray(status).astype(np.int64), [int(S.MANUAL), int(S.CORRECTED)])


def status_name(code) -> str:
    """The lower-case name of a :class:`capture.Status` code (``"tracked"``)."""
    return _status_enum()(int(code)).name.lower()


# --------------------------------------------------------------------------------------------
# navigation
# --------------------------------------------------------------------------------------------


def _review_mask(review, n: int) -> np.ndarray:
    """``review`` (a ``(n,)`` bool mask or frame indices, or None) as a ``(n,)`` bool mask."""
    flags = np.zeros(n, dtype=bool)
    if review is None:
        return flags
    r = np.asarray(review)
    if r.dtype == bool:
        if r.shape != (n,):
            raise ValueError(f"review: expected a ({n},) bool mask, got shape {r.shape}")
        return r.copy()
    if r.size:
        idx = r.astype(np.int64).ravel()
        if idx.min() < 0 or idx.max() >= n:
            raise ValueError(f"review: expected frame indices in [0, {n}), got [{idx.min()}, {idx.max()}]")
        flags[idx] = True
    return flags


def navigation_mask(status, *, kind, review=None, confidence=None, threshold=0.5):
    """Frames a "next ..." button stops at.

    Parameters
    ----------
    status : (n_frames,) array_like of int
        :class:`capture.Status` codes.
    kind : {"flagged", "unannotated", "low_confidence", "annotated", "proposed"}
        ``flagged``: frames marked for review (``review``) and not yet checked by a human
        (not ``MANUAL``/``CORRECTED``); ``unannotated``: status ``NONE``; ``low_confidence``:
        tracked frames whose confidence is below ``threshold`` (or unknown);
        ``annotated``: ``MANUAL`` or ``CORRECTED``; ``proposed``: ``PROPOSED``.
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
    if kind == "flagged":
        return _review_mask(review, n) & ~_human(st)
    if kind == "unannotated":
        return st == int(S.NONE)
    if kind == "annotated":
        return _human(st)
    if kind == "proposed":
        return st == int(S.PROPOSED)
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
    ahead = idx[idx > cur] if direction == 1 else idx[idx < cur][::-1]
    if ahead.size:
        return int(ahead[0])
    if not wrap:
        return None
    return int(idx[0] if direction == 1 else idx[-1])


# --------------------------------------------------------------------------------------------
# mean shape
# --------------------------------------------------------------------------------------------


def _as_landmarks(landmarks, name="landmarks") -> np.ndarray:
    arr = np.asarray(landmarks, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 2:
        raise ValueError(f"{name}: expected an (n_frames, n_points, 2) array of (x, y), got shape {arr.shape}")
    return arr


def mean_shape(landmarks, status, *, template=None):
    """Mean shape of the human-annotated frames (generalized Procrustes).

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
    status : (n_frames,) array_like of int
    template : (n_points, 2) array_like, optional
        Used when no frame is annotated by a human yet (the scheme's
        :attr:`~capture.LandmarkScheme.template_shape`).

    Returns
    -------
    mean : (n_points, 2) ndarray
        Centred on the origin, unit Frobenius norm (the scale comes from :func:`place_shape`).
    """
    from facedisk.model import generalized_procrustes

    lm = _as_landmarks(landmarks)
    human = [k for k in np.flatnonzero(_human(status)) if np.all(np.isfinite(lm[k]))]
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


def place_shape(mean, landmarks, status, frame: int, *, image_size, face=None):
    """Where to put the mean shape on ``frame``: aligned to the nearest frame with landmarks.

    The mean is mapped by the similarity that best fits it to the nearest frame (any status)
    that has a full set of landmarks, so it starts near the face; with none, by the similarity
    that fits it to ``face`` (the scheme's template put on the face a detector found on the frame);
    without that either, it is centred in the image with a height of half the image's.

    Parameters
    ----------
    mean : (n_points, 2) array_like
    landmarks : (n_frames, n_points, 2) array_like
    status : (n_frames,) array_like of int
        Unused but for symmetry with :func:`mean_shape` (every frame with points counts).
    frame : int
    image_size : (int, int)
        ``(width, height)`` of the video.
    face : (n_points, 2) array_like, optional
        The frame's face, in the scheme's points (:func:`annotate._prelabel.propose` with the
        ``"box"`` landmarker).

    Returns
    -------
    shape : (n_points, 2) ndarray of (x, y)
    """
    from facedisk.model import apply_similarity, similarity_align

    m = np.asarray(mean, dtype=np.float64)
    lm = _as_landmarks(landmarks)
    full = np.flatnonzero(np.all(np.isfinite(lm), axis=(1, 2)))
    full = full[full != frame]
    if full.size:
        near = int(full[np.argmin(np.abs(full - frame))])
        return apply_similarity(similarity_align(m, lm[near]), m)
    if face is not None:
        return apply_similarity(similarity_align(m, np.asarray(face, dtype=np.float64)), m)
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
    """A user's editing session: edits with a confirmation path and undo, and the session's jobs.

    The controller keeps working copies of the session's ``landmarks``, ``status``,
    ``confidence`` and review flags (what the viewer shows) and writes every accepted edit
    through ``session.set_landmarks`` at once (the session store journals it, so an edit
    that returned is never lost).

    Parameters
    ----------
    session : capture.Session
        Opened for writing (:meth:`open` opens one from its path).
    user : str, optional
        Who edits (default: the login name); recorded as ``source="user:<user>"``.

    Attributes
    ----------
    path : Path
        The session file.
    scheme : capture.LandmarkScheme
        The session's landmark scheme.
    landmarks : (n_frames, n_points, 2) ndarray of float64
    status : (n_frames,) ndarray of int64
    confidence : (n_frames,) ndarray of float64
    review : (n_frames,) ndarray of bool
    reasons : dict of int to str
        Why each frame to review is flagged.
    """

    def __init__(self, session, *, user: str | None = None):
        self.session = session
        self.path = Path(session.path)
        self.user = user or _login()
        self.undo_stack: list[Edit] = []
        self.seen: set[int] = set()  # frames shown to the user (accept_seen accepts their proposals)
        self._frames = None  # the video, opened on first use (frame_image)
        self._fitter = (None, None)  # (training frames key, person-specific AAM) of fit_frame
        self.reload()

    @classmethod
    def open(cls, path, *, user: str | None = None) -> "EditController":
        """Open the session at ``path`` for writing and edit it (:meth:`close` releases it)."""
        from facedisk.capture import Session

        return cls(Session.open(Path(path), "r+"), user=user)

    # -- state -------------------------------------------------------------------------------
    def reload(self) -> None:
        """Re-read the working copies from the session (after tracking, say)."""
        s = self.session
        self.scheme = s.scheme
        self.landmarks = np.array(s.landmarks, dtype=np.float64)
        self.status = np.array(s.status).astype(np.int64)
        self.confidence = np.array(s.confidence, dtype=np.float64)
        self.point_confidence = np.array(s.point_confidence, dtype=np.float64)  # (n_frames, n_points)
        self.review = np.zeros(len(self.status), dtype=bool)
        self.review[np.asarray(s.review_frames, dtype=np.int64)] = True
        self.reasons = {int(k): str(v) for k, v in s.review_reasons.items()}
        self.occluded = np.array(s.occluded, dtype=bool)  # marked by a person: the occlusion gate's truth
        # an image folder numbered otherwise than 0..n-1: its files' numbers (landmarks import's), else None
        files = s.file_numbers
        self.file_numbers = None if files is None else np.array(files)

    @property
    def is_open(self) -> bool:
        """Whether the session file is open (edits can be made)."""
        return self.session is not None

    def close(self) -> None:
        """Close the session file (every edit is already written; closing folds the journal in)."""
        s, self.session = self.session, None
        src, self._frames = self._frames, None
        if src is not None:
            src.close()
        if s is not None:
            s.close()

    def reopen(self) -> None:
        """Open the session file again and re-read it; the undo history starts afresh (the file
        may have been rewritten, by the tracker say, while it was closed)."""
        from facedisk.capture import Session

        self.session = Session.open(self.path, "r+")
        self.reload()
        self.undo_stack.clear()

    def save(self) -> None:
        """Fold the session's journal into its ``.h5`` file.

        Every edit is already durable when it is made (the session journals it); saving
        rewrites the ``.h5`` file whole (atomically) so that it alone holds everything.
        """
        self.session.compact()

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

    # -- what the panel says -----------------------------------------------------------------
    def needs_confirmation(self, frame: int) -> bool:
        """Whether editing ``frame`` would replace landmarks a human placed or checked."""
        return bool(_human(self.status)[self._check_frame(frame)])

    def describe(self, frame: int) -> str:
        """A sentence on who set ``frame`` and how (for a confirmation dialog)."""
        k = self._check_frame(frame)
        who, when = _frame_source(self.session, k)
        text = f"frame {k} has {status_name(self.status[k])} landmarks"
        if who:
            text += f" set by {who}"
        if when:
            text += f" on {when}"
        return text

    def frame_info(self, frame: int) -> str:
        """The frame's status and confidence (after its file's number, for image files numbered otherwise than
        ``0..n-1``), and on a second line why it is to review."""
        k = self._check_frame(frame)
        conf = self.confidence[k]
        conf = f"{conf:.2f}" if np.isfinite(conf) else "-"
        text = f"status: {status_name(self.status[k])}   confidence: {conf}"
        if self.file_numbers is not None:
            text = f"image file {int(self.file_numbers[k])}   " + text
        if int(self.status[k]) == int(_status_enum().PROPOSED):
            who, _ = _frame_source(self.session, k) if self.is_open else ("", "")
            text += f"\nPROPOSED{' by ' + who if who else ''}: check, fit or drag, then accept"
        if self.review[k]:
            why = self.reasons.get(k, "")
            text += "\nto review" + (f" ({why})" if why else "")
        if self.occluded[k]:
            text += "\nmarked occluded (kept out of a curated database)"
        return text

    def toggle_occluded(self, frame: int) -> bool:
        """Mark ``frame`` occluded (a hand, hair, an object in front of the face), or clear the mark.

        Stored in the session (``Session.set_occluded``); the database's occlusion gate reads it
        as the truth. Returns the frame's new mark.
        """
        k = self._check_frame(frame)
        mark = not bool(self.occluded[k])
        self.session.set_occluded([k], mark, source=self.source)
        self.occluded[k] = mark
        return mark

    def summary(self) -> str:
        """Frames per status and frames flagged to review (``"2 manual, 5 tracked; 2 flagged to review"``)."""
        counts = {s.name.lower(): int(np.sum(self.status == int(s))) for s in _status_enum()}
        flagged = int(np.sum(navigation_mask(self.status, kind="flagged", review=self.review)))
        return ", ".join(f"{v} {k}" for k, v in counts.items() if v) + f"; {flagged} flagged to review"

    # -- navigation --------------------------------------------------------------------------
    def find_frame(self, current: int, *, kind: str, direction: int = 1, threshold: float = 0.5):
        """The next (``direction=-1``: previous) frame of ``kind`` (see :func:`navigation_mask`), or None."""
        mask = navigation_mask(self.status, kind=kind, review=self.review, confidence=self.confidence,
                               threshold=threshold)  # fmt: skip
        return next_frame(current, mask, direction=direction)

    def no_frame_message(self, kind: str, *, threshold: float = 0.5) -> str:
        """What the panel says when :meth:`find_frame` finds none (the lowest confidence, say)."""
        text = f"no frame {NAVIGATION_LABELS[kind]}"
        if kind == "low_confidence":
            text += f" (below {threshold:.2f})"
            lowest = self.lowest_confidence()
            if lowest is not None:
                text += f"; the lowest is {lowest[1]:.2f}, at frame {lowest[0]}"
        return text

    def review_list(self, *, n: int = 20) -> list:
        """The frames to correct first, most useful first (:func:`annotate.review_session`: the list
        ``facedisk review`` prints and ``facedisk track`` marks): ``[{"frame", "reason", "confidence"}]``."""
        from . import review_session

        return review_session(self.session, n=n)

    def lowest_confidence(self):
        """``(frame, confidence)`` of the tracked frame the tracker trusts least, or None."""
        tracked = np.flatnonzero((self.status == int(_status_enum().TRACKED)) & np.isfinite(self.confidence))
        if not tracked.size:
            return None
        k = int(tracked[np.argmin(self.confidence[tracked])])
        return k, float(self.confidence[k])

    # -- edits -------------------------------------------------------------------------------
    def apply_edit(self, frame: int, points, *, confirm: Callable[[str], bool] | None = None) -> Edit:
        """Write the user's landmarks for one frame.

        Status: ``MANUAL`` on a frame that had none (``NONE``) or a proposal (``PROPOSED``),
        ``MANUAL`` stays ``MANUAL``, anything else (tracked, rejected, corrected) becomes ``CORRECTED``.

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
        force = self.needs_confirmation(k)
        if force:
            msg = f"{self.describe(k)}. Replace them with your edit?"
            if confirm is None or not confirm(msg):
                raise ConfirmationRequired(msg)
        new = int(S.MANUAL) if old in (int(S.NONE), int(S.MANUAL), int(S.PROPOSED)) else int(S.CORRECTED)
        return self._write(k, xy, new, force=force)

    def commit_frame(self, frame: int, points, *, confirm: Callable[[str], bool] | None = None):
        """:meth:`apply_edit` of the points the user moved on ``frame``; None when none moved.

        Parameters
        ----------
        frame : int
        points : (n_points, 2) array_like
            ``(x, y)`` as drawn (NaN where the drawing has no point).
        confirm : callable, optional
            As for :meth:`apply_edit`.

        Returns
        -------
        Edit or None

        Raises
        ------
        ValueError
            Some points are missing (the frame has no complete shape to write).
        ConfirmationRequired
            As :meth:`apply_edit`.
        """
        k = self._check_frame(frame)
        xy = np.asarray(points, dtype=np.float64)
        before = self.landmarks[k]
        if np.array_equal(np.isfinite(xy), np.isfinite(before)) and np.allclose(
            xy[np.isfinite(xy)], before[np.isfinite(before)], atol=1e-6
        ):
            return None
        if not np.all(np.isfinite(xy)):
            raise ValueError(f"frame {k}: some points are missing; place the mean shape first")
        return self.apply_edit(k, xy, confirm=confirm)

    def accept(self, frame: int):
        """The user checked ``frame``'s landmarks and keeps them.

        Tracked or rejected landmarks become ``CORRECTED`` (kept as they are; they become
        training data for the next tracking); a frame already ``MANUAL``/``CORRECTED`` is
        left alone (returns None); landmarks placed on a frame without any (the mean
        shape) and proposals are written as ``MANUAL``. Points moved by :meth:`fit_frame` and
        not yet written are written with it.

        Returns
        -------
        Edit or None
        """
        S = _status_enum()
        k = self._check_frame(frame)
        xy = self.landmarks[k]
        if not np.all(np.isfinite(xy)):
            raise ValueError(f"frame: {k} has no complete set of landmarks to accept")
        if self.needs_confirmation(k):
            return None
        new = int(S.MANUAL) if int(self.status[k]) in (int(S.NONE), int(S.PROPOSED)) else int(S.CORRECTED)
        unchanged = np.allclose(xy, self.session.landmarks[k], atol=1e-4)  # NaN (none saved): changed
        return self._write(k, None if unchanged else xy.copy(), new, force=False)

    def accept_seen(self, frames=None) -> list:
        """Accept the proposals the user has looked at (:attr:`seen`; or those of ``frames``).

        Each becomes ``MANUAL`` as one edit (undo reverts them one by one).

        Returns
        -------
        list of Edit
        """
        S = _status_enum()
        pool = sorted(self.seen) if frames is None else [self._check_frame(k) for k in frames]
        todo = [k for k in pool if int(self.status[k]) == int(S.PROPOSED)]
        with self.session.batch():
            return [self.accept(k) for k in todo]

    def show(self, frame: int) -> None:
        """The user is looking at ``frame`` (what :meth:`accept_seen` accepts)."""
        self.seen.add(self._check_frame(frame))

    def frame_image(self, frame: int) -> np.ndarray:
        """The video's frame ``frame`` (BGR uint8), from the session's frame-exact source."""
        if self._frames is None:
            self._frames = self.session.source()
        return np.asarray(self._frames.read(self._check_frame(frame)))

    def fit_frame(self, frame: int, *, min_frames: int = 3):
        """Fit the person-specific AAM on ``frame``, from its points as they are (placed or proposed).

        The model is trained on the complete manual and corrected frames (about a second, once
        per set of them; the fit itself takes milliseconds). Only the working copy changes,
        as :meth:`place_mean_shape` does: the first drag, or accepting the frame, writes it.

        Returns
        -------
        shape : (n_points, 2) ndarray of (x, y)

        Raises
        ------
        ValueError
            Fewer than ``min_frames`` frames are annotated by hand, the frame has no points to start
            from, or it holds a human's landmarks.
        """
        k = self._check_frame(frame)
        start = self.landmarks[k]
        if not np.all(np.isfinite(start)):
            raise ValueError(f"frame {k} has no points to fit from: place the mean shape first")
        if self.needs_confirmation(k):
            raise ValueError(f"frame {k} is annotated by hand: drag its points instead")
        fitter = self._person_model(min_frames)
        r = fitter(self.frame_image(k), start)
        if not np.all(np.isfinite(r.shape)):
            raise ValueError(f"frame {k}: the fit diverged; place the points closer and fit again")
        self.landmarks[k] = r.shape
        return r.shape

    def _person_model(self, min_frames: int):
        """The person-specific AAM of the current manual/corrected frames (cached while they stay)."""
        from ._prelabel import training_fitter

        human = [int(k) for k in np.flatnonzero(_human(self.status)) if np.all(np.isfinite(self.landmarks[k]))]
        if len(human) < min_frames:
            raise ValueError(f"fitting needs {min_frames} frames annotated by hand, found {len(human)}")
        key = (tuple(human), float(np.nansum(self.landmarks[human])))
        if self._fitter[0] != key:
            self._fitter = (key, training_fitter(self.session, human))
        return self._fitter[1]

    def place_mean_shape(self, frame: int, *, image_size):
        """Put the mean annotated shape on ``frame`` (a frame without landmarks) to drag into place.

        Only the working copy changes (the frame's status stays ``NONE``): the points are
        written when they are first moved (:meth:`commit_frame`) or the frame is accepted.

        Parameters
        ----------
        frame : int
        image_size : (int, int)
            ``(width, height)`` of the video.

        Returns
        -------
        shape : (n_points, 2) ndarray of (x, y)

        Raises
        ------
        ValueError
            The frame already has landmarks, or there is no shape to start from.
        """
        k = self._check_frame(frame)
        if np.all(np.isfinite(self.landmarks[k])):
            raise ValueError(f"frame {k} already has landmarks: drag them, or undo")
        mean = mean_shape(self.landmarks, self.status, template=self._template())
        face = None if np.isfinite(self.landmarks).all(axis=(1, 2)).any() else self._detected_face(k)
        xy = place_shape(mean, self.landmarks, self.status, k, image_size=image_size, face=face)
        self.landmarks[k] = xy
        return xy

    def _detected_face(self, k: int):
        """The scheme's template on the face found on frame ``k`` (None: no face, or no video)."""
        from ._prelabel import propose

        if self.scheme is None or self.scheme.n_points != self.n_points:
            return None
        try:
            return propose(self.frame_image(k), self.scheme, landmarker="box").points
        except (OSError, ValueError):  # no video, or a scheme without anchors: placed in the middle
            return None

    def _template(self):
        """The scheme's reference shape, when it has the session's number of points."""
        s = self.scheme
        return s.template_shape if s is not None and s.n_points == self.n_points else None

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
        with s.batch():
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
            self.point_confidence[k] = np.nan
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
        with s.batch():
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

    # -- jobs (the widget runs them in a worker thread) --------------------------------------
    def track(self, **track_kwargs):
        """Retrain the tracker on the annotated frames and track the video (:func:`track_session`).

        The session is closed while the tracker writes it, then reopened and re-read (even
        when tracking fails); the undo history starts afresh.

        Parameters
        ----------
        **track_kwargs
            Passed to :func:`annotate.track_session` (``progress_callback``, say).

        Returns
        -------
        The tracker's result.
        """
        from . import track_session  # looked up when called, so that it can be swapped (tests do)

        self.close()
        try:
            return track_session(self.path, **track_kwargs)
        finally:
            self.reopen()

    def describe_tracking(self, result) -> str:
        """One line on a tracking run: the session's last recorded iteration, else ``result``."""
        its = self.session.iterations if self.is_open else []
        return _describe_iteration(its[-1]) if its and "n_tracked" in its[-1] else _describe_result(result)

    def suggest(self, *, n: int = 20) -> np.ndarray:
        """Pick ``n`` frames to annotate first (:func:`suggest_frames`) and flag them.

        Frames already annotated by hand are not flagged again.

        Returns
        -------
        frames : (K,) ndarray of int64
            The frames flagged ``"suggest: annotate"``.
        """
        from . import suggest_frames  # looked up when called, so that it can be swapped (tests do)

        frames = np.asarray(suggest_frames(self.session, n=n), dtype=np.int64)
        todo = frames[~_human(self.status)[frames]]
        if todo.size:
            self.session.set_review(todo, "suggest: annotate", source=self.source)
        self.reload()
        return todo


def _describe_iteration(it: dict) -> str:
    """One line on a recorded tracker iteration (``Session.iterations``)."""
    fps = it.get("frames_per_second")
    text = f"iteration {it.get('iteration', '?')}: {it['n_tracked']} frames tracked"
    if it.get("n_rejected"):
        text += f", {it['n_rejected']} rejected"
    if isinstance(fps, (int, float)) and np.isfinite(fps):
        text += f" at {fps:.0f} frames/s"
    text += f", {len(it.get('review', []))} flagged to review"
    from ._annotation_check import check_iteration

    check = check_iteration(it)
    return text + (f"; {check.describe()}" if check else "")


def _describe_result(result) -> str:
    """One line on what a tracker returned (when the session recorded no iteration)."""
    if result is None:
        return "ok"
    if isinstance(result, str):
        return result
    fps = getattr(result, "frames_per_second", None)
    if isinstance(fps, float) and np.isfinite(fps):
        return f"{fps:.0f} frames/s"
    return type(result).__name__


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

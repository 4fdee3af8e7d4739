"""Which annotated frames disagree with the others (Qt-free).

The tracker calibrates its confidence by fitting each annotated frame with a model trained on the
others (``Tracker.held_out_error``). Those fits land near a frame's points when its annotation agrees
with the rest of them (about 1-2% of the face's RMS radius on real video), and far off when it does
not: points placed on another frame, in another scheme's order, or at another image size (or an
expression that no other annotated frame shows). The tracker learns from every annotated frame as it
is, so a wrong one spoils the model; this module says which ones to check. Nothing is changed: a
person's landmarks are theirs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AnnotationCheck", "check_annotations", "check_iteration"]


@dataclass(frozen=True)
class AnnotationCheck:
    """The annotated frames a model of the others fits far from their points.

    Attributes
    ----------
    frames : (K,) ndarray of int64
        Those frames, the farthest first.
    errors : (K,) ndarray of float64
        Their held-out fit errors, in units of the face's RMS radius.
    median : float
        The median held-out error of every annotated frame held out (NaN: none was).
    all_off : bool
        The median itself is over the floor: the annotations as a whole do not fit the video.
    """

    frames: np.ndarray
    errors: np.ndarray
    median: float
    all_off: bool

    def __bool__(self) -> bool:
        return bool(self.all_off or len(self.frames))

    def describe(self, *, numbers=None) -> str:
        """One line for a person ('' when nothing is off).

        Parameters
        ----------
        numbers : (n_frames,) array_like of int, optional
            The frames' file numbers (``Session.frame_numbers``), named beside each frame where given.
        """
        if self.all_off:
            return (f"the annotated frames, each fitted by a model of the others, land {100 * self.median:.1f}% "
                    "of the face's radius from their points (median; 1-2% is usual): are the landmarks "
                    "at this video's image size and in its scheme's point order?")
        if not len(self.frames):
            return ""
        file = (lambda k: "") if numbers is None else (lambda k: f"file {int(np.asarray(numbers)[k])}, ")
        listed = ", ".join(f"{int(k)} ({file(k)}{100 * e:.1f}%)" for k, e in zip(self.frames[:10], self.errors[:10]))
        more = f" and {len(self.frames) - 10} more" if len(self.frames) > 10 else ""
        return (f"check annotated frames {listed}{more}: a model of the other annotated frames fits them far "
                f"from their points (% of the face's radius; the median frame {100 * self.median:.1f}%): "
                "misplaced points, another frame's or in another order, or an expression no other "
                "annotated frame shows?")


def check_annotations(frames, errors, *, factor=4.0, floor=0.05) -> AnnotationCheck:
    """The annotated frames whose held-out fit error is over ``max(floor, factor * median)``.

    Parameters
    ----------
    frames : (N,) array_like of int
        The annotated frames.
    errors : (N,) array_like of float or None
        Each one's held-out fit error (``Tracker.held_out_error``, in units of the face's RMS radius;
        NaN or None: not held out).
    factor : float
        Times the median held-out error.
    floor : float
        Errors at most this are never doubted (0.05: where the tracker's confidence is 0.5).

    Returns
    -------
    AnnotationCheck
    """
    frames = np.asarray(frames, np.int64).ravel()
    err = np.array([np.nan if e is None else float(e) for e in np.asarray(errors, object).ravel()])
    if err.shape != frames.shape:
        raise ValueError(f"errors: expected one per frame ({frames.size}), got {err.size}")
    if factor <= 0 or floor < 0:
        raise ValueError(f"factor, floor: expected factor > 0 and floor >= 0, got {factor}, {floor}")
    held = np.isfinite(err)
    median = float(np.median(err[held])) if held.any() else float("nan")
    if not held.any():
        return AnnotationCheck(np.zeros(0, np.int64), np.zeros(0), median, False)
    off = held & (err > max(floor, factor * median))
    order = np.argsort(-err[off], kind="stable")
    return AnnotationCheck(frames[off][order], err[off][order], median, bool(median > floor))


def check_iteration(iteration: dict) -> AnnotationCheck | None:
    """:func:`check_annotations` of a recorded tracker iteration (``Session.iterations``), None where it
    holds no held-out errors (a tracker not trained on its annotated frames, or recorded before them)."""
    if not isinstance(iteration, dict):
        raise ValueError(f"iteration: expected a dict of Session.iterations, got {type(iteration).__name__}")
    errors = iteration.get("held_out_error")
    if not errors:
        return None
    return check_annotations(iteration["annotated_frames"], errors)

"""Hard tracking cases on the sample actor, each with its exact truth.

The tracker's development cases (issue 14), built from the shipped sample actor's frames and truth
(``sample_videos/``) without rendering anew:

* :func:`missing_expression_case`: the 20 bootstrap frames are picked (farthest points over the true
  shapes) among frames where one expression is absent, so every run of that expression is unseen;
* :func:`fast_motion_case`: bursts of fast head shake (in-plane rotation and translation that
  change by a large fraction of the face each frame), the frames and truth moved by the same exact
  similarity;
* :func:`occluder_case`: the database dev case's planted hand (palm and fingers, shaded skin) over
  the mouth on a stretch of frames, with the mask of the points it hides; the truth is unchanged.

Each returns a :class:`TrackCase` (frames, truth, anchors, the frames of the problem).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["TrackCase", "load_sample_frames", "missing_expression_case", "fast_motion_case",
           "occluder_case"]


@dataclass
class TrackCase:
    """A tracking case with its exact truth.

    Attributes
    ----------
    name : str
    frames : (n, H, W) uint8
        Grey frames.
    truth : (n, P, 2) float64
        The true landmarks of every frame.
    anchors : dict {int: (P, 2) ndarray}
        The annotated frames the tracker is given (their truth).
    hard : (n,) bool
        The frames of the problem (the unseen expression, the bursts, the occluded frames).
    occluded : (n, P) bool
        Points hidden by a planted occluder (all False without one).
    description : str
    """

    name: str
    frames: np.ndarray
    truth: np.ndarray
    anchors: dict
    hard: np.ndarray
    occluded: np.ndarray = field(default=None)
    description: str = ""

    def __post_init__(self):
        if self.occluded is None:
            self.occluded = np.zeros(self.truth.shape[:2], bool)

    def runs(self, mask=None):
        """``[(first, last + 1), ...]`` of the contiguous frames of ``mask`` (default :attr:`hard`)."""
        return _runs(self.hard if mask is None else mask)


def _runs(mask):
    d = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _sample_folder(sample_dir):
    if sample_dir is not None:
        return Path(sample_dir)
    import importlib.resources

    return Path(str(importlib.resources.files("facedisk") / "sample_videos"))


def load_sample_frames(sample_dir=None, *, start=0, stop=600):
    """Grey frames ``start .. stop - 1`` of the sample actor and their truth.

    Parameters
    ----------
    sample_dir : str or Path, optional
        The folder of ``sample_actor.mp4`` and ``sample_actor_truth.npz`` (default: the shipped one).
    start, stop : int
        The frames to read.

    Returns
    -------
    frames : (n, H, W) uint8
    truth : (n, 68, 2) float64
    activations : (n, 8) float32
    expressions : tuple of str
    """
    import cv2

    folder = _sample_folder(sample_dir)
    video, truth_npz = folder / "sample_actor.mp4", folder / "sample_actor_truth.npz"
    for f in (video, truth_npz):
        if not f.is_file():
            raise OSError(f"{f}: the sample actor is missing (regenerate it with 'facedisk sample-actor')")
    with np.load(truth_npz, allow_pickle=False) as z:
        truth = z["landmarks"].astype(np.float64)
        act = z["activations"]
        names = tuple(str(e) for e in z["expressions"])
    if not 0 <= int(start) < int(stop) <= len(truth):
        raise ValueError(f"start, stop: expected 0 <= start < stop <= {len(truth)}, got {start}, {stop}")
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_POS_FRAMES, int(start))
    frames = []
    for k in range(int(start), int(stop)):
        ok, img = cap.read()
        if not ok:
            raise OSError(f"{video}: cannot read frame {k}")
        frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    cap.release()
    return np.stack(frames), truth[start:stop], act[start:stop], names


def _farthest(features, candidates, k):
    """``k`` of ``candidates`` by farthest-point sampling over ``features`` (the first candidate first)."""
    chosen = [int(candidates[0])]
    d = np.linalg.norm(features[candidates] - features[chosen[0]], axis=1)
    while len(chosen) < min(k, len(candidates)):
        i = int(np.argmax(d))
        chosen.append(int(candidates[i]))
        d = np.minimum(d, np.linalg.norm(features[candidates] - features[candidates[i]], axis=1))
    return sorted(chosen)


def _shape_features(truth):
    c = truth - truth.mean(axis=1, keepdims=True)
    return (c / np.sqrt((c ** 2).sum(axis=(1, 2), keepdims=True))).reshape(len(truth), -1)


def missing_expression_case(frames, truth, activations, *, expressions=None, expression="joy",
                            n_anchors=20, absent_below=0.03, present_above=0.3):
    """Bootstrap frames that lack one expression entirely.

    Parameters
    ----------
    frames : (n, H, W) uint8
    truth : (n, P, 2) array_like
    activations : (n, E) array_like
        The rig's activations of each frame.
    expressions : sequence of str, optional
        The names of the activation columns (default: the sample actor's).
    expression : str
        The expression none of the anchors shows (its activation below ``absent_below``).
    n_anchors : int
        Anchors, by farthest-point sampling over the true shapes of the other frames.
    present_above : float
        Frames where the expression is above this are the case's hard frames.

    Returns
    -------
    TrackCase
    """
    from ._sample_actor import EXPRESSIONS

    names = tuple(EXPRESSIONS if expressions is None else expressions)
    if expression not in names:
        raise ValueError(f"expression: expected one of {names}, got {expression!r}")
    a = np.asarray(activations, np.float64)[:, names.index(expression)]
    truth = np.asarray(truth, np.float64)
    allowed = np.flatnonzero(a < absent_below)
    if len(allowed) < n_anchors:
        raise ValueError(f"expression: only {len(allowed)} frames lack {expression!r}, {n_anchors} anchors wanted")
    picks = _farthest(_shape_features(truth), allowed, int(n_anchors))
    return TrackCase(name=f"missing {expression}", frames=np.asarray(frames), truth=truth,
                     anchors={k: truth[k] for k in picks}, hard=a > present_above,
                     description=f"{n_anchors} anchors without {expression} (activation < {absent_below}); "
                                 f"hard frames: {expression} > {present_above}")


def _similarity(rot_deg, scale, t, centre):
    th = np.deg2rad(rot_deg)
    r = scale * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return np.hstack([r, (centre - r @ centre + t)[:, None]])


def fast_motion_case(frames, truth, anchors, *, bursts=((150, 30), (400, 30)), shift=0.35, rotation=12.0,
                     period=4):
    """Bursts of fast head shake: frames and truth moved by the same similarity.

    Parameters
    ----------
    frames : (n, H, W) uint8
    truth : (n, P, 2) array_like
    anchors : sequence of int
        The annotated frames (outside the bursts).
    bursts : sequence of (first, length)
        The frames shaken.
    shift : float
        Peak translation, in units of the face's RMS radius (the motion between two frames reaches
        about twice this).
    rotation : float
        Peak in-plane rotation, degrees.
    period : int
        Frames per shake cycle.

    Returns
    -------
    TrackCase
    """
    import cv2

    frames = np.array(frames, copy=True)
    truth = np.array(truth, np.float64, copy=True)
    n = len(frames)
    hard = np.zeros(n, bool)
    for first, length in bursts:
        if not 0 <= first < first + length <= n:
            raise ValueError(f"bursts: expected bursts inside [0, {n}), got ({first}, {length})")
        for j, k in enumerate(range(first, first + length)):
            env = np.sin(np.pi * (j + 0.5) / length)  # eased in and out
            ph = 2 * np.pi * j / period
            c = truth[k].mean(axis=0)
            rad = np.sqrt(((truth[k] - c) ** 2).sum(axis=1).mean())
            m = _similarity(rotation * env * np.sin(ph), 1.0,
                            shift * rad * env * np.array([np.cos(ph), 0.5 * np.sin(2 * ph)]), c)
            frames[k] = cv2.warpAffine(frames[k], m, frames[k].shape[1::-1], flags=cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_REFLECT_101)
            truth[k] = truth[k] @ m[:, :2].T + m[:, 2]
            hard[k] = True
    bad = [int(k) for k in anchors if hard[int(k)]]
    if bad:
        raise ValueError(f"anchors: frames {bad} lie inside a burst")
    return TrackCase(name="fast motion", frames=frames, truth=truth, anchors={int(k): truth[int(k)] for k in anchors},
                     hard=hard, description=f"bursts {list(bursts)}: shake of {shift} radius and {rotation} deg, "
                                            f"period {period} frames")


def occluder_case(frames, truth, anchors, *, span=(200, 320), variant=0, seed=0):
    """A planted hand over the mouth on frames ``span[0] .. span[1] - 1``.

    The hand of the database's dev case (``capture/_sample_occluded.py``: palm and fingers, shaded,
    the actor's own skin colour) in front of the mouth and nose, drifting slowly; the landmarks' truth
    is unchanged and :attr:`TrackCase.occluded` marks the points it hides.

    Parameters
    ----------
    frames : (n, H, W) uint8
    truth : (n, P, 2) array_like
        iBUG-68 landmarks (the mouth is points 48-67).
    anchors : sequence of int
        The annotated frames (outside the span).
    span : (int, int)
    variant : int
        The hand's side and tilt (that module's variants).
    seed : int
        Seed of the hand's colour jitter and skin grain.

    Returns
    -------
    TrackCase
    """
    from ._sample_occluded import _hand_mask, _paint_hand  # the database dev case's planted hand

    frames = np.array(frames, copy=True)
    truth = np.asarray(truth, np.float64)
    n = len(frames)
    lo, hi = int(span[0]), int(span[1])
    if not 0 <= lo < hi <= n:
        raise ValueError(f"span: expected 0 <= first < last <= {n}, got {span}")
    bad = [int(k) for k in anchors if lo <= int(k) < hi]
    if bad:
        raise ValueError(f"anchors: frames {bad} lie inside the occluded span")
    occluded = np.zeros(truth.shape[:2], bool)
    hard = np.zeros(n, bool)
    rng = np.random.default_rng(seed)
    for k in range(lo, hi):
        t = 0.5 * (k - lo) / max(1, hi - lo - 1) + 0.25  # the hand in front of the mouth throughout
        mask = _hand_mask(frames[k].shape[:2], truth[k], t, variant)
        img = frames[k].astype(np.float32)
        bgr = img if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)
        out = _paint_hand(bgr, truth[k], mask, rng)
        frames[k] = np.clip((out if img.ndim == 3 else out.mean(axis=2)) + 0.5, 0, 255).astype(np.uint8)
        xi = np.clip(np.round(truth[k]).astype(int), 0, np.array(mask.shape[::-1]) - 1)
        occluded[k] = mask[xi[:, 1], xi[:, 0]] > 0.5
        hard[k] = True
    return TrackCase(name="occluder", frames=frames, truth=truth, anchors={int(k): truth[int(k)] for k in anchors},
                     hard=hard, occluded=occluded,
                     description=f"a hand over the mouth and nose on frames {lo}-{hi - 1}")

"""Recovering the tracker's lost runs, and growing its coverage from its own confident frames.

* :func:`recover_runs`: a run of frames the tracker lost (failed in both directions, or tracked on
  at a confidence near 0 into a wrong local minimum: an expression or a tilt no annotated frame shows)
  is re-initialised from several hypotheses at its worst fit (the highest residual; the middle of a
  failed run, where the two runs from its ends would meet): the shapes of the nearest confident frames
  before and after it, the training shapes whose frames look most like this one
  (:class:`AppearanceLibrary`), the face detector's boxes and the tracker's own grid of starts; the
  best-fitting start is kept if it passes the residual test and beats the tracked fit, and the run is
  tracked again from it in both directions, each frame keeping the more confident result;
* :func:`grow_training`: the confidently tracked frames that extend the training set's coverage
  (their texture the least like the training frames') to add to the model, weighted below a person's.
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from ._review import _runs

__all__ = ["AppearanceLibrary", "recover_runs", "grow_training"]


def _box(shape, grow=1.2):
    """``(x0, y0, side)`` of the square box around ``shape`` grown by ``grow``."""
    lo, hi = shape.min(axis=0), shape.max(axis=0)
    side = float((hi - lo).max()) * grow
    c = (lo + hi) / 2
    return c[0] - side / 2, c[1] - side / 2, max(side, 4.0)


def _patch(grey, box, size):
    """The box's content resized to ``size x size``, zero mean and unit norm (a feature row)."""
    x0, y0, side = box
    f = size / side
    m = np.array([[f, 0, -x0 * f], [0, f, -y0 * f]], np.float32)
    p = cv2.warpAffine(np.asarray(grey), m, (size, size), flags=cv2.INTER_AREA,
                       borderMode=cv2.BORDER_REPLICATE).astype(np.float32).ravel()
    p -= p.mean()
    return p / max(float(np.linalg.norm(p)), 1e-6)


class AppearanceLibrary:
    """The training frames' face patches, to find the training shapes a new frame looks most like.

    Parameters
    ----------
    images : sequence of (H, W) uint8
        Grey training frames.
    shapes : (N, P, 2) array_like
        Their landmarks.
    size : int
        Side of the patches compared.
    """

    def __init__(self, images, shapes, *, size=24):
        self.size = int(size)
        self.shapes = np.asarray(shapes, np.float64)
        boxes = [_box(s) for s in self.shapes]
        self.features = np.stack([_patch(im, b, self.size) for im, b in zip(images, boxes)])
        # each shape in its box's unit coordinates
        self.unit = np.stack([(s - (b[0], b[1])) / b[2] for s, b in zip(self.shapes, boxes)])

    def __len__(self):
        return len(self.shapes)

    def hypotheses(self, grey, near, *, k=3):
        """The ``k`` training shapes most like ``grey`` in the box of ``near``, placed in that box.

        Parameters
        ----------
        grey : (H, W) uint8
        near : (P, 2) array_like
            A shape close to where the face is (the last confident frame's).
        k : int

        Returns
        -------
        list of (P, 2) ndarray
        """
        box = _box(np.asarray(near, np.float64))
        sim = self.features @ _patch(grey, box, self.size)
        return [self.unit[i] * box[2] + (box[0], box[1]) for i in np.argsort(-sim)[:int(k)]]


def _low_runs(failed, conf, *, low, min_low):
    """``(first, stop)`` of the lost runs: stretches of frames that failed or stayed below confidence ``low``,
    holding a failed frame or at least ``min_low`` frames."""
    return [(a, b) for a, b in _runs(failed | (conf < low)) if b - a >= min_low or failed[a:b].any()]


def _probe(tracker, frames, frame, hypotheses, near, reference, *, old, slack=1.25):
    """The best fit at ``frame`` from the hypotheses (and the tracker's own starts), or None.

    ``old``: ``(confidence, shape distance)`` of the frame's tracked fit (confidence 0 where it failed).
    The probe must pass the residual test against the run's ``reference`` residuals and beat the old
    fit: more confident, and no farther outside the shape model's bounds than the old fit or ``slack``
    times the bounds (the unseen shape a recovery is for lies outside them by definition).
    """
    grey = frames.one(frame)
    extra = list(hypotheses)
    if getattr(tracker, "library", None) is not None:
        extra += tracker.library.hypotheses(grey, near)
    r = tracker.reinitialise(grey, near, extra=extra)
    if r is None:
        return None
    bound = slack * tracker.options["bounds"] * np.sqrt(len(r.params))
    if tracker._failed(r, reference, None, bound=max(bound, old[1]) if old[0] > 0 else bound):
        return None
    return r if float(tracker.confidence(r.residual, r.shape_distance)) > old[0] else None


def recover_runs(tracker, frames, idx, out, *, max_probes=6, low=0.0, min_low=3):
    """Recover the lost runs of one tracked unit: failed ones, and long stretches of low confidence.

    A run that kept a plausible shape but lost the face's detail (an expression or a tilt the model
    was not trained on, tracked into a wrong local minimum from the frame before: confidence near 0,
    no failure flagged) is probed as a failed one; a probe's fit starts at the coarsest level, so it
    can leave the minimum the run was tracked into. Frames keep the more confident of the old and
    the new result.

    Parameters
    ----------
    tracker : Tracker
    frames : _Frames
        The video (``one(k)``, ``range(lo, hi)``).
    idx : (n,) ndarray of int
        The unit's frames, consecutive, in run order (ascending or descending).
    out : list
        ``[shapes, residual, distance, failed, reinit, point confidence]`` of those frames.
    max_probes : int
        At most this many re-initialisations over the unit.
    low : float
        Frames below this confidence are lost too (0: only failed frames; the tracker passes its
        ``recover_below``).
    min_low : int
        Shortest stretch of low frames probed (failed runs are probed at any length).

    Returns
    -------
    list
        ``out`` with the recovered frames replaced.
    """
    S, R, D, F, I, PC = [np.array(a, copy=True) for a in out]
    conf = _confidence(tracker, R, D, F)
    if not (conf < low).any() and not F.any() or (F.all() and len(F) < 3):
        return [S, R, D, F, I, PC]
    order = np.argsort(idx)  # positions in frame order
    sure = conf >= low if (conf >= low).any() else ~F  # the run's reference: its confident frames' residuals
    reference = deque(R[sure & np.isfinite(R)][-25:], maxlen=25)
    probed = []
    for _ in range(int(max_probes)):
        runs = _lost_runs(F[order], conf[order], R[order], low=low, min_low=min_low, probed=probed)
        if not runs:
            break
        a, b, m = max(runs, key=lambda r: r[1] - r[0])  # the longest first
        probed.append(m)
        near = [S[order[j]] for j in (a - 1, b) if 0 <= j < len(order) and conf[order[j]] >= low]
        start = near[0] if near else S[order[m]]
        j = order[m]
        r = _probe(tracker, frames, int(idx[j]), near, start, reference, old=(conf[j], D[j]))
        if r is None:
            continue
        _retrack(tracker, frames, idx, order, (a, m, b), r, [S, R, D, F, I, PC], reference=reference)
        conf = _confidence(tracker, R, D, F)
    return [S, R, D, F, I, PC]


def _confidence(tracker, R, D, F):
    """Each frame's confidence, 0 where it failed."""
    return np.where(F, 0.0, np.nan_to_num(tracker.confidence(np.asarray(R), np.asarray(D)), nan=0.0))


def _lost_runs(failed, conf, residual, *, low, min_low, probed=(), spacing=5):
    """``(first, stop, probe)`` of the stretches that failed or stayed below ``low`` (in frame order).

    The probe is the frame of the highest residual (the worst fit: the tracker's failure flags and
    its confidence do not say which of a lost run's frames is farthest off), the middle one among
    ties (a failed stretch: where the two runs from its ends would meet), at least ``spacing`` frames
    from the frames ``probed`` already; a stretch without such a frame is left out.
    """
    out = []
    done = np.asarray(list(probed), np.float64)
    for a, b in _low_runs(failed, conf, low=low, min_low=min_low):
        k = np.arange(a, b)
        free = np.all(np.abs(k[:, None] - done[None]) >= spacing, axis=1) if done.size else np.ones(b - a, bool)
        if not free.any():
            continue
        worst = np.where(free, np.nan_to_num(np.asarray(residual[a:b], np.float64), nan=np.inf), -np.inf)
        key = np.lexsort((np.abs(k - (a + (b - a - 1) / 2.0)), -worst))
        out.append((a, b, a + int(key[0])))
    return out


def _retrack(tracker, frames, idx, order, span, r, arrays, *, reference=(), patience=3):
    """Track from the recovered fit ``r`` at position ``m`` towards both ends of the run ``a .. b - 1``
    (the failure tests' ``reference``: the residuals of the unit's confident frames), each way until
    ``patience`` frames in a row are no more confident than before (the run has fallen back)."""
    a, m, b = span
    S, R, D, F, I, PC = arrays
    pos = {int(f): j for j, f in enumerate(idx)}
    old = _confidence(tracker, R, D, F)
    f_m = int(idx[order[m]])
    new = {f_m: (r.shape, r.residual, r.shape_distance, False, True, r.point_confidence)}
    lo, hi = int(idx[order[a]]), int(idx[order[b - 1]])
    for ks, imgs in ((range(f_m + 1, hi + 1), frames.range(f_m + 1, hi + 1)),
                     (range(f_m - 1, lo - 1, -1), reversed(frames.range(lo, f_m)))):
        if len(ks):
            out = tracker.run(imgs, r.shape, with_points=True, reference=reference,
                              stop=_no_better(old, [pos[k] for k in ks], patience))
            new.update(zip(ks, zip(*out)))
    for k, (s, res, dist, failed, _, pc) in new.items():
        j = pos[k]
        if failed or float(tracker.confidence(res, dist)) <= old[j]:
            continue
        S[j], R[j], D[j], F[j], I[j], PC[j] = s, res, dist, False, True, pc


def _no_better(old, positions, patience):
    """A run's ``stop``: ``patience`` frames in a row no more confident than ``old`` at ``positions``."""
    worse = [0]

    def stop(i, shape, conf):
        worse[0] = worse[0] + 1 if conf <= old[positions[i]] else 0
        return worse[0] >= patience

    return stop


def _read_once(src, keys, images) -> list:
    """The grey frames ``keys``, each read from ``src`` the first time only (kept in ``images``), in order
    (a seek per frame costs a video's keyframe interval in decoding)."""
    for k in sorted(set(keys) - set(images)):
        images[k] = src.one(k)
    return [images[k] for k in keys]


def grow_training(result, frames, anchors, *, grown=(), n=20, min_confidence=0.9, min_gap=10, weight=0.5,
                  images=None):
    """Confident tracked frames that extend the training set's coverage, to add as training data.

    Candidates are tracked frames (not failed, not annotated) of confidence at least
    ``min_confidence``, at least ``min_gap`` frames from an annotated or already chosen frame; they are
    taken greedily by how unlike the training frames their face patch is (farthest first).

    Parameters
    ----------
    result : TrackResult
    frames : _Frames
    anchors : dict {int: (P, 2) ndarray}
        The annotated frames (a person's).
    grown : iterable of int
        Frames added in earlier rounds: part of the training set's coverage (with their shapes in
        ``result``), never candidates again.
    n : int
        At most this many frames.
    min_confidence : float
    min_gap : int
    weight : float
        The weight of a tracked frame relative to a person's (1), times its confidence.
    images : dict {int: (H, W) uint8}, optional
        The annotated and grown frames already read (the rest are read and added to it).

    Returns
    -------
    dict {int: ((P, 2) ndarray, float)}
        ``{frame: (shape, weight)}``.
    """
    conf = np.nan_to_num(np.asarray(result.confidence, np.float64), nan=0.0)
    ok = (conf >= min_confidence) & ~np.asarray(result.failed) & (np.asarray(result.direction) != 0)
    cand = np.flatnonzero(ok)
    grown = sorted(int(k) for k in grown)
    taken = np.zeros(len(conf), bool)
    taken[list(anchors) + grown] = True
    if not len(cand):
        return {}
    keys = sorted(anchors) + grown
    lib = AppearanceLibrary(_read_once(frames, keys, {} if images is None else images),
                            [anchors[k] for k in sorted(anchors)] + [result.landmarks[k].astype(np.float64) for k in grown])
    step = max(1, len(cand) // 400)  # a few hundred candidates are enough to cover the video
    cand = cand[::step]
    feats = np.stack([_patch(frames.one(k), _box(result.landmarks[k].astype(np.float64)), lib.size) for k in cand])
    dist = 1.0 - (feats @ lib.features.T).max(axis=1)
    out = {}
    for _ in range(int(n)):
        free = np.array([not taken[max(0, k - min_gap):k + min_gap + 1].any() for k in cand])
        if not free.any():
            break
        j = int(np.argmax(np.where(free, dist, -np.inf)))
        k = int(cand[j])
        out[k] = (result.landmarks[k].astype(np.float64), float(weight * conf[k]))
        taken[k] = True
        dist = np.minimum(dist, 1.0 - feats @ feats[j])
    return out

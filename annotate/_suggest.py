"""Which frames to annotate first, and which tracked frames to review.

* :func:`suggest_frames`: frames that cover the video in time and in what it shows: one frame in each
  equal stretch of the video (those holding an annotated frame skipped), the most varied stretches
  first, each the frame least like those picked or annotated so far (downsampled frames,
  :func:`frame_features`; the first, with none yet, the stretch's most typical frame), the stretch's
  oddest tenth left out;
* :func:`review_candidates`: the tracked frames most likely wrong (lowest confidence, largest
  jumps between consecutive frames), spread over the video.
"""

from __future__ import annotations

from itertools import pairwise

import cv2
import numpy as np

from ._checks import check_count

__all__ = ["suggest_frames", "review_candidates", "frame_features"]


def frame_features(frames, *, size=(24, 18)):
    """Downsampled, contrast-normalised grey frames as feature rows.

    Parameters
    ----------
    frames : iterable of (H, W) or (H, W, 3) uint8
    size : (width, height)

    Returns
    -------
    (n, width * height) float32
    """
    if not (isinstance(size, (tuple, list)) and len(size) == 2
            and all(isinstance(v, (int, np.integer)) and v >= 1 for v in size)):
        raise ValueError(f"size: expected (width, height) in pixels >= 1, got {size!r}")
    rows = []
    for i, img in enumerate(frames):
        img = np.asarray(img)
        if img.ndim not in (2, 3) or img.shape[2:] not in ((), (3,)) or img.size == 0 or img.dtype.kind not in "uif":
            raise ValueError(f"frames: frame {i} should be an (H, W) or (H, W, 3) image, got "
                             f"{img.dtype} shape {img.shape}")
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        small = cv2.resize(g, tuple(size), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
        small -= small.mean()
        small /= max(float(small.std()), 1e-3)
        rows.append(small)
    return np.asarray(rows, np.float32)


#: Of each stretch's frames, those farther from the stretch's median frame than this percentile are
#: never suggested (a blurred frame, a hand over the face, a cut: poor training frames).
TYPICAL_PERCENTILE = 90


def suggest_frames(session, *, n=20, seed=0, progress=None, features=None):
    """Frames to annotate first: one in each of ``n`` equal stretches of the video, each the least like
    those picked before it.

    The tracker is trained on the annotated frames alone. Stretches bound how far it tracks from
    the nearest of them (frames evenly spaced in time track better than frames clustered by looks:
    ``bench/bench_suggest.py``). The most varied stretches go first, each taking its frame farthest
    (in :func:`frame_features`) from those picked and annotated so far, among its typical frames (the
    first, with nothing picked or annotated yet, its most typical frame): what the even spacing misses,
    a laugh in the middle of a stretch, is taken where the stretch shows it.

    Parameters
    ----------
    session : Session, or str / Path of one
        Its video is decoded once. Stretches holding a manual or corrected frame are skipped, and the
        picks are made unlike those frames.
    n : int
        Number of frames to suggest.
    seed : int
        Shifts the stretches' bounds (by a fraction of a stretch): another set of frames alike.
    progress : bool or None
        tqdm bar while decoding.
    features : (n_frames, d) array_like, optional
        Precomputed :func:`frame_features` of the session's frames.

    Returns
    -------
    (<= n,) ndarray of int
        Sorted frame indices.
    """
    from tqdm import tqdm

    from facedisk.capture import Session, Status

    check_count("n", n, 1, expected="a positive number of frames")
    check_count("seed", seed, 0)
    if not isinstance(session, Session):
        with Session.open(session, mode="r") as s:
            return suggest_frames(s, n=n, seed=seed, progress=progress, features=features)
    nf = session.n_frames
    if features is None:
        src = session.source()
        try:
            it = tqdm(src, total=nf, desc="reading frames", unit="frame",
                      disable=None if progress is None else not progress)
            X = frame_features(img for _, _, img in it)
        finally:
            src.close()
    else:
        X = np.asarray(features, np.float32)
        if X.ndim != 2 or X.shape[0] != nf:
            raise ValueError(f"features: expected ({nf}, d), got shape {X.shape}")
    done = np.isin(session.status, [int(Status.MANUAL), int(Status.CORRECTED)])
    return _pick_spread(X, int(n), done, seed=seed)


def _stretches(n_frames, k, seed) -> list:
    """``k`` consecutive ranges of frames, about equal, their bounds shifted by a seed-given fraction."""
    step = n_frames / k
    shift = (float(seed) * 0.6180339887) % 1.0 * step if seed else 0.0
    edges = np.minimum((np.arange(k + 1) * step + shift).astype(int), n_frames)
    edges[0], edges[-1] = 0, n_frames
    return [np.arange(a, b) for a, b in pairwise(edges) if b > a]


def _nearest_sq(X, C, *, chunk=256) -> np.ndarray:
    """``(N,)`` squared distance of each row of ``X`` to the nearest row of ``C`` (by blocks of rows of ``C``)."""
    x2 = (X ** 2).sum(axis=1)
    out = np.full(len(X), np.inf)
    for i in range(0, len(C), chunk):
        c = C[i:i + chunk]
        out = np.minimum(out, (x2[:, None] - 2.0 * X @ c.T + (c ** 2).sum(axis=1)[None]).min(axis=1))
    return np.maximum(out, 0.0)


def _pick_spread(X, n, done, *, seed=0):
    """``n`` frames (sorted): one per stretch without a ``done`` frame (:func:`suggest_frames`)."""
    nf = len(X)
    n = min(n, int((~done).sum()))
    if n == 0:
        return np.zeros(0, np.int64)
    X = np.asarray(X, np.float64)
    free = [w for w in _stretches(nf, min(nf, n + int(done.sum())), seed) if not done[w].any()]
    nearest = _nearest_sq(X, X[done]) if done.any() else None  # squared distance to the nearest covered frame
    picks = []
    for w in sorted(free, key=lambda w: -float(X[w].var(axis=0).sum()))[:n]:  # most varied first
        d = ((X[w] - np.median(X[w], axis=0)) ** 2).sum(axis=1)
        if nearest is None:  # nothing covered yet: the stretch's most typical frame
            k = int(w[np.argmin(d)])
            nearest = np.full(nf, np.inf)
        else:
            typical = w[d <= np.percentile(d, TYPICAL_PERCENTILE)]
            k = int(typical[np.argmax(nearest[typical])])
        picks.append(k)
        nearest = np.minimum(nearest, ((X - X[k]) ** 2).sum(axis=1))
    return np.sort(np.asarray(picks, np.int64))


def review_candidates(result, *, n=20, exclude=None, min_gap=None):
    """Tracked frames to review: lowest confidence and largest jumps, spread over the video.

    Parameters
    ----------
    result : TrackResult
        From :func:`track_frames` or :func:`track_session`.
    n : int
        Frames to return (at most).
    exclude : (n_frames,) bool array_like, optional
        Frames never to pick (e.g. the annotated ones).
    min_gap : int, optional
        Minimum distance between picks (default ``n_frames // (2 n)``).

    Returns
    -------
    frames : (<= n,) ndarray of int, sorted
    reasons : list of str
        ``"tracker: low confidence 0.31"`` or ``"tracker: jump 0.12 radius"`` for each frame.
    """
    L = np.asarray(result.landmarks, np.float64)
    nf = L.shape[0]
    conf = np.asarray(result.confidence, np.float64)
    valid = np.isfinite(conf) & (np.asarray(result.direction) != 0)
    if exclude is not None:
        valid &= ~np.asarray(exclude, bool)
    if n < 1 or not valid.any():
        return np.zeros(0, np.int64), []
    c = L - np.nanmean(L, axis=1, keepdims=True)
    rad = np.sqrt(np.nanmean((c ** 2).sum(axis=2), axis=1))
    jump = np.zeros(nf)
    d = np.linalg.norm(np.diff(L, axis=0), axis=2).mean(axis=1) / np.maximum(rad[1:], 1e-6)
    jump[1:] = np.nan_to_num(d, nan=0.0)
    jump[:-1] = np.maximum(jump[:-1], jump[1:])
    # both criteria as ranks in [0, 1]; the worse of the two counts
    order_c = np.argsort(np.argsort(np.where(valid, -conf, -np.inf)))
    order_j = np.argsort(np.argsort(np.where(valid, jump, -np.inf)))
    score = np.maximum(order_c, order_j).astype(float)
    score[~valid] = -1
    gap = max(1, nf // (2 * n)) if min_gap is None else int(min_gap)
    picks, reasons = [], []
    taken = np.zeros(nf, bool)
    for k in np.argsort(-score):
        if score[k] < 0 or len(picks) == n:
            break
        if taken[max(0, k - gap + 1):k + gap].any():
            continue
        picks.append(int(k))
        taken[k] = True
        if order_c[k] >= order_j[k]:
            reasons.append(f"tracker: low confidence {conf[k]:.2f}")
        else:
            reasons.append(f"tracker: jump {jump[k]:.3f} radius")
    order = np.argsort(picks)
    return np.asarray(picks, np.int64)[order], [reasons[i] for i in order]

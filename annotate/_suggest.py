"""Which frames to annotate first, and which tracked frames to review.

* :func:`suggest_frames`: frames that cover the video's variety, by k-means on downsampled frames
  (the frame nearest each cluster centre, largest clusters first, clusters that already hold an
  annotated frame skipped);
* :func:`review_candidates`: the tracked frames most likely wrong (lowest confidence, largest
  jumps between consecutive frames), spread over the video.
"""

from __future__ import annotations

import cv2
import numpy as np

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
    rows = []
    for img in frames:
        g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        small = cv2.resize(g, tuple(size), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
        small -= small.mean()
        small /= max(float(small.std()), 1e-3)
        rows.append(small)
    return np.asarray(rows, np.float32)


def _kmeans(X, k, *, seed=0, n_iter=50):
    """Lloyd's k-means with k-means++ seeding; returns (centres, labels)."""
    rng = np.random.default_rng(seed)
    n = len(X)
    x2 = (X ** 2).sum(axis=1)
    centres = [X[rng.integers(n)]]
    d2 = ((X - centres[0]) ** 2).sum(axis=1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else None
        c = X[rng.choice(n, p=p)]
        centres.append(c)
        d2 = np.minimum(d2, ((X - c) ** 2).sum(axis=1))
    C = np.asarray(centres)
    labels = np.zeros(n, np.int64)
    for _ in range(n_iter):
        D = x2[:, None] - 2 * X @ C.T + (C ** 2).sum(axis=1)[None]
        new = np.argmin(D, axis=1)
        if _ > 0 and np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            m = labels == j
            if m.any():
                C[j] = X[m].mean(axis=0)
    return C, labels


def suggest_frames(session, *, n=20, seed=0, progress=None, features=None):
    """Frames to annotate first: diverse by k-means on downsampled frames.

    Parameters
    ----------
    session : Session, or str / Path of one
        Its video is decoded once (frames already manual or corrected are used to skip the
        clusters they represent).
    n : int
        Number of frames to suggest.
    seed : int
        k-means seed.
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

    if int(n) < 1:
        raise ValueError(f"n: expected a positive number of frames, got {n}")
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
    return _pick_diverse(X, int(n), done, seed=seed)


def _pick_diverse(X, n, done, *, seed=0):
    nf = len(X)
    free = np.flatnonzero(~done)
    if len(free) == 0:
        return np.zeros(0, np.int64)
    n = min(n, len(free))
    k = min(nf, n + int(done.sum()))
    C, labels = _kmeans(X, k, seed=seed)
    picks = []
    sizes = np.bincount(labels, minlength=k)
    for j in np.argsort(-sizes):
        members = np.flatnonzero(labels == j)
        if members.size == 0 or done[members].any():
            continue
        m = members[~done[members]]
        d = ((X[m] - C[j]) ** 2).sum(axis=1)
        picks.append(int(m[np.argmin(d)]))
        if len(picks) == n:
            break
    if len(picks) < n:  # clusters taken by annotated frames: fill by farthest-point sampling
        chosen = list(np.flatnonzero(done)) + picks
        d = np.full(nf, np.inf)
        for c in chosen:
            d = np.minimum(d, ((X - X[c]) ** 2).sum(axis=1))
        d[done] = -1
        d[picks] = -1
        while len(picks) < n:
            c = int(np.argmax(d))
            if d[c] < 0:
                break
            picks.append(c)
            d = np.minimum(d, ((X - X[c]) ** 2).sum(axis=1))
            d[c] = -1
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

"""The review list: which tracked frames a person should correct first (Qt-free).

One list for ``facedisk review``, ``facedisk track --review N`` and the napari panel, most useful
first:

1. **one frame per failed or low-confidence run**: a run is a stretch of tracked frames that failed
   (``REJECTED``), or whose confidence is below ``floor``, or whose predicted error is over ``ratio``
   times the video's median (a sustained dip that an absolute threshold misses: an expression the
   model has not seen is fitted confidently but worse). Runs a few frames apart are one run. Its frame
   is where the predicted error peaks (the apex of an unseen expression), the middle of the run where
   it failed throughout (the forward and backward runs from two annotations meet there). Failed runs
   come first, then the others by their excess error;
2. **then the frames that would most reduce the error if corrected**: a greedy cover of the
   remaining excess error, each frame credited with the error of the frames it is like (in shape,
   once the pose is removed: a corrected frame retrains the model for them) and of its neighbours in
   time (it anchors their tracking), the credit of the frames it covers used up as it is picked;
3. **then, while the list is short of ``n``**, the least confident of the other frames, spread over
   the video.

The tracker's confidence ``c`` maps back to its predicted error ``e = 0.05 sqrt(1 / c - 1)`` (in
units of the face's RMS radius; see :meth:`Tracker.confidence`), so a session alone (landmarks,
statuses, confidences) gives the list.
"""

from __future__ import annotations

import numpy as np

__all__ = ["review_frames", "review_session", "review_runs"]

#: The confidence scale of the tracker (confidence 0.5 at this predicted error).
_CONF_SCALE = 0.05


def _predicted_error(confidence) -> np.ndarray:
    c = np.clip(np.asarray(confidence, np.float64), 1e-12, 1.0)
    return _CONF_SCALE * np.sqrt(1.0 / c - 1.0)


def _runs(mask, *, merge_gap=0):
    """``[(first, stop), ...]`` of ``mask``'s stretches, those ``merge_gap`` frames apart or less joined."""
    d = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    runs = list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))
    out = []
    for a, b in runs:
        if out and a - out[-1][1] <= merge_gap:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return out


def _flags(c, tracked, failed):
    """``tracked`` (where ``c`` is finite) and ``failed`` (of those) as bool arrays of ``c``'s length."""
    n = len(c)
    t = np.asarray(tracked, bool)
    f = np.zeros(n, bool) if failed is None else np.asarray(failed, bool)
    if c.shape != (n,) or t.shape != (n,) or f.shape != (n,):
        raise ValueError(f"confidence, tracked, failed: expected ({n},) arrays each, got {c.shape}, {t.shape}, "
                         f"{f.shape}")
    t = t & np.isfinite(c)
    return t, f & t


def _check_thresholds(floor, ratio) -> None:
    """Refuse a ``floor`` outside [0, 1] (a confidence) or a ``ratio`` that is not a positive number."""
    if not isinstance(floor, (int, float, np.number)) or not 0 <= floor <= 1:
        raise ValueError(f"floor: expected a confidence in [0, 1], got {floor!r}")
    if not isinstance(ratio, (int, float, np.number)) or not 0 < ratio < np.inf:
        raise ValueError(f"ratio: expected a positive number (times the median predicted error), got {ratio!r}")


def review_runs(confidence, *, tracked, failed=None, floor=0.5, ratio=3.0, merge_gap=3, min_length=3):
    """The failed or low-confidence runs of tracked frames.

    Parameters
    ----------
    confidence : (n_frames,) array_like
        The tracker's confidence (NaN where none).
    tracked : (n_frames,) array_like of bool
        Frames the tracker set (tracked or failed; not annotated ones).
    failed : (n_frames,) array_like of bool, optional
        Frames whose failure was not recovered.
    floor : float
        Frames below this confidence are low.
    ratio : float
        Frames whose predicted error exceeds ``ratio`` times the median of the tracked frames' are low.
    merge_gap : int
        Runs this many frames apart or less are one.
    min_length : int
        Shorter runs without a failure are left out (a dip of a frame or two).

    Returns
    -------
    list of dict
        ``{"first", "stop", "failed" (frames), "excess" (summed predicted error over the median,
        in radius units), "peak"}`` per run, failed runs first, then by excess error.
    """
    c = np.asarray(confidence, np.float64)
    tracked, failed = _flags(c, tracked, failed)
    _check_thresholds(floor, ratio)
    err = np.where(tracked, _predicted_error(c), 0.0)
    ok = tracked & ~failed
    med = float(np.median(err[ok])) if ok.any() else 0.0
    low = tracked & (failed | (c < floor) | (err > ratio * max(med, 1e-6)))
    runs = []
    for a, b in _runs(low, merge_gap=merge_gap):
        n_failed = int(failed[a:b].sum())
        if b - a < min_length and not n_failed:
            continue
        e = np.where(failed[a:b], np.inf, err[a:b])
        mid = a + (b - a - 1) / 2.0
        # the peak error; among ties (a failed stretch), the frame nearest the middle
        key = np.lexsort((np.abs(np.arange(a, b) - mid), -e))
        peak = a + int(key[0])
        while not tracked[peak]:  # a merged gap's untracked frame: the nearest tracked one
            peak += 1 if peak < mid else -1
        excess = float(np.sum(np.clip(err[a:b] - med, 0, 1.0)[tracked[a:b]]))
        runs.append({"first": a, "stop": b, "failed": n_failed, "excess": excess, "peak": peak})
    runs.sort(key=lambda r: (-(r["failed"] > 0), -r["failed"] - r["excess"]))
    return runs


def _shape_features(landmarks) -> np.ndarray:
    """Landmarks without their pose: centred, unit norm, rotated onto the first valid shape."""
    L = np.asarray(landmarks, np.float64)
    L = np.where(np.isfinite(L).all(axis=(1, 2))[:, None, None], L, 0.0)  # a frame without points: zeros
    c = L - L.mean(axis=1, keepdims=True)
    c /= np.maximum(np.sqrt((c ** 2).sum(axis=(1, 2), keepdims=True)), 1e-12)
    ok = np.flatnonzero(np.abs(c).sum(axis=(1, 2)) > 0)
    if not ok.size:
        return c.reshape(len(c), -1)
    ref = c[ok[0]]
    a = np.einsum("npk,pk->n", c, ref)
    b = np.einsum("np,p->n", c[:, :, 0], ref[:, 1]) - np.einsum("np,p->n", c[:, :, 1], ref[:, 0])
    th = np.arctan2(b, a)  # rotate each by th onto ref
    cos, sin = np.cos(th)[:, None], np.sin(th)[:, None]
    x, y = c[:, :, 0], c[:, :, 1]
    return np.stack([cos * x - sin * y, sin * x + cos * y], axis=2).reshape(len(c), -1)


def _greedy_cover(credit, feats, candidates, picked, *, n, tau, bandwidth, max_targets=4000):
    """Up to ``n`` frames of ``candidates`` covering most of ``credit`` (shape and time kernels)."""
    targets = np.flatnonzero(credit > 0)
    if len(targets) > max_targets:  # the largest credits (the rest would hardly count)
        targets = targets[np.argsort(-credit[targets])[:max_targets]]
    if not len(targets) or not len(candidates):
        return [], []
    r = credit[targets].copy()
    ft = feats[targets]

    def cover(ks):
        """``(len(ks), len(targets))``: how much a correction of each of ``ks`` covers each target."""
        fk = feats[ks]
        d2 = (fk ** 2).sum(axis=1)[:, None] + (ft ** 2).sum(axis=1)[None] - 2 * fk @ ft.T
        near = np.exp(-np.abs(np.asarray(ks, np.float64)[:, None] - targets[None]) / tau)
        return np.maximum(np.exp(-np.maximum(d2, 0) / (2 * bandwidth ** 2)), near)

    if len(picked):  # what the run frames already cover
        r *= np.prod(1.0 - cover(np.asarray(picked)), axis=0)
    cand = candidates[np.argsort(-credit[candidates])[:max(4 * n, 2000)]]
    K = cover(cand) if len(cand) else np.zeros((0, len(targets)))
    out, gains = [], []
    near = np.zeros(len(cand), bool)  # within tau frames of a pick: a second anchor there adds little
    for k in picked:
        near |= np.abs(cand - k) < tau
    for _ in range(min(n, len(cand))):
        gain = np.where(near, 0.0, K @ r)
        j = int(np.argmax(gain))
        if gain[j] <= 0:
            break
        out.append(int(cand[j]))
        gains.append((float(gain[j]), int(np.sum(K[j] * (r > 0) > 0.5))))
        r *= 1.0 - K[j]
        near |= np.abs(cand - cand[j]) < tau
    return out, gains


def review_frames(landmarks, confidence, *, tracked, failed=None, n=20, floor=0.5, ratio=3.0, tau=25.0):
    """The frames to review, most useful first, with their reasons.

    Parameters
    ----------
    landmarks : (n_frames, P, 2) array_like
        The session's landmarks (NaN where none).
    confidence : (n_frames,) array_like
        The tracker's confidence per frame (NaN where none).
    tracked : (n_frames,) array_like of bool
        Frames the tracker set (``TRACKED`` or ``REJECTED``): the only ones listed.
    failed : (n_frames,) array_like of bool, optional
        Frames whose failure the tracker did not recover (``REJECTED``).
    n : int
        At most this many frames (runs beyond ``n`` are left out, the least useful last).
    floor, ratio : float
        What makes a frame low (see :func:`review_runs`).
    tau : float
        Frames: how far in time a correction helps its neighbours' tracking.

    Returns
    -------
    list of dict
        ``{"frame": int, "reason": str, "confidence": float or None}``, most useful first.
    """
    L = np.asarray(landmarks, np.float64)
    c = np.asarray(confidence, np.float64)
    nf = len(c)
    if L.ndim != 3 or L.shape[0] != nf or L.shape[2] != 2:
        raise ValueError(f"landmarks: expected ({nf}, P, 2) (one shape per confidence), got {L.shape}")
    if int(n) < 0:
        raise ValueError(f"n: expected 0 or more frames, got {n}")
    tracked, failed = _flags(c, tracked, failed)
    runs = review_runs(c, tracked=tracked, failed=failed, floor=floor, ratio=ratio)
    items = []
    for r in runs[:int(n)]:
        kind = "failed" if r["failed"] else "low-confidence"
        items.append({"frame": r["peak"], "reason": f"tracker: {kind} run {r['first']}-{r['stop'] - 1} "
                                                    f"({r['stop'] - r['first']} frames)"})
    left = int(n) - len(items)
    if left > 0:
        items += _cover_items(L, c, tracked, failed, [it["frame"] for it in items], n=left, tau=tau)
    left = int(n) - len(items)
    if left > 0:
        items += _least_confident(c, tracked & ~failed, [it["frame"] for it in items], n=left)
    for it in items:
        v = c[it["frame"]]
        it["confidence"] = float(v) if np.isfinite(v) else None
    return items


def _bandwidth(feats, ok) -> float:
    """The shape kernel's width: half the spread of the shapes (a similar expression), and at least
    twice their frame-to-frame jitter (shapes the tracking noise tells apart are the same)."""
    f = feats[ok][:5000]
    spread = float(np.median(np.linalg.norm(f - f.mean(axis=0), axis=1)))
    both = np.flatnonzero(ok[1:] & ok[:-1])
    jitter = float(np.median(np.linalg.norm(feats[both + 1] - feats[both], axis=1))) if both.size else 0.0
    return max(0.5 * spread, 2.0 * jitter, 1e-6)


def _cover_items(L, c, tracked, failed, picked, *, n, tau):
    """Step 2 of the list: the frames that would most reduce the remaining error."""
    err = np.where(tracked, _predicted_error(c), 0.0)
    ok = tracked & ~failed & np.isfinite(L).all(axis=(1, 2))
    if not ok.any():
        return []
    med = float(np.median(err[ok]))
    credit = np.where(tracked, np.clip(err - 1.5 * med, 0, 1.0), 0.0)  # clearly above the typical error
    credit[failed] = 1.0
    feats = _shape_features(np.where(ok[:, None, None], L, np.nan))
    bandwidth = _bandwidth(feats, ok)
    cand = np.flatnonzero(ok & (credit > 0))
    cand = np.setdiff1d(cand, picked)
    frames, gains = _greedy_cover(credit, feats, cand, picked, n=n, tau=tau, bandwidth=bandwidth)
    return [{"frame": k, "reason": f"tracker: would reduce the error of ~{m} frames (predicted error "
                                   f"{err[k] / max(med, 1e-6):.1f}x the median)"} for k, (g, m) in zip(frames, gains)]


def _least_confident(c, ok, picked, *, n):
    """The rest of the list: the least confident frames, spread (``n_ok / (2 n)`` frames apart)."""
    nf = len(c)
    gap = max(1, int(ok.sum()) // (2 * (n + len(picked))))
    taken = np.zeros(nf, bool)
    taken[list(picked)] = True
    out = []
    for k in np.argsort(np.where(ok, c, np.inf), kind="stable"):
        if not ok[k] or len(out) == n:
            break
        if taken[max(0, k - gap + 1):k + gap].any():
            continue
        taken[k] = True
        out.append({"frame": int(k), "reason": f"tracker: among the least confident ({c[k]:.3f})"})
    return out


def review_session(session, *, n=20, floor=0.5, ratio=3.0):
    """:func:`review_frames` of a session (its landmarks, statuses and confidences).

    Parameters
    ----------
    session : capture.Session, or str / Path of one
    n : int
        At most this many frames.
    floor, ratio : float
        See :func:`review_runs`.

    Returns
    -------
    list of dict
        ``{"frame", "reason", "confidence"}``, most useful first; ``"frame"`` is the frame's index. For
        image files numbered otherwise than ``0..n-1`` (``Session.file_numbers`` not None), each also
        holds ``"file_number"``: its file's number, which ``landmarks import`` matches ``.pts`` files by.
    """
    from facedisk.capture import Session, Status

    if not isinstance(session, Session):
        with Session.open(session, mode="r") as s:
            return review_session(s, n=n, floor=floor, ratio=ratio)
    st = np.asarray(session.status)
    tracked = np.isin(st, [int(Status.TRACKED), int(Status.REJECTED)])
    failed = st == int(Status.REJECTED)
    conf = np.where(failed, 0.0, np.asarray(session.confidence, np.float64))
    items = review_frames(session.landmarks, conf, tracked=tracked, failed=failed, n=n, floor=floor, ratio=ratio)
    numbers = session.file_numbers
    if numbers is not None:
        items = [dict(it, file_number=int(numbers[it["frame"]])) for it in items]
    return items

"""The tracker's hard cases for bench_track.py (issue 14): unseen extremes on talking-face-dev, one review
round, coverage growth; a held-out head-tilt cluster at twice the motion (the protocol that loses runs: the
failure rate, the failed runs the review list hits, what a review round leaves); and the sample actor's
development cases (missing expression, occluder, fast motion).

Each function returns ``(rows, lines)``: rows for the benchmark's table, ``(label, scores, fps_wall,
fps_cpu, train_s)``, and lines of text for the report.
"""

from __future__ import annotations

import numpy as np


def _Clock():
    from bench_track import _Clock as clock  # wall and CPU time of a block (bench_track's)

    return clock()


def head_roll(truth):
    """The head's roll in degrees: the angle of the line through the pupils (FGNet points 31, 36)."""
    eye = np.asarray(truth, np.float64)[:, 36] - np.asarray(truth, np.float64)[:, 31]
    return np.degrees(np.arctan2(eye[:, 1], eye[:, 0]))


def unseen_extremes_anchors(truth, *, n=20, keep_percentile=60, tilt_percentile=None):
    """``n`` annotation frames that avoid the video's most extreme shapes (and, optionally, its tilts).

    The frames whose pose-free shape is farthest from the median shape (above ``keep_percentile``)
    are never annotated, nor, with ``tilt_percentile``, those whose head roll is below that
    percentile (the video's strongest tilts, one way): each of the frames ``0, 50, ...`` is replaced by
    the nearest ordinary frame (the held-out video's failure: a laugh and a head tilt that no
    annotated frame shows).

    Returns
    -------
    anchors : list of int
    held_out : (n_frames,) bool ndarray
        The frames no anchor may be.
    """
    from facedisk.annotate._review import _shape_features

    f = _shape_features(truth)
    ext = np.linalg.norm(f - np.median(f, axis=0), axis=1)
    held_out = ext > np.percentile(ext, keep_percentile)
    if tilt_percentile is not None:
        roll = head_roll(truth)
        held_out |= roll < np.percentile(roll, tilt_percentile)
    ok = np.flatnonzero(~held_out)
    picks = []
    for k in np.linspace(0, len(truth) - 1, n).round().astype(int):
        free = np.setdiff1d(ok, picks)
        picks.append(int(free[np.argmin(np.abs(free - k))]))
    return sorted(picks), held_out


def unseen_extremes(bgr, truth, scores, nme, *, n_review=20):
    """The pass from anchors without the extremes (the last stop's tracker and the default), and one review
    round.

    ``scores(pred, truth, mask)`` is the benchmark's scorer, ``nme(pred, truth)`` its per-frame error. The
    review round: the frames
    :func:`review_frames` lists are corrected (their truth) and the video tracked again; it is scored on
    the same frames as the pass (the corrected ones included, as a held-out check counts every frame)
    and apart without them.
    """
    from facedisk.annotate import Tracker, track_frames

    train, extreme = unseen_extremes_anchors(truth)
    scored = np.ones(len(truth), bool)
    scored[train] = False
    anchors = {k: truth[k] for k in train}
    with _Clock() as ck:
        tracker = Tracker.from_estimate([bgr[k] for k in train], np.stack([truth[k] for k in train]))
    rows, out = [], {}
    for key, label, trk, g in (("last", _LAST_STOP, last_stop([bgr[k] for k in train], truth[train]), 2),
                               ("default", _DEFAULT, tracker, 2)):
        with _Clock() as cp:
            res = track_frames(bgr, anchors, tracker=trk, grow_rounds=g, progress=False)
        s = scores(res.landmarks, truth, scored)
        rows.append((f"ours, unseen extremes: {label}", s, res.n_fitted / cp.wall, res.n_fitted / cp.cpu,
                     ck.wall + res.train_seconds))
        out[key] = res
    res = out["default"]
    listed = _review(res, n_review)
    fixed = {**anchors, **{k: truth[k] for k in listed}}
    with _Clock() as ck:
        res2 = track_frames(bgr, fixed, progress=False)
    s2 = scores(res2.landmarks, truth, scored)
    rest = scored.copy()
    rest[listed] = False
    s3 = scores(res2.landmarks, truth, rest)
    rows.append((f"ours, unseen extremes: after correcting the {len(listed)} review frames and retracking", s2,
                 res2.n_fitted / ck.wall, res2.n_fitted / ck.cpu, res2.train_seconds))
    s0 = scores(res.landmarks, truth, scored)
    e0 = nme(res.landmarks, truth)
    worst = np.argsort(-np.where(scored, e0, -1))[:20]
    lines = [
        f"Unseen extremes (the held-out video's failure mode on talking-face-dev): the 20 annotated frames "
        f"avoid the 40% of frames whose pose-free shape is farthest from the median ({int(extreme.sum())} "
        f"frames; annotated: {train}). One pass: mean {s0['mean']:.3f}% (the extreme frames "
        f"{float(np.mean(e0[extreme & scored])):.3f}%), failures {s0['fail']:.2f}%. "
        f"`facedisk review`'s {len(listed)} frames: {sorted(listed)}; the 20 worst frames of the pass: "
        f"{sorted(int(k) for k in worst)}. After correcting them (their truth: the person) and retracking: "
        f"mean {s2['mean']:.3f}%, failures {s2['fail']:.2f}% on the same {s2['n']} frames "
        f"({s3['mean']:.3f}% without the corrected ones).",
    ]
    return rows, lines


_LAST_STOP = ("one pass, the tracker of the last stop (the gradient channels along the image's axes, the face "
              "fitted at the size it has)")
_DEFAULT = ("one pass (default: gradient channels along the frame's axes, the face resized to the anchors' size, "
            "modes' deviations floored, wide fits, growth where runs are lost)")


def last_stop(images, shapes):
    """The tracker of the last stop, trained on ``images`` and ``shapes``: its gradient channels are measured
    along the image's axes (``FitterOptions.gradient_axes="image"``) and a face is fitted at the size it has
    (``scale_band=inf``); the rest as now."""
    from facedisk.annotate import Tracker

    return Tracker.from_estimate(images, shapes, fitter_options={"gradient_axes": "image", "scale_band": np.inf})


def posed(bgr, truth, *, roll=0.0, zoom=0.0, period=50):
    """The video with a head pose no anchor shows: frame ``k`` turned about the face's centre by ``roll w``
    degrees and scaled by ``2 ** (zoom w)``, ``w = sin(pi (k % period) / period)`` (as it is at the anchors
    0, ``period``, ..., the most halfway between), the truth moved alike."""
    import cv2

    frames, t = np.empty_like(bgr), np.asarray(truth, np.float64).copy()
    for k in range(len(bgr)):
        w = np.sin(np.pi * (k % period) / period)
        c = t[k].mean(axis=0)
        T = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), roll * w, 2.0 ** (zoom * w))
        frames[k] = cv2.warpAffine(bgr[k], T, bgr[k].shape[1::-1], flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
        t[k] = t[k] @ T[:, :2].T + T[:, 2]
    return frames, t


#: The poses of :func:`pose_unseen`: (what the anchors lack, :func:`posed`'s arguments).
POSES = (("a head roll up to 20 degrees", {"roll": 20.0}),
         ("the face down to 0.71 of its size (leaning back)", {"zoom": -0.5}),
         ("the face up to 1.41 of its size (leaning in)", {"zoom": 0.5}))


def pose_unseen(bgr, truth, scores, *, period=50):
    """The standard protocol (anchors 0, 50, ..., 950) on :func:`posed` frames, for each of :data:`POSES`:
    the last stop's tracker and the default, one pass each.

    Returns
    -------
    rows, lines
    """
    from facedisk.annotate import Tracker, track_frames

    rows, lines = [], []
    for what, pose in POSES:
        frames, t = posed(bgr, truth, period=period, **pose)
        train = np.arange(0, len(t), period)
        scored = np.ones(len(t), bool)
        scored[train] = False
        anchors = {int(k): t[k] for k in train}
        means = []
        for label, make in ((_LAST_STOP, last_stop), (_DEFAULT, Tracker.from_estimate)):
            with _Clock() as ck:
                trk = make([frames[k] for k in train], t[train])
            with _Clock() as cp:
                res = track_frames(frames, anchors, tracker=trk, progress=False)
            s = scores(res.landmarks, t, scored)
            rows.append((f"ours, {what} between upright anchors: {label}", s, res.n_fitted / cp.wall,
                         res.n_fitted / cp.cpu, ck.wall + res.train_seconds))
            means.append(s["mean"])
        lines.append(f"- {what} halfway between the anchors (the standard protocol, frame k moved by "
                     f"sin(pi (k mod {period}) / {period}) of it): the last stop's tracker {means[0]:.3f}%, "
                     f"now {means[1]:.3f}%.")
    return rows, ["Head poses the anchors lack, one pass:", "", *lines]


def _review(res, n_review):
    """The frames :func:`review_frames` lists after a pass (as ``facedisk review`` would give them)."""
    from facedisk.annotate import review_frames

    tracked = (res.direction != 0) & (res.direction != -2)
    items = review_frames(res.landmarks, np.where(res.failed, 0, res.confidence), tracked=tracked,
                          failed=res.failed, n=n_review)
    return [it["frame"] for it in items]


def failure_runs(errors, scored, *, threshold=8.0, merge_gap=3):
    """``[(first, stop), ...]``: the stretches of scored frames whose NME exceeds ``threshold`` (%), those
    ``merge_gap`` frames apart or less one run (as the review list joins its runs)."""
    from facedisk.annotate._review import _runs

    return _runs(np.asarray(scored, bool) & ~(np.asarray(errors) <= threshold), merge_gap=merge_gap)


def _hits(runs, listed):
    listed = np.asarray(listed, int)
    return sum(bool(np.any((listed >= a) & (listed < b))) for a, b in runs)


def tilt_held_out(bgr, truth, scores, nme, *, step=2, n_review=20, keep_percentile=60, tilt_percentile=50):
    """The hard protocol that loses runs: a head-tilt cluster no anchor shows, at ``step`` x the motion.

    Every ``step``-th frame of the video (faster motion between frames); the 20 anchors avoid the 40%
    most extreme pose-free shapes and every frame whose head roll is below the median (the tilted
    half, the first 500 frames or so of talking-face-dev), each the allowed frame nearest to an evenly
    spaced one. Rows: the pass of the tracker of the last stop (its gradient channels along the image's
    axes), the default pass without coverage growth, the default pass (grey levels and gradient channels
    along the frame's axes, deviations floored, wide fits, and growth where runs are lost), and after one
    review round of the first and the last
    (the listed frames corrected with their truth and the video tracked again). A failed run:
    consecutive scored frames over 8%.

    Returns
    -------
    rows, lines
    """
    from facedisk.annotate import Tracker, track_frames

    keep = np.arange(0, len(truth), int(step))
    frames, t = np.ascontiguousarray(bgr[keep]), np.asarray(truth[keep], np.float64)
    train, held = unseen_extremes_anchors(t, keep_percentile=keep_percentile, tilt_percentile=tilt_percentile)
    scored = np.ones(len(t), bool)
    scored[train] = False
    anchors = {k: t[k] for k in train}
    with _Clock() as ck:
        tracker = Tracker.from_estimate([frames[k] for k in train], np.stack([t[k] for k in train]))
    name = (f"ours, tilt below p{tilt_percentile:.0f} held out, every {int(step)}"
            f"{ {2: 'nd', 3: 'rd'}.get(int(step), 'th')} frame")
    rows, lines, passes = [], [], {}
    last = last_stop([frames[k] for k in train], np.stack([t[k] for k in train]))
    for key, label, trk, g in (("last stop", _LAST_STOP, last, 2),
                               ("no growth", "one pass, no coverage growth (grow_rounds=0)", tracker, 0),
                               ("default", _DEFAULT, tracker, 2)):
        with _Clock() as cp:
            res = track_frames(frames, anchors, tracker=trk, grow_rounds=g, progress=False)
        passes[key] = (label, res)
        rows.append((f"{name}: {label}", scores(res.landmarks, t, scored), res.n_fitted / cp.wall,
                     res.n_fitted / cp.cpu, ck.wall + res.train_seconds))
    for key in ("last stop", "default"):
        label, res = passes[key]
        e = nme(res.landmarks, t)
        runs = failure_runs(e, scored)
        listed = _review(res, n_review)
        fixed = {**anchors, **{k: t[k] for k in listed}}
        with _Clock() as cp:
            res2 = track_frames(frames, fixed, progress=False)
        e2 = nme(res2.landmarks, t)
        runs2 = failure_runs(e2, scored)
        s2 = scores(res2.landmarks, t, scored)
        rows.append((f"{name}: the {key} pass's {len(listed)} review frames corrected, retracked", s2,
                     res2.n_fitted / cp.wall, res2.n_fitted / cp.cpu, res2.train_seconds))
        lines.append(f"- {label}: failed runs (frames of this {len(t)}-frame video) {runs or 'none'}; the "
                     f"{len(listed)} review frames {sorted(listed)} hit {_hits(runs, listed)} of {len(runs)}; "
                     f"after correcting them and retracking: failed runs {runs2 or 'none'}.")
    e_pass = nme(passes["default"][1].landmarks, t)
    head = [f"Tilt below p{tilt_percentile:.0f} held out at {int(step)}x the motion (the held-out video's failure "
            f"on talking-face-dev): frames 0, {int(step)}, ... ({len(t)} frames); the 20 anchors avoid the "
            f"{100 - keep_percentile:.0f}% most extreme pose-free shapes and the frames whose head roll is below "
            f"the {tilt_percentile:.0f}th percentile ({int(held.sum())} frames held out; anchors, in this video's "
            f"frames: {train}). "
            f"Held-out frames in the default pass: {float(np.mean(e_pass[held & scored])):.3f}% mean; frames "
            f"added by coverage growth: {passes['default'][1].info.get('grown', [])}."]
    return rows, head + lines


def _iod_nme(pred, truth):
    iod = np.linalg.norm(truth[:, 36:42].mean(1) - truth[:, 42:48].mean(1), axis=1)
    return 100 * np.linalg.norm(pred - truth, axis=2) / iod[:, None]  # (n, P), % of the eye distance


def sample_cases(sample_dir=None, *, anchors=(0, 60, 120, 180, 340, 400, 460)):
    """The sample actor's development cases, tracked and scored against their exact truth.

    Returns ``lines`` (a markdown table and notes), or None where the sample has not been generated.
    """
    from facedisk.annotate import Tracker, review_frames, track_frames
    from facedisk.capture._sample_cases import (fast_motion_case, load_sample_frames, missing_expression_case,
                                                occluder_case)

    try:
        frames, truth, act, _ = load_sample_frames(sample_dir, stop=900)
    except OSError:
        return None
    lines = ["| case | frames | path | hard frames: mean NME % | max % | other frames % | review hits the hard runs "
             "| frames/s (CPU) |", "|---|---:|---|---:|---:|---:|---|---:|"]

    def row(case, res, cpu, path, hits="", mask=None):
        e = _iod_nme(res.landmarks, case.truth)
        per = e.mean(axis=1)
        other = ~case.hard & (res.direction != 0)
        hard = case.hard if mask is None else mask
        lines.append(f"| {case.name} | {len(per)} | {path} | {per[hard].mean():.3f} | {per[hard].max():.2f} | "
                     f"{per[other].mean():.3f} | {hits} | {res.n_fitted / cpu:.0f} |")
        return e

    case = missing_expression_case(frames, truth, act, expression="joy")
    with _Clock() as ck:
        res = track_frames(case.frames, case.anchors, progress=False)
    tracked = (res.direction != 0) & (res.direction != -2)
    listed = np.array([it["frame"] for it in review_frames(res.landmarks, res.confidence, tracked=tracked,
                                                            failed=res.failed, n=20)])
    hit = sum(bool(np.any((listed >= a - 3) & (listed < b + 3))) for a, b in case.runs())
    row(case, res, ck.cpu, "one pass", f"{hit} of {len(case.runs())} runs")
    with _Clock() as ck:
        res2 = track_frames(case.frames, {**case.anchors, **{int(k): case.truth[k] for k in listed}}, progress=False)
    row(case, res2, ck.cpu, f"after correcting the {len(listed)} review frames",
        mask=case.hard & ~np.isin(np.arange(len(truth)), listed))

    occ = occluder_case(frames[:500], truth[:500], anchors, span=(200, 320))
    tracker = Tracker.from_estimate([occ.frames[k] for k in anchors], np.stack([occ.truth[k] for k in anchors]))
    vis_err = {}
    for label, trigger in (("robust refits (default)", 4.0), ("plain fits (baseline path)", np.inf)):
        tracker.options["robust_trigger"] = trigger
        with _Clock() as ck:
            r = track_frames(occ.frames, occ.anchors, tracker=tracker, progress=False)
        e = row(occ, r, ck.cpu, label)
        h, vis = occ.hard, ~occ.occluded
        vis_err[label] = (e[h][vis[h]].mean(), e[h][~vis[h]].mean(), np.nanmean(r.point_confidence[h][~vis[h]]),
                          np.nanmean(r.point_confidence[h][vis[h]]))
    fast = fast_motion_case(frames[:500], truth[:500], anchors, bursts=((130, 30), (420, 30)))
    with _Clock() as ck:
        r = track_frames(fast.frames, fast.anchors, progress=False)
    row(fast, r, ck.cpu, "one pass")
    notes = [f"{k}: the points the hand leaves visible {v[0]:.2f}% (hidden ones {v[1]:.2f}%), point confidence "
             f"of the hidden points {v[2]:.2f} against {v[3]:.2f} for the visible ones" for k, v in vis_err.items()]
    return lines + [""] + ["Occluder: " + "; ".join(notes) + "."]

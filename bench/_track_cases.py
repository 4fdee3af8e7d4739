"""The tracker's hard cases for bench_track.py (issue 14): unseen extremes on talking-face-dev, one review
round, coverage growth, and the sample actor's development cases (missing expression, occluder, fast motion).

Each function returns ``(rows, lines)``: rows for the benchmark's table, ``(label, scores, fps_wall,
fps_cpu, train_s)``, and lines of text for the report.
"""

from __future__ import annotations

import numpy as np


def _Clock():
    from bench_track import _Clock as clock  # wall and CPU time of a block (bench_track's)

    return clock()


def unseen_extremes_anchors(truth, *, n=20, keep_percentile=60):
    """``n`` annotation frames that avoid the video's most extreme shapes.

    The frames whose pose-free shape is farthest from the median shape (above ``keep_percentile``)
    are never annotated: each of the frames ``0, 50, ...`` is replaced by the nearest ordinary frame
    (the held-out video's failure: a laugh and a head tilt that no annotated frame shows).
    """
    from facedisk.annotate._review import _shape_features

    f = _shape_features(truth)
    ext = np.linalg.norm(f - np.median(f, axis=0), axis=1)
    ok = np.flatnonzero(ext <= np.percentile(ext, keep_percentile))
    picks = []
    for k in np.linspace(0, len(truth) - 1, n).round().astype(int):
        free = np.setdiff1d(ok, picks)
        picks.append(int(free[np.argmin(np.abs(free - k))]))
    return sorted(picks), ext > np.percentile(ext, keep_percentile)


def unseen_extremes(bgr, truth, scores, nme, *, n_review=20):
    """The pass from anchors without the extremes, coverage growth, and one review round.

    ``scores(pred, truth, mask)`` is the benchmark's scorer, ``nme(pred, truth)`` its per-frame error. The
    review round: the frames
    :func:`review_frames` lists are corrected (their truth) and the video tracked again; it is scored on
    the same frames as the pass (the corrected ones included, as a held-out check counts every frame)
    and apart without them.
    """
    from facedisk.annotate import review_frames, track_frames

    train, extreme = unseen_extremes_anchors(truth)
    scored = np.ones(len(truth), bool)
    scored[train] = False
    anchors = {k: truth[k] for k in train}
    rows, out = [], {}
    for g in (0, 2):
        with _Clock() as ck:
            res = track_frames(bgr, anchors, grow_rounds=g, progress=False)
        s = scores(res.landmarks, truth, scored)
        label = ("ours, unseen extremes: one pass" if g == 0 else
                 f"ours, unseen extremes: one pass + {g} rounds of coverage growth")
        rows.append((label, s, res.n_fitted / ck.wall, res.n_fitted / ck.cpu, res.train_seconds))
        out[g] = res
    res = out[0]
    tracked = (res.direction != 0) & (res.direction != -2)
    items = review_frames(res.landmarks, np.where(res.failed, 0, res.confidence), tracked=tracked,
                          failed=res.failed, n=n_review)
    listed = [it["frame"] for it in items]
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

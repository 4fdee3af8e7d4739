"""The tracker on its hard development cases (capture/_sample_cases.py), each against its exact truth:
an expression the bootstrap frames lack, a hand over the mouth, fast head shake; recovery of lost runs."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.annotate import review_frames, track_frames
from facedisk.annotate._recover import AppearanceLibrary, recover_runs
from facedisk.annotate._track import Tracker, _Frames, _meeting
from facedisk.capture._sample_cases import fast_motion_case, load_sample_frames, missing_expression_case, occluder_case

ANCHORS = (0, 60, 120, 180, 340, 400, 460)


def _iod(truth):
    return np.linalg.norm(truth[:, 36:42].mean(1) - truth[:, 42:48].mean(1), axis=1)


def _nme(pred, truth):
    """Per-frame error, % of the inter-ocular distance (iBUG eye centres)."""
    return 100 * np.linalg.norm(pred - truth, axis=2).mean(axis=1) / _iod(truth)


@pytest.fixture(scope="module")
def sample(sample_dir):
    return load_sample_frames(sample_dir, stop=900)


def _tracked(res):
    return (res.direction != 0) & (res.direction != -2)


def test_missing_expression_found_and_recovered(sample):
    frames, truth, act, names = sample
    case = missing_expression_case(frames, truth, act, expression="joy")
    assert not case.hard[list(case.anchors)].any() and len(case.runs()) >= 5
    res = track_frames(case.frames, case.anchors, progress=False)
    e = _nme(res.landmarks, case.truth)
    assert e[case.hard].mean() > 2 * e[~case.hard].mean()  # the case shows the problem
    items = review_frames(res.landmarks, res.confidence, tracked=_tracked(res), failed=res.failed, n=20)
    listed = np.array([it["frame"] for it in items])
    for a, b in case.runs():  # the review list hits every run of the unseen expression
        assert np.any((listed >= a - 3) & (listed < b + 3)), (a, b, listed)
    # a person corrects the listed frames (the truth here) and the video is tracked again
    fixed = {**case.anchors, **{int(k): case.truth[k] for k in listed}}
    res2 = track_frames(case.frames, fixed, progress=False)
    e2 = _nme(res2.landmarks, case.truth)
    hard = case.hard & ~np.isin(np.arange(len(e2)), listed)
    assert e2[hard].mean() < 0.5 * e[hard].mean()
    assert e2[hard].mean() < 0.8 and e2.max() < 3.0


@pytest.fixture(scope="module")
def occluded(sample):
    frames, truth = sample[0][:500], sample[1][:500]
    return occluder_case(frames, truth, ANCHORS, span=(200, 320))


def test_occluder_does_not_drag_the_visible_points(occluded):
    case = occluded
    tracker = Tracker.from_estimate([case.frames[k] for k in ANCHORS], np.stack([case.truth[k] for k in ANCHORS]))
    res = track_frames(case.frames, case.anchors, tracker=tracker, progress=False)
    tracker.options["robust_trigger"] = np.inf  # the plain fit: the baseline path
    plain = track_frames(case.frames, case.anchors, tracker=tracker, progress=False)
    h, vis = case.hard, ~case.occluded
    assert case.occluded[h].mean() > 0.3  # the hand hides much of the face
    err = 100 * np.linalg.norm(res.landmarks - case.truth, axis=2) / _iod(case.truth)[:, None]
    err_plain = 100 * np.linalg.norm(plain.landmarks - case.truth, axis=2) / _iod(case.truth)[:, None]
    assert err[h][vis[h]].mean() < 2.2  # points away from the occluder stay within a bound
    assert err[h][vis[h]].mean() < 0.6 * err_plain[h][vis[h]].mean()
    assert np.median(err[h][vis[h]]) < 1.5
    assert err[~h].mean() < 1.2  # and the rest of the video is as before
    pc = res.point_confidence
    assert np.nanmean(pc[h][~vis[h]]) < 0.5 * np.nanmean(pc[h][vis[h]])  # the hidden points say so
    assert np.nanmean(pc[~h & _tracked(res)]) > 0.8


def test_fast_head_shake(sample):
    frames, truth = sample[0][:500], sample[1][:500]
    case = fast_motion_case(frames, truth, ANCHORS, bursts=((130, 30), (420, 30)))
    moved = np.linalg.norm(np.diff(case.truth.mean(axis=1), axis=0), axis=1) / np.sqrt(
        ((case.truth - case.truth.mean(axis=1, keepdims=True)) ** 2).sum(axis=2).mean(axis=1))[1:]
    assert moved[case.hard[1:]].max() > 0.3  # the face jumps by a third of its radius between frames
    res = track_frames(case.frames, case.anchors, progress=False)
    e = _nme(res.landmarks, case.truth)
    assert e[case.hard].max() < 8.0 and e[case.hard].mean() < 3.0
    assert e[~case.hard & _tracked(res)].mean() < 1.5


def test_lost_run_recovered_from_hypotheses(sample):
    frames, truth = sample[0][:200], sample[1][:200]
    keys = [0, 40, 80, 120, 160, 199]
    tracker = Tracker.from_estimate([frames[k] for k in keys], np.stack([truth[k] for k in keys]))
    assert isinstance(tracker.library, AppearanceLibrary) and len(tracker.library) == len(keys)
    idx = np.arange(41, 80)
    S, R, D, F, I, PC = tracker.run((frames[k] for k in idx), truth[40], with_points=True)
    assert not F.any() and _nme(S, truth[idx]).max() < 1.5
    # a lost run planted in the middle: the shapes thrown far off, the frames marked failed
    lost = slice(10, 30)
    S2, F2 = S.copy(), F.copy()
    S2[lost] += (80.0, -60.0)
    F2[lost] = True
    out = recover_runs(tracker, _Frames(frames), idx, [S2, R.copy(), D.copy(), F2, I.copy(), PC.copy()])
    S3, F3, I3 = out[0], out[3], out[4]
    assert not F3.any() and I3[lost].all()
    assert _nme(S3[lost], truth[idx][lost]).max() < 1.5
    assert_allclose(S3[:10], S[:10])  # frames that were fine are left alone
    # the hypotheses from appearance: the training shape most like frame 120 is its own
    hyp = tracker.library.hypotheses(frames[120], truth[119], k=1)[0]
    assert _nme(hyp[None], truth[120][None])[0] < 3.0


def test_runs_meet_where_each_is_most_confident():
    f = np.array([0.9, 0.9, 0.8, 0.2, 0.1, 0.1])
    b = np.array([0.1, 0.1, 0.3, 0.7, 0.9, 0.9])
    assert _meeting(f, b) == 3  # forward for 0-2, backward from 3
    assert _meeting(np.ones(4), np.zeros(4)) == 4 and _meeting(np.zeros(4), np.ones(4)) == 0


def test_weighted_training_and_growth(sample):
    from facedisk.annotate import TrackResult
    from facedisk.annotate._recover import grow_training
    from facedisk.model import AAMFitter

    frames, truth = sample[0], sample[1]
    keys = [0, 60, 120, 180, 340, 400]
    odd = 570  # joy: a shape none of the others shows
    base = AAMFitter.from_estimate([frames[k] for k in keys], truth[keys])
    both = keys + [odd]
    light = AAMFitter.from_estimate([frames[k] for k in both], truth[both], weights=[1] * 6 + [1e-4], like=base)
    full = AAMFitter.from_estimate([frames[k] for k in both], truth[both], like=base)
    var = [f.levels[-1].shape_model.total_variance for f in (base, light, full)]
    # a negligible weight: as if absent (the six deviations scaled by sqrt(7 / 6), over n - 1 = 6, not 5)
    assert_allclose(var[1], var[0] * 35 / 36, rtol=0.01)
    c = [f.levels[-1].shape_model.components[0] for f in (base, light, full)]
    assert abs(c[0] @ c[1]) > 0.99 and abs(c[0] @ c[2]) < abs(c[0] @ c[1])
    with pytest.raises(ValueError, match="weights"):
        AAMFitter.from_estimate([frames[k] for k in keys], truth[keys], weights=[1, 2])
    # growth: confident tracked frames, apart, the least like the annotated ones first
    n = 200
    conf = np.full(n, 0.95, np.float32)
    conf[50:60] = 0.3
    res = TrackResult(landmarks=truth[:n].astype(np.float32), confidence=conf, predicted_error=conf,
                      residual=conf, failed=np.zeros(n, bool), reinitialised=np.zeros(n, bool),
                      direction=np.ones(n, np.int8))
    extra = grow_training(res, _Frames(frames[:n]), {0: truth[0], 100: truth[100]}, n=5, min_gap=10)
    ks = sorted(extra)
    assert len(ks) == 5 and not set(ks) & set(range(50, 60)) and np.diff(ks).min() > 10
    assert all(abs(k - a) > 10 for k in ks for a in (0, 100))
    assert_allclose([w for _, w in extra.values()], 0.5 * 0.95, rtol=1e-6)

"""The tracker on its hard development cases (capture/_sample_cases.py), each against its exact truth:
an expression the bootstrap frames lack, a hand over the mouth, fast head shake; recovery of lost runs,
planted and on real video (talking-face-dev with a head-tilt cluster no anchor shows)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.annotate import review_frames, track_frames
from facedisk.annotate._recover import AppearanceLibrary, recover_runs
from facedisk.annotate._track import Tracker, _Frames, _meeting
from facedisk.capture._sample_cases import fast_motion_case, load_sample_frames, missing_expression_case, occluder_case

from _track_data import half_res
from _track_data import nme as pupil_nme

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
    assert np.nanmin(pc) >= 0 and np.nanmax(pc) <= 1  # as documented, and as a session stores them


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


def test_low_confidence_run_recovered(sample):
    """A run tracked on into a wrong minimum (no failure flagged, confidence near 0: an unseen tilt or
    expression) is re-initialised from hypotheses too, where ``low`` asks for it."""
    frames, truth = sample[0][:200], sample[1][:200]
    keys = [0, 40, 80, 120, 160, 199]
    tracker = Tracker.from_estimate([frames[k] for k in keys], np.stack([truth[k] for k in keys]))
    idx = np.arange(159, 119, -1)  # a backward run, in run order
    S, R, D, F, I, PC = tracker.run((frames[k] for k in idx), truth[160], with_points=True)
    assert not F.any() and _nme(S, truth[idx]).max() < 1.5
    lost = slice(12, 30)
    S2, R2 = S.copy(), R.copy()
    radius = np.sqrt(((S[lost] - S[lost].mean(axis=1, keepdims=True)) ** 2).sum(axis=2).mean(axis=1))
    S2[lost] += 0.3 * radius[:, None, None]  # off by a third of the face's radius
    R2[lost] = 0.6
    assert tracker.confidence(R2[lost], D[lost]).max() < 0.2 < tracker.confidence(R2[:12], D[:12]).min()
    arrays = [S2, R2, D.copy(), F.copy(), I.copy(), PC.copy()]
    same = recover_runs(tracker, _Frames(frames), idx, arrays, low=0.0)  # failed runs only: left as it is
    assert_allclose(same[0], S2)
    out = recover_runs(tracker, _Frames(frames), idx, arrays, low=0.2)
    S3, R3, F3, I3 = out[0], out[1], out[3], out[4]
    assert not F3.any() and I3[lost].all() and not I3[:12].any()
    assert _nme(S2[lost], truth[idx][lost]).min() > 5.0 and _nme(S3[lost], truth[idx][lost]).max() < 1.5
    assert tracker.confidence(R3[lost], out[2][lost]).min() > 0.5
    assert_allclose(S3[:12], S[:12])  # frames that were fine are left alone


#: bench/_track_cases.py tilt_held_out's anchors on every 2nd frame of talking-face-dev (frame k there is
#: frame 2k of the video): none of the 40% most extreme shapes, none of the frames tilted below the median.
TILT_ANCHORS = (251, 252, 253, 254, 255, 256, 257, 258, 268, 269, 270, 289, 315, 341, 368, 394, 420, 446, 473, 499)


def _runs_over(e, threshold=8.0):
    d = np.diff(np.concatenate([[0], (e > threshold).astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def test_gradient_channels_fit_the_unseen_laugh_closer(shared_data):
    """Fitted from their true shapes, the laugh of the tilt protocol (frames 30-92 of the video, which no
    anchor resembles) lands closer to the truth with the gradient channels than with the grey levels
    alone (measured: 2.85% against 3.61%), and ordinary frames no farther (0.477% against 0.490%)."""
    from facedisk.annotate._track import _fitter_options
    from facedisk.model import AAMFitter

    frames, truth = half_res(shared_data, range(0, 1000, 2))
    train = list(TILT_ANCHORS)
    err = {}
    for features in ("grey+gradients", "grey"):
        fit = AAMFitter.from_estimate([frames[k] for k in train], truth[train],
                                      options=_fitter_options({"features": features}, truth[train]))
        for name, ks in (("laugh", range(15, 47)), ("ordinary", range(300, 500, 10))):
            fits = [fit(None, truth[k], pyramid=fit.prepare(frames[k], around=truth[k]), start_level=1).shape
                    for k in ks]
            err[features, name] = pupil_nme(np.stack(fits), truth[list(ks)]).mean()
    assert err["grey+gradients", "laugh"] < 0.9 * err["grey", "laugh"], err
    assert err["grey+gradients", "ordinary"] < 1.05 * err["grey", "ordinary"], err


def test_real_lost_runs_recovered_and_listed(shared_data):
    """Real video that loses runs: the tilted half of talking-face-dev, which no anchor shows, at twice
    the motion. Tracked on at a confidence near 0 (no failure flagged), its lost runs come back when
    recovery takes low-confidence runs too; without that, the review list hits each of them."""
    frames, truth = half_res(shared_data, range(0, 1000, 2))
    anchors = {k: truth[k] for k in TILT_ANCHORS}
    tracker = Tracker.from_estimate([frames[k] for k in TILT_ANCHORS], truth[list(TILT_ANCHORS)])
    # the tracker before low-confidence recovery, wide fits, coverage growth, floored mode deviations and
    # gradient channels
    before = Tracker.from_estimate([frames[k] for k in TILT_ANCHORS], truth[list(TILT_ANCHORS)], recover_below=0.0,
                                   wide_clamp=0.0, fitter_options={"min_mode_std": 0.0, "features": "grey"})
    old = track_frames(frames, anchors, tracker=before, progress=False, grow_rounds=0)
    e_old = pupil_nme(old.landmarks, truth)
    runs = _runs_over(e_old)
    assert len(runs) >= 2 and sum(b - a for a, b in runs) >= 8  # the protocol loses runs
    assert all(old.confidence[a:b].max() < 0.25 for a, b in runs)  # and the tracker knew
    listed = np.array([it["frame"] for it in review_frames(old.landmarks, old.confidence, tracked=_tracked(old),
                                                            failed=old.failed, n=20)])
    assert all(np.any((listed >= a) & (listed < b)) for a, b in runs), (runs, listed)
    res = track_frames(frames, anchors, tracker=tracker, progress=False)
    e = pupil_nme(res.landmarks, truth)
    lost = np.concatenate([np.arange(a, b) for a, b in runs])
    assert e.max() < 8.0 and e[lost].mean() < 0.75 * e_old[lost].mean()
    assert e[_tracked(res)].mean() < 0.8 * e_old[_tracked(old)].mean()  # measured: 1.01% against 1.54%
    assert len(res.info["grown"]) >= 5 and res.info["regrown_units"] >= 1  # growth took part
    assert e[300:].mean() < e_old[300:].mean() + 0.05  # the untilted half no worse (measured: 0.46% against 0.51%)
    # one review round: the listed frames corrected (their truth) and the video tracked again
    fixed = track_frames(frames, {**anchors, **{int(k): truth[k] for k in listed}}, progress=False)
    e_fixed = pupil_nme(fixed.landmarks, truth)
    assert e_fixed.max() < 8.0 and e_fixed.mean() < 0.7


def test_lost_runs_probe_the_worst_fit():
    from facedisk.annotate._recover import _lost_runs

    failed = np.zeros(20, bool)
    failed[2:6] = True
    conf = np.full(20, 0.9)
    conf[10:16] = 0.1
    res = np.full(20, 0.1)
    res[10:16] = [0.3, 0.4, 0.5, 0.45, 0.3, 0.3]
    res[2:6] = np.nan  # a failed fit's residual says nothing: the middle of the failed run
    runs = _lost_runs(failed, conf, res, low=0.2, min_low=3)
    assert runs == [(2, 6, 3), (10, 16, 12)]
    assert _lost_runs(failed, conf, res, low=0.0, min_low=3) == [(2, 6, 3)]
    # the next probe of a run: at least `spacing` frames from the earlier ones, else the run is done
    assert _lost_runs(failed, conf, res, low=0.2, min_low=3, probed=[3, 12], spacing=3) == [(10, 16, 15)]
    assert _lost_runs(failed, conf, res, low=0.2, min_low=3, probed=[3, 12], spacing=5) == []
    short = conf.copy()
    short[10:16] = 0.9
    short[10:12] = 0.1  # two low frames: a dip, not a lost run
    assert _lost_runs(np.zeros(20, bool), short, res, low=0.2, min_low=3) == []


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


def test_fitter_clamp_bounds_the_shape(sample):
    """``AAMFitter(..., clamp=)`` clips the shape parameters at that many standard deviations instead of
    the trained clamp: a joy apex the joyless frames cannot span reaches past 3 only with a wider one (the
    deviations as estimated, without the floor of ``min_mode_std``)."""
    from facedisk.model import AAMFitter

    frames, truth, act, _ = sample
    case = missing_expression_case(frames, truth, act, expression="joy")
    keys = sorted(case.anchors)
    fit = AAMFitter.from_estimate([case.frames[k] for k in keys], np.stack([case.truth[k] for k in keys]),
                                  min_mode_std=0.0)
    lv = fit.levels[-1]
    k = 578  # the truth lies about 10 standard deviations out
    assert np.abs(lv.project(case.truth[k])[2] / lv.sigma).max() > 8
    pyr = fit.prepare(case.frames[k])
    plain = fit(None, case.truth[k], pyramid=pyr)
    wide = fit(None, case.truth[k], pyramid=pyr, clamp=10.0)
    assert fit.options.clamp == 3.0 and np.abs(plain.params).max() <= 3.0 + 1e-9
    assert 3.5 < np.abs(wide.params).max() <= 10.0 + 1e-9
    assert_allclose(fit(None, case.truth[k], pyramid=pyr, clamp=3.0).shape, plain.shape)


def test_fitter_floors_the_minor_modes(sample):
    """``FitterOptions.min_mode_std`` floors each shape mode's deviation at that fraction of the face's RMS
    radius per point: the joyless frames' minor modes vary by 0.01-0.03% of the face, the joy apex lies 10
    of those out but within two floored deviations, and a fit at the trained clamp then reaches it unclipped
    (without the floor it is clipped at 3), its ``params`` and ``shape_distance`` in the floored units."""
    from facedisk.model import AAMFitter

    frames, truth, act, _ = sample
    case = missing_expression_case(frames, truth, act, expression="joy")
    keys = sorted(case.anchors)
    images, shapes = [case.frames[k] for k in keys], np.stack([case.truth[k] for k in keys])
    fits = {f: AAMFitter.from_estimate(images, shapes, min_mode_std=f) for f in (0.0, 0.03)}
    raw, floored = fits[0.0].levels[-1], fits[0.03].levels[-1]
    assert_allclose(floored.sigma, np.maximum(raw.sigma, 0.03 * raw.scale))
    assert (raw.sigma < 0.03 * raw.scale).sum() >= 3 and (raw.sigma > 0.03 * raw.scale).any()
    k = 578
    p = raw.project(case.truth[k])[2]
    assert np.abs(p / raw.sigma).max() > 8 and np.abs(p / floored.sigma).max() < 2
    r = {f: fit(None, case.truth[k], pyramid=fit.prepare(case.frames[k])) for f, fit in fits.items()}
    assert np.abs(r[0.0].params).max() == pytest.approx(3.0) and np.abs(r[0.03].params).max() < 2.5
    assert_allclose(r[0.03].shape_distance, np.linalg.norm(r[0.03].params), rtol=1e-12)
    assert r[0.03].shape_distance < r[0.0].shape_distance / 2


def test_wide_fit_before_reinitialisation(sample):
    """A fit that fails on the shape bound is fitted again wide (``wide_clamp``) from the previous shape,
    and only re-initialised if that fails too: with bounds so tight that plain fits fail on most frames,
    the wide fits keep the run without re-initialising, and track it as well."""
    frames, truth = sample[0][:200], sample[1][:200]
    keys = [0, 40, 80, 120, 160, 199]
    idx = np.arange(41, 80)
    out = {}
    for wide in (0.0, 10.0):
        # 3 shape modes: six frames determine them (more would leave modes of no variance, free to roam);
        # the deviations as the frames give them (a floor would lift the tight bound)
        tracker = Tracker.from_estimate([frames[k] for k in keys], np.stack([truth[k] for k in keys]), bounds=0.5,
                                        wide_clamp=wide, fitter_options={"n_shape": 3, "min_mode_std": 0.0})
        S, R, D, F, I = tracker.run((frames[k] for k in idx), truth[40])
        out[wide] = (_nme(S, truth[idx]), I, D)
    assert (out[10.0][2] > 0.5 * np.sqrt(3)).mean() > 0.5  # most fits lie past the tight bound: each fails
    assert out[0.0][1].mean() > 0.5 and out[10.0][1].mean() < 0.1  # re-initialised there, not here
    assert out[10.0][0].max() < 1.0 and out[10.0][0].mean() < out[0.0][0].mean() + 0.05


def test_growth_only_where_runs_are_lost(sample):
    """Coverage growth retrains where a unit holds a failed or low-confidence run, and tracks again only
    those runs and 25 frames either side; a video without one comes back unchanged, bit for bit."""
    from facedisk.annotate import TrackResult
    from facedisk.annotate._track import _lost_frames, _lost_spans, _lost_units, _merged, _units

    frames, truth = sample[0][:240], sample[1][:240]
    anchors = {k: truth[k] for k in (0, 60, 120, 180, 239)}
    units = _units(240, anchors)
    n = 240
    conf = np.full(n, 0.9)
    conf[70:73] = 0.3  # three low frames in the gap 60-120: lost
    conf[130:132] = 0.3  # two in 120-180: a dip
    failed = np.zeros(n, bool)
    failed[200] = True  # one failed frame in 180-239: lost
    res = TrackResult(landmarks=truth.astype(np.float32), confidence=conf, predicted_error=conf, residual=conf,
                      failed=failed, reinitialised=np.zeros(n, bool), direction=np.ones(n, np.int8))
    low = _lost_frames(res, below=0.5)
    assert np.flatnonzero(low).tolist() == [70, 71, 72, 200]
    assert _lost_units(low, units) == [("gap", 60, 120), ("gap", 180, 239)]
    # they are tracked again from 25 frames before to 25 after, within the gap, from the frames there
    spans, ends = _lost_spans(res, low, _lost_units(low, units), anchors, margin=25)
    assert spans == [("gap", 60, 98), ("gap", 180, 226)] and sorted(ends) == [98, 226]
    assert_allclose(ends[98], truth[98], atol=1e-4)
    ends_of_video = {20: truth[20], 50: truth[50]}  # a run near each end of the video: the end units
    end_conf = np.ones(100)
    end_conf[[5, 6, 7, 90, 91, 92]] = 0.3
    end_res = TrackResult(landmarks=truth[:100].astype(np.float32), confidence=end_conf, predicted_error=end_conf,
                          residual=end_conf, failed=np.zeros(100, bool), reinitialised=np.zeros(100, bool), direction=np.ones(100, np.int8))
    end_low = _lost_frames(end_res, below=0.5)
    end_units = _lost_units(end_low, _units(100, ends_of_video))
    assert _lost_spans(end_res, end_low, end_units, ends_of_video, margin=25)[0] == [("back", -1, 20), ("fwd", 64, 100)]
    new_dir = np.full(n, -2, np.int8)
    new_dir[61:120] = -1
    new = TrackResult(landmarks=truth.astype(np.float32) + 1, confidence=np.full(n, 0.5), predicted_error=conf,
                      residual=conf, failed=np.zeros(n, bool), reinitialised=np.zeros(n, bool), direction=new_dir)
    m = _merged(res, new)
    assert_allclose(m.landmarks[61:120], truth[61:120] + 1)
    assert_allclose(m.landmarks[:61], truth[:61])
    assert_allclose(m.landmarks[120:], truth[120:])
    assert (m.direction[61:120] == -1).all() and (m.direction[120:] == 1).all()
    assert m.failed[200] and (m.confidence[61:120] == 0.5).all() and (m.confidence[120:] == conf[120:]).all()
    # end to end: with an anchor every 40 frames nothing is lost and nothing changes
    dense = {k: truth[k] for k in (0, 40, 80, 120, 160, 200, 239)}
    plain = track_frames(frames, dense, progress=False, grow_rounds=0)
    same = track_frames(frames, dense, progress=False, grow_rounds=2)
    assert np.nanmin(plain.confidence) >= 0.5 and "grown" not in same.info
    assert_allclose(same.landmarks, plain.landmarks, atol=0) and same.n_fitted == plain.n_fitted
    # every 60: two gaps hold low-confidence runs (74-98 and 229-232); only they are tracked again
    plain = track_frames(frames, anchors, progress=False, grow_rounds=0)
    assert _lost_units(_lost_frames(plain, below=0.5), units) == [("gap", 60, 120), ("gap", 180, 239)]
    grown = track_frames(frames, anchors, progress=False, grow_rounds=2)
    ks = grown.info["grown"]
    assert len(ks) >= 3 and not set(ks) & set(anchors) and grown.info["regrown_units"] >= 2
    kept = np.r_[1:60, 121:204]  # the gap 180-239 from frame 204 on only (its low run: 229-232)
    assert_allclose(grown.landmarks[kept], plain.landmarks[kept], atol=0)
    assert not np.allclose(grown.landmarks[204:239], plain.landmarks[204:239], atol=1e-3)
    assert_allclose(grown.landmarks[list(anchors)], np.stack(list(anchors.values())))
    e0, e1 = _nme(plain.landmarks, truth), _nme(grown.landmarks, truth)
    # measured: 1.99% -> 2.26% over the low run here, 2.86% at most (the grown frames' own error, ~2%, is
    # what the model learns), 1.54% -> 1.01% on the real tilt protocol (test_real_lost_runs_recovered_and_listed)
    assert e1[73:99].mean() < e0[73:99].mean() + 0.3 and e1.max() < 3.5


class _CountedSource:
    """A frame source over an array that counts the reads of each frame."""

    def __init__(self, frames):
        self.frames, self.reads = frames, {}

    def __len__(self):
        return len(self.frames)

    def read(self, k):
        self.reads[int(k)] = self.reads.get(int(k), 0) + 1
        return self.frames[k]


def test_growth_reads_each_training_frame_once(sample):
    """Each round of coverage growth needs the annotated and grown frames (their patches, then the
    retraining); they are read once for all rounds, not twice a round (on a video a read away from the
    last one costs a seek: the video's keyframe interval in decoding), with the same landmarks."""
    frames, truth = sample[0][:240], sample[1][:240]
    anchors = {k: truth[k] for k in (0, 60, 120, 180, 239)}
    src = _CountedSource(frames)
    res = track_frames(src, anchors, progress=False, grow_rounds=2)
    assert len(res.info["grown"]) >= 3  # two rounds of growth ran (see the test above)
    # once for the first model, once for growth (the tracking runs start next to them, never on them)
    assert [src.reads.get(k, 0) for k in anchors] == [2] * len(anchors)
    assert_allclose(res.landmarks, track_frames(frames, anchors, progress=False, grow_rounds=2).landmarks, atol=0)


def test_a_sources_frames_are_kept_grey(sample):
    """A run keeps up to a block of frames (to go back over a gap); a source's are kept grey, a third of
    their colour size (256 HD frames: 0.5 GB, not 1.6), and tracked the same to the bit."""
    g = sample[0][:300]
    frames = np.stack([g, g // 2 + 60, 255 - g], axis=-1)  # colour (BGR) frames
    r = _Frames(_CountedSource(frames)).range(0, 300)
    forward, backward = list(r), list(reversed(r))
    assert all(f.ndim == 2 for f in forward + backward) and all(g.ndim == 2 for _, g in r.tail)
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])
    assert_array_equal(np.stack(forward), grey)
    assert_array_equal(np.stack(backward[::-1]), grey)  # from the tail, then a block read again


def test_growth_retrains_with_the_trackers_options(sample, monkeypatch):
    """Coverage growth retrains with the options of the tracker it is given (its fitter's too), not the
    defaults: a tracker of 4 shape modes and unfloored deviations grows models of 4 and unfloored."""
    from facedisk.annotate import track_frames

    frames, truth = sample[0][:240], sample[1][:240]
    anchors = {k: truth[k] for k in (0, 60, 120, 180, 239)}
    changes = {"n_shape": 4, "min_mode_std": 0.0}
    tracker = Tracker.from_estimate([frames[k] for k in anchors], np.stack(list(anchors.values())),
                                    fitter_options=changes, grow_below=0.9)
    trained = []
    real = Tracker.from_estimate.__func__

    def spy(cls, *args, **kwargs):
        out = real(cls, *args, **kwargs)
        trained.append((kwargs, out))
        return out

    monkeypatch.setattr(Tracker, "from_estimate", classmethod(spy))
    grown = track_frames(frames, anchors, tracker=tracker, progress=False, grow_rounds=1)
    assert len(grown.info["grown"]) >= 3 and len(trained) == 1
    kwargs, model = trained[0]
    assert model.fitter.options == tracker.fitter.options and model.fitter.options.n_shape == 4
    assert model.options == tracker.options and kwargs["grow_below"] == 0.9


def test_growth_rounds_accumulate(sample):
    """A later round's candidates leave out the frames of earlier rounds and their neighbours, and count
    them as covered."""
    from facedisk.annotate import TrackResult
    from facedisk.annotate._recover import grow_training

    frames, truth = sample[0][:200], sample[1][:200]
    n = 200
    conf = np.full(n, 0.95, np.float32)
    res = TrackResult(landmarks=truth[:n].astype(np.float32), confidence=conf, predicted_error=conf,
                      residual=conf, failed=np.zeros(n, bool), reinitialised=np.zeros(n, bool),
                      direction=np.ones(n, np.int8))
    anchors = {0: truth[0], 100: truth[100]}
    first = grow_training(res, _Frames(frames), anchors, n=4, min_gap=10)
    second = grow_training(res, _Frames(frames), anchors, grown=first, n=4, min_gap=10)
    assert len(first) == 4 and len(second) == 4
    assert all(abs(k - g) > 10 for k in second for g in first)
    again = grow_training(res, _Frames(frames), anchors, n=8, min_gap=10)
    assert sorted(again) == sorted(first | second)  # two rounds of 4 pick what one of 8 does

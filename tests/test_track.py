"""Tracking real frames: a short clip, a cut to a far-away frame (detected, recovered), sessions."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.annotate import process_pool, suggest_frames, track_session
from facedisk.capture import Session, Status
from facedisk.annotate._suggest import _pick_spread, _stretches, review_candidates
from facedisk.annotate._track import Tracker, track_frames

from _track_data import TRAIN, half_res, nme


@pytest.fixture(scope="module")
def tracker(shared_data):
    imgs, shapes = half_res(shared_data, TRAIN)
    return Tracker.from_estimate(list(imgs), shapes)


@pytest.fixture(scope="module")
def clip(shared_data):
    idx = list(range(100, 141))
    return half_res(shared_data, idx)


def test_tracks_a_short_clip_both_ways(tracker, clip):
    frames, truth = clip
    anchors = {0: truth[0], len(frames) - 1: truth[-1]}
    res = track_frames(frames, anchors, tracker=tracker, progress=False)
    e = nme(res.landmarks[1:-1], truth[1:-1])
    assert e.mean() < 1.3, e
    assert e.max() < 3.0, e
    assert_array_equal(res.landmarks[0], truth[0].astype(np.float32))
    assert set(np.unique(res.direction[1:-1])) <= {1, -1}
    assert np.all((res.confidence[1:-1] > 0) & (res.confidence[1:-1] <= 1))
    assert not res.failed.any()
    # each frame is the forward run's (from the first anchor) up to the meeting frame and the backward
    # run's (from the last) after it, whichever of the two the confidences chose where they meet
    d = res.direction[1:-1]
    assert np.all(np.diff(d) <= 0), d
    forward = tracker.run(frames[1:-1], truth[0])[0]
    backward = tracker.run(frames[-2:0:-1], truth[-1])[0][::-1]
    assert_allclose(res.landmarks[1:-1][d == 1], forward[d == 1], atol=1e-3)
    assert_allclose(res.landmarks[1:-1][d == -1], backward[d == -1], atol=1e-3)
    # where they meet the two runs agree (within the tracker's 2% of the face's RMS radius): no jump
    k = int(np.argmax(d == -1)) if (d == -1).any() else len(d) - 1  # frame k + 1 of the clip
    radius = np.sqrt(((truth[k + 1] - truth[k + 1].mean(axis=0)) ** 2).sum(axis=1).mean())
    assert np.linalg.norm(forward[k] - backward[k], axis=1).mean() < 0.02 * radius


def test_cut_to_far_away_frame_is_detected_and_recovered(tracker, shared_data):
    a, ta = half_res(shared_data, range(300, 306))
    b, tb = half_res(shared_data, range(700, 706))
    T = np.float32([[1, 0, 70], [0, 1, 25]])  # the second shot: the face 70 px right, 25 px down
    b = np.stack([cv2.warpAffine(im, T, (im.shape[1], im.shape[0]), borderMode=cv2.BORDER_REPLICATE) for im in b])
    tb = tb + (70, 25)
    frames = np.concatenate([a[1:], b])
    truth = np.concatenate([ta[1:], tb])
    S, R, D, F, I = tracker.run(frames, ta[0])
    e = nme(S, truth)
    cut = len(a) - 1
    assert I[cut], "the cut was not detected"
    assert not I[:cut].any()
    assert e[:cut].max() < 2.5
    assert e[cut:].max() < 3.0, e  # recovered at the cut itself
    assert not F.any()
    # without re-initialisation the plain fit is lost at the cut
    lost = tracker.fitter(frames[cut], S[cut - 1], start_level=1)
    assert nme(lost.shape, truth[cut])[0] > 8.0
    assert lost.residual > 3 * np.median(R[:cut])


def test_face_gone_then_back(tracker, shared_data):
    a, ta = half_res(shared_data, range(500, 510))
    blank = np.zeros_like(a[:3])
    blank[...] = np.median(a[0].reshape(-1, 3), axis=0).astype(np.uint8)  # the blue background
    frames = np.concatenate([a[1:5], blank, a[5:]])
    truth_idx = list(range(1, 5)) + [None] * 3 + list(range(5, 10))
    S, R, D, F, I = tracker.run(frames, ta[0])
    assert F[4:7].all() and I[4:7].all()  # no face: failures detected, not recovered
    assert np.all(R[4:7] >= 0.99)
    back = [i for i, k in enumerate(truth_idx) if k is not None and i > 6]
    e = nme(S[back], ta[[truth_idx[i] for i in back]])
    assert not F[back].any() and e.max() < 3.0, e  # found again when it returns
    assert nme(S[:4], ta[1:5]).max() < 3.0


def test_confidence_separates_failures(tracker, clip):
    frames, truth = clip
    rng = np.random.default_rng(0)
    conf, err = [], []
    for k in range(0, len(frames), 2):
        for amp in (1.0, 25.0):
            start = truth[k] + rng.normal(0, amp, 2)
            r = tracker.fitter(frames[k], start)
            conf.append(float(tracker.confidence(r.residual, r.shape_distance)))
            err.append(nme(r.shape, truth[k])[0])
    conf, err = np.asarray(conf), np.asarray(err)
    good, bad = err < 3, err > 8
    assert good.sum() > 10 and bad.sum() > 2
    assert conf[good].min() > conf[bad].max()
    assert conf[good].min() > 0.5 > conf[bad].max()


def test_track_frames_validation(tracker, clip):
    frames, truth = clip
    with pytest.raises(ValueError, match="anchors"):
        track_frames(frames, {}, tracker=tracker)
    with pytest.raises(ValueError, match="anchors"):
        track_frames(frames, {len(frames): truth[0]}, tracker=tracker)
    with pytest.raises(ValueError, match="NaN"):
        track_frames(frames, {0: np.full((68, 2), np.nan)}, tracker=tracker)
    with pytest.raises(ValueError, match="68 points"):
        track_frames(frames, {0: truth[0][:10]}, tracker=tracker)
    with pytest.raises(ValueError, match="workers"):
        track_frames(frames, {0: truth[0]}, tracker=tracker, workers=0)
    with pytest.raises(ValueError, match="at least 3"):
        Tracker.from_estimate(list(frames[:2]), truth[:2])


def test_review_candidates_spread_and_worst():
    n = 200

    class R:
        pass

    r = R()
    rng = np.random.default_rng(0)
    r.landmarks = np.tile(rng.normal(0, 20, (1, 10, 2)), (n, 1, 1))
    r.landmarks[120] += 15  # a jump
    r.confidence = np.full(n, 0.9)
    r.confidence[[30, 31, 32]] = 0.1
    r.direction = np.ones(n, np.int8)
    r.direction[0] = 0
    frames, reasons = review_candidates(r, n=4)
    assert len(frames) == 4
    assert {120, 119} & set(frames.tolist())
    assert len({30, 31, 32} & set(frames.tolist())) == 1  # spread: one of the three neighbours
    assert any("low confidence" in s for s in reasons) and any("jump" in s for s in reasons)


def _faces(rng, n=400, d=16):
    """Feature rows of a face that hardly moves (noise about 0), with a stretch of its own look."""
    X = rng.normal(0, 0.1, (n, d))
    X[100:150, 5] += 0.5  # stretch 2 (of 8) slightly apart: the video's most typical frame is elsewhere
    return X


def test_suggestions_one_per_stretch_and_the_rare_expression():
    """One pick in each of 8 equal stretches; in the stretch holding a laugh (12 of its 50 frames) the pick
    is a laugh frame (evenly spaced frames would take frame 100 or 125); a single odd frame (a cut) is
    never picked; the most varied stretch (the cut's), first with nothing picked, takes its most typical
    frame."""
    rng = np.random.default_rng(0)
    X = _faces(rng)
    X[130:142, 0] += 3.0  # the laugh
    X[300] += 50.0  # one odd frame
    X[300:350, 7] += 0.5  # its stretch slightly apart too: the video's most typical frame is elsewhere
    X[320] = np.median(np.delete(X[300:350], 0, axis=0), axis=0)  # the cut's stretch's most typical frame
    picks = _pick_spread(X, 8, np.zeros(len(X), bool))
    assert_array_equal(picks // 50, np.arange(8))
    assert 130 <= picks[2] < 142
    assert 300 not in picks
    assert picks[6] == 320
    shifted = _pick_spread(X, 8, np.zeros(len(X), bool), seed=1)
    bounds = [(w[0], w[-1]) for w in _stretches(len(X), 8, 1)]
    assert bounds[0][1] != 49 and sorted(np.searchsorted([b for _, b in bounds], shifted)) == list(range(8))


def test_suggestions_skip_the_annotated_stretches():
    """With frames annotated, their stretches get no pick, and a look they show is not suggested again
    while one they lack is."""
    rng = np.random.default_rng(1)
    X = _faces(rng)
    X[60:72, 0] += 3.0  # a laugh, annotated at frame 65
    X[262:274, 1] += 3.0  # a frown nobody annotated
    X[362:374, 0] += 3.0  # the laugh again, later
    done = np.zeros(len(X), bool)
    done[[65, 180]] = True
    picks = _pick_spread(X, 6, done)
    assert len(picks) == 6 and not done[picks].any()
    stretches = _stretches(len(X), 8, 0)
    held = {i for i, w in enumerate(stretches) if done[w].any()}
    assert held == {1, 3} and not held & {i for i, w in enumerate(stretches) if np.isin(picks, w).any()}
    assert any(262 <= k < 274 for k in picks)  # the frown, which no annotated frame shows
    assert not any(362 <= k < 374 for k in picks)  # the laugh is annotated already



def test_frame_features_of_planted_frames_and_bad_ones():
    from facedisk.annotate import frame_features

    flat = np.full((36, 48), 7, np.uint8)
    ramp = np.tile(np.arange(48, dtype=np.uint8) * 5, (36, 1))
    X = frame_features([flat, cv2.cvtColor(ramp, cv2.COLOR_GRAY2BGR)], size=(4, 3))
    assert X.shape == (2, 12) and X.dtype == np.float32
    assert_allclose(X[0], 0.0, atol=1e-6)  # no contrast: all zeros, no division by zero
    assert_allclose(X[1].reshape(3, 4).mean(axis=0), X[1].reshape(3, 4)[0], atol=1e-6)  # the ramp along x only
    assert_allclose((X[1].mean(), X[1].std()), (0.0, 1.0), atol=1e-5)
    for bad, words in [(np.zeros((0, 0), np.uint8), "uint8 shape (0, 0)"), ("abc", "<U3 shape ()"),
                       (np.zeros((8, 8, 4), np.uint8), "uint8 shape (8, 8, 4)")]:
        with pytest.raises(ValueError, match=re.escape(f"frames: frame 1 should be an (H, W) or (H, W, 3) image, "
                                                       f"got {words}")):
            frame_features([flat, bad])
    for size in [(0, 0), (4,), (4.5, 3), "4x3"]:
        with pytest.raises(ValueError, match=re.escape(f"size: expected (width, height) in pixels >= 1, got {size!r}")):
            frame_features([flat], size=size)  # (OpenCV's assertion, or a string taken apart)

def _session_video(tmp_path, frames):
    path = tmp_path / "clip.avi"
    h, w = frames.shape[1:3]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
    for im in frames:
        wr.write(im)
    wr.release()
    return path


def test_track_session_keeps_manual_and_records(tmp_path, shared_data):
    idx = list(range(0, 1000, 50))[:12] + list(range(600, 631))
    idx = sorted(set(idx))
    frames, truth = half_res(shared_data, idx)
    video = _session_video(tmp_path, frames)
    s = Session.create(tmp_path / "s.h5", video=video, scheme="fgnet68")
    manual = [i for i, k in enumerate(idx) if k % 50 == 0]
    s.set_landmarks(manual, truth[manual], status=Status.MANUAL, source="user:test")
    corrected = idx.index(615)
    s.set_landmarks([corrected], truth[corrected][None] + 0.25, status=Status.CORRECTED, source="user:test")
    before = s.landmarks.copy()
    res = track_session(s, n_review=3)
    st = s.status
    assert_array_equal(s.landmarks[manual], before[manual])
    assert_array_equal(s.landmarks[corrected], before[corrected])
    assert np.all(st[manual] == Status.MANUAL) and st[corrected] == Status.CORRECTED
    others = [i for i in range(len(idx)) if i not in manual and i != corrected]
    assert np.all(np.isin(st[others], [Status.TRACKED, Status.REJECTED]))
    clip = [i for i in others if idx[i] >= 600]
    assert nme(s.landmarks[clip], truth[clip]).mean() < 1.5
    assert np.all(np.isfinite(s.confidence[others]))
    it = s.iterations
    assert len(it) == 1 and it[0]["n_annotated"] == len(manual) + 1
    assert len(s.review_frames) == 3 and not set(s.review_frames) & set(manual)
    assert res.n_fitted == len(others)
    # a second run retrains and replaces the tracker's review marks, not the others
    s.set_review([manual[0]], "user: check")
    track_session(s, n_review=2)
    reasons = s.review_reasons
    assert reasons[manual[0]] == "user: check"
    assert sum(str(v).startswith("tracker") for v in reasons.values()) == 2
    assert len(s.iterations) == 2
    assert_array_equal(s.landmarks[manual], before[manual])
    got = suggest_frames(s, n=3)
    assert len(got) == 3 and not set(got) & set(manual)
    for kwargs, words in [({"n": 1.5}, "n: expected a positive number of frames, got 1.5"),
                          ({"n": 3, "seed": -1}, "seed: expected an integer >= 0, got -1")]:
        with pytest.raises(ValueError, match=re.escape(words)):  # (1.5 was taken as 1)
            suggest_frames(s, **kwargs)
    s.close()


def test_track_session_needs_annotations(tmp_path, shared_data, caplog):
    frames, truth = half_res(shared_data, range(10))
    s = Session.create(tmp_path / "s.h5", video=_session_video(tmp_path, frames), scheme="fgnet68")
    s.set_landmarks([0, 5], truth[[0, 5]], status=Status.MANUAL, source="user:test")
    partial = truth[7].copy()
    partial[30] = np.nan  # a person's frame with a point missing (from an .npy, say): not trained on, and said
    s.set_landmarks(7, partial, status=Status.MANUAL, source="user:test")
    with pytest.raises(ValueError, match="at least 3"):
        track_session(s)
    assert "1 annotated frame(s) with some points missing are not trained on (frames 7)" in caplog.text
    for kwargs, words in [({"grow_rounds": "a"}, "grow_rounds: expected an integer >= 0, got 'a'"),
                          ({"workers": 0}, "workers: expected an integer >= 1, got 0"),
                          ({"n_review": -1}, "n_review: expected an integer >= 0, got -1"),
                          ({"fitter_options": "x"}, "fitter_options: expected a dict of model.FitterOptions changes")]:
        with pytest.raises(ValueError, match=re.escape(words)):  # (before the anchors are looked at)
            track_session(s, **kwargs)
        if "n_review" not in kwargs:
            with pytest.raises(ValueError, match=re.escape(words)):
                track_frames(frames, {0: truth[0], 5: truth[5], 9: truth[9]}, **kwargs)
    with pytest.raises(ValueError, match=re.escape("workers: expected an integer >= 1, got 'a'")):
        process_pool("a")
    s.close()


def test_fitter_options_of_the_tracker(shared_data):
    from facedisk.annotate._track import _fitter_options
    from facedisk.model import FitterOptions

    imgs, shapes = half_res(shared_data, TRAIN[:6])
    t = Tracker.from_estimate(list(imgs), shapes, fitter_options={"n_shape": 4, "n_appearance": 5}, calibrate=False)
    assert t.fitter.options == FitterOptions(n_shape=4, n_appearance=5)
    assert all(lv.n_shape == 4 and lv.n_appearance == 5 for lv in t.fitter.levels)
    # faces over ~140 px: the default levels one octave up per doubling, unless levels are given
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])[None]
    assert _fitter_options(None, square * 100).levels == FitterOptions().levels
    assert _fitter_options(None, square * 560).levels == ((4, 1.0), (3, 1.0), (2, 0.6))
    given = _fitter_options({"levels": ((0, 1.0),), "max_iter": 3}, square * 560)
    assert given.levels == ((0, 1.0),) and given.max_iter == (3,)

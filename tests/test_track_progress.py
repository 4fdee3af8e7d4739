"""The tracker's ``progress_callback`` (frames done, frames total): Qt-free."""

from __future__ import annotations

import time

import numpy as np
import pytest

from facedisk.annotate import track_session
from facedisk.annotate import _track
from facedisk.annotate._track import Tracker, track_frames

from _track_data import TRAIN, half_res


@pytest.fixture(scope="module")
def tracker(shared_data):
    imgs, shapes = half_res(shared_data, TRAIN)
    return Tracker.from_estimate(list(imgs), shapes)


@pytest.fixture(scope="module")
def clip(shared_data):
    return half_res(shared_data, list(range(100, 161)))


def test_progress_callback_counts_frames(tracker, clip):
    frames, truth = clip
    anchors = {0: truth[0], 30: truth[30], len(frames) - 1: truth[-1]}
    calls = []
    res = track_frames(frames, anchors, tracker=tracker, progress=False,
                       progress_callback=lambda done, total: calls.append((done, total)))
    total = len(frames) - len(anchors)
    assert calls and calls[-1] == (total, total)
    assert all(t == total for _, t in calls)
    done = [d for d, _ in calls]
    assert done == sorted(done) and 0 < done[0] <= total
    assert res.n_fitted == total


def test_progress_callback_is_throttled(tracker, clip):
    frames, truth = clip
    anchors = {k: truth[k] for k in range(0, len(frames), 2)}  # 30 one-frame units, done in a flash
    calls = []
    t0 = time.perf_counter()
    track_frames(frames, anchors, tracker=tracker, progress=False,
                 progress_callback=lambda done, total: calls.append((time.perf_counter(), done)))
    elapsed = time.perf_counter() - t0
    assert len(calls) <= 2 + 20 * elapsed * 1.5, (len(calls), elapsed)
    assert len(calls) < len(anchors)  # not one call per unit
    gaps = np.diff([t for t, _ in calls[:-1]])  # the last (final) call is never held back
    assert np.all(gaps >= 0.045)
    assert calls[-1][1] == len(frames) - len(anchors)


def test_track_session_passes_the_callback_on(tmp_path, monkeypatch):
    seen = {}

    class Stop(Exception):
        pass

    def spy(*args, **kwargs):
        seen.update(kwargs)
        raise Stop

    from facedisk.capture import Session, Status

    import cv2

    vid = tmp_path / "v.mp4"
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 64))
    for _ in range(6):
        vw.write(np.full((64, 64, 3), 128, np.uint8))
    vw.release()
    with Session.create(tmp_path / "s.h5", video=vid, scheme="ibug68") as s:
        pts = np.random.default_rng(0).uniform(10, 50, (3, 68, 2))
        s.set_landmarks([0, 2, 4], pts, status=Status.MANUAL, source="test")
    monkeypatch.setattr(_track, "track_frames", spy)
    cb = lambda done, total: None  # noqa: E731
    with pytest.raises(Stop):
        track_session(tmp_path / "s.h5", progress_callback=cb)
    assert seen["progress_callback"] is cb

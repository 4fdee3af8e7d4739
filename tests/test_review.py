"""The review list (annotate/_review.py), `facedisk review`, per-point confidence in the session and napari."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.annotate import EditController, review_frames, review_session
from facedisk.annotate._layers import LOW_POINT_BORDER, points_layer_kwargs
from facedisk.annotate._review import review_runs
from facedisk.capture import Session, Status
from facedisk.cli import main

from _video_helpers import make_video

N, P = 600, 68


def _conf_of_error(err):
    """The tracker's confidence of a predicted error (radius units)."""
    return 1.0 / (1.0 + (np.asarray(err) / 0.05) ** 2)


def _planted(seed=0):
    """Landmarks and confidences with two failed runs, one low-confidence dip and a rare shape cluster."""
    rng = np.random.default_rng(seed)
    base = rng.normal(0, 30, (P, 2)) + 150
    L = base + rng.normal(0, 0.3, (N, P, 2))
    err = np.full(N, 0.004) * rng.uniform(0.8, 1.25, N)
    failed = np.zeros(N, bool)
    failed[110:150] = True  # a lost run
    failed[410:415] = True  # a short one
    err[255:295] = 0.02  # a dip: confident still (0.86) but 5x the median error: an unseen expression
    L[255:295, 30:40] += (5.0, 5.0)
    rare = np.arange(470, 600, 13)  # a shape seen now and then, not in a run: fitted worse
    L[rare, :20] += (6.0, -4.0)
    err[rare] = 0.009
    conf = _conf_of_error(err).astype(np.float32)
    conf[failed] = 0.0
    tracked = np.ones(N, bool)
    tracked[::50] = False  # annotated frames
    conf[~tracked] = 1.0
    return L, conf, tracked & True, failed & tracked


def test_runs_found_failed_first():
    L, conf, tracked, failed = _planted()
    runs = review_runs(conf, tracked=tracked, failed=failed)
    spans = [(r["first"], r["stop"]) for r in runs]
    assert spans[:2] == [(110, 150), (410, 415)]  # failed runs first, the longer first
    assert (255, 295) in spans  # the sustained dip, though every frame of it is above 0.5
    for r in runs:
        assert r["first"] <= r["peak"] < r["stop"] and tracked[r["peak"]]
    assert runs[0]["peak"] in range(125, 135)  # a failed run: its middle


def test_review_list_one_per_run_then_cover():
    L, conf, tracked, failed = _planted()
    items = review_frames(L, conf, tracked=tracked, failed=failed, n=12)
    frames = [it["frame"] for it in items]
    assert len(frames) == len(set(frames)) <= 12
    assert all(tracked[f] for f in frames)
    assert 110 <= frames[0] < 150 and 410 <= frames[1] < 415 and 255 <= frames[2] < 295
    assert items[0]["reason"].startswith("tracker: failed run 110-149") and items[0]["confidence"] == 0.0
    # then the frames that would most reduce the error: the rare shape comes before plain frames
    rest = frames[3:]
    assert rest and rest[0] in set(range(470, 600, 13))
    assert "would reduce the error" in items[3]["reason"]
    json.dumps(items)  # plain types only


def test_review_list_fills_short_lists_and_checks_arguments():
    L, conf, tracked, failed = _planted()
    ok = np.zeros(N, bool)
    ok[:40] = True  # 40 clean tracked frames, nothing uncertain: the least confident, spread out
    items = review_frames(L, np.where(ok, conf, np.nan), tracked=ok, n=4)
    assert len(items) == 4 and all(it["frame"] < 40 for it in items)
    assert review_frames(L, conf, tracked=tracked, n=0) == []
    with pytest.raises(ValueError, match="landmarks"):
        review_frames(L[:10], conf, tracked=tracked)
    with pytest.raises(ValueError, match="n: expected"):
        review_frames(L, conf, tracked=tracked, n=-1)
    with pytest.raises(ValueError, match=rf"confidence, tracked, failed: expected \({N},\) arrays each, got \({N},\), "
                                         rf"\({N - 1},\), \({N},\)"):
        review_frames(L, conf, tracked=tracked[1:])
    for option, value, words in [("floor", 2, r"floor: expected a confidence in \[0, 1\], got 2"),
                                 ("floor", np.nan, "floor: .*got nan"), ("ratio", -1, "ratio: expected a positive"),
                                 ("ratio", "3", "ratio: .*got '3'")]:
        with pytest.raises(ValueError, match=words):
            review_frames(L, conf, tracked=tracked, **{option: value})


def _tracked_session(path, tmp_path):
    L, conf, tracked, failed = _planted()
    video = tmp_path / "v.avi"
    make_video(video, n=N, size=(64, 48), fourcc="MJPG")
    s = Session.create(path, video=video, scheme="ibug68")
    manual = np.flatnonzero(~tracked)
    s.set_landmarks(manual, L[manual], status=Status.MANUAL, source="user:test")
    ok = np.flatnonzero(tracked & ~failed)
    pc = np.ones((len(ok), P), np.float32)
    pc[:, 48:] = 0.2  # the mouth covered
    s.set_landmarks(ok, L[ok], status=Status.TRACKED, source="tracker:test", confidence=conf[ok], point_confidence=pc)
    bad = np.flatnonzero(failed)
    s.set_landmarks(bad, L[bad], status=Status.REJECTED, source="tracker:test", confidence=0.0)
    return s, (L, conf, tracked, failed, ok, pc)


def test_session_list_and_cli(tmp_path, capsys):
    path = tmp_path / "s.h5"
    s, (L, conf, tracked, failed, *_rest) = _tracked_session(path, tmp_path)
    s.close()
    want = review_frames(L, conf, tracked=tracked, failed=failed, n=20)
    got = review_session(path, n=20)
    assert [it["frame"] for it in got] == [it["frame"] for it in want]
    capsys.readouterr()
    assert main(["review", str(path), "--json", "--n", "5"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [d["frame"] for d in out["frames"]] == [it["frame"] for it in want[:5]]
    assert set(out["frames"][0]) == {"frame", "reason", "confidence"}
    assert main(["review", str(path), "--n", "3"]) == 0
    text = capsys.readouterr().out.splitlines()
    assert len(text) == 3 and text[0].split()[0] == str(want[0]["frame"]) and "failed run" in text[0]
    assert main(["review", str(tmp_path / "nope.h5")]) == 2
    assert "nope.h5: no such session file" in capsys.readouterr().err
    (tmp_path / "d.h5").mkdir()
    assert main(["review", str(tmp_path / "d.h5")]) == 2
    assert "d.h5: is a folder, not a session file" in capsys.readouterr().err
    assert main(["review", str(path), "--n", "0"]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: nothing listed (--n 0)"
    with Session.open(path, mode="r+") as s:  # untracked again: the list is empty for that reason
        s.clear(np.flatnonzero(tracked), source="user:test", force=True)
    assert main(["review", str(path)]) == 0
    assert "no frame is tracked yet (run 'facedisk track' first)" in capsys.readouterr().out


def test_point_confidence_kept_by_the_session(tmp_path):
    path = tmp_path / "s.h5"
    s, (L, conf, tracked, failed, ok, pc) = _tracked_session(path, tmp_path)
    assert_allclose(s.point_confidence[ok], pc)
    assert np.isnan(s.point_confidence[~tracked]).all()  # a person's frames have none
    with pytest.raises(ValueError, match="point_confidence"):
        s.set_landmarks([ok[0]], L[ok[0]], status=Status.TRACKED, source="t", point_confidence=np.ones(3))
    s.close()  # journal folded into the file (float16 there)
    with Session.open(path) as s2:
        assert_allclose(s2.point_confidence[ok], pc, atol=1e-3)
        assert np.isnan(s2.point_confidence[failed]).all()
    with Session.open(path, "r+") as s3:
        s3.set_landmarks([ok[0]], L[ok[0]], status=Status.CORRECTED, source="user:test")
        assert np.isnan(s3.point_confidence[ok[0]]).all() and not np.isnan(s3.point_confidence[ok[1]]).any()


def test_napari_points_show_low_point_confidence(tmp_path):
    path = tmp_path / "s.h5"
    s, (L, conf, tracked, failed, ok, pc) = _tracked_session(path, tmp_path)
    lm, st, pcs = np.array(s.landmarks), np.array(s.status), np.array(s.point_confidence)
    kw = points_layer_kwargs(lm, st, None, point_confidence=pcs)
    rows = kw["features"]
    low = np.asarray(rows["confidence"]) < 0.5
    frames, points = np.asarray(rows["frame"]), np.asarray(rows["point"])
    assert low.any() and np.all(points[low] >= 48) and np.all(np.isin(frames[low], ok))
    assert_array_equal(kw["border_color"][low], np.tile(LOW_POINT_BORDER, (int(low.sum()), 1)))
    plain = points_layer_kwargs(lm, st, None)
    assert np.all(kw["face_color"][low, 3] < plain["face_color"][low, 3])
    assert_array_equal(kw["face_color"][~low], plain["face_color"][~low])
    # the panel's controller walks the same list as `facedisk review`
    c = EditController(s, user="test")
    assert c.review_list(n=6) == review_session(s, n=6)
    assert c.point_confidence.shape == (N, P)
    s.close()

"""The annotated frames a model of the others fits far off: found, said in one line, never changed."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.annotate import Tracker, check_annotations, check_iteration
from facedisk.capture import Session, Status
from facedisk.cli import main

from _track_data import TRAIN, half_res


def _radius(shape):
    return float(np.sqrt(((shape - shape.mean(axis=0)) ** 2).sum(axis=1).mean()))


def test_check_annotations_finds_the_planted_outliers():
    err = np.array([0.010, 0.012, np.nan, 0.30, 0.011, 0.009, 0.07, 0.013])
    frames = np.arange(8) * 10
    check = check_annotations(frames, err)
    assert_array_equal(check.frames, [30, 60])  # the farthest first; NaN (not held out) never doubted
    assert_allclose(check.errors, [0.30, 0.07])
    assert_allclose(check.median, 0.012, atol=1e-12)
    assert check and not check.all_off
    line = check.describe()
    assert "30 (30.0%), 60 (7.0%)" in line and "\n" not in line
    assert "30 (file 1030, 30.0%), 60 (file 1060, 7.0%)" in check.describe(numbers=np.arange(100) + 1000)
    # under the floor nothing is doubted, however far from the median
    assert not check_annotations(frames, np.where(np.isfinite(err), err / 10, np.nan))
    # every frame far off: the annotations as a whole
    whole = check_annotations(frames, np.full(8, 0.11))
    assert whole.all_off and not len(whole.frames) and "image size" in whole.describe()
    assert check_iteration({"annotated_frames": list(frames)}) is None  # recorded before the check
    assert_array_equal(check_iteration({"annotated_frames": list(frames), "held_out_error": list(err)}).frames,
                       [30, 60])
    with pytest.raises(ValueError, match="errors: expected one per frame"):
        check_annotations(frames, err[:3])
    with pytest.raises(ValueError, match="iteration: expected a dict of Session.iterations, got str"):
        check_iteration("junk")


@pytest.fixture(scope="module")
def anchors(shared_data):
    return half_res(shared_data, TRAIN)


def test_held_out_error_measures_a_shifted_annotation(anchors):
    imgs, shapes = anchors
    clean = Tracker.from_estimate(list(imgs), shapes)
    assert np.isfinite(clean.held_out_error).all() and clean.held_out_error.max() < 0.05
    assert not check_annotations(TRAIN, clean.held_out_error)
    moved = shapes.copy()
    moved[7] += (6.0, -4.0)  # a whole annotation 7.2 px off the face
    trk = Tracker.from_estimate(list(imgs), moved)
    # the model of the other frames fits the face, where the points are not
    assert_allclose(trk.held_out_error[7], np.hypot(6.0, 4.0) / _radius(moved[7]), atol=0.02)
    check = check_annotations(TRAIN, trk.held_out_error)
    assert_array_equal(check.frames, [TRAIN[7]])


def _video(path, frames):
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (frames.shape[2], frames.shape[1]))
    for im in frames:
        wr.write(im)
    wr.release()


def test_track_says_which_annotated_frames_to_check(tmp_path, shared_data, capsys):
    idx = sorted(set(range(0, 400, 50)) | set(range(200, 215)))
    frames, truth = half_res(shared_data, idx)
    _video(tmp_path / "clip.avi", frames)
    path = tmp_path / "s.h5"
    manual = [idx.index(k) for k in range(0, 400, 50)]
    wrong = truth[manual].copy()
    wrong[2] = truth[manual[2]][::-1]  # the points of another scheme's order
    with Session.create(path, video=tmp_path / "clip.avi", scheme="fgnet68") as s:
        s.set_landmarks(manual, wrong, status=Status.MANUAL, source="user:test")
    capsys.readouterr()
    assert main(["track", str(path), "--report", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out.splitlines()
    warn = [ln for ln in out if "warning" in ln]
    assert len(warn) == 1 and warn[0].startswith(f"{path}: warning: check annotated frames {manual[2]} (")
    with Session.open(path) as s:
        assert_allclose(s.landmarks[manual], wrong, atol=1e-4)  # a person's landmarks are theirs
        it = s.iterations[-1]
        assert len(it["held_out_error"]) == len(manual) and it["annotated_frames"] == manual
    report = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert [f["frame"] for f in report["annotation_check"]["frames"]] == [manual[2]]
    from facedisk.annotate._edit import _describe_iteration

    assert f"check annotated frames {manual[2]} (" in _describe_iteration(it)

"""annotate's Qt-free logic: the layers (conversions, colours, edges, the lazy video), navigation,
the edit controller (edits and undo, the mean shape, the panel's texts, the tracking and suggestion
jobs), the reader and the CLI wiring. No viewer, no Qt."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from _annotate_helpers import N_FRAMES, SIZE, base_shape, frame_image, make_session
from facedisk.annotate import _edit, _layers
from facedisk.capture import Session, Status, get_scheme

# ------------------------------------------------------------------ landmarks <-> Points


def test_points_round_trip_swaps_xy_and_skips_nan():
    lm = np.full((4, 3, 2), np.nan)
    lm[1] = [[10.0, 20.0], [11.0, 21.0], [12.0, 22.0]]
    lm[3, 2] = [5.5, 7.25]  # a frame with one point only
    data, frames, points = _layers.landmarks_to_points(lm)
    assert data.shape == (4, 3)
    assert_array_equal(frames, [1, 1, 1, 3])
    assert_array_equal(points, [0, 1, 2, 2])
    assert_allclose(data[0], [1, 20.0, 10.0])  # (frame, y, x)
    assert_allclose(data[3], [3, 7.25, 5.5])
    back = _layers.points_to_landmarks(data, frames, points, n_frames=4, n_points=3)
    assert_allclose(back, lm, equal_nan=True)


def test_points_to_landmarks_rejects_bad_rows():
    with pytest.raises(ValueError, match="frames, points"):
        _layers.points_to_landmarks(np.zeros((2, 3)), [0], [0, 1], n_frames=2, n_points=2)
    with pytest.raises(ValueError, match="points in"):
        _layers.points_to_landmarks(np.zeros((1, 3)), [0], [5], n_frames=2, n_points=2)
    with pytest.raises(ValueError, match="landmarks"):
        _layers.landmarks_to_points(np.zeros((3, 2)))


def test_frame_rows():
    assert_array_equal(_layers.frame_rows([0, 0, 2, 2, 2, 5], 2), [2, 3, 4])
    assert _layers.frame_rows([0, 1], 7).size == 0


# ------------------------------------------------------------------ navigation


def _statuses():
    S = Status
    st = np.array([S.MANUAL, S.TRACKED, S.TRACKED, S.NONE, S.CORRECTED, S.TRACKED, S.REJECTED, S.NONE])
    conf = np.array([np.nan, 0.9, 0.2, np.nan, np.nan, 0.45, 0.0, np.nan])
    return st.astype(int), conf


def test_navigation_masks():
    st, conf = _statuses()
    review = [0, 2, 6, 7]  # 0 is manual: already checked by a person, so not "flagged"
    assert_array_equal(np.flatnonzero(_edit.navigation_mask(st, kind="flagged", review=review)), [2, 6, 7])
    mask = np.zeros(8, bool)
    mask[[2, 6]] = True
    assert_array_equal(np.flatnonzero(_edit.navigation_mask(st, kind="flagged", review=mask)), [2, 6])
    assert_array_equal(np.flatnonzero(_edit.navigation_mask(st, kind="unannotated")), [3, 7])
    assert_array_equal(np.flatnonzero(_edit.navigation_mask(st, kind="annotated")), [0, 4])
    low = _edit.navigation_mask(st, kind="low_confidence", confidence=conf, threshold=0.5)
    assert_array_equal(np.flatnonzero(low), [2, 5])
    with pytest.raises(ValueError, match="kind"):
        _edit.navigation_mask(st, kind="nope")
    with pytest.raises(ValueError, match="review"):
        _edit.navigation_mask(st, kind="flagged", review=[9])


def test_next_frame_wraps_and_goes_back():
    mask = np.zeros(10, bool)
    mask[[2, 5, 8]] = True
    assert _edit.next_frame(2, mask) == 5
    assert _edit.next_frame(8, mask) == 2  # wraps
    assert _edit.next_frame(8, mask, wrap=False) is None
    assert _edit.next_frame(5, mask, direction=-1) == 2
    assert _edit.next_frame(1, mask, direction=-1) == 8
    assert _edit.next_frame(0, np.zeros(10, bool)) is None
    with pytest.raises(ValueError, match="direction"):
        _edit.next_frame(0, mask, direction=2)


# ------------------------------------------------------------------ colours and edges


def test_scheme_colours_follow_groups():
    sch = get_scheme("ibug68")
    rgba = _layers.scheme_colours(sch, 68)
    assert rgba.shape == (68, 4)
    want = sch.point_colours()
    for i in (0, 20, 30, 40, 50, 65):
        h = want[i]
        assert_allclose(rgba[i, :3], [int(h[1:3], 16) / 255, int(h[3:5], 16) / 255, int(h[5:7], 16) / 255])
    assert_allclose(_layers.scheme_colours(None, 5)[:, 3], 1.0)


def test_point_colours_by_status():
    rgba = np.tile([0.2, 0.4, 0.6, 1.0], (3, 1))
    rgba[2] = [1.0, 0.0, 0.0, 1.0]
    status = np.array([Status.MANUAL, Status.TRACKED, Status.CORRECTED, Status.REJECTED, Status.NONE])
    frames = np.array([0, 1, 1, 2, 3, 4])
    points = np.array([0, 1, 2, 0, 2, 1])
    face, border = _layers.point_colours(rgba, status, frames, points)
    assert_allclose(face[:, :3], rgba[points, :3])  # the scheme's hue is kept
    alpha = {Status.MANUAL: 1.0, Status.TRACKED: 0.7, Status.CORRECTED: 1.0, Status.REJECTED: 0.5, Status.NONE: 0.35}
    assert_allclose(face[:, 3], [alpha[Status(int(status[f]))] for f in frames])
    assert_allclose(border[0], [1, 1, 1, 1])  # manual: white
    assert_allclose(border[3], [0.2, 1, 0.2, 1])  # corrected: green
    assert_allclose(border[4], [1, 0, 0, 1])  # rejected: red
    assert not np.allclose(border[1], border[0])  # tracked differs from manual


def test_edge_vectors_reach_their_endpoints():
    xy = np.array([[1.0, 2.0], [4.0, 6.0], [np.nan, np.nan], [10.0, 1.0]])
    edges = np.array([[0, 1], [1, 2], [1, 3]])
    v = _layers.edge_vectors(xy, edges, 7)
    assert v.shape == (2, 2, 3)  # the edge touching the missing point is dropped
    assert_allclose(v[:, 0, 0], 7)
    assert_allclose(v[:, 1, 0], 0)  # stays in its frame
    ends = v[:, 0, 1:] + v[:, 1, 1:]  # (y, x)
    assert_allclose(v[0, 0, 1:], [2.0, 1.0])
    assert_allclose(ends, [[6.0, 4.0], [1.0, 10.0]])
    v2, kept = _layers.edge_vectors(xy, edges, 7, return_index=True)
    assert_allclose(v2, v) and kept.tolist() == [0, 2]
    sch = get_scheme("ibug68")
    e = _layers.scheme_edges(sch, 68)
    assert e.shape[1] == 2 and len(e) > 60
    assert _layers.scheme_edges(None, 68).shape == (0, 2)


# ------------------------------------------------------------------ mean shape


def _rot(theta, s, t):
    c, si = np.cos(theta), np.sin(theta)
    return np.array([[s * c, -s * si, t[0]], [s * si, s * c, t[1]]])


def test_mean_shape_recovers_the_planted_shape_and_places_it_on_the_neighbour():
    base = base_shape()
    rng = np.random.default_rng(1)
    lm = np.full((10, 68, 2), np.nan)
    status = np.zeros(10, int)
    for k in (0, 3, 6):  # the same face under three similarities, plus 0.05 px noise
        A = _rot(0.1 * k, 1 + 0.1 * k, (5 * k, -2 * k))
        lm[k] = base @ A[:, :2].T + A[:, 2] + rng.normal(0, 0.05, (68, 2))
        status[k] = Status.MANUAL
    lm[8] = base + [3.0, 4.0]
    status[8] = Status.TRACKED  # tracked frames do not enter the mean, but do position it
    mean = _edit.mean_shape(lm, status)
    c = base - base.mean(0)
    c /= np.linalg.norm(c)
    from facedisk.model import apply_similarity, similarity_align

    assert_allclose(apply_similarity(similarity_align(mean, c), mean), c, atol=2e-3)
    placed = _edit.place_shape(mean, lm, status, 9, image_size=SIZE)
    assert_allclose(placed, lm[8], atol=0.1)  # nearest frame with landmarks: 8
    empty = np.full((3, 68, 2), np.nan)
    placed = _edit.place_shape(mean, empty, np.zeros(3, int), 1, image_size=(200, 100))
    assert_allclose(placed.mean(0), [100, 50], atol=1e-6)
    assert_allclose(np.ptp(placed[:, 1]), 50, atol=1e-6)


def test_mean_shape_without_annotation_uses_the_template():
    lm = np.full((3, 68, 2), np.nan)
    with pytest.raises(ValueError, match="no frame is annotated"):
        _edit.mean_shape(lm, np.zeros(3, int))
    t = get_scheme("ibug68").template_shape
    m = _edit.mean_shape(lm, np.zeros(3, int), template=t)
    assert_allclose(np.linalg.norm(m), 1.0)
    assert_allclose(m, t, atol=1e-12)  # the template is centred and of unit size already
    with pytest.raises(ValueError, match="template: expected shape"):
        _edit.mean_shape(lm, np.zeros(3, int), template=get_scheme("imm58").template_shape)


# ------------------------------------------------------------------ edits on a real session


def _reopen(path):
    with Session.open(path, "r") as s:
        return (np.array(s.landmarks, np.float64), np.array(s.status).astype(int), np.array(s.confidence),
                s.review_reasons, list(s.set_by))


def test_edit_on_empty_frame_is_manual_and_on_tracked_is_corrected(tmp_path):
    path, shapes = make_session(tmp_path)
    new = base_shape() + [0.25, -1.5]
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        e = c.apply_edit(8, new)  # frame 8 had nothing
        assert e.status_after == Status.MANUAL and e.who == "bob"
        e = c.apply_edit(2, new + 1)  # tracked and flagged for review
        assert e.status_after == Status.CORRECTED and e.review_before == "tracker: jump"
        assert c.review[2] == False and c.status[2] == Status.CORRECTED  # noqa: E712
    lm, st, conf, reasons, by = _reopen(path)
    assert_allclose(lm[8], new, atol=1e-4)
    assert_allclose(lm[2], new + 1, atol=1e-4)
    assert st[8] == Status.MANUAL and st[2] == Status.CORRECTED
    assert by[8] == "user:bob" and by[2] == "user:bob"
    assert 2 not in reasons and 5 in reasons
    assert np.isnan(conf[2])
    assert_allclose(lm[3], shapes[3], atol=1e-4)  # untouched


def test_manual_frame_is_never_overwritten_without_confirmation(tmp_path):
    path, shapes = make_session(tmp_path)
    asked = []
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        assert c.needs_confirmation(0) and not c.needs_confirmation(1)
        with pytest.raises(_edit.ConfirmationRequired, match="frame 0 has manual landmarks set by user:alice"):
            c.apply_edit(0, shapes[0] + 3)
        with pytest.raises(_edit.ConfirmationRequired):
            c.apply_edit(0, shapes[0] + 3, confirm=lambda m: asked.append(m) or False)
        assert len(asked) == 1 and "user:alice" in asked[0]
        assert not c.can_undo
    lm, st, *_ = _reopen(path)
    assert_allclose(lm[0], shapes[0], atol=1e-4)
    assert st[0] == Status.MANUAL
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        e = c.apply_edit(0, shapes[0] + 3, confirm=lambda m: True)
        assert e.status_after == Status.MANUAL
    lm, st, _, _, by = _reopen(path)
    assert_allclose(lm[0], shapes[0] + 3, atol=1e-4)
    assert by[0] == "user:bob"


def test_accept_and_undo_restore_everything(tmp_path):
    path, shapes = make_session(tmp_path)
    before = _reopen(path)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        assert c.accept(5).status_after == Status.CORRECTED  # tracked + flagged
        assert c.accept(0) is None  # already manual
        with pytest.raises(ValueError, match="no complete set"):
            c.accept(9)
        c.apply_edit(9, base_shape())  # empty -> manual
        c.apply_edit(3, shapes[3] + 2)  # tracked -> corrected
    lm, st, conf, reasons, _ = _reopen(path)
    assert st[5] == Status.CORRECTED and 5 not in reasons
    assert_allclose(lm[5], shapes[5], atol=1e-4)  # accepted as they were
    assert_allclose(conf[5], 0.5, atol=1e-6)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        assert not c.can_undo  # undo is per editing session
        assert c.undo() is None
    # undo within one controller, in reverse order, back to the planted state
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        c.accept(1)
        c.apply_edit(1, shapes[1] + 5, confirm=lambda m: True)
        c.apply_edit(10, base_shape())
        assert c.undo().frame == 10
        assert c.undo().frame == 1
        assert c.undo().frame == 1
        assert c.undo() is None
        assert_allclose(c.landmarks[1], shapes[1])
        assert c.status[1] == Status.TRACKED
    lm, st, conf, reasons, _ = _reopen(path)
    assert st[1] == Status.TRACKED and st[10] == Status.NONE
    assert_allclose(lm[1], shapes[1], atol=1e-4)
    assert np.all(np.isnan(lm[10]))
    assert_allclose(conf[1], 0.1, atol=1e-6)
    # the earlier controller's edits on 5, 9, 3 stay; everything else is as planted
    b_lm, b_st, b_conf, b_reasons, _ = before
    keep = np.setdiff1d(np.arange(N_FRAMES), [3, 5, 9])
    assert_allclose(lm[keep], b_lm[keep], atol=1e-6, equal_nan=True)
    assert_array_equal(st[keep], b_st[keep])
    assert reasons == {2: "tracker: jump"}


def test_undo_of_a_flagged_frame_restores_the_flag(tmp_path):
    path, shapes = make_session(tmp_path)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        c.apply_edit(2, shapes[2] + 1)
        c.undo()
        assert c.review[2] and c.reasons[2] == "tracker: jump"
    _, st, conf, reasons, _ = _reopen(path)
    assert reasons[2] == "tracker: jump" and st[2] == Status.TRACKED
    assert_allclose(conf[2], 0.2, atol=1e-6)


def test_apply_edit_validates(tmp_path):
    path, _ = make_session(tmp_path)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        with pytest.raises(ValueError, match="points"):
            c.apply_edit(8, np.zeros((5, 2)))
        bad = base_shape()
        bad[3] = np.nan
        with pytest.raises(ValueError, match="NaN"):
            c.apply_edit(8, bad)
        with pytest.raises(ValueError, match="frame"):
            c.apply_edit(99, base_shape())


def test_commit_frame_writes_only_what_moved(tmp_path):
    path, shapes = make_session(tmp_path)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        assert c.commit_frame(3, shapes[3].copy()) is None  # nothing moved
        assert not c.can_undo
        part = shapes[3].copy()
        part[7] = np.nan
        with pytest.raises(ValueError, match="frame 3: some points are missing"):
            c.commit_frame(3, part)
        e = c.commit_frame(3, shapes[3] + [0.0, 2.0])
        assert e.status_after == Status.CORRECTED and c.status[3] == Status.CORRECTED
        with pytest.raises(_edit.ConfirmationRequired):
            c.commit_frame(0, shapes[0] + 1, confirm=lambda m: False)
    lm, st, *_ = _reopen(path)
    assert_allclose(lm[3], shapes[3] + [0.0, 2.0], atol=1e-4)
    assert st[0] == Status.MANUAL


def test_place_mean_shape_changes_the_working_copy_only(tmp_path):
    path, shapes = make_session(tmp_path)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        xy = c.place_mean_shape(7, image_size=SIZE)
        assert_allclose(xy, shapes[6], atol=1e-3)  # the mean on the nearest frame's face
        assert_allclose(c.landmarks[7], xy) and c.status[7] == Status.NONE
        with pytest.raises(ValueError, match="frame 7 already has landmarks"):
            c.place_mean_shape(7, image_size=SIZE)
        assert c.accept(7).status_after == Status.MANUAL
    lm, st, *_ = _reopen(path)
    assert st[7] == Status.MANUAL
    assert_allclose(lm[7], xy, atol=1e-4)


def test_first_mean_shape_is_the_schemes_template(tmp_path):
    path, _ = make_session(tmp_path, manual=(), tracked=(), review=())
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        w, h = SIZE
        xy = c.place_mean_shape(0, image_size=SIZE)
    t = get_scheme("ibug68").template_shape
    assert_allclose(xy.mean(0), [w / 2, h / 2], atol=1e-9)  # centred in the image, half its height
    assert_allclose(np.ptp(xy[:, 1]), h / 2, atol=1e-9)
    assert_allclose((xy - xy.mean(0)) / np.linalg.norm(xy - xy.mean(0)), t, atol=1e-12)


def test_controller_navigation_and_texts(tmp_path):
    path, _ = make_session(tmp_path)
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        assert c.find_frame(0, kind="flagged") == 2
        assert c.find_frame(2, kind="flagged", direction=-1) == 5  # wraps
        assert c.find_frame(0, kind="low_confidence", threshold=0.35) == 1
        assert c.find_frame(0, kind="low_confidence", threshold=0.05) is None
        assert c.no_frame_message("low_confidence", threshold=0.05) == (
            "no frame low confidence (below 0.05); the lowest is 0.10, at frame 1")
        assert c.no_frame_message("flagged") == "no frame flagged for review"
        assert c.lowest_confidence() == (1, pytest.approx(0.1))
        assert c.frame_info(2) == "status: tracked   confidence: 0.20\nto review (tracker: jump)"
        assert c.frame_info(8) == "status: none   confidence: -"
        assert c.summary() == "5 none, 2 manual, 5 tracked; 2 flagged to review"
        assert _edit.status_name(Status.CORRECTED) == "corrected"


def test_suggest_flags_the_frames_not_annotated(tmp_path, monkeypatch):
    from facedisk import annotate

    path, _ = make_session(tmp_path)
    seen = []
    monkeypatch.setattr(annotate, "suggest_frames", lambda session, n=20: seen.append(n) or np.array([0, 3, 8]))
    with Session.open(path, "r+") as s:
        c = _edit.EditController(s, user="bob")
        assert_array_equal(c.suggest(n=3), [3, 8])  # 0 is manual: not suggested again
        assert seen == [3] and c.review[8] and c.reasons[3] == "suggest: annotate"
    assert _reopen(path)[3][8] == "suggest: annotate"


def test_track_closes_the_session_and_reopens_it(tmp_path, monkeypatch):
    from facedisk import annotate

    path, _ = make_session(tmp_path)
    calls = []

    def fake_track(session_path, **kwargs):
        calls.append((session_path, kwargs))
        with Session.open(session_path, "r+") as s:  # the controller released the file
            s.set_landmarks([8], base_shape()[None], status=Status.TRACKED, source="tracker:fake",
                            confidence=np.float32(0.9))
        return "tracked 1 frame"

    monkeypatch.setattr(annotate, "track_session", fake_track)
    c = _edit.EditController.open(path, user="bob")
    try:
        c.accept(5)
        assert c.track(workers=1) == "tracked 1 frame"
        assert calls == [(path, {"workers": 1})]
        assert c.is_open and c.status[8] == Status.TRACKED and not c.can_undo  # re-read, undo afresh
        assert c.describe_tracking("tracked 1 frame") == "tracked 1 frame"
        monkeypatch.setattr(annotate, "track_session", lambda p, **kw: 1 / 0)
        with pytest.raises(ZeroDivisionError):
            c.track()
        assert c.is_open  # reopened even when tracking fails
        c.save()
        assert path.with_name(path.name + ".journal").stat().st_size < 100  # folded into the .h5
    finally:
        c.close()
    assert not c.is_open
    Session.open(path, "r+").close()  # released


def test_describe_tracking_prefers_the_recorded_iteration():
    it = {"iteration": 2, "n_tracked": 230, "n_rejected": 3, "frames_per_second": 41.2, "review": [1, 2]}
    assert _edit._describe_iteration(it) == (
        "iteration 2: 230 frames tracked, 3 rejected at 41 frames/s, 2 flagged to review")
    assert _edit._describe_result(None) == "ok"


# ------------------------------------------------------------------ the lazy video and the reader


def test_video_frames_decode_on_demand_exactly(tmp_path):
    from facedisk.annotate import VideoFrames

    path, _ = make_session(tmp_path)
    with Session.open(path, "r") as s:
        src = s.source()
    v = VideoFrames(src, cache=4)
    with pytest.raises(ValueError, match=r"source: expected a capture.FrameSource \(capture.open_source\(path\) opens "
                                         r"one\), got str"):
        VideoFrames("clip.mp4")  # (was an AttributeError on 'size')
    with pytest.raises(ValueError, match="cache: expected a number of frames >= 1, got -1"):
        VideoFrames(src, cache=-1)
    w, h = SIZE
    assert v.shape == (N_FRAMES, h, w, 3) and v.dtype == np.uint8 and v.ndim == 4
    assert v.decoded == 0
    f7 = v[7]
    assert v.decoded == 1
    assert_array_equal(f7, frame_image(7)[..., ::-1])  # RGB
    assert_array_equal(v[7, 14, 7], [255, 255, 255])  # the planted pixel, by a tuple index
    assert v.decoded == 1  # cached
    assert_array_equal(v[-1], frame_image(N_FRAMES - 1)[..., ::-1])
    stack = v[2:5]
    assert stack.shape == (3, h, w, 3)
    assert_array_equal(stack[:, 0, 0, 0], [20, 30, 40])
    with pytest.raises(IndexError):
        v[N_FRAMES]
    with pytest.raises(TypeError, match="whole video"):
        np.asarray(v)
    v.max_frames = 3
    with pytest.raises(ValueError, match="refusing to decode 4 frames"):
        v[0:4]
    assert v.decoded <= 6  # never the whole video
    src.close()


def test_reader_accepts_sessions_only(tmp_path):
    import h5py

    from facedisk.annotate._reader import get_reader

    path, shapes = make_session(tmp_path)
    foreign = tmp_path / "other.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    (tmp_path / "text.h5").write_text("not hdf5")
    assert get_reader(str(foreign)) is None
    assert get_reader(str(tmp_path / "text.h5")) is None
    assert get_reader(str(tmp_path / "missing.h5")) is None
    assert get_reader(str(tmp_path / "frames" / "frame_000.png")) is None
    assert get_reader([str(path), str(path)]) is None
    reader = get_reader(str(path))
    assert callable(reader)
    layers = reader(str(path))
    kinds = [kind for _, _, kind in layers]
    assert kinds == ["image", "vectors", "points"]
    img, ikw, _ = layers[0]
    assert img.shape == (N_FRAMES, SIZE[1], SIZE[0], 3) and ikw["rgb"] and img.decoded == 0
    pts, pkw, _ = layers[2]
    n_lm = int(np.isfinite(shapes[..., 0]).sum())
    assert pts.shape == (n_lm, 3)
    back = _layers.points_to_landmarks(
        pts, pkw["features"]["frame"], pkw["features"]["point"], n_frames=N_FRAMES, n_points=68
    )
    assert_allclose(back, shapes, atol=1e-4, equal_nan=True)
    assert pkw["metadata"]["facedisk_session"] == str(path)
    assert pkw["face_color"].shape == (n_lm, 4)
    vec = layers[1][0]
    assert vec.shape[1:] == (2, 3) and np.all(vec[:, 0, 0] == 0)


# npe2 0.10 declares pydantic fields with extra keywords (pydantic 2.14 deprecates them).
@pytest.mark.filterwarnings("ignore:Using extra keyword arguments on `Field` is deprecated:DeprecationWarning")
def test_manifest_declares_reader_and_widget():
    npe2 = pytest.importorskip("npe2")
    from pathlib import Path

    from facedisk.annotate import _reader

    pm = npe2.PluginManifest.from_file(str(Path(_reader.__file__).with_name("napari.yaml")))
    assert pm.name == "facedisk"
    assert [r.command for r in pm.contributions.readers] == ["facedisk.read_session"]
    assert pm.contributions.readers[0].filename_patterns == ["*.h5", "*.hdf5"]
    assert [w.command for w in pm.contributions.widgets] == ["facedisk.annotate_widget"]
    cmds = {c.id: c.python_name for c in pm.contributions.commands}
    assert cmds["facedisk.read_session"] == "facedisk.annotate._reader:get_reader"
    assert cmds["facedisk.annotate_widget"] == "facedisk.annotate._widget:AnnotateWidget"


# ------------------------------------------------------------------ CLI


def test_help_does_not_import_qt_or_napari():
    code = (
        "import sys, contextlib, io\n"
        "from facedisk.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "    try:\n"
        "        main(['annotate', '--help'])\n"
        "    except SystemExit:\n"
        "        pass\n"
        "bad = [m for m in ('napari', 'qtpy', 'PyQt6', 'magicgui') if m in sys.modules]\n"
        "print('HELP' if 'SESSION' in out.getvalue().upper() else 'NOHELP', bad)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "HELP []"


def test_cli_annotate_bad_files(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    from facedisk.cli import main

    assert main(["annotate", str(tmp_path / "missing.h5")]) == 2
    assert "missing.h5: no such session file" in capsys.readouterr().err
    (tmp_path / "junk.h5").write_bytes(b"\x89HDF junk")
    assert main(["annotate", str(tmp_path / "junk.h5")]) == 2
    assert "not a facedisk session" in capsys.readouterr().err
    path, _ = make_session(tmp_path / "s")
    with Session.open(path, "r+"):  # another process (here: this one) is writing it
        assert main(["annotate", str(path)]) == 2
    assert "open for writing in another process" in capsys.readouterr().err


# ------------------------------------------------------------------ headless modules, no import circle

_GUI_MODULES = ("napari", "qtpy", "PyQt5", "PyQt6", "PySide2", "PySide6", "vispy", "magicgui")
_QT_BLOCKER = (
    "import sys\n"
    "class _Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    f"        if name.split('.')[0] in {_GUI_MODULES!r}:\n"
    "            raise ImportError('blocked in test: ' + name)\n"
    "sys.meta_path.insert(0, _Block())\n"
)


def test_layers_edit_reader_and_viewer_import_without_qt(tmp_path):
    """The Qt-free modules import (and build a session's layers) with napari and Qt blocked."""
    path, _ = make_session(tmp_path)
    code = _QT_BLOCKER + (
        "import facedisk.annotate._layers as L, facedisk.annotate._edit, facedisk.annotate._reader\n"
        "import facedisk.annotate._viewer, facedisk.annotate._disk_viewer, facedisk.annotate._disk_logic\n"
        f"kinds = [k for _, _, k in L.session_layer_data({str(path)!r})]\n"
        "assert 'facedisk.annotate._widget' not in sys.modules\n"
        "print(kinds)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['image', 'vectors', 'points']"


def _imported_modules(name: str) -> set:
    """The sibling modules ``annotate/<name>.py`` imports, anywhere in it (``from ._x import ...``)."""
    import ast
    from pathlib import Path

    from facedisk import annotate

    tree = ast.parse((Path(annotate.__file__).with_name(f"{name}.py")).read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            out |= {node.module} if node.module else {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("facedisk.annotate."):
            out.add(node.module.rsplit(".", 1)[1])
    return out


def test_viewer_and_widget_depend_on_layers_not_on_each_other():
    assert "_viewer" not in _imported_modules("_widget")
    assert {"_layers", "_edit"} <= _imported_modules("_widget")
    assert "_layers" in _imported_modules("_viewer")
    assert not {"_viewer", "_widget", "_edit"} & _imported_modules("_layers")
    assert not {"_viewer", "_widget", "_layers"} & _imported_modules("_edit") - {"track_session", "suggest_frames"}

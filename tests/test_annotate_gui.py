"""The napari workstation on a planted session: layers, slider sync, edits through the Points
layer, navigation, the mean shape, retrain-and-track in a worker. Needs napari, Qt and a display
(pytest-xvfb starts Xvfb); skips otherwise."""

from __future__ import annotations

import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from _gui import GUI_MARKS, process_events

from _annotate_helpers import N_FRAMES, SIZE, base_shape, make_session

pytestmark = GUI_MARKS


@pytest.fixture
def workstation(qt_display, tmp_path):
    """``(viewer, widget, path, shapes, asked)`` on the planted session; closed afterwards."""
    from facedisk.annotate import open_workstation

    path, shapes = make_session(tmp_path)
    asked = []
    answers = []

    def confirm(msg):
        asked.append(msg)
        return answers.pop(0) if answers else False

    viewer, widget = open_workstation(path, show=False, user="carol", confirm=confirm)
    widget._answers = answers
    try:
        yield viewer, widget, path, shapes, asked
    finally:
        widget.close_session()
        viewer.close()



def _session_state(path):
    from facedisk.capture import Session

    with Session.open(path, "r") as s:
        return np.array(s.landmarks, np.float64), np.array(s.status).astype(int), s.review_reasons, list(s.set_by)


def test_layers_slider_and_lazy_video(workstation):
    viewer, widget, path, shapes, _ = workstation
    names = [layer.name for layer in viewer.layers]
    assert names == ["video", "edges", "landmarks"]
    assert viewer.layers.selection.active.name == "landmarks" and str(viewer.layers["landmarks"].mode) == "select"
    video = viewer.layers["video"].data
    assert video.shape == (N_FRAMES, SIZE[1], SIZE[0], 3)
    pts = viewer.layers["landmarks"]
    assert len(pts.data) == int(np.isfinite(shapes[..., 0]).sum())
    assert viewer.dims.nsteps[0] == N_FRAMES
    widget.set_frame(6)
    process_events()
    assert widget.slider.value() == 6 and "6 / 11" in widget.frame_label.text()
    assert "tracked" in widget.info.text() and "0.60" in widget.info.text()
    widget.slider.setValue(4)  # the slider drives the viewer too
    assert viewer.dims.current_step[0] == 4
    assert "manual" in widget.info.text()
    edges = viewer.layers["edges"].data
    assert len(edges) > 60 and np.all(edges[:, 0, 0] == 4)  # the shown frame's edges
    assert video.decoded <= 4  # frames shown, not the whole video
    rows = pts.features["frame"].to_numpy() == 4
    assert_allclose(pts.data[rows][:, 1:], shapes[4][:, ::-1], atol=1e-4)  # (y, x) rows
    from facedisk.capture import Session

    with pytest.raises(OSError, match="open for writing"):
        Session.open(path, "r+")  # the workstation holds the session
    viewer.close()  # closing the window releases it
    Session.open(path, "r+").close()
    assert not widget.accept_btn.isEnabled()


def test_drag_edit_is_saved_corrected_and_undone(workstation):
    viewer, widget, path, shapes, asked = workstation
    pts = viewer.layers["landmarks"]
    widget.set_frame(2)
    frames = pts.features["frame"].to_numpy()
    row = int(np.flatnonzero(frames == 2)[30])
    point = int(pts.features["point"].to_numpy()[row])
    data = pts.data.copy()
    data[row, 1:] += [3.0, -2.0]  # (dy, dx): the user drags point 30 of frame 2
    pts.data = data  # one 'changed' event for every row: only frame 2 moved
    lm, st, reasons, by = _session_state(path)
    assert st[2] == 3 and by[2] == "user:carol"  # CORRECTED
    assert_allclose(lm[2, point], shapes[2, point] + [-2.0, 3.0], atol=1e-4)  # back to (x, y)
    assert 2 not in reasons
    assert st[0] == 1 and by[0] == "user:alice" and not asked  # manual frames untouched, nobody asked
    assert "corrected" in widget.message.text()
    assert widget.undo_btn.isEnabled()
    widget.undo_btn.click()
    lm, st, reasons, _ = _session_state(path)
    assert st[2] == 2 and reasons.get(2) == "tracker: jump"
    assert_allclose(lm[2], shapes[2], atol=1e-4)
    rows = pts.features["frame"].to_numpy() == 2
    assert_allclose(pts.data[rows][:, 1:], shapes[2][:, ::-1], atol=1e-4)  # the layer follows


def test_manual_frame_asks_before_replacing(workstation):
    viewer, widget, path, shapes, asked = workstation
    pts = viewer.layers["landmarks"]
    widget.set_frame(0)
    frames = pts.features["frame"].to_numpy()
    row = int(np.flatnonzero(frames == 0)[5])
    data = pts.data.copy()
    data[row, 2] += 4.0
    pts.data = data  # answer: no
    assert len(asked) == 1 and "frame 0 has manual landmarks set by user:alice" in asked[0]
    lm, st, _, by = _session_state(path)
    assert_allclose(lm[0], shapes[0], atol=1e-4) and by[0] == "user:alice"
    assert_allclose(pts.data[row], data[row] - [0, 0, 4.0], atol=1e-6)  # the layer was reverted
    widget._answers.append(True)
    data = pts.data.copy()
    data[row, 2] += 4.0
    pts.data = data  # answer: yes
    lm, st, _, by = _session_state(path)
    assert st[0] == 1 and by[0] == "user:carol"
    p = int(pts.features["point"].to_numpy()[row])
    assert_allclose(lm[0, p, 0], shapes[0, p, 0] + 4.0, atol=1e-4)


def test_navigation_accept_and_mean_shape(workstation):
    viewer, widget, path, shapes, _ = workstation
    widget.set_frame(0)
    widget.kind.setCurrentIndex(widget.kind.findData("flagged"))
    widget.next_btn.click()
    assert widget.frame == 2
    widget.next_btn.click()
    assert widget.frame == 5
    widget.accept_btn.click()  # tracked 5 -> corrected, no longer flagged
    widget.next_btn.click()
    assert widget.frame == 2  # wrapped: 5 is done
    widget.kind.setCurrentIndex(widget.kind.findData("low_confidence"))
    widget.threshold.setValue(0.35)
    widget.prev_btn.click()
    assert widget.frame == 1  # tracked frames 1, 2, 3 have confidence < 0.35; before 2: 1
    widget.kind.setCurrentIndex(widget.kind.findData("unannotated"))
    widget.next_btn.click()
    assert widget.frame == 7
    widget.mean_btn.click()
    pts = viewer.layers["landmarks"]
    rows = pts.features["frame"].to_numpy() == 7
    assert rows.sum() == 68
    placed = pts.data[rows][:, :0:-1]  # (x, y)
    assert_allclose(placed, shapes[6], atol=1e-3)  # the mean, on the nearest frame's face
    _, st, _, _ = _session_state(path)
    assert st[7] == 0  # nothing written until the user accepts or drags
    widget.accept_btn.click()
    lm, st, reasons, by = _session_state(path)
    assert st[7] == 1 and by[7] == "user:carol" and st[5] == 3 and 5 not in reasons
    assert_allclose(lm[7], placed, atol=1e-4)
    n = len(pts.data)
    pts.add([7, 10.0, 10.0])  # single points are refused: the layer is redrawn from the session
    assert len(pts.data) == n


def test_retrain_and_track_runs_in_a_worker(workstation, monkeypatch):
    from facedisk import annotate
    from facedisk.capture import Session, Status

    viewer, widget, path, shapes, _ = workstation
    calls = []

    def fake_track(session_path, **kwargs):
        calls.append(session_path)
        with Session.open(session_path, "r+") as s:  # the widget released the file
            todo = np.flatnonzero(np.asarray(s.status) == Status.NONE)
            s.set_landmarks(todo, np.repeat(base_shape()[None], len(todo), 0), status=Status.TRACKED,
                            source="tracker:fake", confidence=np.full(len(todo), 0.9, np.float32))
        return "tracked %d frames" % len(todo)

    monkeypatch.setattr(annotate, "track_session", fake_track)
    worker = widget.retrain_and_track()
    assert not widget.track_btn.isEnabled()
    t0 = time.time()
    while widget._worker is not None and time.time() - t0 < 20:
        process_events()
        time.sleep(0.01)
    assert calls == [path]
    assert widget.track_btn.isEnabled() and "tracked 5 frames" in widget.message.text()
    assert len(viewer.layers["landmarks"].data) == N_FRAMES * 68
    assert np.all(widget.controller.status != 0)
    del worker


def test_shortcuts_save_and_suggest(workstation, monkeypatch):
    from facedisk import annotate
    from napari.utils.key_bindings import coerce_keybinding

    viewer, widget, path, shapes, _ = workstation
    keys = viewer.keymap
    widget.kind.setCurrentIndex(widget.kind.findData("flagged"))
    widget.set_frame(0)
    keys[coerce_keybinding("Shift-N")](viewer)
    assert widget.frame == 2
    keys[coerce_keybinding("Shift-A")](viewer)  # accept
    assert widget.controller.status[2] == 3
    keys[coerce_keybinding("Shift-U")](viewer)  # undo
    assert widget.controller.status[2] == 2
    keys[coerce_keybinding("Shift-B")](viewer)  # previous flagged: wraps to 5
    assert widget.frame == 5
    widget.save_btn.click()
    journal = path.with_name(path.name + ".journal")
    assert journal.stat().st_size < 100  # folded into the .h5
    assert "saved" in widget.message.text()

    monkeypatch.setattr(annotate, "suggest_frames", lambda session, n=20: np.array([0, 3, 8]))
    widget.suggest_btn.click()
    t0 = time.time()
    while widget._worker is not None and time.time() - t0 < 20:
        process_events()
        time.sleep(0.01)
    _, _, reasons, _ = _session_state(path)
    assert reasons.get(3) == "suggest: annotate" and reasons.get(8) == "suggest: annotate"
    assert 0 not in reasons  # manual frames are not suggested again
    assert "2 frames suggested" in widget.message.text()
    assert widget.go_next(kind="flagged") == 8  # from 5: the next flagged frame


def test_edits_are_refused_while_tracking(workstation, monkeypatch):
    import threading

    from facedisk import annotate

    viewer, widget, path, shapes, _ = workstation
    release = threading.Event()
    monkeypatch.setattr(annotate, "track_session", lambda p, **kw: release.wait(20) and None)
    widget.retrain_and_track()
    pts = viewer.layers["landmarks"]
    data = pts.data.copy()
    row = int(np.flatnonzero(pts.features["frame"].to_numpy() == 3)[0])
    data[row, 1] += 5.0
    pts.data = data
    assert "busy" in widget.message.text()
    assert_allclose(pts.data[row, 1], data[row, 1] - 5.0)  # reverted
    release.set()
    t0 = time.time()
    while widget._worker is not None and time.time() - t0 < 20:
        process_events()
        time.sleep(0.01)
    lm, st, _, _ = _session_state(path)
    assert_allclose(lm[3], shapes[3], atol=1e-4) and st[3] == 2
    assert widget.accept_btn.isEnabled()


@pytest.mark.slow  # two shown windows: about 5-10 s
def test_cli_screenshot(qt_display, tmp_path, capsys):
    from facedisk.cli import main
    from facedisk.capture import Session

    path, _ = make_session(tmp_path)
    out = tmp_path / "shot.png"
    assert main(["annotate", str(path), "--frame", "4", "--screenshot", str(out)]) == 0
    assert out.stat().st_size > 10_000
    from skimage.io import imread

    img = imread(out)
    assert img.ndim == 3 and img.shape[1] >= 1000  # the whole window, dock included
    Session.open(path, "r+").close()  # released
    assert main(["annotate", str(path), "--frame", "99", "--screenshot", str(out)]) == 2
    assert "--frame" in capsys.readouterr().err


def test_napari_finds_the_reader_and_the_widget(qt_display, tmp_path):
    import h5py
    import napari

    path, shapes = make_session(tmp_path)
    foreign = tmp_path / "other.h5"
    with h5py.File(foreign, "w") as f:
        f["a"] = np.arange(3)
    viewer = napari.Viewer(show=False)
    widget = None
    try:
        viewer.open(str(path), plugin="facedisk")
        assert [layer.name for layer in viewer.layers] == ["video", "edges", "landmarks"]
        _, widget = viewer.window.add_plugin_dock_widget("facedisk", "facedisk annotation")
        assert widget.controller is not None and widget.session_path == path
        assert "2 manual, 5 tracked" in widget.summary.text()
        with pytest.raises(ValueError, match="refused"):
            viewer.open(str(foreign), plugin="facedisk")
    finally:
        if widget is not None:
            widget.close_session()
        viewer.close()


def _wait(widget, timeout=120):
    t0 = time.time()
    while widget._worker is not None and time.time() - t0 < timeout:
        process_events()
        time.sleep(0.02)
    assert widget._worker is None, "the worker did not finish"


@pytest.mark.slow  # the real tracker, twice, on 240 frames of the sample actor: about 10-20 s
def test_correct_retrain_and_track_on_the_sample_actor(qt_display, sample_dir, tmp_path):
    """The loop of the brief: annotate a few frames, track, correct the worst flagged frame,
    retrain and track again; the correction is kept and becomes training data."""
    import cv2

    from facedisk.annotate import open_workstation
    from facedisk.capture import Session, Status

    truth = np.load(sample_dir / "sample_actor_truth.npz", allow_pickle=False)["landmarks"]
    n = 240
    cap = cv2.VideoCapture(str(sample_dir / "sample_actor.mp4"))
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    clip = tmp_path / "clip.avi"
    out = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
    for _ in range(n):
        ok, img = cap.read()
        assert ok
        out.write(img)
    out.release()
    cap.release()
    path = tmp_path / "clip.h5"
    anchors = [0, 80, 160, 239]
    with Session.create(path, video=clip, scheme="ibug68") as s:
        s.set_landmarks(anchors, truth[anchors], status=Status.MANUAL, source="user:test")
    viewer, widget = open_workstation(path, show=False, user="carol", confirm=lambda m: False)
    try:
        widget.track_btn.click()
        _wait(widget)
        c = widget.controller
        assert "iteration 1" in widget.message.text(), widget.message.text()
        tracked = np.flatnonzero(c.status == Status.TRACKED)
        assert len(tracked) == n - len(anchors)
        err = np.linalg.norm(c.landmarks[tracked] - truth[tracked], axis=-1).mean(axis=1)
        assert np.median(err) < 3.0  # pixels, on a 320 px face video
        flagged = np.flatnonzero(c.review & (c.status == Status.TRACKED))
        assert flagged.size
        k = int(flagged[np.argmax(err[np.searchsorted(tracked, flagged)])])
        widget.set_frame(k)
        pts = viewer.layers["landmarks"]
        data = pts.data.copy()
        rows = np.flatnonzero(pts.features["frame"].to_numpy() == k)
        p = pts.features["point"].to_numpy()[rows]
        data[rows, 1] = truth[k, p, 1]
        data[rows, 2] = truth[k, p, 0]
        pts.data = data  # the user drags the frame's points onto the face
        assert c.status[k] == Status.CORRECTED
        widget.track_btn.click()
        _wait(widget)
        assert "iteration 2" in widget.message.text(), widget.message.text()
        assert widget.controller.status[k] == Status.CORRECTED
        assert_allclose(widget.controller.landmarks[k], truth[k], atol=1e-3)  # kept exactly
    finally:
        widget.close_session()
        viewer.close()
    with Session.open(path, "r") as s:
        its = s.iterations
        assert len(its) == 2 and k in its[1]["annotated_frames"] and k not in its[0]["annotated_frames"]
        assert s.set_by[k] == "user:carol"


def test_open_session_refuses_a_session_another_process_writes(qt_display, tmp_path):
    import napari

    from facedisk.annotate import open_session
    from facedisk.capture import Session

    path, _ = make_session(tmp_path)
    before = napari.current_viewer()
    with Session.open(path, "r+"), pytest.raises(OSError, match="open for writing"):
        open_session(path, show=False)
    assert napari.current_viewer() is before  # no window left behind

"""The workstation's "retrain and track" progress bar is determinate: the tracker's
(frames_done, frames_total) reach napari's progress bar. Needs napari, Qt and a display."""

from __future__ import annotations

import time

from _annotate_helpers import make_session

from _gui import GUI_MARKS, process_events

pytestmark = GUI_MARKS


def test_retrain_and_track_progress_is_determinate(qt_display, tmp_path, monkeypatch):
    from facedisk import annotate

    path, _ = make_session(tmp_path)
    seen = []

    def fake_track(session_path, *, progress_callback=None, **kwargs):
        for done in (0, 40, 80, 100):
            progress_callback(done, 100)
            time.sleep(0.02)
        return "tracked 100 frames"

    monkeypatch.setattr(annotate, "track_session", fake_track)
    viewer, widget = annotate.open_workstation(path, show=False, user="carol", confirm=lambda m: False)
    try:
        widget.retrain_and_track()
        relay = widget.track_progress
        bar = relay.bar
        bar.events.value.connect(lambda e: seen.append((bar.n, bar.total)))
        t0 = time.time()
        while widget._worker is not None and time.time() - t0 < 20:
            process_events()
            time.sleep(0.01)
        process_events()
        assert (relay.done, relay.total) == (100, 100)
        assert seen and seen[-1] == (100, 100) and all(t == 100 for _, t in seen)
        assert [n for n, _ in seen] == sorted(n for n, _ in seen)
        assert relay.bar is None  # closed when the worker finished
    finally:
        widget.close_session()
        viewer.close()

"""The interactive control disk in napari on a tiny built bundle: layers, clicks and drags move the
point and the face, the panel's read-out, waypoints, play, export, the CLI screenshot. Needs napari,
Qt and a display (pytest-xvfb starts Xvfb); skips otherwise."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from _gui import GUI_MARKS, process_events

pytestmark = GUI_MARKS


@pytest.fixture
def disk_view(qt_display, drawn_bundle):
    from facedisk.annotate import open_disk

    viewer, widget = open_disk(drawn_bundle, show=False)
    try:
        yield viewer, widget
    finally:
        widget.stop()
        viewer.close()



class _Event:
    """What napari's drag callbacks read: ``type`` and ``position`` (canvas (row, col))."""

    def __init__(self, position):
        self.type = "mouse_press"
        self.position = tuple(position)


def test_layers_and_panel(disk_view, drawn_bundle):
    from facedisk.model import load_bundle

    viewer, widget = disk_view
    names = [layer.name for layer in viewer.layers]
    assert names == ["disk", "path", "waypoints", "point", "face"]
    b = load_bundle(drawn_bundle)
    S = widget.geometry.size
    assert viewer.layers["disk"].data.shape == (S, S, 3)
    assert viewer.layers["face"].translate[1] >= S  # beside the disk
    assert_allclose(viewer.layers["point"].data, [[widget.geometry.centre] * 2])
    assert "x = +0.000" in widget.readout.text()
    # a planted point on the ray of direction 1: the read-out names it, the face is the bundle's
    a = b.disk.angles[1]
    widget.set_point([0.7 * np.cos(a), 0.7 * np.sin(a)])
    process_events()
    assert "nearest direction: <b>1</b>" in widget.readout.text()
    assert "radius 0.700" in widget.readout.text()
    want = b.synthesize(np.round(widget.xy, 2), size=widget.face_size)[0][..., ::-1]
    assert_allclose(viewer.layers["face"].data, want)


def test_click_and_drag_move_the_point_and_face(disk_view):
    viewer, widget = disk_view
    g = widget.geometry
    face0 = viewer.layers["face"].data.copy()
    ev = _Event(g.to_canvas([0.5, -0.25]))
    gen = widget.on_mouse_drag(viewer, ev)
    next(gen)  # press
    assert_allclose(widget.xy, [0.5, -0.25], atol=1e-9)
    assert_allclose(viewer.layers["point"].data[0], g.to_canvas([0.5, -0.25]))
    assert not np.array_equal(viewer.layers["face"].data, face0)
    misses = widget.cache.misses
    for x in np.linspace(0.5, 0.2, 8):  # drag, then back over the same points: the cache answers
        ev.type, ev.position = "mouse_move", tuple(g.to_canvas([x, -0.25]))
        next(gen)
    assert_allclose(widget.xy, [0.2, -0.25], atol=1e-9)
    hits = widget.cache.hits
    for x in np.linspace(0.2, 0.5, 8):
        ev.position = tuple(g.to_canvas([x, -0.25]))
        next(gen)
    assert widget.cache.hits >= hits + 8 and widget.cache.misses > misses
    ev.type = "mouse_release"
    with pytest.raises(StopIteration):
        next(gen)
    # outside the rim: onto it
    gen = widget.on_mouse_drag(viewer, _Event(g.to_canvas([0.0, 1.6])))
    next(gen)
    assert_allclose(widget.xy, [0.0, 1.0], atol=1e-9)
    # on the face: ignored
    before = widget.xy.copy()
    gen = widget.on_mouse_drag(viewer, _Event((10.0, g.size + 100.0)))
    assert list(gen) == []
    assert_allclose(widget.xy, before)


def test_waypoints_play_and_export(disk_view, tmp_path):
    import cv2

    viewer, widget = disk_view
    assert not widget.play()  # no path yet
    for p in ([0, 0], [0.6, 0.0], [0.0, 0.6]):
        widget.set_point(p)
        widget.add_waypoint()
    assert len(viewer.layers["waypoints"].data) == 3 and len(viewer.layers["path"].data) == 1
    widget.speed.setValue(2.5)  # 0.1 radii a frame: a short path
    n = len(widget.path_xy)
    assert n == int(np.ceil((0.6 + 0.6 * np.sqrt(2)) / 0.1)) + 1
    assert widget.play() and widget.timer.isActive()
    t0 = time.time()
    while widget.timer.isActive() and time.time() - t0 < 10:
        process_events()
        time.sleep(0.01)
    assert not widget.timer.isActive()
    assert_allclose(widget.xy, [0.0, 0.6], atol=1e-9)  # at the path's end
    out = widget.export(tmp_path / "path.mp4", size=(64, 64))
    cap = cv2.VideoCapture(str(out))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert frames == n
    gif = widget.export(tmp_path / "path.gif", size=(32, 32))
    assert gif.stat().st_size > 0
    widget.clear_path()
    assert len(viewer.layers["waypoints"].data) == 0 and len(viewer.layers["path"].data) == 0
    with pytest.raises(ValueError, match="waypoints"):
        widget.export(tmp_path / "none.mp4")


def test_cli_screenshot(qt_display, drawn_bundle, tmp_path):
    out = tmp_path / "shot.png"
    env = dict(os.environ, QT_QPA_PLATFORM=os.environ.get("QT_QPA_PLATFORM", "xcb"))
    r = subprocess.run([sys.executable, "-m", "facedisk", "disk", str(drawn_bundle), "--at", "0.5,0.3",
                        "--path", "0,0;0.5,0.3", "--screenshot", str(out)], capture_output=True, text=True,
                       timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    import cv2

    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 300 and img.std() > 10
    r = subprocess.run([sys.executable, "-m", "facedisk", "disk", str(tmp_path / "missing.h5")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no such bundle file" in r.stderr

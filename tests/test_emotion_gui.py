"""Naming directions in ``facedisk disk`` (issue 17): a click on a direction's face opens the label menu,
a chosen name is saved in the bundle and the disk redraws its sectors. Needs napari, Qt and a display."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose

from _gui import GUI_MARKS, process_events

pytestmark = GUI_MARKS


class _Event:
    def __init__(self, position):
        self.type = "mouse_press"
        self.position = tuple(position)


@pytest.fixture
def labelled_view(qt_display, drawn_bundle, tmp_path):
    from facedisk.annotate import open_disk

    path = tmp_path / "b.h5"
    shutil.copy(drawn_bundle, path)
    viewer, widget = open_disk(path, show=False)
    try:
        yield viewer, widget, path
    finally:
        widget.stop()
        viewer.close()


def test_click_a_face_name_it_and_see_the_sector(labelled_view, monkeypatch):
    from facedisk.annotate._disk_logic import thumbnail_centres
    from facedisk.annotate._disk_viewer import THUMB
    from facedisk.model import load_bundle

    viewer, widget, path = labelled_view
    assert "emotion: no labels" in widget.readout.text()
    asked = []
    monkeypatch.setattr(widget, "_label_menu", asked.append)
    k = 2
    centre = thumbnail_centres(widget.geometry, widget.angles, thumb=THUMB)[k]
    gen = widget.on_mouse_drag(viewer, _Event(centre))
    assert list(gen) == []  # the click names; it does not start a drag
    assert asked == [k]
    assert_allclose(widget.xy, [np.cos(widget.angles[k]), np.sin(widget.angles[k])], atol=1e-9)  # at its extreme
    before = viewer.layers["disk"].data.copy()
    widget.label_direction(k, "surprise")
    process_events()
    assert load_bundle(path).labels.directions[k].name == "surprise"
    assert not np.array_equal(viewer.layers["disk"].data, before)  # the sector is drawn
    assert "emotion: <b>surprise</b> 1.00" in widget.readout.text()
    widget.label_direction(k, None)
    assert load_bundle(path).labels is None or not load_bundle(path).labels.directions
    assert "emotion: no labels" in widget.readout.text()
    with pytest.raises(ValueError, match="free text"):
        widget.label_direction(k, "smirk")

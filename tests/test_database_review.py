"""Reviewing a database (annotate/_db_logic.py Qt-free, the napari panel) and the annotation panel's occluded mark."""

from __future__ import annotations

import numpy as np
import pytest

from _annotate_helpers import make_session
from _database_data import make_dev_case
from _gui import GUI_MARKS, process_events


@pytest.fixture(scope="module")
def db_path(tmp_path_factory, sample_dir):
    from facedisk.capture import Database

    case = make_dev_case(tmp_path_factory.mktemp("review"))
    return Database.create(case["paths"]["session"].with_name("db.h5"), [case["paths"]["session"]],
                           progress=False).path


def test_review_walks_a_reason_and_a_decision_is_saved(db_path):
    from facedisk.annotate import DatabaseReview
    from facedisk.capture import Database

    review = DatabaseReview(Database.open(db_path))
    counts = dict(review.filters())
    assert counts["excluded"] + counts["included"] == counts["all"] == 900
    n = review.set_filter("occlusion")
    assert n == counts["occlusion"] > 0
    rows = [review.row]
    for _ in range(3):
        rows.append(review.step(1))
    assert rows == sorted(set(rows)) and all("occlusion" in review.info(r)["reasons"] for r in rows)
    assert review.step(-10) == rows[0]  # clamped at the start
    info = review.info()
    assert info["gates"]["occlusion"]["failed"] and info["gates"]["occlusion"]["value"] > 0
    assert "EXCLUDED: " in review.text() and "occlusion" in review.text()
    frame = info["frame"]
    img = review.image()
    assert img.shape == (320, 320, 3) and review.landmarks().shape == (68, 2)
    review.decide(True)
    review.close()
    again = Database.open(db_path)
    r = again.rows_of([frame])[0]
    assert again.arrays["included"][r] and again.arrays["override"][r] == 1
    review = DatabaseReview(again)
    review.set_filter("all")
    review.go(r)
    review.decide(None)  # back to the gates
    assert not Database.open(db_path).arrays["included"][r]
    with pytest.raises(ValueError, match="filter: expected one of"):
        review.set_filter("hair")


def test_controller_marks_a_frame_occluded_in_the_session(tmp_path):
    from facedisk.annotate import EditController
    from facedisk.capture import Session

    path, _ = make_session(tmp_path)
    with Session.open(path, "r+") as s:
        c = EditController(s, user="bob")
        assert c.toggle_occluded(3) is True
        assert "marked occluded" in c.frame_info(3)
    with Session.open(path, "r+") as s:
        assert np.flatnonzero(s.occluded).tolist() == [3]
        c = EditController(s, user="bob")
        assert c.toggle_occluded(3) is False
    with Session.open(path) as s:
        assert not s.occluded.any()


def _gui(test):
    for mark in GUI_MARKS:
        test = mark(test)
    return test


@_gui
@pytest.mark.usefixtures("qt_display")
def test_napari_review_panel_walks_and_excludes(db_path):
    from facedisk.annotate import open_database
    from facedisk.annotate._db_widget import FRAME_LAYER, POINTS_LAYER
    from facedisk.capture import Database

    viewer, widget = open_database(db_path, show=False, filter="included")
    try:
        process_events()
        first = widget.review.info()["frame"]
        assert viewer.layers[FRAME_LAYER].data.shape == (320, 320, 3)
        assert len(viewer.layers[POINTS_LAYER].data) == 68
        widget.step(1)
        assert widget.review.info()["frame"] > first
        frame = widget.review.info()["frame"]
        widget.decide(False)
        assert "EXCLUDED: manual" in widget.readout.text()
    finally:
        widget.review.close()
        viewer.close()
    db = Database.open(db_path)
    assert db.reasons()[db.rows_of([frame])[0]] == ["manual"]

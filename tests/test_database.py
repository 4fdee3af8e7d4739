"""The curated database (capture/_database.py), its commands (cli/_db.py) and the build from it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from _database_data import make_dev_case

from facedisk.cli import main


@pytest.fixture(scope="module")
def case(tmp_path_factory, sample_dir):
    return make_dev_case(tmp_path_factory.mktemp("dbcase"))


@pytest.fixture()
def db_path(case, tmp_path):
    """A fresh database over a copy of the dev session (tests change the session)."""
    from facedisk.capture import Database

    src = case["paths"]["session"]
    for p in src.parent.iterdir():
        if p.name.startswith("occluded_actor"):
            shutil.copy(p, tmp_path / p.name)
    db = Database.create(tmp_path / "db.h5", [tmp_path / src.name], progress=False)
    return db.path


def test_round_trip_keeps_every_array_and_decision(db_path):
    from facedisk.capture import Database
    from facedisk.model import GATES

    a = Database.open(db_path)
    b = Database.open(db_path)
    b.save()
    c = Database.open(db_path)
    for k in ("session", "frame", "landmarks", "status", "confidence", "features", "included", "clamped"):
        assert_array_equal(a.arrays[k], c.arrays[k])
    for g in GATES:
        assert_array_equal(a.failed[g], c.failed[g])
    assert a.arrays["set_by"] == c.arrays["set_by"]
    assert a.options == c.options
    assert "user:dev" in a.arrays["set_by"] and "tracker:dev" in a.arrays["set_by"]


def test_show_json_has_the_issue_shape(db_path, capsys):
    from facedisk.model import REASONS

    assert main(["db", "show", str(db_path), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert len(s["frames"]) == 900
    f = s["frames"][0]
    assert set(f) == {"session", "frame", "included", "reasons"}
    assert all(set(fr["reasons"]) <= set(REASONS) for fr in s["frames"])
    assert all(fr["included"] == (not fr["reasons"]) for fr in s["frames"])
    names = [g["name"] for g in s["gates"]]
    assert {"status", "confidence", "outside", "occlusion", "blur", "pose", "duplicate", "manual"} <= set(names)
    assert all({"name", "threshold", "count"} <= set(g) for g in s["gates"])


def test_overrides_win_and_survive_a_refresh_after_the_session_changed(db_path, capsys):
    from facedisk.capture import Database, DatabaseChanged, Session, Status

    db = Database.open(db_path)
    out_by_gate = int(np.flatnonzero(~db.arrays["included"])[0])
    assert main(["db", "exclude", str(db_path), "--frames", "10-12"]) == 0
    assert main(["db", "include", str(db_path), "--frames", str(out_by_gate)]) == 0
    session = db.sessions[0]["path"]
    with Session.open(session, mode="r+") as s:  # a person edits the session under the database
        s.set_status([500, 502], Status.REJECTED, source="user:test")
    with pytest.raises(DatabaseChanged, match="changed since it was made.*facedisk db refresh"):
        Database.open(db_path)
    assert main(["db", "show", str(db_path)]) == 2
    assert "db refresh" in capsys.readouterr().err
    assert main(["db", "refresh", str(db_path)]) == 0
    db = Database.open(db_path)
    rows = db.rows_of([10, 11, 12, out_by_gate, 500, 502])
    assert db.arrays["included"][rows].tolist() == [False, False, False, True, False, False]
    reasons = db.reasons()
    assert reasons[rows[0]] == ["manual"] and "status" in reasons[rows[4]]


def test_a_database_measured_by_an_earlier_facedisk_is_refused_then_refreshed(db_path, capsys):
    """Twelve regions' measurements and that time's occlusion defaults: refused with the way out; the refresh
    re-measures every frame, keeps the overrides and gives the occlusion gate today's defaults."""
    from dataclasses import replace

    from facedisk.capture import Database, DatabaseChanged
    from facedisk.model import GateOptions

    db = Database.open(db_path)
    db.set_override(db.rows_of([20]), False)
    fresh = db.arrays["features"].copy()
    db.arrays["features"] = fresh[:, 27:]  # one region fewer, as before the neck region
    db.options = replace(db.options, occlusion=4.0, occlusion_low=3.0)
    db.save()
    with pytest.raises(DatabaseChanged, match="measured by an earlier facedisk.*facedisk db refresh"):
        Database.open(db_path)
    assert main(["db", "refresh", str(db_path)]) == 0
    db = Database.open(db_path)
    assert_array_equal(db.arrays["features"], fresh)
    assert (db.options.occlusion, db.options.occlusion_low) == (GateOptions.occlusion, GateOptions.occlusion_low)
    assert db.reasons()[db.rows_of([20])[0]] == ["manual"]


def test_occluded_mark_in_the_session_is_the_gate_truth(db_path):
    from facedisk.capture import Database, Session

    db = Database.open(db_path)
    clear = int(np.flatnonzero(db.arrays["included"])[5])
    with Session.open(db.sessions[0]["path"], mode="r+") as s:
        s.set_occluded([clear])
        assert s.occluded[clear] and s.occluded.sum() == 1
    db.refresh()
    r = db.rows_of([clear])[0]
    assert not db.arrays["included"][r] and "occlusion" in db.reasons()[r]


def test_bad_input_is_one_line_and_nothing_is_overwritten(db_path, tmp_path, capsys):
    assert main(["db", "exclude", str(db_path), "--frames", "5000"]) == 2
    assert "frames: expected frames below 900" in capsys.readouterr().err
    assert main(["db", "exclude", str(db_path), "--frames", "a-b"]) == 2
    other = tmp_path / "notes.h5"
    other.write_text("mine")
    assert main(["db", "create", str(other), str(db_path)]) == 2
    assert other.read_text() == "mine"
    assert main(["db", "create", str(tmp_path / "x.h5"), str(tmp_path / "missing.h5")]) == 2
    assert "no such session file" in capsys.readouterr().err


def test_build_from_a_database_takes_no_direction_from_an_occluded_frame(case, db_path, tmp_path, capsys):
    from facedisk.capture import Database

    truth = case["truth"]
    assert main(["db", "exclude", str(db_path), "--frames", "420-899"]) == 0  # a shorter build
    db = Database.open(db_path)
    included = set(db.arrays["frame"][db.arrays["included"]].tolist())
    out = tmp_path / "b.h5"
    assert main(["build", str(db_path), "--out", str(out), "--no-claim", "--size", "48"]) == 0
    capsys.readouterr()
    assert main(["inspect", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert len(s["directions"]) == s["n_directions"] and s["key_expressions"]
    for d in s["directions"] + s["key_expressions"]:
        src = d["source"]
        assert src["session"] == db.sessions[0]["path"]
        assert src["frame"] in included and not truth["flags_occlusion"][src["frame"]]


def test_build_session_clamps_a_point_just_outside_and_drops_a_face_leaving(case, tmp_path, capsys):
    from facedisk.capture import Session, Status

    truth = case["truth"]
    L = truth["landmarks"]
    frames = np.r_[0:260, np.flatnonzero(truth["flags_clamped"]), np.flatnonzero(truth["flags_outside"])]
    with Session.create(tmp_path / "s.h5", video=case["paths"]["video"]) as s:
        s.set_landmarks(frames, L[frames], status=Status.TRACKED, source="tracker:test",
                        confidence=np.full(len(frames), 0.9, np.float32))
    out = tmp_path / "b.h5"
    assert main(["build", str(tmp_path / "s.h5"), "--out", str(out), "--no-claim", "--size", "48"]) == 0
    text = capsys.readouterr().out
    assert f"{int(truth['flags_clamped'].sum())} frame(s) with points a little outside the image, clamped" in text
    assert f"{int(truth['flags_outside'].sum())} frame(s) whose face leaves the image left out" in text


def test_add_a_second_session_and_name_it_for_an_override(db_path, tmp_path, capsys):
    from facedisk.capture import Database

    first = Database.open(db_path).sessions[0]["path"]
    second = tmp_path / "again.h5"
    shutil.copy(first, second)
    assert main(["db", "add", str(db_path), str(second)]) == 0
    assert main(["db", "add", str(db_path), str(second)]) == 2  # not twice
    assert "already in the database" in capsys.readouterr().err
    assert main(["db", "exclude", str(db_path), "--frames", "5"]) == 2  # which session?
    assert "name one (--session)" in capsys.readouterr().err
    assert main(["db", "exclude", str(db_path), "--frames", "5", "--session", "again.h5"]) == 0
    db = Database.open(db_path)
    assert len(db.sessions) == 2 and len(db.arrays["frame"]) == 1800
    r0, r1 = db.rows_of([5], session=0)[0], db.rows_of([5], session=1)[0]
    assert db.reasons()[r1] == ["manual"] and "manual" not in db.reasons()[r0]


def test_report_counts_match_the_database_and_show_what_was_dropped(db_path, tmp_path):
    from facedisk.capture import Database, write_database_report
    from facedisk.model import GATES

    db = Database.open(db_path)
    index = write_database_report(db, tmp_path / "rep", n_thumbs=4)
    rep = json.loads((index.parent / "report.json").read_text())
    rows = {r[0]: r for r in rep["tables"]["gates"]["rows"]}
    for g in GATES:
        assert rows[g][2] == int(db.failed[g].sum())
    assert rep["summary"]["n_included"] == int(db.arrays["included"].sum())
    assert 0 < rep["coverage"]["cell_share"] <= 1
    occl = rep["figures"]["sheet_occlusion"]["data"]
    assert len(occl["dropped"]) == 4 and all(db.failed["occlusion"][db.rows_of([d["frame"]])[0]]
                                             for d in occl["dropped"])
    assert (index.parent / "sheet_occlusion.png").is_file() and "timeline.png" in index.read_text()

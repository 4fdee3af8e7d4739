"""The curated database (capture/_database.py), its commands (cli/_db.py) and the build from it."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from _database_data import make_dev_case
from _gui import GUI_MARKS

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


# --------------------------------------------------------------------------- damaged database files
@pytest.fixture(scope="module")
def made_db(case, tmp_path_factory):
    """A database over the dev session, made once: the damage tests damage copies of it."""
    from facedisk.capture import Database

    return Database.create(tmp_path_factory.mktemp("made") / "db.h5", [case["paths"]["session"]], progress=False).path


def _replaced(name, make):
    """A damage that replaces dataset ``name`` by ``make(shape)`` (keyword arguments of ``create_dataset``)."""
    def damage(h, path):
        shape = h[name].shape
        del h[name]
        h.create_dataset(name, **make(shape))
    return damage


def _strings(shape):
    import h5py

    return {"shape": shape, "dtype": h5py.string_dtype()}


def _one_row_short(shape):
    return {"data": np.zeros((shape[0] - 1, 2))}


def _edited(name, edit):
    """A damage that rewrites dataset ``name`` with ``edit(values)`` (same dtype and shape)."""
    def damage(h, path):
        h[name][...] = edit(h[name][()])
    return damage


def _zeroed_header(h, path):
    """Bytes 512-1024 zeroed (the object headers), written after h5py closed the file."""
    h.close()
    with open(path, "r+b") as f:
        f.seek(512)
        f.write(bytes(512))


def _garbled_chunk(h, path):
    """4 KiB of noise over the compressed landmarks (their first chunk)."""
    info = h["frames/landmarks"].id.get_chunk_info(0)
    h.close()
    with open(path, "r+b") as f:
        f.seek(info.byte_offset)
        f.write(np.random.default_rng(0).integers(0, 256, min(info.size, 4096), np.uint8).tobytes())


def _duplicate_frame(frames):
    frames[1] = frames[0]
    return frames


#: damage id: (damage, what the one-line error says after the file's name).
DAMAGES = {
    "clamped_strings": (_replaced("frames/clamped", _strings),
                        r"/frames/clamped: expected bool \(900,\), got string \(900,\)"),
    "included_strings": (_replaced("frames/included", _strings), r"/frames/included: expected bool \(900,\)"),
    "override_strings": (_replaced("frames/override", _strings), r"/frames/override: expected integer \(900,\)"),
    "override_at_strings": (_replaced("frames/override_at", _strings),
                            r"/frames/override_at: expected float \(900,\)"),
    "failed_blur_strings": (_replaced("gates/failed_blur", _strings), r"/gates/failed_blur: expected bool \(900,\)"),
    "failed_pose_short": (_replaced("gates/failed_pose", _one_row_short),
                          r"/gates/failed_pose: expected bool \(900,\), got float \(899, 2\)"),
    "frame_short": (_replaced("frames/frame", _one_row_short),
                    r"/frames/frame: expected integer \(900,\), got float \(899, 2\)"),
    "session_short": (_replaced("frames/session", _one_row_short), r"/frames/session: expected integer \(900,\)"),
    "landmarks_short": (_replaced("frames/landmarks", _one_row_short),
                        r"/frames/landmarks: expected float \(900, points, 2\), got float \(899, 2\)"),
    "session_out_of_range": (_edited("frames/session", lambda s: s + 1),
                             r"/frames/session: expected session numbers 0\.\.0, got 1\.\.1"),
    "frame_twice": (_edited("frames/frame", _duplicate_frame),
                    r"/frames/frame: expected each of the 900 frames of session 0 once"),
    "override_code": (_edited("frames/override", lambda o: o + 3), r"/frames/override: expected -1, 0 or 1"),
    "zeroed_header": (_zeroed_header, r"damaged database file: /: cannot be read \(Unable to .*open object"),
    "garbled_chunk": (_garbled_chunk, r"/frames/landmarks: cannot be read \(.*read data"),
}


@pytest.fixture(params=sorted(DAMAGES))
def damaged(request, made_db, tmp_path):
    """``(path, message)``: a copy of the made database with one damage, and the pattern its error says."""
    import h5py

    damage, message = DAMAGES[request.param]
    path = tmp_path / "D.h5"
    shutil.copy(made_db, path)
    h = h5py.File(path, "r+")
    try:
        damage(h, path)
    finally:
        h.close()
    return path, message


def test_a_damaged_database_is_refused_on_open_naming_the_file_and_the_dataset(damaged):
    from facedisk.capture import Database

    path, message = damaged
    with pytest.raises(ValueError, match=f"^{re.escape(str(path))}: .*{message}") as err:
        Database.open(path)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("command", [["show"], ["include", "--frames", "3-5"], ["exclude", "--frames", "3-5"],
                                     ["reset", "--frames", "3-5"], pytest.param(["review"], marks=GUI_MARKS)],
                         ids=lambda command: command[0])
def test_a_command_on_a_damaged_database_fails_in_one_line_and_leaves_it_as_it_was(damaged, command, capsys):
    """Refused before any work (``db review``: before its window opens), the file byte for byte as it was."""
    path, message = damaged
    if command[0] == "review":
        pytest.importorskip("napari", reason="napari is not installed (pip install 'facedisk[gui]')")
        command = [*command, "--screenshot", str(path.with_suffix(".png"))]  # no event loop if it opened
    before = path.read_bytes()
    assert main(["db", command[0], str(path), *command[1:]]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(f"{re.escape(str(path))}: .*{message}", err), err
    assert path.read_bytes() == before


def test_every_gate_decision_of_another_dtype_is_refused_on_open(made_db, tmp_path):
    import h5py

    from facedisk.capture import Database
    from facedisk.model import GATES

    for g in GATES:
        path = tmp_path / f"{g}.h5"
        shutil.copy(made_db, path)
        with h5py.File(path, "r+") as h:
            _replaced(f"gates/failed_{g}", lambda shape: {"data": np.zeros(shape, np.float32)})(h, path)
        with pytest.raises(ValueError, match=rf"{g}\.h5: damaged database file: /gates/failed_{g}: expected bool "
                                             r"\(900,\), got float \(900,\)"):
            Database.open(path)


def test_an_intact_database_opens_and_keeps_its_dtypes(made_db):
    from facedisk.capture import Database

    db = Database.open(made_db)
    assert db.arrays["included"].dtype == bool and db.arrays["override"].dtype == np.int8
    assert isinstance(db.arrays["set_by"], list) and len(db.arrays["set_by"]) == 900

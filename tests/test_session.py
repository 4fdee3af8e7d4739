"""The session store: creation, edits, protection of manual work, history, reopening."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.capture import Session, Status
from facedisk.capture._session import sha256_of
from _video_helpers import make_video


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "clip.mp4"
    make_video(path, n=40)
    return path


@pytest.fixture()
def session(tmp_path, video):
    s = Session.create(tmp_path / "s.h5", video=video)
    yield s
    s.close()


def _pts(seed, n=68):
    return np.random.default_rng(seed).uniform(0, 90, (n, 2))


def test_create_records_the_video(tmp_path, video, session):
    s = session
    assert s.n_frames == 40 and s.n_points == 68
    assert s.frame_size == (96, 64)
    assert_allclose(s.fps, 25.0, rtol=1e-3)
    assert s.scheme.name == "ibug68"
    assert s.video_sha256 == sha256_of(video)
    assert s.video_path == video.resolve()
    assert_allclose(s.timestamps, np.arange(40) / 25.0, atol=2e-3)
    assert s.landmarks.shape == (40, 68, 2) and s.landmarks.dtype == np.float32
    assert np.isnan(s.landmarks).all()
    assert s.status.dtype == np.uint8 and (s.status == Status.NONE).all()
    assert np.isnan(s.confidence).all()
    assert s.history[0]["op"] == "create"
    with pytest.raises(ValueError, match="read-only"):
        s.landmarks[0, 0, 0] = 1.0
    with pytest.raises(FileExistsError, match="s.h5"):
        Session.create(tmp_path / "s.h5", video=video)


def test_edits_persist_and_reopen(tmp_path, session):
    s = session
    a, b = _pts(1), _pts(2)
    s.set_landmarks(3, a, status=Status.MANUAL, source="user:anna")
    s.set_landmarks([7, 5], np.stack([b, a]), status=Status.TRACKED, source="tracker:aam",
                    confidence=[0.9, 0.4])
    s.set_review([5, 7], ["jump", "blur"])
    s.update_metadata({"actor": "x"}, note=1)
    s.append_iteration({"iteration": 1, "error_px": 1.5})
    # A second reader sees every edit before close (journal replay).
    with Session.open(tmp_path / "s.h5") as r:
        assert_allclose(r.landmarks[3], a, rtol=1e-6)
        assert_allclose(r.landmarks[7], b, rtol=1e-6)
        assert_allclose(r.landmarks[5], a, rtol=1e-6)
        assert r.status[[3, 5, 7]].tolist() == [Status.MANUAL, Status.TRACKED, Status.TRACKED]
        assert_allclose(r.confidence[[5, 7]], [0.4, 0.9], rtol=1e-6)
        assert r.review_reasons == {5: "jump", 7: "blur"}
        assert r.metadata == {"actor": "x", "note": 1}
        assert r.iterations == [{"iteration": 1, "error_px": 1.5}]
        assert r.set_by[3] == "user:anna" and r.set_by[5] == "tracker:aam" and r.set_by[0] == ""
        assert np.isfinite(r.set_at[[3, 5, 7]]).all() and np.isnan(r.set_at[0])
        with pytest.raises(ValueError, match="read-only"):
            r.set_landmarks(1, a, status=Status.MANUAL, source="u")
    s.close()
    with Session.open(tmp_path / "s.h5", mode="r+") as s2:
        assert_allclose(s2.landmarks[3], a, rtol=1e-6)
        ops = [h["op"] for h in s2.history]
        assert ops == ["create", "landmarks", "landmarks", "review", "metadata", "iteration"]
        assert s2.history[2]["frames"] == [[5, 6], [7, 8]]
        assert s2.history[2]["status_name"] == "TRACKED"
        s2.clear_review([5])
    with Session.open(tmp_path / "s.h5") as r:
        assert_array_equal(r.review_frames, [7])
        assert len(r.history) == 7


def test_manual_landmarks_are_never_overwritten_silently(session):
    s = session
    man = _pts(3)
    s.set_landmarks([2, 4], np.stack([man, man]), status=Status.MANUAL, source="user")
    s.set_landmarks(6, man, status=Status.CORRECTED, source="user")
    with pytest.raises(ValueError, match=r"frames 2, 6"):
        s.set_landmarks([1, 2, 3, 6], np.zeros((4, 68, 2)), status=Status.TRACKED, source="tracker")
    assert_allclose(s.landmarks[2], man, rtol=1e-6)
    assert np.isnan(s.landmarks[1]).all()  # nothing of the refused call was applied
    with pytest.raises(ValueError, match="frames 4"):
        s.set_status([4, 5], Status.REJECTED, source="tracker")
    with pytest.raises(ValueError, match="frames 2"):
        s.clear([2], source="tracker")
    # explicit force, and manual over manual, are allowed
    s.set_landmarks(2, np.zeros((68, 2)), status=Status.TRACKED, source="tracker", force=True)
    assert s.status[2] == Status.TRACKED and s.history[-1]["forced"] is True
    assert s.history[-1]["replaced"] == {"MANUAL": 1}  # the audit trail says what was lost
    s.set_landmarks(4, _pts(4), status=Status.CORRECTED, source="user")
    s.set_status([5], Status.REJECTED, source="tracker")
    assert s.status[5] == Status.REJECTED
    s.clear([5], source="user")
    assert s.status[5] == Status.NONE


def test_argument_validation(session):
    s = session
    with pytest.raises(ValueError, match=r"points: expected shape \(1, 68, 2\)"):
        s.set_landmarks(0, np.zeros((67, 2)), status=Status.MANUAL, source="u")
    with pytest.raises(ValueError, match="frames: expected 0 <= frame < 40"):
        s.set_landmarks(40, np.zeros((68, 2)), status=Status.MANUAL, source="u")
    with pytest.raises(ValueError, match="source"):
        s.set_landmarks(0, np.zeros((68, 2)), status=Status.MANUAL, source="")
    with pytest.raises(ValueError, match="status"):
        s.set_landmarks(0, np.zeros((68, 2)), status=9, source="u")
    with pytest.raises(ValueError, match="infinite"):
        s.set_landmarks(0, np.full((68, 2), np.inf), status=Status.MANUAL, source="u")
    with pytest.raises(ValueError, match="metadata|update"):
        s.update_metadata({"x": object()})
    with pytest.raises(ValueError, match="mode"):
        Session.open(s.path, mode="w")
    for bad, words in [(2.0, r"confidence: expected values in \[0, 1\] \(NaN: none\), got 2"),
                       (-1, "got -1"), ([0.5, 0.5, 0.5], r"confidence: expected numbers in \[0, 1\] of shape \(2,\)"),
                       ("high", r"confidence: expected numbers in \[0, 1\] of shape \(2,\), got \(\) str")]:
        with pytest.raises(ValueError, match=words):
            s.set_landmarks([1, 2], _pts(1)[None].repeat(2, 0), status=Status.TRACKED, source="t", confidence=bad)
    with pytest.raises(ValueError, match=r"point_confidence: expected values in \[0, 1\] \(NaN: none\), got 1.5"):
        s.set_landmarks(1, _pts(1), status=Status.TRACKED, source="t", point_confidence=np.full((1, 68), 1.5))
    with pytest.raises(ValueError, match="frames 3, 4 have no landmarks to mark manual"):
        s.set_status([3, 4], Status.MANUAL, source="u")
    with pytest.raises(ValueError, match=r"occluded: expected True or False .*, got ndarray \(5,\)"):
        s.set_occluded([0], np.zeros(5, bool))
    assert (s.status == Status.NONE).all() and not s.occluded.any()  # nothing stored by the refusals


def test_batch_and_compaction(tmp_path, session):
    s = session
    with s.batch():
        for k in range(10):
            s.set_landmarks(k, _pts(k), status=Status.TRACKED, source="tracker")
    s.compact()
    jp = tmp_path / "s.h5.journal"
    assert jp.stat().st_size == 28  # header only after compaction
    with Session.open(tmp_path / "s.h5") as r:
        assert_allclose(r.landmarks[9], _pts(9), rtol=1e-6)


def test_one_writer_at_a_time_and_readers_catch_up(tmp_path, session):
    with pytest.raises(OSError, match="open for writing in another process"):
        Session.open(tmp_path / "s.h5", mode="r+")
    with Session.open(tmp_path / "s.h5") as r:  # readers are fine
        assert r.status[4] == Status.NONE
        session.set_landmarks(4, _pts(4), status=Status.MANUAL, source="u")
        assert r.status[4] == Status.NONE  # a snapshot ...
        r.reload()
        assert r.status[4] == Status.MANUAL  # ... until reloaded
        session.compact()
        session.set_landmarks(5, _pts(5), status=Status.MANUAL, source="u")
        r.reload()
        assert r.status[5] == Status.MANUAL
        with pytest.raises(ValueError, match="read-only"):
            session.reload()


def test_moved_together_finds_the_video_relative(tmp_path, video, session):
    s = session
    s.set_landmarks(1, _pts(1), status=Status.MANUAL, source="u")
    s.close()
    dst = tmp_path / "moved"
    dst.mkdir()
    shutil.move(str(tmp_path / "s.h5"), dst / "s.h5")
    shutil.move(str(tmp_path / "s.h5.journal"), dst / "s.h5.journal")
    shutil.move(str(video), dst / "clip.mp4")
    with Session.open(dst / "s.h5") as r:
        assert r.video_path == (dst / "clip.mp4").resolve()
        with r.source(verify=True) as src:
            assert len(src) == 40
            assert src.read(39).shape == (64, 96, 3)
    (dst / "clip.mp4").unlink()
    with Session.open(dst / "s.h5") as r:
        with pytest.raises(FileNotFoundError, match="video is missing"):
            r.source()


def test_source_detects_changed_video(tmp_path, video, session):
    session.close()
    with open(video, "ab") as f:
        f.write(b"x")
    with Session.open(tmp_path / "s.h5") as r:
        with pytest.raises(ValueError, match="changed"):
            r.source()


@pytest.mark.parametrize("fps", [float("nan"), -1, "30"])
def test_a_bad_rate_is_refused_before_the_video_is_decoded(tmp_path, monkeypatch, fps):
    import facedisk.capture._sources as sources

    video = tmp_path / "v.mp4"
    make_video(video, n=5)
    monkeypatch.setattr(sources, "open_source", lambda *a, **k: pytest.fail("the video was opened"))
    with pytest.raises(ValueError, match=f"^fps: expected a positive rate, got {fps!r}$"):
        Session.create(tmp_path / "s.h5", video=video, fps=fps)  # NaN: a RuntimeWarning, then this after decoding
    assert not (tmp_path / "s.h5").exists()


def test_image_folder_session_and_scheme(tmp_path):
    import cv2

    d = tmp_path / "frames"
    d.mkdir()
    for n in range(1, 6):
        cv2.imwrite(str(d / f"img_{n:03d}.png"), np.full((10, 12, 3), n * 20, np.uint8))
    with Session.create(tmp_path / "f.h5", video=d, scheme="imm58", fps=10) as s:
        assert s.n_frames == 5 and s.fps == 10 and s.n_points == 58
        assert_array_equal(s.frame_numbers, [1, 2, 3, 4, 5])
        assert_allclose(s.timestamps, np.arange(5) / 10)
        s.set_scheme("ibug68")
        assert s.n_points == 68 and s.landmarks.shape == (5, 68, 2)
        s.set_landmarks(0, _pts(0), status=Status.MANUAL, source="u")
        with pytest.raises(ValueError, match="already has landmarks"):
            s.set_scheme("imm58")
        with pytest.raises(ValueError, match="pass force=True to relabel"):
            s.set_scheme("fgnet68")
        s.set_scheme("fgnet68", force=True)
        assert s.scheme.name == "fgnet68" and np.isfinite(s.landmarks[0]).all()
        s.set_scheme("ibug68", force=True)
        with s.source() as src:
            assert_array_equal(src.read(4), np.full((10, 12, 3), 100, np.uint8))
    with Session.open(tmp_path / "f.h5") as r:
        assert r.scheme.name == "ibug68"


def test_custom_scheme_travels_with_the_session(tmp_path, video):
    f = tmp_path / "tri.json"
    f.write_text(json.dumps({"name": "tri", "point_names": ["a", "b", "c"],
                             "edges": [[0, 1], [1, 2]], "groups": {"all": [0, 1, 2]},
                             "colours": {"all": "#ff0000"}}))
    with Session.create(tmp_path / "c.h5", video=video, scheme=f) as s:
        s.set_landmarks(0, [[1, 2], [3, 4], [5, 6]], status=Status.MANUAL, source="u")
    f.unlink()
    with Session.open(tmp_path / "c.h5") as r:
        assert r.scheme.name == "tri" and r.scheme.n_points == 3
        assert r.scheme.colours == {"all": "#ff0000"}
        assert_allclose(r.landmarks[0], [[1, 2], [3, 4], [5, 6]])


def test_not_a_session(tmp_path):
    p = tmp_path / "x.h5"
    p.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="x.h5: not a readable HDF5 session"):
        Session.open(p)
    import h5py

    with h5py.File(tmp_path / "y.h5", "w") as f:
        f["a"] = 1
    with pytest.raises(ValueError, match="y.h5: not a facedisk session"):
        Session.open(tmp_path / "y.h5")
    with pytest.raises(FileNotFoundError, match="z.h5"):
        Session.open(tmp_path / "z.h5")


@pytest.mark.parametrize("mode", ["r", "r+"])
def test_other_files_say_what_they_are_and_leave_no_lock(tmp_path, mode):
    import h5py

    for name, fmt, needle in [("b.h5", "facedisk-bundle", "b.h5: is a facedisk bundle, not a session"),
                              ("d.h5", "facedisk-database", "d.h5: is a facedisk database, not a session"),
                              ("o.h5", "other-tool", "o.h5: not a facedisk session (its 'format' attribute is "
                                                     "'other-tool')"),
                              ("n.h5", None, "n.h5: not a facedisk session (no 'format' attribute)")]:
        with h5py.File(tmp_path / name, "w") as f:
            if fmt is not None:
                f.attrs["format"] = fmt
        with pytest.raises(ValueError) as err:
            Session.open(tmp_path / name, mode=mode)
        assert needle in str(err.value)
    (tmp_path / "t.h5").write_text("some text\n")
    (tmp_path / "e.h5").write_bytes(b"")
    for name in ("t.h5", "e.h5"):
        with pytest.raises(ValueError, match=f"{name}: not a readable HDF5 session file"):
            Session.open(tmp_path / name, mode=mode)
    (tmp_path / "dir.h5").mkdir()
    with pytest.raises(IsADirectoryError, match="dir.h5: is a folder, not a session file"):
        Session.open(tmp_path / "dir.h5", mode=mode)
    assert not list(tmp_path.glob("*.lock")) and not list(tmp_path.glob("*.journal"))


def test_a_session_without_changes_is_not_rewritten(tmp_path, session):
    import h5py

    s = session
    s.set_landmarks(3, _pts(3), status=Status.MANUAL, source="u")
    s.close()
    path = tmp_path / "s.h5"
    saved = path.read_bytes()
    with Session.open(path, mode="r+"):  # opened, nothing done
        pass
    with Session.open(path, mode="r+") as w:  # refused and empty edits change nothing
        with pytest.raises(ValueError, match="refusing"):
            w.set_landmarks(3, _pts(4), status=Status.TRACKED, source="tracker")
        w.set_status([], Status.MANUAL, source="u")
        w.clear_review()
        with w.batch():
            pass
    assert path.read_bytes() == saved
    with Session.open(path, mode="r+") as w:
        w.set_review([1], "look")
    with h5py.File(path, "r") as f:  # a change is saved whole on close, as before
        assert f.attrs["generation"] == 2 and path.read_bytes() != saved


def test_failed_journal_write_is_rolled_back(tmp_path, session, monkeypatch):
    import facedisk.capture._session as cs

    s = session
    s.set_landmarks(1, _pts(1), status=Status.MANUAL, source="u")

    def fail(point, fd=None, data=None):
        if point == "journal_write":
            os.write(fd, data[: len(data) // 2])  # half a record, then the disk is full
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(cs, "_crash_hook", fail)
    with pytest.raises(OSError, match="(?i)no space left"):
        s.set_landmarks(2, _pts(2), status=Status.MANUAL, source="u")
    assert s.status[2] == Status.NONE  # not acknowledged, not applied
    monkeypatch.setattr(cs, "_crash_hook", None)
    s.set_landmarks(3, _pts(3), status=Status.MANUAL, source="u")  # lands after a clean tail
    with Session.open(tmp_path / "s.h5") as r:
        assert r.status[[1, 2, 3]].tolist() == [Status.MANUAL, Status.NONE, Status.MANUAL]
    monkeypatch.setattr(cs, "_crash_hook", fail)
    with pytest.raises(OSError):
        with s.batch():
            s.set_landmarks(4, _pts(4), status=Status.MANUAL, source="u")
    monkeypatch.setattr(cs, "_crash_hook", None)
    with pytest.raises(OSError, match="could not be written; close and reopen"):
        s.set_landmarks(5, _pts(5), status=Status.MANUAL, source="u")
    s.close()  # no compaction of the unwritten batch
    with Session.open(tmp_path / "s.h5") as r:
        assert r.status[[3, 4, 5]].tolist() == [Status.MANUAL, Status.NONE, Status.NONE]


def test_the_documented_layout_is_the_file(tmp_path, session):
    import re

    import h5py

    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "session_format.md").read_text()
    session.close()
    rows = [ln for ln in doc.splitlines() if ln.startswith("| `/")]
    assert len(rows) >= 15
    with h5py.File(tmp_path / "s.h5", "r") as f:
        for row in rows:
            path = re.match(r"\| `(/[^`]*)`", row).group(1)
            if path.endswith(" attrs") or path == "/":
                continue
            if "optional" in row:
                continue
            assert path in f, f"documented {path} missing from the file"
        documented = {re.match(r"\| `(/[^`]*)`", r).group(1) for r in rows}
        for name, obj in f.items():
            assert obj.attrs["schema_version"] == 1
            for sub in obj:
                assert f"/{name}/{sub}" in documented, f"/{name}/{sub} is not documented"

"""Issue 16: the faults and hostile inputs that got through, one regression test (or a few) per case.

1 a session opened through a symbolic link; 2 killed parallel tracking kept the lock; 3 one corrupt
journal record dropped every later one; 4 an import relabelled a tracked session's scheme; 5 a full
disk while saving; 6 build --truth checked after the build; 7 synth --out/--size checked late; 8
bundle attributes trusted; 9 an mp4 with an edit list refused as truncated; 10 image folders not
decoded at import; 11 temporary files of dead processes left behind; 12 the smaller ones.
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.capture import Session, Status
from facedisk.cli import main
from _faults import alive, children, facedisk
from test_bundle import _corrupt
from _video_helpers import make_video

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- helpers
def _one_line(err: str, *needles) -> str:
    """The one error line of ``err`` (no traceback), which names every needle."""
    lines = [ln for ln in err.splitlines() if ln.strip() and ": note: " not in ln]
    assert "Traceback" not in err and len(lines) == 1, err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def _face_pts(x0: float, y0: float) -> str:
    """A .pts file of 68 points spread over 17 x 12 pixels from ``(x0, y0)`` (within the 96x64 test video)."""
    return "version: 1\nn_points: 68\n{\n" + "".join(f"{x0 + i % 17} {y0 + 3 * (i // 17)}\n"
                                                        for i in range(68)) + "}\n"


def _abandon(s: Session) -> None:
    """Drop a writable session as a SIGKILL would: no compaction, descriptors closed, lock file left."""
    for name in ("_journal_fd", "_lock_fd"):
        fd = getattr(s, name)
        setattr(s, name, None)
        os.close(fd)
    s._closed = True


def _pts(value, n=68):
    return np.full((n, 2), float(value))


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _wait_gone(pids, seconds) -> list[int]:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not any(alive(p) for p in pids):
            return []
        time.sleep(0.05)
    return [p for p in pids if alive(p)]


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "clip.mp4"
    make_video(path, n=30, size=(96, 64))
    return path


@pytest.fixture()
def session(tmp_path, video):
    path = tmp_path / "real.h5"
    Session.create(path, video=video).close()
    return path


linux_only = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


# --------------------------------------------------------------------------- 1 symbolic links
def test_1_a_link_and_its_target_share_one_lock_journal_and_file(tmp_path, session):
    link = tmp_path / "link.h5"
    link.symlink_to(session.name)
    w = Session.open(link, mode="r+")
    try:
        with pytest.raises(OSError, match="open for writing in another process"):
            Session.open(session, mode="r+")
        rc = main(["landmarks", "export", str(session), "--npy", str(tmp_path / "x.npy")])
        assert rc == 0  # readers are welcome
        w.set_landmarks(3, _pts(7), status=Status.MANUAL, source="u")
    finally:
        w.close()
    assert link.is_symlink() and not session.is_symlink()  # the link stays a link
    assert not (tmp_path / "link.h5.lock").exists() and not (tmp_path / "link.h5.journal").exists()
    with Session.open(session) as r:
        assert_allclose(r.landmarks[3], 7.0)


def test_1_the_cli_refuses_a_second_writer_through_the_other_name(tmp_path, session, capsys):
    link = tmp_path / "link.h5"
    link.symlink_to(session)
    pts = tmp_path / "pts"
    pts.mkdir()
    (pts / "frame_00002.pts").write_text(_face_pts(10, 10))
    with Session.open(link, mode="r+"):
        capsys.readouterr()
        assert main(["landmarks", "import", str(session), "--pts", str(pts), "--force"]) == 2
        _one_line(capsys.readouterr().err, session, "another process")
    assert main(["landmarks", "import", str(session), "--pts", str(pts)]) == 0
    with Session.open(link) as r:
        assert r.frames_with(Status.MANUAL).tolist() == [2]


def test_1_hard_links_are_refused_for_writing(tmp_path, session, capsys):
    other = tmp_path / "other.h5"
    os.link(session, other)
    with pytest.raises(ValueError, match="2 hard links"):
        Session.open(other, mode="r+")
    assert main(["suggest", str(session), "--n", "2"]) == 2
    _one_line(capsys.readouterr().err, session, "hard links")
    with Session.open(other) as r:  # reading is harmless
        assert r.n_frames == 30


# --------------------------------------------------------------------------- 2 workers die with their parent
_POOL_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from facedisk.capture import Session
    from facedisk.annotate import process_pool

    def nap(x):
        os.write(1, f"{os.getpid()}\\n".encode())  # one write: the two workers' lines never interleave
        time.sleep(60)
        return x

    s = Session.open(sys.argv[1], mode="r+")
    pool = process_pool(2)
    list(pool.map(nap, range(2)))
""")

_FORK_SCRIPT = textwrap.dedent("""
    import os, sys, time
    from facedisk.capture import Session

    s = Session.open(sys.argv[1], mode="r+")
    child = os.fork()
    if child == 0:  # a child that outlives its parent (no death signal): it must not hold the lock
        time.sleep(60)
        os._exit(0)
    print(child, flush=True)
    time.sleep(60)
""")


@linux_only
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_2_pool_workers_die_with_their_parent_and_the_lock_is_taken_over(session, sig, caplog):
    p = subprocess.Popen([sys.executable, "-c", _POOL_SCRIPT, str(session)], stdout=subprocess.PIPE, text=True)
    try:
        workers = [int(p.stdout.readline()) for _ in range(2)]
        assert len(set(workers)) == 2 and all(alive(w) for w in workers)
        p.send_signal(sig)
        p.wait(10)
        assert _wait_gone(workers, 2.0) == []
    finally:
        p.kill()
        p.wait()
        p.stdout.close()
    with caplog.at_level(logging.WARNING, logger="facedisk"):
        with Session.open(session, mode="r+") as s:
            s.set_landmarks(0, _pts(1), status=Status.MANUAL, source="u")
    assert f"took over the lock of process {p.pid}" in caplog.text


@linux_only
def test_2_a_forked_child_does_not_keep_its_parents_session_locked(session):
    p = subprocess.Popen([sys.executable, "-c", _FORK_SCRIPT, str(session)], stdout=subprocess.PIPE, text=True)
    child = int(p.stdout.readline())
    try:
        p.kill()
        p.wait(10)
        assert alive(child)  # still running, holding a copy of the parent's descriptors
        with Session.open(session, mode="r+") as s:  # and yet the session is free
            s.set_landmarks(1, _pts(2), status=Status.MANUAL, source="u")
    finally:
        os.kill(child, signal.SIGKILL)
        p.stdout.close()


def _sample_session(tmp_path, sample_dir) -> Path:
    """The sample actor's session with its 20 bootstrap frames annotated."""
    s = tmp_path / "S.h5"
    assert main(["import", str(sample_dir / "sample_actor.mp4"), str(s)]) == 0
    assert main(["landmarks", "import", str(s), "--pts", str(sample_dir / "bootstrap")]) == 0
    return s


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _track_with_workers(s) -> tuple[subprocess.Popen, list[int]]:
    """``facedisk track S --workers 2`` started, once its two workers run: the process and their pids."""
    p = subprocess.Popen([sys.executable, "-m", "facedisk", "track", str(s), "--workers", "2"], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    def forked():  # the command's own forks (not a helper program it runs, such as uname)
        return [c for c in children(p.pid) if _cmdline(c) == _cmdline(p.pid)]

    end = time.monotonic() + 120
    while len(forked()) < 2 and p.poll() is None and time.monotonic() < end:
        time.sleep(0.02)
    workers = forked()
    if len(workers) < 2:
        p.kill()
        p.wait()
        pytest.fail(p.stderr.read() or "no workers started")
    return p, workers


@linux_only
@pytest.mark.slow
def test_2_sigkill_of_track_with_workers_frees_the_session(tmp_path, sample_dir):
    s = _sample_session(tmp_path, sample_dir)
    p, workers = _track_with_workers(s)
    try:
        p.kill()
        p.wait(10)
        assert _wait_gone(workers, 2.0) == []
    finally:
        p.kill()
        p.wait()
        p.stderr.close()
    rc, out, err = facedisk("landmarks", "import", s, "--pts", sample_dir / "bootstrap")
    assert rc == 0, err
    assert "took over the lock" in err and "Traceback" not in err


_OPENCV_FORK_SCRIPT = textwrap.dedent("""
    import cv2, numpy as np
    from facedisk.annotate import process_pool

    def one_thread(x):  # what every tracking worker does first
        cv2.setNumThreads(1)
        return x

    before = cv2.getNumThreads()
    img = np.zeros((2000, 2000), np.float32)
    for _ in range(3):  # OpenCV's thread pool now runs in this process
        cv2.GaussianBlur(img, (31, 31), 5)
    with process_pool(2) as pool:
        print(sorted(pool.map(one_thread, range(4))), cv2.getNumThreads() == before, flush=True)
""")


@linux_only
def test_2_forked_workers_use_opencv_after_their_parent_did():
    """A worker forked while the parent's OpenCV thread pool runs used to wait for ever in its first
    ``cv2.setNumThreads`` (``track --workers 2`` hung in its coverage growth round)."""
    p = subprocess.run([sys.executable, "-c", _OPENCV_FORK_SCRIPT], capture_output=True, text=True, timeout=120,
                       check=False)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["[0,", "1,", "2,", "3]", "True"]  # and the parent's thread count is back


@linux_only
@pytest.mark.slow
def test_2_a_killed_worker_ends_track_in_one_line_and_keeps_the_session(tmp_path, sample_dir):
    s = _sample_session(tmp_path, sample_dir)
    with Session.open(s) as r:
        before = np.array(r.landmarks)
    p, workers = _track_with_workers(s)
    try:
        os.kill(workers[0], signal.SIGKILL)  # as the kernel's out-of-memory killer would
        rc = p.wait(60)  # it used to wait for the dead worker for ever
        err = p.stderr.read()
    finally:
        p.kill()
        p.wait()
        p.stderr.close()
    assert rc == 2
    _one_line(err, "worker process died", "--workers")
    assert _wait_gone(workers, 5.0) == []
    with Session.open(s, mode="r+") as r:  # as it was, and free
        assert_array_equal(np.array(r.landmarks), before)
        assert len(r.iterations) == 0


# --------------------------------------------------------------------------- 3 a corrupt journal record
def _fifty_edits(path) -> tuple[Path, list[tuple[int, int]]]:
    """50 acknowledged edits (frame k % 30 gets value k), left in the journal by a 'crash'."""
    s = Session.open(path, mode="r+")
    for k in range(50):
        s.set_landmarks(k % 30, _pts(k), status=Status.MANUAL, source=f"e{k}", force=True)
    _abandon(s)
    jp = path.with_name(path.name + ".journal")
    from facedisk.capture._session import _read_journal

    return jp, _read_journal(jp).spans


@pytest.mark.parametrize("where", ["payload", "length"])
def test_3_one_corrupt_record_keeps_the_later_ones_and_quarantines_the_bytes(session, where, caplog):
    jp, spans = _fifty_edits(session)
    a, b = spans[11]
    data = bytearray(jp.read_bytes())
    bad = a + 40 if where == "payload" else a + 1
    data[bad] ^= 0x5A
    jp.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="facedisk"):
        with Session.open(session, mode="r+") as s:
            lm = np.array(s.landmarks[:, 0, 0])
            assert "damaged journal" in caplog.text and "record 11" in caplog.text and "38 valid" in caplog.text
    for k in range(50):  # every other edit is there; frame 11 holds the value of its last good edit
        if k == 11 or k + 30 < 50:
            continue
        assert lm[k % 30] == k, (k, lm[k % 30])
    assert lm[11] == 41  # 41 wrote frame 11 after the damaged record 11
    side = list(session.parent.glob("real.h5.journal.damaged-*"))
    assert len(side) == 1
    raw = side[0].read_bytes()
    start, stop = struct.unpack_from("<QQ", raw)
    assert start == a and stop == b and raw[16:] == bytes(data[a:b])
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="facedisk"):  # repaired: no second note
        with Session.open(session) as r:
            assert_array_equal(r.landmarks[:, 0, 0], lm)
    assert "damaged" not in caplog.text


def test_3_a_reader_replays_past_the_damage_without_touching_the_file(session, caplog):
    jp, spans = _fifty_edits(session)
    data = bytearray(jp.read_bytes())
    data[spans[20][0] + 30] ^= 0xFF
    jp.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="facedisk"):
        with Session.open(session) as r:
            assert r.landmarks[49 % 30, 0, 0] == 49
    assert "damaged journal" in caplog.text and jp.read_bytes() == bytes(data)


@pytest.mark.parametrize("offset", [1, 9, 20])  # the magic, the session's uuid, the generation
def test_3_a_damaged_journal_header_keeps_its_records(session, offset, caplog):
    jp, _ = _fifty_edits(session)
    data = bytearray(jp.read_bytes())
    data[offset] ^= 0x04
    jp.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="facedisk"):
        with Session.open(session, mode="r+") as s:
            assert s.landmarks[49 % 30, 0, 0] == 49 and s.landmarks[5, 0, 0] == 35
    assert "header is damaged" in caplog.text
    with Session.open(session) as r:  # compacted: every record is in the file now
        assert r.landmarks[49 % 30, 0, 0] == 49


def test_3_a_stale_journal_is_still_ignored(session, caplog):
    jp, _ = _fifty_edits(session)
    stale = jp.read_bytes()  # generation g, 50 records
    with Session.open(session, mode="r+") as s:  # compaction: the file holds them, generation g + 1
        n_history = len(s.history)
    jp.write_bytes(stale)  # as a crash between the two renames of a compaction leaves it
    with caplog.at_level(logging.WARNING, logger="facedisk"):
        with Session.open(session, mode="r+") as s:  # ignored: not replayed a second time
            assert len(s.history) == n_history
            s.set_landmarks(5, _pts(99), status=Status.MANUAL, source="u", force=True)
    assert "damaged" not in caplog.text
    with Session.open(session) as r:
        assert r.landmarks[5, 0, 0] == 99 and len(r.history) == n_history + 1


def test_3_a_torn_tail_is_still_dropped_silently(session, caplog):
    jp, spans = _fifty_edits(session)
    with open(jp, "r+b") as f:
        f.truncate(spans[-1][0] + 12)
    with caplog.at_level(logging.WARNING, logger="facedisk"):
        with Session.open(session, mode="r+") as s:
            assert s.landmarks[48 % 30, 0, 0] == 48 and s.landmarks[49 % 30, 0, 0] == 49 - 30
    assert "damaged" not in caplog.text


# --------------------------------------------------------------------------- 4 scheme relabelling
def test_4_import_with_another_scheme_never_relabels_a_tracked_session(tmp_path, session, capsys):
    with Session.open(session, mode="r+") as s:
        s.set_landmarks(np.arange(30), np.full((30, 68, 2), 20.0), status=Status.TRACKED, source="tracker")
    pts = tmp_path / "pts"
    pts.mkdir()
    (pts / "frame_00004.pts").write_text(_face_pts(30, 30))
    capsys.readouterr()
    for extra in ([], ["--force"]):
        assert main(["landmarks", "import", str(session), "--pts", str(pts), "--scheme", "fgnet68", *extra]) == 2
        _one_line(capsys.readouterr().err, session, "ibug68", "fgnet68", "30 frames")
    with Session.open(session) as r:
        assert r.scheme.name == "ibug68" and (r.status == Status.TRACKED).all()
        assert_allclose(r.landmarks, 20.0)
    # the same scheme (or none) still imports, and --force replaces the manual frame only
    assert main(["landmarks", "import", str(session), "--pts", str(pts), "--scheme", "ibug68"]) == 0
    with Session.open(session) as r:
        assert r.frames_with(Status.MANUAL).tolist() == [4] and r.scheme.name == "ibug68"


def test_4_an_empty_session_takes_the_scheme_of_the_files(tmp_path, session):
    pts = tmp_path / "pts"
    pts.mkdir()
    (pts / "frame_00004.pts").write_text(_face_pts(30, 30))
    assert main(["landmarks", "import", str(session), "--pts", str(pts), "--scheme", "fgnet68"]) == 0
    with Session.open(session) as r:
        assert r.scheme.name == "fgnet68" and r.frames_with(Status.MANUAL).tolist() == [4]


# --------------------------------------------------------------------------- 5 a full disk
def test_5_disk_full_while_saving_is_one_line_and_loses_nothing(session, monkeypatch):
    import facedisk.capture._session as cs

    s = Session.open(session, mode="r+")
    s.set_landmarks(5, _pts(5), status=Status.MANUAL, source="u")
    real = cs._replace_file

    def full(path, data, *, hooks):
        if path.suffix == ".h5":
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, data, hooks=hooks)

    monkeypatch.setattr(cs, "_replace_file", full)
    with pytest.raises(OSError) as info:
        s.close()
    msg = str(info.value)
    assert "no space left" in msg and "nothing was lost" in msg and "real.h5.journal" in msg
    assert "\n" not in msg
    monkeypatch.setattr(cs, "_replace_file", real)
    with Session.open(session, mode="r+") as s:  # the journal kept the edit
        assert_allclose(s.landmarks[5], 5.0)


def test_5_disk_full_in_a_journal_write_refuses_that_edit_only(session, monkeypatch):
    import facedisk.capture._session as cs

    def full(point, fd=None, data=None):
        if point == "journal_write":
            raise OSError(errno.ENOSPC, "No space left on device")

    with Session.open(session, mode="r+") as s:
        s.set_landmarks(1, _pts(1), status=Status.MANUAL, source="u")
        monkeypatch.setattr(cs, "_crash_hook", full)
        with pytest.raises(OSError, match="no space left on the device: this edit was not saved"):
            s.set_landmarks(2, _pts(2), status=Status.MANUAL, source="u")
        monkeypatch.setattr(cs, "_crash_hook", None)
        assert np.isnan(s.landmarks[2]).all()
    with Session.open(session) as r:
        assert_allclose(r.landmarks[1], 1.0) and np.isnan(r.landmarks[2]).all()


def _small_tmpfs(where: Path, size: str):
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {r.stderr.decode().strip()[:80]}")
    return where


@linux_only
def test_5_a_really_full_disk_through_the_command_line(tmp_path, video):
    disk = _small_tmpfs(tmp_path / "small", "2m")
    try:
        s = disk / "s.h5"
        assert facedisk("import", video, s)[0] == 0
        pts = tmp_path / "pts"
        pts.mkdir()
        for k in range(0, 30, 3):
            (pts / f"frame_{k:05d}.pts").write_text(_face_pts(k, 9))
        filler = disk / "filler"
        with open(filler, "wb") as f:  # leave room for the journal record, not for a whole new file
            free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
            f.write(b"\0" * max(0, free - 2 * s.stat().st_size // 3))
        rc, out, err = facedisk("landmarks", "import", s, "--pts", pts)
        assert rc in (1, 2) and rc != 139
        line = _one_line(err, s)
        assert "no space left" in line and ("nothing was lost" in line or "not saved" in line), line
        filler.unlink()
        rc, out, err = facedisk("landmarks", "export", s, "--npy", tmp_path / "x.npy")
        assert rc == 0, err
        got = np.load(tmp_path / "x.npy")
        if "nothing was lost" in line:  # acknowledged in the journal: all ten frames are there
            assert_allclose(got[::3, 0, 0], np.arange(0, 30, 3))
    finally:
        subprocess.run(["umount", str(disk)], check=False)


@linux_only
def test_5_a_bundle_on_a_full_disk_is_one_line_and_the_old_one_stays(tmp_path, drawn_bundle, capsys):
    from facedisk.model import load_bundle

    disk = _small_tmpfs(tmp_path / "small", "1m")
    try:
        with pytest.raises(OSError, match="no space left on the device to write the bundle"):
            load_bundle(drawn_bundle).save(disk / "B.h5")
        assert list(disk.iterdir()) == []  # no half-written bundle, no temporary file
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_5_library_errors_with_line_breaks_print_as_one_line(capsys):
    from facedisk.cli._args import one_line

    assert one_line(OSError(28, "Can't close file (file write failed: time = x\n, errno = 28)")) == (
        "Can't close file (file write failed: time = x , errno = 28)")
    assert one_line(FileNotFoundError(2, "No such file or directory", "x.h5")) == "x.h5: No such file or directory"
    assert one_line(ValueError("a\nb")) == "a b"


# --------------------------------------------------------------------------- 6, 7 the command line checks first
def test_6_build_checks_truth_before_the_build(tmp_path, drawn_bundle):
    out = tmp_path / "B.h5"
    shutil.copy(drawn_bundle, out)
    before = out.read_bytes()
    session = drawn_bundle.parent / "session.h5"
    t0 = time.perf_counter()
    rc, _, err = facedisk("build", session, "--out", out, "--truth", tmp_path / "missing.npz",
                           "--report", tmp_path / "rep")
    assert rc == 2
    _one_line(err, "missing.npz")
    assert out.read_bytes() == before and not (tmp_path / "rep").exists()
    assert time.perf_counter() - t0 < 30  # refused before any work (an interpreter start, not a build)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    assert main(["build", str(session), "--out", str(out), "--truth", str(tmp_path / "bad.npz")]) == 2
    assert main(["build", str(tmp_path / "none.h5"), "--out", str(out)]) == 2
    assert out.read_bytes() == before


@pytest.mark.parametrize("argv, needle", [
    (["--out", "x.txt"], "x.txt"), (["--out", "x"], "x'"), (["--out", "dir/"], "dir"),
    (["--out", "x.png", "--size", "100000"], "100000"), (["--out", "x.png", "--size", "8"], "'8'"),
])
def test_7_synth_refuses_formats_and_sizes_up_front(tmp_path, drawn_bundle, argv, needle, capsys):
    argv = [a if not a.startswith("x") and a != "dir/" else str(tmp_path / a) for a in argv]
    assert main(["synth", str(drawn_bundle), "--at", "0.2,0.1", *argv]) == 2
    _one_line(capsys.readouterr().err, needle)
    assert list(tmp_path.iterdir()) == []


def test_7_in_a_fresh_process_too(tmp_path, drawn_bundle):
    rc, _, err = facedisk("synth", drawn_bundle, "--at", "0,0", "--out", tmp_path / "face.txt")
    assert rc == 2
    _one_line(err, "face.txt")
    rc, _, err = facedisk("animate", drawn_bundle, "--path", "0,0:1,0", "--out", tmp_path / "c.mkv")
    assert rc == 2
    _one_line(err, "c.mkv")


# --------------------------------------------------------------------------- 8 bundle attributes
@pytest.mark.parametrize("name, edit, needle", [
    ("version_array", lambda f: f.attrs.__setitem__("schema_version", np.array([1, 1])), "schema_version"),
    ("version_array1", lambda f: f.attrs.__setitem__("schema_version", np.array([1])), "schema_version"),
    ("version_text", lambda f: f.attrs.__setitem__("schema_version", "1"), "schema_version"),
    ("metadata_int", lambda f: f["metadata"].attrs.__setitem__("json", 5), "/metadata"),
    ("metadata_list", lambda f: f["metadata"].attrs.__setitem__("json", "[1, 2]"), "/metadata"),
    ("disk_99", lambda f: f["disk"].attrs.__setitem__("schema_version", 99), "/disk schema_version 99"),
    ("disk_no_version", lambda f: f["disk"].attrs.__delitem__("schema_version"), "/disk"),
    ("metadata_99", lambda f: f["metadata"].attrs.__setitem__("schema_version", 99), "/metadata"),
    ("attributes_array", lambda f: f["disk"].attrs.__setitem__("attributes", np.arange(3)), "attributes"),
    ("format_array", lambda f: f.attrs.__setitem__("format", np.array([b"facedisk-bundle"] * 2)), "format"),
])
def test_8_bundle_attributes_are_validated(tmp_path, drawn_bundle, name, edit, needle, capsys):
    from facedisk.model import load_bundle

    path = _corrupt(drawn_bundle, tmp_path / f"{name}.h5", edit)
    with pytest.raises(ValueError, match=str(path)) as info:
        load_bundle(path)
    assert needle in str(info.value)
    assert main(["inspect", str(path)]) == 2
    _one_line(capsys.readouterr().err, path, needle)


# --------------------------------------------------------------------------- 9 mp4 edit lists
def _boxes(data, start, end):
    pos = start
    while pos + 8 <= end:
        size, kind = struct.unpack_from(">I4s", data, pos)
        yield kind, pos, size
        pos += size


def _box(data, start, end, kind):
    return next((pos, size) for k, pos, size in _boxes(data, start, end) if k == kind)


def add_edit_list(path, skip: int) -> int:
    """Make ``path`` (an OpenCV mp4, moov after mdat) present its video from sample ``skip`` on, as a
    phone's file does; returns the number of samples it holds."""
    data = bytearray(Path(path).read_bytes())
    mpos, msize = _box(data, 0, len(data), b"moov")
    mvhd, _ = _box(data, mpos + 8, mpos + msize, b"mvhd")
    movie_scale = struct.unpack_from(">I", data, mvhd + 20)[0]
    tpos, tsize = _box(data, mpos + 8, mpos + msize, b"trak")
    mdia, mdsize = _box(data, tpos + 8, tpos + tsize, b"mdia")
    mdhd, _ = _box(data, mdia + 8, mdia + mdsize, b"mdhd")
    media_scale = struct.unpack_from(">I", data, mdhd + 20)[0]
    minf, misize = _box(data, mdia + 8, mdia + mdsize, b"minf")
    stbl, stsize = _box(data, minf + 8, minf + misize, b"stbl")
    stts, _ = _box(data, stbl + 8, stbl + stsize, b"stts")
    count, delta = struct.unpack_from(">II", data, stts + 16)
    for kind, pos, size in list(_boxes(data, tpos + 8, tpos + tsize)):
        if kind == b"edts":  # the muxer's own edit list goes
            del data[pos:pos + size]
            tsize, msize = tsize - size, msize - size
    seg = (count - skip) * delta * movie_scale // media_scale
    elst = struct.pack(">I4s4sIIihh", 28, b"elst", b"\0\0\0\0", 1, seg, skip * delta, 1, 0)
    edts = struct.pack(">I4s", 8 + len(elst), b"edts") + elst
    tkhd, tksize = _box(data, tpos + 8, tpos + tsize, b"tkhd")
    data[tkhd + tksize:tkhd + tksize] = edts
    struct.pack_into(">I", data, tpos, tsize + len(edts))
    struct.pack_into(">I", data, mpos, msize + len(edts))
    assert _box(data, 0, len(data), b"mdat")[0] < mpos  # chunk offsets stay valid
    Path(path).write_bytes(bytes(data))
    return count


def test_9_a_phone_style_mp4_with_an_edit_list_is_complete(tmp_path, capsys):
    import cv2

    from facedisk.capture import VideoFileSource

    video = tmp_path / "phone.mp4"
    make_video(video, n=98, size=(96, 64))
    assert add_edit_list(video, 3) == 98
    cap = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 98  # what the container holds
    shown = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        shown.append(img)
    cap.release()
    assert len(shown) == 95  # what players (and FFmpeg) present
    s = tmp_path / "phone.h5"
    assert main(["import", str(video), str(s)]) == 0
    out = capsys.readouterr()
    assert "95 frames" in out.out and "claims" not in out.out
    with Session.open(s) as r, r.source() as src:
        assert r.n_frames == 95 and r.video_info["metadata_frame_count"] == 95
        for k in (94, 3, 60, 0, 61):  # frame-exact seeks still hold
            assert_array_equal(src.read(k), shown[k])
    with VideoFileSource(video) as src:
        assert len(src) == 95


def _ffmpeg():
    exe = shutil.which("ffmpeg")
    if exe is None:
        try:
            import imageio_ffmpeg
        except ImportError:
            pytest.skip("no ffmpeg on PATH (nor imageio-ffmpeg) to cut an h264 file with")
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    return exe


@pytest.mark.parametrize("start, length", [(0.33, 1.5), (1.07, 1.5), (2.0, 3.0)])
def test_9_ffmpeg_cuts_with_b_frames_count_as_players_show_them(tmp_path, start, length):
    import cv2

    from facedisk.capture import VideoFileSource

    ff = _ffmpeg()
    src, h264, cut = tmp_path / "src.avi", tmp_path / "h264.mp4", tmp_path / "cut.mp4"
    make_video(src, n=120, size=(96, 64), fourcc="MJPG")
    for argv in (["-i", src, "-c:v", "libx264", "-bf", "2", "-g", "30", "-pix_fmt", "yuv420p", h264],
                 ["-ss", start, "-i", h264, "-c", "copy", "-t", length, cut]):
        subprocess.run([ff, "-v", "error", "-y", *map(str, argv)], check=True, timeout=120)
    cap = cv2.VideoCapture(str(cut), cv2.CAP_FFMPEG)
    held = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    shown = 0
    while cap.grab():
        shown += 1
    cap.release()
    assert held > shown + 2  # the cut keeps the samples before its start (from the keyframe on)
    with VideoFileSource(cut) as v:
        assert len(v) == shown and v.metadata_frame_count == shown


def test_9_presented_frames_of_files_without_an_edit_list_or_a_moov(tmp_path):
    from facedisk.capture._mp4 import presented_frame_count

    plain = tmp_path / "plain.mp4"
    make_video(plain, n=40, size=(96, 64))
    assert presented_frame_count(plain) == 40  # the muxer's own edit list presents every sample
    avi = tmp_path / "clip.avi"
    make_video(avi, n=10, size=(96, 64), fourcc="MJPG")
    (tmp_path / "junk.mp4").write_bytes(b"\0\0\0\x10ftypisom" + bytes(100))
    assert presented_frame_count(avi) is None and presented_frame_count(tmp_path / "junk.mp4") is None
    assert presented_frame_count(tmp_path / "absent.mp4") is None


def test_9_a_file_that_decodes_short_of_its_edit_list_is_still_refused(tmp_path):
    from facedisk.capture import VideoFileSource
    from facedisk.capture._mp4 import presented_frame_count

    video = tmp_path / "cut.mp4"
    make_video(video, n=60, size=(96, 64))
    add_edit_list(video, 2)
    assert presented_frame_count(video) == 58
    data = bytearray(video.read_bytes())  # lose the second half of the samples' bytes
    mdat = _box(data, 0, len(data), b"mdat")[0]
    moov = _box(data, 0, len(data), b"moov")[0]
    half = mdat + (moov - mdat) // 2
    data[half:moov] = bytes(moov - half)
    video.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="truncated or damaged"):
        VideoFileSource(video)


# --------------------------------------------------------------------------- 10 image folders at import
@pytest.mark.parametrize("damage", ["corrupt", "resized"])
def test_10_every_image_is_decoded_at_import(tmp_path, damage, capsys):
    import cv2

    d = tmp_path / "imgs"
    d.mkdir()
    for k in range(8):
        cv2.imwrite(str(d / f"f_{k:03d}.png"), np.full((24, 32, 3), 10 * k, np.uint8))
    bad = d / "f_005.png"
    if damage == "corrupt":
        bad.write_bytes(bad.read_bytes()[:40])
    else:
        cv2.imwrite(str(bad), np.zeros((20, 32, 3), np.uint8))
    s = tmp_path / "f.h5"
    assert main(["import", str(d), str(s)]) == 2
    _one_line(capsys.readouterr().err, bad)
    assert not s.exists()


# --------------------------------------------------------------------------- 11 stale temporary files
def test_11_temporary_files_of_dead_processes_are_removed_by_the_next_writer(tmp_path, session):
    dead, live = _dead_pid(), os.getppid()
    stale = [f".B.h5.tmp-{dead}", f".real.h5.journal.tmp-{dead}-0a1b2c3d", ".X.npy.tmp.npy",
             f".real.h5.tmp-{dead}-deadbeef", f".X.npy.tmp-{dead}-01234567.npy", f".a.pts.tmp{dead}"]
    kept = [f".B.h5.tmp-{live}", f".real.h5.journal.tmp-{live}-0a1b2c3d", ".notes.tmp", "notes.tmp-123",
            f".C.h5.tmp-{os.getpid()}"]
    for name in stale + kept:
        (tmp_path / name).write_bytes(b"x")
    with open(tmp_path / ".Y.npy.tmp.npy", "wb") as held:  # a live writer's PID-less file: open, kept
        with Session.open(session):
            assert all((tmp_path / n).exists() for n in stale)  # a reader removes nothing
        with Session.open(session, mode="r+"):
            pass
        left = {p.name for p in tmp_path.iterdir()}
        held.write(b"y")
    assert not left & set(stale), left & set(stale)
    assert set(kept) | {".Y.npy.tmp.npy"} <= left


def test_11_build_and_export_clean_their_folders(tmp_path, session):
    from facedisk.capture import remove_stale_temp

    dead = _dead_pid()
    out = tmp_path / "out"
    out.mkdir()
    (out / f".B.h5.tmp-{dead}").write_bytes(b"x")
    (out / ".X.npy.tmp.npy").write_bytes(b"x")
    assert main(["landmarks", "export", str(session), "--npy", str(out / "X.npy")]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["X.npy"]
    assert remove_stale_temp(out) == []


# --------------------------------------------------------------------------- 12 the smaller ones
def test_12_a_damaged_session_names_its_file(tmp_path, session, capsys):
    import h5py

    bad = tmp_path / "bad.h5"
    shutil.copy(session, bad)
    data = bad.read_bytes()[:-8]  # the checksum trailer off: as h5py would leave the file
    bad.write_bytes(data)
    with h5py.File(bad, "r+") as f:
        f.attrs["generation"] = "not a number"
    assert main(["landmarks", "export", str(bad), "--npy", str(tmp_path / "x.npy")]) == 2
    _one_line(capsys.readouterr().err, bad, "damaged")
    with h5py.File(bad, "r+") as f:
        f.attrs["generation"] = 0
        f.attrs["schema_version"] = np.array([1, 2])
    assert main(["landmarks", "export", str(bad), "--npy", str(tmp_path / "x.npy")]) == 2
    _one_line(capsys.readouterr().err, bad, "schema_version")


def test_12_a_changed_byte_of_a_session_file_is_refused(tmp_path, session, capsys):
    data = bytearray(session.read_bytes())
    data[len(data) // 2] ^= 0x01
    session.write_bytes(bytes(data))
    assert main(["landmarks", "export", str(session), "--npy", str(tmp_path / "x.npy")]) == 2
    _one_line(capsys.readouterr().err, session, "checksum")


def test_12_track_dedups_one_file_under_several_names(tmp_path, monkeypatch):
    from facedisk.cli._track import _distinct_files

    (tmp_path / "M1.h5").write_bytes(b"")
    (tmp_path / "L.h5").symlink_to("M1.h5")
    monkeypatch.chdir(tmp_path)
    assert _distinct_files(["M1.h5", "./M1.h5", str(tmp_path / "M1.h5"), "L.h5", "M2.h5", "./M2.h5"]) == [
        "M1.h5", "M2.h5"]


@pytest.mark.parametrize("argv", [["track", "S.h5", "--workers", "0"], ["demo", "--workers", "0"]])
def test_12_workers_means_processes_in_both_commands(argv, capsys):
    assert main(argv) == 2
    _one_line(capsys.readouterr().err, "--workers", "positive integer")


def test_12_an_odd_video_size_is_rounded_with_a_note(tmp_path, drawn_bundle, capsys):
    import cv2

    out = tmp_path / "c.mp4"
    assert main(["animate", str(drawn_bundle), "--path", "0,0:0.5,0", "--frames-per-segment", "2",
                 "--size", "17", "--out", str(out)]) == 0
    assert "rounded to 18" in capsys.readouterr().err
    ok, img = cv2.VideoCapture(str(out)).read()
    assert ok and img.shape[:2] == (18, 18)


def test_12_points_far_outside_the_frame_are_refused_at_import(tmp_path, session, capsys):
    pts = tmp_path / "pts"
    pts.mkdir()
    body = "".join("40 30\n" if i != 12 else "40 5000\n" for i in range(68))
    (pts / "frame_00007.pts").write_text("version: 1\nn_points: 68\n{\n" + body + "}\n")
    leaving = "".join(f"{-20 + 2 * (i % 17)} {10 + i % 40}\n" for i in range(68))  # its left part outside
    (pts / "frame_00008.pts").write_text("version: 1\nn_points: 68\n{\n" + leaving + "}\n")
    assert main(["landmarks", "import", str(session), "--pts", str(pts)]) == 2
    _one_line(capsys.readouterr().err, "frame_00007.pts", "frame 7", "point 12", "5000", "96x64")
    with Session.open(session) as r:
        assert not r.frames_with(Status.MANUAL).size  # nothing imported
    (pts / "frame_00007.pts").unlink()  # partly outside (a face leaving the frame) is taken
    assert main(["landmarks", "import", str(session), "--pts", str(pts)]) == 0
    with Session.open(session) as r:
        assert r.frames_with(Status.MANUAL).tolist() == [8]


@pytest.mark.parametrize("body, needle", [
    ("".join(f"{-40 + i % 17} {10 + i % 40}\n" for i in range(68)), "all 68 points lie outside the 96x64 frame"),
    ("40 30\n" * 68, "all 68 points lie within a pixel of one place"),
])
def test_12_a_face_wholly_outside_the_frame_or_at_one_place_is_refused(tmp_path, session, capsys, body, needle):
    pts = tmp_path / "pts"
    pts.mkdir()
    (pts / "frame_00003.pts").write_text("version: 1\nn_points: 68\n{\n" + body + "}\n")
    assert main(["landmarks", "import", str(session), "--pts", str(pts)]) == 2
    _one_line(capsys.readouterr().err, "frame_00003.pts", "frame 3", needle, "nothing was imported")
    with Session.open(session) as r:
        assert not r.frames_with(Status.MANUAL).size


def test_12_tracking_refuses_an_annotated_frame_that_is_no_face(session, capsys):
    face = np.column_stack([20 + 2 * (np.arange(68) % 17), 10 + np.arange(68) % 40]).astype(float)
    with Session.open(session, mode="r+") as s:  # written through the API, as an older import could have
        s.set_landmarks([0, 3, 6], np.stack([face, face + 1, face + 2]), status=Status.MANUAL, source="test")
        s.set_landmarks([8], np.full((1, 68, 2), 50.0), status=Status.MANUAL, source="test")
        before = (s.landmarks.copy(), s.status.copy())
    assert main(["track", str(session)]) == 2
    _one_line(capsys.readouterr().err, "real.h5", "frame 8's landmarks cannot be trained on",
              "within a pixel of one place", "1 such frame")
    with Session.open(session) as s:  # nothing tracked, nothing written
        assert_array_equal(s.landmarks, before[0])
        assert_array_equal(s.status, before[1])


# --------------------------------------------------------------------------- 13 damaged datasets and attributes
def _as_strings(name):
    """Replace dataset ``name`` by empty strings of its shape (what a tool writing the wrong type leaves)."""
    import h5py

    def edit(f):
        shape = f[name].shape
        del f[name]
        f.create_dataset(name, shape=shape, dtype=h5py.string_dtype())
    return edit


def _replaced(name, data):
    def edit(f):
        del f[name]
        f[name] = data
    return edit


def _set_attr(group, key, value):
    return lambda f: f[group].attrs.__setitem__(key, value)


_DAMAGE = [  # (what, edit, the dataset or attribute the message names)
    ("pts as strings", _as_strings("video/pts"), "/video/pts: expected float64 (n_frames,)"),
    ("timestamps as strings", _as_strings("video/timestamps"), "/video/timestamps"),
    ("timestamps of the wrong shape", _replaced("video/timestamps", np.zeros((29, 2))), "/video/timestamps"),
    ("review frames as strings", _as_strings("review/frames"), "/review/frames: expected int64"),
    ("review frame out of range", lambda f: (_replaced("review/frames", np.array([99]))(f),
                                            _replaced("review/reasons", np.array([b"x"]))(f)), "/review/frames"),
    ("point_confidence of the wrong shape", lambda f: f["frames"].create_dataset("point_confidence",
                                                                                 data=np.zeros(30)),
     "/frames/point_confidence"),
    ("landmarks of another point count", _replaced("frames/landmarks", np.zeros((30, 5, 2), np.float32)),
     "/frames/landmarks"),
    ("status as floats", _replaced("frames/status", np.zeros(30)), "/frames/status"),
    ("an unknown status", _replaced("frames/status", np.full(30, 9, np.uint8)), "/frames/status"),
    ("set_by as numbers", _replaced("frames/set_by", np.zeros(30)), "/frames/set_by"),
    ("history not JSON", _replaced("history/entries", np.array([b"{oops"])), "/history/entries"),
    ("metadata a list", _replaced("metadata/json", "[1, 2]"), "/metadata/json"),
    ("frames group gone", lambda f: f.__delitem__("frames"), "/frames: missing"),
    ("size_bytes missing", lambda f: f["video"].attrs.__delitem__("size_bytes"), "'size_bytes' missing"),
    ("path a number", _set_attr("video", "path", -5), "/video: attribute 'path'"),
    ("relpath a number", _set_attr("video", "relpath", -5), "/video: attribute 'relpath'"),
    ("kind unknown", _set_attr("video", "kind", "tape"), "/video: attribute 'kind'"),
    ("uuid not hex", _set_attr("/", "uuid", "zz"), "attribute 'uuid'"),
]


@pytest.mark.parametrize("what,edit,needle", _DAMAGE, ids=[d[0] for d in _DAMAGE])
def test_13_a_damaged_dataset_or_attribute_is_named_before_any_work(tmp_path, session, capsys, what, edit, needle):
    bad = _corrupt(session, tmp_path / "bad.h5", edit)
    before = bad.read_bytes()
    with pytest.raises(ValueError, match="bad.h5: ") as err:
        Session.open(bad)
    assert needle in str(err.value), str(err.value)
    npy = tmp_path / "one.npy"
    np.save(npy, np.where(np.arange(30)[:, None, None] == 5, 20.0, np.nan) * np.ones((30, 68, 2)))
    assert main(["landmarks", "import", str(bad), "--npy", str(npy)]) == 2
    out, err = capsys.readouterr()
    _one_line(err, bad, needle)
    assert "imported" not in out
    assert bad.read_bytes() == before and not bad.with_name("bad.h5.journal").exists()


@pytest.mark.parametrize("argv", [["suggest", "{S}", "--n", "3"], ["track", "{S}"], ["report-track", "{S}", "--out",
                                                                                       "{D}/rt"]])
def test_13_the_commands_that_read_the_video_reference_refuse_it_in_one_line(tmp_path, session, capsys, argv):
    bad = _corrupt(session, tmp_path / "bad.h5", _set_attr("video", "relpath", -5))
    assert main([a.format(S=bad, D=tmp_path) for a in argv]) == 2
    _one_line(capsys.readouterr().err, bad, "relpath")

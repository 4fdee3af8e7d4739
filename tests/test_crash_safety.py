"""SIGKILL at any moment leaves the session readable with every acknowledged edit.

A driver subprocess (a fresh, single-threaded interpreter) forks writer children
that edit one session as fast as they can, reporting on a pipe the intent of
each edit before the call and its acknowledgement after it returns; the driver
kills each child with SIGKILL after a random delay (or the child kills itself
at a planted crash point: mid journal record, after the new .h5 is written, after
it replaced the old one) and snapshots the files. The test then checks every
snapshot: it opens, and each frame holds the value of its last acknowledged
write, or of the one write that was in flight when the child died.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.capture import Session, Status
from _video_helpers import make_video

ROOT = Path(__file__).resolve().parents[1]
N_FRAMES = 24

DRIVER = textwrap.dedent(r"""
    import json, os, random, shutil, signal, sys, time
    import numpy as np
    import facedisk.capture._session as cs
    from facedisk.capture._session import Session, Status

    sess, snaps, n_iter, seed, n_frames = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
    rng = random.Random(seed)
    PLANTED = ["journal_write", "h5_written", "h5_replaced"]

    def child(it, w, planted):
        def say(msg):
            os.write(w, (json.dumps(msg) + "\n").encode())
        if planted:
            count = {"n": 0}
            def hook(point, fd=None, data=None):
                if point != planted:
                    return
                count["n"] += 1
                if count["n"] < 2:
                    return
                if point == "journal_write":  # a torn record: half of it reaches the disk
                    os.write(fd, data[: max(1, len(data) // 2)])
                    os.fsync(fd)
                os.kill(os.getpid(), signal.SIGKILL)
            cs._crash_hook = hook
        s = Session.open(sess, mode="r+")
        say({"opened": it})
        k = 0
        while True:
            op = k % 6
            if op == 4:
                frames = [(it * 7 + k + j) % n_frames for j in range(3)]
                vals = [it * 1000 + k * 10 + j for j in range(3)]
                say({"intent": list(zip(frames, vals))})
                with s.batch():
                    for f, v in zip(frames, vals):
                        s.set_landmarks(f, np.full((68, 2), v, np.float32),
                                        status=Status.MANUAL, source="it%d" % it)
            elif op == 5:
                say({"intent": []})
                s.compact()
            else:
                f, v = (it * 7 + k) % n_frames, it * 1000 + k * 10
                say({"intent": [(f, v)]})
                s.set_landmarks(f, np.full((68, 2), v, np.float32), status=Status.MANUAL,
                                source="it%d" % it, force=True)
            say({"ack": True})
            k += 1

    for it in range(n_iter):
        planted = PLANTED[it % len(PLANTED)] if it % 2 == 1 else None
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(r)
            try:
                child(it, w, planted)
            except BaseException as e:  # reported to the parent: a child must die by the signal
                os.write(w, (json.dumps({"error": repr(e)}) + "\n").encode())
            finally:
                os._exit(0)
        os.close(w)
        if not planted:
            time.sleep(rng.uniform(0.0, 0.06))
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        data = b""
        while True:
            chunk = os.read(r, 1 << 16)
            if not chunk:
                break
            data += chunk
        os.close(r)
        d = os.path.join(snaps, "%03d" % it)
        os.makedirs(d)
        for suffix in ("", ".journal"):
            if os.path.exists(sess + suffix):
                shutil.copy2(sess + suffix, os.path.join(d, "s.h5" + suffix))
        with open(os.path.join(d, "log.json"), "w") as f:
            json.dump({"planted": planted, "signal": os.WTERMSIG(status) if os.WIFSIGNALED(status) else None,
                       "lines": data.decode().splitlines()}, f)
    print("done")
""")


def _run_driver(tmp_path, n_iter, seed):
    video = tmp_path / "v.mp4"
    make_video(video, n=N_FRAMES)
    sess = tmp_path / "s.h5"
    Session.create(sess, video=video).close()
    snaps = tmp_path / "snaps"
    snaps.mkdir()
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    out = subprocess.run([sys.executable, str(script), str(ROOT), str(sess), str(snaps),
                          str(n_iter), str(seed), str(N_FRAMES)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    return sorted(snaps.iterdir())


def _check(snapdirs):
    expected = {}  # frame -> value of the last acknowledged write
    kinds = {"random": 0, "journal_write": 0, "h5_written": 0, "h5_replaced": 0}
    n_acked = 0
    for d in snapdirs:
        log = json.loads((d / "log.json").read_text())
        assert log["signal"] == 9, f"{d.name}: the child was not killed: {log['lines'][-3:]}"
        kinds[log["planted"] or "random"] += 1
        msgs = [json.loads(ln) for ln in log["lines"]]
        inflight = []
        for m in msgs:
            if "intent" in m:
                inflight = [tuple(x) for x in m["intent"]]
            elif "ack" in m:
                for f, v in inflight:
                    expected[f] = v
                n_acked += 1
                inflight = []
        with Session.open(d / "s.h5") as s:  # readable after the crash
            lm = s.landmarks
            pending = dict(inflight)
            for f in range(N_FRAMES):
                got = lm[f, 0, 0]
                allowed = {expected.get(f, np.nan)}
                if f in pending:
                    allowed.add(pending[f])
                ok = any((np.isnan(a) and np.isnan(got)) or a == got for a in allowed)
                assert ok, f"{d.name}: frame {f} holds {got}, expected one of {allowed}"
                if np.isfinite(got):
                    assert (lm[f] == got).all() and s.status[f] == Status.MANUAL
            # the in-flight write, if it landed, is whole (a batch lands all or nothing)
            if len(pending) > 1:
                landed = [lm[f, 0, 0] == v for f, v in pending.items()]
                assert all(landed) or not any(landed), f"{d.name}: a batch landed in part"
            # what landed of the in-flight write is now the state
            for f, v in pending.items():
                if lm[f, 0, 0] == v:
                    expected[f] = v
    return kinds, n_acked


def test_sigkill_many_times_keeps_every_acknowledged_edit(tmp_path):
    snapdirs = _run_driver(tmp_path, n_iter=18, seed=1)
    kinds, n_acked = _check(snapdirs)
    assert kinds["journal_write"] == kinds["h5_written"] == kinds["h5_replaced"] == 3
    assert kinds["random"] == 9
    assert n_acked > 18  # the writers did acknowledge edits between the kills
    # the final state opens for writing (torn tails dropped, stale tmp files cleaned)
    with Session.open(tmp_path / "s.h5", mode="r+") as s:
        s.set_landmarks(0, np.zeros((68, 2)), status=Status.CORRECTED, source="u")
    assert not list(tmp_path.glob(".s.h5.tmp-*"))
    with Session.open(tmp_path / "s.h5") as s:
        assert s.status[0] == Status.CORRECTED


@pytest.mark.slow
def test_sigkill_many_more_times(tmp_path):
    snapdirs = _run_driver(tmp_path, n_iter=150, seed=7)
    kinds, n_acked = _check(snapdirs)
    assert kinds["random"] == 75 and n_acked > 150


def test_torn_journal_tail_is_ignored_and_dropped(tmp_path):
    video = tmp_path / "v.mp4"
    make_video(video, n=5)
    s = Session.create(tmp_path / "s.h5", video=video)
    s.set_landmarks(1, np.ones((68, 2)), status=Status.MANUAL, source="u")
    s.set_landmarks(2, np.ones((68, 2)) * 2, status=Status.MANUAL, source="u")
    jp = tmp_path / "s.h5.journal"
    size = jp.stat().st_size
    s._journal_fd, fd = None, s._journal_fd  # simulate death: no close/compaction
    os.close(fd)
    os.close(s._lock_fd)
    s._lock_fd = None
    s._closed = True
    with open(jp, "r+b") as f:  # tear the last record
        f.truncate(size - 10)
    with Session.open(tmp_path / "s.h5") as r:
        assert_allclose(r.landmarks[1], 1.0)
        assert np.isnan(r.landmarks[2]).all()
    with Session.open(tmp_path / "s.h5", mode="r+") as w:
        w.set_landmarks(3, np.ones((68, 2)) * 3, status=Status.MANUAL, source="u")
    with Session.open(tmp_path / "s.h5") as r:
        assert_allclose(r.landmarks[[1, 3], 0, 0], [1, 3])
        assert r.status[2] == Status.NONE

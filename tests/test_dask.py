"""Tracking and texture sampling on a Dask cluster (issue 15): the same results as the serial run."""

from __future__ import annotations

import os
import shutil
import signal

import numpy as np
import pytest
from numpy.testing import assert_array_equal

pytest.importorskip("distributed", reason="dask.distributed is not installed (a dependency: pip install -e .)")

from distributed import KilledWorker  # noqa: E402

from facedisk.annotate import open_cluster, track_session, track_sessions  # noqa: E402
from facedisk.capture import Session, Status  # noqa: E402
from facedisk.cli import main  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    """A local cluster of two single-threaded worker processes, shared by the tests (closed after them)."""
    with open_cluster(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def base_session(short_sample, tmp_path_factory):
    """The 640-frame sample actor with its 7 bootstrap frames, before any tracking."""
    d = tmp_path_factory.mktemp("dask")
    path = d / "base.h5"
    assert main(["import", str(short_sample / "sample_actor.mp4"), str(path)]) == 0
    assert main(["landmarks", "import", str(path), "--pts", str(short_sample / "bootstrap")]) == 0
    with Session.open(path, mode="r+") as s:
        s.compact()
    return path


@pytest.fixture(scope="module")
def serial(base_session):
    """The serial run's landmarks and statuses."""
    path = base_session.with_name("serial.h5")
    shutil.copy(base_session, path)
    track_session(path, progress=False)
    with Session.open(path) as s:
        return np.array(s.landmarks), np.array(s.status)


def _copies(base, *names):
    out = []
    for name in names:
        shutil.copy(base, base.with_name(name))
        out.append(base.with_name(name))
    return out


def _assert_as_serial(path, serial):
    with Session.open(path) as s:
        assert_array_equal(s.landmarks, serial[0])
        assert_array_equal(s.status, serial[1])
        assert s.iterations[-1]["workers"] >= 1


def test_local_cluster_tracks_as_the_serial_run(cluster, base_session, serial):
    a, b = _copies(base_session, "a.h5", "b.h5")
    calls = []
    results = track_sessions([a, b], scheduler=cluster.client, progress=False,
                             progress_callback=lambda done, total: calls.append((done, total)))
    assert all(not isinstance(r, Exception) for r in results.values()), results
    for path in (a, b):
        _assert_as_serial(path, serial)
        assert results[path].info["engine"] == "dask"
    assert calls[-1] == (2 * (640 - 7), 2 * (640 - 7))


def test_track_command_on_a_scheduler(cluster, base_session, serial, capsys):
    a, b = _copies(base_session, "cli_a.h5", "cli_b.h5")
    assert main(["track", str(a), str(b), "--scheduler", cluster.address]) == 0
    out = capsys.readouterr().out
    assert f"2 of 2 sessions tracked on {cluster.address}" in out
    for path in (a, b):
        _assert_as_serial(path, serial)


def _track_killing_a_worker(paths, client):
    """Track ``paths`` on ``client``'s cluster, one worker SIGKILLed as soon as the first gap is in."""
    victim = next(iter(client.run(os.getpid).values()))
    killed = []

    def kill_once(done, total):
        if 0 < done < total and not killed:
            killed.append(os.kill(victim, signal.SIGKILL))

    results = track_sessions(paths, scheduler=client, progress=False, progress_callback=kill_once)
    assert killed, "the job ended before a worker could be killed"
    return results, victim


def test_a_worker_killed_mid_job_is_replaced(cluster, base_session, serial):
    (a,) = _copies(base_session, "killed.h5")
    results, victim = _track_killing_a_worker([a], cluster.client)
    assert not isinstance(results[a], Exception), results[a]
    _assert_as_serial(a, serial)  # the lost worker's gaps were tracked again elsewhere
    cluster.client.wait_for_workers(2, timeout=60)
    assert victim not in cluster.client.run(os.getpid).values()


def test_a_job_that_cannot_finish_leaves_the_session_unchanged(base_session, short_sample, tmp_path):
    import dask

    video = tmp_path / "actor.mp4"
    shutil.copy(short_sample / "sample_actor.mp4", video)
    path = tmp_path / "s.h5"
    assert main(["import", str(video), str(path)]) == 0
    assert main(["landmarks", "import", str(path), "--pts", str(short_sample / "bootstrap")]) == 0
    with Session.open(path) as s:
        before = (np.array(s.landmarks), np.array(s.status), len(s.iterations))
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}), open_cluster(workers=1) as c:
        results, _ = _track_killing_a_worker([path], c.client)
    assert isinstance(results[path], KilledWorker), results[path]
    with Session.open(path, mode="r+") as s:  # opens for writing: not damaged, nothing half-written
        assert_array_equal(s.landmarks, before[0])
        assert_array_equal(s.status, before[1])
        assert len(s.iterations) == before[2]
        assert int((s.status == Status.TRACKED).sum()) == 0


def test_missing_video_fails_that_session_only(cluster, base_session, serial, short_sample, tmp_path, capsys):
    video = tmp_path / "gone.mp4"
    shutil.copy(short_sample / "sample_actor.mp4", video)
    lost = tmp_path / "lost.h5"
    assert main(["import", str(video), str(lost)]) == 0
    assert main(["landmarks", "import", str(lost), "--pts", str(short_sample / "bootstrap")]) == 0
    video.unlink()
    (good,) = _copies(base_session, "good.h5")
    assert main(["track", str(lost), str(good), "--scheduler", cluster.address]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(lost) in err and "missing" in err
    _assert_as_serial(good, serial)
    with Session.open(lost) as s:
        assert len(s.iterations) == 0


def test_bad_scheduler_address_is_one_line(base_session, capsys):
    assert main(["track", str(base_session), "--scheduler", "localhost"]) == 2
    assert "expected an address such as tcp://HOST:PORT" in capsys.readouterr().err


def test_build_samples_textures_on_a_cluster(cluster, tmp_path):
    from test_cli_build import make_session

    from facedisk.model import load_bundle

    session, _ = make_session(tmp_path, n=120)
    args = [str(session), "--size", "40", "--no-claim", "--neutral-frame", "3"]
    assert main(["build", *args, "--out", str(tmp_path / "serial.h5")]) == 0
    assert main(["build", *args, "--out", str(tmp_path / "dask.h5"), "--scheduler", cluster.address]) == 0
    a, b = load_bundle(tmp_path / "serial.h5"), load_bundle(tmp_path / "dask.h5")
    np.testing.assert_allclose(b.model.params, a.model.params, atol=1e-9)
    assert_array_equal(b.disk.hull_indices, a.disk.hull_indices)


def test_the_cluster_grows_coverage_as_the_serial_run(cluster, short_sample, tmp_path):
    """From 3 annotated frames the pass loses runs, and coverage growth tracks their gaps again: after the
    cluster's pass too, with the serial run's landmarks to the bit; ``--grow-rounds 0`` (the command, the
    cluster) tracks without it, the same both ways, and each iteration records the frames it added."""
    boot = tmp_path / "boot"
    boot.mkdir()
    for name in ("frame_00000.pts", "frame_00251.pts", "frame_00558.pts"):
        shutil.copy(short_sample / "bootstrap" / name, boot / name)
    base = tmp_path / "three.h5"
    assert main(["import", str(short_sample / "sample_actor.mp4"), str(base)]) == 0
    assert main(["landmarks", "import", str(base), "--pts", str(boot)]) == 0
    (ser, par, ser0, par0) = _copies(base, "three_serial.h5", "three_dask.h5", "three_0.h5", "three_dask_0.h5")
    grown = track_session(ser, progress=False).info
    assert len(grown["grown"]) >= 3 and grown["regrown_units"] >= 1  # the case grows
    result = track_sessions([par], scheduler=cluster.client, progress=False)[par]
    assert not isinstance(result, Exception), result
    assert result.info["grown"] == grown["grown"] and result.info["regrown_units"] == grown["regrown_units"]
    with Session.open(ser) as s:
        serial = np.array(s.landmarks), np.array(s.status)
        assert s.iterations[-1]["grown_frames"] == grown["grown"]
    _assert_as_serial(par, serial)
    assert main(["track", str(ser0), "--grow-rounds", "0"]) == 0
    with Session.open(ser0) as s:
        serial0 = np.array(s.landmarks), np.array(s.status)
        assert s.iterations[-1]["grown_frames"] == []
    assert not np.array_equal(serial0[0], serial[0])
    result0 = track_sessions([par0], scheduler=cluster.client, progress=False, grow_rounds=0)[par0]
    assert not isinstance(result0, Exception), result0
    assert result0.info.get("grown", []) == []
    _assert_as_serial(par0, serial0)

"""The database's measurements on a Dask cluster (issue 15): the same database as the serial run."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from facedisk.cli import main

pytestmark = pytest.mark.slow

#: Frames of the dev case here (the fewest that hold its planted faults).
N_FRAMES = 500


@pytest.fixture(scope="module")
def dask():
    """dask.distributed, or the test skips."""
    return pytest.importorskip("distributed",
                               reason="dask.distributed is not installed (a dependency: pip install -e .)")


@pytest.fixture(scope="module")
def sessions(sample_dir, tmp_path_factory):
    """Two sessions of the dev case (the second a copy under another name, beside the same video)."""
    from facedisk.capture import render_occluded_sample

    paths = render_occluded_sample(tmp_path_factory.mktemp("dbdask"), n_frames=N_FRAMES, progress=False)
    first = paths["session"]
    second = first.with_name("second.h5")
    shutil.copy(first, second)
    return first, second


@pytest.fixture(scope="module")
def serial(sessions, tmp_path_factory):
    from facedisk.capture import Database

    return Database.create(tmp_path_factory.mktemp("serial") / "db.h5", sessions, progress=False)


def _assert_same(db, ref):
    from facedisk.model import GATES

    for k in ("session", "frame", "landmarks", "status", "included", "clamped"):
        assert_array_equal(db.arrays[k], ref.arrays[k])
    assert np.isfinite(ref.arrays["features"]).any()
    assert_array_equal(db.arrays["features"], ref.arrays["features"])  # NaN rows (no landmarks) too
    for g in GATES:
        np.testing.assert_allclose(db.values[g], ref.values[g], atol=1e-12, equal_nan=True)
        assert_array_equal(db.failed[g], ref.failed[g])
    assert (~ref.arrays["included"]).any() and ref.arrays["included"].any()


def test_chunks_measured_in_any_order_give_the_serial_database(sessions, serial, tmp_path):
    from facedisk.capture import Database

    calls = []

    def backwards(fn, items):
        items = list(items)
        calls.append(len(items))
        for item in reversed(items):
            yield item, fn(item)

    db = Database.create(tmp_path / "db.h5", sessions, progress=False, map_chunks=backwards)
    assert calls == [2, 2]  # about 500 measured frames a session: two chunks of 256
    _assert_same(Database.open(db.path), serial)


def test_a_map_that_drops_chunks_is_refused(sessions, tmp_path):
    from facedisk.capture import Database

    with pytest.raises(ValueError, match=r"map_chunks: returned the measurements of 256 of the \d+ frames"):
        Database.create(tmp_path / "db.h5", sessions[:1], progress=False,
                        map_chunks=lambda fn, items: ((i, fn(i)) for i in list(items)[:1]))
    assert not (tmp_path / "db.h5").exists()


def test_a_long_session_measured_by_local_processes_gives_the_serial_database(sessions, serial, tmp_path,
                                                                             monkeypatch):
    """Sessions of _PROCESS_FRAMES frames or more are measured by spawned processes: the same numbers."""
    import facedisk.capture._database as database
    from facedisk.capture import Database

    if database._cores() < 2:
        pytest.skip("one core: long sessions are measured in this process")
    spawned = []
    monkeypatch.setattr(database, "_PROCESS_FRAMES", 100)  # the dev case's 500 frames count as long here
    monkeypatch.setattr(database._LocalProcesses, "__init__",
                        lambda self, workers: (spawned.append(workers), setattr(self, "workers", workers))[0])
    db = Database.create(tmp_path / "db.h5", sessions, progress=False)
    assert spawned == [min(database._cores(), database._MAX_PROCESSES)] * 2
    _assert_same(db, serial)


def test_db_create_and_add_on_a_local_cluster_give_the_serial_database(dask, sessions, serial, tmp_path, capsys):
    from facedisk.annotate import open_cluster
    from facedisk.capture import Database

    db = tmp_path / "db.h5"
    with open_cluster(workers=2) as cluster:
        assert main(["db", "create", str(db), str(sessions[0]), "--scheduler", cluster.address]) == 0
        assert main(["db", "add", str(db), str(sessions[1]), "--scheduler", cluster.address]) == 0
    assert f"added {sessions[1]}" in capsys.readouterr().out
    _assert_same(Database.open(db), serial)


def test_db_create_workers_makes_its_own_cluster(dask, sessions, serial, tmp_path):
    from facedisk.capture import Database

    db = tmp_path / "db.h5"
    assert main(["db", "create", str(db), *map(str, sessions), "--workers", "2"]) == 0
    _assert_same(Database.open(db), serial)


def test_bad_scheduler_address_is_one_line_and_writes_nothing(dask, sessions, tmp_path, capsys):
    db = tmp_path / "db.h5"
    assert main(["db", "create", str(db), str(sessions[0]), "--scheduler", "localhost"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expected an address such as tcp://HOST:PORT" in err
    assert not db.exists()


def test_a_missing_session_is_refused_before_any_cluster_starts(dask, sessions, tmp_path, capsys, monkeypatch):
    import facedisk.annotate

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(facedisk.annotate, "open_cluster", no_cluster)
    db = tmp_path / "db.h5"
    assert main(["db", "create", str(db), str(sessions[0]), str(tmp_path / "gone.h5"), "--workers", "2"]) == 2
    assert "gone.h5: no such session file" in capsys.readouterr().err
    assert not db.exists()

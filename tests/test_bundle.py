"""The model bundle: round trip, validation of every array, atomic replacement."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model._bundle import SCHEMA_VERSION, Bundle, load_bundle, save_bundle
from facedisk.model._disk import ControlDisk
from facedisk.model._disk_synthetic import planted_space


@pytest.fixture(scope="module")
def disk():
    sp = planted_space(n_directions=5, dim=8, seed=3, n_per_direction=40, n_mixture=10)
    return ControlDisk.from_estimate(sp.params, k=6)


def test_round_trip(disk, tmp_path):
    path = save_bundle(tmp_path / "b.h5", disk, metadata={"inputs": [{"path": "x.h5", "sha256": "ab" * 32}],
                                                          "parameters": {"k": 6}, "timings": {"total_s": 1.5}})
    b = load_bundle(path)
    assert isinstance(b, Bundle) and b.model is None
    xy = np.array([[0.0, 0.0], [0.3, -0.4], [-0.9, 0.1]])
    assert_allclose(b.disk.disk(xy), disk.disk(xy), atol=1e-12)
    for name in ControlDisk._ARRAYS:
        assert_allclose(getattr(b.disk, name), getattr(disk, name))
    assert b.disk.tour_proven_optimal == disk.tour_proven_optimal
    assert b.disk.notes == disk.notes
    assert b.metadata["parameters"] == {"k": 6}
    assert b.metadata["versions"]["numpy"] == np.__version__
    s = b.summary()
    json.dumps(s)
    assert s["n_directions"] == disk.n_directions and s["hull_size"] == len(disk.hull_indices)
    assert s["tour_gap"] == disk.tour_gap
    with h5py.File(path, "r") as f:
        assert f.attrs["schema_version"] == SCHEMA_VERSION
        assert f["disk"].attrs["schema_version"] == SCHEMA_VERSION
    with pytest.raises(ValueError, match="no appearance model"):
        b.synthesize([0, 0])


def test_replace_is_atomic_and_never_clobbers_other_files(disk, tmp_path):
    path = tmp_path / "b.h5"
    save_bundle(path, disk)
    save_bundle(path, disk, metadata={"again": True})
    assert load_bundle(path).metadata["again"] is True
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.h5"]
    other = tmp_path / "session.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "facedisk-session"
    with pytest.raises(FileExistsError, match="not a facedisk bundle"):
        save_bundle(other, disk)
    with h5py.File(other, "r") as f:
        assert f.attrs["format"] == "facedisk-session"


def _corrupt(src, dst, fn):
    import shutil

    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        fn(f)
    return dst


@pytest.mark.parametrize("name,fn,match", [
    ("nan", lambda f: f["disk/cm2_values"].__setitem__((0, 0), np.nan), "cm2_values.*non-finite"),
    ("shape", lambda f: (f["disk"].__delitem__("angles"), f["disk"].create_dataset("angles", data=np.zeros(2))),
     "angles"),
    ("missing", lambda f: f["disk"].__delitem__("tour"), "missing array /disk/tour"),
    ("dtype", lambda f: (f["disk"].__delitem__("tour"), f["disk"].create_dataset("tour", data=np.array([b"a"] * 3))),
     "tour.*not a numeric"),
    ("index", lambda f: f["disk/extreme_indices"].__setitem__(0, 10**6), "extreme_indices"),
    ("schema", lambda f: f.attrs.__setitem__("schema_version", 99), "schema_version 99"),
    ("format", lambda f: f.attrs.__setitem__("format", "other"), "not a facedisk bundle"),
])
def test_load_names_the_problem(disk, tmp_path, name, fn, match):
    good = save_bundle(tmp_path / "good.h5", disk)
    bad = _corrupt(good, tmp_path / f"bad_{name}.h5", fn)
    with pytest.raises(ValueError, match=match) as err:
        load_bundle(bad)
    assert str(bad) in str(err.value)


def test_load_missing_and_not_hdf5(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such bundle"):
        load_bundle(tmp_path / "none.h5")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    with pytest.raises(ValueError, match="not an HDF5 file"):
        load_bundle(junk)

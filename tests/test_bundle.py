"""The model bundle: round trip, validation of every array, atomic replacement."""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import (MIN_SAMPLES, BuildOptions, Bundle, ControlDisk, build_bundle, load_bundle,
                            prepare_bundle_path, save_bundle)
from facedisk.model._bundle import SCHEMA_VERSION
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


def test_in_memory_bundle_saves_once_and_summarises_as_loaded(disk, tmp_path):
    md = {"inputs": [{"path": "x.h5"}], "parameters": {"k": 6, "shape": (1, 2)}, "timings": {"total_s": np.float64(2)},
          "key_expression_claim": {"key_unexplained": np.float32(0.25), "random_unexplained": float("nan")}}
    b = Bundle(disk, metadata=md)
    assert b.path is None
    path = b.save(tmp_path / "b.h5")
    assert b.path == path and "versions" in b.metadata
    loaded = load_bundle(path)
    assert b.summary() == loaded.summary()  # JSON-normalised like the file's (tuples, numpy scalars, NaN)
    json.dumps(b.summary())
    assert sorted(p.name for p in path.parent.iterdir()) == ["b.h5"]


def _strict(constant):
    raise ValueError(f"not strict JSON: {constant}")


def test_metadata_is_written_as_strict_json(disk, tmp_path):
    """A numpy infinity or NaN in the metadata is written as null, as a Python one is (it was ``Infinity``)."""
    md = {"a": np.float64(np.inf), "b": [np.float32(np.nan), -np.inf], "c": np.int64(3)}
    path = Bundle(disk, metadata=md).save(tmp_path / "b.h5")
    with h5py.File(path) as f:
        written = json.loads(f["metadata"].attrs["json"], parse_constant=_strict)
    assert (written["a"], written["b"], written["c"]) == (None, [None, None], 3)
    assert load_bundle(path).metadata["a"] is None


def test_bundle_checks_its_parts(disk):
    with pytest.raises(ValueError, match="disk: expected a ControlDisk, got str"):
        Bundle("disk")

    class Model:
        n_params = disk.n_params + 1

    with pytest.raises(ValueError, match="model: has"):
        Bundle(disk, model=Model())
    with pytest.raises(ValueError, match="labels: expected an EmotionLabels or None, got str"):
        Bundle(disk, labels="anger")  # was an AttributeError on saving
    with pytest.raises(ValueError, match="avatars: expected a dict of names to Avatar, got list"):
        Bundle(disk, avatars=["cartoon"])


def test_save_labels_refuses_what_is_not_labels(disk, tmp_path):
    from facedisk.model import save_labels

    path = Bundle(disk).save(tmp_path / "b.h5")
    before = path.read_bytes()
    with pytest.raises(ValueError, match="labels: expected an EmotionLabels, got dict"):
        save_labels(path, {"direction": {0: "anger"}})
    assert path.read_bytes() == before


def test_prepare_bundle_path(disk, tmp_path):
    out = prepare_bundle_path(tmp_path / "a" / "b" / "bundle.h5")
    assert out.parent.is_dir() and not out.exists()
    save_bundle(out, disk)
    assert prepare_bundle_path(out) == out  # a bundle may be replaced
    other = tmp_path / "notes.h5"
    other.write_bytes(b"keep me")
    with pytest.raises(FileExistsError, match="not a facedisk bundle"):
        prepare_bundle_path(other)
    assert other.read_bytes() == b"keep me"


@pytest.mark.parametrize("kw,match", [
    ({"k": 0}, "k: expected a positive integer, got 0"),
    ({"size": -4}, re.escape("size: expected a side in pixels in [16, 512], got -4")),
    ({"size": 5000}, re.escape("size: expected a side in pixels in [16, 512], got 5000")),  # 52 GiB at the first chunk
    ({"size": 96.0}, re.escape("size: expected a side in pixels in [16, 512], got 96.0")),
    ({"n_key": 2.5}, "n_key: expected a positive integer, got 2.5"),
    ({"k": True}, "k: expected a positive integer, got True"),
    ({"color": "bgr"}, "color: expected 'rgb' or 'grey', got 'bgr'"),
    ({"bandwidth": float("nan")}, "bandwidth: expected a positive number"),
    ({"bandwidth": 0.0}, "bandwidth: expected a positive number"),
])
def test_build_options_refuse_meaningless_values(kw, match):
    with pytest.raises(ValueError, match=match):
        BuildOptions(**kw)
    with pytest.raises(ValueError, match=match):  # before any image is read
        build_bundle(_no_images, np.zeros((MIN_SAMPLES, 3, 2)), **kw)


def test_build_options_are_the_defaults_of_build_bundle():
    import inspect

    params = inspect.signature(build_bundle).parameters
    for name, value in vars(BuildOptions()).items():
        assert params[name].default == value, name
    assert BuildOptions().parameters() == {"k": 8, "size": 96, "color": "rgb", "n_key": 27, "bandwidth": None}


def _no_images(rows):
    raise AssertionError("no image may be read when the inputs are refused")


@pytest.mark.parametrize("args,kw,match", [
    ((np.zeros((20, 3)),), {}, r"landmarks: expected an \(N, P, 2\) array, got shape \(20, 3\)"),
    ((np.full((20, 3, 2), np.nan),), {}, "landmarks: expected finite coordinates"),
    ((np.zeros((MIN_SAMPLES - 1, 3, 2)),), {}, f"at least {MIN_SAMPLES} samples .*got {MIN_SAMPLES - 1}"),
    ((np.zeros((20, 3, 2)),), {"neutral": 20}, r"neutral: expected a sample row in \[0, 20\), got 20"),
    ((np.zeros((20, 3, 2)),), {"provenance": {"input": []}}, "provenance: expected keys among .* got input"),
    ((np.zeros((20, 3, 2)),), {"provenance": {"samples": {"frame": np.arange(3)}}},
     r"samples\['frame'\] expected shape \(20,\)"),
])
def test_build_bundle_refuses_bad_inputs_before_reading_images(args, kw, match):
    with pytest.raises(ValueError, match=match):
        build_bundle(_no_images, *args, **kw)


def test_build_bundle_counts_a_sequence_of_images():
    with pytest.raises(ValueError, match="images: expected 20 images .* got 3"):
        build_bundle([np.zeros((8, 8, 3), np.uint8)] * 3, np.zeros((20, 3, 2)))


def test_save_names_a_missing_folder_not_its_temporary_file(disk, tmp_path):
    """h5py's error named the hidden temporary file ('.b.h5.tmp-PID'), not the folder that is missing."""
    with pytest.raises(FileNotFoundError, match=r"missing: no such folder \(for b\.h5\)"):
        save_bundle(tmp_path / "missing" / "b.h5", disk)

"""A bundle's integrity: the arrays each part needs are checked on load, and a content checksum stamped
by every writer (save, labels, avatars) tells a damaged or edited file from an intact one."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from numpy.testing import assert_array_equal
from test_bundle import _corrupt
from test_cli_build import _drawn_face
from test_reliability import _one_line

from facedisk.cli import main
from facedisk.model import Avatar, EmotionLabels, add_avatar, load_bundle, save_labels
from facedisk.model._bundle import CHECKSUM_ATTR

XY = [0.3, 0.2]


@pytest.fixture(scope="module")
def bundle(drawn_bundle, tmp_path_factory):
    """A bundle written by this facedisk (the drawn-face build, one direction labelled), and a face of it."""
    b = load_bundle(drawn_bundle)
    b.labels = EmotionLabels().labelled("direction", 0, "joy", by="test")
    path = b.save(tmp_path_factory.mktemp("integrity") / "B.h5")
    return path, load_bundle(path).synthesize(XY)[0]


def _flip_stored_bit(f):
    """Flip the lowest mantissa bit of a texture component where it lies in the file (the value stays finite)."""
    ds = f["appearance_model/texture/components"]
    at = ds.id.get_offset() + ds.dtype.itemsize * 7  # little-endian: the first byte holds the lowest bits
    name = f.filename
    f.close()
    with open(name, "r+b") as fh:
        fh.seek(at)
        byte = fh.read(1)[0]
        fh.seek(at)
        fh.write(bytes([byte ^ 1]))


def _replace(name, data):
    return lambda f: (f.__delitem__(name), f.create_dataset(name, data=data))


def _set(name, index, value):
    return lambda f: f[name].__setitem__(index, value)


def _attr(group, name, fn):
    return lambda f: f[group].attrs.__setitem__(name, fn(f[group].attrs[name]))


#: Damage done to a copy of the bundle: (what, the words of the one-line error after the file's name).
DAMAGE = {
    "nan_texture": (_set("appearance_model/texture/components", (1, slice(None)), np.nan),
                    "/appearance_model/texture/components: expected finite numbers, got"),
    "deleted_offsets": (lambda f: f["appearance_model/texture"].__delitem__("offsets"),
                        "/appearance_model/texture/offsets: expected an array of shape (N, C) = ("),
    "eigenvalues_shape": (lambda f: _replace("appearance_model/eigenvalues", np.zeros((f["disk/neutral"].size - 1,
                                                                                      2)))(f),
                          "/appearance_model/eigenvalues: expected shape (n,) = ("),
    "labels_dtype": (_replace("labels/direction_free", np.array(["x"], dtype=h5py.string_dtype())),
                     "/labels/direction_free: expected integers or booleans, got dtype object"),
    "flipped_bit": (_flip_stored_bit, "checksum does not match"),
    "shape_weight_edited": (_attr("appearance_model", "shape_weight", lambda v: v * 1.001), "checksum does not match"),
    "disk_value_edited": (_set("disk/cm2_values", (0, 0), 0.5), "checksum does not match"),
    "created_edited": (lambda f: f.attrs.__setitem__("created_utc", "2000-01-01T00:00:00Z"), "checksum does not match"),
}


@pytest.mark.parametrize("case", DAMAGE)
def test_damage_is_refused_in_one_line_naming_the_file(bundle, tmp_path, case, capsys):
    damage, needle = DAMAGE[case]
    bad = _corrupt(bundle[0], tmp_path / f"{case}.h5", damage)
    with pytest.raises(ValueError) as err:
        load_bundle(bad)
    _one_line(str(err.value), bad, needle)
    assert main(["synth", str(bad), "--at", "0.3,0.2", "--out", str(tmp_path / "face.png")]) == 2
    _one_line(capsys.readouterr().err, bad, needle)
    assert not (tmp_path / "face.png").exists()


def test_an_intact_bundle_loads_and_synthesizes_the_same(bundle, drawn_bundle, tmp_path):
    path, face = bundle
    with h5py.File(path, "r") as f:
        digest = f.attrs[CHECKSUM_ATTR]
    assert isinstance(digest, str) and len(digest) == 64 and not digest.strip("0123456789abcdef")
    assert_array_equal(load_bundle(drawn_bundle).synthesize(XY)[0], face)
    again = load_bundle(path).save(tmp_path / "again.h5")
    assert_array_equal(load_bundle(again).synthesize(XY)[0], face)
    assert main(["synth", str(again), "--at", "0.3,0.2", "--out", str(tmp_path / "face.png")]) == 0


def test_a_bundle_without_checksum_loads_as_an_old_one(bundle, tmp_path):
    path, face = bundle
    old = _corrupt(path, tmp_path / "old.h5", lambda f: f.attrs.__delitem__(CHECKSUM_ATTR))
    assert_array_equal(load_bundle(old).synthesize(XY)[0], face)
    edited = _corrupt(old, tmp_path / "edited.h5", _set("disk/cm2_values", (0, 0), 0.5))
    assert load_bundle(edited).disk.cm2_values[0, 0] == 0.5  # nothing to check it against
    save_labels(old, EmotionLabels().labelled("direction", 0, "anger", by="test"))  # a writer stamps one
    with h5py.File(old, "r") as f:
        assert CHECKSUM_ATTR in f.attrs
    assert load_bundle(old).labels.names("direction", 1) == ["anger"]


def test_a_malformed_checksum_is_named(bundle, tmp_path):
    bad = _corrupt(bundle[0], tmp_path / "bad.h5", lambda f: f.attrs.__setitem__(CHECKSUM_ATTR, "abc"))
    with pytest.raises(ValueError) as err:
        load_bundle(bad)
    _one_line(str(err.value), bad, f"attribute '{CHECKSUM_ATTR}' is 'abc'; expected a SHA-256 hex digest")


def test_labels_added_after_saving_keep_it_loadable(bundle, tmp_path, capsys):
    path = shutil.copy(bundle[0], tmp_path / "B.h5")
    assert main(["label", str(path), "--direction", "1", "anger", "--by", "test"]) == 0
    assert load_bundle(path).labels.names("direction", 2) == ["joy", "anger"]
    save_labels(path, EmotionLabels())  # every label removed
    assert load_bundle(path).labels is None
    save_labels(path, EmotionLabels().labelled("direction", 1, "anger", by="test"))
    # the new checksum covers the labels
    bad = _corrupt(path, tmp_path / "bad.h5", _set("labels/direction_name", 0, "fear"))
    with pytest.raises(ValueError, match="checksum does not match"):
        load_bundle(bad)


@pytest.fixture(scope="module")
def avatar(bundle, drawn_bundle):
    """An avatar of the drawn faces (their green version) on the bundle's disk."""
    disk = load_bundle(bundle[0]).disk
    with np.load(drawn_bundle.parent / "drawn_truth.npz") as z:
        landmarks = z["landmarks"].astype(np.float64)[disk.key_indices]
    images = [_drawn_face(s, 128, avatar=True) for s in landmarks]
    return Avatar.from_estimate(disk, images, landmarks, name="toon", size=48)


def test_avatars_added_after_saving_keep_it_loadable(bundle, avatar, tmp_path):
    path = add_avatar(shutil.copy(bundle[0], tmp_path / "B.h5"), avatar)
    face = load_bundle(path).face("toon").synthesize(XY)[0]
    add_avatar(path, avatar, replace=True)
    assert_array_equal(load_bundle(path).face("toon").synthesize(XY)[0], face)
    for name, damage, needle in [
        ("cv", _replace("avatars/toon/cv_error", np.zeros((3, 2))), "/avatars/toon/cv_error: expected shape (G,)"),
        ("model", _set("avatars/toon/appearance_model/texture/mean", 0, np.inf),
         "/avatars/toon/appearance_model/texture/mean: expected finite numbers, got 1 NaN or infinite"),
        ("edited", _set("avatars/toon/cm1_values", (0, 0), 0.25), "checksum does not match"),
    ]:
        bad = _corrupt(path, tmp_path / f"{name}.h5", damage)
        with pytest.raises(ValueError) as err:
            load_bundle(bad)
        _one_line(str(err.value), bad, needle)

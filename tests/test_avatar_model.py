"""CM1 on a planted appearance space (fast, no video): a linear avatar is recovered exactly by the transfer,
at the anchors by both methods; the A-database's working order; the faces' interface; avatar names."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import ControlDisk, a_database_entries, fit_cm1
from facedisk.model._disk import disk_path
from facedisk.model._disk_synthetic import planted_space


@pytest.fixture(scope="module")
def disk():
    space = planted_space(n_directions=6, dim=10, seed=1)
    return ControlDisk.from_estimate(space.params, k=6, mixture_tol=0.25)


@pytest.fixture(scope="module")
def linear_avatar(disk):
    """The avatar's key expressions: a planted linear map of the actor's (its appearance space has 7 dims)."""
    rng = np.random.default_rng(3)
    M = rng.standard_normal((disk.n_params, 7))
    off = rng.standard_normal(7)
    return M, off, disk.params[disk.key_indices] @ M + off


def test_transfer_recovers_a_linear_avatar_everywhere(disk, linear_avatar):
    M, off, A = linear_avatar
    cm1, s, grid, err = fit_cm1(disk, A)
    assert s == disk.smoothing and len(cm1.points) == len(disk.cm2_points)
    xy = np.vstack([disk_path([[0.3, 0.2], [-0.4, 0.5], [0.1, -0.7], [0.9, 0.1]], frames_per_segment=15),
                    disk.direction_xy])
    scale = np.linalg.norm(A - A[0], axis=1).mean()
    # CM1 = the avatar's version of CM2's face at every point (the planted map is linear in the key span)
    assert_allclose(cm1(xy), disk.disk(xy) @ M + off, atol=1e-6 * scale)
    assert len(grid) == len(err)


def test_keys_reproduce_the_anchors(disk, linear_avatar):
    M, off, A = linear_avatar
    cm1, s, _, _ = fit_cm1(disk, A, method="keys")
    pts = np.concatenate([np.zeros((1, 2)), 0.5 * disk.direction_xy, disk.direction_xy])
    scale = np.linalg.norm(A - A[0], axis=1).mean()
    assert np.linalg.norm(cm1(pts) - disk.piecewise_linear(pts) @ M - off, axis=1).max() < 0.05 * scale
    with pytest.raises(ValueError, match="one row per key expression"):
        fit_cm1(disk, A[:-1])
    with pytest.raises(ValueError, match="method: expected one of"):
        fit_cm1(disk, A, method="linear")
    # CM1's smoothing is checked as CM2's is (ControlDisk.from_estimate, ControlDisk.avatar_mapping)
    from facedisk.model._avatar import AvatarOptions

    for bad in (-1.0, np.nan):
        with pytest.raises(ValueError, match=rf"^smoothing: expected a number >= 0, got {bad!r}"):
            fit_cm1(disk, A, smoothing=bad)
        with pytest.raises(ValueError, match=rf"^smoothing: expected 'cv', None or a number >= 0, got {bad!r}"):
            AvatarOptions(smoothing=bad)


def test_working_order_of_the_a_database(disk):
    entries = a_database_entries(disk)
    assert [e["key"] for e in entries][0] == 0 and entries[0]["xy"] == [0.0, 0.0]
    k = disk.n_directions
    rims = entries[1:k + 1]
    assert [e["kind"] for e in rims] == ["direction"] * k
    assert sorted(e["direction"] for e in rims) == list(range(k))
    assert np.all(np.diff([e["angle_deg"] for e in rims]) > 0)  # round the disk
    assert sorted(e["key"] for e in entries) == list(range(len(disk.key_indices)))
    assert [e["id"] for e in entries] == [f"{e['kind']}_{i:02d}" for i, e in enumerate(entries)]
    for e in rims:
        assert_allclose(e["xy"], disk.direction_xy[e["direction"]])


def test_avatar_names():
    from facedisk.model import Avatar

    assert Avatar.check_name("toon_2.b") == "toon_2.b"
    for bad in ("actor", "both", "2toon", "a b", "", "x" * 70):
        with pytest.raises(ValueError, match="name: expected a letter"):
            Avatar.check_name(bad)


def test_bad_options_images_and_outputs_are_refused_by_name(disk, linear_avatar, tmp_path):
    """cv_folds 0 warned (divide by zero) and 1 or -2 passed; side_by_side wrapped 300.0 to 44 and overlapped
    images at a negative gap; animate_faces made every frame (10**9 a segment: a hang) before it read the path."""
    from facedisk.model import AvatarOptions, Face, animate_faces, side_by_side

    _, _, A = linear_avatar
    for bad in (0, 1, -2, 2.5):
        with pytest.raises(ValueError, match=rf"^cv_folds: expected an integer >= 2, got {bad!r}"):
            fit_cm1(disk, A, cv_folds=bad)
    for size in (10**9, 4096):  # 4096: a MemoryError past 20 GB after 2 minutes, on 27 drawings
        with pytest.raises(ValueError, match=rf"^size: expected a side in pixels in \[16, 2048\], got {size}"):
            AvatarOptions(size=size)
    grey = np.zeros((4, 4), np.uint8)
    assert side_by_side([grey, grey[:3]]).shape == (4, 12, 3)
    for images, kw, match in (([], {}, r"^images: expected at least one image, got none"),
                              ([np.full((4, 4), 300.0)], {}, r"^images\[0\]: expected an \(H, W\) or \(H, W, 3\) uint8"),
                              ([grey, grey], {"gap": -3}, r"^gap: expected an integer in \[0, 4096\], got -3"),
                              ([grey], {"background": 300}, r"^background: expected an integer in \[0, 255\]")):
        with pytest.raises(ValueError, match=match):
            side_by_side(images, **kw)

    made = []

    class Counting:
        n_points = 1

        def render(self, c, size):
            made.append(1)
            return np.zeros(size, np.uint8)

    face = Face("f", Counting(), lambda xy: np.zeros((len(xy), 1)))
    wp = [[0, 0], [0.5, 0]]
    for path, kw, err in ((tmp_path, {}, IsADirectoryError), (tmp_path / "no" / "a.gif", {}, FileNotFoundError),
                          (tmp_path / "a.txt", {}, ValueError), (tmp_path / "a.gif", {"fps": "25"}, ValueError),
                          (tmp_path / "a.gif", {"frames_per_segment": 10**9}, ValueError)):
        with pytest.raises(err):
            animate_faces([face], wp, path, size=(8, 8), **kw)
    assert made == []
    assert animate_faces([face], wp, tmp_path / "a.gif", frames_per_segment=2, size=(8, 8)).is_file()

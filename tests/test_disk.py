"""The control disk on a planted appearance space (known neutral, directions, mixtures)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model._disk import (
    ControlDisk,
    disk_path,
    estimate_neutral,
    key_expression_reconstruction,
    select_key_expressions,
    write_animation,
)
from facedisk.model._disk_synthetic import planted_space


@pytest.fixture(scope="module")
def space():
    return planted_space(n_directions=6, dim=10, seed=1)


@pytest.fixture(scope="module")
def disk(space):
    # the planted mixtures lie inside the triangles of their components: the transitional rule drops them
    return ControlDisk.from_estimate(space.params, k=6, mixture_tol=0.25)


def test_transitional_rule_off_keeps_mixture_directions(space, disk):
    every = ControlDisk.from_estimate(space.params, k=6, place_samples=False)
    assert every.n_directions >= disk.n_directions
    cos = every.directions @ space.directions.T
    assert len(set(cos.argmax(1))) == 6  # every planted direction still found


def _match(disk, space):
    cos = disk.directions @ space.directions.T
    return cos.argmax(1), cos.max(1)


def test_recovers_planted_directions(disk, space):
    assert disk.n_directions == 6
    match, cos = _match(disk, space)
    assert sorted(match) == list(range(6))
    assert cos.min() > 0.98
    # each extreme is the planted extreme (up to the noise)
    ext = space.extremes[match]
    scale = np.linalg.norm(space.extremes - space.params[0], axis=1).mean()
    assert np.linalg.norm(disk.extremes - ext, axis=1).max() < 0.15 * scale


def test_neutral_is_estimated_in_the_neutral_cloud(disk, space):
    assert space.activations[disk.neutral_index].sum() == 0
    i = estimate_neutral(space.params, k=6)
    assert i == disk.neutral_index
    given = ControlDisk.from_estimate(space.params, k=6, neutral=0, place_samples=False, mixture_tol=0.25)
    assert given.neutral_index == 0
    assert_allclose(given.neutral, space.params[0])


def test_tour_is_optimal_and_embedding_follows_equation_4(disk):
    A = disk.angle_matrix
    n = len(A)
    best = min(sum(A[t[i], t[(i + 1) % n]] for i in range(n)) for t in ((0,) + p for p in itertools.permutations(range(1, n))))
    assert_allclose(disk.tour_cost, best, rtol=1e-9)
    assert disk.tour_proven_optimal
    # gaps along the tour proportional to the tour's angles, summing to 2 pi
    t = disk.tour
    gaps = np.mod(disk.angles[np.roll(t, -1)] - disk.angles[t], 2 * np.pi)
    gaps[gaps == 0] = 2 * np.pi
    assert_allclose(gaps.sum(), 2 * np.pi, atol=1e-9)
    assert_allclose(gaps, 2 * np.pi * A[t, np.roll(t, -1)] / disk.tour_cost, atol=1e-9)


def test_planted_cycle_is_the_tour(disk, space):
    match, _ = _match(disk, space)
    planted = match[disk.tour]  # planted labels in tour order
    k = int(np.flatnonzero(planted == 0)[0])
    seq = np.roll(planted, -k)
    assert list(seq) in (list(range(6)), [0, 5, 4, 3, 2, 1])


def test_disk_centre_and_extremes(disk):
    ext = float(disk.extents.mean())
    assert np.linalg.norm(disk.disk([0.0, 0.0]) - disk.neutral) < 0.03 * ext
    err = np.linalg.norm(disk.disk(disk.direction_xy) - disk.extremes, axis=1)
    assert err.max() < 0.05 * ext
    # outside the disk = on the rim
    assert_allclose(disk.disk([2.0, 0.0]), disk.disk([1.0, 0.0]))


def test_piecewise_linear_is_exact_and_locate_inverts_it(disk):
    assert_allclose(disk.piecewise_linear(disk.direction_xy), disk.extremes, atol=1e-9)
    assert_allclose(disk.piecewise_linear(np.zeros(2)), disk.neutral, atol=1e-12)
    rng = np.random.default_rng(0)
    r = np.sqrt(rng.uniform(0.05, 0.95, 200))
    phi = rng.uniform(0, 2 * np.pi, 200)
    xy = np.stack([r * np.cos(phi), r * np.sin(phi)], 1)
    back, res = disk.locate(disk.piecewise_linear(xy))
    assert_allclose(back, xy, atol=1e-6)
    assert res.max() < 1e-6


def test_mixtures_sit_between_their_components(disk, space):
    match, _ = _match(disk, space)
    ours = {int(p): j for j, p in enumerate(match)}
    ok = total = 0
    for i, j in space.mixtures:
        rows = np.flatnonzero((space.activations[:, i] > 0) & (space.activations[:, j] > 0))
        xy, _ = disk.locate(space.params[rows])
        phi = np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2 * np.pi)
        a, b = disk.angles[ours[int(i)]], disk.angles[ours[int(j)]]
        lo, width = (a, np.mod(b - a, 2 * np.pi)) if np.mod(b - a, 2 * np.pi) < np.pi else (b, np.mod(a - b, 2 * np.pi))
        inside = np.mod(phi - lo, 2 * np.pi) <= width + 1e-9
        ok += inside.sum()
        total += len(rows)
    assert ok / total > 0.9


def test_direction_purity(disk, space):
    """Each direction's nearest samples are dominated by one planted expression."""
    V = space.params - disk.neutral
    n = np.linalg.norm(V, axis=1)
    cos = (V / np.maximum(n, 1e-12)[:, None]) @ disk.directions.T
    moving = n > 0.3 * disk.extents.mean()
    label = space.activations.argmax(1)
    for j in range(disk.n_directions):
        near = np.argsort(-np.where(moving, cos[:, j], -2))[:30]
        assert np.bincount(label[near]).max() / 30 >= 0.8


def test_key_expressions(disk, space):
    key = disk.key_indices
    assert key[0] == disk.neutral_index
    assert set(disk.extreme_indices) <= set(key)
    assert len(key) == len(set(key)) <= 27
    assert set(key[1:]) <= set(disk.hull_indices)
    seven = select_key_expressions(space.params, disk.neutral_index, disk.hull_indices,
                                   required=disk.extreme_indices, n_key=7)
    assert set(seven) == {disk.neutral_index, *disk.extreme_indices}
    claim = key_expression_reconstruction(space.params, seven, neutral_index=disk.neutral_index,
                                          model_unexplained=0.1)
    assert claim["pca_unexplained"] <= claim["key_unexplained"] + 1e-12
    assert claim["key_unexplained"] < 0.05
    assert claim["key_unexplained"] < claim["random_unexplained"]
    assert 0.1 <= claim["key_model_unexplained_of_data"] < 0.15
    few = select_key_expressions(space.params, 0, disk.hull_indices, n_key=4)
    assert len(few) == 4 and few[0] == 0


def test_cm2_smoothing_cross_validated_and_residuals(disk):
    assert len(disk.cv_error) == len(disk.cv_smoothing) > 3
    best = disk.cv_error.min()
    assert disk.cv_error[list(disk.cv_smoothing).index(disk.smoothing)] <= 1.1 * best
    assert disk.smoothing == disk.cv_smoothing[disk.cv_error <= 1.1 * best].max()
    res = disk.residuals()
    assert res["anchors_median"] < 0.05
    assert res["n_sample_cells"] > 20
    assert 0.5 < disk.placed_fraction <= 1


def test_tps_is_smoother_than_piecewise_linear(disk):
    cont = disk.continuity(n=360)
    assert cont["tps"]["circle_kink"] < cont["piecewise_linear"]["circle_kink"]
    for name in ("tps", "piecewise_linear"):
        assert 0.2 < cont[name]["circle_max_step"] < 5


def test_cm1_with_a_second_appearance_model(disk, space):
    rng = np.random.default_rng(3)
    M = rng.standard_normal((space.params.shape[1], 7))
    off = rng.standard_normal(7)
    avatar = space.params[disk.key_indices] @ M + off  # the avatar's versions of the key expressions
    cm1 = disk.avatar_mapping(avatar)
    pts = np.concatenate([np.zeros((1, 2)), 0.5 * disk.direction_xy, disk.direction_xy])
    want = disk.piecewise_linear(pts) @ M + off
    scale = np.linalg.norm(avatar - avatar[0], axis=1).mean()
    assert np.linalg.norm(cm1(pts) - want, axis=1).max() < 0.05 * scale
    # between the anchors both mappings address corresponding faces
    xy = disk_path([[0.3, 0.2], [-0.4, 0.5], [0.1, -0.7]], frames_per_segment=10)
    assert np.linalg.norm(cm1(xy) - disk.disk(xy) @ M - off, axis=1).max() < 0.25 * scale
    with pytest.raises(ValueError, match="one row per key expression"):
        disk.avatar_mapping(avatar[:-1])
    # the smoothing is checked as ControlDisk.from_estimate checks it
    for bad in (np.nan, -1, np.inf):
        with pytest.raises(ValueError, match=rf"^smoothing: expected a number >= 0, got {bad!r}"):
            disk.avatar_mapping(avatar, smoothing=bad)
        with pytest.raises(ValueError, match=rf"^smoothing: expected a number >= 0, got {bad!r}"):
            ControlDisk.from_estimate(space.params, k=6, mixture_tol=0.25, smoothing=bad)


def test_roundtrip_arrays(disk):
    arrays, attrs = disk.to_arrays()
    again = ControlDisk.from_arrays(arrays, attrs)
    xy = np.array([[0.1, 0.2], [-0.5, 0.3], [0.0, -0.99]])
    assert_allclose(again.disk(xy), disk.disk(xy), atol=1e-10)
    bad = dict(arrays, tour=np.array([0, 0, 1]))
    with pytest.raises(ValueError, match="tour"):
        ControlDisk.from_arrays(bad, attrs, source="x.h5")
    bad = dict(arrays, neutral=np.full(arrays["neutral"].shape, np.nan))
    with pytest.raises(ValueError, match="neutral.*non-finite"):
        ControlDisk.from_arrays(bad, attrs)


class _BlobModel:
    """A stand-in appearance model: renders c as a grey level and a moving disc."""

    n_params = 10

    def render(self, c, *, size=(48, 40)):
        h, w = size
        img = np.zeros((h, w, 3), np.uint8)
        y, x = np.mgrid[:h, :w]
        cx = w / 2 + 10 * np.tanh(c[0])
        img[(x - cx) ** 2 + (y - h / 2) ** 2 < 64] = (40, 180, 230)
        return img


def test_synthesis_still_and_animation(disk, tmp_path):
    model = _BlobModel()
    faces = disk.synthesize(model, [[0, 0], [0.9, 0.1]])
    assert len(faces) == 2 and faces[0].shape == (48, 40, 3) and faces[0].dtype == np.uint8
    xy = disk_path([[0, 0], [0.9, 0], [0, 0.9]], frames_per_segment=5)
    assert xy.shape == (11, 2)
    assert_allclose(xy[5], [0.9, 0])
    gif = disk.animate(model, [[0, 0], [0.9, 0], [0, 0.9]], tmp_path / "a.gif", frames_per_segment=5, fps=10)
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 11
    mp4 = disk.animate(model, [[0, 0], [0.9, 0]], tmp_path / "a.mp4", frames_per_segment=8)
    import cv2

    cap = cv2.VideoCapture(str(mp4))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == 9
    with pytest.raises(ValueError, match="suffix"):
        write_animation(faces, tmp_path / "a.txt")


def test_bad_input():
    with pytest.raises(ValueError, match="at least 12 samples"):
        ControlDisk.from_estimate(np.random.default_rng(0).standard_normal((5, 4)))
    bad = np.ones((50, 4))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ControlDisk.from_estimate(bad)
    with pytest.raises(ValueError, match="span 0 dimension"):
        ControlDisk.from_estimate(np.ones((50, 4)))
    with pytest.raises(ValueError, match=r"\(N, n_c\)"):
        ControlDisk.from_estimate(np.ones(50))


def test_fewer_than_three_directions_is_an_error():
    rng = np.random.default_rng(0)
    t = rng.uniform(-1, 1, 200)
    params = np.stack([t, 0.01 * rng.standard_normal(200), 0.01 * rng.standard_normal(200)], 1)
    params[0] = 0
    with pytest.raises(ValueError, match="direction"):
        ControlDisk.from_estimate(params, neutral=0, k=3)


def test_degenerate_hull_falls_back_to_the_spanned_subspace():
    sp = planted_space(n_directions=5, dim=4, seed=2, wobble=0.2)
    params = np.concatenate([sp.params, np.zeros((len(sp.params), 6))], 1)  # 4 of 10 dims used
    d = ControlDisk.from_estimate(params, k=8, place_samples=False, mixture_tol=0.25)
    assert any("degenerate" in n for n in d.notes)
    assert d.n_directions == 5


def test_duplicate_directions_are_merged():
    sp = planted_space(n_directions=6, dim=10, seed=4)
    dup = sp.activations[:, 5] > 0  # samples of direction 5, moved onto direction 4
    params = sp.params.copy()
    scale = 1 + 0.02 * np.random.default_rng(1).standard_normal(int(dup.sum()))
    params[dup] = sp.params[0] + scale[:, None] * (sp.extremes[4] - sp.params[0]) * sp.activations[dup, 5:6]
    d = ControlDisk.from_estimate(params, k=6, place_samples=False, mixture_tol=0.25)
    A = d.angle_matrix + np.eye(d.n_directions) * 9
    assert A.min() > 0.05
    assert d.n_directions == 5


def test_k_past_the_dimensions_is_noted_and_too_many_dimensions_are_named():
    sp = planted_space(n_directions=5, dim=8, seed=3, n_per_direction=40, n_mixture=10)
    disk = ControlDisk.from_estimate(sp.params, k=100)
    assert disk.k == 8 and "k: 100 hull dimensions asked for, the appearance space has 8: all 8 used" in disk.notes
    noise = np.random.default_rng(0).normal(size=(60, 40))  # every sample on the hull, no two directions alike
    with pytest.raises(ValueError, match=r"found only 0 dominant direction\(s\) among the \d+ hull samples \(of 60\) "
                                         r"in 40 dimensions; .*pass a smaller k"):
        ControlDisk.from_estimate(noise, k=40)

"""Spherical mean shift (model._meanshift) recovers planted clusters of directions."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.model import MeanShiftResult, spherical_mean_shift
from facedisk.model._meanshift import default_bandwidth


def _planted(rng, D, sizes, sigma, n_isolated, min_sep=0.7):
    centres = []
    while len(centres) < len(sizes) + n_isolated:
        c = rng.standard_normal(D)
        c /= np.linalg.norm(c)
        if all(np.arccos(np.clip(c @ d, -1, 1)) > min_sep for d in centres):
            centres.append(c)
    centres = np.array(centres)
    X, labels = [], []
    for k, s in enumerate(sizes):
        P = centres[k] + sigma * rng.standard_normal((s, D))
        X.append(P / np.linalg.norm(P, axis=1)[:, None])
        labels += [k] * s
    for k in range(n_isolated):
        X.append(centres[len(sizes) + k][None])
        labels.append(len(sizes) + k)
    return np.vstack(X), np.array(labels), centres


@pytest.mark.parametrize("D, sigma", [(3, 0.04), (8, 0.02), (30, 0.02)])
def test_recovers_planted_clusters_and_isolated_points(D, sigma):
    rng = np.random.default_rng(D)
    sizes = [30, 22, 15, 12, 8]
    X, truth, centres = _planted(rng, D, sizes, sigma, n_isolated=3)
    scale = 1.0 / np.linalg.norm(X, axis=1)[:, None]
    r = spherical_mean_shift(X * 3.0 * scale)  # any positive length
    assert isinstance(r, MeanShiftResult)
    assert r.modes.shape == (8, D)
    assert_allclose(np.linalg.norm(r.modes, axis=1), 1.0, atol=1e-12)
    # each planted cluster is exactly one mode, ordered by size
    for k, s in enumerate(sizes):
        assert_array_equal(np.unique(r.labels[truth == k]), [k])
        mean = X[truth == k].mean(axis=0)
        assert_allclose(r.modes[k], mean / np.linalg.norm(mean), atol=3 * sigma / np.sqrt(s) + 0.01)
    assert_array_equal(r.counts, sizes + [1, 1, 1])
    # isolated points are their own modes and their own representatives, unmoved
    for j in range(5, 8):
        members = np.flatnonzero(r.labels == j)
        assert members.size == 1 and r.representatives[j] == members[0]
        assert_allclose(r.modes[j], X[members[0]], atol=1e-9)
    # a representative is the member closest to its mode
    for j, rep in enumerate(r.representatives):
        members = np.flatnonzero(r.labels == j)
        assert rep == members[np.argmax(X[members] @ r.modes[j])]


def test_bandwidth_override_and_extremes():
    rng = np.random.default_rng(1)
    X, truth, _ = _planted(rng, 5, [20, 20, 20], 0.03, 0)
    r = spherical_mean_shift(X, bandwidth=5.0)  # wider than the sphere: one mode
    assert r.bandwidth == 5.0 and r.modes.shape[0] == 1
    r = spherical_mean_shift(X, bandwidth=1e-4)  # narrower than any gap: every point its own
    assert r.modes.shape[0] == 60
    assert 0.01 < default_bandwidth(X) < 0.3


def test_unpacks_as_modes_and_labels():
    X = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    modes, labels = spherical_mean_shift(X, bandwidth=0.1)
    assert_allclose(modes[labels], X, atol=1e-12)


def test_weights_pull_the_mode():
    X = np.array([[1.0, 0.0], [np.cos(0.1), np.sin(0.1)]])
    r = spherical_mean_shift(X, bandwidth=0.5, weights=[3.0, 1.0])
    assert r.modes.shape == (1, 2)
    angle = np.arctan2(r.modes[0, 1], r.modes[0, 0])
    assert 0.0 < angle < 0.05
    assert r.representatives[0] == 0


def test_weights_are_scale_free():
    rng = np.random.default_rng(1)
    X, truth, _ = _planted(rng, 3, [5, 5, 5, 5], 0.03, 0)
    plain = spherical_mean_shift(X)
    w = rng.uniform(0.5, 2.0, len(X))
    scaled = [spherical_mean_shift(X, weights=w * f) for f in (1.0, 1e-300 / 2, 1e300)]
    assert_array_equal(spherical_mean_shift(X, weights=np.full(len(X), 1e-320)).labels, plain.labels)
    for r in scaled[1:]:
        assert_array_equal(r.labels, scaled[0].labels)
        assert_allclose(r.modes, scaled[0].modes, atol=1e-12)
    for bad in (np.zeros(len(X)), np.r_[-1.0, np.ones(len(X) - 1)], np.r_[np.inf, np.ones(len(X) - 1)]):
        with pytest.raises(ValueError, match="^weights: expected"):
            spherical_mean_shift(X, weights=bad)
    with pytest.raises(ValueError, match=r"^bandwidth: expected a number of radians >= 1e-06, got 1e-200"):
        spherical_mean_shift(X, bandwidth=1e-200)


def test_single_and_duplicate_directions():
    r = spherical_mean_shift([[0.0, 2.0, 0.0]])
    assert_allclose(r.modes, [[0.0, 1.0, 0.0]])
    assert_array_equal(r.labels, [0])
    r = spherical_mean_shift([[1.0, 0, 0]] * 4 + [[0, 0, 1.0]])
    assert r.modes.shape[0] == 2 and list(r.counts) == [4, 1]


@pytest.mark.parametrize("kwargs, match", [
    (dict(directions=[[0.0, 0.0], [1.0, 0.0]]), "non-zero"),
    (dict(directions=[[np.nan, 1.0]]), "finite"),
    (dict(directions=[1.0, 2.0]), r"\(N, D\)"),
    (dict(directions=[[1.0, 0.0]], bandwidth=0.0), "bandwidth"),
    (dict(directions=[[1.0, 0.0]], weights=[-1.0]), "weights"),
])
def test_validation(kwargs, match):
    directions = kwargs.pop("directions")
    with pytest.raises(ValueError, match=match):
        spherical_mean_shift(directions, **kwargs)

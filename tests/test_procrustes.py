"""Similarity alignment and generalized Procrustes: planted answers and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import generalized_procrustes, similarity_align
from facedisk.model._procrustes import apply_similarity, compose_similarity, invert_similarity


def _similarity(scale, angle, tx, ty):
    c, s = scale * np.cos(angle), scale * np.sin(angle)
    return np.array([[c, -s, tx], [s, c, ty]])


def test_similarity_align_recovers_planted_transform():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(30, 2)) * 50
    A = _similarity(1.7, 0.6, 12.0, -40.0)
    dst = apply_similarity(A, src)
    assert_allclose(similarity_align(src, dst), A, atol=1e-9)
    # noise: least squares still close; weights zero on an outlier remove its effect
    dst_out = dst.copy()
    dst_out[3] += 500
    w = np.ones(30)
    w[3] = 0
    assert_allclose(similarity_align(src, dst_out, weights=w), A, atol=1e-9)
    assert np.abs(similarity_align(src, dst_out) - A).max() > 1e-2


def test_similarity_align_is_least_squares():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(20, 2))
    dst = rng.normal(size=(20, 2))
    A = similarity_align(src, dst)
    best = np.sum((apply_similarity(A, src) - dst) ** 2)
    for _ in range(50):
        B = A + _similarity(1e-3, 0, 0, 0) * 0 + rng.normal(scale=1e-3, size=(2, 3)) * np.array([[1, 1, 1], [1, 1, 1]])
        B[1, 1], B[1, 0] = B[0, 0], -B[0, 1]  # stay a similarity
        assert np.sum((apply_similarity(B, src) - dst) ** 2) >= best - 1e-12


def test_similarity_helpers_roundtrip():
    A = _similarity(2.0, -0.3, 5, 7)
    B = _similarity(0.5, 1.1, -3, 2)
    x = np.array([[1.0, 2.0], [-4.0, 0.5]])
    assert_allclose(apply_similarity(compose_similarity(A, B), x), apply_similarity(A, apply_similarity(B, x)))
    assert_allclose(apply_similarity(invert_similarity(A), apply_similarity(A, x)), x, atol=1e-12)


def test_generalized_procrustes_recovers_planted_similarities():
    rng = np.random.default_rng(2)
    base = rng.normal(size=(25, 2))
    N = 40
    planted = np.array([_similarity(rng.uniform(0.5, 3), rng.uniform(-1, 1), *rng.uniform(-100, 100, 2))
                        for _ in range(N)])
    shapes = apply_similarity(planted, np.broadcast_to(base, (N, 25, 2)))
    shapes = shapes + rng.normal(scale=1e-3, size=shapes.shape)
    res = generalized_procrustes(shapes)
    aligned, mean, transforms = res[:3]
    assert res.converged
    assert_allclose(mean.mean(axis=0), 0, atol=1e-12)
    assert_allclose(np.linalg.norm(mean), 1.0, atol=1e-12)
    # every aligned shape is the mean (up to the noise)
    assert np.abs(aligned - mean).max() < 5e-3
    assert_allclose(apply_similarity(transforms, shapes), aligned, atol=1e-9)
    # the mean is the base shape under one similarity; transforms undo the planted ones up to it
    G = similarity_align(base, mean)
    assert_allclose(apply_similarity(G, base), mean, atol=2e-4)
    for T, P in zip(transforms, planted):
        assert_allclose(compose_similarity(T, P), G, atol=2e-3)
    # the orientation of the mean is that of the first shape
    R = similarity_align(shapes[0], mean)
    assert abs(np.arctan2(R[1, 0], R[0, 0])) < 1e-3


def test_generalized_procrustes_reference_orientation():
    rng = np.random.default_rng(3)
    shapes = rng.normal(size=(10, 8, 2)) * 0.05 + rng.normal(size=(8, 2))
    ref = apply_similarity(_similarity(1, 0.9, 0, 0), shapes[4])
    res = generalized_procrustes(shapes, reference=ref)
    R = similarity_align(ref, res.mean)
    assert abs(np.arctan2(R[1, 0], R[0, 0])) < 0.05


@pytest.mark.parametrize(
    "shapes, match",
    [
        (np.zeros((3, 5)), "shapes: expected a \\(N, P, 2\\)"),
        (np.zeros((3, 1, 2)), "at least 2 points"),
        (np.where(np.arange(30).reshape(3, 5, 2) == 7, np.nan, 1.0 * np.arange(30).reshape(3, 5, 2)), "NaN"),
        (np.ones((3, 5, 2)), "one place"),
    ],
)
def test_generalized_procrustes_bad_input(shapes, match):
    with pytest.raises(ValueError, match=match):
        generalized_procrustes(shapes)


def test_similarity_align_bad_input():
    with pytest.raises(ValueError, match="dst: expected the same shape"):
        similarity_align(np.zeros((4, 2)) + np.arange(4)[:, None], np.zeros((5, 2)))
    with pytest.raises(ValueError, match="src: .*NaN"):
        similarity_align(np.full((4, 2), np.nan), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="weights"):
        similarity_align(np.arange(8.0).reshape(4, 2), np.arange(8.0).reshape(4, 2), weights=[1, 1])
    with pytest.raises(ValueError, match="max_iter"):
        generalized_procrustes(np.random.default_rng(0).normal(size=(3, 4, 2)), max_iter=0)

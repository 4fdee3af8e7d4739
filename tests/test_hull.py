"""Exact convex-hull vertices (model._hull.extreme_points) against Qhull and planted answers."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from scipy.spatial import ConvexHull

from facedisk.model import extreme_points
from facedisk.model._hull import HullInfo


@pytest.mark.parametrize("D", [2, 3, 4, 5, 6])
def test_matches_qhull_gaussian(D):
    rng = np.random.default_rng(D)
    X = rng.standard_normal((400, D))
    assert_array_equal(extreme_points(X), np.sort(ConvexHull(X).vertices))


@pytest.mark.parametrize("D", [3, 5])
def test_matches_qhull_heavy_tailed_and_anisotropic(D):
    rng = np.random.default_rng(10 + D)
    X = rng.standard_t(3, size=(600, D)) * np.geomspace(10.0, 0.1, D)
    assert_array_equal(extreme_points(X), np.sort(ConvexHull(X).vertices))


def test_linprog_backend_agrees():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((200, 4))
    assert_array_equal(extreme_points(X, lp_backend="linprog"), np.sort(ConvexHull(X).vertices))


def test_batched_and_sequential_lp_agree_in_8d():
    rng = np.random.default_rng(7)
    X = np.vstack([rng.standard_normal((700, 8)), rng.standard_t(2, size=(300, 8))])
    a, info = extreme_points(X, return_info=True)
    assert info.lp_backend == "batch" and info.extra["n_fallback"] == 0
    assert_array_equal(a, extreme_points(X, lp_backend="highs"))


def test_unresolved_batch_tests_fall_back_to_highs():
    rng = np.random.default_rng(9)
    X = rng.standard_normal((300, 5))
    idx, info = extreme_points(X, max_iter=2, return_info=True)  # too few pivots to settle any test
    assert info.extra["n_fallback"] > 0 and info.lp_backend.startswith("batch+")
    assert_array_equal(idx, np.sort(ConvexHull(X).vertices))


def test_lattice_degenerate_faces():
    # {0, 1, 2}^6: 729 points, most on faces of the cube; only the 64 corners are vertices
    import itertools

    G = np.array(list(itertools.product(range(3), repeat=6)), dtype=float)
    perm = np.random.default_rng(0).permutation(len(G))
    idx = extreme_points(G[perm])
    corners = np.flatnonzero(np.all(G[perm] != 1, axis=1))
    assert_array_equal(idx, corners)


def test_scipy_bundled_highs_agrees(monkeypatch):
    import facedisk.model._hull as hull

    core = pytest.importorskip("scipy.optimize._highspy._core")
    monkeypatch.setattr(hull, "_highs_core", lambda: (core, "scipy-highs"))
    rng = np.random.default_rng(4)
    X = rng.standard_normal((300, 5))
    idx, info = extreme_points(X, lp_backend="highs", return_info=True)
    assert info.lp_backend == "scipy-highs"
    assert_array_equal(idx, np.sort(ConvexHull(X).vertices))


def test_planted_cube_with_interior_and_face_points():
    rng = np.random.default_rng(0)
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * 3, indexing="ij")).reshape(3, -1).T
    interior = rng.uniform(0.1, 0.9, size=(200, 3))
    face = np.c_[rng.uniform(0.1, 0.9, size=(30, 2)), np.ones(30)]  # on a facet, not corners
    edge_mid = np.array([[0.5, 0.0, 0.0], [1.0, 0.5, 1.0]])  # on edges, not corners
    X = np.vstack([interior, corners, face, edge_mid])
    perm = rng.permutation(len(X))
    idx = extreme_points(X[perm])
    assert_array_equal(np.sort(perm[idx]), np.arange(200, 208))


def test_duplicates_give_one_index_per_vertex():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    X = np.vstack([square, square, [[0.5, 0.5]], square[::-1]])
    assert_array_equal(extreme_points(X), [0, 1, 2, 3])


def test_near_duplicates_count_once():
    rng = np.random.default_rng(6)
    X = rng.standard_normal((80, 4))
    base = extreme_points(X)
    Y = np.vstack([X, X[base] + 1e-13 * rng.standard_normal((base.size, 4))])  # copies after the originals
    assert_array_equal(extreme_points(Y), base)


def test_one_dimensional_points():
    assert_array_equal(extreme_points([[3.0], [1.0], [2.0], [3.0]]), [0, 1])


def test_degenerate_subspace_and_raise():
    rng = np.random.default_rng(1)
    Z = rng.standard_normal((300, 3))
    basis = np.linalg.qr(rng.standard_normal((7, 3)))[0].T  # (3, 7)
    X = Z @ basis + rng.standard_normal(7)  # a 3-D affine subspace of R^7
    idx, info = extreme_points(X, return_info=True)
    assert isinstance(info, HullInfo) and info.rank == 3
    assert_array_equal(idx, np.sort(ConvexHull(Z).vertices))
    with pytest.raises(ValueError, match="affine rank 3"):
        extreme_points(X, degenerate="raise")


def test_small_and_trivial_inputs():
    assert_array_equal(extreme_points([[1.0, 2.0]]), [0])
    assert_array_equal(extreme_points([[1.0, 2.0]] * 5), [0])
    # collinear: only the two ends
    t = np.linspace(-1, 1, 9)
    assert_array_equal(extreme_points(np.c_[t, 2 * t, -t][[4, 0, 8, 3, 5]]), [1, 2])
    # N <= D + 1, in general position: every point
    rng = np.random.default_rng(2)
    assert_array_equal(extreme_points(rng.standard_normal((4, 6))), [0, 1, 2, 3])
    assert_array_equal(extreme_points(rng.standard_normal((7, 6))), np.arange(7))


def test_eight_d_matches_qhull_on_a_subset():
    rng = np.random.default_rng(8)
    X = rng.standard_normal((150, 8))
    assert_array_equal(extreme_points(X), np.sort(ConvexHull(X).vertices))


def test_high_dimension_runs_and_every_returned_point_is_certified():
    rng = np.random.default_rng(30)
    X = rng.standard_normal((300, 30))
    X = np.vstack([X, 0.01 * rng.standard_normal((50, 30))])  # 50 deep interior points
    idx = extreme_points(X)
    assert idx.max() < 300  # none of the deep interior points
    assert len(idx) > 250  # in 30-D almost every Gaussian point is a vertex


@pytest.mark.parametrize("bad, match", [
    (np.zeros((0, 3)), "N >= 1"),
    (np.zeros(5), r"\(N, D\)"),
    ([[0.0, np.nan]], "finite"),
    ([["a", "b"]], "array of numbers"),
])
def test_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        extreme_points(bad)


def test_option_validation():
    X = np.eye(3)
    with pytest.raises(ValueError, match="method"):
        extreme_points(X, method="gift-wrap")
    with pytest.raises(ValueError, match="degenerate"):
        extreme_points(X, degenerate="ignore")
    with pytest.raises(ValueError, match="lp_backend"):
        extreme_points(X, lp_backend="glpk")
    with pytest.raises(ValueError, match="tol"):
        extreme_points(X, tol=-1.0)
    for rank_tol in (np.nan, 2, -1, 1.0):
        with pytest.raises(ValueError, match=rf"^rank_tol: expected a number in \[0, 1\), got {rank_tol!r}"):
            extreme_points(X, rank_tol=rank_tol)
    assert_array_equal(extreme_points(X, rank_tol=0), [0, 1, 2])

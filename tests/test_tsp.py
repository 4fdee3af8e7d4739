"""Exact TSP ordering of directions (model._tsp) against brute force, and the circle embedding."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.model import TSPResult, angle_matrix, embed_tour, solve_tsp
from facedisk.model._tsp import tour_cost


def _brute(D):
    """Independent of model._tsp: every permutation, vectorised."""
    n = len(D)
    if n == 1:
        return 0.0
    tours = np.array([(0, *p) for p in itertools.permutations(range(1, n))])
    return float(D[tours, np.roll(tours, -1, axis=1)].sum(axis=1).min())


def _random_directions(rng, n, d=8):
    return angle_matrix(rng.standard_normal((n, d)))


@pytest.mark.parametrize("n", range(1, 10))
def test_held_karp_and_milp_match_brute_force(n):
    rng = np.random.default_rng(n)
    for _ in range(3):
        D = _random_directions(rng, n)
        best = _brute(D)
        for method in ("auto", "held-karp", "milp", "brute-force"):
            r = solve_tsp(D, method=method)
            assert isinstance(r, TSPResult)
            assert r.proven_optimal and r.gap == 0.0
            assert r.tour[0] == 0 and sorted(r.tour) == list(range(n))
            assert_allclose(r.cost, best, rtol=1e-10, atol=1e-12)
            assert_allclose(tour_cost(D, r.tour), r.cost, rtol=1e-12, atol=1e-12)
            assert_allclose(r.lower_bound, best, rtol=1e-9, atol=1e-12)


def test_milp_matches_held_karp_on_larger_instances():
    rng = np.random.default_rng(11)
    for n in (12, 14):
        D = _random_directions(rng, n, d=30)
        hk = solve_tsp(D, method="held-karp")
        mi = solve_tsp(D, method="milp")
        assert mi.proven_optimal and mi.method == "milp"
        assert_allclose(mi.cost, hk.cost, rtol=1e-9)


def test_scipy_milp_fallback_agrees(monkeypatch):
    import facedisk.model._tsp as tsp

    def unavailable(*args, **kwargs):
        raise ImportError("no HiGHS bindings")

    rng = np.random.default_rng(12)
    D = _random_directions(rng, 16, d=30)
    direct = solve_tsp(D, method="milp")
    monkeypatch.setattr(tsp, "_HighsTSP", unavailable)
    fallback = solve_tsp(D, method="milp")
    assert direct.proven_optimal and fallback.proven_optimal
    assert_allclose(fallback.cost, direct.cost, rtol=1e-9)
    assert_allclose(direct.cost, solve_tsp(D, method="held-karp").cost, rtol=1e-9)


def test_planted_circle_order_is_recovered():
    # directions on a great circle of R^6, shuffled: the optimal tour walks around the circle
    rng = np.random.default_rng(5)
    n = 25
    phi = np.sort(rng.uniform(0, 2 * np.pi, n))
    basis = np.linalg.qr(rng.standard_normal((6, 2)))[0]
    U = np.c_[np.cos(phi), np.sin(phi)] @ basis.T
    perm = rng.permutation(n)
    r = solve_tsp(angle_matrix(U[perm]))
    assert r.proven_optimal
    assert_allclose(r.cost, 2 * np.pi, atol=1e-9)
    order = perm[r.tour]  # the planted positions visited in tour order
    steps = np.diff(np.r_[order, order[0]]) % n
    assert set(steps.tolist()) in ({1}, {n - 1})


def test_thirty_clustered_directions_proven():
    rng = np.random.default_rng(30)
    centres = rng.standard_normal((6, 30))
    U = np.repeat(centres, 5, axis=0) + 0.1 * rng.standard_normal((30, 30))
    r = solve_tsp(angle_matrix(U))
    assert r.proven_optimal and r.gap == 0.0 and r.method == "milp"
    h = solve_tsp(angle_matrix(U), method="heuristic")
    assert r.cost <= h.cost + 1e-9
    assert h.lower_bound <= r.cost + 1e-9


def test_time_limit_returns_a_bound():
    rng = np.random.default_rng(2)
    D = _random_directions(rng, 40, d=30)
    r = solve_tsp(D, method="milp", time_limit=1e-4)
    assert r.tour.shape == (40,) and sorted(r.tour) == list(range(40))
    assert r.lower_bound <= r.cost + 1e-9 and 0.0 <= r.gap <= 1.0


def test_small_n():
    assert_array_equal(solve_tsp([[0.0]]).tour, [0])
    r = solve_tsp([[0, 2.0], [2.0, 0]])
    assert_array_equal(r.tour, [0, 1]) and r.cost == 4.0 and r.proven_optimal
    r = solve_tsp([[0, 1, 2], [1, 0, 3], [2, 3, 0.0]])
    assert r.cost == 6.0 and r.proven_optimal


@pytest.mark.parametrize("bad, match", [
    (np.ones((2, 3)), "square"),
    ([[0, 1], [2, 0]], "symmetric"),
    ([[0, -1], [-1, 0]], "non-negative"),
    ([[0, np.inf], [np.inf, 0]], "finite"),
    (np.zeros((0, 0)), "square"),
])
def test_validation(bad, match):
    with pytest.raises(ValueError, match=match):
        solve_tsp(bad)
    with pytest.raises(ValueError, match="method"):
        solve_tsp(np.zeros((3, 3)), method="annealing")


def test_angle_matrix():
    U = np.array([[1.0, 0, 0], [0, 2.0, 0], [-3.0, 0, 0], [1.0, 1.0, 0]])
    A = angle_matrix(U)
    assert_allclose(A[0], [0, np.pi / 2, np.pi, np.pi / 4], atol=1e-12)
    assert_array_equal(A, A.T)
    with pytest.raises(ValueError, match="non-zero"):
        angle_matrix([[1.0, 0], [0, 0]])


def test_embed_tour_gaps_proportional_and_sum_to_two_pi():
    rng = np.random.default_rng(4)
    D = _random_directions(rng, 9)
    r = solve_tsp(D)
    ang = embed_tour(D, r.tour)
    assert ang.shape == (9,) and np.all((ang >= 0) & (ang < 2 * np.pi))
    pos = ang[r.tour]
    gaps = np.diff(np.r_[pos, 2 * np.pi])
    assert_allclose(gaps.sum(), 2 * np.pi)
    edges = D[r.tour, np.roll(r.tour, -1)]
    assert_allclose(gaps, 2 * np.pi * edges / edges.sum(), atol=1e-12)
    assert pos[0] == 0.0
    assert_allclose(embed_tour([[0, 1.0], [1.0, 0]], [0, 1]), [0, np.pi])
    assert_allclose(embed_tour(np.zeros((3, 3)), [0, 2, 1]), [0, 4 * np.pi / 3, 2 * np.pi / 3])
    with pytest.raises(ValueError, match="permutation"):
        embed_tour(D, [0, 1, 1, 2, 3, 4, 5, 6, 7])

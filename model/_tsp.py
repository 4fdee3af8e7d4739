"""The travelling-salesman ordering of the dominant directions, solved to proven optimality.

Section 3.3.3 of the paper orders the dominant directions around the control
disk by the shortest closed tour through them, the distance being the angle
between two directions (equation 5), and places them on the circle with gaps
proportional to the tour's angles (equation 4). The paper used simulated
annealing (a good tour, no proof, "less than 2 minutes for 30 directions");
here the tour is exact:

- ``n <= 3``: every tour has the same cost;
- ``n <= 13``: Held-Karp dynamic programming, vectorised over subsets;
- larger ``n``: an integer program on HiGHS (one model through the bindings that
  scipy ships, else ``scipy.optimize.linprog``/``milp``) over the
  edges of the symmetric problem, with the degree constraints and lazily added
  subtour-elimination cuts ``x(delta(S)) >= 2``. First the LP relaxation is
  tightened to the subtour polytope by exact separation (connected components of
  the fractional support, then Stoer-Wagner minimum cuts), which usually leaves
  branch and bound a single node; then milp is solved, the subtours of its
  integer optimum (connected components) are cut, and it is solved again until
  the optimum is one tour. Every relaxation's optimum is a lower bound; when a
  time limit stops the search, the best tour known (milp's or a 2-opt/Or-opt
  tour) is returned with the best bound and the gap.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["TSPResult", "solve_tsp", "angle_matrix", "embed_tour", "tour_cost"]

_METHODS = ("auto", "held-karp", "milp", "brute-force", "heuristic")
_HELD_KARP_MAX = 13
_BRUTE_FORCE_MAX = 11


@dataclass(frozen=True)
class TSPResult:
    """A closed tour and what is proven about it.

    Attributes
    ----------
    tour : (n,) ndarray of int
        The order of the cities, starting at 0 (the tour closes back to 0).
    cost : float
        Length of the closed tour.
    lower_bound : float
        A proven lower bound on the optimal length (``cost`` when optimal).
    gap : float
        ``(cost - lower_bound) / cost`` (0 when proven optimal or when ``cost`` is 0).
    method : str
        The method that produced the tour.
    proven_optimal : bool
        Whether the tour is proven optimal (within floating-point tolerance).
    time_s : float
        Wall time of the solve.
    n_cuts : int
        Subtour-elimination cuts added (``milp`` only).
    n_solves : int
        Integer programs solved (``milp`` only).
    """

    tour: np.ndarray
    cost: float
    lower_bound: float
    gap: float
    method: str
    proven_optimal: bool
    time_s: float = 0.0
    n_cuts: int = 0
    n_solves: int = 0


def _validate_distances(distances, name="distances") -> np.ndarray:
    try:
        D = np.asarray(distances, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected an (n, n) array of numbers, got {type(distances).__name__}") from exc
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] < 1:
        raise ValueError(f"{name}: expected a square (n, n) array with n >= 1, got shape {D.shape}")
    if not np.all(np.isfinite(D)):
        raise ValueError(f"{name}: expected finite values, got NaN or infinity")
    if np.any(D < 0):
        raise ValueError(f"{name}: expected non-negative distances, got a minimum of {D.min():g}")
    scale = max(1.0, float(np.abs(D).max()))
    asym = float(np.abs(D - D.T).max())
    if asym > 1e-9 * scale:
        raise ValueError(f"{name}: expected a symmetric matrix, got max |d_ij - d_ji| = {asym:g}")
    D = 0.5 * (D + D.T)
    np.fill_diagonal(D, 0.0)
    return D


def tour_cost(distances, tour) -> float:
    """Length of the closed tour ``tour`` under ``distances : (n, n)``."""
    D = np.asarray(distances, dtype=np.float64)
    t = np.asarray(tour, dtype=np.intp)
    return float(D[t, np.roll(t, -1)].sum()) if t.size > 1 else 0.0


def _canonical(tour) -> np.ndarray:
    """Rotate to start at 0 and orient so that the second city is the smaller neighbour of 0."""
    t = np.asarray(tour, dtype=np.intp)
    t = np.roll(t, -int(np.flatnonzero(t == 0)[0]))
    if t.size > 2 and t[-1] < t[1]:
        t = np.r_[t[:1], t[1:][::-1]]
    return t


def _brute_force(D: np.ndarray) -> np.ndarray:
    """Every tour starting at 0, costed in vectorised chunks of permutations."""
    n = D.shape[0]
    perms = itertools.permutations(range(1, n))
    best, best_t = math.inf, None
    while True:
        block = np.fromiter(itertools.chain.from_iterable(itertools.islice(perms, 200_000)), dtype=np.intp)
        if block.size == 0:
            break
        tours = np.c_[np.zeros(block.size // (n - 1), dtype=np.intp), block.reshape(-1, n - 1)]
        costs = D[tours, np.roll(tours, -1, axis=1)].sum(axis=1)
        k = int(costs.argmin())
        if costs[k] < best - 1e-12:
            best, best_t = costs[k], tours[k]
    return np.asarray(best_t, dtype=np.intp)


def _held_karp(D: np.ndarray) -> np.ndarray:
    """Exact DP over subsets of {1..n-1}; dp[S, j] = shortest path 0 -> ... -> j visiting S."""
    n = D.shape[0]
    m = n - 1
    full = 1 << m
    dp = np.full((full, m), np.inf)
    parent = np.full((full, m), -1, dtype=np.int8)
    W = D[1:, 1:]
    for k in range(m):
        dp[1 << k, k] = D[0, k + 1]
    masks = np.arange(full)
    popcount = np.zeros(full, dtype=np.int64)
    for k in range(m):
        popcount += (masks >> k) & 1
    for size in range(2, m + 1):
        layer = masks[popcount == size]
        for k in range(m):
            sub = layer[(layer >> k) & 1 == 1]
            prev = sub ^ (1 << k)
            cand = dp[prev] + W[:, k]  # (len, m): arrive at k from j
            j = cand.argmin(axis=1)
            dp[sub, k] = cand[np.arange(sub.size), j]
            parent[sub, k] = j
    closing = dp[full - 1] + D[1:, 0]
    last = int(closing.argmin())
    tour = []
    mask = full - 1
    while last >= 0:
        tour.append(last + 1)
        nxt = int(parent[mask, last])
        mask ^= 1 << last
        last = nxt
    return np.asarray([0, *tour[::-1]], dtype=np.intp)


def _two_opt(D: np.ndarray, tour: np.ndarray) -> np.ndarray:
    """2-opt and Or-opt (segment moves of 1-3) to a local optimum: the first improving 2-opt move, else the
    first improving segment move, until there is none."""
    t = list(tour)
    if len(t) < 4:
        return np.asarray(t, dtype=np.intp)
    while True:
        moved = _two_opt_move(D, t)
        if moved is None:
            moved = _or_opt_move(D, t)
        if moved is None:
            return np.asarray(t, dtype=np.intp)
        t = moved


def _two_opt_move(D: np.ndarray, t: list) -> list | None:
    """The tour ``t`` after its first improving 2-opt move (the best reversal from the first edge that has
    one), or None."""
    arr = np.asarray(t)
    succ = np.roll(arr, -1)
    for i in range(len(t) - 1):
        a, b = arr[i], arr[i + 1]
        c, d = arr[i + 2:], succ[i + 2:]
        delta = D[a, c] + D[b, d] - D[a, b] - D[c, d]
        if i == 0:
            delta = delta[:-1] if delta.size else delta  # the edge (last, first) shares a
        if delta.size and delta.min() < -1e-12:
            j = i + 2 + int(delta.argmin())
            arr[i + 1:j + 1] = arr[i + 1:j + 1][::-1]
            return list(arr)
    return None


def _or_opt_move(D: np.ndarray, t: list) -> list | None:
    """The tour ``t`` after its first improving Or-opt move (a segment of 1, 2 or 3 cities, shortest first,
    moved to its best place, maybe reversed), or None."""
    n = len(t)
    for seg in (1, 2, 3):
        for i in range(n):
            moved = _segment_moved(D, t, i, seg)
            if moved is not None:
                return moved
    return None


def _segment_moved(D: np.ndarray, t: list, i: int, seg: int) -> list | None:
    """The tour ``t`` with its ``seg`` cities from place ``i`` moved to where they shorten it most, or None
    where no place shortens it."""
    n = len(t)
    idx = [(i + k) % n for k in range(seg)]
    s0, s1 = t[idx[0]], t[idx[-1]]
    gain = D[t[(i - 1) % n], s0] + D[s1, t[(i + seg) % n]] - D[t[(i - 1) % n], t[(i + seg) % n]]
    rest = [t[(i + seg + k) % n] for k in range(n - seg)]
    best, where, rev = 1e-12, None, False
    for p in range(len(rest) - 1):
        u, v = rest[p], rest[p + 1]
        for r in (False, True):
            x0, x1 = (s1, s0) if r else (s0, s1)
            add = D[u, x0] + D[x1, v] - D[u, v]
            if gain - add > best:
                best, where, rev = gain - add, p, r
    if where is None:
        return None
    segment = [t[j] for j in idx][::-1] if rev else [t[j] for j in idx]
    return rest[:where + 1] + segment + rest[where + 1:]


def _heuristic(D: np.ndarray, deadline=None) -> np.ndarray:
    """Best 2-opt/Or-opt local optimum from a few nearest-neighbour starts (at least one start;
    no new start after ``deadline``, a ``time.perf_counter()`` value)."""
    n = D.shape[0]
    best, best_c = None, math.inf
    for start in range(min(n, 5)):
        if best is not None and deadline is not None and time.perf_counter() > deadline:
            break
        seen = np.zeros(n, dtype=bool)
        t = [start]
        seen[start] = True
        for _ in range(n - 1):
            d = np.where(seen, np.inf, D[t[-1]])
            k = int(d.argmin())
            t.append(k)
            seen[k] = True
        t = _two_opt(D, np.asarray(t))
        c = tour_cost(D, t)
        if c < best_c - 1e-12:
            best, best_c = t, c
    return best


def _components(n: int, edges: np.ndarray) -> list[np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    k, lab = connected_components(g, directed=False)
    return [np.flatnonzero(lab == c) for c in range(k)]


def _tour_from_edges(n: int, edges: np.ndarray) -> np.ndarray:
    nbr = [[] for _ in range(n)]
    for a, b in edges:
        nbr[a].append(b)
        nbr[b].append(a)
    tour, prev, cur = [0], -1, 0
    for _ in range(n - 1):
        nxt = nbr[cur][0] if nbr[cur][0] != prev else nbr[cur][1]
        tour.append(nxt)
        prev, cur = cur, nxt
    return np.asarray(tour, dtype=np.intp)


def _phase_cuts(W: np.ndarray, threshold: float) -> list[np.ndarray]:
    """Stoer-Wagner on edge weights ``W (n, n)``: every cut-of-the-phase lighter than ``threshold``.

    The lightest of them is the global minimum cut, so an empty list proves every cut weighs
    at least ``threshold``.
    """
    n = W.shape[0]
    W = W.copy()
    groups = [[i] for i in range(n)]
    alive = list(range(n))
    cuts = []
    while len(alive) > 1:
        idx = np.asarray(alive)
        sub = W[np.ix_(idx, idx)]
        k = idx.size
        conn = sub[0].copy()
        conn[0] = -np.inf
        prev = last = 0
        value = 0.0
        for _ in range(k - 1):
            nxt = int(conn.argmax())
            value = conn[nxt]
            prev, last = last, nxt
            conn = conn + sub[nxt]
            conn[nxt] = -np.inf
        if value < threshold:
            cuts.append(np.asarray(groups[idx[last]]))
        a, b = idx[prev], idx[last]
        W[a] += W[b]
        W[:, a] += W[:, b]
        W[a, a] = 0.0
        groups[a] = groups[a] + groups[b]
        alive.remove(b)
    return cuts


def _new_cut(S, n: int, iu: np.ndarray, ju: np.ndarray, seen: set) -> np.ndarray | None:
    """The edges crossing the cut of the city set ``S``, or None when the cut is trivial or in ``seen``.

    ``S`` and its complement give the same cut: the side without city 0 is the key kept in ``seen``.
    """
    inside = np.zeros(n, dtype=bool)
    inside[np.asarray(S)] = True
    if inside[0]:
        inside = ~inside
    key = inside.tobytes()
    if key in seen or not inside.any() or inside.all():
        return None
    seen.add(key)
    return np.flatnonzero(inside[iu] != inside[ju])


def _separate(n: int, iu: np.ndarray, ju: np.ndarray, x: np.ndarray, add_cut) -> bool:
    """Add the subtour cuts that the LP solution ``x`` (one value per edge ``iu, ju``) violates.

    Disconnected support: one cut per component; connected: the Stoer-Wagner phase cuts lighter
    than 2. Returns whether any new cut was added (False proves ``x`` satisfies them all).
    """
    support = x > 1e-9
    comps = _components(n, np.c_[iu[support], ju[support]])
    if len(comps) > 1:
        added = [add_cut(S) for S in comps]
    else:
        W = np.zeros((n, n))
        W[iu, ju] = x
        W[ju, iu] = x
        added = [add_cut(S) for S in _phase_cuts(W, 2.0 - 1e-7)]
    return any(added)


class _HighsTSP:
    """The edge formulation on one HiGHS model (scipy's bundled bindings, or highspy's):
    LP re-solves warm-started as cuts are added, then the same model as a MIP, one thread."""

    def __init__(self, cost: np.ndarray, deg_csr):
        from ._hull import _highs_core

        core, _ = _highs_core()
        self.core = core
        h = core._Highs()
        for k, v in (("output_flag", False), ("threads", 1), ("mip_rel_gap", 0.0), ("presolve", "off")):
            h.setOptionValue(k, v)
        n_e = cost.size
        empty = np.zeros(0, dtype=np.int32)
        h.addCols(n_e, cost, np.zeros(n_e), np.ones(n_e), 0, empty, empty, np.zeros(0))
        h.addRows(deg_csr.shape[0], np.full(deg_csr.shape[0], 2.0), np.full(deg_csr.shape[0], 2.0), deg_csr.nnz,
                  deg_csr.indptr[:-1].astype(np.int32), deg_csr.indices.astype(np.int32), deg_csr.data)
        self.h, self.n_e = h, n_e

    def add_cut(self, cols: np.ndarray) -> None:
        self.h.addRow(2.0, self.core.kHighsInf, cols.size, cols.astype(np.int32), np.ones(cols.size))

    def solve(self, *, integer: bool, time_limit):
        h, core = self.h, self.core
        if integer:
            h.setOptionValue("presolve", "on")
            h.changeColsIntegrality(self.n_e, np.arange(self.n_e, dtype=np.int32),
                                    np.full(self.n_e, core.HighsVarType.kInteger))
        h.setOptionValue("time_limit", float(time_limit) if time_limit is not None else core.kHighsInf)
        h.run()
        status = h.getModelStatus()
        info = h.getInfo()
        x = np.asarray(h.getSolution().col_value) if info.primal_solution_status == core.kSolutionStatusFeasible else None
        optimal = status == core.HighsModelStatus.kOptimal
        if integer:
            bound = float(info.mip_dual_bound)
        else:
            bound = float(info.objective_function_value) if optimal else -math.inf
        return x, optimal, bound


class _ScipyTSP:
    """The edge formulation through scipy's public linprog and milp (when the HiGHS bindings
    cannot be used): the same interface as :class:`_HighsTSP`, a fresh model for every solve."""

    def __init__(self, cost: np.ndarray, deg_csr):
        self.cost, self.deg, self.n_e = cost, deg_csr, cost.size
        self.cuts: list = []  # rows of x(delta(S)) >= 2

    def add_cut(self, cols: np.ndarray) -> None:
        from scipy.sparse import csr_matrix

        self.cuts.append(csr_matrix((np.ones(cols.size), (np.zeros(cols.size, dtype=np.int64), cols)),
                                    shape=(1, self.n_e)))

    def solve(self, *, integer: bool, time_limit):
        res = self._milp(time_limit) if integer else self._linprog(time_limit)
        optimal = res.status == 0
        if integer:
            dual = getattr(res, "mip_dual_bound", None)
            bound = float(dual) if dual is not None else -math.inf
        else:
            bound = float(res.fun) if optimal else -math.inf
        return res.x, optimal, bound

    def _linprog(self, time_limit):
        from scipy.optimize import linprog
        from scipy.sparse import vstack

        cuts, n = self.cuts, self.deg.shape[0]
        A_ub = -vstack(cuts, format="csr") if cuts else None
        return linprog(self.cost, A_ub=A_ub, b_ub=np.full(len(cuts), -2.0) if cuts else None, A_eq=self.deg,
                       b_eq=np.full(n, 2.0), bounds=(0, 1), method="highs",
                       options={} if time_limit is None else {"time_limit": time_limit})

    def _milp(self, time_limit):
        from scipy.optimize import Bounds, LinearConstraint, milp
        from scipy.sparse import vstack

        cuts, n = self.cuts, self.deg.shape[0]
        opts = {"disp": False, "mip_rel_gap": 0.0}
        if time_limit is not None:
            opts["time_limit"] = time_limit
        A = vstack([self.deg, *cuts], format="csr")
        lo = np.r_[np.full(n, 2.0), np.full(len(cuts), 2.0)]
        hi = np.r_[np.full(n, 2.0), np.full(len(cuts), np.inf)]
        return milp(self.cost, integrality=np.ones(self.n_e), bounds=Bounds(0, 1),
                    constraints=LinearConstraint(A, lo, hi), options=opts)


class _SubtourCuts:
    """The subtour cuts of a model, each added once; ``count`` of them so far."""

    def __init__(self, model, n: int, iu: np.ndarray, ju: np.ndarray):
        self.model, self.n, self.iu, self.ju = model, n, iu, ju
        self.seen: set = set()
        self.count = 0

    def add(self, S) -> bool:
        """Cut the city set ``S`` off; False when that cut is trivial or already in."""
        cross = _new_cut(S, self.n, self.iu, self.ju, self.seen)
        if cross is None:
            return False
        self.model.add_cut(cross)
        self.count += 1
        return True


def _time_left(time_limit, t0):
    """Seconds left of ``time_limit`` counted from ``t0`` (None: no limit)."""
    return None if time_limit is None else time_limit - (time.perf_counter() - t0)


def _edge_formulation(D: np.ndarray):
    """The edges ``iu < ju`` of the complete graph, their costs and the degree matrix ``(n, n_e)``."""
    from scipy.sparse import coo_matrix, csr_matrix

    n = D.shape[0]
    iu, ju = np.triu_indices(n, 1)
    n_e = iu.size
    e_ids = np.arange(n_e)
    deg = csr_matrix(coo_matrix((np.ones(2 * n_e), (np.r_[iu, ju], np.r_[e_ids, e_ids])), shape=(n, n_e)))
    return iu, ju, D[iu, ju], deg


def _root_bound(model, cuts: _SubtourCuts, time_limit, t0):
    """The LP relaxation tightened to the subtour polytope by exact separation (connected
    components of the support, then Stoer-Wagner minimum cuts); returns (lower bound, LPs solved)."""
    lb, n_solves = 0.0, 0
    for _ in range(10 * cuts.n):
        rem = _time_left(time_limit, t0)
        if rem is not None and rem <= 0:
            break
        x, optimal, bound = model.solve(integer=False, time_limit=rem)
        n_solves += 1
        if not optimal or x is None:
            break
        lb = max(lb, bound - 1e-9 * max(1.0, abs(bound)))
        if not _separate(cuts.n, cuts.iu, cuts.ju, x, cuts.add):
            break
    return lb, n_solves


def _branch_and_cut(D: np.ndarray, model, cuts: _SubtourCuts, lb: float, time_limit, t0):
    """Branch and bound, the subtours of each integer optimum added as cuts, until the optimum is
    one tour; returns (tour or None, its cost, lower bound, proven optimal, MIPs solved)."""
    n, iu, ju = cuts.n, cuts.iu, cuts.ju
    n_solves = 0
    while True:
        rem = _time_left(time_limit, t0)
        if rem is not None and rem <= 0:
            break
        x, optimal, bound = model.solve(integer=True, time_limit=rem)
        n_solves += 1
        if np.isfinite(bound):
            lb = max(lb, bound)
        if x is None:
            break
        chosen = x > 0.5
        edges = np.c_[iu[chosen], ju[chosen]]
        comps = _components(n, edges)
        if len(comps) == 1:
            tour = _tour_from_edges(n, edges)
            return tour, tour_cost(D, tour), lb, optimal, n_solves
        for S in comps:
            cuts.add(S)
        if not optimal:
            break
    return None, math.inf, lb, False, n_solves


def _milp_search(D: np.ndarray, make_model, time_limit, t0, fallback):
    """Root cutting planes, then branch and cut, on ``make_model(cost, deg)``; when no tour is proven
    optimal, ``fallback(D, tour or None, cost, time_limit, t0)`` gives the tour returned."""
    iu, ju, cost, deg = _edge_formulation(D)
    model = make_model(cost, deg)
    cuts = _SubtourCuts(model, D.shape[0], iu, ju)
    lb, n_lp = _root_bound(model, cuts, time_limit, t0)
    tour, c, lb, proven, n_mip = _branch_and_cut(D, model, cuts, lb, time_limit, t0)
    if proven:
        return tour, c, max(min(lb, c), c - 1e-6), True, cuts.count, n_lp + n_mip
    tour, c = fallback(D, tour, c, time_limit, t0)
    return tour, c, min(lb, c), False, cuts.count, n_lp + n_mip


def _heuristic_if_none(D: np.ndarray, tour, cost, time_limit, t0):
    """The tour found, else the heuristic's (no new start after the deadline)."""
    if tour is None:
        tour = _heuristic(D, deadline=None if time_limit is None else t0 + time_limit)
        cost = tour_cost(D, tour)
    return tour, cost


def _shorter_of_heuristic(D: np.ndarray, tour, cost, time_limit, t0):
    """The heuristic's tour (all its starts) when shorter than the tour found, or none was found."""
    heur = _heuristic(D)
    if tour is None or tour_cost(D, heur) < cost:
        tour, cost = heur, tour_cost(D, heur)
    return tour, cost


def _milp(D: np.ndarray, time_limit, t0):
    """Subtour polytope by LP cutting planes, then branch and bound with lazy subtour cuts.

    On one HiGHS model through scipy's bundled bindings (private to scipy, so any failure
    to use them -- a scipy without them, or with another interface -- falls back to the
    same algorithm on the public ``linprog``/``milp``)."""
    try:
        return _milp_highs(D, time_limit, t0)
    except (ImportError, AttributeError, TypeError):
        return _milp_scipy(D, time_limit, t0)


def _milp_highs(D: np.ndarray, time_limit, t0):
    """The search on one warm-started HiGHS model."""
    return _milp_search(D, _HighsTSP, time_limit, t0, _heuristic_if_none)


def _milp_scipy(D: np.ndarray, time_limit, t0):
    """The search through scipy's public linprog and milp: a fresh model for every solve."""
    return _milp_search(D, _ScipyTSP, time_limit, t0, _shorter_of_heuristic)


def solve_tsp(distances, *, method="auto", time_limit=None):
    """Shortest closed tour through all cities, with a proof of optimality.

    Parameters
    ----------
    distances : (n, n) array_like
        Symmetric, non-negative, finite distances (the diagonal is ignored).
    method : {"auto", "held-karp", "milp", "brute-force", "heuristic"}, optional
        ``"auto"``: the trivial answer for ``n <= 3``, Held-Karp dynamic programming for
        ``n <= 13``, the integer program with lazy subtour cuts above. ``"brute-force"``
        enumerates every tour (``n <= 11``, for tests). ``"heuristic"``: 2-opt/Or-opt only
        (not proven; the lower bound is then the trivial one of the minimum degree-2
        edges, see ``lower_bound``).
    time_limit : float, optional
        Seconds for the ``milp`` search (approximately: the solve running when it expires
        stops at HiGHS's next check); when it runs out, the best tour known is returned
        with ``proven_optimal=False``, the best proven ``lower_bound`` and the ``gap``.

    Returns
    -------
    TSPResult
        ``tour (n,)`` starting at 0, ``cost``, ``lower_bound``, ``gap``, ``method``,
        ``proven_optimal``.

    Raises
    ------
    ValueError
        When ``distances`` is not a square, symmetric, non-negative finite matrix, or
        the method is unknown or too small for ``n``.
    """
    t0 = time.perf_counter()
    D = _validate_distances(distances)
    _check_solve_options(method, time_limit)
    tour, used, lb, proven, n_cuts, n_solves = _solved(D, method, time_limit, t0)
    tour = _canonical(tour)
    cost = tour_cost(D, tour)
    if proven:
        lb = cost
    gap = 0.0 if (proven or cost <= 0) else max(0.0, (cost - lb) / cost)
    return TSPResult(tour=tour, cost=cost, lower_bound=float(lb), gap=float(gap), method=used,
                     proven_optimal=bool(proven), time_s=time.perf_counter() - t0,
                     n_cuts=n_cuts, n_solves=n_solves)


def _check_solve_options(method, time_limit) -> None:
    """``ValueError`` naming ``method`` or ``time_limit`` where :func:`solve_tsp` cannot take it."""
    if method not in _METHODS:
        raise ValueError(f"method: expected one of {_METHODS}, got {method!r}")
    if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
        raise ValueError(f"time_limit: expected a positive number of seconds or None, got {time_limit!r}")


def _solved(D: np.ndarray, method: str, time_limit, t0: float) -> tuple:
    """``(tour, method used, lower bound, proven, n_cuts, n_solves)`` of :func:`solve_tsp`'s ``method`` on
    ``D``: the exact methods prove their tour (their bound is its cost), the heuristic gives the degree-2
    bound."""
    n = D.shape[0]
    if n <= 3 and method != "heuristic":
        return _proven(D, np.arange(n, dtype=np.intp), "trivial")
    if method == "brute-force":
        if n > _BRUTE_FORCE_MAX:
            raise ValueError(f"method: 'brute-force' is limited to n <= {_BRUTE_FORCE_MAX}, got n = {n}")
        return _proven(D, _brute_force(D), "brute-force")
    if method == "held-karp" or (method == "auto" and n <= _HELD_KARP_MAX):
        if n > 20:
            raise ValueError(f"method: 'held-karp' needs 2^n memory, limited to n <= 20, got n = {n}")
        return _proven(D, _held_karp(D), "held-karp")
    if method == "heuristic":
        tour = _heuristic(D) if n > 3 else np.arange(n)
        # every tour uses two edges at each city: half the sum of each city's two cheapest
        two = np.sort(D + np.diag(np.full(n, np.inf)), axis=1)[:, :2] if n > 2 else D
        return tour, "heuristic", min(tour_cost(D, tour), 0.5 * float(two.sum())), False, 0, 0
    tour, _, lb, proven, n_cuts, n_solves = _milp(D, time_limit, t0)
    return tour, "milp", lb, proven, n_cuts, n_solves


def _proven(D: np.ndarray, tour: np.ndarray, method: str) -> tuple:
    """An exact method's answer in :func:`_solved`'s form."""
    return tour, method, tour_cost(D, tour), True, 0, 0


def angle_matrix(directions) -> np.ndarray:
    """Angles between directions: ``arccos`` of the clipped dot products of the normalised rows.

    Parameters
    ----------
    directions : (n, D) array_like
        Non-zero direction vectors (normalised here).

    Returns
    -------
    (n, n) ndarray
        Symmetric, zero diagonal, values in ``[0, pi]``.
    """
    try:
        U = np.asarray(directions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"directions: expected an (n, D) array of numbers, got {type(directions).__name__}") from exc
    if U.ndim != 2 or U.shape[0] < 1 or U.shape[1] < 1:
        raise ValueError(f"directions: expected an (n, D) array with n >= 1, got shape {U.shape}")
    if not np.all(np.isfinite(U)):
        raise ValueError("directions: expected finite values, got NaN or infinity")
    norms = np.linalg.norm(U, axis=1)
    if np.any(norms <= 0):
        raise ValueError(f"directions: expected non-zero vectors, got a zero row at {np.flatnonzero(norms <= 0)[:5]}")
    U = U / norms[:, None]
    A = np.arccos(np.clip(U @ U.T, -1.0, 1.0))
    A = 0.5 * (A + A.T)
    np.fill_diagonal(A, 0.0)
    return A


def embed_tour(distances, tour) -> np.ndarray:
    """Place the tour's cities on the circle, gaps proportional to the tour's edges (eq. 4).

    Parameters
    ----------
    distances : (n, n) array_like
        The distances the tour was solved on (angles between directions).
    tour : (n,) array_like of int
        A permutation of ``0..n-1``; ``tour[0]`` is placed at angle 0 and the tour runs
        counter-clockwise.

    Returns
    -------
    (n,) ndarray
        ``angles[i]`` in ``[0, 2 pi)`` is the position of city ``i`` (indexed by city, not by
        tour position). Consecutive gaps are ``2 pi d / cost`` and sum to ``2 pi``. When the
        tour's length is 0 (all cities coincide) the cities are spread evenly.
    """
    D = _validate_distances(distances)
    n = D.shape[0]
    t = np.asarray(tour)
    if t.shape != (n,) or not np.issubdtype(t.dtype, np.integer) or not np.array_equal(np.sort(t), np.arange(n)):
        raise ValueError(f"tour: expected a permutation of 0..{n - 1} of shape ({n},), got {t!r}")
    edges = D[t, np.roll(t, -1)] if n > 1 else np.zeros(1)
    total = float(edges.sum())
    if total > 0:
        gaps = 2 * np.pi * edges / total
    else:
        gaps = np.full(n, 2 * np.pi / n)
    pos = np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    angles = np.empty(n)
    angles[t] = np.mod(pos, 2 * np.pi)
    return angles

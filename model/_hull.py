"""Exact extreme points (vertices of the convex hull) of a point cloud in any dimension.

The paper (section 3.3.2) takes the samples on the convex hull of the first 8
appearance dimensions as the candidate extreme expressions. Facet enumeration
(Qhull) is exponential in the dimension -- tens of seconds and a gigabyte for
5000 Gaussian points in 8-D, and it does not finish in 10-D -- but only the
*vertices* are needed, and those are found exactly by linear programming in
Clarkson's output-sensitive scheme [1]_: each point is tested against the set
``E`` of vertices found so far; when it is not in ``conv(E)`` the separating
direction of the LP gives a new vertex by a maximum dot product over all the
points. Each LP has ``D + 1`` rows and ``|E| <= H`` columns, and at most
``N + H`` of them are solved.

Speed comes from three things:

- prefilters: the maximiser of a linear function over the points is a vertex, so
  the maximisers along random and axis directions, and every point that
  maximises its own (whitened) direction, are vertices without any LP -- in
  30-D that is almost every point;
- the LPs are solved in *batches* by a vectorised phase-1 simplex (one
  ``(D + 1) x (D + 1)`` basis inverse per point, Dantzig pricing as one matrix
  product for the whole batch), in rounds: every point is tested against the
  current ``E``; points inside are done, each point outside gives a new vertex
  along its separating direction, and the outside points are retested against
  the grown ``E`` in the next round. A per-call LP solver spends about 1 ms per
  test in overheads; a batch spends a few microseconds;
- the cloud is centred and whitened first (an affine map: the vertices are the
  same), which conditions the LPs and gives the tolerance a scale.

Every answer is certified: a vertex is the unique maximiser of a linear function
(a prefilter direction or an LP's separating direction), a non-vertex has a
convex combination of vertices within ``tol``. A test the batch cannot settle
(numerically) is redone by HiGHS (the ``highspy`` bindings, or their copy inside
scipy) in the same Clarkson loop.

References
----------
.. [1] K. L. Clarkson, "More output-sensitive geometric algorithms", FOCS 1994.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._checks import check_number

__all__ = ["extreme_points", "HullInfo"]

_METHODS = ("clarkson", "qhull")
_DEGENERATE = ("subspace", "raise")
_BACKENDS = ("auto", "batch", "highs", "linprog")


@dataclass(frozen=True)
class HullInfo:
    """Diagnostics of one :func:`extreme_points` call.

    Attributes
    ----------
    rank : int
        Dimension of the affine hull of the points (``D`` unless degenerate).
    n_distinct : int
        Number of distinct points.
    n_prefilter : int
        Vertices certified by the prefilters, without any LP.
    n_lp : int
        Linear programs solved.
    lp_backend : str
        ``"batch"``, ``"batch+highspy"`` (some tests redone by HiGHS), ``"highspy"``,
        ``"scipy-highs"``, ``"linprog"``, ``"qhull"`` or ``"none"``.
    extra : dict
        ``n_rounds`` and ``n_fallback`` (tests redone by HiGHS) of the batch.
    """

    rank: int
    n_distinct: int
    n_prefilter: int = 0
    n_lp: int = 0
    lp_backend: str = "none"
    extra: dict = field(default_factory=dict)


def _validate(points) -> np.ndarray:
    try:
        X = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points: expected an (N, D) array of numbers, got {type(points).__name__}") from exc
    if X.ndim != 2 or X.shape[0] < 1 or X.shape[1] < 1:
        raise ValueError(f"points: expected an (N, D) array with N >= 1 and D >= 1, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("points: expected finite values, got NaN or infinity")
    return X


def _whiten(X: np.ndarray, rank_tol: float):
    """Centre and whiten; return (Y, rank), Y of shape (N, rank) with unit variance per axis."""
    centred = X - X.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if s.size == 0 or s[0] <= 0:
        return np.zeros((X.shape[0], 0)), 0
    rank = int(np.sum(s > rank_tol * s[0]))
    scale = s[:rank] / np.sqrt(max(X.shape[0] - 1, 1))
    Y = centred @ vt[:rank].T / scale
    return Y, rank


def _argmax_outside(Y: np.ndarray, c: np.ndarray, is_ext: np.ndarray) -> int:
    """The point maximising ``c . y`` among those not yet known extreme (ties: lexicographic max)."""
    s = Y @ c
    s[is_ext] = -np.inf
    best = s.max()
    ties = np.flatnonzero(s >= best - 1e-12 * max(1.0, abs(best)))
    if ties.size == 1:
        return int(ties[0])
    # The lexicographically largest of a finite set is one of its extreme points.
    order = np.lexsort(Y[ties].T[::-1])
    return int(ties[order[-1]])


def _prefilter(Y: np.ndarray, rng: np.random.Generator, n_directions: int) -> np.ndarray:
    """Indices certified as vertices: unique maximisers of a linear function over the points."""
    N, D = Y.shape
    U = rng.standard_normal((D, n_directions))
    U = np.concatenate([U, np.eye(D), -np.eye(D)], axis=1)
    # the maximiser along each direction (ties: the lexicographic maximum, also a vertex)
    found = [_new_vertices(Y, U.T)]
    # Each point in its own direction: y_i is a vertex if y_i . y_i > y_i . y_j for all j != i.
    # Screen first against the vertices just found (cheap, removes most interior points in
    # low dimensions), then check the survivors against every point.
    sq = np.einsum("ij,ij->i", Y, Y)
    margin = 1e-9 * np.maximum(1.0, sq)
    first = np.unique(np.concatenate(found))
    cand = np.ones(N, dtype=bool)
    cand[first] = False
    if first.size:
        cand &= (Y @ Y[first].T).max(axis=1) < sq - margin
    cand = np.flatnonzero(cand)
    chunk = max(1, int(4_000_000 // max(N, 1)))
    for start in range(0, cand.size, chunk):
        rows = cand[start:start + chunk]
        G = Y[rows] @ Y.T
        G[np.arange(rows.size), rows] = -np.inf
        found.append(rows[G.max(axis=1) < sq[rows] - margin[rows]])
    return np.unique(np.concatenate(found)) if found else np.zeros(0, dtype=np.intp)


def _highs_core():
    """The HiGHS bindings: the ``highspy`` package if installed, else the copy inside scipy."""
    try:
        from highspy import _core
        return _core, "highspy"
    except ImportError:
        from scipy.optimize._highspy import _core  # scipy >= 1.15 ships the same bindings
        return _core, "scipy-highs"


class _HighsLP:
    """max c.p - t  s.t.  c.e - t <= 0 for e in E,  -1 <= c <= 1: one model, rows added, warm-started."""

    def __init__(self, D: int):
        core, self.backend = _highs_core()
        self._core = core
        h = core._Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("presolve", "off")
        h.setOptionValue("threads", 1)
        h.setOptionValue("simplex_strategy", 4)  # primal simplex: only the objective changes between tests
        inf = core.kHighsInf
        empty_i = np.zeros(0, dtype=np.int32)
        h.addCols(D + 1, np.zeros(D + 1), np.r_[-np.ones(D), -inf], np.r_[np.ones(D), inf],
                  0, empty_i, empty_i, np.zeros(0))
        h.changeObjectiveSense(core.ObjSense.kMaximize)
        self._h, self._D, self._inf = h, D, inf
        self._idx = np.arange(D + 1, dtype=np.int32)

    def add(self, y: np.ndarray) -> None:
        self._h.addRow(-self._inf, 0.0, self._D + 1, self._idx, np.r_[y, -1.0])

    def solve(self, p: np.ndarray):
        h = self._h
        h.changeColsCost(self._D + 1, self._idx, np.r_[p, -1.0])
        h.run()
        status = h.getModelStatus()
        if status != self._core.HighsModelStatus.kOptimal:
            raise RuntimeError(f"extreme_points: HiGHS returned {status}")
        x = np.asarray(h.getSolution().col_value)
        return float(p @ x[:-1] - x[-1]), x[:-1]


class _LinprogLP:
    """The same LP through scipy.optimize.linprog (HiGHS inside scipy), rebuilt each time."""

    backend = "linprog"

    def __init__(self, D: int):
        self._rows: list[np.ndarray] = []
        self._D = D

    def add(self, y: np.ndarray) -> None:
        self._rows.append(np.r_[y, -1.0])

    def solve(self, p: np.ndarray):
        from scipy.optimize import linprog

        D = self._D
        res = linprog(-np.r_[p, -1.0], A_ub=np.asarray(self._rows), b_ub=np.zeros(len(self._rows)),
                      bounds=[(-1.0, 1.0)] * D + [(None, None)], method="highs")
        if res.status != 0:
            raise RuntimeError(f"extreme_points: linprog failed: {res.message}")
        return float(-res.fun), res.x[:-1]


def _make_lp(D: int, backend: str):
    if backend in ("auto", "highs"):
        try:
            return _HighsLP(D)
        except (ImportError, AttributeError):
            if backend == "highs":
                raise
    return _LinprogLP(D)


def _basis_matrices(A: np.ndarray, basis: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The basis matrices ``(B, D + 1, D + 1)``: row-flipped columns of ``A``, or unit columns
    for the artificials (``basis < 0``: the artificial of row ``-1 - basis``)."""
    art = basis < 0
    cols = A[:, np.maximum(basis, 0)].transpose(1, 0, 2) * s[:, :, None]
    cols[np.broadcast_to(art[:, None, :], cols.shape)] = 0.0
    ai, ak = np.nonzero(art)
    cols[ai, -1 - basis[ai, ak], ak] = 1.0
    return cols


def _artificial_start(b):
    """The all-artificial start of each problem: row signs ``s`` that make it feasible, ``|b|``,
    the basic solution, the basis inverses, the basic costs and the basis (negative: the
    artificial of that row)."""
    B, D1 = b.shape
    s = np.where(b < 0, -1.0, 1.0)
    bp = np.abs(b)
    return (s, bp, bp.copy(), np.tile(np.eye(D1), (B, 1, 1)), np.ones((B, D1)),
            np.tile(-1 - np.arange(D1), (B, 1)))


def _refactorise(A, basis, s, bp):
    """Basis inverses and basic solutions computed afresh (raises ``LinAlgError`` when singular)."""
    Bi = np.linalg.inv(_basis_matrices(A, basis, s))
    return Bi, np.maximum(np.matmul(Bi, bp[:, :, None])[:, :, 0], 0.0)


def _warm_start(A, start, s, bp, Bi, x, basis, cB) -> None:
    """Start the problems given a basis in ``start`` from it where it is invertible and feasible
    (in place); the others keep the artificial basis."""
    warm = np.flatnonzero((start >= 0).any(axis=1))
    if warm.size == 0:
        return
    try:
        Bw = np.linalg.inv(_basis_matrices(A, start[warm], s[warm]))
        xw = np.matmul(Bw, bp[warm][:, :, None])[:, :, 0]
        ok = np.all(xw >= -1e-9, axis=1) & np.all(np.isfinite(xw), axis=1)
    except np.linalg.LinAlgError:
        ok = np.zeros(warm.size, dtype=bool)
    w = warm[ok]
    if w.size:
        Bi[w] = Bw[ok]
        x[w] = np.maximum(xw[ok], 0.0)
        basis[w] = start[w]
        cB[w] = (start[w] < 0).astype(float)


def _price(A, inv_norm, cB, Bi, s):
    """The phase-1 duals ``yt``, the entering column ``q`` of each problem and whether none enters."""
    yt = np.matmul(cB[:, None, :], Bi)[:, 0, :] * s
    # y . A'_j / |A_j|: a column enters while this is positive (Dantzig's rule on normalised
    # columns, a static steepest edge: far fewer pivots on heavy-tailed clouds)
    R = yt @ A
    R *= inv_norm
    q = R.argmax(axis=1)
    done = R[np.arange(q.size), q] <= 1e-12 * np.maximum(1.0, np.abs(yt).sum(axis=1))
    return yt, q, done


def _ratio_test(A, q, s, Bi, x):
    """The entering column in the basis ``d``, the leaving row ``r`` and the step ``theta``
    (infinite when unbounded)."""
    col = A[:, q].T * s
    d = np.matmul(Bi, col[:, :, None])[:, :, 0]
    pos = d > 1e-11
    ratio = np.where(pos, x / np.where(pos, d, 1.0), np.inf)
    r = ratio.argmin(axis=1)
    return d, r, ratio[np.arange(r.size), r]


def _finished_status(A, basis, s, bp, x, cB, tol):
    """Status of problems at their phase-1 optimum: 0 inside (certified: the basic solution
    reproduces ``b``, the artificials' share is at most ``tol``), 1 outside, 2 uncertified."""
    obj = (cB * x).sum(axis=1)
    inside = obj <= tol
    uncertified = np.zeros(obj.size, dtype=bool)
    if inside.any():
        cols = _basis_matrices(A, basis[inside], s[inside])
        resid = np.abs(bp[inside] - np.matmul(cols, x[inside][:, :, None])[:, :, 0]).sum(axis=1)
        uncertified[np.flatnonzero(inside)[resid > tol]] = True
    return np.where(uncertified, 2, np.where(inside, 0, 1))


def _pivot(x, Bi, cB, basis, q, d, r, theta) -> None:
    """Column ``q`` enters at row ``r`` with step ``theta``: update the solution and the basis
    inverse by an eta pivot (in place)."""
    ar = np.arange(x.shape[0])
    x -= theta[:, None] * d
    np.maximum(x, 0.0, out=x)
    x[ar, r] = theta
    row = Bi[ar, r, :] / d[ar, r][:, None]
    Bi -= d[:, :, None] * row[:, None, :]
    Bi[ar, r, :] = row
    cB[ar, r] = 0.0
    basis[ar, r] = q


def _batch_phase1(A: np.ndarray, b: np.ndarray, *, tol: float, max_iter: int, start=None):
    """Phase-1 simplex for ``A lam = b_i, lam >= 0`` for many right-hand sides ``b_i`` at once.

    ``A = [E^T; 1^T]`` is ``(D + 1, m)``, ``b`` is ``(B, D + 1)`` (``[p_i, 1]``). Every problem
    starts from the all-artificial basis and runs Dantzig's rule on normalised columns; the
    basis inverses ``(B, D + 1, D + 1)`` are updated by eta pivots and refactorised every
    ``2 (D + 1)`` iterations; the arrays are compacted as problems finish. Returns
    ``status (B,)`` (0: ``p_i`` in ``conv(E)``, 1: outside, 2: unresolved) and the phase-1
    duals ``y (B, D + 1)``: for an outside point ``y[:D] . e + y[D] <= 0`` for every column
    and ``y . b_i > tol``, so ``y[:D]`` separates ``p_i`` from ``E``, and the final bases
    ``(B, D + 1)`` (column indices; negative: artificial), from which a later call with more
    columns can start (``start (B, D + 1)``: such bases, rows without a column index start
    from the artificials).
    """
    D1 = A.shape[0]
    B = b.shape[0]
    inv_norm = 1.0 / np.sqrt((A * A).sum(axis=0))
    status = np.full(B, 2)
    duals = np.zeros((B, D1))
    # working arrays of the problems still running (compacted as they finish)
    ids = np.arange(B)
    s, bp, x, Bi, cB, basis = _artificial_start(b)
    final_basis = basis.copy()
    if start is not None:
        _warm_start(A, start, s, bp, Bi, x, basis, cB)
    for it in range(max_iter):
        if ids.size == 0:
            break
        if it and it % (2 * D1) == 0:
            try:
                Bi, x = _refactorise(A, basis, s, bp)
            except np.linalg.LinAlgError:
                break  # all left unresolved: the exact fallback takes them
        yt, q, done = _price(A, inv_norm, cB, Bi, s)
        d, r, theta = _ratio_test(A, q, s, Bi, x)
        stop = done | ~np.isfinite(theta)  # optimal, or unbounded (numerically): unresolved
        if stop.any():
            fin = np.flatnonzero(done)
            duals[ids[fin]] = yt[fin]
            status[ids[fin]] = _finished_status(A, basis[fin], s[fin], bp[fin], x[fin], cB[fin], tol)
            final_basis[ids[fin]] = basis[fin]
            keep = ~stop
            ids, s, bp, x, Bi, cB, basis, q, d, r, theta = (
                a[keep] for a in (ids, s, bp, x, Bi, cB, basis, q, d, r, theta))
            if ids.size == 0:
                break
        _pivot(x, Bi, cB, basis, q, d, r, theta)
    return status, duals, final_basis


def _new_vertices(Y: np.ndarray, directions: np.ndarray):
    """For each direction, the point of the unique maximum dot product (ties: lexicographic max)."""
    out = np.empty(directions.shape[0], dtype=np.intp)
    chunk = max(1, int(4_000_000 // max(Y.shape[0], 1)))
    for s0 in range(0, directions.shape[0], chunk):
        S = directions[s0:s0 + chunk] @ Y.T  # (k, N): row-wise reductions are contiguous
        top = S.argmax(axis=1)
        best = S[np.arange(S.shape[0]), top]
        near = S >= (best - 1e-12 * np.maximum(1.0, np.abs(best)))[:, None]
        out[s0:s0 + chunk] = top
        for k in np.flatnonzero(near.sum(axis=1) > 1):
            ties = np.flatnonzero(near[k])
            out[s0 + k] = ties[np.lexsort(Y[ties].T[::-1])[-1]]
    return out


def _clarkson_batched(Y: np.ndarray, is_ext: np.ndarray, *, tol: float, max_iter: int):
    """Rounds of batched LP tests; returns the points left unresolved (for the exact fallback)."""
    N, D = Y.shape
    pending = ~is_ext
    failed = np.zeros(N, dtype=bool)
    saved = np.tile(-1 - np.arange(D + 1), (N, 1))  # last basis of each point, as point indices
    n_lp = n_rounds = 0
    while True:
        P = np.flatnonzero(pending & ~failed)
        if P.size == 0:
            break
        n_rounds += 1
        in_round = is_ext.copy()
        E = np.flatnonzero(in_round)
        A = np.vstack([Y[E].T, np.ones(E.size)])
        chunk = max(64, int(2_000_000 // max(E.size, 1)))
        for s0 in range(0, P.size, chunk):
            Pc = P[s0:s0 + chunk]
            # warm start: the final basis of the point's previous test (E has only grown)
            start = saved[Pc]
            col = np.searchsorted(E, np.maximum(start, 0))
            start = np.where(start >= 0, col, start)
            status, duals, bases = _batch_phase1(A, np.c_[Y[Pc], np.ones(Pc.size)], tol=tol,
                                                 max_iter=max_iter, start=start)
            saved[Pc] = np.where(bases >= 0, E[np.maximum(bases, 0)], bases)
            n_lp += Pc.size
            pending[Pc[status == 0]] = False
            failed[Pc[status == 2]] = True
            out = np.flatnonzero(status == 1)
            if out.size:
                q = _new_vertices(Y, duals[out, :D])
                again = in_round[q]  # numerically failed separation: leave it to the exact fallback
                failed[Pc[out[again]]] = True
                fresh = np.unique(q[~again])
                is_ext[fresh] = True
                pending[fresh] = False
    return np.flatnonzero(pending & ~is_ext), n_lp, n_rounds


def _clarkson_sequential(Y: np.ndarray, is_ext: np.ndarray, candidates, *, tol: float, backend: str):
    """One LP per test on a warm-started HiGHS model (or linprog), Clarkson's loop."""
    lp = _make_lp(Y.shape[1], backend)
    for j in np.flatnonzero(is_ext):
        lp.add(Y[j])
    n_lp = 0
    for p in candidates:
        while not is_ext[p]:
            obj, c = lp.solve(Y[p])
            n_lp += 1
            if obj <= tol:
                break  # p in conv(E) (within tol): not a vertex
            q = _argmax_outside(Y, c, is_ext)
            lp.add(Y[q])
            is_ext[q] = True
    return n_lp, lp.backend


def _clarkson(Y: np.ndarray, *, tol: float, rng, n_directions: int, backend: str, max_iter: int):
    N, D = Y.shape
    is_ext = np.zeros(N, dtype=bool)
    pre = _prefilter(Y, rng, n_directions)
    is_ext[pre] = True
    # outermost first: they are the likeliest vertices, and they grow E quickly
    order = np.argsort(-np.einsum("ij,ij->i", Y, Y), kind="stable")
    extra = {}
    if backend in ("auto", "batch"):
        left, n_lp, n_rounds = _clarkson_batched(Y, is_ext, tol=tol, max_iter=max_iter)
        extra = {"n_rounds": n_rounds, "n_fallback": int(left.size)}
        used = "batch"
        if left.size:
            keep = np.zeros(N, dtype=bool)
            keep[left] = True
            try:
                n2, fb = _clarkson_sequential(Y, is_ext, order[keep[order]], tol=tol, backend="auto")
            except (AttributeError, TypeError):  # scipy's private HiGHS bindings changed
                n2, fb = _clarkson_sequential(Y, is_ext, order[keep[order]], tol=tol, backend="linprog")
            n_lp += n2
            used = f"batch+{fb}"
    else:
        n_lp, used = _clarkson_sequential(Y, is_ext, order, tol=tol, backend=backend)
    return np.flatnonzero(is_ext), len(pre), n_lp, used, extra


def _qhull(Y: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    return np.sort(ConvexHull(Y).vertices)


def extreme_points(points, *, tol=1e-9, method="clarkson", degenerate="subspace",
                   rank_tol=1e-10, n_directions=None, lp_backend="auto", max_iter=None, seed=0,
                   return_info=False):
    """Indices of the vertices of the convex hull of a point cloud, exactly.

    Parameters
    ----------
    points : (N, D) array_like
        The points.
    tol : float, optional
        Absolute tolerance of the containment test, in whitened coordinates (the cloud
        centred and scaled to unit variance along each principal axis, so relative to
        its spread): a point whose distance to the hull of the vertices is at most
        ``tol`` (L1 residual of the phase-1 LP) is not a vertex. Points on a face of the
        hull but not at a corner are not vertices.
    method : {"clarkson", "qhull"}, optional
        ``"clarkson"``: LP tests in Clarkson's output-sensitive scheme (scales to 30-D).
        ``"qhull"``: ``scipy.spatial.ConvexHull``, exponential in ``D`` (a reference).
    degenerate : {"subspace", "raise"}, optional
        What to do when the points span an affine subspace of dimension ``r < D``
        (singular values of the centred cloud below ``rank_tol`` times the largest):
        ``"subspace"`` (default) computes the hull inside that subspace -- an affine map,
        so the vertices are the same -- and ``"raise"`` raises a ``ValueError``.
    rank_tol : float, optional
        Relative singular-value threshold of the rank test, in [0, 1).
    n_directions : int, optional
        Random directions of the prefilter (the maximiser along a direction is a vertex).
        Default ``max(64, 16 * D)``.
    lp_backend : {"auto", "batch", "highs", "linprog"}, optional
        ``"batch"`` (what ``"auto"`` means): the vectorised phase-1 simplex in rounds,
        HiGHS for any test it leaves unresolved. ``"highs"``: one warm-started HiGHS model, rows added as vertices are found (the
        ``highspy`` bindings when installed, else the same bindings shipped inside scipy);
        ``"linprog"``: ``scipy.optimize.linprog`` rebuilt for each test (slow, a reference).
        Both sequential back-ends are references for the batch.
    max_iter : int, optional
        Simplex iterations per batched test before it is handed to HiGHS
        (default ``50 (D + 1)``).
    seed : int, optional
        Seed of the prefilter's random directions (the result does not depend on it).
    return_info : bool, optional
        Also return a :class:`HullInfo`.

    Returns
    -------
    indices : (H,) ndarray of int
        Sorted indices into ``points`` of the hull vertices; of duplicated points only
        the first occurrence is returned (points closer than ``10 tol`` in the whitened
        coordinates count as duplicates).
    info : HullInfo
        Only with ``return_info=True``.

    Raises
    ------
    ValueError
        Bad input (e.g. a ``rank_tol`` outside [0, 1)), or a degenerate cloud with ``degenerate="raise"``.
    """
    X = _validate(points)
    _check_hull_options(method=method, degenerate=degenerate, lp_backend=lp_backend, tol=tol, rank_tol=rank_tol)
    D = X.shape[1]
    _, first = np.unique(X, axis=0, return_index=True)
    distinct = np.sort(first)  # the first occurrence of each distinct point
    Y, rank = _whiten(X[distinct], rank_tol)
    if rank < D and degenerate == "raise":
        raise ValueError(
            f"points: expected points spanning {D} dimensions, got a cloud of affine rank {rank} "
            f"(degenerate; pass degenerate='subspace' to compute the hull in that subspace)")
    local, info = _whitened_hull(Y, rank, method=method, tol=tol, n_directions=n_directions,
                                 lp_backend=lp_backend, max_iter=max_iter, seed=seed)
    if local.size > 1 and rank >= 1:
        local = _merge_near_duplicates(Y, local, 10.0 * max(tol, 1e-12))
    indices = np.sort(distinct[local]).astype(np.intp)
    return (indices, info) if return_info else indices


def _check_hull_options(*, method, degenerate, lp_backend, tol, rank_tol) -> None:
    """``ValueError`` naming the first of :func:`extreme_points`' options it cannot take."""
    if method not in _METHODS:
        raise ValueError(f"method: expected one of {_METHODS}, got {method!r}")
    if degenerate not in _DEGENERATE:
        raise ValueError(f"degenerate: expected one of {_DEGENERATE}, got {degenerate!r}")
    if lp_backend not in _BACKENDS:
        raise ValueError(f"lp_backend: expected one of {_BACKENDS}, got {lp_backend!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: expected a finite number >= 0, got {tol!r}")
    check_number("rank_tol", rank_tol, low=0.0, high=1.0, inclusive=(True, False))


def _whitened_hull(Y, rank, *, method, tol, n_directions, lp_backend, max_iter, seed) -> tuple:
    """``(local, info)``: the hull vertices of the distinct whitened points ``Y`` ((n, rank); their rows) and
    the :class:`HullInfo`; the low ranks and a simplex need no test."""
    n = Y.shape[0]
    info_kw = dict(rank=rank, n_distinct=n)
    if rank == 0:
        return np.array([0]), HullInfo(**info_kw)
    if rank == 1:
        return np.unique([Y[:, 0].argmin(), Y[:, 0].argmax()]), HullInfo(**info_kw)
    if n <= rank + 1:  # rank + 1 affinely independent points: a simplex, all vertices
        return np.arange(n), HullInfo(**info_kw)
    if method == "qhull":
        return _qhull(Y), HullInfo(**info_kw, lp_backend="qhull")
    local, n_pre, n_lp, backend, extra = _clarkson(
        Y, tol=tol, rng=np.random.default_rng(seed),
        n_directions=int(max(64, 16 * rank) if n_directions is None else n_directions), backend=lp_backend,
        max_iter=int(max_iter) if max_iter is not None else 50 * (rank + 1))
    return local, HullInfo(**info_kw, n_prefilter=n_pre, n_lp=n_lp, lp_backend=backend, extra=extra)


def _merge_near_duplicates(Y: np.ndarray, local: np.ndarray, radius: float) -> np.ndarray:
    """Points within ``radius`` (whitened) of a vertex are the same point: keep the first index.

    Two points that close have projections on any unit vector closer than ``radius``, so only
    the runs of such projections (sorted) are searched, usually none.
    """
    from scipy.spatial import cKDTree

    u = np.random.default_rng(12345).standard_normal(Y.shape[1])
    proj = Y @ (u / np.linalg.norm(u))
    order = np.argsort(proj, kind="stable")
    close = np.diff(proj[order]) <= radius
    if not close.any():
        return local
    cand = np.unique(np.r_[order[:-1][close], order[1:][close]])
    is_vertex = np.zeros(Y.shape[0], dtype=bool)
    is_vertex[local] = True
    vc = cand[is_vertex[cand]]
    if vc.size == 0:
        return local
    pairs = cKDTree(Y[cand]).sparse_distance_matrix(cKDTree(Y[vc]), radius, output_type="ndarray")
    first = vc.copy()
    if pairs.size:
        np.minimum.at(first, pairs["j"], cand[pairs["i"]])
    keep = local[~np.isin(local, vc)]
    return np.unique(np.r_[keep, first])

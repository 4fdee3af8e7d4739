"""Exact extreme points (vertices of the convex hull) of a point cloud in any dimension.

The paper (section 3.3.2) takes the samples on the convex hull of the first 8
appearance dimensions as the candidate extreme expressions. Facet enumeration
(Qhull) is exponential in the dimension -- tens of seconds and a gigabyte for
5000 Gaussian points in 8-D, and it does not finish in 10-D -- but only the
*vertices* are needed, and those are found exactly by linear programming in
Clarkson's output-sensitive scheme [1]_: each point is tested against the set
``E`` of vertices found so far; when it is not in ``conv(E)`` the separating
direction of the LP gives a new vertex by a maximum dot product over all the
points. Each LP has ``D + 1`` variables and ``|E| <= H`` constraints, and at
most ``N + H`` of them are solved.

References
----------
.. [1] K. L. Clarkson, "More output-sensitive geometric algorithms", FOCS 1994.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["extreme_points", "HullInfo"]

_METHODS = ("clarkson", "qhull")
_DEGENERATE = ("subspace", "raise")
_BACKENDS = ("auto", "highs", "linprog")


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
        ``"highspy"``, ``"scipy-highs"``, ``"linprog"``, ``"qhull"`` or ``"none"``.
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
    found = []
    for start in range(0, U.shape[1], 256):
        S = Y @ U[:, start:start + 256]
        top = S.argmax(axis=0)
        best = S[top, np.arange(S.shape[1])]
        # keep only directions whose maximiser is unique (strict by a margin)
        n_at_top = (S >= best - 1e-12 * np.maximum(1.0, np.abs(best))).sum(axis=0)
        found.append(top[n_at_top == 1])
    # Each point in its own direction: y_i is a vertex if y_i . y_i > y_i . y_j for all j != i.
    sq = np.einsum("ij,ij->i", Y, Y)
    chunk = max(1, int(4_000_000 // max(N, 1)))
    for start in range(0, N, chunk):
        G = Y[start:start + chunk] @ Y.T
        own = sq[start:start + chunk]
        rows = np.arange(G.shape[0])
        G[rows, start + rows] = -np.inf
        margin = 1e-9 * np.maximum(1.0, own)
        found.append(start + np.flatnonzero(G.max(axis=1) < own - margin))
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


def _clarkson(Y: np.ndarray, *, tol: float, rng, n_directions: int, backend: str):
    N, D = Y.shape
    is_ext = np.zeros(N, dtype=bool)
    lp = _make_lp(D, backend)
    pre = _prefilter(Y, rng, n_directions)
    for j in pre:
        lp.add(Y[j])
    is_ext[pre] = True
    n_lp = 0
    # outermost first: they are the likeliest vertices, and they grow E quickly
    order = np.argsort(-np.einsum("ij,ij->i", Y, Y), kind="stable")
    for p in order:
        while not is_ext[p]:
            obj, c = lp.solve(Y[p])
            n_lp += 1
            if obj <= tol:
                break  # p in conv(E) (within tol): not a vertex
            q = _argmax_outside(Y, c, is_ext)
            lp.add(Y[q])
            is_ext[q] = True
    return np.flatnonzero(is_ext), len(pre), n_lp, lp.backend


def _qhull(Y: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull

    return np.sort(ConvexHull(Y).vertices)


def extreme_points(points, *, tol=1e-9, method="clarkson", degenerate="subspace",
                   rank_tol=1e-10, n_directions=None, lp_backend="auto", seed=0,
                   return_info=False):
    """Indices of the vertices of the convex hull of a point cloud, exactly.

    Parameters
    ----------
    points : (N, D) array_like
        The points.
    tol : float, optional
        A point counts as a vertex when it lies farther than ``tol`` outside the hull of
        the others, measured along a direction normalised to unit max-norm in the
        whitened coordinates (the cloud centred and scaled to unit variance along each
        principal axis), so ``tol`` is relative to the spread of the cloud. Points on a
        face of the hull but not at a corner are not vertices.
    method : {"clarkson", "qhull"}, optional
        ``"clarkson"``: LP tests in Clarkson's output-sensitive scheme (scales to 30-D).
        ``"qhull"``: ``scipy.spatial.ConvexHull``, exponential in ``D`` (a reference).
    degenerate : {"subspace", "raise"}, optional
        What to do when the points span an affine subspace of dimension ``r < D``
        (singular values of the centred cloud below ``rank_tol`` times the largest):
        ``"subspace"`` (default) computes the hull inside that subspace -- an affine map,
        so the vertices are the same -- and ``"raise"`` raises a ``ValueError``.
    rank_tol : float, optional
        Relative singular-value threshold of the rank test.
    n_directions : int, optional
        Random directions of the prefilter (the maximiser along a direction is a vertex).
        Default ``max(64, 16 * D)``.
    lp_backend : {"auto", "highs", "linprog"}, optional
        ``"highs"``: one warm-started HiGHS model, rows added as vertices are found (the
        ``highspy`` bindings when installed, else the same bindings shipped inside scipy);
        ``"linprog"``: ``scipy.optimize.linprog`` rebuilt for each test (slow, a reference).
        ``"auto"``: ``"highs"`` when importable, else ``"linprog"``.
    seed : int, optional
        Seed of the prefilter's random directions (the result does not depend on it).
    return_info : bool, optional
        Also return a :class:`HullInfo`.

    Returns
    -------
    indices : (H,) ndarray of int
        Sorted indices into ``points`` of the hull vertices; of duplicated points only
        the first occurrence is returned.
    info : HullInfo
        Only with ``return_info=True``.

    Raises
    ------
    ValueError
        Bad input, or a degenerate cloud with ``degenerate="raise"``.
    """
    X = _validate(points)
    if method not in _METHODS:
        raise ValueError(f"method: expected one of {_METHODS}, got {method!r}")
    if degenerate not in _DEGENERATE:
        raise ValueError(f"degenerate: expected one of {_DEGENERATE}, got {degenerate!r}")
    if lp_backend not in _BACKENDS:
        raise ValueError(f"lp_backend: expected one of {_BACKENDS}, got {lp_backend!r}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: expected a finite number >= 0, got {tol!r}")
    N, D = X.shape
    _, first = np.unique(X, axis=0, return_index=True)
    distinct = np.sort(first)  # the first occurrence of each distinct point
    Xd = X[distinct]
    Y, rank = _whiten(Xd, rank_tol)
    if rank < D and degenerate == "raise":
        raise ValueError(
            f"points: expected points spanning {D} dimensions, got a cloud of affine rank {rank} "
            f"(degenerate; pass degenerate='subspace' to compute the hull in that subspace)")
    n = Xd.shape[0]
    info_kw = dict(rank=rank, n_distinct=n)
    if rank == 0:
        local, info = np.array([0]), HullInfo(**info_kw)
    elif rank == 1:
        local, info = np.unique([Y[:, 0].argmin(), Y[:, 0].argmax()]), HullInfo(**info_kw)
    elif n <= rank + 1:
        # rank + 1 affinely independent points: a simplex, all vertices
        local, info = np.arange(n), HullInfo(**info_kw)
    elif method == "qhull":
        local, info = _qhull(Y), HullInfo(**info_kw, lp_backend="qhull")
    else:
        if n_directions is None:
            n_directions = max(64, 16 * rank)
        rng = np.random.default_rng(seed)
        local, n_pre, n_lp, backend = _clarkson(Y, tol=tol, rng=rng, n_directions=int(n_directions),
                                                backend=lp_backend)
        info = HullInfo(**info_kw, n_prefilter=n_pre, n_lp=n_lp, lp_backend=backend)
    indices = np.sort(distinct[local]).astype(np.intp)
    return (indices, info) if return_info else indices

"""Mean shift on the unit hypersphere: the dominant directions among the hull samples.

Section 3.3.2 of the paper: the convex hull meets the sample cloud at groups of
neighbouring points that stand for one dominant direction each; a mean-shift
over the hull samples' directions (seen from the neutral face) merges each group
into one mode while isolated hull samples stay their own.

The kernel is the von Mises-Fisher kernel on angles,
``k(theta) = exp((cos theta - 1) / h^2)``, which is ``exp(-theta^2 / (2 h^2))`` for small
angles, i.e. a Gaussian of standard deviation ``h`` radians along the sphere. The
mean-shift step of this kernel is ``m <- normalise(sum_i w_i k(x_i . m) x_i)`` [1]_,
run from every sample at once; converged points closer than ``merge * h`` join one
mode.

References
----------
.. [1] T. Kobayashi and N. Otsu, "Von Mises-Fisher mean shift for clustering on a
   hypersphere", ICPR 2010.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MeanShiftResult", "spherical_mean_shift", "default_bandwidth"]

_MAX_DEFAULT = math.pi / 8
#: The narrowest bandwidth (radians): the cosine of smaller angles is 1 in double precision, so a narrower kernel
#: tells no more directions apart (and its inverse square overflows).
_MIN_BANDWIDTH = 1e-6


@dataclass(frozen=True)
class MeanShiftResult:
    """Modes of a spherical mean shift.

    Attributes
    ----------
    modes : (K, D) ndarray
        Unit vectors, ordered by decreasing total weight of their members.
    labels : (N,) ndarray of int
        The mode of each input direction.
    bandwidth : float
        The kernel bandwidth used, radians.
    representatives : (K,) ndarray of int
        For each mode, the index of the member direction closest to it (the paper's
        representative hull sample).
    counts : (K,) ndarray of int
        Members of each mode.
    n_iter : int
        Mean-shift iterations run.
    converged : bool
        Whether every trajectory moved less than ``tol`` at the last iteration.
    """

    modes: np.ndarray
    labels: np.ndarray
    bandwidth: float
    representatives: np.ndarray
    counts: np.ndarray
    n_iter: int = 0
    converged: bool = True

    def __iter__(self):
        """``modes, labels = spherical_mean_shift(...)`` (the contract in ARCHITECTURE.md)."""
        return iter((self.modes, self.labels))


def _validate_directions(directions) -> np.ndarray:
    try:
        X = np.asarray(directions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"directions: expected an (N, D) array of numbers, got {type(directions).__name__}") from exc
    if X.ndim != 2 or X.shape[0] < 1 or X.shape[1] < 2:
        raise ValueError(f"directions: expected an (N, D) array with N >= 1 and D >= 2, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("directions: expected finite values, got NaN or infinity")
    norms = np.linalg.norm(X, axis=1)
    bad = np.flatnonzero(norms <= 1e-300)
    if bad.size:
        raise ValueError(f"directions: expected non-zero vectors, got zero rows at indices {bad[:5].tolist()}")
    return X / norms[:, None]


def _angles(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(A @ B.T, -1.0, 1.0))


def default_bandwidth(directions, *, k=None) -> float:
    """The data-driven bandwidth rule: the median angle from each direction to its ``k``-th nearest.

    ``k = ceil(sqrt(N))`` (at most ``N - 1``) by default: large enough that a group of
    neighbouring samples is covered by the kernel (the kernel density of a group is then
    unimodal), small enough that groups ``k`` or more apart stay separate. Exact duplicates
    are counted once, and the result is capped at ``pi / 8`` (22.5 degrees) so that
    directions 45 degrees or more apart -- different expressions -- are never merged by the
    default, whatever the sampling (with very few directions the median neighbour angle is
    the gap between them).

    Parameters
    ----------
    directions : (N, D) array_like
        Non-zero vectors (normalised here).
    k : int, optional
        The neighbour rank.

    Returns
    -------
    float
        Radians, in ``[1e-6, pi / 8]``; ``pi / 8`` when ``N == 1``.
    """
    X = _validate_directions(directions)
    X = np.unique(X, axis=0)
    N = X.shape[0]
    if N < 2:
        return _MAX_DEFAULT
    if k is None:
        k = math.ceil(math.sqrt(N))
    k = int(min(max(k, 1), N - 1))
    A = _angles(X, X)
    np.fill_diagonal(A, np.inf)
    kth = np.partition(A, k - 1, axis=1)[:, k - 1]
    return float(min(max(np.median(kth), _MIN_BANDWIDTH), _MAX_DEFAULT))


def _fuse_trajectories(M, owner, alive, active, radius) -> None:
    """Fuse trajectories closer than ``radius`` into the lowest-numbered one (in place)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    live = np.flatnonzero(alive)
    if live.size < 2:
        return
    pairs = cKDTree(M[live]).query_pairs(radius, output_type="ndarray")
    if pairs.size == 0:
        return
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(live.size, live.size))
    _, comp = connected_components(g, directed=False)
    leader = np.full(comp.max() + 1, live.size)
    np.minimum.at(leader, comp, np.arange(live.size))
    target = live[leader[comp]]  # each live trajectory -> the leader of its group
    remap = np.arange(M.shape[0])
    remap[live] = target
    owner[:] = remap[owner]
    fused = live[target != live]
    alive[fused] = False
    # a group keeps moving while any of its members did
    np.logical_or.at(active, target, active[live])


def _check_options(X, bandwidth, weights, max_iter, tol, merge):
    """Validate the options; return the weights (summing to 1: only their ratios count) and the bandwidth."""
    N = X.shape[0]
    if weights is None:
        w = np.ones(N)
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (N,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.max(initial=0.0) > 0:
            raise ValueError(f"weights: expected ({N},) finite non-negative values with a positive sum, "
                             f"got shape {w.shape}")
        w = w / w.max()  # at most 1 first: the sum of huge weights overflows
    w = w / w.sum()
    if bandwidth is None:
        h = default_bandwidth(X)
    else:
        h = float(bandwidth)
        if not (np.isfinite(h) and h >= _MIN_BANDWIDTH):
            raise ValueError(f"bandwidth: expected a number of radians >= {_MIN_BANDWIDTH:g}, got {bandwidth!r}")
    if tol is not None and not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol: expected a positive fraction of the bandwidth, got {tol!r}")
    if not (int(max_iter) >= 1):
        raise ValueError(f"max_iter: expected a positive integer, got {max_iter!r}")
    if not (np.isfinite(merge) and merge > 0):
        raise ValueError(f"merge: expected a positive fraction of the bandwidth, got {merge!r}")
    return w, h


def _kernel(M, X, w, inv_h2):
    """Weighted kernel values ``(len(M), N)`` between the points ``M`` and the directions ``X``."""
    return np.exp((M @ X.T - 1.0) * inv_h2) * w


def _shift_rows(M, rows, X, w, inv_h2, tol_rad, active) -> None:
    """One mean-shift step of the trajectories ``rows`` (in place); those moving less than
    ``tol_rad`` become inactive."""
    new = _kernel(M[rows], X, w, inv_h2) @ X
    norm = np.linalg.norm(new, axis=1)
    ok = norm > 1e-300
    new[ok] /= norm[ok, None]
    new[~ok] = M[rows][~ok]
    moved = np.arccos(np.clip(np.einsum("ij,ij->i", new, M[rows]), -1.0, 1.0))
    M[rows] = new
    active[rows] = moved >= tol_rad


def _shift(X, w, h, inv_h2, tol_rad, max_iter, chunk):
    """Run every trajectory to convergence; return the end point of each direction's trajectory,
    the iterations run and whether all converged."""
    N = X.shape[0]
    fuse = 1e-2 * h  # trajectories this close follow the same path: keep one
    M = X.copy()
    owner = np.arange(N)  # the trajectory each input direction follows
    alive = np.ones(N, dtype=bool)  # trajectories still computed (not fused into another)
    active = np.ones(N, dtype=bool)  # ... and not yet converged
    n_iter = 0
    for n_iter in range(1, int(max_iter) + 1):
        idx = np.flatnonzero(active & alive)
        if idx.size == 0:
            n_iter -= 1
            break
        for s in range(0, idx.size, chunk):
            _shift_rows(M, idx[s:s + chunk], X, w, inv_h2, tol_rad, active)
        if n_iter % 5 == 0:
            _fuse_trajectories(M, owner, alive, active, fuse)
    converged = not (active & alive).any()
    return M[owner], n_iter, converged


def _density(M, X, w, inv_h2, chunk):
    """The kernel density at each point of ``M`` (to merge into the densest modes first)."""
    return np.concatenate([_kernel(M[s:s + chunk], X, w, inv_h2).sum(axis=1) for s in range(0, M.shape[0], chunk)])


def _merge_points(M, dens, radius):
    """Greedy merge, densest first: each point joins the nearest centre within ``radius`` or
    starts a new one. Returns the labels and the centres."""
    labels = np.full(M.shape[0], -1, dtype=np.intp)
    centres = []
    for i in np.argsort(-dens, kind="stable"):
        if centres:
            C = np.asarray(centres)
            ang = np.arccos(np.clip(C @ M[i], -1.0, 1.0))
            j = int(ang.argmin())
            if ang[j] < radius:
                labels[i] = j
                continue
        centres.append(M[i])
        labels[i] = len(centres) - 1
    return labels, centres


def _mode_means(M, w, labels, centres):
    """Each mode: the normalised weighted mean of its members' end points (its centre if that is 0)."""
    modes = np.zeros((len(centres), M.shape[1]))
    for j in range(len(centres)):
        members = labels == j
        m = (w[members, None] * M[members]).sum(axis=0)
        nm = np.linalg.norm(m)
        modes[j] = m / nm if nm > 1e-300 else centres[j]
    return modes


def _order_by_support(modes, labels, w):
    """Reorder the modes by decreasing total weight (then count); return modes, labels, counts."""
    K_modes = modes.shape[0]
    support = np.bincount(labels, weights=w, minlength=K_modes)
    counts = np.bincount(labels, minlength=K_modes)
    perm = np.lexsort((-counts, -support))
    relabel = np.empty(K_modes, dtype=np.intp)
    relabel[perm] = np.arange(K_modes)
    return modes[perm], relabel[labels], counts[perm]


def _representatives(X, modes, labels):
    """For each mode, the member direction closest to it."""
    reps = np.empty(modes.shape[0], dtype=np.intp)
    for j in range(modes.shape[0]):
        members = np.flatnonzero(labels == j)
        reps[j] = members[int(np.argmax(X[members] @ modes[j]))]
    return reps


def spherical_mean_shift(directions, *, bandwidth=None, weights=None, max_iter=500, tol=None,
                         merge=0.5):
    """Modes of the directions' kernel density on the unit hypersphere.

    Parameters
    ----------
    directions : (N, D) array_like
        Non-zero vectors (normalised here), e.g. hull samples minus the neutral face.
    bandwidth : float, optional
        Kernel standard deviation in radians, at least ``1e-6``. Default: :func:`default_bandwidth`, the
        median angle from each direction to its ``ceil(sqrt(N))``-th nearest neighbour,
        at most ``pi / 8``.
    weights : (N,) array_like, optional
        Non-negative weights of the directions, not all 0 (default all 1); only their ratios count
        (they are divided by their sum).
    max_iter : int, optional
        Iterations of the mean-shift update.
    tol : float, optional
        Convergence: every trajectory moves less than ``tol * bandwidth`` radians in one
        iteration (default ``1e-3``). Every 5 iterations, trajectories closer than
        ``0.01 * bandwidth`` are fused (they follow the same path), so the work shrinks as
        the samples gather at their modes.
    merge : float, optional
        Converged points closer than ``merge * bandwidth`` radians share a mode.

    Returns
    -------
    MeanShiftResult
        ``modes (K, D)``, ``labels (N,)``, ``bandwidth``, ``representatives (K,)``.

    Raises
    ------
    ValueError
        On bad input (zero vectors, NaN, negative, non-finite or all-zero weights, a bandwidth below
        ``1e-6`` radians).
    """
    X = _validate_directions(directions)
    w, h = _check_options(X, bandwidth, weights, max_iter, tol, merge)
    inv_h2 = 1.0 / (h * h)
    tol_rad = float(tol) * h if tol is not None else 1e-3 * h
    N = X.shape[0]
    chunk = max(1, int(2_000_000 // N))
    M, n_iter, converged = _shift(X, w, h, inv_h2, tol_rad, max_iter, chunk)
    labels, centres = _merge_points(M, _density(M, X, w, inv_h2, chunk), merge * h)
    modes, labels, counts = _order_by_support(_mode_means(M, w, labels, centres), labels, w)
    reps = _representatives(X, modes, labels)
    return MeanShiftResult(modes=modes, labels=labels, bandwidth=h, representatives=reps, counts=counts,
                           n_iter=n_iter, converged=bool(converged))

"""Similarity alignment of point sets and generalized Procrustes analysis.

Conventions (docs/ARCHITECTURE.md): points are ``(x, y)`` pixel coordinates; a
similarity is a ``(2, 3)`` matrix ``A`` applied as ``x' = A[:, :2] @ x + A[:, 2]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "ProcrustesResult",
    "generalized_procrustes",
    "similarity_align",
    "apply_similarity",
    "invert_similarity",
    "compose_similarity",
]


class ProcrustesResult(NamedTuple):
    """Result of :func:`generalized_procrustes` (also unpacks as a 3-tuple).

    Attributes
    ----------
    aligned : (N, P, 2) ndarray
        Every shape mapped onto the mean by its similarity ``transforms[i]``.
    mean : (P, 2) ndarray
        The mean shape, centred on the origin, with unit Frobenius norm.
    transforms : (N, 2, 3) ndarray
        ``aligned[i] = transforms[i][:, :2] @ shapes[i].T + transforms[i][:, 2]``.
    n_iter : int
        Iterations made.
    converged : bool
        Whether the mean moved less than ``tol`` at the last iteration.
    """

    aligned: np.ndarray
    mean: np.ndarray
    transforms: np.ndarray
    n_iter: int = 0
    converged: bool = True


def _as_points(points, name: str, *, batch: bool = False) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    want = 3 if batch else 2
    if arr.ndim != want or arr.shape[-1] != 2:
        shape = "(N, P, 2)" if batch else "(P, 2)"
        raise ValueError(f"{name}: expected a {shape} array of (x, y) points, got shape {arr.shape}")
    if arr.shape[-2] < 2:
        raise ValueError(f"{name}: expected at least 2 points, got {arr.shape[-2]}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0][:-1].tolist()
        raise ValueError(f"{name}: contains NaN or infinite coordinates (first at index {bad})")
    return arr


def _similarity_batch(src: np.ndarray, dst: np.ndarray, weights=None) -> np.ndarray:
    """Least-squares similarities mapping ``src[i]`` onto ``dst[i]``; (N, P, 2) -> (N, 2, 3)."""
    if weights is None:
        w = np.full(src.shape[:2], 1.0 / src.shape[1])
    else:
        w = weights / weights.sum(axis=-1, keepdims=True)
    mu_s = np.einsum("np,npk->nk", w, src)
    mu_d = np.einsum("np,npk->nk", w, dst)
    s = src - mu_s[:, None]
    d = dst - mu_d[:, None]
    norm = np.einsum("np,npk,npk->n", w, s, s)
    if np.any(norm <= 1e-24):
        i = int(np.argmax(norm <= 1e-24))
        raise ValueError(f"src: shape {i} has all its points at one place (zero spread)")
    a = np.einsum("np,npk,npk->n", w, s, d) / norm
    b = np.einsum("np,np->n", w, s[..., 0] * d[..., 1] - s[..., 1] * d[..., 0]) / norm
    out = np.empty((src.shape[0], 2, 3))
    out[:, 0, 0] = a
    out[:, 0, 1] = -b
    out[:, 1, 0] = b
    out[:, 1, 1] = a
    out[:, :, 2] = mu_d - np.einsum("nij,nj->ni", out[:, :, :2], mu_s)
    return out


def similarity_align(src, dst, *, weights=None) -> np.ndarray:
    """Least-squares similarity (rotation, uniform scale, translation) mapping ``src`` onto ``dst``.

    Minimises ``sum_i w_i |A[:, :2] @ src_i + A[:, 2] - dst_i|^2`` in closed form (no reflection).

    Parameters
    ----------
    src, dst : (P, 2) array_like
        Corresponding ``(x, y)`` points.
    weights : (P,) array_like, optional
        Non-negative weight of each correspondence.

    Returns
    -------
    A : (2, 3) ndarray
        ``dst ~ src @ A[:, :2].T + A[:, 2]``.
    """
    s = _as_points(src, "src")
    d = _as_points(dst, "dst")
    if s.shape != d.shape:
        raise ValueError(f"dst: expected the same shape as src {s.shape}, got {d.shape}")
    w = None
    if weights is not None:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (s.shape[0],) or np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() <= 0:
            raise ValueError(
                f"weights: expected ({s.shape[0]},) finite non-negative values with a positive sum, "
                f"got shape {w.shape}"
            )
        w = w[None]
    return _similarity_batch(s[None], d[None], w)[0]


def apply_similarity(transform, points) -> np.ndarray:
    """Apply a (2, 3) (or a batch (N, 2, 3)) affine matrix to (P, 2) (or (N, P, 2)) points."""
    A = np.asarray(transform, dtype=np.float64)
    x = np.asarray(points, dtype=np.float64)
    if A.shape[-2:] != (2, 3):
        raise ValueError(f"transform: expected a (2, 3) or (N, 2, 3) matrix, got shape {A.shape}")
    if x.shape[-1] != 2:
        raise ValueError(f"points: expected (..., 2) points, got shape {x.shape}")
    return x @ np.swapaxes(A[..., :2], -1, -2) + A[..., None, :, 2]


def invert_similarity(transform) -> np.ndarray:
    """Inverse of a (2, 3) affine matrix (or a batch of them)."""
    A = np.asarray(transform, dtype=np.float64)
    if A.shape[-2:] != (2, 3):
        raise ValueError(f"transform: expected a (2, 3) or (N, 2, 3) matrix, got shape {A.shape}")
    L = np.linalg.inv(A[..., :2])
    out = np.empty_like(A)
    out[..., :2] = L
    out[..., 2] = -np.einsum("...ij,...j->...i", L, A[..., 2])
    return out


def compose_similarity(outer, inner) -> np.ndarray:
    """The (2, 3) matrix of ``outer(inner(x))``."""
    O = np.asarray(outer, dtype=np.float64)
    I = np.asarray(inner, dtype=np.float64)
    out = np.empty(np.broadcast_shapes(O.shape, I.shape))
    out[..., :2] = O[..., :2] @ I[..., :2]
    out[..., 2] = np.einsum("...ij,...j->...i", O[..., :2], I[..., 2]) + O[..., 2]
    return out


def generalized_procrustes(shapes, *, max_iter: int = 100, tol: float = 1e-7, reference=None) -> ProcrustesResult:
    """Generalized Procrustes analysis under similarity transforms.

    Every shape is aligned (rotation, uniform scale, translation) onto a mean that is
    re-estimated until it moves less than ``tol``. The mean is centred on the origin with unit
    Frobenius norm; its orientation is that of ``reference`` (default: the first shape), so the
    result does not drift in rotation.

    Parameters
    ----------
    shapes : (N, P, 2) array_like
        ``N`` shapes of ``P`` ``(x, y)`` points, all finite.
    max_iter : int
        Maximum number of iterations.
    tol : float
        Convergence threshold on the Frobenius change of the (unit-norm) mean.
    reference : (P, 2) array_like, optional
        Shape that fixes the orientation of the mean (default ``shapes[0]``).

    Returns
    -------
    ProcrustesResult
        ``(aligned (N, P, 2), mean (P, 2), transforms (N, 2, 3), n_iter, converged)``.
    """
    X = _as_points(shapes, "shapes", batch=True)
    if X.shape[0] < 1:
        raise ValueError("shapes: expected at least one shape, got 0")
    if int(max_iter) < 1:
        raise ValueError(f"max_iter: expected a positive integer, got {max_iter}")
    if not tol > 0:
        raise ValueError(f"tol: expected a positive float, got {tol}")
    ref = X[0] if reference is None else _as_points(reference, "reference")
    if ref.shape != X.shape[1:]:
        raise ValueError(f"reference: expected shape {X.shape[1:]}, got {ref.shape}")
    spread = np.sum((X - X.mean(axis=1, keepdims=True)) ** 2, axis=(1, 2))
    if np.any(spread <= 1e-24):
        raise ValueError(f"shapes: shape {int(np.argmax(spread <= 1e-24))} has all its points at one place")

    def normalise(m):
        m = m - m.mean(axis=0)
        return m / np.linalg.norm(m)

    ref = normalise(ref)
    mean = ref
    converged = False
    n_iter = 0
    for n_iter in range(1, int(max_iter) + 1):
        T = _similarity_batch(X, np.broadcast_to(mean, X.shape))
        aligned = apply_similarity(T, X)
        new = normalise(aligned.mean(axis=0))
        # keep the orientation of the reference (align the new mean onto it, rotation only)
        R = _similarity_batch(new[None], ref[None])[0]
        new = normalise(apply_similarity(R, new))
        delta = np.linalg.norm(new - mean)
        mean = new
        if delta < tol:
            converged = True
            break
    T = _similarity_batch(X, np.broadcast_to(mean, X.shape))
    aligned = apply_similarity(T, X)
    return ProcrustesResult(aligned, mean, T, n_iter, converged)

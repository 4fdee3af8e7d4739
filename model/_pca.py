"""PCA helpers: component count for a share of variance, exact and streaming randomized PCA.

All routines see the data as ``N`` rows of ``D`` values that can be read in chunks
(``read(start, stop) -> (n, D) float32``), so a data set on disk (HDF5) never has to be in
memory at once. Each can leave out of the analysis a subspace given by its orthonormal basis
(``orthogonal_to``): the centred rows are projected onto its orthogonal complement first.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

__all__ = ["PCAResult", "n_components_for", "pca_exact", "pca_streaming", "cumulative_dims", "thin_pca",
           "orthonormal_columns"]

Reader = Callable[[int, int], np.ndarray]


class PCAResult(NamedTuple):
    """mean (D,), components (k, D) orthonormal rows, eigenvalues (k,) descending,
    total_variance (sum of all eigenvalues), params (N, k) of the rows."""

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    total_variance: float
    params: np.ndarray


def n_components_for(eigenvalues, total_variance: float, variance: float, *, max_components=None) -> int:
    """Smallest ``k`` whose first ``k`` eigenvalues hold ``variance`` of ``total_variance``.

    Limited to ``max_components`` and to the number of eigenvalues given; at least 1.
    """
    ev = np.asarray(eigenvalues, dtype=np.float64)
    if not 0 < variance <= 1:
        raise ValueError(f"variance: expected a share in (0, 1], got {variance}")
    cum = np.cumsum(ev) / total_variance
    k = int(np.searchsorted(cum, variance - 1e-12) + 1)
    k = min(k, ev.size)
    if max_components is not None:
        k = min(k, int(max_components))
    return max(k, 1)


def cumulative_dims(variance_ratio, thresholds=(0.75, 0.90, 0.98)) -> dict:
    """``{threshold: dims}``: dimensions needed for each share of variance (None when not reached)."""
    cum = np.cumsum(np.asarray(variance_ratio, dtype=np.float64))
    out = {}
    for t in thresholds:
        i = int(np.searchsorted(cum, t - 1e-12))
        out[float(t)] = i + 1 if i < cum.size else None
    return out


def orthonormal_columns(X) -> np.ndarray:
    """Orthonormal basis ``(M, r)`` of the span of the columns of a tall ``X (M, k)``, via its Gram matrix.

    Directions whose Gram eigenvalue is below ``1e-10`` of the largest (dependent columns) are dropped.
    """
    X = np.asarray(X, np.float64)
    w, V = np.linalg.eigh(X.T @ X)
    keep = w > 1e-10 * w.max()
    return (X @ V[:, keep]) / np.sqrt(w[keep])


def _remove(x: np.ndarray, Q) -> np.ndarray:
    """Rows ``x (n, D)`` minus their projection onto the orthonormal columns ``Q (D, K)`` (in place)."""
    if Q is not None:
        q = Q.astype(x.dtype, copy=False)
        x -= (x @ q) @ q.T
    return x


def _chunks(n: int, size: int):
    for start in range(0, n, size):
        yield start, min(n, start + size)


def thin_pca(D: np.ndarray, *, rtol: float = 1e-12):
    """PCA of centred rows ``D (n, m)`` with small ``m``: (sums of squares (k,), modes (k, m), scores (n, k)).

    Eigendecomposition of the ``m x m`` scatter matrix in float64 (cheaper and steadier than an SVD
    of a tall matrix on a busy machine); modes with a share below ``rtol`` of the largest are dropped.
    """
    D = np.asarray(D, np.float64)
    w, V = np.linalg.eigh(D.T @ D)
    w, V = np.maximum(w[::-1], 0.0), V[:, ::-1]
    keep = w > w[0] * rtol if w.size and w[0] > 0 else np.zeros(w.size, bool)
    w, V = w[keep], np.ascontiguousarray(V[:, keep])
    return w, V.T.copy(), D @ V


def _eigh(S: np.ndarray):
    """Ascending eigenvalues and eigenvectors of a symmetric matrix, in its precision.

    A float32 Gram/covariance product is decomposed in float32 through torch (MKL's LAPACK: about
    3x faster than numpy's float64 ``eigh`` on 3000 x 3000); a float64 one (or any, when torch is
    not importable) by numpy in float64.
    """
    if S.dtype != np.float64:
        try:
            import torch
        except ImportError:  # pragma: no cover - torch is a dependency
            pass
        else:
            w, V = torch.linalg.eigh(torch.from_numpy(np.ascontiguousarray(S, np.float32)))
            return w.numpy().astype(np.float64), V.numpy()
    return np.linalg.eigh(np.asarray(S, np.float64))


def _eigh_desc(S: np.ndarray, *, rtol: float):
    """Eigenvalues (descending, > rtol * largest) and eigenvectors of a symmetric float matrix."""
    w, V = _eigh(S)
    w, V = w[::-1], V[:, ::-1]
    w = np.maximum(w, 0.0)
    keep = w > w[0] * rtol if w[0] > 0 else np.zeros(w.size, bool)
    return w[keep], np.ascontiguousarray(V[:, keep])


def _basis(orthogonal_to, d: int):
    """Orthonormal columns ``(d, K)`` of the rows ``orthogonal_to (K, d)`` (None stays None)."""
    if orthogonal_to is None:
        return None
    B = np.asarray(orthogonal_to, np.float64)
    if B.ndim != 2 or B.shape[1] != d or not np.all(np.isfinite(B)):
        raise ValueError(f"orthogonal_to: expected finite (K, {d}) directions (rows), got shape {B.shape}")
    return orthonormal_columns(B.T)


def pca_exact(read: Reader, n: int, d: int, *, chunk_size: int = 1024, in_memory: bool = True,
              progress=None, dtype=np.float32, orthogonal_to=None) -> PCAResult:
    """Exact PCA.

    In memory (``in_memory``): the rows are read once into an ``(N, D)`` array of ``dtype`` and the
    smaller of the Gram (N x N) and covariance (D x D) matrices is diagonalised in that precision;
    modes below ``1e-6`` (float32) or ``1e-12`` (float64) of the largest eigenvalue are dropped.
    Otherwise the covariance ``D x D`` is accumulated over chunks in float64 (one pass; needs
    ``8 D^2`` bytes).

    ``orthogonal_to`` : (K, D) array_like, optional
        Directions left out: the centred rows are projected off their span before the analysis (the
        total variance is what remains, the modes are orthogonal to them).
    """
    Q = _basis(orthogonal_to, d)
    if not in_memory:
        return _pca_covariance(read, n, d, chunk_size=chunk_size, progress=progress, Q=Q)
    X = np.empty((n, d), dtype)
    for a, b in _chunks(n, chunk_size):
        X[a:b] = read(a, b)
        if progress is not None:
            progress.update(b - a)
    mean = X.mean(axis=0, dtype=np.float64).astype(dtype)
    X -= mean
    _remove(X, Q)
    total = float(np.einsum("ij,ij->", X, X, dtype=np.float64)) / (n - 1)
    rtol = 1e-12 if X.dtype == np.float64 else 1e-6
    if n <= d:
        w, U = _eigh_desc(X @ X.T, rtol=rtol)
        comps = (U.T.astype(dtype) @ X) / np.sqrt(w)[:, None].astype(dtype)
        params = U.astype(np.float64) * np.sqrt(w)[None]
    else:
        w, V = _eigh_desc(X.T @ X, rtol=rtol)
        comps = V.T.astype(dtype)
        params = (X @ V.astype(dtype)).astype(np.float64)
    return PCAResult(mean.astype(np.float64), comps.astype(np.float64), w / (n - 1), total, params)


def _pca_covariance(read: Reader, n: int, d: int, *, chunk_size, progress, Q) -> PCAResult:
    """Exact PCA from the ``D x D`` covariance accumulated in float64 over chunks (see :func:`pca_exact`)."""
    s = np.zeros(d)
    C = np.zeros((d, d))
    for a, b in _chunks(n, chunk_size):
        x = read(a, b).astype(np.float64)
        s += x.sum(axis=0)
        C += x.T @ x
        if progress is not None:
            progress.update(b - a)
    mean = s / n
    C -= n * np.outer(mean, mean)
    if Q is not None:
        C -= (C @ Q) @ Q.T
        C -= Q @ (Q.T @ C)
    total = float(np.trace(C)) / (n - 1)
    w, V = np.linalg.eigh(C)
    order = np.argsort(w)[::-1][: n - 1]
    w, V = np.maximum(w[order], 0.0), V[:, order]
    params = np.empty((n, V.shape[1]))
    for a, b in _chunks(n, chunk_size):
        params[a:b] = _remove(read(a, b).astype(np.float64) - mean, Q) @ V
    return PCAResult(mean, V.T.copy(), w / (n - 1), total, params)


def pca_streaming(read: Reader, n: int, d: int, *, n_components: int, n_iter: int = 2, oversample: int = 10,
                  chunk_size: int = 1024, random_state=0, progress=None, orthogonal_to=None) -> PCAResult:
    """Randomized PCA (subspace iteration, Halko et al. 2011) with the data read in chunks.

    ``n_iter + 3`` passes over the rows; memory ``O((N + D) (k + oversample))``. The mean and the
    total variance are exact. ``orthogonal_to``: as in :func:`pca_exact`.
    """
    Q0 = _basis(orthogonal_to, d)
    rng = np.random.default_rng(random_state)
    l = int(min(n_components + oversample, n, d))
    s = np.zeros(d)
    ss = 0.0
    for a, b in _chunks(n, chunk_size):
        x = read(a, b)
        s += x.sum(axis=0, dtype=np.float64)
        ss += float(np.einsum("ij,ij->", x, x, dtype=np.float64))
        if progress is not None:
            progress.update(b - a)
    mean = s / n
    mean32 = mean.astype(np.float32)

    def centred(a, b):
        return _remove(read(a, b) - mean32, Q0)

    if Q0 is None:
        total = (ss - n * float(mean @ mean)) / (n - 1)
    else:  # the variance left outside the removed directions, one more pass
        total = sum(float(np.einsum("ij,ij->", x, x, dtype=np.float64))
                    for x in (centred(a, b) for a, b in _chunks(n, chunk_size))) / (n - 1)
    Q = np.linalg.qr(rng.standard_normal((d, l)))[0].astype(np.float32)
    for _ in range(n_iter + 1):
        Y = np.zeros((d, l), np.float64)
        for a, b in _chunks(n, chunk_size):
            x = centred(a, b)
            Y += x.T @ (x @ Q)
            if progress is not None:
                progress.update(b - a)
        Q = np.linalg.qr(Y)[0].astype(np.float32)
    B = np.empty((n, l), np.float64)
    for a, b in _chunks(n, chunk_size):
        B[a:b] = centred(a, b) @ Q
        if progress is not None:
            progress.update(b - a)
    w, Vt, scores = thin_pca(B)
    k = int(min(n_components, w.size))
    comps = (Vt[:k] @ Q.T.astype(np.float64))
    return PCAResult(mean, comps, w[:k] / (n - 1), total, scores[:, :k])

"""Active Appearance Model (paper section 3.2.1, equations 1 and 2).

- :class:`ShapeModel`: generalized Procrustes alignment and PCA of the shapes,
  ``s = s_mean + Phi_s^T b_s`` (shapes in the unit-norm Procrustes space).
- :class:`TextureModel`: photometric normalisation and PCA of the shape-free textures sampled in a
  :class:`~model._warp.ReferenceFrame`, ``t = t_mean + Phi_t^T b_t``; exact or randomized, the
  textures streamed in chunks (from memory or an HDF5 dataset).
- both share their PCA plumbing (mean, modes, eigenvalues, parameters, HDF5 group) in a private
  base class; both estimates can leave directions out (``orthogonal_to``) and keep an exact number
  of modes (``n_components``), and the shape one can align onto a given ``mean``, as the fitter's
  per-level models (:mod:`model._fit`) do.
- :class:`AppearanceModel`: the combined PCA of ``b = [W_s b_s | b_t]`` with
  ``W_s = sqrt(sum texture eigenvalues / sum shape eigenvalues)``, ``b = Phi^T c``; projection of
  (image, landmarks) to ``c``, reconstruction, rendering, HDF5 persistence.

Conventions: landmarks ``(x, y)`` pixels; images uint8 ``(H, W)`` grey or ``(H, W, 3)`` (BGR from
video); a pose is a ``(2, 3)`` similarity from reference-frame pixels to image pixels.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Iterable, Sequence
from contextlib import contextmanager

import numpy as np

from ._checks import check_image_size, check_number
from ._pca import _basis, _remove, n_components_for, pca_exact, pca_streaming, thin_pca
from ._procrustes import _similarity_batch, apply_similarity, compose_similarity, generalized_procrustes, invert_similarity
from ._warp import ReferenceFrame, _check_image, warp_from_reference, warp_to_reference

__all__ = ["ShapeModel", "TextureModel", "AppearanceModel", "SCHEMA_VERSION"]

SCHEMA_VERSION = 1
_NORMALISE = ("channel", "global", "mean", "none")
_SVD = ("auto", "exact", "randomized")
_GREY_BGR = np.array([0.114, 0.587, 0.299], np.float32)  # cv2.COLOR_BGR2GRAY weights


@functools.cache
def _blas_controller():
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def _one_blas_thread():
    """A context limiting BLAS to one thread (a cached controller: about 16 us, not threadpool_limits' 0.7 ms)."""
    return _blas_controller().limit(limits=1, user_api="blas")


def _tqdm(total, desc, progress):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", disable=None if progress else True, leave=False)


def _where(group) -> str:
    f = getattr(group, "file", None)
    return f"{getattr(f, 'filename', '?')}:{getattr(group, 'name', '?')}"


def _check_group(group, kind: str) -> None:
    if group.attrs.get("kind") != kind:
        raise ValueError(f"{_where(group)}: not a {kind} group (kind={group.attrs.get('kind')!r})")
    v = int(group.attrs.get("schema_version", -1))
    if v != SCHEMA_VERSION:
        raise ValueError(f"{_where(group)}: {kind} schema_version {v} is not supported (expected {SCHEMA_VERSION})")


def _read(group, key: str):
    try:
        return group[key][()]
    except KeyError:
        raise ValueError(f"{_where(group)}: missing dataset {key!r}") from None


def _dataset_dtype(group, key: str):
    return group[key].dtype if key in group else np.float32


def _write(group, key: str, value) -> None:
    if key in group:
        del group[key]
    group.create_dataset(key, data=np.asarray(value))


@contextmanager
def _errors_renamed(**names):
    """Re-raise a ``ValueError`` about argument ``old`` (``"old: ..."``) as one about ``names[old]``."""
    try:
        yield
    except ValueError as exc:
        msg = str(exc)
        old = msg.split(":", 1)[0]
        if old in names:
            raise ValueError(names[old] + msg[len(old):]) from None
        raise


def _check_landmarks(landmarks, name: str = "landmarks", *, n_points: int | None = None) -> np.ndarray:
    """(N, P, 2) float64, finite, consistent point counts."""
    if isinstance(landmarks, np.ndarray):
        arr = landmarks.astype(np.float64, copy=False)
    else:
        items = [np.asarray(x, dtype=np.float64) for x in landmarks]
        if not items:
            raise ValueError(f"{name}: expected (N, P, 2) landmarks, got none")
        counts = [x.shape for x in items]
        for i, c in enumerate(counts):
            if c != counts[0]:
                raise ValueError(f"{name}: sample {i} has shape {c}, expected {counts[0]} like sample 0 "
                                 "(mismatched landmark counts)")
        arr = np.stack(items)
    if arr.ndim != 3 or arr.shape[2] != 2:
        raise ValueError(f"{name}: expected an (N, P, 2) array of (x, y) points, got shape {arr.shape}")
    if n_points is not None and arr.shape[1] != n_points:
        raise ValueError(f"{name}: expected {n_points} points per sample (the model's), got {arr.shape[1]}")
    bad = ~np.isfinite(arr).all(axis=2)
    if bad.any():
        i = int(np.argmax(bad.any(axis=1)))
        raise ValueError(f"{name}: sample {i} has NaN or infinite coordinates (points "
                         f"{np.flatnonzero(bad[i]).tolist()[:10]})")
    return arr


def _check_inside(shape: np.ndarray, image: np.ndarray, i: int, name: str = "landmarks") -> None:
    h, w = image.shape[:2]
    out = (shape[:, 0] < -0.5) | (shape[:, 0] > w - 0.5) | (shape[:, 1] < -0.5) | (shape[:, 1] > h - 0.5)
    if out.any():
        j = int(np.argmax(out))
        raise ValueError(f"{name}: sample {i} has {int(out.sum())} points outside its {w}x{h} image "
                         f"(point {j} at ({shape[j, 0]:.1f}, {shape[j, 1]:.1f}))")


# =========================================================================== shared PCA-model plumbing
def _check_modes(n: int, what: str, *, variance, max_components, n_components, least: int = 1) -> None:
    """Check the sample count and the mode options of a ``what`` ("shape", "texture") PCA model."""
    need = 3 if n_components is None else 2
    if n < need:
        raise ValueError(f"{what}s: need at least {need} samples for a {what} model, got {n}")
    if n_components is not None:
        if max_components is not None:
            raise ValueError("max_components: give n_components or max_components, not both")
        if int(n_components) < least:
            raise ValueError(f"n_components: expected at least {least} {what} modes, got {n_components}")
        return
    if max_components is not None and (int(max_components) < 1 or int(max_components) > n - 1):
        raise ValueError(f"max_components: {max_components} {what} modes need at least {int(max_components) + 1} "
                         f"samples and at least 1 mode, got {n} samples")
    if not 0 < variance <= 1:
        raise ValueError(f"variance: expected a share in (0, 1], got {variance}")


def _n_kept(eigenvalues, total_variance, *, variance, max_components, n_components) -> int:
    """Modes kept: ``n_components`` (or all there are), else those holding ``variance``."""
    if n_components is not None:
        return min(int(n_components), len(eigenvalues))
    return n_components_for(eigenvalues, total_variance, variance, max_components=max_components)


class _LinearModel:
    """What the shape and texture models share: a PCA ``x = mean + components.T @ b`` and its HDF5 group.

    A subclass names its group ``_KIND``, its parameters ``_WHAT`` (messages), the per-sample arrays
    saved when present ``_OPTIONAL``; it adds its attributes with :meth:`_attrs` /
    :meth:`_load_attrs` and checks its array shapes with :meth:`_inconsistent`.
    """

    _KIND = ""
    _WHAT = ""
    _OPTIONAL = ("params",)

    def __init__(self, mean, components, eigenvalues, total_variance, *, dtype, params=None):
        self.mean = np.asarray(mean, dtype)
        self.components = np.ascontiguousarray(components, dtype)
        self.eigenvalues = np.asarray(eigenvalues, np.float64)
        self.total_variance = float(total_variance)
        self.params = None if params is None else np.asarray(params, np.float64)

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    @property
    def variance_ratio(self) -> np.ndarray:
        return self.eigenvalues / self.total_variance

    def _coefficients(self, x) -> np.ndarray:
        """Parameters ``(N, k)`` float64 of flattened samples ``x (N, D)``."""
        return ((x - self.mean.ravel()) @ self.components.T).astype(np.float64, copy=False)

    def _synthesise(self, params) -> np.ndarray:
        """Flattened samples ``(..., D)`` of parameters ``(..., k)``."""
        b = np.asarray(params, np.float64)
        if b.shape[-1:] != (self.n_components,):
            raise ValueError(f"params: expected {self.n_components} {self._WHAT} parameters, got shape {b.shape}")
        return self.mean.ravel() + b.astype(self.components.dtype, copy=False) @ self.components

    # -- persistence
    def _attrs(self) -> dict:
        return {}

    @classmethod
    def _load_attrs(cls, group) -> dict:
        return {}

    def _inconsistent(self) -> str:
        """What is wrong with the array shapes ("" when nothing)."""
        return ""

    def save(self, group) -> None:
        """Write the model into an h5py group (``kind`` and ``schema_version`` attributes; no pickle)."""
        group.attrs["kind"] = self._KIND
        group.attrs["schema_version"] = SCHEMA_VERSION
        group.attrs["total_variance"] = self.total_variance
        for key, value in self._attrs().items():
            group.attrs[key] = value
        for key in ("mean", "components", "eigenvalues") + self._OPTIONAL:
            if getattr(self, key) is not None:
                _write(group, key, getattr(self, key))

    @classmethod
    def load(cls, group):
        """Read a model written by :meth:`save`; checks the schema and the array shapes."""
        _check_group(group, cls._KIND)
        optional = {k: (group[k][()] if k in group else None) for k in cls._OPTIONAL}
        m = cls(_read(group, "mean"), _read(group, "components"), _read(group, "eigenvalues"),
                float(group.attrs["total_variance"]), **cls._load_attrs(group), **optional)
        problem = m._inconsistent()
        if problem:
            raise ValueError(f"{_where(group)}: inconsistent {cls._KIND} arrays ({problem})")
        return m


# =========================================================================== shape
def _aligned(shapes: np.ndarray, mean: np.ndarray):
    """Shapes ``(N, P, 2)`` aligned onto ``mean`` by a similarity each, and the similarities ``(N, 2, 3)``."""
    T = _similarity_batch(shapes, np.broadcast_to(mean, shapes.shape))
    return apply_similarity(T, shapes), T


def _unit_mean(mean, n_points: int) -> np.ndarray:
    m = np.asarray(mean, np.float64)
    if m.shape != (n_points, 2) or not np.all(np.isfinite(m)):
        raise ValueError(f"mean: expected a finite ({n_points}, 2) shape like the samples', got shape {m.shape}")
    m = m - m.mean(axis=0)
    norm = float(np.linalg.norm(m))
    if norm <= 1e-12:
        raise ValueError("mean: has all its points at one place (zero spread)")
    return m / norm


class ShapeModel(_LinearModel):
    """Procrustes-aligned shape PCA: ``s = mean + components.T @ b`` (unit-norm model space).

    Attributes
    ----------
    mean : (P, 2) ndarray
        Procrustes mean, centred, unit norm.
    components : (k, 2P) ndarray
        Orthonormal modes (rows), points flattened ``x0, y0, x1, y1, ...``.
    eigenvalues : (k,) ndarray
    variance_ratio : (k,) ndarray
        Share of the total shape variance of each mode.
    total_variance : float
    params : (N, k) ndarray
        ``b_s`` of the training shapes.
    """

    _KIND = "ShapeModel"
    _WHAT = "shape"

    def __init__(self, mean, components, eigenvalues, total_variance, params=None):
        super().__init__(mean, components, eigenvalues, total_variance, dtype=np.float64, params=params)

    @property
    def n_points(self) -> int:
        return int(self.mean.shape[0])

    def __repr__(self):
        return (f"ShapeModel({self.n_points} points, {self.n_components} modes, "
                f"{self.variance_ratio.sum():.1%} of the variance)")

    @classmethod
    def from_estimate(cls, shapes, *, variance: float = 0.98, max_components: int | None = None,
                      n_components: int | None = None, mean=None, orthogonal_to=None, max_iter: int = 100,
                      tol: float = 1e-7) -> "ShapeModel":
        """Align the shapes (generalized Procrustes) and keep the modes holding ``variance``.

        Parameters
        ----------
        shapes : (N, P, 2) array_like
            Training landmarks, ``(x, y)``; N >= 3 (N >= 2 with ``n_components``), all finite.
        variance : float
            Share of the shape variance to keep (0 < variance <= 1).
        max_components : int, optional
            Upper bound on the number of modes (needs ``N > max_components``).
        n_components : int, optional
            Keep exactly this many modes (all there are when fewer), whatever their share of the
            variance; replaces ``variance`` and ``max_components``.
        mean : (P, 2) array_like, optional
            A given mean shape (centred and scaled to unit norm here): each shape is aligned onto it
            by one similarity, without generalized Procrustes, and the modes are those of the
            deviations from it (not from the aligned shapes' average).
        orthogonal_to : (K, 2P) array_like, optional
            Shape directions left out (e.g. the similarity motions of ``mean``): the deviations are
            projected off their span, so the modes are orthogonal to them and ``total_variance`` is
            what remains.
        max_iter, tol : int, float
            Generalized Procrustes iterations and tolerance.
        """
        X = _check_landmarks(shapes, "shapes")
        n = X.shape[0]
        _check_modes(n, "shape", variance=variance, max_components=max_components, n_components=n_components)
        if mean is None:
            gpa = generalized_procrustes(X, max_iter=max_iter, tol=tol)
            ref, aligned = gpa.mean, gpa.aligned
        else:
            ref = _unit_mean(mean, X.shape[1])
            aligned = _aligned(X, ref)[0]
        D = aligned.reshape(n, -1) - ref.ravel()
        Q = _basis(orthogonal_to, D.shape[1])
        _remove(D, Q)
        total = float(np.sum(D * D)) / (n - 1)
        if total <= 1e-20:
            raise ValueError("shapes: zero shape variance (all shapes are the same up to a similarity)")
        w, Vt, scores = thin_pca(D)
        ev = w / (n - 1)
        k = _n_kept(ev, total, variance=variance, max_components=max_components, n_components=n_components)
        comps = _remove(Vt[:k], Q)  # already orthogonal to the left-out directions: numerical clean-up
        return cls(ref, comps, ev[:k], total, scores[:, :k])

    def instance(self, params) -> np.ndarray:
        """Shape(s) ``(P, 2)`` / ``(N, P, 2)`` in model space from ``b_s`` ``(k,)`` / ``(N, k)``."""
        s = self._synthesise(params)
        return s.reshape(s.shape[:-1] + (self.n_points, 2))

    def project(self, shapes):
        """Shape parameters and pose of shape(s) in an image.

        Parameters
        ----------
        shapes : (P, 2) or (N, P, 2) array_like

        Returns
        -------
        params : (k,) or (N, k) ndarray
        pose : (2, 3) or (N, 2, 3) ndarray
            Similarity from model space to the image: ``shape ~ pose(instance(params))``.
        """
        s = np.asarray(shapes, np.float64)
        single = s.ndim == 2
        s = _check_landmarks(s[None] if single else s, "shapes", n_points=self.n_points)
        aligned, T = _aligned(s, self.mean)
        b = self._coefficients(aligned.reshape(s.shape[0], -1))
        pose = invert_similarity(T)
        return (b[0], pose[0]) if single else (b, pose)

    def _inconsistent(self) -> str:
        if self.mean.ndim != 2 or self.mean.shape[1] != 2 or self.components.shape != (self.eigenvalues.size,
                                                                                        self.mean.size):
            return (f"mean {self.mean.shape}, components {self.components.shape}, "
                    f"eigenvalues {self.eigenvalues.shape}")
        return ""


# =========================================================================== texture
class TextureModel(_LinearModel):
    """Photometrically normalised texture PCA: ``t_norm = mean + components.T @ b``.

    Attributes
    ----------
    n_pixels, n_channels : int
        Texture layout ``(M, C)``; flattened ``D = M * C`` (channels interleaved).
    normalise : {"channel", "global", "mean", "none"}
        Per sample: subtract the mean and divide by the standard deviation of each channel
        (``channel``), of all channels together (``global``), subtract the channel means only
        (``mean``), or nothing.
    mean : (D,) ndarray of float32 (or float64)
    components : (k, D) ndarray of float32 (or float64)
    eigenvalues : (k,) ndarray
    variance_ratio : (k,) ndarray
    total_variance : float
    params : (N, k) ndarray
        ``b_t`` of the training textures.
    offsets, scales : (N, C) ndarray
        Photometric normalisation of each training texture (``t = t_norm * scale + offset``).
    """

    _KIND = "TextureModel"
    _WHAT = "texture"
    _OPTIONAL = ("params", "offsets", "scales")

    def __init__(self, mean, components, eigenvalues, total_variance, *, n_pixels, n_channels, normalise,
                 params=None, offsets=None, scales=None, dtype=np.float32):
        super().__init__(mean, components, eigenvalues, total_variance, dtype=dtype, params=params)
        self.n_pixels = int(n_pixels)
        self.n_channels = int(n_channels)
        if normalise not in _NORMALISE:
            raise ValueError(f"normalise: expected one of {_NORMALISE}, got {normalise!r}")
        self.normalise = normalise
        self.offsets = None if offsets is None else np.asarray(offsets, np.float64)
        self.scales = None if scales is None else np.asarray(scales, np.float64)

    @property
    def n_features(self) -> int:
        return self.n_pixels * self.n_channels

    @property
    def mean_photometric(self):
        """Average ``(offset (C,), scale (C,))`` of the training textures (1 and 0 when unknown)."""
        if self.offsets is None:
            return np.zeros(self.n_channels), np.ones(self.n_channels)
        return self.offsets.mean(axis=0), self.scales.mean(axis=0)

    def __repr__(self):
        return (f"TextureModel({self.n_pixels} pixels x {self.n_channels} channels, {self.n_components} modes, "
                f"{self.variance_ratio.sum():.1%} of the variance, normalise={self.normalise!r})")

    # -- photometric normalisation
    @staticmethod
    def _normalise(t: np.ndarray, mode: str, first: int = 0):
        """(n, M, C) float32 -> (n, D) float32 normalised, offsets (n, C), scales (n, C)."""
        n, M, C = t.shape
        if mode == "none":
            return t.reshape(n, -1), np.zeros((n, C)), np.ones((n, C))
        if mode == "global":
            off = t.mean(axis=(1, 2), dtype=np.float64)[:, None].repeat(C, axis=1)
        else:
            off = t.mean(axis=1, dtype=np.float64)
        x = t - off[:, None, :].astype(np.float32)
        if mode == "mean":
            return x.reshape(n, -1), off, np.ones((n, C))
        if mode == "global":
            sc = np.sqrt(np.einsum("nmc,nmc->n", x, x, dtype=np.float64) / (M * C))[:, None].repeat(C, axis=1)
        else:
            sc = np.sqrt(np.einsum("nmc,nmc->nc", x, x, dtype=np.float64) / M)
        if np.any(sc < 1e-6):
            i = int(np.argmax((sc < 1e-6).any(axis=1)))
            raise ValueError(f"textures: texture {first + i} has zero variance (a flat image region?); "
                             "use normalise='mean' or 'none' for it")
        x /= sc[:, None, :].astype(np.float32)
        return x.reshape(n, -1), off, sc

    def _grey_photometry(self, t: np.ndarray, first: int = 0):
        """Offsets and scales (n,) of grey textures (n, M), as :meth:`_normalise` computes them."""
        n, m = t.shape
        if self.normalise == "none":
            return np.zeros(n), np.ones(n)
        s1 = t.sum(axis=1, dtype=np.float64)
        off = s1 / m
        if self.normalise == "mean":
            return off, np.ones(n)
        s2 = np.einsum("nm,nm->n", t, t, dtype=np.float64)
        sc = np.sqrt(np.maximum(s2 / m - off * off, 0.0))
        if np.any(sc < 1e-6):
            i = int(np.argmax(sc < 1e-6))
            raise ValueError(f"textures: texture {first + i} has zero variance (a flat image region?); "
                             "use normalise='mean' or 'none' for it")
        return off, sc

    def _as_3d(self, textures, name="textures") -> np.ndarray:
        t = np.asarray(textures, np.float32)
        if t.ndim == 2 and self.n_channels == 1 and t.shape[1] == self.n_pixels:
            t = t[..., None]
        if t.ndim != 3 or t.shape[1:] != (self.n_pixels, self.n_channels):
            raise ValueError(f"{name}: expected (N, {self.n_pixels}" + (f", {self.n_channels})" if self.n_channels > 1
                             else ")") + f" textures, got shape {t.shape}")
        return t

    def normalise_textures(self, textures):
        """Normalised textures ``(N, D)`` float32, offsets ``(N, C)``, scales ``(N, C)``."""
        return self._normalise(self._as_3d(textures), self.normalise)

    def denormalise(self, normalised, offsets=None, scales=None) -> np.ndarray:
        """Textures in grey levels ``(N, M[, C])`` from normalised ``(N, D)`` (training average photometry
        by default)."""
        x = np.asarray(normalised, np.float32)
        single = x.ndim == 1
        x = x.reshape(-1, self.n_pixels, self.n_channels)
        mo, ms = self.mean_photometric
        off = np.broadcast_to(mo if offsets is None else np.asarray(offsets, np.float64), (x.shape[0], self.n_channels))
        sc = np.broadcast_to(ms if scales is None else np.asarray(scales, np.float64), (x.shape[0], self.n_channels))
        out = x * sc[:, None, :].astype(np.float32) + off[:, None, :].astype(np.float32)
        if self.n_channels == 1:
            out = out[..., 0]
        return out[0] if single else out

    def project(self, textures, *, return_photometric: bool = False):
        """Texture parameters ``b_t`` ``(N, k)`` (``(k,)`` for one ``(M[, C])`` texture)."""
        t = np.asarray(textures, np.float32)
        single = t.ndim == (1 if self.n_channels == 1 else 2)
        x, off, sc = self.normalise_textures(t[None] if single else t)
        b = self._coefficients(x)
        if single:
            b, off, sc = b[0], off[0], sc[0]
        return (b, off, sc) if return_photometric else b

    def instance(self, params, *, offsets=None, scales=None) -> np.ndarray:
        """Texture(s) in grey levels from ``b_t`` ``(k,)`` / ``(N, k)``."""
        return self.denormalise(self._synthesise(params), offsets, scales)

    # -- estimation
    @classmethod
    def from_estimate(cls, textures, *, variance: float = 0.98, normalise: str = "channel", svd: str = "auto",
                      max_components: int | None = None, n_components: int | None = None, orthogonal_to=None,
                      dtype=np.float32, chunk_size: int = 512, memory_limit: float = 2 * 2**30, n_iter: int = 3,
                      random_state=0, progress: bool = False) -> "TextureModel":
        """Texture PCA from ``(N, M)`` / ``(N, M, C)`` textures, streamed in chunks.

        Parameters
        ----------
        textures : (N, M) or (N, M, C) array_like or h5py.Dataset
            Shape-free textures in grey levels (``warp_to_reference`` output); an HDF5 dataset (or
            anything sliceable with ``.shape``) is read ``chunk_size`` rows at a time. N >= 3 (N >= 2
            with ``n_components``).
        variance : float
            Share of the (normalised) texture variance to keep.
        normalise : {"channel", "global", "mean", "none"}
        svd : {"auto", "exact", "randomized"}
            ``exact``: in memory (Gram or covariance eigendecomposition) when the ``N x D`` textures
            fit in ``memory_limit``, else a streamed ``D x D`` covariance. ``randomized``: streamed
            subspace iteration keeping at most ``max_components`` modes (default
            ``min(N - 1, D, 300)``). ``auto``: exact when in memory and ``min(N, D) <= 6000``,
            else randomized.
        max_components : int, optional
        n_components : int, optional
            Keep exactly this many modes (all there are when fewer; 0: the mean alone), whatever
            their share of the variance; replaces ``variance`` and ``max_components``.
        orthogonal_to : (K, D) array_like, optional
            Texture directions left out (e.g. the constant texture and the mean texture, for a model
            invariant to brightness and contrast): the normalised, centred textures are projected off
            their span, so the modes are orthogonal to them and ``total_variance`` is what remains.
        dtype : {numpy.float32, numpy.float64}
            Precision of the model's arrays and of the in-memory exact decomposition (float64 for
            small models that are differentiated, as the fitter's).
        chunk_size : int
            Rows read at a time (>= 1).
        memory_limit : float
            Bytes the textures may take in memory (>= 0; inf: no limit).
        n_iter : int
            Power iterations of the randomized SVD (>= 0).
        random_state : int or numpy Generator
        progress : bool
            tqdm progress bar.
        """
        if normalise not in _NORMALISE:
            raise ValueError(f"normalise: expected one of {_NORMALISE}, got {normalise!r}")
        if svd not in _SVD:
            raise ValueError(f"svd: expected one of {_SVD}, got {svd!r}")
        dtype = _check_pca_options(dtype=dtype, chunk_size=chunk_size, memory_limit=memory_limit, n_iter=n_iter)
        shape = tuple(getattr(textures, "shape", np.shape(textures)))
        if len(shape) not in (2, 3):
            raise ValueError(f"textures: expected (N, M) or (N, M, C) textures, got shape {shape}")
        n, m = shape[0], shape[1]
        c = 1 if len(shape) == 2 else shape[2]
        _check_modes(n, "texture", variance=variance, max_components=max_components, n_components=n_components,
                     least=0)
        offsets, scales = np.zeros((n, c)), np.ones((n, c))

        def read(a, b):
            t = np.asarray(textures[a:b], np.float32)
            if t.ndim == 2:
                t = t[..., None]
            if not np.all(np.isfinite(t)):
                raise ValueError(f"textures: rows {a}-{b} contain NaN or infinite values")
            x, off, sc = cls._normalise(t, normalise, a)
            offsets[a:b], scales[a:b] = off, sc
            return x

        res = cls._pca(read, n, m * c, svd=svd, n_components=n_components, max_components=max_components,
                       orthogonal_to=orthogonal_to, dtype=dtype, chunk_size=chunk_size, memory_limit=memory_limit,
                       n_iter=n_iter, random_state=random_state, progress=progress)
        k = _n_kept(res.eigenvalues, res.total_variance, variance=variance, max_components=None,
                    n_components=n_components)  # the modes are already capped by max_components
        return cls(res.mean, res.components[:k], res.eigenvalues[:k], res.total_variance, n_pixels=m,
                   n_channels=c, normalise=normalise, params=res.params[:, :k], offsets=offsets, scales=scales,
                   dtype=dtype)

    @staticmethod
    def _pca(read, n, d, *, svd, n_components, max_components, orthogonal_to, dtype, chunk_size, memory_limit,
             n_iter, random_state, progress):
        """The PCA of :meth:`from_estimate` (method chosen by ``svd``), checked for variance."""
        size = n * d * np.dtype(dtype).itemsize
        fits = size <= memory_limit
        method = svd
        if svd == "auto":
            method = "exact" if fits and min(n, d) <= 6000 else "randomized"
        if method == "exact" and not fits and d > 16384:
            raise ValueError(f"svd: 'exact' needs the {n}x{d} textures in memory ({size / 2**30:.1f} GiB > "
                             f"memory_limit) or a covariance of {d}x{d}; use svd='randomized'")
        if n_components is not None:
            kmax = int(n_components)
        elif max_components is not None:
            kmax = int(max_components)
        else:
            kmax = min(n - 1, d) if method == "exact" else min(n - 1, d, 300)
        bar = _tqdm(None, "texture PCA", progress)
        try:
            if method == "exact":
                res = pca_exact(read, n, d, chunk_size=chunk_size, in_memory=fits, progress=bar, dtype=dtype,
                                orthogonal_to=orthogonal_to)
            else:
                res = pca_streaming(read, n, d, n_components=kmax, n_iter=n_iter, chunk_size=chunk_size,
                                    random_state=random_state, progress=bar, orthogonal_to=orthogonal_to)
        finally:
            bar.close()
        if kmax and (res.total_variance <= 1e-12 or res.eigenvalues.size == 0 or res.eigenvalues[0] <= 1e-12 * max(
                res.total_variance, 1e-300)):
            raise ValueError("textures: zero texture variance (all training textures are the same after "
                             "normalisation)")
        return res._replace(components=res.components[:kmax], eigenvalues=res.eigenvalues[:kmax],
                            params=res.params[:, :kmax])

    # -- persistence
    def _attrs(self) -> dict:
        return {"n_pixels": self.n_pixels, "n_channels": self.n_channels, "normalise": self.normalise}

    @classmethod
    def _load_attrs(cls, group) -> dict:
        return {"n_pixels": int(group.attrs["n_pixels"]), "n_channels": int(group.attrs["n_channels"]),
                "normalise": str(group.attrs["normalise"]),
                "dtype": np.result_type(_dataset_dtype(group, "components"), np.float32)}

    def _inconsistent(self) -> str:
        if self.mean.shape != (self.n_features,) or self.components.shape != (self.eigenvalues.size,
                                                                               self.n_features):
            return (f"mean {self.mean.shape}, components {self.components.shape}, {self.n_pixels} pixels x "
                    f"{self.n_channels} channels")
        return ""


# =========================================================================== texture sampling
def _checked_image(img, shape: np.ndarray, i: int, *, inside: bool = True) -> np.ndarray:
    """Image ``i`` as an array, checked to be ``(H, W)`` / ``(H, W, C)`` and (``inside``) to hold its
    landmarks ``shape``."""
    img = np.asarray(img)
    if img.ndim not in (2, 3) or img.size == 0:
        raise ValueError(f"images: image {i} should be (H, W) or (H, W, 3), got shape {img.shape}")
    _check_image(img, f"images: image {i}")
    if inside:
        _check_inside(shape, img, i)
    return img


class _TextureChunk:
    """``(start, stop, landmarks) -> textures (stop - start, M[, C])`` of the samples ``start:stop``.

    Picklable, for workers: ``read(rows)`` gives the images (a provider as :func:`build_bundle`'s),
    the textures are sampled in ``frame`` and cast to the store's ``dtype`` there.
    """

    def __init__(self, read, frame: ReferenceFrame, *, color: str, backend: str, dtype):
        self.read, self.frame, self.color, self.backend, self.dtype = read, frame, color, backend, np.dtype(dtype)

    def __call__(self, item):
        start, stop, L = item
        imgs = [_checked_image(img, L[i], start + i) for i, img in enumerate(self.read(np.arange(start, stop)))]
        if len(imgs) != stop - start:
            raise ValueError(f"images: expected {stop - start} images for samples {start}-{stop - 1}, got {len(imgs)}")
        t = warp_to_reference(imgs, L, self.frame, backend=self.backend)
        return AppearanceModel._convert_textures(t, self.color).astype(self.dtype, copy=False)


def _sample_textures_mapped(read, L, frame, store, map_chunks, *, color, backend, chunk_size, progress):
    """Fill ``store`` with the textures of every sample, chunks sampled by ``map_chunks`` (any order)."""
    if not callable(read):
        raise ValueError(f"images: map_chunks needs a callable images(rows), got {type(read).__name__}")
    n = len(L)
    fn = _TextureChunk(read, frame, color=color, backend=backend, dtype=store.dtype)
    items = [(a, min(n, a + chunk_size), L[a : a + chunk_size]) for a in range(0, n, chunk_size)]
    bar = _tqdm(n, "sampling textures", progress)
    done = 0
    try:
        for (a, b, _), t in map_chunks(fn, items):
            store[a:b] = t
            done += b - a
            bar.update(b - a)
    finally:
        bar.close()
    if done != n:
        raise ValueError(f"map_chunks: returned the textures of {done} of the {n} samples")


# =========================================================================== appearance
class AppearanceModel:
    """Combined shape and texture model (paper eq. 1-2): ``b = [W_s b_s | b_t] = Phi^T c``.

    Build with :meth:`from_estimate`; load with :meth:`load`.

    Attributes
    ----------
    frame : ReferenceFrame
        Mean shape in pixels, triangulation, mask.
    shape_model : ShapeModel
    texture_model : TextureModel
    shape_weight : float
        ``W_s``.
    components : (n_params, k_s + k_t) ndarray
        Combined modes ``Phi`` (rows).
    eigenvalues : (n_params,) ndarray
    variance_ratio : (n_params,) ndarray
        Share of the combined variance of each appearance mode.
    params : (N, n_params) ndarray
        ``c`` of the training samples.
    color : {"grey", "rgb"}
        Grey textures, or three channels in the input's order (BGR for video frames).
    """

    def __init__(self, frame: ReferenceFrame, shape_model: ShapeModel, texture_model: TextureModel, *,
                 shape_weight: float, components, eigenvalues, total_variance: float, b_mean=None, params=None,
                 color: str = "grey"):
        self.frame = frame
        self.shape_model = shape_model
        self.texture_model = texture_model
        self.shape_weight = float(shape_weight)
        self.components = np.asarray(components, np.float64)
        self.eigenvalues = np.asarray(eigenvalues, np.float64)
        self.total_variance = float(total_variance)
        ks, kt = shape_model.n_components, texture_model.n_components
        self.b_mean = np.zeros(ks + kt) if b_mean is None else np.asarray(b_mean, np.float64)
        self.params = None if params is None else np.asarray(params, np.float64)
        if color not in ("grey", "rgb"):
            raise ValueError(f"color: expected 'grey' or 'rgb', got {color!r}")
        self.color = color
        if self.components.shape[1] != ks + kt:
            raise ValueError(f"components: expected {ks + kt} columns (shape + texture modes), got "
                             f"{self.components.shape}")
        if frame.n_points != shape_model.n_points or frame.n_pixels != texture_model.n_pixels:
            raise ValueError("frame: does not match the shape/texture models (points or pixels differ)")
        self._prepare()

    def _prepare(self) -> None:
        """Linear maps c -> frame shape / normalised texture, and back (precomputed for speed)."""
        ks = self.shape_model.n_components
        Phi_s = self.components[:, :ks] / self.shape_weight  # c -> b_s
        Phi_t = self.components[:, ks:]  # c -> b_t
        T = self.frame.transform
        scale = T[0, 0]
        base = self.shape_model.mean.ravel() + (self.b_mean[:ks] / self.shape_weight) @ self.shape_model.components
        self._shape0 = (base.reshape(-1, 2) * scale + T[:, 2]).ravel()  # frame pixels
        self._shape_c = scale * (Phi_s @ self.shape_model.components)  # (n_c, 2P)
        tm = self.texture_model
        self._tex0 = (tm.mean + (self.b_mean[ks:] @ tm.components.astype(np.float64)).astype(np.float32))
        self._tex_c = np.ascontiguousarray((Phi_t @ tm.components.astype(np.float64)).astype(np.float32))
        mo, ms = tm.mean_photometric
        sc = np.tile(ms.astype(np.float32), tm.n_pixels)
        self._tex_c_phot = self._tex_c * sc
        self._tex0_phot = self._tex0 * sc + np.tile(mo.astype(np.float32), tm.n_pixels)
        # projection: c = Phi_s' W_s b_s + (Phi_t' Phi_tex) (t - t_mean) - Phi b_mean
        self._proj_s = self.components[:, :ks] * self.shape_weight  # (n_c, ks)
        self._proj_t = self._tex_c  # (n_c, D), valid since Phi rows and texture modes are orthonormal
        self._proj_t_mean = tm.mean
        self._proj_t_rowsum = self._proj_t.sum(axis=1, dtype=np.float64).astype(np.float32)
        self._proj_t_at_mean = (self._proj_t.astype(np.float64) @ tm.mean.astype(np.float64)).astype(np.float32)
        self._proj_c0 = self.components @ self.b_mean

    # -- properties
    @property
    def n_params(self) -> int:
        return int(self.components.shape[0])

    @property
    def variance_ratio(self) -> np.ndarray:
        return self.eigenvalues / self.total_variance

    @property
    def n_channels(self) -> int:
        return self.texture_model.n_channels

    @property
    def n_points(self) -> int:
        return self.frame.n_points

    @property
    def n_samples(self) -> int | None:
        return None if self.params is None else int(self.params.shape[0])

    def __repr__(self):
        return (f"AppearanceModel({self.color}, {self.n_params} appearance modes "
                f"({self.variance_ratio.sum():.1%}), shape {self.shape_model.n_components} modes, texture "
                f"{self.texture_model.n_components} modes, frame {self.frame.width}x{self.frame.height})")

    # -- estimation
    @classmethod
    def from_estimate(cls, images, landmarks, *, size: int = 128, color: str = "grey",
                      shape_variance: float = 0.98, texture_variance: float = 0.98, appearance_variance: float = 0.98,
                      normalise: str = "channel", backend: str = "opencv", svd: str = "auto",
                      max_shape_components: int | None = None, max_texture_components: int | None = None,
                      max_appearance_components: int | None = None, triangles=None, margin: int = 2,
                      chunk_size: int = 256, memory_limit: float = 2**30, random_state=0, device=None,
                      progress: bool = True, map_chunks=None) -> "AppearanceModel":
        """Fit the appearance model to images and their landmarks.

        Parameters
        ----------
        images : sequence or iterable of (H, W) / (H, W, 3) uint8 arrays
            One image per landmark set (BGR for colour, as OpenCV reads video); a generator is
            consumed once and never held in memory.
        landmarks : (N, P, 2) array_like
            ``(x, y)`` pixels, finite, inside each image.
        size : int
            Larger side of the reference frame (pixels).
        color : {"grey", "rgb"}
            Grey textures (colour images are converted) or three channels.
        shape_variance, texture_variance, appearance_variance : float
            Shares of variance kept by the three PCAs.
        normalise : {"channel", "global", "mean", "none"}
            Photometric normalisation of the textures.
        backend : {"opencv", "kornia"}
            Warp back-end for texture sampling.
        svd : {"auto", "exact", "randomized"}
            Texture PCA method (see :meth:`TextureModel.from_estimate`).
        max_shape_components, max_texture_components, max_appearance_components : int, optional
        triangles : (T, 3) array_like of int, optional
            Triangulation (default: Delaunay of the mean shape without slivers).
        margin : int
            Frame margin in pixels.
        chunk_size : int
            Images warped together / texture rows per PCA chunk (fewer for a large frame: a chunk's
            textures stay within an eighth of ``memory_limit``).
        memory_limit : float
            Bytes the sampled textures may take in memory; beyond, they go to a temporary HDF5 file
            (float16) that is streamed (1 GiB: about 14 000 RGB samples of a 96-pixel frame; the
            build's peak memory stays near 1.5 GB whatever the number of samples).
        random_state : int
            Seed of the randomized SVD.
        device : torch device for the kornia back-end.
        progress : bool
            tqdm progress bars (silent off a terminal).
        map_chunks : callable, optional
            ``map_chunks(fn, items) -> iterable of (item, fn(item))``, in any order (e.g.
            :class:`facedisk.annotate.ClusterMap` over a Dask cluster): the texture sampling runs as
            ``fn`` over chunks of ``chunk_size`` samples, and ``images`` is then a picklable callable
            ``images(rows)`` giving the images of the increasing ``(M,)`` int array ``rows``. The
            textures are those of the serial sampling.

        Returns
        -------
        AppearanceModel
        """
        _check_model_options(color=color, backend=backend, normalise=normalise, svd=svd,
                             variances=(shape_variance, texture_variance, appearance_variance))
        L = _check_landmarks(landmarks)
        n = L.shape[0]
        _check_samples(images, n, max_components=(max_shape_components, max_texture_components,
                                                   max_appearance_components))
        with _errors_renamed(shapes="landmarks"):
            shape_model = ShapeModel.from_estimate(L, variance=shape_variance, max_components=max_shape_components)
        frame = ReferenceFrame.from_shape(shape_model.mean, size=size, triangles=triangles, margin=margin)
        C = 1 if color == "grey" else 3
        rows = _rows_within(chunk_size, frame.n_pixels * (C + 2) * 4, memory_limit)  # textures and their coordinates
        with _texture_store(n, frame.n_pixels, C, memory_limit=memory_limit, chunk_size=rows) as store:
            if map_chunks is None:
                cls._sample_textures(images, L, frame, store, color=color, backend=backend, device=device,
                                     chunk_size=rows, progress=progress)
            else:
                _sample_textures_mapped(images, L, frame, store, map_chunks, color=color, backend=backend,
                                        chunk_size=rows, progress=progress)
            with _errors_renamed(textures="images"):
                texture_model = TextureModel.from_estimate(
                    store, variance=texture_variance, normalise=normalise, svd=svd,
                    max_components=max_texture_components,
                    chunk_size=_rows_within(max(chunk_size, 512), frame.n_pixels * C * 4, memory_limit),
                    memory_limit=memory_limit, random_state=random_state, progress=progress)
        return cls(frame, shape_model, texture_model, color=color,
                   **_combined_pca(shape_model, texture_model, variance=appearance_variance,
                                   max_components=max_appearance_components))

    @staticmethod
    def _convert_textures(t: np.ndarray, color: str) -> np.ndarray:
        """Sampled textures (n, M[, C]) -> the model's channels."""
        if color == "grey":
            if t.ndim == 3:
                if t.shape[2] == 3:
                    return t @ _GREY_BGR
                if t.shape[2] == 1:
                    return t[..., 0]
                raise ValueError(f"images: expected grey or 3-channel images, got {t.shape[2]} channels")
            return t
        if t.ndim != 3 or t.shape[2] != 3:
            raise ValueError("images: color='rgb' needs (H, W, 3) images, got grey ones")
        return t

    @classmethod
    def _sample_textures(cls, images: Iterable, L: np.ndarray, frame: ReferenceFrame, store, *, color, backend,
                         device, chunk_size, progress):
        n = L.shape[0]
        start = 0
        with _tqdm(n, "sampling textures", progress) as bar:
            for batch in _batches(_checked_images(images, L), chunk_size):
                k = len(batch)
                t = warp_to_reference(batch, L[start : start + k], frame, backend=backend, device=device)
                store[start : start + k] = cls._convert_textures(t, color)
                start += k
                bar.update(k)
        if start != n:
            raise ValueError(f"images: expected {n} images (one per landmark set), got {start}")

    # -- projection
    def _textures(self, images, L, backend, device) -> np.ndarray:
        t = warp_to_reference(images, L, self.frame, backend=backend, device=device)
        return self._convert_textures(t, self.color)

    def project(self, image, landmarks, *, backend: str = "opencv", device=None, return_details: bool = False,
                allow_outside: bool = False):
        """Appearance parameters ``c`` of a face.

        Parameters
        ----------
        image : (H, W) or (H, W, 3) array_like
        landmarks : (P, 2) array_like
            The face's landmarks in ``image``.
        return_details : bool
            Also return a dict: ``shape_params``, ``texture_params``, ``pose`` (2x3 frame -> image),
            ``offsets``, ``scales`` (photometric), ``texture`` (sampled, grey levels).
        allow_outside : bool
            Accept landmarks outside the image (its border pixels are replicated) instead of
            raising ``ValueError``.

        Returns
        -------
        c : (n_params,) ndarray
        """
        L = np.asarray(landmarks, np.float64)
        if L.ndim != 2:
            raise ValueError(f"landmarks: expected ({self.n_points}, 2) points for one image, got shape {L.shape}")
        with _errors_renamed(images="image"):
            out = self.project_batch([np.asarray(image)], L[None], backend=backend, device=device,
                                     return_details=return_details, allow_outside=allow_outside)
        if return_details:
            c, det = out
            return c[0], {k: v[0] for k, v in det.items()}
        return out[0]

    def project_batch(self, images, landmarks, *, backend: str = "opencv", device=None, chunk_size: int = 256,
                      return_details: bool = False, allow_outside: bool = False):
        """Appearance parameters ``(N, n_params)`` of many faces (images may be an iterable).

        See :meth:`project`; details come as arrays with a leading ``N`` axis.
        """
        L = _check_landmarks(landmarks, n_points=self.n_points)
        n = L.shape[0]
        if (isinstance(images, Sequence) or isinstance(images, np.ndarray)) and len(images) != n:
            raise ValueError(f"images: expected {n} images (one per landmark set), got {len(images)}")
        bs, pose_model = self.shape_model.project(L)
        frame_to_model = invert_similarity(self.frame.transform)
        out = np.empty((n, self.n_params))
        tex_all = [] if return_details else None
        offs, scs = np.empty((n, self.n_channels)), np.empty((n, self.n_channels))
        start = 0
        for batch in _batches(_checked_images(images, L, allow_outside=allow_outside), chunk_size):
            k = len(batch)
            t = self._textures(batch, L[start : start + k], backend, device)
            out[start : start + k], offs[start : start + k], scs[start : start + k] = self._texture_part(t, start)
            if tex_all is not None:
                tex_all.append(t)
            start += k
        if start != n:
            raise ValueError(f"images: expected {n} images (one per landmark set), got {start}")
        out += bs @ self._proj_s.T - self._proj_c0
        if not return_details:
            return out
        tex = np.concatenate(tex_all)
        bt = self.texture_model._coefficients(self.texture_model.normalise_textures(tex)[0])
        pose = compose_similarity(pose_model, frame_to_model)
        return out, {"shape_params": bs, "texture_params": bt, "pose": pose, "offsets": offs,
                     "scales": scs, "texture": tex}

    def _texture_part(self, t, start):
        """The texture's part of the appearance parameters of sampled textures ``t`` (samples ``start`` on,
        for the texture model's cached photometry), with their photometric offsets and scales (N, C)."""
        if self.n_channels == 1 and t.ndim == 2:
            # grey: c = (t @ P.T - offset * P.sum(1)) / scale - P @ mean, without a normalised copy
            off, sc = self.texture_model._grey_photometry(t, start)
            raw = t @ self._proj_t.T
            raw -= off[:, None] * self._proj_t_rowsum
            raw /= sc[:, None]
            raw -= self._proj_t_at_mean
            return raw, off[:, None], sc[:, None]
        x, off, sc = self.texture_model.normalise_textures(t)
        x -= self._proj_t_mean
        return x @ self._proj_t.T, off, sc

    def reconstruction_errors(self, images, landmarks, *, backend: str = "opencv") -> dict:
        """Per-sample errors of projecting then reconstructing faces (held-out evaluation).

        Returns
        -------
        dict
            ``shape_rms (N,)``: RMS landmark error in image pixels of ``shape_instance(c, pose)``;
            ``texture_rms (N,)``: RMS error in grey levels of ``texture_instance(c)`` (with each
            sample's photometry) against the sampled texture; ``texture_rms_texture_model (N,)``:
            the same through the texture model alone (``b_t``); ``c (N, n_params)``.
        """
        c, det = self.project_batch(images, landmarks, backend=backend, return_details=True)
        L = _check_landmarks(landmarks, n_points=self.n_points)
        shapes = apply_similarity(det["pose"], self.shape_instance(c))
        srms = np.sqrt(np.mean(np.sum((shapes - L) ** 2, axis=-1), axis=-1))
        tex = self.texture_instance(c, offsets=det["offsets"], scales=det["scales"])
        axes = tuple(range(1, tex.ndim))
        trms = np.sqrt(np.mean((tex - det["texture"]) ** 2, axis=axes))
        ttex = self.texture_model.instance(det["texture_params"], offsets=det["offsets"], scales=det["scales"])
        ttrms = np.sqrt(np.mean((ttex - det["texture"]) ** 2, axis=axes))
        return {"shape_rms": srms, "texture_rms": trms, "texture_rms_texture_model": ttrms, "c": c}

    # -- synthesis
    def _check_c(self, c) -> np.ndarray:
        c = np.asarray(c, np.float64)
        if c.shape[-1:] != (self.n_params,) or c.ndim > 2:
            raise ValueError(f"c: expected ({self.n_params},) or (N, {self.n_params}) appearance parameters, got "
                             f"shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("c: contains NaN or infinite values")
        return c

    def shape_instance(self, c, *, pose=None) -> np.ndarray:
        """Shape ``(P, 2)`` (``(N, P, 2)``) of ``c``: frame pixels, or image pixels under ``pose`` (2x3)."""
        c = self._check_c(c)
        s = (self._shape0 + c @ self._shape_c).reshape(c.shape[:-1] + (self.n_points, 2))
        if pose is not None:
            s = apply_similarity(np.asarray(pose, np.float64), s)
        return s

    def texture_instance(self, c, *, offsets=None, scales=None) -> np.ndarray:
        """Texture ``(M[, C])`` in grey levels of ``c`` (training average photometry unless given)."""
        c = self._check_c(c)
        if offsets is None and scales is None:  # training photometry folded into the matrices
            x = c.astype(np.float32) @ self._tex_c_phot
            x += self._tex0_phot
            shape = c.shape[:-1] + ((self.frame.n_pixels,) if self.n_channels == 1 else
                                    (self.frame.n_pixels, self.n_channels))
            return x.reshape(shape)
        x = self._tex0 + c.astype(np.float32) @ self._tex_c
        return self.texture_model.denormalise(x, offsets, scales)

    def reconstruct(self, c, *, offsets=None, scales=None):
        """``(shape (P, 2) in frame pixels, texture (M[, C]) grey levels)`` of ``c`` (batched for ``(N, n)``)."""
        return self.shape_instance(c), self.texture_instance(c, offsets=offsets, scales=scales)

    def default_pose(self, size) -> np.ndarray:
        """Pose (2x3) that fits the reference frame in an image of ``size = (h, w)``, centred."""
        h, w = size
        s = min(h / self.frame.height, w / self.frame.width)
        cx, cy = (self.frame.width - 1) / 2, (self.frame.height - 1) / 2
        return np.array([[s, 0.0, (w - 1) / 2 - s * cx], [0.0, s, (h - 1) / 2 - s * cy]])

    def render(self, c, *, pose=None, canvas=None, size=None, offsets=None, scales=None, backend: str = "opencv",
               device=None, return_mask: bool = False):
        """Synthesize the face of ``c`` into an image.

        Parameters
        ----------
        c : (n_params,) array_like
        pose : (2, 3) array_like, optional
            Similarity from frame pixels to image pixels; default: fitted and centred in the image.
        canvas : (H, W[, 3]) uint8 array_like, optional
            Background (not modified); a grey model draws grey on a colour canvas.
        size : (height, width), optional
            Image size when there is no canvas (default: the frame's size), whole pixels up to
            :data:`model._checks.MAX_SIDE` (4096); black background.
        offsets, scales : (C,) array_like, optional
            Photometry (default: the training average).
        backend : {"opencv", "kornia"}
        return_mask : bool
            Also return the (H, W) bool mask of the face pixels.

        Returns
        -------
        image : (H, W[, 3]) ndarray of uint8 (mask with ``return_mask``)
        """
        c = self._check_c(c)
        if c.ndim != 1:
            raise ValueError(f"c: render takes one ({self.n_params},) vector, got shape {c.shape}")
        if canvas is not None:
            canvas = np.asarray(canvas)
            hw = canvas.shape[:2]
        elif size is not None:
            hw = check_image_size(size)
        else:
            hw = (self.frame.height, self.frame.width)
        P = self.default_pose(hw) if pose is None else np.asarray(pose, np.float64)
        if P.shape != (2, 3) or not np.all(np.isfinite(P)):
            raise ValueError(f"pose: expected a finite (2, 3) matrix, got shape {P.shape}")
        with _one_blas_thread():  # one face's products are tiny: BLAS threads would only wait on each other
            shape = self.shape_instance(c, pose=P)
            tex = self.texture_instance(c, offsets=offsets, scales=scales)
        if canvas is not None and canvas.ndim == 3 and tex.ndim == 1:
            tex = np.repeat(tex[:, None], canvas.shape[2], axis=1)
        return warp_from_reference(tex, shape, self.frame, canvas=canvas, size=None if canvas is not None else hw,
                                   backend=backend, device=device, return_mask=return_mask)

    # -- persistence
    def save(self, group) -> None:
        """Write the model into an h5py group (``schema_version`` attribute; no pickle)."""
        group.attrs["kind"] = "AppearanceModel"
        group.attrs["schema_version"] = SCHEMA_VERSION
        group.attrs["color"] = self.color
        group.attrs["shape_weight"] = self.shape_weight
        group.attrs["total_variance"] = self.total_variance
        for key in ("components", "eigenvalues", "b_mean"):
            _write(group, key, getattr(self, key))
        if self.params is not None:
            _write(group, "params", self.params)
        for name, obj in (("frame", self.frame), ("shape", self.shape_model), ("texture", self.texture_model)):
            sub = group.require_group(name)
            obj.save(sub)

    @classmethod
    def load(cls, group) -> "AppearanceModel":
        """Read a model written by :meth:`save`; checks the schema and the array shapes."""
        _check_group(group, "AppearanceModel")
        for name in ("frame", "shape", "texture"):
            if name not in group:
                raise ValueError(f"{_where(group)}: missing group {name!r}")
        frame = ReferenceFrame.load(group["frame"])
        sm = ShapeModel.load(group["shape"])
        tm = TextureModel.load(group["texture"])
        try:
            return cls(frame, sm, tm, shape_weight=float(group.attrs["shape_weight"]),
                       components=_read(group, "components"), eigenvalues=_read(group, "eigenvalues"),
                       total_variance=float(group.attrs["total_variance"]), b_mean=_read(group, "b_mean"),
                       params=group["params"][()] if "params" in group else None, color=str(group.attrs["color"]))
        except (KeyError, IndexError) as exc:
            raise ValueError(f"{_where(group)}: inconsistent AppearanceModel ({exc})") from None


_MODEL_VARIANCES = ("shape_variance", "texture_variance", "appearance_variance")
_MODEL_MAX_COMPONENTS = ("max_shape_components", "max_texture_components", "max_appearance_components")


def _check_model_options(*, color, backend, normalise, svd, variances) -> None:
    """:meth:`AppearanceModel.from_estimate`'s options, each named where it is wrong."""
    if color not in ("grey", "rgb"):
        raise ValueError(f"color: expected 'grey' or 'rgb', got {color!r}")
    if backend not in ("opencv", "kornia"):
        raise ValueError(f"backend: expected 'opencv' or 'kornia', got {backend!r}")
    if normalise not in _NORMALISE:
        raise ValueError(f"normalise: expected one of {_NORMALISE}, got {normalise!r}")
    if svd not in _SVD:
        raise ValueError(f"svd: expected one of {_SVD}, got {svd!r}")
    for name, v in zip(_MODEL_VARIANCES, variances):
        if not 0 < v <= 1:
            raise ValueError(f"{name}: expected a share in (0, 1], got {v}")


def _check_pca_options(*, dtype, chunk_size, memory_limit, n_iter) -> np.dtype:
    """:meth:`TextureModel.from_estimate`'s precision and streaming options, each refused naming it; the
    precision as a dtype."""
    try:
        dt = np.dtype(dtype)
    except TypeError:
        dt = None
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype: expected numpy.float32 or numpy.float64, got {dtype!r}")
    check_number("chunk_size", chunk_size, integer=True, low=1)
    check_number("memory_limit", memory_limit, low=0, infinite=True)
    check_number("n_iter", n_iter, integer=True, low=0)
    return dt


def _check_samples(images, n, *, max_components) -> None:
    """That ``images`` (where it has a length) and the modes asked for fit ``n`` landmark sets."""
    if isinstance(images, Sequence) or isinstance(images, np.ndarray):
        if len(images) != n:
            raise ValueError(f"images: expected {n} images (one per landmark set), got {len(images)}")
    if n < 3:
        raise ValueError(f"landmarks: need at least 3 samples for an appearance model, got {n}")
    for name, v in zip(_MODEL_MAX_COMPONENTS, max_components):
        if v is not None and (int(v) < 1 or int(v) > n - 1):
            raise ValueError(f"{name}: {v} modes need at least {int(v) + 1} samples (and at least 1 mode), "
                             f"got {n} samples")


def _rows_within(chunk_size: int, row_bytes: int, memory_limit: float) -> int:
    """Rows to process at a time: ``chunk_size``, fewer where as many rows of ``row_bytes`` each would take
    more than an eighth of ``memory_limit`` (a large reference frame), at least one."""
    if not np.isfinite(memory_limit):
        return chunk_size
    return int(max(1, min(chunk_size, memory_limit // 8 // max(row_bytes, 1))))


@contextmanager
def _texture_store(n, n_pixels, n_channels, *, memory_limit, chunk_size):
    """Room for ``n`` sampled textures: float32 in memory within ``memory_limit`` bytes, else a temporary
    HDF5 dataset (float16, chunks of ``chunk_size`` rows), removed on leaving."""
    tshape = (n, n_pixels) if n_channels == 1 else (n, n_pixels, n_channels)
    if n * n_pixels * n_channels * 4 <= memory_limit:
        yield np.empty(tshape, np.float32)
        return
    import h5py

    tmpdir = tempfile.mkdtemp(prefix="facedisk-textures-")
    path = os.path.join(tmpdir, "textures.h5")
    try:
        with h5py.File(path, "w") as h5:
            yield h5.create_dataset("textures", shape=tshape, dtype=np.float16,
                                    chunks=(max(1, min(chunk_size, n)),) + tshape[1:])
    finally:
        if os.path.exists(path):
            os.remove(path)
        os.rmdir(tmpdir)


def _combined_pca(shape_model, texture_model, *, variance, max_components) -> dict:
    """The combined PCA of ``b = [Ws bs | bt]`` over the training samples, ``Ws`` balancing the two models'
    variances: :class:`AppearanceModel`'s ``shape_weight``, ``components``, ``eigenvalues``,
    ``total_variance``, ``b_mean`` and ``params``."""
    ws = float(np.sqrt(texture_model.total_variance / shape_model.total_variance))
    B = np.concatenate([ws * shape_model.params, texture_model.params], axis=1)
    n = B.shape[0]
    b_mean = B.mean(axis=0)
    Bc = B - b_mean
    total = float(np.sum(Bc * Bc)) / (n - 1)
    if total <= 1e-20:
        raise ValueError("images: zero appearance variance")
    w, Vt, scores = thin_pca(Bc)
    ev = w / (n - 1)
    k = n_components_for(ev, total, variance, max_components=max_components)
    return {"shape_weight": ws, "components": Vt[:k], "eigenvalues": ev[:k], "total_variance": total,
            "b_mean": b_mean, "params": scores[:, :k]}


def _checked_images(images, L, *, allow_outside=False):
    """``images`` one by one as arrays (:func:`_checked_image`, each against its landmark set of ``L``
    ``(N, P, 2)``), no more than N."""
    n = L.shape[0]
    for count, img in enumerate(images):
        if count >= n:
            raise ValueError(f"images: got more images than the {n} landmark sets")
        yield _checked_image(img, L[count], count, inside=not allow_outside)


def _batches(items, size):
    """Lists of ``size`` consecutive ``items`` (the last one shorter)."""
    batch = []
    for item in items:
        batch.append(item)
        if len(batch) >= size:
            yield batch
            batch = []
    if batch:
        yield batch

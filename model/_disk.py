"""The control disk: section 3.3 of Stoiber, Seguier & Breton (IUI 2009).

From the appearance parameters ``c`` of every database sample (one row per
frame) this module builds the 2-D control disk of the paper:

1. **Neutral** (3.3.2): the sample given by the user, or, when none is given,
   the *densest* sample: the maximum of a Gaussian kernel density estimate in
   the first ``k`` appearance dimensions (Scott's bandwidth). Neutral faces
   are the most frequent ones in a capture session and sit at the centre of
   the cloud (figure 3), so the mode of the density is the documented rule.
2. **Hull** (3.2.2, 3.3.2): the exact convex-hull vertices of the samples in
   the first ``k`` dimensions (``k = 8`` as in the paper), by
   :func:`model._hull.extreme_points`. When the samples span fewer than ``k``
   dimensions (a *degenerate* hull), the hull is computed in the subspace
   they span (its rank ``r``, found by SVD) and a note is recorded; ``r < 2``
   is an error.
3. **Dominant directions** (3.3.2): the unit directions from neutral to the
   hull samples (in the first ``direction_dims`` dimensions, ``k`` by default),
   clustered on the hypersphere by
   :func:`model._meanshift.spherical_mean_shift`. Each mode is represented by
   its most extreme hull sample on its axis (largest projection on the mode
   among the hull samples within one bandwidth of it): the segment
   neutral -> representative is the direction, and the representative is its
   extreme (intensity 1). Modes closer than ``min_angle`` are duplicates and
   are merged; modes whose cone holds fewer than ``min_support`` database
   samples are dropped as outliers; at most ``max_directions`` are kept (the
   most populated). Fewer than 3 directions: the mean-shift is rerun with half
   the bandwidth (twice at most), then a ``ValueError``.
4. **Key expressions** (the A-database, 3.2.2): neutral, every direction's
   extreme, then hull samples chosen greedily by maximum volume (each step
   takes the hull sample farthest from the linear span of those already
   chosen) up to ``n_key`` expressions (27 by default, the paper's 25-30).
5. **Embedding** (3.3.3): the angle matrix between the directions, a
   travelling-salesman tour over it solved exactly
   (:func:`model._tsp.solve_tsp`), and the directions placed on the circle in
   tour order with gaps proportional to the tour's angles (equation 4).
   Radius = intensity: 0 at neutral, 1 at the direction's extreme.
6. **Control mapping CM2** (3.3.4): a thin-plate spline
   (:class:`scipy.interpolate.RBFInterpolator`) from the disk to the human
   appearance space, fitted on anchors (the centre = neutral, every direction
   at the radii ``radii``) and on the database samples placed in the disk
   (each sample is explained as a non-negative mix of the two directions of
   one sector; samples that no sector explains, or beyond the extremes, are
   left out), averaged in polar cells. The smoothing is chosen by k-fold cross-validation over the
   placed cells. **CM1** (disk -> an avatar's appearance space) is built by
   :meth:`ControlDisk.avatar_mapping` from the avatar's versions of the key
   expressions, with the same anchors.

Points outside the unit disk are projected onto its rim.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._checks import check_frames_per_segment, check_image_size, check_number, check_output_file

__all__ = [
    "ControlDisk",
    "AvatarMapping",
    "estimate_neutral",
    "select_key_expressions",
    "key_expression_reconstruction",
    "disk_path",
    "write_animation",
]

#: Fewest samples a control disk is built from.
MIN_SAMPLES = 12
#: Cap (radians) of the data-driven mean-shift bandwidth: wider kernels merge distinct expressions.
MAX_DEFAULT_BANDWIDTH = 0.1
#: Smoothing candidates of the cross-validation (the TPS kernel on the unit disk is O(1)).
SMOOTHING_GRID = tuple(float(s) for s in np.logspace(-6, 1, 8))


# --------------------------------------------------------------------------- validation
def _as_params(params, name="params") -> np.ndarray:
    arr = np.asarray(params, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a (N, n_c) array, got shape {arr.shape}")
    if arr.shape[1] < 2:
        raise ValueError(f"{name}: expected at least 2 appearance dimensions, got {arr.shape[1]}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values, got {int((~np.isfinite(arr)).sum())} NaN/inf entries")
    return arr


def _as_xy(xy, name="xy") -> tuple[np.ndarray, bool]:
    arr = np.asarray(xy, dtype=np.float64)
    single = arr.ndim == 1
    if single:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected a (M, 2) array of disk points, got shape {np.shape(xy)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite disk coordinates")
    return arr, single


def _clip_to_disk(xy: np.ndarray) -> np.ndarray:
    r = np.linalg.norm(xy, axis=1, keepdims=True)
    return np.where(r > 1.0, xy / np.maximum(r, 1e-300), xy)


# --------------------------------------------------------------------------- neutral
def estimate_neutral(params, *, k: int = 8, max_reference: int = 4000, seed: int = 0) -> int:
    """Index of the densest sample: the mode of a Gaussian KDE in the first ``k`` dimensions.

    Parameters
    ----------
    params : (N, n_c) array_like
        Appearance parameters of the database samples.
    k : int, optional
        Number of leading appearance dimensions used (all when fewer).
    max_reference : int, optional
        The density is evaluated against at most this many samples (a random
        subset, fixed by ``seed``), which keeps the cost O(N * max_reference).
    seed : int, optional
        Seed of that subset.

    Returns
    -------
    index : int
        Row of ``params`` with the highest estimated density. The bandwidth is
        Scott's rule ``h = sigma * N ** (-1 / (d + 4))`` with ``sigma`` the root
        mean variance of the ``d`` dimensions used.
    """
    X = _as_params(params)
    if k < 1:
        raise ValueError(f"k: expected a positive number of dimensions, got {k}")
    X = X[:, : min(k, X.shape[1])]
    n, d = X.shape
    sigma = float(np.sqrt(X.var(axis=0).mean()))
    if sigma == 0.0:
        return 0
    h = sigma * n ** (-1.0 / (d + 4))
    rng = np.random.default_rng(seed)
    ref = X if n <= max_reference else X[rng.choice(n, max_reference, replace=False)]
    dens = np.empty(n)
    sq_ref = (ref**2).sum(1)
    for lo in range(0, n, 1024):
        block = X[lo : lo + 1024]
        d2 = (block**2).sum(1)[:, None] + sq_ref[None] - 2 * block @ ref.T
        dens[lo : lo + 1024] = np.exp(-np.maximum(d2, 0) / (2 * h * h)).sum(1)
    return int(np.argmax(dens))


# --------------------------------------------------------------------------- key expressions
def select_key_expressions(params, neutral_index: int, candidates, *, required=(), n_key: int = 27) -> np.ndarray:
    """The A-database: neutral, the ``required`` samples, then max-volume picks among ``candidates``.

    Parameters
    ----------
    params : (N, n_c) array_like
        Appearance parameters.
    neutral_index : int
        Row of the neutral sample; always the first key expression.
    candidates : (H,) array_like of int
        Rows to choose from (the hull samples).
    required : (R,) array_like of int, optional
        Rows always included after neutral (the directions' extremes), in order.
    n_key : int, optional
        Total number of key expressions, neutral included.

    Returns
    -------
    key : (n_key,) ndarray of int
        Distinct rows of ``params`` (fewer when there are not enough candidates).
        Each greedy step takes the candidate whose offset from neutral is farthest
        from the span of the offsets already chosen: a greedy maximisation of the
        volume of the simplex of key expressions (column-pivoted Gram-Schmidt).
    """
    X = _as_params(params)
    if n_key < 2:
        raise ValueError(f"n_key: expected at least 2 key expressions, got {n_key}")
    cand = np.unique(np.asarray(candidates, dtype=np.int64))
    chosen = [int(neutral_index)]
    for r in np.asarray(required, dtype=np.int64).ravel():
        if int(r) not in chosen and len(chosen) < n_key:
            chosen.append(int(r))
    V = X - X[neutral_index]
    basis = np.zeros((0, X.shape[1]))
    for idx in chosen[1:]:
        basis = _gram_add(basis, V[idx])
    pool = np.array([c for c in cand if c not in set(chosen)], dtype=np.int64)
    R = V[pool].copy()
    if len(basis):
        R -= (R @ basis.T) @ basis
    while len(chosen) < n_key and len(pool):
        norms = np.einsum("ij,ij->i", R, R)
        j = int(np.argmax(norms))
        if norms[j] <= 1e-24:
            break
        chosen.append(int(pool[j]))
        q = R[j] / np.sqrt(norms[j])
        R -= np.outer(R @ q, q)
        keep = np.arange(len(pool)) != j
        pool, R = pool[keep], R[keep]
    return np.asarray(chosen, dtype=np.int64)


def _gram_add(basis: np.ndarray, v: np.ndarray) -> np.ndarray:
    r = v - basis.T @ (basis @ v) if len(basis) else v.copy()
    n = np.linalg.norm(r)
    if n <= 1e-12 * max(np.linalg.norm(v), 1e-300):
        return basis
    return np.vstack([basis, r / n])


def key_expression_reconstruction(params, key_indices, *, neutral_index: int, model_unexplained: float | None = None,
                                  n_random: int = 5, seed: int = 0) -> dict:
    """Measure the paper's claim: a model of the key expressions alone reconstructs the database.

    The "key model" is the linear (affine) model trained on the key expressions
    only: neutral plus the span of the key expressions' offsets from neutral
    (what an appearance model trained on those samples can represent). Every
    database sample is projected on it; the error is the share of the
    database's variance (in the appearance space) it loses.

    Parameters
    ----------
    params : (N, n_c) array_like
        Appearance parameters of the whole database.
    key_indices : (n_key,) array_like of int
        Rows of the key expressions (neutral included).
    neutral_index : int
        Row of the neutral sample.
    model_unexplained : float, optional
        The full model's own unexplained variance share (``1 - sum(variance_ratio)``)
        so that both errors are put on the scale of the raw data.
    n_random : int, optional
        Number of random selections of the same size, the baseline.
    seed : int, optional
        Seed of the random baseline.

    Returns
    -------
    figures : dict
        ``key_unexplained`` (share of the modelled variance the key model misses),
        ``pca_unexplained`` (the best linear model of the same dimension: the
        lower bound), ``random_unexplained`` (mean over random selections of the
        same size), ``key_rms_error``, ``n_key``, ``rank``, and, with
        ``model_unexplained``, ``full_model_unexplained_of_data`` and
        ``key_model_unexplained_of_data`` (both relative to the raw data).
    """
    X = _as_params(params)
    key = np.asarray(key_indices, dtype=np.int64)
    total = float(((X - X.mean(0)) ** 2).sum())
    if total == 0:
        raise ValueError("params: the database has no variance")

    def lost(rows):
        E = X[rows] - X[neutral_index]
        u, s, vt = np.linalg.svd(E, full_matrices=False)
        B = vt[s > 1e-10 * max(s.max(initial=0), 1e-300)]
        V = X - X[neutral_index]
        res = V - (V @ B.T) @ B
        return float((res**2).sum()), len(B)

    key_lost, rank = lost(key)
    rng = np.random.default_rng(seed)
    rand = []
    others = np.setdiff1d(np.arange(len(X)), [neutral_index])
    for _ in range(n_random):
        rows = np.concatenate([[neutral_index], rng.choice(others, min(len(key) - 1, len(others)), replace=False)])
        rand.append(lost(rows)[0] / total)
    s = np.linalg.svd(X - X.mean(0), compute_uv=False) ** 2
    pca_lost = float(s[rank:].sum()) / total
    out = {
        "n_key": int(len(key)),
        "rank": int(rank),
        "key_unexplained": key_lost / total,
        "key_rms_error": math.sqrt(key_lost / len(X)),
        "pca_unexplained": pca_lost,
        "random_unexplained": float(np.mean(rand)) if rand else None,
        "database_rms": math.sqrt(total / len(X)),
    }
    if model_unexplained is not None:
        m = float(model_unexplained)
        out["full_model_unexplained_of_data"] = m
        out["key_model_unexplained_of_data"] = m + (1 - m) * out["key_unexplained"]
    return out


# --------------------------------------------------------------------------- paths and files
def disk_path(waypoints, *, frames_per_segment: int = 25) -> np.ndarray:
    """Points along straight segments between ``waypoints``, clipped into the unit disk.

    Parameters
    ----------
    waypoints : (P, 2) array_like
        Disk points, ``P >= 2``.
    frames_per_segment : int, optional
        Frames per segment; the last waypoint is included once.

    Returns
    -------
    xy : ((P - 1) * frames_per_segment + 1, 2) ndarray
    """
    wp, _ = _as_xy(waypoints, "waypoints")
    if len(wp) < 2:
        raise ValueError(f"waypoints: expected at least 2 points, got {len(wp)}")
    n = check_frames_per_segment(frames_per_segment)
    t = np.arange(n) / n
    pts = [a + t[:, None] * (b - a) for a, b in zip(wp[:-1], wp[1:])]
    pts.append(wp[-1:])
    return _clip_to_disk(np.concatenate(pts))


#: The file types :func:`write_animation` writes.
ANIMATION_SUFFIXES = (".mp4", ".avi", ".mov", ".gif")


def animation_output(path, fps) -> tuple[Path, float]:
    """The file and frame rate of an animation, checked before any frame is made: a ``.mp4``, ``.avi``, ``.mov``
    or ``.gif`` name in an existing folder, a frame rate in (0, 1000]; refused naming ``path`` or ``fps``."""
    path = check_output_file(path)
    if path.suffix.lower() not in ANIMATION_SUFFIXES:
        raise ValueError(f"{path}: expected a .mp4, .avi, .mov or .gif file name, got suffix {path.suffix!r}")
    return path, check_number("fps", fps, low=0.0, high=1000.0, inclusive=(False, True), kind="a frame rate")


def write_animation(frames, path, *, fps: float = 25.0) -> Path:
    """Write frames to ``path``: ``.mp4``/``.avi`` (OpenCV, 'mp4v') or ``.gif`` (Pillow).

    Parameters
    ----------
    frames : sequence of (H, W, 3) uint8 BGR or (H, W) uint8 images
        All of one size.
    path : str or Path
        Output file; its suffix picks the format.
    fps : float, optional
        Frames per second.
    """
    path, fps = animation_output(path, fps)
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ValueError("frames: expected at least one frame")
    shape = frames[0].shape
    for f in frames:
        if f.dtype != np.uint8 or f.shape != shape:
            raise ValueError(f"frames: expected uint8 images all of shape {shape}, got {f.dtype} {f.shape}")
    suffix = path.suffix.lower()
    if suffix in (".mp4", ".avi", ".mov"):
        import cv2

        h, w = shape[:2]
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        if not writer.isOpened():
            raise OSError(f"{path}: OpenCV cannot open a video writer for this file")
        try:
            for f in frames:
                writer.write(f if f.ndim == 3 else np.repeat(f[..., None], 3, axis=2))
        finally:
            writer.release()
    elif suffix == ".gif":
        from PIL import Image

        imgs = [Image.fromarray(f[..., ::-1].copy() if f.ndim == 3 else f) for f in frames]
        imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=max(int(round(1000 / fps)), 10), loop=0)
    if not path.is_file() or path.stat().st_size == 0:
        raise OSError(f"{path}: nothing was written")
    return path


# --------------------------------------------------------------------------- TPS helper
@dataclass
class _TPS:
    """A thin-plate spline from disk points to a vector space, kept as its training data."""

    points: np.ndarray  # (P, 2)
    values: np.ndarray  # (P, n)
    smoothing: np.ndarray  # (P,)
    _rbf: object = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        from scipy.interpolate import RBFInterpolator

        self.points = np.asarray(self.points, np.float64)
        self.values = np.asarray(self.values, np.float64)
        self.smoothing = np.broadcast_to(np.asarray(self.smoothing, np.float64), (len(self.points),)).copy()
        self._rbf = RBFInterpolator(self.points, self.values, kernel="thin_plate_spline", smoothing=self.smoothing)

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        return self._rbf(xy)


def _fit_tps(anchor_xy, anchor_c, data_xy, data_c, s, anchor_factor):
    pts = np.concatenate([anchor_xy, data_xy])
    vals = np.concatenate([anchor_c, data_c])
    sm = np.concatenate([np.full(len(anchor_xy), s * anchor_factor), np.full(len(data_xy), s)])
    return _TPS(pts, vals, sm)


# --------------------------------------------------------------------------- construction stages
@contextmanager
def _timed(timings: dict, key: str):
    """Time the ``with`` block into ``timings[key]`` (seconds; left unset when the block raises)."""
    t0 = time.perf_counter()
    yield
    timings[key] = time.perf_counter() - t0


def _build_inputs(params, *, k, n_key, radii, notes) -> tuple[np.ndarray, int, np.ndarray]:
    """Validate :meth:`ControlDisk.from_estimate`'s data and sizes (a ``k`` past the dimensions noted in ``notes``).

    Returns
    -------
    X : (N, n_c) ndarray
        The parameters, ``N >= MIN_SAMPLES``.
    k : int
        The hull's dimensions, at most ``n_c``.
    radii : (R,) ndarray
        The anchor radii, each in (0, 1].
    """
    X = _as_params(params)
    n, n_c = X.shape
    if n < MIN_SAMPLES:
        raise ValueError(f"params: expected at least {MIN_SAMPLES} samples to build a control disk, got {n}")
    if int(k) < 2:
        raise ValueError(f"k: expected at least 2 hull dimensions, got {k}")
    if int(k) > n_c:
        notes.append(f"k: {int(k)} hull dimensions asked for, the appearance space has {n_c}: all {n_c} used")
    k = min(int(k), n_c)
    if int(n_key) < 2:
        raise ValueError(f"n_key: expected at least 2 key expressions, got {n_key}")
    radii = np.asarray(radii, dtype=np.float64)
    if radii.ndim != 1 or len(radii) == 0 or (radii <= 0).any() or (radii > 1).any():
        raise ValueError(f"radii: expected radii in (0, 1], got {radii}")
    return X, k, radii


def _neutral_sample(X, neutral, *, k, seed, notes) -> tuple[int, np.ndarray]:
    """Stage 1: the neutral sample, given (an index or a vector) or the densest one.

    Parameters
    ----------
    X : (N, n_c) ndarray
    neutral : None, int or (n_c,) array_like
        As :meth:`ControlDisk.from_estimate`'s ``neutral``.
    k, seed : int
        The density's dimensions and seed (:func:`estimate_neutral`).
    notes : list of str
        Appended with how neutral was found.

    Returns
    -------
    neutral_index : int
        Its row (-1 for a vector).
    c0 : (n_c,) ndarray
        The neutral appearance.
    """
    n, n_c = X.shape
    if neutral is None:
        neutral_index = estimate_neutral(X, k=k, seed=seed)
        notes.append(f"neutral estimated: sample {neutral_index}, the mode of a Gaussian KDE in the first {k} dims")
        return neutral_index, X[neutral_index].copy()
    if np.ndim(neutral) == 0:
        neutral_index = int(neutral)
        if not 0 <= neutral_index < n:
            raise ValueError(f"neutral: expected a sample index in [0, {n}), got {neutral}")
        notes.append(f"neutral given: sample {neutral_index}")
        return neutral_index, X[neutral_index].copy()
    c0 = np.asarray(neutral, dtype=np.float64)
    if c0.shape != (n_c,) or not np.isfinite(c0).all():
        raise ValueError(f"neutral: expected an index or a finite ({n_c},) vector, got shape {c0.shape}")
    notes.append("neutral given as a vector")
    return -1, c0


def _hull_samples(X, *, k, neutral_index, hull_tol, notes) -> tuple[np.ndarray, int]:
    """Stage 2: the convex-hull vertices in the first ``k`` dims (in their spanned subspace when degenerate).

    Returns
    -------
    hull : (H,) ndarray of int
        Hull rows of ``X``, neutral left out.
    rank : int
        Dimension the samples span in the first ``k`` (``>= 2``; a note when below ``k``).
    """
    from ._hull import extreme_points

    Y = X[:, :k] - X[:, :k].mean(0)
    sv = np.linalg.svd(Y, compute_uv=False)
    rank = int((sv > 1e-9 * max(sv[0], 1e-300)).sum())
    if rank < 2:
        raise ValueError(f"params: the samples span {rank} dimension(s) of the first {k}; "
                         "a control disk needs a cloud of at least 2 dimensions")
    if rank < k:
        _, _, vt = np.linalg.svd(Y, full_matrices=False)
        Y = Y @ vt[:rank].T
        notes.append(f"degenerate hull: the samples span {rank} of the first {k} dimensions; "
                     f"hull computed in that {rank}-D subspace")
    hull = np.asarray(extreme_points(Y, tol=hull_tol), dtype=np.int64)
    return hull[hull != neutral_index], rank


@dataclass
class _Directions:
    """Stage 3's result: the dominant directions, and the sample geometry later stages use."""

    dims: int  # direction_dims: the leading dimensions the directions live in
    hull: np.ndarray  # (H,) hull rows away from neutral
    norms: np.ndarray  # (N,) every sample's distance from neutral in the first `dims` dims
    modes: np.ndarray  # (K, dims) mean-shift modes, unit rows
    extreme_indices: np.ndarray  # (K,) rows of the directions' extremes
    bandwidth: float  # the mean-shift bandwidth that gave them (radians)
    offsets: np.ndarray  # (K, n_c) extreme - neutral
    extents: np.ndarray  # (K,) their norms
    directions: np.ndarray  # (K, n_c) unit offsets
    directions_d: np.ndarray  # (K, dims) unit offsets in the first `dims` dims
    hull_labels: np.ndarray  # (H,) nearest direction of each hull sample
    support: np.ndarray  # (K,) supporting samples of each direction


def _dominant_directions(X, c0, hull, *, k, direction_dims, bandwidth, bandwidth_scales, min_support, min_angle,
                         min_extent, mixture_tol, max_directions, notes) -> _Directions:
    """Stage 3: the dominant directions from neutral to the hull, in the first ``direction_dims`` dims.

    Parameters
    ----------
    X : (N, n_c) ndarray
    c0 : (n_c,) ndarray
        Neutral.
    hull : (H,) ndarray of int
        The hull rows (stage 2).
    k, direction_dims, bandwidth, bandwidth_scales, min_support, min_angle, min_extent, mixture_tol, \
max_directions
        As :meth:`ControlDisk.from_estimate`'s.
    notes : list of str

    Returns
    -------
    directions : _Directions
    """
    n, n_c = X.shape
    dd = k if direction_dims is None else int(direction_dims)
    if not 2 <= dd <= n_c:
        raise ValueError(f"direction_dims: expected 2..{n_c} dimensions, got {direction_dims}")
    V = X - c0
    Vd = V[:, :dd]
    norms = np.linalg.norm(Vd, axis=1)
    scale = float(np.median(norms[hull])) if len(hull) else 0.0
    hull = hull[norms[hull] > 1e-9 * max(scale, 1e-300)]
    if len(hull) < 3:
        raise ValueError(f"params: only {len(hull)} hull samples away from neutral; need at least 3")
    U = Vd[hull] / norms[hull, None]
    if min_support is None:
        min_support = max(3, int(math.ceil(0.02 * n)))
    bw = _mean_shift_bandwidth(U, bandwidth)
    scales = tuple(float(f) for f in bandwidth_scales)
    if not scales or min(scales) <= 0:
        raise ValueError(f"bandwidth_scales: expected positive factors, got {bandwidth_scales!r}")
    modes, extreme_idx, bw = _modes_with_retries(U, Vd, norms, hull, bw=bw, scales=scales, scale=scale,
                                                 min_angle=min_angle, min_support=min_support,
                                                 max_directions=max_directions, min_extent=min_extent,
                                                 mixture_tol=mixture_tol, notes=notes)
    ext_vec = V[extreme_idx]
    extents = np.linalg.norm(ext_vec, axis=1)
    dirs_d = Vd[extreme_idx] / norms[extreme_idx, None]
    return _Directions(dims=dd, hull=hull, norms=norms, modes=modes, extreme_indices=extreme_idx,
                       bandwidth=float(bw), offsets=ext_vec, extents=extents, directions=ext_vec / extents[:, None],
                       directions_d=dirs_d, hull_labels=np.argmax(U @ dirs_d.T, axis=1),
                       support=_population(dirs_d, Vd, norms, scale, norms[extreme_idx]))


def _mean_shift_bandwidth(U, bandwidth) -> float:
    """The given bandwidth (validated), or the mean-shift's data rule on the unit rows ``U``, capped."""
    if bandwidth is None:
        from ._meanshift import default_bandwidth

        return min(float(default_bandwidth(U)), MAX_DEFAULT_BANDWIDTH)
    bw = float(bandwidth)
    if not (np.isfinite(bw) and bw > 0):
        raise ValueError(f"bandwidth: expected a positive number of radians, got {bandwidth!r}")
    return bw


def _modes_with_retries(U, Vd, norms, hull, *, bw, scales, scale, min_angle, min_support, max_directions,
                        min_extent, mixture_tol, notes) -> tuple[np.ndarray, np.ndarray, float]:
    """Mean-shift the hull directions ``U`` (H, dims) and keep the usable modes; halve ``bw`` (twice at most).

    Returns
    -------
    modes : (K, dims) ndarray
    extreme_indices : (K,) ndarray of int
    bandwidth : float
        The bandwidth of the run that gave ``K >= 3`` directions.
    """
    from ._meanshift import spherical_mean_shift

    for _ in range(3):
        # modes at every scale, pooled: the duplicate merge in _select_directions keeps one per direction
        modes = np.concatenate([_unit(np.asarray(spherical_mean_shift(U, bandwidth=bw * f).modes, np.float64))
                                for f in scales])
        modes, extreme_idx = _select_directions(modes, Vd, norms, hull, U, scale=scale, min_angle=min_angle,
                                                min_support=min_support, max_directions=max_directions,
                                                min_extent=min_extent, mixture_tol=mixture_tol,
                                                cone_angle=max(bw, 0.05), notes=notes)
        if len(modes) >= 3:
            return modes, extreme_idx, bw
        bw = 0.5 * bw
        notes.append(f"mean-shift gave {len(modes)} usable directions; retried with bandwidth {bw:.4g}")
    raise ValueError(f"params: found only {len(modes)} dominant direction(s) among the {len(U)} hull samples (of "
                     f"{len(norms)}) in {U.shape[1]} dimensions; a control disk needs at least 3 (the expressions "
                     "vary too little, or too many dimensions for the samples: pass a smaller k, or a smaller "
                     "bandwidth)")


def _embed_directions(dirs_d, *, tsp_method):
    """Stage 5: the angle matrix, its optimal tour and the directions' angles on the circle (equation 4).

    Parameters
    ----------
    dirs_d : (K, dims) ndarray
        Unit directions.
    tsp_method : str

    Returns
    -------
    angle_matrix : (K, K) ndarray
    tsp : TSPResult
    tour : (K,) ndarray of int
    angles : (K,) ndarray
        The tour's first direction at 0, the tour counter-clockwise.
    """
    from ._tsp import angle_matrix, embed_tour, solve_tsp

    A = angle_matrix(dirs_d)
    tsp = solve_tsp(A, method=tsp_method)
    tour = np.asarray(tsp.tour, dtype=np.int64)
    angles = np.asarray(embed_tour(A, tour), dtype=np.float64)
    return A, tsp, tour, _normalise_angles(angles, tour)


def _checked_smoothing(smoothing, *, kind: str | None = None) -> float:
    """A TPS smoothing the caller gave (of CM2 or of CM1): a finite number >= 0, refused naming ``smoothing``
    (``kind``: what else the caller takes, for the message)."""
    return check_number("smoothing", smoothing, low=0.0, kind=kind)


def _checked_folds(cv_folds) -> int:
    """The folds of a smoothing cross-validation (CM2's or CM1's): an integer >= 2, refused naming ``cv_folds``."""
    return check_number("cv_folds", cv_folds, integer=True, low=2)


def _cm2_smoothing(anchor_xy, anchor_c, data_xy, data_c, *, smoothing, place_samples, anchor_smoothing, cv_folds,
                   seed, notes) -> tuple[np.ndarray, np.ndarray, float]:
    """The TPS smoothing of the placed cells: given, cross-validated, or 1e-3 with too few cells.

    Returns
    -------
    grid : (G,) ndarray
        The candidates tried (empty unless cross-validated).
    error : (G,) ndarray
        Their held-out error.
    smoothing : float
        The smoothest candidate within 10% of the best held-out error (navigation wants smoothness).
    """
    cv_folds = _checked_folds(cv_folds)
    if smoothing is not None:
        return np.zeros(0), np.zeros(0), _checked_smoothing(smoothing)
    if len(data_xy) < 2 * cv_folds:
        s = 1e-3
        if place_samples:
            notes.append(f"only {len(data_xy)} placed cells: smoothing not cross-validated, set to {s:g}")
        return np.zeros(0), np.zeros(0), s
    grid = np.asarray(SMOOTHING_GRID)
    err = _cv_smoothing(anchor_xy, anchor_c, data_xy, data_c, grid, anchor_smoothing, cv_folds, seed)
    return grid, err, float(grid[np.flatnonzero(err <= 1.1 * err.min())].max())


# --------------------------------------------------------------------------- the disk
class ControlDisk:
    """The 2-D control disk and its mapping CM2 to the human appearance space.

    Build it with :meth:`from_estimate`; apply it with ``disk(xy)`` (or call it).
    All attributes are plain arrays so that :mod:`model._bundle` stores them.

    Attributes
    ----------
    params : (N, n_c) ndarray
        The database the disk was built from.
    neutral : (n_c,) ndarray
        The neutral appearance (the disk's centre).
    neutral_index : int
        Its row in ``params`` (-1 when given as a vector).
    hull_indices : (H,) ndarray of int
        Rows on the convex hull of the first ``k`` dimensions.
    hull_labels : (H,) ndarray of int
        Direction of each hull sample (its nearest direction).
    modes : (K, direction_dims) ndarray
        Mean-shift modes (unit vectors) of the hull directions.
    extreme_indices : (K,) ndarray of int
        The representative (extreme) hull sample of each direction.
    directions : (K, n_c) ndarray
        Unit vectors from neutral to each extreme.
    extents : (K,) ndarray
        Distance from neutral to each extreme (radius 1 on the disk).
    support : (K,) ndarray of int
        Database samples whose nearest direction is this one and that reach
        at least half its extent along it.
    angle_matrix : (K, K) ndarray
        Angles (radians) between the directions, measured in the first
        ``direction_dims`` dimensions.
    tour : (K,) ndarray of int
        Optimal TSP tour over the directions (the order around the circle).
    angles : (K,) ndarray
        Angle (radians, counter-clockwise from +x) of each direction on the disk.
    key_indices : (n_key,) ndarray of int
        The key expressions (A-database), neutral first.
    """

    def __init__(self, **arrays):
        self._set(arrays)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_estimate(cls, params, *, neutral=None, k: int = 8, direction_dims=None, bandwidth=None,
                      bandwidth_scales=(1.0,), n_key: int = 27,
                      radii=(0.25, 0.5, 0.75, 1.0), place_samples: bool = True, smoothing=None,
                      anchor_smoothing: float = 0.1, max_directions: int = 30, min_support: int | None = None,
                      min_angle: float = 0.1, min_extent: float = 0.4, mixture_tol: float = 0.0,
                      max_residual: float = 0.6, n_rings: int = 10,
                      cv_folds: int = 5, hull_tol: float = 1e-9, tsp_method: str = "auto", seed: int = 0):
        """Build the control disk from the appearance parameters of a database.

        Parameters
        ----------
        params : (N, n_c) array_like
            Appearance parameters, one row per sample, dimensions ordered by
            decreasing variance (the appearance model's ``params``).
        neutral : int or (n_c,) array_like, optional
            Row of the neutral sample, or the neutral appearance itself; by
            default :func:`estimate_neutral` (the densest sample).
        k : int, optional
            Leading dimensions used for the hull (8, as in the paper).
        direction_dims : int, optional
            Leading dimensions in which the directions are found and their
            angles measured; default ``k``, the hull's. (The paper measures
            angles in all ``n_c`` dimensions; the trailing, low-variance ones
            are mostly noise, which pulls every angle towards 90 degrees and
            blurs the mean-shift, so by default they are left out. The extremes,
            extents and mappings always use all dimensions.)
        bandwidth : float, optional
            Mean-shift bandwidth (radians); by default the mean-shift's own data
            rule (:func:`model._meanshift.default_bandwidth`: the median angle
            from each hull direction to its ``ceil(sqrt(H))``-th nearest
            neighbour), capped at :data:`MAX_DEFAULT_BANDWIDTH`.
        bandwidth_scales : sequence of float, optional
            The mean-shift runs at ``bandwidth`` times each factor and the modes
            are pooled (a direction found at any scale counts; duplicates are
            merged). Default: one scale.
        n_key : int, optional
            Number of key expressions (A-database), neutral included.
        radii : sequence of float, optional
            Radii at which every direction anchors the TPS.
        place_samples : bool, optional
            Also fit CM2 on the database samples placed in the disk.
        smoothing : float, optional
            TPS smoothing of the placed samples; by default chosen by
            ``cv_folds``-fold cross-validation over :data:`SMOOTHING_GRID`:
            the largest smoothing whose held-out error is within 10% of the
            smallest (the paper trades a little accuracy for smoothness).
        anchor_smoothing : float, optional
            The anchors' smoothing, as a fraction of the samples'.
        max_directions, min_support, min_angle, min_extent : optional
            At most this many directions (the most populated); fewer
            supporting samples than ``min_support`` (default: 2% of the
            samples, at least 3) drops a direction; modes
            closer than ``min_angle`` radians are merged; a (supported)
            direction whose extreme is closer to neutral than ``min_extent``
            times the median extreme distance of the supported directions is
            variation around neutral (noise, lighting, small head motion) and
            is dropped.
        mixture_tol : float, optional
            A direction whose extreme is, to this relative residual, a
            non-negative mix ``alpha V_a + beta V_b`` of two other extremes with
            ``alpha + beta <= 1.1`` (inside the triangle neutral-a-b: not extreme)
            and that is less populated than both is *transitional*: it is dropped,
            the disk reaches it between ``a`` and ``b``. 0 (default) keeps every
            direction: on the sample actor, whose strong two-expression mixtures
            are hull extremes, the rule (e.g. 0.25) drops pure expressions that
            lie inside the triangle of two of their mixtures.
        max_residual : float, optional
            A sample is placed only when its sector explains it to this
            relative residual.
        n_rings : int, optional
            Rings of the polar cells in which placed samples are averaged.
        cv_folds : int, optional
            Folds of the smoothing cross-validation.
        hull_tol : float, optional
            Tolerance of :func:`model._hull.extreme_points`.
        tsp_method : str, optional
            Passed to :func:`model._tsp.solve_tsp`.
        seed : int, optional
            Seed of the random parts (density subset, CV folds).

        Returns
        -------
        disk : ControlDisk
        """
        timings: dict[str, float] = {}
        notes: list[str] = []
        X, k, radii = _build_inputs(params, k=k, n_key=n_key, radii=radii, notes=notes)
        with _timed(timings, "neutral_s"):
            neutral_index, c0 = _neutral_sample(X, neutral, k=k, seed=seed, notes=notes)
        with _timed(timings, "hull_s"):
            hull, rank = _hull_samples(X, k=k, neutral_index=neutral_index, hull_tol=hull_tol, notes=notes)
        with _timed(timings, "directions_s"):
            found = _dominant_directions(X, c0, hull, k=k, direction_dims=direction_dims, bandwidth=bandwidth,
                                         bandwidth_scales=bandwidth_scales, min_support=min_support,
                                         min_angle=min_angle, min_extent=min_extent, mixture_tol=mixture_tol,
                                         max_directions=max_directions, notes=notes)
        with _timed(timings, "tsp_s"):
            A, tsp, tour, angles = _embed_directions(found.directions_d, tsp_method=tsp_method)
        with _timed(timings, "key_expressions_s"):
            key_neutral = neutral_index if neutral_index >= 0 else int(np.argmin(found.norms))
            key = select_key_expressions(X, key_neutral, found.hull,
                                         required=found.extreme_indices[np.argsort(-found.support)], n_key=n_key)
        disk = cls(params=X, neutral=c0, neutral_index=neutral_index, k=k, hull_rank=rank, hull_indices=found.hull,
                   hull_labels=found.hull_labels, modes=found.modes, extreme_indices=found.extreme_indices,
                   directions=found.directions, extents=found.extents, support=found.support, angle_matrix=A,
                   tour=tour, tour_cost=float(tsp.cost), tour_lower_bound=float(tsp.lower_bound),
                   tour_gap=float(tsp.gap), tour_method=str(tsp.method), tour_proven_optimal=bool(tsp.proven_optimal),
                   angles=angles, key_indices=key, bandwidth=found.bandwidth, direction_dims=found.dims, radii=radii,
                   anchor_smoothing=float(anchor_smoothing), cm2_points=np.zeros((0, 2)),
                   cm2_values=np.zeros((0, X.shape[1])), cm2_smoothing=np.zeros(0), cm2_n_anchors=0,
                   cv_smoothing=np.zeros(0), cv_error=np.zeros(0), smoothing=np.nan, placed_fraction=0.0,
                   notes=notes, timings=timings)
        with _timed(timings, "cm2_s"):
            disk._fit_cm2(found.offsets, place_samples=place_samples, max_residual=max_residual, n_rings=n_rings,
                          smoothing=smoothing, anchor_smoothing=anchor_smoothing, cv_folds=cv_folds, seed=seed)
        return disk

    # ------------------------------------------------------------------ state
    _ARRAYS = {
        # name: (dtype kind, ndim)
        "params": ("f", 2), "neutral": ("f", 1), "hull_indices": ("i", 1), "hull_labels": ("i", 1),
        "modes": ("f", 2), "extreme_indices": ("i", 1), "directions": ("f", 2), "extents": ("f", 1),
        "support": ("i", 1), "angle_matrix": ("f", 2), "tour": ("i", 1), "angles": ("f", 1),
        "key_indices": ("i", 1), "radii": ("f", 1), "cm2_points": ("f", 2), "cm2_values": ("f", 2),
        "cm2_smoothing": ("f", 1), "cv_smoothing": ("f", 1), "cv_error": ("f", 1),
    }
    _SCALARS = ("neutral_index", "k", "direction_dims", "hull_rank", "tour_cost", "tour_lower_bound", "tour_gap", "tour_method",
                "tour_proven_optimal", "bandwidth", "anchor_smoothing", "cm2_n_anchors", "smoothing",
                "placed_fraction")

    def _set(self, d):
        for key, v in d.items():
            setattr(self, key, v)
        self._cm2 = None

    def to_arrays(self) -> tuple[dict, dict]:
        """The disk as ``(arrays, attributes)``: numeric arrays and JSON-able scalars/lists."""
        arrays = {k: np.asarray(getattr(self, k)) for k in self._ARRAYS}
        attrs = {k: getattr(self, k) for k in self._SCALARS}
        attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in attrs.items()}
        attrs["notes"] = list(self.notes)
        attrs["timings"] = {k: float(v) for k, v in self.timings.items()}
        return arrays, attrs

    @classmethod
    def from_arrays(cls, arrays: dict, attrs: dict, *, source: str = "disk") -> "ControlDisk":
        """Rebuild a disk from :meth:`to_arrays` output, validating every array (``ValueError`` naming it)."""
        d = _typed_arrays(arrays, cls._ARRAYS, source)
        for name in cls._SCALARS:
            if name not in attrs:
                raise ValueError(f"{source}: missing attribute {name!r}")
            d[name] = attrs[name]
        n, n_c = d["params"].shape
        K = len(d["directions"])
        checks = _consistent(d, n, K)
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"{source}: array {name!r} is inconsistent (shape {d[name].shape}, "
                                 f"{n} samples, {n_c} dims, {K} directions)")
        d["neutral_index"] = int(d["neutral_index"])
        d["k"] = int(d["k"])
        d["direction_dims"] = int(d["direction_dims"])
        d["hull_rank"] = int(d["hull_rank"])
        d["cm2_n_anchors"] = int(d["cm2_n_anchors"])
        d["tour_proven_optimal"] = bool(d["tour_proven_optimal"])
        d["notes"] = list(attrs.get("notes", []))
        d["timings"] = dict(attrs.get("timings", {}))
        return cls(**d)

    # ------------------------------------------------------------------ figures
    @property
    def n_directions(self) -> int:
        """Number of dominant directions."""
        return len(self.tour)

    @property
    def n_params(self) -> int:
        """Dimension of the appearance space."""
        return self.params.shape[1]

    @property
    def extremes(self) -> np.ndarray:
        """(K, n_c) appearance at each direction's extreme (radius 1)."""
        return self.neutral + self.extents[:, None] * self.directions

    @property
    def direction_xy(self) -> np.ndarray:
        """(K, 2) unit disk points of the directions."""
        return np.stack([np.cos(self.angles), np.sin(self.angles)], axis=1)

    # ------------------------------------------------------------------ mappings
    @property
    def cm2(self) -> _TPS:
        if self._cm2 is None:
            self._cm2 = _TPS(self.cm2_points, self.cm2_values, self.cm2_smoothing)
        return self._cm2

    def disk(self, xy) -> np.ndarray:
        """CM2: disk points to human appearance parameters.

        Parameters
        ----------
        xy : (M, 2) or (2,) array_like
            Points of the unit disk (outside points are projected on the rim).

        Returns
        -------
        c : (M, n_c) or (n_c,) ndarray
        """
        pts, single = _as_xy(xy)
        c = self.cm2(_clip_to_disk(pts))
        return c[0] if single else c

    __call__ = disk

    def piecewise_linear(self, xy) -> np.ndarray:
        """The baseline mapping: linear in polar coordinates between the two directions of a sector.

        ``c = neutral + r * ((1 - t) * V_a + t * V_b)`` with ``V`` the extremes'
        offsets, ``r`` the radius and ``t`` the angular position inside the
        sector ``(a, b)``. It passes exactly through the anchors.

        Parameters
        ----------
        xy : (M, 2) or (2,) array_like

        Returns
        -------
        c : (M, n_c) or (n_c,) ndarray
        """
        pts, single = _as_xy(xy)
        pts = _clip_to_disk(pts)
        r = np.linalg.norm(pts, axis=1)
        phi = np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2 * np.pi)
        order, starts, widths = self._sectors()
        rel = np.mod(phi[:, None] - starts[None], 2 * np.pi)
        s = np.argmin(np.where(rel < widths[None] + 1e-12, rel, np.inf), axis=1)
        t = np.clip(rel[np.arange(len(pts)), s] / widths[s], 0, 1)
        Vx = self.extents[:, None] * self.directions
        a, b = order[s], order[(s + 1) % len(order)]
        c = self.neutral + r[:, None] * ((1 - t)[:, None] * Vx[a] + t[:, None] * Vx[b])
        return c[0] if single else c

    def locate(self, params) -> tuple[np.ndarray, np.ndarray]:
        """Place appearance vectors in the disk (the inverse of :meth:`piecewise_linear`).

        Each vector's offset from neutral is written as ``alpha * V_a + beta * V_b``
        (``alpha, beta >= 0``) for the two directions ``a, b`` of each sector; the
        sector with the least residual wins; radius ``alpha + beta`` (clipped to
        1), angle ``phi_a + beta / (alpha + beta) * width``.

        Parameters
        ----------
        params : (M, n_c) array_like

        Returns
        -------
        xy : (M, 2) ndarray
        relative_residual : (M,) ndarray
            Residual norm over the offset's norm (0 when exactly in a sector).
        """
        C = _as_params(params)
        if C.shape[1] != self.n_params:
            raise ValueError(f"params: expected {self.n_params} appearance dimensions, got {C.shape[1]}")
        V = C - self.neutral
        xy, res, _ = self._locate(V)
        return xy, res

    def _sectors(self):
        order = np.argsort(np.mod(self.angles, 2 * np.pi))
        starts = np.mod(self.angles[order], 2 * np.pi)
        widths = np.mod(np.roll(starts, -1) - starts, 2 * np.pi)
        widths[widths == 0] = 2 * np.pi if len(order) == 1 else 1e-12
        return order, starts, widths

    def _locate(self, V):
        order, starts, widths = self._sectors()
        Vx = self.extents[:, None] * self.directions
        K = len(order)
        M = len(V)
        norms = np.linalg.norm(V, axis=1)
        best = np.full(M, np.inf)
        alpha = np.zeros(M)
        beta = np.zeros(M)
        sec = np.zeros(M, dtype=np.int64)
        for s in range(K):
            a, b = Vx[order[s]], Vx[order[(s + 1) % K]]
            al, be, rr = _nnls2(V, a, b)
            better = rr < best
            best[better], alpha[better], beta[better], sec[better] = rr[better], al[better], be[better], s
        tot = alpha + beta
        t = np.where(tot > 0, beta / np.maximum(tot, 1e-300), 0.0)
        phi = starts[sec] + t * widths[sec]
        r = np.minimum(tot, 1.0)
        xy = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
        rel = np.sqrt(np.maximum(best, 0)) / np.maximum(norms, 1e-300)
        rel[norms == 0] = 0.0
        return xy, rel, tot

    def _anchors(self, c0, ext_vec):
        xy = [np.zeros((1, 2))]
        vals = [c0[None]]
        for ang, v in zip(self.angles, ext_vec):
            u = np.array([np.cos(ang), np.sin(ang)])
            xy.append(self.radii[:, None] * u[None])
            vals.append(c0[None] + self.radii[:, None] * v[None])
        return np.concatenate(xy), np.concatenate(vals)

    def _fit_cm2(self, ext_vec, *, place_samples, max_residual, n_rings, smoothing, anchor_smoothing, cv_folds,
                 seed) -> None:
        """Stage 6: fit CM2 on the anchors and the placed cells of :attr:`params` and store it.

        Parameters
        ----------
        ext_vec : (K, n_c) ndarray
            The directions' extremes minus neutral.
        place_samples, max_residual, n_rings, smoothing, anchor_smoothing, cv_folds, seed
            As :meth:`from_estimate`'s.
        """
        X = self.params
        anchor_xy, anchor_c = self._anchors(self.neutral, ext_vec)
        if place_samples:
            data_xy, data_c, placed = self._placed_cells(X, max_residual=max_residual, n_rings=n_rings)
        else:
            data_xy, data_c, placed = np.zeros((0, 2)), np.zeros((0, X.shape[1])), 0.0
        grid, err, s = _cm2_smoothing(anchor_xy, anchor_c, data_xy, data_c, smoothing=smoothing,
                                      place_samples=place_samples, anchor_smoothing=anchor_smoothing,
                                      cv_folds=cv_folds, seed=seed, notes=self.notes)
        tps = _fit_tps(anchor_xy, anchor_c, data_xy, data_c, s, anchor_smoothing)
        self._set(dict(cm2_points=tps.points, cm2_values=tps.values, cm2_smoothing=tps.smoothing,
                       cm2_n_anchors=len(anchor_xy), cv_smoothing=grid, cv_error=err, smoothing=s,
                       placed_fraction=float(placed)))
        self._cm2 = tps

    def _placed_cells(self, X, *, max_residual, n_rings):
        V = X - self.neutral
        xy, rel, tot = self._locate(V)
        ok = (rel <= max_residual) & (tot <= 1.05)
        placed = float(ok.mean())
        if not ok.any():
            return np.zeros((0, 2)), np.zeros((0, X.shape[1])), placed
        p, c = xy[ok], X[ok]
        r = np.linalg.norm(p, axis=1)
        ring = np.minimum((r * n_rings).astype(np.int64), n_rings - 1)
        nseg = np.maximum(6, np.round(2 * np.pi * (ring + 0.5)).astype(np.int64))
        nseg[ring == 0] = 1
        phi = np.mod(np.arctan2(p[:, 1], p[:, 0]), 2 * np.pi)
        seg = np.minimum((phi / (2 * np.pi) * nseg).astype(np.int64), nseg - 1)
        cell = ring * 10_000 + seg
        _, inv, counts = np.unique(cell, return_inverse=True, return_counts=True)
        min_count = 2 if len(p) >= 500 else 1
        sums_xy = np.zeros((len(counts), 2))
        sums_c = np.zeros((len(counts), X.shape[1]))
        np.add.at(sums_xy, inv, p)
        np.add.at(sums_c, inv, c)
        good = counts >= min_count
        return sums_xy[good] / counts[good, None], sums_c[good] / counts[good, None], placed

    def residuals(self) -> dict:
        """Residuals of CM2 at its training points, relative to the mean extent.

        Returns
        -------
        figures : dict
            ``anchors_median``, ``anchors_max``, ``samples_median``, ``samples_max``
            (norm of ``disk(xy_i) - c_i`` over the mean extent), ``rms_anchor``.
        """
        pred = self.cm2(self.cm2_points)
        err = np.linalg.norm(pred - self.cm2_values, axis=1) / float(self.extents.mean())
        na = self.cm2_n_anchors
        out = {"anchors_median": float(np.median(err[:na])), "anchors_max": float(err[:na].max()),
               "n_anchors": int(na), "n_sample_cells": int(len(err) - na)}
        if len(err) > na:
            out["samples_median"] = float(np.median(err[na:]))
            out["samples_max"] = float(err[na:].max())
        # the database samples through locate -> disk
        return out

    def continuity(self, *, n: int = 720, radii=(0.25, 0.5, 0.75, 1.0), n_rays: int = 0) -> dict:
        """Frame-to-frame change of CM2 and of :meth:`piecewise_linear` along circles and radii.

        Parameters
        ----------
        n : int, optional
            Steps per circle (and per radius, n // 4).
        radii : sequence of float, optional
            Circles walked.
        n_rays : int, optional
            Radii walked: one through every direction and one through every
            sector's middle when 0.

        Returns
        -------
        figures : dict
            For ``"tps"`` and ``"piecewise_linear"``: ``circle_max_step`` and
            ``radius_max_step`` (largest step over the mean extent, scaled by
            the number of steps per unit length, so 1 is the step of a uniform
            sweep of one extent per unit), ``circle_step_ratio`` (largest over
            median step: 1 for an even sweep) and ``circle_kink`` (largest
            second difference over the median step: large where the mapping
            bends sharply).
        """
        ext = float(self.extents.mean())
        theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
        circles = [np.stack([r * np.cos(theta), r * np.sin(theta)], 1) for r in radii]
        if n_rays:
            ray_angles = np.linspace(0, 2 * np.pi, n_rays, endpoint=False)
        else:
            order, starts, widths = self._sectors()
            ray_angles = np.concatenate([starts, starts + widths / 2])
        m = max(n // 4, 8)
        s = np.linspace(0, 1, m + 1)
        rays = [np.stack([s * np.cos(a), s * np.sin(a)], 1) for a in ray_angles]
        out = {}
        for name, f in (("tps", self.disk), ("piecewise_linear", self.piecewise_linear)):
            cmax = cratio = ckink = 0.0
            for pts, r in zip(circles, radii):
                c = f(pts)
                d = np.diff(np.concatenate([c, c[:1]]), axis=0)
                step = np.linalg.norm(d, axis=1)
                d2 = np.linalg.norm(np.diff(np.concatenate([d, d[:1]]), axis=0), axis=1)
                med = max(float(np.median(step)), 1e-300)
                cmax = max(cmax, float(step.max()) * n / (2 * np.pi * r) / ext)
                cratio = max(cratio, float(step.max()) / med)
                ckink = max(ckink, float(d2.max()) / med)
            rmax = 0.0
            rkink = 0.0
            for pts in rays:
                c = f(pts)
                step = np.linalg.norm(np.diff(c, axis=0), axis=1)
                rmax = max(rmax, float(step.max()) * m / ext)
                d2 = np.linalg.norm(np.diff(c, 2, axis=0), axis=1)
                rkink = max(rkink, float(d2.max()) / max(float(np.median(step)), 1e-300))
            out[name] = {"circle_max_step": cmax, "circle_step_ratio": cratio, "circle_kink": ckink,
                         "radius_max_step": rmax, "radius_kink": rkink}
        return out

    # ------------------------------------------------------------------ CM1
    def avatar_mapping(self, avatar_key_params, *, smoothing=None) -> "AvatarMapping":
        """CM1: a mapping from the disk to an avatar's appearance space.

        Parameters
        ----------
        avatar_key_params : (n_key, n_a) array_like
            The avatar's appearance parameters of the key expressions, in the
            order of :attr:`key_indices` (neutral first, then the directions'
            extremes, then the other key expressions).
        smoothing : float, optional
            TPS smoothing of the key expressions placed in the disk (>= 0, as
            :meth:`from_estimate` takes it); by default the CM2 smoothing.

        Returns
        -------
        mapping : AvatarMapping
            Anchored like CM2: the centre maps to the avatar's neutral, each
            direction at every radius to the avatar's neutral plus that radius
            times the avatar's version of the extreme; the other key
            expressions are placed in the disk where the human ones lie.
        """
        A = _as_params(avatar_key_params, "avatar_key_params")
        if len(A) != len(self.key_indices):
            raise ValueError(f"avatar_key_params: expected one row per key expression ({len(self.key_indices)}), "
                             f"got {len(A)}")
        key = list(self.key_indices)
        missing = [int(e) for e in self.extreme_indices if int(e) not in key]
        if missing:
            raise ValueError(f"avatar_key_params: the key expressions miss the extremes {missing}; "
                             "CM1 needs every direction's extreme in the A-database")
        a0 = A[0]
        ext_vec = np.stack([A[key.index(int(e))] - a0 for e in self.extreme_indices])
        anchor_xy, anchor_a = self._anchors(a0, ext_vec)
        others = [i for i, idx in enumerate(key) if i > 0 and int(idx) not in set(int(e) for e in self.extreme_indices)]
        if others:
            xy, rel = self.locate(self.params[self.key_indices[others]])
            data_xy, data_a = xy, A[others]
        else:
            data_xy, data_a = np.zeros((0, 2)), np.zeros((0, A.shape[1]))
        s = float(self.smoothing) if smoothing is None else _checked_smoothing(smoothing)
        tps = _fit_tps(anchor_xy, anchor_a, data_xy, data_a, s, self.anchor_smoothing)
        return AvatarMapping(tps.points, tps.values, tps.smoothing)

    # ------------------------------------------------------------------ synthesis
    def synthesize(self, model, xy, *, size=None) -> list[np.ndarray]:
        """Faces at disk points: ``model.render(disk(xy_i))``.

        Parameters
        ----------
        model : AppearanceModel
            The appearance model whose parameters the disk maps to.
        xy : (M, 2) or (2,) array_like
        size : (h, w), optional
            Output size passed to ``model.render``.

        Returns
        -------
        images : list of uint8 ndarray
        """
        pts, _ = _as_xy(xy)
        C = self.disk(pts)
        kw = {} if size is None else {"size": check_image_size(size)}
        return [np.asarray(model.render(c, **kw)) for c in C]

    def animate(self, model, waypoints, path, *, fps: float = 25.0, frames_per_segment: int = 25,
                size=None) -> Path:
        """Render the path through ``waypoints`` and write it to ``path`` (mp4 or gif).

        Parameters
        ----------
        model : AppearanceModel
        waypoints : (P, 2) array_like
        path : str or Path
        fps : float, optional
        frames_per_segment : int, optional
        size : (h, w), optional

        Returns
        -------
        path : Path
        """
        animation_output(path, fps)
        xy = disk_path(waypoints, frames_per_segment=frames_per_segment)
        return write_animation(self.synthesize(model, xy, size=size), path, fps=fps)


class AvatarMapping:
    """CM1: the disk -> an avatar's appearance space (a thin-plate spline kept as its training data)."""

    def __init__(self, points, values, smoothing):
        self._tps = _TPS(points, values, smoothing)

    @property
    def points(self):
        return self._tps.points

    @property
    def values(self):
        return self._tps.values

    @property
    def smoothing(self):
        return self._tps.smoothing

    def __call__(self, xy) -> np.ndarray:
        """Avatar appearance parameters at disk points ``xy`` ((M, 2) or (2,))."""
        pts, single = _as_xy(xy)
        c = self._tps(_clip_to_disk(pts))
        return c[0] if single else c


# --------------------------------------------------------------------------- helpers
def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def _in_range(idx, n):
    return idx.size == 0 or (idx.min() >= 0 and idx.max() < n)


def _population(dirs, V, norms, scale, extents=None):
    """Samples whose nearest direction is each of ``dirs`` (unit rows).

    Only samples farther than ``0.15 * scale`` from neutral count; with
    ``extents``, only those reaching at least half the direction's extent along
    it (a real direction is populated at every intensity, a noise one only
    near neutral).
    """
    moving = norms > 0.15 * scale
    if len(dirs) == 0 or not moving.any():
        return np.zeros(len(dirs), dtype=np.int64)
    Vm = V[moving]
    cos = (Vm / norms[moving, None]) @ dirs.T
    a = np.argmax(cos, axis=1)
    if extents is not None:
        proj = np.einsum("ij,ij->i", Vm, dirs[a])
        keep = proj >= 0.5 * np.asarray(extents)[a]
        a = a[keep]
    return np.bincount(a, minlength=len(dirs)).astype(np.int64)


def _select_directions(modes, V, norms, hull, U, *, scale, min_angle, min_support, max_directions, min_extent,
                       mixture_tol, cone_angle, notes):
    """Merge near-duplicate modes, pick each mode's extreme, drop weak ones; returns (modes, extreme rows)."""
    modes, ext, pop = _merge_duplicates(modes, V, norms, hull, U, scale=scale, min_angle=min_angle,
                                        cone_angle=cone_angle, notes=notes)
    modes, ext = _drop_weak(modes, ext, pop, V, norms, scale=scale, min_support=min_support, min_extent=min_extent,
                            mixture_tol=mixture_tol, notes=notes)
    pop = _extreme_population(ext, V, norms, scale)
    order = np.argsort(-pop, kind="stable")
    if len(order) > max_directions:
        notes.append(f"{len(order) - max_directions} least-populated direction(s) dropped (max_directions)")
    keep = np.sort(order[:max_directions])
    return modes[keep], ext[keep]


def _extreme_population(ext, V, norms, scale):
    """:func:`_population` of the directions to the extreme rows ``ext``, counted up to half their extent."""
    return _population(V[ext] / norms[ext, None], V, norms, scale, norms[ext])


def _distinct(units, pop, min_angle) -> np.ndarray:
    """Sorted indices of the unit rows kept greedily, most populated first, each ``min_angle`` from those kept."""
    kept = []
    for i in np.argsort(-pop, kind="stable"):
        if all(math.acos(min(1.0, float(units[i] @ units[j]))) >= min_angle for j in kept):
            kept.append(i)
    return np.sort(kept)


def _merge_duplicates(modes, V, norms, hull, U, *, scale, min_angle, cone_angle, notes):
    """Merge modes closer than ``min_angle``, give each its extreme, merge those sharing or near an extreme.

    Returns
    -------
    modes : (K, dims) ndarray
    extremes : (K,) ndarray of int
    support : (K,) ndarray of int
        Each one's population among the directions before the last merge.
    """
    keep = _distinct(modes, _population(modes, V, norms, scale), min_angle)
    if len(keep) < len(modes):
        notes.append(f"{len(modes) - len(keep)} near-duplicate mode(s) merged (closer than {min_angle} rad)")
    modes = modes[keep]
    ext = _mode_extremes(modes, V, hull, U, cone_angle=cone_angle)
    _, first = np.unique(ext, return_index=True)
    keep = np.sort(first)
    if len(keep) < len(ext):
        notes.append(f"{len(ext) - len(keep)} mode(s) shared an extreme with another; merged")
    modes, ext = modes[keep], ext[keep]
    pop = _extreme_population(ext, V, norms, scale)
    keep = _distinct(V[ext] / norms[ext, None], pop, min_angle)
    if len(keep) < len(ext):
        notes.append(f"{len(ext) - len(keep)} duplicate direction(s) merged (extremes closer than {min_angle} rad)")
    return modes[keep], ext[keep], pop[keep]


def _mode_extremes(modes, V, hull, U, *, cone_angle) -> np.ndarray:
    """(K,) the most intense hull sample on each mode's axis (within ``cone_angle`` of it).

    So that a wide mode is not represented by an off-axis mixture; the nearest hull direction when none is that close.
    """
    cos = U @ modes.T
    ext = np.empty(len(modes), dtype=np.int64)
    for j, m in enumerate(modes):
        cone = np.flatnonzero(cos[:, j] >= math.cos(cone_angle))
        if len(cone) == 0:
            cone = np.array([int(np.argmax(cos[:, j]))])
        ext[j] = hull[cone[int(np.argmax(V[hull[cone]] @ m))]]
    return ext


def _drop_weak(modes, ext, pop, V, norms, *, scale, min_support, min_extent, mixture_tol, notes):
    """Drop directions with fewer than ``min_support`` in ``pop``, too short, or (``mixture_tol > 0``) transitional."""
    weak = pop < min_support
    if weak.any():
        notes.append(f"{int(weak.sum())} direction(s) with fewer than {min_support} supporting samples dropped")
    modes, ext = modes[~weak], ext[~weak]
    extents = norms[ext]
    strong = extents >= min_extent * float(np.median(extents)) if len(ext) else np.zeros(0, bool)
    if (~strong).any():
        notes.append(f"{int((~strong).sum())} direction(s) shorter than {min_extent} x the median extent dropped "
                     "(variation around neutral: noise, lighting, small head motion)")
    modes, ext = modes[strong], ext[strong]
    if mixture_tol > 0 and len(ext) > 3:
        keep = _drop_transitional(V[ext], _extreme_population(ext, V, norms, scale), mixture_tol)
        if len(keep) < len(ext):
            notes.append(f"{len(ext) - len(keep)} transitional direction(s) dropped (their extreme lies inside the "
                         "triangle of neutral and two other extremes: a mix reached between them)")
        modes, ext = modes[keep], ext[keep]
    return modes, ext


def _drop_transitional(E, pop, tol):
    """Indices of the extremes ``E`` (K, n) to keep: drop, least populated first, mixes of two others."""
    alive = list(range(len(E)))
    for j in sorted(range(len(E)), key=lambda i: pop[i]):
        if len(alive) <= 3:
            break
        others = [i for i in alive if i != j]
        v = E[j][None]
        nv = float(np.linalg.norm(E[j]))
        for ia, a in enumerate(others):
            hit = False
            for b in others[ia + 1:]:
                al, be, rr = _nnls2(v, E[a], E[b])
                if (np.sqrt(rr[0]) <= tol * nv and al[0] + be[0] <= 1.1 and pop[j] < min(pop[a], pop[b])):
                    hit = True
                    break
            if hit:
                alive.remove(j)
                break
    return np.array(sorted(alive), dtype=np.int64)


def _normalise_angles(angles, tour):
    """Rotate so that the tour's first direction sits at angle 0 and the tour runs counter-clockwise."""
    a = np.mod(angles - angles[tour[0]], 2 * np.pi)
    if len(tour) >= 3 and not (np.diff(a[tour]) > -1e-12).all():
        a = np.mod(-a, 2 * np.pi)
    return a


def _nnls2(V, a, b):
    """min ||v - alpha a - beta b|| with alpha, beta >= 0, for every row v of V."""
    aa, bb, ab = a @ a, b @ b, a @ b
    va, vb = V @ a, V @ b
    vv = np.einsum("ij,ij->i", V, V)
    det = aa * bb - ab * ab
    out_a = np.zeros(len(V))
    out_b = np.zeros(len(V))
    res = vv.copy()
    if det > 1e-12 * aa * bb:
        al = (bb * va - ab * vb) / det
        be = (aa * vb - ab * va) / det
        ok = (al >= 0) & (be >= 0)
        r = vv - 2 * al * va - 2 * be * vb + al * al * aa + be * be * bb + 2 * al * be * ab
        out_a[ok], out_b[ok], res[ok] = al[ok], be[ok], r[ok]
    else:
        ok = np.zeros(len(V), dtype=bool)
    # on the boundary: one direction only
    al1 = np.maximum(va / aa, 0)
    r1 = vv - al1 * al1 * aa
    be1 = np.maximum(vb / bb, 0)
    r2 = vv - be1 * be1 * bb
    use1 = ~ok & (r1 <= r2)
    use2 = ~ok & ~use1
    out_a[use1], res[use1] = al1[use1], r1[use1]
    out_b[use2], res[use2] = be1[use2], r2[use2]
    return out_a, out_b, np.maximum(res, 0)


def _cv_smoothing(anchor_xy, anchor_c, data_xy, data_c, grid, anchor_factor, folds, seed):
    rng = np.random.default_rng(seed)
    fold = rng.permutation(len(data_xy)) % folds
    err = np.zeros(len(grid))
    for gi, s in enumerate(grid):
        tot = 0.0
        for f in range(folds):
            tr, te = fold != f, fold == f
            try:
                tps = _fit_tps(anchor_xy, anchor_c, data_xy[tr], data_c[tr], s, anchor_factor)
            except np.linalg.LinAlgError:
                tot = np.inf
                break
            tot += float(((tps(data_xy[te]) - data_c[te]) ** 2).sum())
        err[gi] = tot / len(data_xy)
    return err


def _typed_arrays(arrays: dict, specs: dict, source: str) -> dict:
    """Each array of ``specs`` (``{name: (kind "i" or "f", ndim)}``) taken from ``arrays`` as int64 or float64,
    checked to be there, of its kind and number of dimensions, and finite (floats but ``cv_error``)."""
    d = {}
    for name, (kind, ndim) in specs.items():
        if name not in arrays:
            raise ValueError(f"{source}: missing array {name!r}")
        a = np.asarray(arrays[name])
        kind_ok = a.dtype.kind in ("i", "u") if kind == "i" else a.dtype.kind == "f"
        if a.ndim != ndim or not (kind_ok or a.size == 0):
            raise ValueError(f"{source}: array {name!r} has dtype {a.dtype} and {a.ndim} dims, "
                             f"expected {'integer' if kind == 'i' else 'float'} with {ndim}")
        if kind == "f" and not np.isfinite(a).all() and name != "cv_error":
            raise ValueError(f"{source}: array {name!r} has non-finite values")
        d[name] = a.astype(np.int64) if kind == "i" else a.astype(np.float64)
    return d


def _consistent(d: dict, n: int, K: int) -> dict:
    """``{name: bool}``: whether each of a disk's arrays ``d`` fits the others (``n`` samples, ``K`` directions)."""
    n_c = d["params"].shape[1]
    return {
        "neutral": d["neutral"].shape == (n_c,),
        "directions": d["directions"].shape == (K, n_c) and K >= 3,
        "modes": d["modes"].shape == (K, int(d["direction_dims"])),
        "extents": d["extents"].shape == (K,) and (d["extents"] > 0).all(),
        "extreme_indices": d["extreme_indices"].shape == (K,) and _in_range(d["extreme_indices"], n),
        "support": d["support"].shape == (K,),
        "angle_matrix": d["angle_matrix"].shape == (K, K),
        "angles": d["angles"].shape == (K,),
        "tour": np.array_equal(np.sort(d["tour"]), np.arange(K)),
        "hull_indices": _in_range(d["hull_indices"], n),
        "hull_labels": d["hull_labels"].shape == d["hull_indices"].shape and _in_range(d["hull_labels"], K),
        "key_indices": _in_range(d["key_indices"], n),
        "cm2_points": d["cm2_points"].shape[1:] == (2,) and len(d["cm2_points"]) >= 3,
        "cm2_values": d["cm2_values"].shape == (len(d["cm2_points"]), n_c),
        "cm2_smoothing": d["cm2_smoothing"].shape == (len(d["cm2_points"]),),
        "cv_error": d["cv_error"].shape == d["cv_smoothing"].shape,
    }

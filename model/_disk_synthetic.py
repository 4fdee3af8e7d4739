"""A planted appearance space for tests and benchmarks of the control disk.

A neutral point, ``K`` expression directions, samples along each direction at
varying intensities, mixtures of neighbouring directions, and noise, rotated
to principal axes like an appearance model's parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PlantedSpace", "planted_space"]


@dataclass
class PlantedSpace:
    """Output of :func:`planted_space`.

    Attributes
    ----------
    params : (N, D) ndarray
        Samples in principal-axis coordinates (decreasing variance).
    activations : (N, K) ndarray
        Intensity of each planted direction in each sample.
    directions : (K, D) ndarray
        Planted unit directions in the same coordinates.
    extremes : (K, D) ndarray
        Planted extremes (neutral + length * direction).
    neutral_index : int
        Row of the exact neutral sample.
    cycle : (K,) ndarray of int
        The planted circular order of the directions.
    mixtures : (M, 2) ndarray of int
        The pairs of directions that were mixed.
    """

    params: np.ndarray
    activations: np.ndarray
    directions: np.ndarray
    extremes: np.ndarray
    neutral_index: int
    cycle: np.ndarray
    mixtures: np.ndarray


def planted_space(*, n_directions: int = 6, dim: int = 12, n_per_direction: int = 60, n_neutral: int = 80,
                  n_mixture: int = 20, noise: float = 0.02, wobble: float = 0.35, seed: int = 0) -> PlantedSpace:
    """Draw a planted appearance space.

    Parameters
    ----------
    n_directions : int, optional
        Number of planted directions ``K``.
    dim : int, optional
        Appearance dimensions ``D``.
    n_per_direction : int, optional
        Samples along each direction, intensities in (0, 1] (more near 1).
    n_neutral : int, optional
        Samples near neutral (the densest region).
    n_mixture : int, optional
        Samples of each mixture of two neighbouring directions (``alpha + beta <= 1``).
    noise : float, optional
        Isotropic noise relative to the mean direction length.
    wobble : float, optional
        Out-of-plane component of the directions (0: all in one plane).
    seed : int, optional

    Returns
    -------
    space : PlantedSpace
    """
    rng = np.random.default_rng(seed)
    K = int(n_directions)
    basis = np.linalg.qr(rng.standard_normal((dim, dim)))[0]
    a, b, rest = basis[:, 0], basis[:, 1], basis[:, 2:]
    phi = 2 * np.pi * (np.arange(K) + 0.3 * rng.uniform(-1, 1, K)) / K
    dirs = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b
    dirs += wobble * rng.standard_normal((K, rest.shape[1])) @ rest.T / np.sqrt(rest.shape[1]) * 2
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lengths = rng.uniform(0.8, 1.2, K)
    c0 = 0.3 * rng.standard_normal(dim)
    rows, acts = [], []
    rows.append(c0[None]), acts.append(np.zeros((1, K)))
    rows.append(c0 + noise * 0.5 * rng.standard_normal((n_neutral, dim)))
    acts.append(np.zeros((n_neutral, K)))
    for j in range(K):
        u = rng.uniform(0.05, 1.0, n_per_direction) ** 0.6
        u[0] = 1.0
        act = np.zeros((n_per_direction, K))
        act[:, j] = u
        rows.append(c0 + u[:, None] * lengths[j] * dirs[j] + noise * rng.standard_normal((n_per_direction, dim)))
        acts.append(act)
    mixtures = np.array([(j, (j + 1) % K) for j in range(K)])
    for i, j in mixtures:
        al = rng.uniform(0.2, 0.8, n_mixture)
        tot = rng.uniform(0.3, 0.9, n_mixture)
        act = np.zeros((n_mixture, K))
        act[:, i], act[:, j] = al * tot, (1 - al) * tot
        rows.append(c0 + act @ (lengths[:, None] * dirs) + noise * rng.standard_normal((n_mixture, dim)))
        acts.append(act)
    Z = np.concatenate(rows)
    A = np.concatenate(acts)
    mean = Z.mean(0)
    _, _, vt = np.linalg.svd(Z - mean, full_matrices=False)
    P = (Z - mean) @ vt.T
    D = dirs @ vt.T
    E = (c0 + lengths[:, None] * dirs - mean) @ vt.T
    return PlantedSpace(P, A, D, E, 0, np.arange(K), mixtures)

"""Benchmark of the control disk (issue 4) on planted appearance spaces, with baselines from the same run.

Figures:
- build time of every stage for 5000 samples in 30 dimensions (12 planted directions);
- recovery of the planted directions (count, worst cosine) and purity;
- TSP: the exact tour against a nearest-neighbour + 2-opt heuristic (cost ratio), and 30 directions solved;
- key expressions (max-volume, 27) against random selections and the best PCA of the same rank
  (share of the database variance lost);
- CM2 (TPS, cross-validated smoothing) against the piecewise-linear mapping: held-out error on placed
  samples and the largest kink along circles;
- neutral: the KDE mode against the sample mean (distance to the planted neutral).

Run: ``.venv/bin/python bench/bench_disk.py`` (writes ``bench/results/disk.md``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from _lines import Lines  # noqa: E402
from facedisk.model._disk import ControlDisk, estimate_neutral, key_expression_reconstruction  # noqa: E402
from facedisk.model._disk_synthetic import planted_space  # noqa: E402
from facedisk.model._tsp import angle_matrix, solve_tsp, tour_cost  # noqa: E402


def nn_2opt(D):
    """Baseline TSP: nearest neighbour from every start, then 2-opt."""
    n = len(D)
    best = None
    for s in range(n):
        tour = [s]
        left = set(range(n)) - {s}
        while left:
            j = min(left, key=lambda k: D[tour[-1], k])
            tour.append(j)
            left.remove(j)
        improved = True
        while improved:
            improved = False
            for i in range(1, n - 1):
                for k in range(i + 1, n):
                    a, b, c, d = tour[i - 1], tour[i], tour[k], tour[(k + 1) % n]
                    if D[a, c] + D[b, d] < D[a, b] + D[c, d] - 1e-12:
                        tour[i:k + 1] = tour[i:k + 1][::-1]
                        improved = True
        c = tour_cost(D, np.array(tour))
        if best is None or c < best:
            best = c
    return best


def main():
    out = Lines(["# Control disk benchmark (`bench/bench_disk.py`)", "",
                  "Command: `.venv/bin/python bench/bench_disk.py` (2 shared CPU cores).", ""])
    sp = planted_space(n_directions=12, dim=30, n_per_direction=330, n_neutral=600, n_mixture=70, noise=0.03,
                       seed=0)
    disk = _build(out, sp)
    _tsp(out, disk)
    _key_expressions(out, sp.params, disk)
    _cm2(out, sp.params, disk)
    _neutral(out, sp)
    (ROOT / "bench" / "results").mkdir(exist_ok=True)
    (ROOT / "bench" / "results" / "disk.md").write_text("\n".join(out) + "\n")


def _build(out, sp):
    """The disk of the planted space: each stage's time, the directions found against the planted ones."""
    from facedisk.model._report_disk import direction_purity

    X = sp.params
    out(f"## Build: {X.shape[0]} samples, {X.shape[1]} dims, 12 planted directions (k = 8)")
    t0 = time.perf_counter()
    disk = ControlDisk.from_estimate(X, k=8)
    total = time.perf_counter() - t0
    out("")
    out("| stage | seconds |")
    out("|---|---|")
    for k, v in disk.timings.items():
        out(f"| {k[:-2]} | {v:.3f} |")
    out(f"| **total** | **{total:.3f}** |")
    cos = disk.directions @ sp.directions.T
    match = cos.argmax(1)
    out("")
    out(f"directions found: {disk.n_directions} (planted 12), distinct planted matched: {len(set(match))}, "
        f"worst cosine to its planted direction: {cos.max(1).min():.4f}")
    pur = direction_purity(disk, sp.activations)
    out(f"purity (30 nearest samples of each direction): min {min(r['purity'] for r in pur):.2f}")
    return disk


def _tsp(out, disk):
    """The exact tour against nearest-neighbour + 2-opt, on the disk's directions and random ones."""
    out("")
    out("## TSP: exact against nearest-neighbour + 2-opt (same run)")
    out("")
    out("| directions | exact cost | exact s | heuristic cost | heuristic / exact |")
    out("|---|---|---|---|---|")
    A = disk.angle_matrix
    h = nn_2opt(A)
    out(f"| {len(A)} (found above) | {disk.tour_cost:.4f} | {disk.timings['tsp_s']:.3f} | {h:.4f} | "
        f"{h / disk.tour_cost:.4f} |")
    rng = np.random.default_rng(1)
    for n, dim in ((20, 8), (30, 8), (30, 30)):
        U = rng.standard_normal((n, dim))
        D = angle_matrix(U)
        t0 = time.perf_counter()
        r = solve_tsp(D)
        t = time.perf_counter() - t0
        h = nn_2opt(D)
        out(f"| {n} random in {dim}-D | {r.cost:.4f} (gap {r.gap:.1e}, {r.method}) | {t:.3f} | {h:.4f} | "
            f"{h / r.cost:.4f} |")


def _key_expressions(out, X, disk):
    """The share of the database's variance the key expressions lose, beside random picks and the PCA bound."""
    out("")
    out("## Key expressions (A-database, 27): share of the database's variance lost")
    out("")
    claim = key_expression_reconstruction(X, disk.key_indices, neutral_index=disk.key_indices[0], n_random=10)
    out("| selection | unexplained | ratio to max-volume |")
    out("|---|---|---|")
    out(f"| max-volume from the hull (ours) | {claim['key_unexplained']:.5f} | 1 |")
    out(f"| random samples (mean of 10) | {claim['random_unexplained']:.5f} | "
        f"{claim['random_unexplained'] / claim['key_unexplained']:.2f} |")
    out(f"| best PCA of rank {claim['rank']} (lower bound) | {claim['pca_unexplained']:.5f} | "
        f"{claim['pca_unexplained'] / claim['key_unexplained']:.2f} |")


def _cm2(out, X, disk):
    """CM2's thin-plate spline against the piecewise-linear mapping: held-out error and continuity."""
    out("")
    out("## CM2: TPS (cross-validated smoothing) against the piecewise-linear mapping")
    V = X - disk.neutral
    xy, rel, tot = disk._locate(V)
    ok = (rel < 0.3) & (tot < 1)
    test = np.flatnonzero(ok)[::5]
    held = ControlDisk.from_estimate(np.delete(X, test, axis=0), k=8)
    xy_t, _ = held.locate(X[test])
    e_tps = np.linalg.norm(held.disk(xy_t) - X[test], axis=1).mean() / held.extents.mean()
    e_pl = np.linalg.norm(held.piecewise_linear(xy_t) - X[test], axis=1).mean() / held.extents.mean()
    cont = disk.continuity()
    out("")
    out("| mapping | held-out error / extent | circle kink | circle step ratio |")
    out("|---|---|---|---|")
    out(f"| TPS (smoothing {held.smoothing:g}) | {e_tps:.4f} | {cont['tps']['circle_kink']:.3f} | "
        f"{cont['tps']['circle_step_ratio']:.3f} |")
    out(f"| piecewise linear | {e_pl:.4f} | {cont['piecewise_linear']['circle_kink']:.3f} | "
        f"{cont['piecewise_linear']['circle_step_ratio']:.3f} |")
    out(f"({len(test)} held-out samples, placed by the disk built without them; kink = largest second "
        "difference over the median step along circles, high where the face's motion turns abruptly)")


def _neutral(out, sp):
    """The neutral face found (the KDE mode) against the sample mean, by their distance to the planted one."""
    X = sp.params
    out("")
    out("## Neutral: KDE mode against the sample mean")
    c0 = X[sp.neutral_index]
    i = estimate_neutral(X, k=8)
    ext = np.linalg.norm(sp.extremes - c0, axis=1).mean()
    out("")
    out(f"distance to the planted neutral over the mean extent: KDE mode {np.linalg.norm(X[i] - c0) / ext:.4f}, "
        f"sample mean {np.linalg.norm(X.mean(0) - c0) / ext:.4f}")


if __name__ == "__main__":
    main()

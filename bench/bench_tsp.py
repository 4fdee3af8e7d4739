"""Benchmark: the exact TSP ordering of directions (model.solve_tsp) against brute force and
against simulated annealing (the paper's method, section 3.3.3), in the same run.

Instances are angle matrices (``facedisk.model.angle_matrix``) of directions: ``random`` (Gaussian
unit vectors in 30-D) and ``clustered`` (6 groups of nearby directions in 30-D, like the
dominant directions of an appearance space, where many tours are nearly as short).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_tsp.py            # writes bench/results/tsp.md
    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_tsp.py --quick    # fewer instances, no file
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import platform
import sys
import time
from pathlib import Path

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from facedisk.model import angle_matrix, solve_tsp  # noqa: E402
from facedisk.model._tsp import tour_cost  # noqa: E402


SWEEPS = (2000, 20000)


def instance(kind: str, n: int, seed: int, dim: int = 30) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "random":
        U = rng.standard_normal((n, dim))
    elif kind == "clustered":
        centres = rng.standard_normal((6, dim))
        U = centres[rng.integers(0, 6, n)] + 0.15 * rng.standard_normal((n, dim))
    else:
        raise ValueError(kind)
    return angle_matrix(U)


def brute_force(D: np.ndarray) -> float:
    """Independent reference: every permutation of 1..n-1, costed in numpy."""
    n = len(D)
    tours = np.array([(0, *p) for p in itertools.permutations(range(1, n))])
    return float(D[tours, np.roll(tours, -1, axis=1)].sum(axis=1).min())


def simulated_annealing(D: np.ndarray, *, seed: int, sweeps: int = 2000, t_end: float = 1e-4):
    """2-opt simulated annealing (random segment reversals, Metropolis, geometric cooling).

    ``sweeps * n`` moves; the start temperature is the mean edge length, cooled to
    ``t_end`` times it. Returns the best tour seen and its cost.
    """
    rng = np.random.default_rng(seed)
    n = D.shape[0]
    tour = list(rng.permutation(n))
    cost = tour_cost(D, tour)
    best, best_cost = tour[:], cost
    moves = sweeps * n
    t0 = float(D[np.triu_indices(n, 1)].mean())
    alpha = t_end ** (1.0 / moves)
    I = rng.integers(0, n, size=moves)
    J = rng.integers(0, n, size=moves)
    U = rng.random(moves)
    T = t0
    Dl = D.tolist()
    for k in range(moves):
        i, j = int(I[k]), int(J[k])
        if i > j:
            i, j = j, i
        if j - i < 1 or (i == 0 and j == n - 1):
            T *= alpha
            continue
        a, b = tour[i - 1], tour[i]
        c, d = tour[j], tour[(j + 1) % n]
        delta = Dl[a][c] + Dl[b][d] - Dl[a][b] - Dl[c][d]
        if delta < 0 or U[k] < math.exp(-delta / T):
            tour[i:j + 1] = tour[i:j + 1][::-1]
            cost += delta
            if cost < best_cost - 1e-12:
                best, best_cost = tour[:], cost
        T *= alpha
    return np.asarray(best), tour_cost(D, best)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "tsp.md")
    args = ap.parse_args(argv)
    reps = 3 if args.quick else 10
    load0 = os.getloadavg()[0]
    solve_tsp(instance("random", 20, 0))  # import and warm up scipy's HiGHS once
    bf_rows = [_exactness(n, reps) for n in range(4, 10)]
    sizes = (10, 12, 15, 20, 25, 30, 40) if not args.quick else (12, 20, 30)
    rows = [_timings(kind, n, reps) for kind in ("random", "clustered") for n in sizes]
    if args.quick and args.out == ROOT / "bench" / "results" / "tsp.md":
        return 0  # a quick run writes only where --out says
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(_report(bf_rows, rows, reps=reps, load0=load0)) + "\n")
    print(f"wrote {args.out}")
    return 0


def _exactness(n, reps):
    """``n`` directions, ``reps`` random and clustered instances each: how many optimal costs (Held-Karp's and
    milp's) equal brute force's; ``(n, equal, total, our median s, brute force median s)``."""
    ok = 0
    t_ours, t_bf = [], []
    for kind in ("random", "clustered"):
        for s in range(reps):
            D = instance(kind, n, seed=100 * n + s)
            t = time.perf_counter()
            ref = brute_force(D)
            t_bf.append(time.perf_counter() - t)
            for method in ("auto", "milp"):
                t = time.perf_counter()
                r = solve_tsp(D, method=method)
                if method == "auto":
                    t_ours.append(time.perf_counter() - t)
                ok += bool(abs(r.cost - ref) <= 1e-9 * max(1.0, ref) and r.proven_optimal)
    total = 2 * 2 * reps
    print(f"n={n}: {ok}/{total} optimal costs equal brute force (Held-Karp and milp); "
          f"ours {np.median(t_ours) * 1e3:.2f} ms, brute force {np.median(t_bf) * 1e3:.1f} ms", flush=True)
    return n, ok, total, float(np.median(t_ours)), float(np.median(t_bf))


def _timings(kind, n, reps):
    """Time to proven optimality on ``reps`` instances of ``n`` directions, and the annealing baseline's
    cost and time on the same ones (each of :data:`SWEEPS`); one row of the report's table."""
    ts, cpu, methods, proven, gaps = [], [], set(), 0, []
    sa = {sw: ([], [], [0]) for sw in SWEEPS}  # times, excess %, hits
    for s in range(reps):
        D = instance(kind, n, seed=1000 * n + s)
        t, c = time.perf_counter(), time.process_time()
        r = solve_tsp(D)
        ts.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        methods.add(r.method)
        proven += r.proven_optimal
        gaps.append(r.gap)
        for sw in SWEEPS:
            t = time.perf_counter()
            _, c_sa = simulated_annealing(D, seed=s, sweeps=sw)
            sa[sw][0].append(time.perf_counter() - t)
            sa[sw][1].append(max(0.0, 100.0 * (c_sa - r.cost) / r.cost))
            sa[sw][2][0] += bool(c_sa <= r.cost + 1e-9)
    summ = [(float(np.median(a)), float(np.mean(b)), float(np.max(b)), c[0]) for a, b, c in sa.values()]
    txt = "; ".join(f"annealing {sw}n: {t * 1e3:.0f} ms, excess mean {em:.2f}% max {ex:.2f}%, "
                    f"optimal {h}/{reps}" for sw, (t, em, ex, h) in zip(SWEEPS, summ))
    print(f"{kind:9s} n={n:2d}: ours median {np.median(ts) * 1e3:7.1f} ms max {np.max(ts) * 1e3:7.1f} ms "
          f"(CPU {np.median(cpu) * 1e3:.1f} / {np.max(cpu) * 1e3:.1f}) "
          f"({'/'.join(sorted(methods))}, proven {proven}/{reps}); {txt}", flush=True)
    return (kind, n, float(np.median(ts)), float(np.max(ts)), float(np.median(cpu)), float(np.max(cpu)),
            "/".join(sorted(methods)), proven, reps, max(gaps), summ)


def _machine():
    try:
        return next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.machine()


def _report(bf_rows, rows, *, reps, load0):
    """The benchmark's markdown, line by line."""
    L = ["# TSP ordering of directions: exact (ours) vs brute force and simulated annealing", "",
         "Command (one thread):", "", "    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_tsp.py", "",
         f"Machine: {_machine()}, Python {platform.python_version()}, numpy {np.__version__}, "
         f"scipy {__import__('scipy').__version__}. Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
         f"Load average (1 min) at start / end: {load0:.1f} / {os.getloadavg()[0]:.1f} on "
         f"{os.cpu_count()} cores. Wall times on a shared machine; CPU is the "
         "process time of the same calls, less disturbed by other load. "
         f"{reps} instances per row; distances are angles between directions in 30-D (`random`: Gaussian; "
         "`clustered`: 6 groups, spread 0.15).", "",
         "## Exactness: optimal cost against brute force (every permutation)", "",
         "| n | equal and proven (Held-Karp + milp) | ours median (ms) | brute force median (ms) |",
         "|---|---|---|---|"]
    for n, ok, total, to, tb in bf_rows:
        L.append(f"| {n} | {ok}/{total} | {to * 1e3:.2f} | {tb * 1e3:.1f} |")
    n_ok = sum(r[1] for r in bf_rows)
    n_all = sum(r[2] for r in bf_rows)
    r30 = [r for r in rows if r[1] == 30]
    L += ["", f"**Summary**: {n_ok} of {n_all} exact solves equal brute force. 30 directions: proven optimal in "
          f"{sum(r[7] for r in r30)} of {sum(r[8] for r in r30)} instances, at most {max(r[3] for r in r30) * 1e3:.0f} ms "
          f"wall ({max(r[5] for r in r30) * 1e3:.0f} ms CPU); simulated annealing with {SWEEPS[-1]} n moves "
          f"(about {np.median([r[10][-1][0] for r in r30]):.1f} s) found the optimum in "
          f"{sum(r[10][-1][3] for r in r30)} of them, and could not have known it."]
    L += ["", "## Time to proven optimality, and the paper's simulated annealing on the same instances", "",
          "Annealing: 2-opt reversals, Metropolis, geometric cooling over `sweeps * n` moves (pure Python), "
          f"with sweeps = {SWEEPS[0]} and {SWEEPS[1]}. Excess = (annealing cost - optimum) / optimum; "
          "'optimal' counts the instances where annealing found the optimum (it cannot know it did).", "",
          "| directions | n | ours median (ms) | ours max (ms) | CPU median / max (ms) | method | proven | max gap | "
          + " | ".join(f"SA {sw}n (ms) | SA {sw}n excess mean / max (%) | SA {sw}n optimal" for sw in SWEEPS) + " |",
          "|---|---|---|---|---|---|---|---|" + "---|---|---|" * len(SWEEPS)]
    for kind, n, tm, tx, cm, cx, meth, pr, rp, gap, summ in rows:
        L.append(f"| {kind} | {n} | {tm * 1e3:.1f} | {tx * 1e3:.1f} | {cm * 1e3:.1f} / {cx * 1e3:.1f} | {meth} | "
                 f"{pr}/{rp} | {gap:.1g} | "
                 + " | ".join(f"{t * 1e3:.0f} | {em:.2f} / {ex:.2f} | {h}/{rp}" for t, em, ex, h in summ) + " |")
    return L


if __name__ == "__main__":
    sys.exit(main())

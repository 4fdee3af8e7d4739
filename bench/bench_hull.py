"""Benchmark: exact convex-hull vertices, ours (model.extreme_points) against Qhull.

Every run happens in a fresh subprocess (one thread), on the same points, with a
wall-clock limit, so that a Qhull run that explodes in memory or time does not
stall the bench: it is reported as a timeout. Each worker reports the time of the
call alone (imports excluded), the peak resident memory of its process, and the
indices, which the parent compares.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hull.py            # full grid, writes bench/results/hull.md
    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hull.py --quick    # a few cases, no file
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ONE_THREAD = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                               "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")}


def cloud(kind: str, n: int, d: int, seed: int) -> np.ndarray:
    """Point clouds: ``gaussian``; ``heavy`` (Student-t, 3 dof, PCA-like decaying spectrum);
    ``expr`` (an appearance-space-like cloud: a neutral core and 8 expression directions
    at random intensities, pairwise mixtures, decaying-spectrum noise)."""
    rng = np.random.default_rng(seed)
    spectrum = 1.0 / np.arange(1, d + 1)
    if kind == "gaussian":
        return rng.standard_normal((n, d))
    if kind == "heavy":
        return rng.standard_t(3, size=(n, d)) * spectrum
    if kind == "expr":
        dirs = rng.standard_normal((8, d)) * spectrum
        act = np.zeros((n, 8))
        which = rng.integers(0, 8, size=(n, 2))
        act[np.arange(n), which[:, 0]] = rng.uniform(0, 1, n) ** 0.7
        mix = rng.uniform(size=n) < 0.3
        act[np.flatnonzero(mix), which[mix, 1]] += rng.uniform(0, 0.6, mix.sum())
        return act @ dirs + 0.15 * rng.standard_normal((n, d)) * spectrum
    raise ValueError(kind)


def worker(args) -> None:
    """Run one method on the points in ``args.points``; print a JSON line."""
    import resource

    X = np.load(args.points)
    if args.method == "qhull":
        from scipy.spatial import ConvexHull

        def call():
            return np.sort(ConvexHull(X).vertices), {}
    else:
        from facedisk.model import extreme_points

        backend = "auto" if args.method == "ours" else args.method.split("-", 1)[1]

        def call():
            idx, info = extreme_points(X, lp_backend=backend, return_info=True)
            return idx, {"n_prefilter": info.n_prefilter, "n_lp": info.n_lp, "backend": info.lp_backend,
                         **info.extra}
    # best of up to 3 runs while they are short (the machine is shared: the minimum is the
    # figure least disturbed by other load)
    times, cpus = [], []
    while True:
        t0, c0 = time.perf_counter(), time.process_time()
        idx, extra = call()
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        if len(times) >= args.runs or sum(times) > args.budget:
            break
    dt = min(times)
    extra["runs"] = len(times)
    extra["cpu_s"] = min(cpus)
    extra["times"] = times
    extra["cpus"] = cpus
    np.save(args.out, idx)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"time_s": dt, "peak_rss_mb": peak_mb, "h": int(idx.size), **extra}))


def run(method: str, X: np.ndarray, timeout: float, tmp: Path, runs: int = 3, budget: float = 3.0) -> dict:
    pts, out = tmp / "points.npy", tmp / f"{method}.npy"
    np.save(pts, X)
    if out.exists():
        out.unlink()
    cmd = [sys.executable, __file__, "--worker", "--method", method, "--points", str(pts), "--out", str(out),
           "--runs", str(runs), "--budget", str(budget)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ, **ONE_THREAD})
    except subprocess.TimeoutExpired:
        return {"status": f"timeout > {timeout:g} s", "wall_s": time.perf_counter() - t0}
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {"status": f"failed: {tail[:80]}"}
    rec = json.loads(proc.stdout.strip().splitlines()[-1])
    rec["status"] = "ok"
    rec["idx"] = np.load(out)
    return rec


def fmt_t(r: dict) -> str:
    return f"{r['time_s']:.3f}" if r.get("status") == "ok" else r["status"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few cases; do not write the results file")
    ap.add_argument("--qhull-timeout", type=float, default=60.0, help="seconds per Qhull run (default 60)")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "hull.md")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--method", help=argparse.SUPPRESS)
    ap.add_argument("--points", help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--budget", type=float, default=3.0, help=argparse.SUPPRESS)
    args, _ = ap.parse_known_args(argv)
    if args.worker:
        worker(args)
        return 0

    if args.quick:
        grid = [("gaussian", d, n) for d, n in [(3, 2000), (6, 2000), (8, 2000)]] + [("heavy", 8, 2000)]
        high = [("gaussian", 30, 2000), ("expr", 30, 2000)]
    else:
        grid = [(kind, d, n) for kind in ("gaussian", "heavy") for d in (2, 3, 4, 5, 6, 7, 8)
                for n in ((500, 1000, 2000, 5000) if d == 8 else (500, 2000, 5000))]
        grid += [("expr", 8, 5000)]
        high = [(kind, d, 5000) for kind in ("gaussian", "heavy", "expr") for d in (10, 15, 20, 30)]
    args.load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        rows = _beside_qhull(grid, tmp, timeout=args.qhull_timeout)
        args.goal, seq_row = _goal_case(tmp, quick=args.quick)
        high_rows = [_high_dimension(kind, d, n, tmp) for kind, d, n in high]
    if args.quick and args.out == ROOT / "bench" / "results" / "hull.md":
        return 0  # a quick run writes only where --out says
    write_md(args, rows, seq_row, high_rows)
    print(f"wrote {args.out}")
    return 0


def _beside_qhull(grid, tmp, *, timeout):
    """Ours and Qhull on each ``(kind, d, n)`` cloud of ``grid`` (Qhull skipped where a smaller N of the same
    kind and dimension timed out: it explodes with the dimension); ``[(kind, d, n, ours, qhull)]``."""
    rows = []
    for kind, d, n in grid:
        X = cloud(kind, n, d, seed=1000 * d + n)
        ours = run("ours", X, 600, tmp)
        skip = any(r[0] == kind and r[1] == d and r[2] < n and r[4].get("status", "").startswith("timeout")
                   for r in rows)
        qh = {"status": "skipped (smaller N timed out)"} if skip else run("qhull", X, timeout, tmp)
        rows.append((kind, d, n, ours, qh))
        agree, ratio = _versus(ours, qh, timeout)
        ratio += "x" if ratio else ""
        print(f"{kind:8s} D={d:2d} N={n:5d}  ours {fmt_t(ours):>8s} s  H={ours.get('h', '?'):5}  "
              f"qhull {fmt_t(qh):>14s}  H={qh.get('h', '-')!s:5}  agree={agree:4s} ratio={ratio}", flush=True)
    return rows


def _versus(ours, qh, timeout):
    """``(agree, ratio)`` of a run beside Qhull: "yes", or "no (k)" with the number of vertices that differ
    ("" unless both ran); Qhull's time over ours, "> bound" where it timed out ("" where it did not run)."""
    agree = ""
    if ours.get("status") == "ok" and qh.get("status") == "ok":
        agree = "yes" if np.array_equal(ours["idx"], qh["idx"]) else f"no ({np.setxor1d(ours['idx'], qh['idx']).size})"
    ratio = f"{qh['time_s'] / ours['time_s']:.1f}" if qh.get("status") == "ok" else \
        (f"> {timeout / ours['time_s']:.0f}" if qh.get("status", "").startswith("timeout") else "")
    return agree, ratio


def _goal_case(tmp, *, quick):
    """The goal case (gaussian 8-D, 5000 points; 2000 with ``quick``), 7 runs, and the sequential HiGHS loop
    (one LP per test) it replaces; ``(ours, (n, ours, sequential))``."""
    X = cloud("gaussian", 5000 if not quick else 2000, 8, seed=1000 * 8 + 5000)
    ours = run("ours", X, 600, tmp, runs=7, budget=60.0)
    print(f"goal: gaussian 8-D N={X.shape[0]}, {ours['runs']} runs: wall min {min(ours['times']):.3f} "
          f"median {np.median(ours['times']):.3f} max {max(ours['times']):.3f} s; CPU min {min(ours['cpus']):.3f} "
          f"median {np.median(ours['cpus']):.3f} s; peak {ours['peak_rss_mb']:.0f} MB", flush=True)
    seq = run("ours-highs", X, 300, tmp)
    print(f"sequential HiGHS 8-D N={X.shape[0]}: {fmt_t(seq)} s vs batch {fmt_t(ours)} s; "
          f"same={np.array_equal(ours['idx'], seq['idx']) if seq.get('status') == 'ok' else '-'}", flush=True)
    return ours, (X.shape[0], ours, seq)


def _high_dimension(kind, d, n, tmp):
    """Ours alone on a cloud of ``d`` > 8 dimensions (Qhull cannot); ``(kind, d, n, ours)``."""
    X = cloud(kind, n, d, seed=7 * d + n)
    ours = run("ours", X, 600, tmp)
    print(f"{kind:8s} D={d:2d} N={n:5d}  ours {fmt_t(ours):>8s} s  H={ours.get('h', '?'):5}  "
          f"LPs={ours.get('n_lp', '?')} prefilter={ours.get('n_prefilter', '?')} "
          f"rss={ours.get('peak_rss_mb', 0):.0f} MB", flush=True)
    return kind, d, n, ours


def write_md(args, rows, seq_row, high_rows) -> None:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    L = ["# Convex-hull vertices: ours (batched LP, Clarkson) vs Qhull", "",
         "Command (one thread, each run in its own subprocess, Qhull limited to "
         f"{args.qhull_timeout:g} s):", "",
         "    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hull.py", "",
         f"Machine: {cpu}, Python {platform.python_version()}, numpy {np.__version__}, "
         f"scipy {__import__('scipy').__version__}. Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
         "Times are of the call alone, the best of up to 3 runs while they take under 3 s in all "
         "(the 2-core machine is shared with other work, so the minimum is the least disturbed figure); peak memory is the worker process's maximum resident set "
         "(about 60-90 MB of it is Python, numpy and scipy). "
         f"Load average (1 min) at start / end: {args.load0:.1f} / {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores.",
         "",
         "Clouds: `gaussian` N(0, I); `heavy` Student-t (3 dof) times a PCA-like spectrum 1/i; "
         "`expr` a neutral core, 8 expression directions at random intensities and mixtures, plus noise "
         "(appearance-space-like).", "",
         "| cloud | D | N | ours (s) | ours CPU (s) | ours peak MB | H | Qhull (s) | Qhull peak MB | agree | Qhull / ours |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind, d, n, ours, qh in rows:
        agree, ratio = _versus(ours, qh, args.qhull_timeout)
        qmb = f"{qh['peak_rss_mb']:.0f}" if qh.get("status") == "ok" else ""
        L.append(f"| {kind} | {d} | {n} | {fmt_t(ours)} | {ours.get('cpu_s', float('nan')):.3f} | "
                 f"{ours.get('peak_rss_mb', 0):.0f} | {ours.get('h', '')} | "
                 f"{fmt_t(qh)} | {qmb} | {agree} | {ratio} |")
    both = [(o, q) for _, _, _, o, q in rows if o.get("status") == "ok" and q.get("status") == "ok"]
    same = sum(np.array_equal(o["idx"], q["idx"]) for o, q in both)
    reach = []
    for kind in dict.fromkeys(r[0] for r in rows):
        done = [(d, n) for k, d, n, _, q in rows if k == kind and q.get("status") == "ok"]
        if done:
            d, n = max(done)
            reach.append(f"{kind} up to {d}-D with N = {n}")
    at = L.index("| cloud | D | N | ours (s) | ours CPU (s) | ours peak MB | H | Qhull (s) | Qhull peak MB | agree | "
                 "Qhull / ours |")
    L[at:at] = [
        f"**Agreement**: Qhull finished {len(both)} of the {len(rows)} cases ({'; '.join(reach)}); the vertex "
        f"sets are identical in {same} of them. "
        "CPU (process time) is close to the time on an idle core; wall time includes waiting for the "
        "shared CPUs.", ""]
    n, ours, seq = seq_row
    g = args.goal
    L += ["", f"**Goal case** ({n} Gaussian points in 8-D, {g['runs']} runs in one process): wall "
          f"min {min(g['times']):.3f} / median {np.median(g['times']):.3f} / max {max(g['times']):.3f} s, "
          f"CPU min {min(g['cpus']):.3f} / median {np.median(g['cpus']):.3f} s, "
          f"peak resident {g['peak_rss_mb']:.0f} MB; H = {g['h']}."]
    L += ["", f"Same LP tests, one HiGHS call per test (warm-started model, `lp_backend=\"highs\"`), "
          f"gaussian 8-D N={n}: **{fmt_t(seq)} s** against the batch's **{fmt_t(ours)} s** "
          f"({seq['time_s'] / ours['time_s']:.0f}x); identical vertices: "
          f"{np.array_equal(ours['idx'], seq['idx']) if seq.get('status') == 'ok' else '-'}.", "",
          "## Higher dimensions (ours only; Qhull does not finish from about 9-D on)", "",
          "| cloud | D | N | ours (s) | CPU (s) | H | LP tests | vertices by prefilter | batch rounds | peak MB |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for kind, d, n, ours in high_rows:
        L.append(f"| {kind} | {d} | {n} | {fmt_t(ours)} | {ours.get('cpu_s', float('nan')):.3f} | "
                 f"{ours.get('h', '')} | {ours.get('n_lp', '')} | "
                 f"{ours.get('n_prefilter', '')} | {ours.get('n_rounds', '')} | {ours.get('peak_rss_mb', 0):.0f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    sys.exit(main())

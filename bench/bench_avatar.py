"""Benchmark of the avatar side (issue 11): synthesis rate of the avatar's faces, the actor's as the baseline.

Figures, measured in one child process pinned to one CPU with single-threaded libraries (the rate of one
core, as ``bench_aam.py`` measures rendering), at 256x256:

- faces per second from disk points, for the actor (CM2 + its appearance model: the same-run baseline)
  and for the avatar (CM1 + the avatar's model); goal: the avatar >= 500 faces/s, as the actor's;
- both faces at one point (what ``facedisk disk`` draws per point), per second;
- the cost of the mappings alone (a TPS evaluation for one point).

The bundle: ``--bundle`` (default ``demo_out/bundle.h5`` from ``make demo``, with its demo avatar), else one
is built here from the sample actor's exact landmarks (about a minute).

Run: ``.venv/bin/python bench/bench_avatar.py`` (writes ``bench/results/avatar.md``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def rate_child(bundle: str, n: int) -> None:
    """Runs pinned to one CPU: faces per second of each face of the bundle, printed as JSON."""
    import cv2
    from threadpoolctl import threadpool_limits

    from facedisk.model import load_bundle

    cv2.setNumThreads(1)
    b = load_bundle(bundle)
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(rng.uniform(0, 1, n))
    xy = np.column_stack([r * np.cos(t), r * np.sin(t)])
    out = {"cpus": len(os.sched_getaffinity(0)), "n": n}
    with threadpool_limits(1):
        faces = b.faces("both")
        for face in faces:
            face.synthesize(xy[0], size=(256, 256))  # warm
            t0, c0 = time.perf_counter(), time.process_time()
            for p in xy:
                face.synthesize(p, size=(256, 256))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            t0 = time.perf_counter()
            for p in xy:
                face.params(p)
            mapping = time.perf_counter() - t0
            out[face.name] = {"faces_per_s": n / wall, "faces_per_cpu_s": n / cpu, "mapping_us": 1e6 * mapping / n,
                              "n_params": int(face.model.n_params), "n_points": int(face.model.n_points),
                              "frame": [face.model.frame.width, face.model.frame.height]}
        t0 = time.perf_counter()
        for p in xy[: n // 2]:
            for face in faces:
                face.synthesize(p, size=(256, 256))
        out["all_faces_per_point_per_s"] = (n // 2) / (time.perf_counter() - t0)
    print(json.dumps(out))


def _bundle_with_avatar(path: Path | None, work: Path) -> Path:
    """The bundle to measure: given / the demo's, when it has an avatar, else built from the sample's truth."""
    from facedisk.model import load_bundle

    for p in ([path] if path else [ROOT / "demo_out" / "bundle.h5"]):
        if p.is_file() and load_bundle(p).avatars:
            return p
        if path:
            sys.exit(f"{p}: not a bundle with an avatar (add one with 'facedisk avatar add')")
    from facedisk.capture import Session, Status
    from facedisk.cli import main

    sample = ROOT / "sample_videos"
    with np.load(sample / "sample_actor_truth.npz") as z:
        L = z["landmarks"].astype(np.float64)
    with Session.create(work / "s.h5", video=sample / "sample_actor.mp4", scheme="ibug68") as s:
        s.set_landmarks(np.arange(len(L)), L, status=Status.MANUAL, source="truth")
    b = work / "b.h5"
    for argv in (["build", str(work / "s.h5"), "--out", str(b), "--no-claim"],
                 ["keysheet", str(b), "--out", str(work / "keys")],
                 ["avatar", "sample", str(work / "keys"), "--truth", str(sample / "sample_actor_truth.npz"),
                  "--out", str(work / "art")],
                 ["avatar", "add", str(b), str(work / "art"), "--name", "toon", "--scheme", "toon43"]):
        assert main(argv) == 0, argv
    return b


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", type=Path, default=None, help="a bundle with an avatar (default: demo_out's)")
    ap.add_argument("--n", type=int, default=2000, help="faces per measurement")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "avatar.md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="facedisk-bench-avatar-") as work:
        bundle = _bundle_with_avatar(args.bundle, Path(work))
        cpu = sorted(os.sched_getaffinity(0))[-1]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        res = subprocess.run(["taskset", "-c", str(cpu), sys.executable, __file__, "--_child", str(bundle),
                              str(args.n)], check=True, capture_output=True, text=True, env=env)
    r = json.loads(res.stdout.strip().splitlines()[-1])
    names = [k for k in r if isinstance(r[k], dict)]
    lines = ["# Avatar benchmark (`bench/bench_avatar.py`, issue 11)", "",
             f"Command: `.venv/bin/python bench/bench_avatar.py` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
             f"one pinned core of a 2-CPU machine shared with other jobs, load average at start "
             f"{os.getloadavg()[0]:.1f}); bundle `{bundle if args.bundle else 'demo_out/bundle.h5 or built from the sample truth'}`.",
             "", f"## Faces per second from random disk points at 256x256 RGB ({r['n']} faces each, goal >= 500/s)", "",
             "| face | mapping | appearance modes | points | frame | faces/s (wall) | faces/s (CPU time) | ratio to the "
             "actor (same run, CPU time) | mapping us/point |",
             "|---|---|---|---|---|---|---|---|---|"]
    base = r["actor"]["faces_per_cpu_s"]
    for k in names:
        f = r[k]
        lines.append(f"| {k} | {'CM2' if k == 'actor' else 'CM1'} | {f['n_params']} | {f['n_points']} | "
                     f"{f['frame'][0]}x{f['frame'][1]} | {f['faces_per_s']:.0f} | {f['faces_per_cpu_s']:.0f} | "
                     f"{f['faces_per_cpu_s'] / base:.2f} | "
                     f"{f['mapping_us']:.0f} |")
    lines += ["", "On a loaded machine the wall-clock rate counts the time other jobs take the core; the CPU-time rate "
                  "is this process's own.",
              "", f"Every face at one point (what `facedisk disk` draws as the point moves): "
                  f"{r['all_faces_per_point_per_s']:.0f} points/s ({len(names)} faces each).", ""]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--_child":
        rate_child(sys.argv[2], int(sys.argv[3]))
    else:
        main()

"""Benchmark of the build and the tracking at scale (issue 15).

Measures, in one run, with the 3 000-frame build as the baseline:

- the sample actor repeated with sub-pixel shifts into one session of N frames (3 000, 12 000,
  51 000 by default): the time of ``facedisk landmarks import --npy`` of its N landmarks;
- ``facedisk build SESSION --report DIR`` of each in a fresh process: wall time, CPU time and peak
  resident memory (``wait4``'s ``ru_maxrss`` of that process), the stages' timings from the bundle,
  and the ratio of each time to the 3 000-frame build's (linear time: N / 3 000);
- tracking throughput (frames per second) of two sessions on a local Dask cluster of 1 and 2
  workers against the serial run (``track_sessions(..., scheduler=...)`` vs ``track_session``), and
  their landmarks' largest difference.

Usage::

    .venv/bin/python bench/bench_scale.py                       # 3 000, 12 000, 51 000; writes bench/results/scale.md
    .venv/bin/python bench/bench_scale.py --sizes 3000 6000 --no-track --no-write   # a quick look

The scaled videos and sessions are kept in ``--work`` (default ``/tmp/facedisk-scale``) and reused.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_videos"
PY = [sys.executable, "-m", "facedisk"]


# --------------------------------------------------------------------------- data
def copy_shift(copy: int) -> tuple[float, float]:
    """The (dx, dy) pixel shift of the ``copy``-th repetition of the sample actor (0: none)."""
    if copy == 0:
        return 0.0, 0.0
    rng = np.random.default_rng(copy)
    return tuple(float(v) for v in rng.uniform(-6.0, 6.0, 2))


def make_scaled(work: Path, n: int) -> Path:
    """``work/scale_N.mp4`` (the sample actor repeated with shifts), its landmarks ``.npy`` and truth.

    Returns the video's path; reuses the files when they are there.
    """
    import cv2

    video = work / f"scale_{n}.mp4"
    lm_path = work / f"scale_{n}_landmarks.npy"
    if video.is_file() and lm_path.is_file():
        return video
    with np.load(SAMPLE / "sample_actor_truth.npz", allow_pickle=False) as z:
        L0, act0, names = z["landmarks"].astype(np.float64), z["activations"], z["expressions"]
    n0 = len(L0)
    tmp = video.with_name(".tmp_" + video.name)
    writer = None
    L = np.empty((n, L0.shape[1], 2), np.float32)
    done = 0
    while done < n:
        copy = done // n0
        dx, dy = copy_shift(copy)
        M = np.float32([[1, 0, dx], [0, 1, dy]])
        cap = cv2.VideoCapture(str(SAMPLE / "sample_actor.mp4"))
        for i in range(min(n0, n - done)):
            ok, frame = cap.read()
            if not ok:
                raise OSError(f"{SAMPLE / 'sample_actor.mp4'}: ended at frame {i}")
            if copy:
                frame = cv2.warpAffine(frame, M, frame.shape[1::-1], flags=cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_REPLICATE)
            if writer is None:
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), 25, frame.shape[1::-1])
            writer.write(frame)
            L[done] = L0[i] + (dx, dy)
            done += 1
        cap.release()
    writer.release()
    tmp.replace(video)
    np.save(lm_path, L, allow_pickle=False)
    reps = np.arange(n) % n0
    np.savez(work / f"scale_{n}_truth.npz", landmarks=L, activations=act0[reps], expressions=names)
    return video


def run(cmd, *, log=None) -> dict:
    """Run ``cmd`` in a fresh process: wall and CPU seconds, peak RSS (MB) and its exit status."""
    t0 = time.perf_counter()
    with open(log or os.devnull, "w") as out:
        p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT)
        _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    rc = os.waitstatus_to_exitcode(status)
    if rc:
        tail = Path(log).read_text()[-2000:] if log else ""
        raise RuntimeError(f"{' '.join(map(str, cmd))}: exit {rc}\n{tail}")
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_mb": usage.ru_maxrss / 1024}


def session_for(work: Path, n: int) -> tuple[Path, dict]:
    """A session of the N-frame video with its landmarks imported by ``--npy`` (timed)."""
    video = make_scaled(work, n)
    session = work / f"scale_{n}.h5"
    for p in work.glob(f"scale_{n}.h5*"):
        p.unlink()
    run(PY + ["import", str(video), str(session)])
    imp = run(PY + ["landmarks", "import", str(session), "--npy", str(work / f"scale_{n}_landmarks.npy")],
              log=work / f"import_{n}.log")
    return session, imp


def build(work: Path, n: int, session: Path, *, report: bool) -> dict:
    """``facedisk build`` of the session in a fresh process; the bundle's stage timings."""
    bundle = work / f"scale_{n}.bundle.h5"
    cmd = PY + ["build", str(session), "--out", str(bundle), "--truth", str(work / f"scale_{n}_truth.npz")]
    if report:
        cmd += ["--report", str(work / f"report_{n}")]
    res = run(cmd, log=work / f"build_{n}.log")
    summary = json.loads(subprocess.run(PY + ["inspect", str(bundle), "--json"], capture_output=True, text=True,
                                        check=True, cwd=ROOT).stdout)
    res["timings"] = summary.get("build_timings_s", {})
    res["n_params"] = summary["n_params"]
    res["variance"] = sum(summary["appearance_model"]["variance_ratio"])
    return res


# --------------------------------------------------------------------------- tracking
def tracking_sessions(work: Path, n_frames: int, copies: int) -> list[Path]:
    """``copies`` sessions of the sample actor's first ``n_frames`` with its bootstrap frames among them."""
    from facedisk.capture import Session, import_landmarks, read_landmark_files

    video = work / f"track_{n_frames}.mp4"
    if not video.is_file():
        import cv2

        cap = cv2.VideoCapture(str(SAMPLE / "sample_actor.mp4"))
        writer = None
        for _ in range(n_frames):
            ok, frame = cap.read()
            writer = writer or cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 25, frame.shape[1::-1])
            writer.write(frame)
        writer.release()
    numbers, points, names = read_landmark_files(SAMPLE / "bootstrap", n_points=68)
    keep = numbers < n_frames
    base = work / f"track_{n_frames}.h5"
    for p in work.glob(f"track_{n_frames}*.h5*"):
        p.unlink()
    with Session.create(base, video=video, scheme="ibug68") as s:
        import_landmarks(s, numbers[keep], points[keep], names=[x for x, k in zip(names, keep) if k], source="bench")
    return [base] + [_copy_session(base, work / f"track_{n_frames}_{i}.h5") for i in range(1, copies)]


def _copy_session(src: Path, dst: Path) -> Path:
    import shutil

    for p in dst.parent.glob(dst.name + "*"):
        p.unlink()
    shutil.copy(src, dst)
    return dst


def _children_cpu() -> float:
    """CPU seconds of the finished child processes (pool workers, a closed local cluster's processes)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _landmarks(paths):
    from facedisk.capture import Session

    out = []
    for p in paths:
        with Session.open(p) as s:
            out.append(np.array(s.landmarks))
    return np.stack(out)


def tracking(work: Path, *, n_frames: int = 1500, copies: int = 2) -> dict:
    """Two sessions tracked serially, with a process pool per session, and on local Dask clusters of 1 and 2."""
    from facedisk.annotate import open_cluster, track_session, track_sessions

    base = tracking_sessions(work, n_frames, copies)
    fresh = [work / f"fresh_{i}.h5" for i in range(copies)]
    for b, f in zip(base, fresh):
        _copy_session(b, f)
    n_track = sum(int(np.isnan(_landmarks([p])[0]).all(axis=(1, 2)).sum()) for p in base)
    rows = {}

    def timed(name, fn):
        for b, f in zip(base, fresh):
            _copy_session(f, b)
        t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu()
        extra = fn() or {}
        wall = time.perf_counter() - t0
        rows[name] = {"wall_s": wall, "client_cpu_s": time.process_time() - c0, "workers_cpu_s": _children_cpu() - k0,
                      "fps": n_track / wall, **extra, "landmarks": _landmarks(base)}

    timed("serial (1 process)", lambda: [track_session(p, progress=False) for p in base] and None)
    timed("process pool, 2 workers per session",
          lambda: [track_session(p, workers=2, progress=False) for p in base] and None)
    for w in (1, 2):
        def on_dask(w=w):
            t0 = time.perf_counter()
            with open_cluster(workers=w) as cluster:
                up = time.perf_counter() - t0
                res = track_sessions(base, scheduler=cluster.client, progress=False)
            bad = [str(r) for r in res.values() if isinstance(r, Exception)]
            if bad:
                raise RuntimeError("; ".join(bad))
            return {"cluster_start_s": up}
        timed(f"Dask LocalCluster, {w} worker{'s' * (w > 1)}", on_dask)
    ref = rows["serial (1 process)"]["landmarks"]
    for r in rows.values():
        r["max_diff_px"] = float(np.nanmax(np.abs(r.pop("landmarks") - ref)))
    return {"n_frames": n_frames, "copies": copies, "n_tracked": n_track, "rows": rows}


# --------------------------------------------------------------------------- report
def _machine() -> str:
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}; "
            f"load average (1 min) {os.getloadavg()[0]:.1f}")


def write_results(path: Path, builds: dict, track: dict | None, argv) -> str:
    base = builds[min(builds)]
    lines = ["# Scale: the build up to 51 000 frames, tracking on Dask (issue 15)", "",
             "Command:", "", f"    .venv/bin/python bench/bench_scale.py {' '.join(argv)}", "",
             f"Machine: {_machine()}. Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. The 2-core "
             "machine is shared with other work: the times are wall times under that load, the ratios are "
             "against the 3 000-frame build of the same run.", "",
             "## Build (`facedisk build SESSION --report DIR`, one fresh process per size)", "",
             "The sample actor repeated with sub-pixel shifts (copy k shifted by a random (dx, dy) in +-6 px), "
             "its exact landmarks imported with `facedisk landmarks import --npy`.", "",
             "| frames | build wall (s) | x 3 000-frame | frames ratio | CPU (s) | peak RSS (MB) | appearance model (s) "
             "| control disk (s) | claim (s) | report (s) | modes | variance | `import --npy` (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in sorted(builds.items()):
        t = r["timings"]
        lines.append(f"| {n} | {r['wall_s']:.1f} | {r['wall_s'] / base['wall_s']:.2f} | {n / min(builds):.1f} | "
                     f"{r['cpu_s']:.1f} | {r['peak_mb']:.0f} | {t.get('appearance_model_s', 0):.1f} | "
                     f"{t.get('control_disk_s', 0):.1f} | {t.get('claim_s', 0):.1f} | {t.get('report_s', 0):.1f} | "
                     f"{r['n_params']} | {100 * r['variance']:.1f}% | {r['import']['wall_s']:.1f} |")
    big = builds[max(builds)]
    lines += ["", f"Largest against smallest: {max(builds)} frames in {big['wall_s'] / base['wall_s']:.2f}x the wall time "
              f"of {min(builds)} (the check: at most 20x), {big['cpu_s'] / base['cpu_s']:.2f}x its CPU time, for "
              f"{max(builds) / min(builds):.1f}x the frames; peak RSS at most {max(r['peak_mb'] for r in builds.values()):.0f} "
              "MB (the check: 2.5 GB)."]
    if track:
        lines += ["", f"## Tracking: {track['copies']} sessions of {track['n_frames']} frames "
                  f"({track['n_tracked']} frames to track)", "",
                  "| engine | wall (s) | frames/s | this process's CPU (s) | child processes' CPU (s) | cluster start (s) "
                  "| max difference to serial (px) |",
                  "|---|---|---|---|---|---|---|"]
        for name, r in track["rows"].items():
            start = f"{r['cluster_start_s']:.1f}" if "cluster_start_s" in r else ""
            workers = f"{r['workers_cpu_s']:.1f}" if r["workers_cpu_s"] > 0 else ""
            lines.append(f"| {name} | {r['wall_s']:.1f} | {r['fps']:.0f} | {r['client_cpu_s']:.1f} | {workers} | "
                         f"{start} | {r['max_diff_px']:.3g} |")
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    return text


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3000, 12000, 51000])
    ap.add_argument("--work", type=Path, default=Path("/tmp/facedisk-scale"))
    ap.add_argument("--no-report", action="store_true", help="build without --report")
    ap.add_argument("--no-track", action="store_true", help="skip the tracking part")
    ap.add_argument("--no-write", action="store_true", help="print, do not write bench/results/scale.md")
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    builds = {}
    for n in sorted(args.sizes):
        session, imp = session_for(args.work, n)
        builds[n] = {**build(args.work, n, session, report=not args.no_report), "import": imp}
        print(json.dumps({n: builds[n]}), flush=True)
    track = None if args.no_track else tracking(args.work)
    out = ROOT / "bench" / "results" / "scale.md"
    text = write_results(Path(os.devnull) if args.no_write else out, builds, track, argv)
    print(text)


if __name__ == "__main__":
    main()

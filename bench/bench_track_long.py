"""The held-out check's procedure at its scale: a 4000-frame PAL video, tracked through the command line.

    .venv/bin/python bench/bench_track_long.py

The held-out real video is long (thousands of frames at 720x576); talking-face-dev holds 1000. This
bench plays them forward, backward, forward, backward (4000 frames at 720x576, mp4v at 25 fps, cached
under /tmp) and runs what the check runs, as a user would, through ``python -m facedisk``: ``import``;
``suggest --n 20``; the suggested frames' truth imported (the person's annotations); ``track`` with one
worker, on a copy without coverage growth (the baseline of its cost), and on a copy with two workers;
``landmarks export``; ``review --json``; the listed frames' truth
imported (the person's corrections); ``track`` again.

Figures: each command's wall and CPU seconds (its worker processes included) and peak memory (of the
command and of its largest worker); the whole-process rate (frames tracked per wall second of
``track``: decoding, training, growth and writing included) beside the rate of decoding the same
video alone; mean NME (% of the pupil distance) and failures (> 8%) against the truth; whether one
and two workers give the same landmarks.

The content repeats (each frame four times), so 20 suggested frames are as dense on it as 20 on
talking-face-dev: this measures the procedure at scale (time, memory, the worker pool, the review
round), not accuracy on content no annotated frame resembles (``bench_track.py``'s protocols do).
Writes bench/results/track_long.md.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _talking_face as tfd

ROOT = Path(__file__).resolve().parents[1]
N_PLAYS = 4
N_ANNOTATED = 20

_MEASURED = """
import json, resource, sys
from facedisk.cli import main
rc = main(sys.argv[1:])
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"cpu": me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime,
                  "rss_mb": me.ru_maxrss / 1024, "worker_rss_mb": kids.ru_maxrss / 1024}), file=sys.stderr)
sys.exit(rc)
"""


def _order() -> np.ndarray:
    """The source frame of each frame of the long video (forward, backward, ...)."""
    one = np.arange(1000)
    return np.concatenate([one if k % 2 == 0 else one[::-1] for k in range(N_PLAYS)])


def _video(order) -> Path:
    path = tfd.CACHE / f"tfd_long_{len(order)}.mp4"
    if path.is_file():
        return path
    tfd.CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".part.mp4")
    writer = None
    for k in order:  # one frame at a time: this process stays small (its size would count in the commands')
        img = cv2.imread(str(tfd.TFD / "images" / f"franck_{k:05d}.jpg"))
        if writer is None:
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), 25, img.shape[1::-1])
        writer.write(img)
    writer.release()
    tmp.replace(path)
    return path


def _facedisk(*args) -> tuple[str, dict]:
    """Run one command; its stdout, wall seconds, CPU seconds and peak memory."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _MEASURED, *map(str, args)], capture_output=True, text=True,
                       check=False, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"facedisk {' '.join(map(str, args))}: exit {p.returncode}\n{p.stderr[-2000:]}")
    usage = json.loads(p.stderr.strip().splitlines()[-1])
    return p.stdout, {"wall": wall, **usage}


def _annotate(session, frames, order, folder) -> None:
    """The truth of ``frames`` imported as a person's landmarks (one .pts per frame)."""
    folder.mkdir()
    for k in frames:
        shutil.copy(tfd.TFD / "points" / f"franck_{order[k]:05d}.pts", folder / f"frame_{k:05d}.pts")
    _facedisk("landmarks", "import", session, "--pts", folder, "--scheme", "fgnet68")


def _errors(session, truth, tmp) -> np.ndarray:
    out = tmp / f"{Path(session).stem}.npy"
    _facedisk("landmarks", "export", session, "--npy", out, "--force")  # (after the pass, then after the review)
    return tfd.nme(np.load(out), truth)


def _decode_rate(video) -> float:
    cap = cv2.VideoCapture(str(video))
    t0, n = time.perf_counter(), 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n / (time.perf_counter() - t0)


def _row(name, u, n_tracked=None, e=None, scored=None, *, pool=False) -> str:
    rate = f"{n_tracked / u['wall']:.0f}" if n_tracked else ""
    acc = f"{e[scored].mean():.3f} / {100 * (e[scored] > 8).mean():.2f}" if e is not None else ""
    worker = f" / {u['worker_rss_mb']:.0f}" if pool else ""  # without a pool: a helper program's, not ours
    return f"| {name} | {u['wall']:.1f} | {u['cpu']:.1f} | {u['rss_mb']:.0f}{worker} | {rate} | {acc} |"


def main() -> None:
    if not tfd.TFD.is_dir():
        print(f"skipped: {tfd.TFD} not found (set FACEDISK_SHARED_DATA)")
        return
    order = _order()
    truth = np.stack([tfd.read_pts(tfd.TFD / "points" / f"franck_{k:05d}.pts") for k in range(1000)])[order]
    video = _video(order)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        s1, s2, s0 = tmp / "one.h5", tmp / "two.h5", tmp / "nogrowth.h5"
        _, u = _facedisk("import", video, s1)
        rows.append(_row("import", u))
        out, u = _facedisk("suggest", s1, "--n", N_ANNOTATED)
        rows.append(_row("suggest --n 20", u))
        anchors = [int(v) for v in out.split()]
        _annotate(s1, anchors, order, tmp / "annotated")
        for other in (s2, s0):  # the same session, made the same way (a session is its file and journal)
            _facedisk("import", video, other)
            _facedisk("landmarks", "import", other, "--pts", tmp / "annotated", "--scheme", "fgnet68")
        scored = np.ones(len(order), bool)
        scored[anchors] = False
        n_tracked = int(scored.sum())
        _, u = _facedisk("track", s1)
        e1 = _errors(s1, truth, tmp)
        rows.append(_row("track (1 worker)", u, n_tracked, e1, scored))
        _, u = _facedisk("track", s0, "--grow-rounds", 0)
        rows.append(_row("track --grow-rounds 0 (1 worker; the baseline: no coverage growth)", u, n_tracked,
                         _errors(s0, truth, tmp), scored))
        _, u = _facedisk("track", s2, "--workers", 2)
        e2 = _errors(s2, truth, tmp)
        rows.append(_row("track --workers 2", u, n_tracked, e2, scored, pool=True))
        same = bool(np.array_equal(np.load(tmp / "one.npy"), np.load(tmp / "two.npy"), equal_nan=True))
        out, u = _facedisk("review", s2, "--json")
        rows.append(_row("review --json", u))
        listed = [f["frame"] for f in json.loads(out)["frames"]]
        _annotate(s2, listed, order, tmp / "corrected")
        _, u = _facedisk("track", s2, "--workers", 2)
        e3 = _errors(s2, truth, tmp)
        rows.append(_row("after correcting the review list: track --workers 2", u, n_tracked - len(listed), e3,
                         scored, pool=True))
    decode = _decode_rate(video)
    head = (f"talking-face-dev played {N_PLAYS} times (forward, backward, ...): {len(order)} frames at 720x576, "
            f"mp4v. `suggest` picked {sorted(anchors)}; their truth is the person's annotation. The content "
            f"repeats, so this measures the procedure at scale, not accuracy on unseen content.")
    columns = ("| command | wall s | CPU s (workers included) | peak MB (command / largest worker, the pages it "
               "shares with the command counted in both) | frames tracked per wall second | mean NME % / failed % |")
    review = (f"- `review` listed {len(listed)} frames: {sorted(listed)}; the NME after the round is scored on "
              f"the same frames as the pass (the corrected ones included).")
    lines = ["# The check's procedure at scale: 4000 frames at 720x576 through the command line", "",
             "`.venv/bin/python bench/bench_track_long.py`", "", head, "", columns, "|---|---|---|---|---|---|",
             *rows, "",
             f"- Decoding the video alone (`cv2.VideoCapture`, 720x576 mp4v): {decode:.0f} frames per second.",
             f"- One and two workers give the same landmarks: {'yes' if same else 'NO'}.", review]
    text = "\n".join(lines) + "\n"
    (ROOT / "bench" / "results" / "track_long.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()

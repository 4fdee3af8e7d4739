"""Curation benchmarks: the quality gates against planted truth, their speed, and clear real video.

    .venv/bin/python bench/bench_gates.py [--quick]

Figures:
- precision and recall of every gate on the dev case (the sample actor with planted occluders,
  motion blur, a stretch leaving the frame, a dark stretch, a rolled stretch, rejected and
  low-confidence frames: ``facedisk.capture.render_occluded_sample``); precision ignores frames
  with another planted fault (a gate may rightly call those too);
- time per 1000 frames: measuring (decode + ``frame_features``) and the gates
  (``run_gates``), against decoding alone (the floor) in the same run;
- a 5000-frame database (the sample actor's 3000 frames and a 2000-frame dev case) created
  with ``Database.create``, end to end (goal: under 30 s on 2 cores);
- real video (talking-face-dev, 1000 frames with their true landmarks): the share of the clear
  frames each gate calls out (the false-positive rate), and the occlusion gate on the one
  stretch with a hand (frames 193-212: a finger on the jaw and chin, seen on the frames; the
  transitions 186-192 and 213-224 are not scored).
Writes bench/results/gates.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _database_data import make_dev_case, other_faults, precision_recall  # noqa: E402

from facedisk.capture import Database, Session, Status, read_pts  # noqa: E402

TALKING = ROOT.parent / "shared" / "data" / "talking-face-dev"
#: talking-face-dev's frames with a hand in front of the face (by eye), and the frames around them not scored.
TALKING_HAND, TALKING_UNSCORED = np.r_[193:213], np.r_[186:225]
GATES_SCORED = ("occlusion", "blur", "pose", "lighting", "outside", "status", "confidence")


def dev_case(tmp: Path, lines: list) -> None:
    case = make_dev_case(tmp / "dev")
    truth = case["truth"]
    t0 = time.perf_counter()
    db = Database.create(tmp / "dev.h5", [case["paths"]["session"]], progress=False)
    secs = time.perf_counter() - t0
    lines += ["## Dev case: planted faults (900 frames)", "",
              "| gate | planted | called | precision | recall |", "|---|---|---|---|---|"]
    for g in GATES_SCORED:
        p, r = precision_recall(db.failed[g], truth[f"flags_{g}"], other_faults(truth, but=g))
        lines.append(f"| {g} | {int(truth[f'flags_{g}'].sum())} | {int(db.failed[g].sum())} | {p:.2f} | {r:.2f} |")
    clamped = truth["flags_clamped"]
    lines += ["", f"clamped (a point 0.1-0.8 px past the image): {int(db.arrays['clamped'][clamped].sum())} of "
              f"{int(clamped.sum())} noted and kept; occluded frames left included: "
              f"{int((db.arrays['included'] & truth['flags_occlusion']).sum())}; database created in {secs:.1f} s", ""]


def speed(tmp: Path, lines: list, *, n_frames: int) -> None:
    """Decode-only floor, then the whole create, over a DB of the sample actor and a dev case."""
    from facedisk.model import run_gates

    sample = ROOT / "sample_videos"
    sessions = [_truth_session(sample / "sample_actor.mp4", sample / "sample_actor_truth.npz", tmp / "actor.h5")]
    if n_frames > 3000:
        from facedisk.capture import render_occluded_sample

        sessions.append(render_occluded_sample(tmp / "dev2", n_frames=n_frames - 3000, seed=1)["session"])
    t0 = time.perf_counter()
    total = 0
    for s in sessions:
        with Session.open(s) as sess, sess.source() as src:
            for _ in src:
                total += 1
    decode = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), _cpu()
    db = Database.create(tmp / "big.h5", sessions, progress=False)
    create, create_cpu = time.perf_counter() - t0, _cpu() - c0
    a = db.arrays
    t0 = time.perf_counter()
    run_gates(a["features"], a["landmarks"], a["status"], a["confidence"], (320, 320), layout=db.layout(),
              session=a["session"], frame=a["frame"])
    gates = time.perf_counter() - t0
    k = 1000 / total
    lines += [f"## Speed ({total} frames, {len(sessions)} sessions, 320x320)", "",
              "| stage | seconds | per 1000 frames |", "|---|---|---|",
              f"| decode only (the floor) | {decode:.1f} | {decode * k:.2f} |",
              f"| gates on arrays (`run_gates`) | {gates:.1f} | {gates * k:.2f} |",
              f"| `Database.create` end to end | {create:.1f} | {create * k:.2f} |",
              f"| `Database.create`, CPU seconds (this process and its measuring processes) | {create_cpu:.1f} | "
              f"{create_cpu * k:.2f} |", "",
              f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared); "
              f"create / decode: {create / decode:.1f}x; goal for 5000 frames: under 30 s "
              f"({'met' if create * 5000 / total < 30 else 'NOT met'})", ""]


def _cpu() -> float:
    """CPU seconds of this process and of its finished children."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _truth_session(video: Path, truth: Path, out: Path) -> Path:
    with np.load(truth) as z:
        L = z["landmarks"]
    with Session.create(out, video=video, overwrite=True) as s:
        s.set_landmarks(np.arange(len(L)), L, status=Status.TRACKED, source="truth",
                        confidence=np.full(len(L), 0.9, np.float32))
    return out


def clear_real(tmp: Path, lines: list) -> None:
    if not TALKING.is_dir():
        lines += ["## Real clear video", "", f"skipped: {TALKING} not found", ""]
        return
    pts = sorted((TALKING / "points").glob("*.pts"))
    L = np.stack([read_pts(p) for p in pts]).astype(np.float32)
    with Session.create(tmp / "talk.h5", video=TALKING / "images", scheme="fgnet68", overwrite=True) as s:
        s.set_landmarks(np.arange(len(L)), L, status=Status.TRACKED, source="truth",
                        confidence=np.full(len(L), 0.9, np.float32))
    t0 = time.perf_counter()
    db = Database.create(tmp / "talk_db.h5", [tmp / "talk.h5"], progress=False)
    secs = time.perf_counter() - t0
    clear = ~np.isin(np.arange(len(L)), TALKING_UNSCORED)
    lines += ["## Real video: talking-face-dev (1000 frames, true landmarks; a hand in frames 193-212)", "",
              f"| gate | share of the {int(clear.sum())} clear frames called out |", "|---|---|"]
    for g in ("occlusion", "blur", "pose", "lighting", "outside"):
        lines.append(f"| {g} | {100 * db.failed[g][clear].mean():.1f}% |")
    hand = db.failed["occlusion"][TALKING_HAND]
    lines += ["", f"the hand (frames 193-212): {int(hand.sum())} of {len(hand)} called occlusion; all frames called "
              f"occlusion: {int(db.failed['occlusion'].sum())}", "",
              f"included: {int(db.arrays['included'].sum())} of {len(L)} (duplicates thinned: "
              f"{int(db.failed['duplicate'].sum())}); created in {secs:.1f} s (720x576 JPEG)", ""]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="3000 frames for the speed figure instead of 5000")
    args = ap.parse_args()
    lines = ["# Curation: quality gates", "", "`.venv/bin/python bench/bench_gates.py`", ""]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        dev_case(tmp, lines)
        clear_real(tmp, lines)
        speed(tmp, lines, n_frames=3000 if args.quick else 5000)
    text = "\n".join(lines)
    print(text)
    out = ROOT / "bench" / "results" / "gates.md"
    out.write_text(text + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()

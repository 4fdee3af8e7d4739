"""Benchmark of the frames suggested for annotation: how well the tracker does from them.

A person annotates the frames ``facedisk suggest`` lists, and the tracker is trained on those alone,
so the suggestion decides what the person-specific model can fit. Each row tracks a whole video from
20 frames annotated with their truth (``track_frames``, the defaults) and scores the other frames (on
talking-face-dev also from 10 and 5, as sparse as 20 on a video of 2000 or 4000 frames: ``--sparse``):

* **evenly spaced** (the baseline): 20 frames at equal steps, the first at five offsets (the "seeds");
* **k-means** (the last stop's suggestion, carried here): k-means on :func:`frame_features` (each
  frame downsampled to 24 x 18, contrast-normalised), the frame nearest each centre, five k-means seeds;
* **stretches** (now, :func:`suggest_frames`): one frame in each of 20 equal stretches, the least like
  those picked before it among the stretch's typical frames, five seeds (the stretches' bounds shifted).

Videos: talking-face-dev frames 0-999 at 360x288 (real; FGNet-68 truth, NME over the pupil distance)
and the shipped sample actor (3000 synthetic frames, exact truth; NME over the eye-centre distance).
The suggestion's own time (decoding the session, the features, the choice) is beside each.

Reading (first run, 2026-12-16): the last stop's k-means was worse than even spacing on both videos
(0.595 against 0.538 on talking-face-dev, 0.363 against 0.325 on the sample actor): it clusters frames
by looks and leaves long stretches with no annotated frame (175 and 556 frames), where the tracker
runs far from anything it was trained on. Stretches bound that gap (two stretches at most) and, inside
each, take the frame least like those picked: on the sample actor, whose expressions come in runs that
even spacing steps over, 0.74x the even spacing's error (p95 1.16 -> 0.65); on talking-face-dev, 1.03x
(a talking face's odd frames are its extremes, and a stretch's typical frame serves its neighbours a
little better). Measured on the way (scratch runs, same two videos, five seeds): crops of the face
found by a detector instead of whole frames (Haar boxes every frame, median-smoothed: 0.525 / as even
spacing; dlib's boxes: 0.697 on talking-face-dev: the crops follow the detector's jitter, not the
face); k-means with time as one more feature (0.54-0.60, either way by its weight); the stretch's
typical frames cut at the 75th or no percentile, with the first pick by spread instead of the most
typical frame (0.530 / 0.540 and 0.218 / 0.188, the sample actor in the eye-corner distance's units,
against 0.547 / 0.155 at the 90th; the most typical frame first: 0.558 / 0.167).

Sparser annotations (second run, 2026-12-16, talking-face-dev): from 10 frames the stretches do best,
0.716 against 0.868 evenly spaced (0.83x) and 0.821 for k-means, and vary least with the seed
(0.705-0.741). From 5 they do worst: 1.693 against 1.527 and 1.502, and 1.27% of frames failed, all in
the laugh of frames 30-92: five stretches of 200 frames leave gaps up to two stretches long (373
frames); in the seeds that fail, the first stretch (0-322 or 0-369) takes frame 272 or 269, farther
from the frames picked before it than any of the laugh's typical frames (39 of its 63). Picking only in
the middle half of each stretch (scratch runs, five seeds) bounds the gaps less than that suggests
(327) and moves the error both ways: 1.626 from 5 with 1.03% failed, 0.778 from 10, 0.539 from 20,
0.238 on the sample actor; not kept.

Third run (2026-12-16): the first pick is the most varied stretch's most typical frame, no longer the
video's most typical frame, which took the place of its stretch's own pick whatever that stretch shows.
From 20 frames 0.553 (was 0.556) on talking-face-dev and 0.219 (0.241; p95 0.50, was 0.65) on the
sample actor; from 10, 0.736 (0.716); from 5, 1.630 (1.693) with 0.50% of frames failed (1.27%), still
behind even spacing (1.527, none failed); the longest gap between suggested frames is 333 frames, 200
evenly spaced.

Fourth run (2026-12-16): the same rule; the tracker now fits gradient channels at its finest level
(docs/tracking.md). From 20 frames 0.545 on talking-face-dev (even spacing 0.528, k-means 0.584) and
0.202 on the sample actor (0.278, 0.308; p95 0.47); from 10, 0.711 (0.834, 0.775); from 5, 1.609 with
0.90% of frames failed (1.507 with none, 1.475 with 0.40%): from 5 frames the suggestions still lose to
even spacing.

Fifth run (2026-12-16): the same rule; the tracker's gradient channels now lie along the reference
frame's axes (docs/tracking.md). From 20 frames 0.545 on talking-face-dev (even spacing 0.529, k-means
0.585) and 0.197 on the sample actor (0.272, 0.305; p95 0.46); from 10, 0.712 (0.834, 0.776); from 5,
1.610 with 0.76% of frames failed (1.512 with none, 1.474 with 0.18%).

usage: .venv/bin/python bench/bench_suggest.py [--seeds 5] [--sparse 10 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _talking_face as tfd  # noqa: E402
from bench_aam import load_sample_actor  # noqa: E402

from facedisk.annotate import frame_features, suggest_frames, track_frames  # noqa: E402
from facedisk.capture import Session  # noqa: E402

N_ANCHORS = 20
#: The sparser annotations also measured on talking-face-dev (``--sparse``).
SPARSE = (10, 5)


def _eye_nme(pred, truth):
    """Per frame, % of the iBUG-68 eye-centre distance."""
    iod = np.linalg.norm(truth[:, 36:42].mean(1) - truth[:, 42:48].mean(1), axis=1)
    return 100 * np.linalg.norm(pred - truth, axis=2).mean(1) / iod


def _talking_face(tmp: Path):
    """(session path, frames, truth, nme) of talking-face-dev at 360x288 (frames written as PNG, lossless)."""
    bgr, _, truth, _ = tfd.load()
    folder = tmp / "tfd_frames"
    folder.mkdir(exist_ok=True)
    for k, img in enumerate(bgr):
        cv2.imwrite(str(folder / f"frame_{k:05d}.png"), img)
    Session.create(tmp / "tfd.h5", video=folder, scheme="fgnet68").close()
    return tmp / "tfd.h5", np.ascontiguousarray(bgr), truth.astype(np.float64), tfd.nme


def _sample_actor(tmp: Path):
    """(session path, frames, truth, nme) of the shipped sample actor (3000 frames, exact truth; bench_aam's
    loader)."""
    sample = HERE.parent / "sample_videos"
    loaded = load_sample_actor(sample)
    if loaded is None:
        raise SystemExit(f"bench_suggest: error: {sample}: no sample_actor.mp4 with its truth")
    frames, truth = loaded
    Session.create(tmp / "actor.h5", video=sample / "sample_actor.mp4", scheme="ibug68").close()
    return tmp / "actor.h5", np.stack(frames), truth, _eye_nme


def _score(frames, truth, nme, anchors):
    res = track_frames(frames, {int(k): truth[k] for k in anchors}, progress=False)
    scored = np.ones(len(truth), bool)
    scored[list(anchors)] = False
    e = nme(res.landmarks, truth)[scored]
    return float(e.mean()), float(np.percentile(e, 95)), float(100 * np.mean(e > 8.0))


def _last_stop_kmeans(X, n, seed):
    """The last stop's suggestion: Lloyd's k-means (k-means++ seeding) of the rows, the row nearest each centre."""
    rng = np.random.default_rng(seed)
    X = np.asarray(X, np.float32)
    x2 = (X ** 2).sum(axis=1)
    C = [X[rng.integers(len(X))]]
    d2 = ((X - C[0]) ** 2).sum(axis=1)
    for _ in range(1, n):
        C.append(X[rng.choice(len(X), p=d2 / d2.sum())])
        d2 = np.minimum(d2, ((X - C[-1]) ** 2).sum(axis=1))
    C, labels = np.asarray(C), np.zeros(len(X), np.int64)
    for it in range(50):
        new = np.argmin(x2[:, None] - 2 * X @ C.T + (C ** 2).sum(axis=1)[None], axis=1)
        if it > 0 and np.array_equal(new, labels):
            break
        labels = new
        for j in range(n):
            if (labels == j).any():
                C[j] = X[labels == j].mean(axis=0)
    picks = []
    for j in range(n):
        m = np.flatnonzero(labels == j)
        if m.size:
            picks.append(int(m[np.argmin(((X[m] - C[j]) ** 2).sum(axis=1))]))
    return np.sort(np.asarray(picks))


def _evenly(n_frames, n, seed, n_seeds):
    step = n_frames / n
    return np.minimum((np.arange(n) * step + step * seed / n_seeds).astype(int), n_frames - 1)


def _strategies(path, frames, n, n_seeds):
    """{label: [(anchors, seconds) per seed]} for ``n`` annotated frames."""
    out = {"evenly spaced (baseline)": [(_evenly(len(frames), n, s, n_seeds), 0.0) for s in range(n_seeds)]}
    t = time.process_time()
    whole = frame_features(frames)
    t_whole = time.process_time() - t
    rows = []
    for s in range(n_seeds):
        t = time.process_time()
        rows.append((_last_stop_kmeans(whole, n, s), t_whole + time.process_time() - t))
    out["k-means (last stop)"] = rows
    rows = []
    for s in range(n_seeds):
        t = time.process_time()
        rows.append((suggest_frames(path, n=n, seed=s), time.process_time() - t))
    out["stretches (now)"] = rows
    return out


def _table(name, frames, truth, nme, strategies, n, n_seeds):
    lines = [f"### {name} ({len(frames)} frames, {frames.shape[2]}x{frames.shape[1]}), {n} annotated", "",
             "| anchors | " + " | ".join(f"seed {s}" for s in range(n_seeds)) + " | mean NME | mean p95 | failed | "
             "longest gap | suggestion, CPU s |", "|---" * (n_seeds + 6) + "|"]
    means = {}
    for label, rows in strategies.items():
        scores = [_score(frames, truth, nme, a) for a, _ in rows]
        gaps = max(int(np.diff(np.concatenate([[0], np.sort(a), [len(frames) - 1]])).max()) for a, _ in rows)
        m = [s[0] for s in scores]
        means[label] = float(np.mean(m))
        lines.append(f"| {label} | " + " | ".join(f"{v:.3f}" for v in m) + f" | **{np.mean(m):.3f}** | "
                     f"{np.mean([s[1] for s in scores]):.2f} | {np.mean([s[2] for s in scores]):.2f}% | {gaps} | "
                     f"{np.mean([t for _, t in rows]):.1f} |")
        print(lines[-1], flush=True)
    base, now, last = (means[k] for k in ("evenly spaced (baseline)", "stretches (now)", "k-means (last stop)"))
    lines += ["", f"stretches vs evenly spaced: {now / base:.2f}x the error; vs the last stop's k-means: "
              f"{now / last:.2f}x.", ""]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5,
                    help="seeds: of the k-means, and offsets of the stretches and of the even spacing")
    ap.add_argument("--sparse", type=int, nargs="*", default=list(SPARSE), metavar="N",
                    help=f"also talking-face-dev from N annotated frames, as sparse as {N_ANCHORS} on a longer video "
                         "(default: %(default)s)")
    args = ap.parse_args()
    if not tfd.TFD.is_dir():
        raise SystemExit(f"bench_suggest: error: {tfd.TFD}: no such folder (the shared face data)")
    cv2.setNumThreads(1)
    out = ["# Suggested frames benchmark (`bench/bench_suggest.py`)", "",
           f"Command: `.venv/bin/python bench/bench_suggest.py --seeds {args.seeds}"
           f"{' --sparse ' + ' '.join(map(str, args.sparse)) if args.sparse else ' --sparse'}`; {os.cpu_count()} CPU "
           f"cores, OpenCV {cv2.__version__}. Mean NME of the tracked frames (all but the annotated ones), per seed; "
           "p95 and failures (> 8%) averaged over the seeds; the longest run of frames without an annotated one.",
           ""]
    with tempfile.TemporaryDirectory() as tmp:
        for name, load in (("talking-face-dev", _talking_face), ("sample actor", _sample_actor)):
            path, frames, truth, nme = load(Path(tmp))
            for n in [N_ANCHORS] + (list(args.sparse) if name == "talking-face-dev" else []):
                out += _table(name, frames, truth, nme, _strategies(path, frames, n, args.seeds), n, args.seeds)
    out += [__doc__.split("\n\n", 1)[1].split("usage:")[0].strip()]
    results = HERE / "results"
    results.mkdir(exist_ok=True)
    (results / "suggest.md").write_text("\n".join(out) + "\n")
    print(f"wrote {results / 'suggest.md'}")


if __name__ == "__main__":
    main()

"""Benchmark of the AAM tracker on talking-face-dev at 360x288 (one core), with its peers.

Protocol (issue 6): 1000 real frames of a talking face, downscaled to 360x288; 20 ground-truth
frames (every 50th: 0, 50, ..., 950) are the only training data and are given as annotations;
every other frame is tracked from the previous one and scored by the point-to-point error
normalised by the pupil distance (FGNet points 31 and 36): mean and median NME, failures (NME > 8%).

Rows:
* ours, session protocol: :func:`facedisk.annotate.track_frames` (forward and backward from every annotated
  frame, failure detection and re-initialisation), one process;
* ours, forward only: the same tracker, each frame from the previous one, frames 1..999 in order;
* ours from the video file: decoding included (the session path);
* menpofit 0.7.1 HolisticAAM + Wiberg / ProjectOut (separate venv, ``bench/setup_peers.sh``), same
  training frames, forward only, run in a subprocess on the first ``--peer-frames`` frames;
* baseline: the mean shape placed in the Haar face detector's box (placement learnt on the 20 frames);
* the hard cases (``bench/_track_cases.py``): anchors without the most extreme shapes; anchors without a
  head-tilt cluster on every 2nd frame (the protocol that loses runs), one pass, coverage growth and
  one review round; the sample actor's development cases.

Speed is the frames fitted per second of tracking (training excluded, shown apart) and its ratio
to plain decoding of the same 360x288 video (MJPG AVI written from the frames) in the same run.

usage: .venv/bin/python bench/bench_track.py [--peer-frames N] [--no-peers] [--peers-python PATH]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import _talking_face as tfd  # noqa: E402

RESULTS = HERE / "results" / "track.md"

NOTES = """## Method (ours) and what was tried

`model.AAMFitter` (defaults of `facedisk.model.FitterOptions`): inverse-compositional Lucas-Kanade with
the appearance projected out; similarity pose over a 10-mode PCA shape model orthogonal to it; the
mean texture, a constant and all 18 appearance modes of the 20 frames projected out (gain/bias
invariant); 3 levels (image octaves 2, 1, 0 with reference frames of 1.0, 1.0 and 0.6 times the face
size there: about 1200, 4100 and 5900 pixels, a 2-pixel ring outside the face outline included);
precomputed steepest-descent images and Hessian; composition on the mesh vertices with their mean
triangle Jacobians (linear in p, precomputed); pixel positions `u + G p` (dense, float32) and one
`cv2.remap` per iteration; tracking starts at octave 1 from the previous frame, at most 4 + 3
iterations, stop when no vertex moves 0.05 px; only the face region of each frame is converted and
blurred. Failure detection: residual over max(0.08, 4x the run's recent median), shape beyond 2.5
sqrt(k) Mahalanobis, scale jump over 15%; re-initialisation: a robust (Huber) fit from the previous
shape, a 3x3 grid of starts around the last good shape and the Haar detector's boxes, best residual
wins. Confidence: log error regressed on log residual over held-out annotated frames (4 folds,
perturbed starts), mapped to [0, 1]. Larger faces use the same levels one octave up per doubling
of the face size past ~140 px (the 720x576 originals, frames 201-399 from one annotation: 0.58% mean
at about 320 frames per CPU second).

Development sweep (forward-only protocol, same data; mean NME %, CPU frames/s, with 8 appearance
modes unless said): baseline 0.779 / 545; 4 modes 0.926; 14 modes 0.635; **18 modes 0.608** (kept);
18 + 16 shape modes 0.617; 18 + 10 shape modes 0.605 / 617 (kept); no ring outside the outline 0.826;
ring 4 px 0.780; blur 0.4 0.772, 1.0 0.785; finest frame 0.8 x face 0.772 (-20% speed); more
iterations (8, 6, 6, tol 0.02) 0.778 (-30% speed); Huber-robust residual at the finest level 0.600
(half the speed: used only for re-initialisation). A simultaneous-style refinement (2 more
iterations at the finest level whose Jacobian uses the gradient of the current appearance
reconstruction instead of the mean texture's, still projected out): 0.644, worse than plain
project-out (0.605), so not kept. Much of the remaining error is the ground truth's own jitter:
frame 0 -> 1 of the truth jumps 2.2 px on average, 10.7 px at most, and frames 1-4 are our worst.

The protocol that loses runs (issue 14; `_track_cases.tilt_held_out`): no protocol above fails a frame,
so the anchors also avoid a cluster of head tilts (eye-line roll below the 50th or 60th percentile: the
first half of the video, one backward run of ~250 frames from the first anchor) and only every 2nd frame
is tracked (2x the motion). There the tracker loses runs the way the held-out video did, but mostly
without flagging a failure: it tracks on into a wrong minimum at a confidence near 0.1 (the unseen shape
is beyond the shape model's bounds on every frame, so the failure tests cannot tell the lost frames from
the merely unusual ones). Recovery therefore also takes runs of confidence below `recover_below` (0.2)
as lost: a probe at the run's worst residual, fitted from every level of the pyramid from the hypotheses,
must beat the tracked fit (more confident, no farther outside the bounds than it or 1.25 times them),
and the run is tracked again from it each way (the unit's confident residuals as the failure tests'
reference: without it a fresh run failed every frame on the residual floor) until 3 frames in a row are no
better. At p50 this removes both failed runs (2.50% -> 0.00%).

Where the rest of the tilt protocols' error is (second round): not in tracking. On the held-out frames a fit
started from the true shape lands where the tracker does (p60, every 5th of frames 0-255: 4.03% from the
truth, 4.08% tracked), so no start, probe or meeting point can do better with that model. Two limits make
it: (1) the shape clamp. The truth of these frames lies 20-400 standard deviations out along the modes
of 20 anchors (10 of them consecutive frames), while a fit is clipped at 3; clipped, the projection of
the truth alone is 3.3% off. So a fit that fails is now first fitted again from the previous shape with
the shape clipped at `wide_clamp` = 10 standard deviations, judged against bounds scaled alike, and the
run goes on fitting that wide until a fit is inside the bounds again; only if the wide fit fails is the
frame re-initialised (the tilted frames were re-initialised on nearly every frame: the hard protocols
run 3-6x faster). Measured, with growth off: clamp 5 / 8 everywhere (p50 1.23 / 1.15, p60 1.86 / 1.82,
extremes 0.82 / 0.73, but 29 and 15 frames per CPU second and the standard protocol 0.608 / 0.610 at half
the speed); the wide fit on a failure only, 6 / 10 / 20 / 50 (p50 1.26 / 1.20 / 1.14 / 1.14, p60 1.82 /
1.73 / 1.69 / 1.67 with 1.9 / 1.0 / 2.1 / 2.1% failed). 10 is kept: the failures are lowest there, and
a wider clamp trusts the data's linear shapes (its truth is itself an AAM track) more than a person's
video would allow. (2) The appearance: from the truth, even unclamped, the laugh (p60 frames 15-48)
fits at 5-7% (robust or not): its open mouth and teeth are in no anchor. Only coverage growth (or a
correction) adds that. Coverage growth is now on (2 rounds) but acts only where a unit holds a failed
frame or 3 frames in a row below confidence 0.5 (`grow_below`): the frames added in earlier rounds are kept (their
shapes re-tracked), the confidence is calibrated on a person's frames only (a tracked frame is its own
label), and only those runs are tracked again, from 25 frames either side (the rest of their gap keeps its fit;
tracking the whole gap again instead: the tilt protocols within 1%, and bench_track_long's 4000-frame session
33.4 s instead of 29.9). A video without such a run is returned bit for bit
(the demo, the standard and extremes protocols). Measured and not kept: a shape-sigma floor (5% of the
first mode: p60 1.50 / 0.21% failed but extremes 0.74 -> 0.93, standard 0.605 -> 0.612; 1%: no effect);
growth candidates judged by their lowest confidence over the rounds (p60 1.52 -> 1.79); candidates from
confidence 0.8 or 0.95 instead of 0.9, weights 0.25 or 1.0 instead of 0.5 (all worse at p60); more rounds
(no new candidates after 2). The p60 laugh run (6-8 frames) comes and goes with these choices: only a
correction removes it for sure (the review list hits it).

Third round: the modes' deviations, not the clamp. Most of the clip's loss was the deviations it is
counted in: the anchors leave out the video's extremes, and the talking face's truth lies in 9 linear
modes whose last four vary 6-30 times more over the video than over the anchors (at p60, every 2nd
frame). Clipped at 3 of those, the truth's own projection is 1.9% off (2.8% on the held-out frames);
with each mode's deviation floored at 3% of the face's RMS radius per point (`FitterOptions.min_mode_std`,
the default now), 0.07% (0.11%). The floor counts in the Mahalanobis failure test too. Measured, beside
the last stop's tracker (no floor; wide fits and growth as now) in the rows above: failures at p60
1.46% -> 0, p50 1.063 -> 1.049, unseen extremes 0.735 -> 0.707, both review rounds better (p60 0.590
-> 0.542); worse: p60's mean 1.522 -> 1.587, the standard protocol 0.605 -> 0.612 (3 frames fall below
confidence 0.5, so growth runs there: half the whole process's speed). On four more variants of the
tilt protocol (scratch runs, same code; no floor -> floor: every 3rd frame p60 1.97% / 4.78% failed ->
1.68% / 0; p55 1.36 / 1.04 -> 1.23 / 0; p65 1.52 / 1.04 -> 1.53 / 0; every frame p60 1.68 / 0.71 -> 1.80
/ 0) the failures go every time, the mean goes either way. Floors of 2% / 4%: p60 1.64 / 1.58, p65 at
2% keeps 0.83% failed. Measured and not kept: the floor in wide fits only (extremes 0.735 -> 0.843).
What one pass still lacks at p50 (1.049%) is the model's, not the tracking's: the laugh (frames 15-46
there, 3-5%, and 2 more frames over 3%) is 27% of the error sum; the other held-out frames, fitted
from their true shapes, land at 1.22% where the tracker lands at 1.21% (every 3rd of them; from the
coarsest level or with 4x the iterations alike). Only frames of those expressions in the model (a correction) move them.

Fourth round: the image channels. The finest level now fits the grey levels and their gradient (x, y),
smoothed at 2 px and divided by its RMS over a 13-pixel box, times 40 (`FitterOptions.features`, after
feature-based AAMs, Antonakos et al. 2015); the rows of the last stop's tracker above fit the grey levels
alone (`features="grey"`), the rest as now. Fitted from the true shapes on the p50 protocol (held-out
frames outside the laugh / the laugh / ordinary frames, as in docs/tracking.md): 1.221 / 3.615 / 0.452 ->
1.174 / 2.853 / 0.435; the standard protocol, every 3rd frame, 0.606 -> 0.579. Tried on the way (same
fits): the channels at every level (1.175 / 2.819 / 0.434: no better, and slower: the coarser levels'
fits sample three channels too), at the coarser levels only (1.219 / 3.558: nothing), smoothing 0.5-4 px, weights
20-80, raw gradients, orientations alone, orientation-binned magnitudes (each worse on one set at least).
The failure tests read the grey channel's residual, so their floors keep their meaning (the three
channels' residual is 1.45x the grey one on the same fits).

Fifth round: the gradient channels along the frame's axes. The gradient (x, y) is the image's; each
sample's is now turned by the pose's rotation into the reference frame's axes, and each training
frame's by its rotation from the mean shape (`FitterOptions.gradient_axes="frame"`, the default; the
rows of the last stop's tracker above keep the image's axes, `"image"`). Along the image's axes a head
tilted further than the anchors changes the channels, which the grey levels are not: 10 real frames
turned by 15 degrees and fitted from their truth land 28-32% further off than upright (now within 1%),
and the head-roll case above (up to 20 degrees between upright anchors) goes 0.800% -> 0.590%. On the
video as it is, the tilts lie within the anchors' and the standard protocol stays at 0.587%; the tilt
protocols gain 0.5-1.2%. Cost: one `cv2.transform` of the sampled pixels, 2-3% of the fitting loop.
The same holds for the face's size: the channels' smoothing and boxes, the blur and the reference
frames are in pixels, so a face smaller than the anchors' changes the texture. A fit near a given
shape (tracking) now resizes the image region where the face is smaller or larger than every anchor's
by more than 7%, to the nearest anchor size (`FitterOptions.scale_band=0.1`, log2; the last stop:
`inf`). Fitted from the truth, frames scaled by 0.7 land 26% further off without it, 2% with it; in the
pose cases above, the face down to 0.71 of its size between the anchors 0.684% -> 0.600%, up to 1.41
0.602% -> 0.590%. On talking-face-dev the face's size stays within the anchors' range, so nothing is
resized there; on the sample actor 10 frames of 500 are. The sample actor's cases move by up to 5%
(fast motion 2.18 -> 2.28%, the hand 1.88 -> 1.89%): without coverage growth they are the same to the
digit either way, so it is growth's choice of frames (319 or 320, 443 or 445) that moves them.
Measured and not kept in the same round (scratch runs): the appearance modes weighed as in a
probabilistic PCA (Bayesian AAM), worse at every strength; the gradient weight 60, better on the tilt
protocols, worse on unseen extremes and the standard protocol (docs/tracking.md).

Sixth round: coverage growth tracks again only the lost runs and 25 frames either side of each, within
its gap (`Tracker.from_estimate(grow_margin=25)`), not the whole gap: the rows of the last stop's fitter
above grow the same way. Scratch runs of the same code, whole gaps / the runs (one pass, mean NME %):
tilts below p50 0.999 / 0.992, p55 1.131 / 1.135, p60 1.314 / 1.324, p65 1.322 / 1.329, the standard
protocol 0.587 / 0.587, unseen extremes 0.704 / 0.704; the 4000-frame session of bench_track_long.py
tracks 417 frames again instead of its 8 gaps, 33.4 s -> 29.9 s for the whole command.
"""


def _scores(pred, truth, mask):
    e = tfd.nme(pred[mask], truth[mask])
    finite = np.isfinite(e)
    e = np.where(finite, e, np.inf)
    ok = e <= 8.0
    return {"mean": float(np.mean(e[finite])) if finite.all() else float("inf"),
            "mean_ok": float(np.mean(e[ok])) if ok.any() else float("nan"),
            "median": float(np.median(e)), "fail": float(100 * np.mean(e > 8.0)), "max": float(np.max(e)),
            "n": int(mask.sum()), "nme": e}


class _Clock:
    """Wall and process CPU time of a block."""

    def __enter__(self):
        self.w, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w, time.process_time() - self.c


def _forward_only(tracker, frames, truth, train):
    """Each frame from the previous result; annotated frames reset to their truth."""
    is_train = np.zeros(len(frames), bool)
    is_train[train] = True
    pred = np.full(truth.shape, np.nan)
    n_fit = 0
    t_fit = c_fit = 0.0
    k = 0
    while k < len(frames):
        if is_train[k]:
            pred[k] = truth[k]
            k += 1
            continue
        j = k
        while j < len(frames) and not is_train[j]:
            j += 1
        with _Clock() as ck:
            S, *_ = tracker.run((frames[i] for i in range(k, j)), pred[k - 1])
        t_fit += ck.wall
        c_fit += ck.cpu
        pred[k:j] = S
        n_fit += j - k
        k = j
    return pred, n_fit / t_fit, n_fit / c_fit


def _baseline(tracker, frames, truth, train):
    det = tracker.detector
    pred = np.full(truth.shape, np.nan)
    last = None
    ck = _Clock().__enter__()
    for k in range(len(frames)):
        g = cv2.cvtColor(np.asarray(frames[k]), cv2.COLOR_BGR2GRAY)
        cands = det.shapes(g)
        if cands:
            if last is not None and len(cands) > 1:  # the box nearest the previous one
                cands.sort(key=lambda s: np.linalg.norm(s.mean(0) - last.mean(0)))
            last = cands[0]
        pred[k] = last if last is not None else np.nan
    ck.__exit__()
    return pred, len(frames) / ck.wall, len(frames) / ck.cpu, det.n_learnt


def _peer(python, algo, n_frames, train):
    out = Path(tfd.CACHE) / f"peer_{algo}_{n_frames}.npz"
    train_file = Path(tfd.CACHE) / "train_idx.npy"
    np.save(train_file, np.asarray(train))
    cmd = [python, str(HERE / "_peer_menpofit.py"), str(tfd.CACHE / "tfd_1000_0.5_grey.npy"),
           str(tfd.CACHE / "tfd_1000_0.5_lm.npy"), str(train_file), str(n_frames), algo, str(out)]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PYTHONWARNINGS="ignore")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"menpofit {algo} failed:\n{proc.stderr[-2000:]}")
    d = np.load(out)
    n_fit = float(d["n_fit"])
    return (d["pred"], n_fit / float(d["t_fit"]), n_fit / float(d["c_fit"]), float(d["t_train"]),
            time.perf_counter() - t0)


def _examples(bgr, pred, truth, errors, frames, path):
    """A strip of frames with the truth (red) and ours (green), each titled with its NME."""
    tiles = []
    for k in frames:
        im = cv2.resize(np.ascontiguousarray(bgr[k]), None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
        for pts, col in ((truth[k], (0, 0, 255)), (pred[k], (0, 255, 0))):
            for x, y in pts:
                cv2.circle(im, (int(round(2 * x + 0.5)), int(round(2 * y + 0.5))), 2, col, -1, cv2.LINE_AA)
        lo = np.floor(truth[k].min(0) * 2 - 30).astype(int).clip(0)
        hi = np.ceil(truth[k].max(0) * 2 + 30).astype(int)
        crop = cv2.resize(im[lo[1]:hi[1], lo[0]:hi[0]], (260, 300))
        cv2.putText(crop, f"frame {k}: {errors[k]:.2f}%", (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 2)
        tiles.append(crop)
    cv2.imwrite(str(path), np.concatenate(tiles, axis=1))


def _sample_actor(tmp):
    """The stable command chain on the shipped sample actor, scored against its exact truth.

    Returns None when the sample has not been generated.
    """
    from facedisk.cli import main as cli

    sample = HERE.parent / "sample_videos"
    video, truth_npz, boot = sample / "sample_actor.mp4", sample / "sample_actor_truth.npz", sample / "bootstrap"
    if not (video.is_file() and truth_npz.is_file() and boot.is_dir()):
        return None
    tmp = Path(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    ses, npy = tmp / "sample.h5", tmp / "sample_tracked.npy"
    for f in (ses, npy):
        if f.exists():
            f.unlink()
    for argv in (["import", str(video), str(ses), "--force"], ["landmarks", "import", str(ses), "--pts", str(boot)]):
        if cli(argv) != 0:
            raise RuntimeError(f"facedisk {' '.join(argv)} failed")
    with _Clock() as ck:
        if cli(["track", str(ses)]) != 0:
            raise RuntimeError("facedisk track failed on the sample actor")
    if cli(["landmarks", "export", str(ses), "--npy", str(npy)]) != 0:
        raise RuntimeError("facedisk landmarks export failed")
    from facedisk.capture import Session, Status

    with Session.open(ses) as s:
        manual = s.status == int(Status.MANUAL)
        it = s.iterations[-1]
    got = np.load(npy, allow_pickle=False).astype(np.float64)
    truth = np.load(truth_npz, allow_pickle=False)["landmarks"].astype(np.float64)
    iod = np.linalg.norm(truth[:, 36:42].mean(1) - truth[:, 42:48].mean(1), axis=1)  # iBUG eye centres
    e = 100 * np.linalg.norm(got - truth, axis=2).mean(1) / iod
    e = e[~manual]
    e = np.where(np.isfinite(e), e, np.inf)
    return {"n": int(e.size), "mean": float(e.mean()), "median": float(np.median(e)),
            "fail": float(100 * np.mean(e > 8)), "max": float(e.max()), "fps": float(it["frames_per_second"]),
            "wall_s": ck.wall, "n_annotated": int(manual.sum()), "n_frames": int(len(truth))}


def _args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peer-frames", type=int, default=1000, help="frames 0..N-1 for menpofit (default all 1000)")
    ap.add_argument("--no-peers", action="store_true", help="skip menpofit")
    ap.add_argument("--peers-python", default="/work/peers-venv/bin/python", help="python of the peers' venv")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--no-cases", action="store_true",
                    help="skip the hard cases (unseen extremes, review round, the sample actor's dev cases)")
    return ap.parse_args(argv)


class _Protocol:
    """The standard protocol: talking-face-dev's frames ``bgr`` and ``truth`` (``video``: the same frames as an
    MJPG AVI), the 20 annotated frames ``train`` (every 50th), ``anchors`` their truth, ``scored`` the other
    frames."""

    def __init__(self, bgr, truth, video):
        self.bgr, self.truth, self.video, self.n = bgr, truth, video, len(bgr)
        self.train = np.arange(0, self.n, 50)
        self.scored = np.ones(self.n, bool)
        self.scored[self.train] = False
        self.anchors = {int(k): truth[k] for k in self.train}

    def row(self, label, res, clock, train_s):
        """A table row of ``res`` (a ``TrackResult``) tracked in ``clock``'s time; ``(row, scores)``."""
        s = _scores(res.landmarks, self.truth, self.scored)
        return (label, s, res.n_fitted / clock.wall, res.n_fitted / clock.cpu, train_s), s


def _decoding(bgr, video):
    """Plain decoding of the same frames (MJPG AVI, mp4v): ``{"mjpg": (wall, cpu), "mp4v": (wall, cpu),
    "ref": the faster per CPU second}``, frames per second."""
    dec_wall, dec_cpu, _ = tfd.decode_fps(video)
    mp4 = tfd.write_mp4v(bgr, tfd.CACHE / "tfd_1000_0.5_mp4v.mp4")
    dec4_wall, dec4_cpu, _ = tfd.decode_fps(mp4)
    print(f"decoding 360x288: MJPG {dec_wall:.0f} frames/s wall, {dec_cpu:.0f} per CPU second; "
          f"mp4v {dec4_wall:.0f} wall, {dec4_cpu:.0f} per CPU second", flush=True)
    return {"mjpg": (dec_wall, dec_cpu), "mp4v": (dec4_wall, dec4_cpu), "ref": max(dec_cpu, dec4_cpu)}


def _session(P):
    """The session protocol's row (the default tracker); ``(row, tracker, res, rho, rho_res, train_s)``."""
    from scipy.stats import spearmanr

    from facedisk.annotate._track import Tracker, track_frames

    t0 = time.perf_counter()
    tracker = Tracker.from_estimate([P.bgr[k] for k in P.train], P.truth[P.train])
    t_train = time.perf_counter() - t0
    with _Clock() as ck:
        res = track_frames(P.bgr, P.anchors, tracker=tracker, progress=False)
    row, s = P.row("ours: AAM IC project-out, session protocol (fwd+bwd, re-init)", res, ck, t_train)
    rho = spearmanr(-res.confidence[P.scored], s["nme"]).correlation
    rho_res = spearmanr(res.residual[P.scored], s["nme"]).correlation
    print(f"ours session: {s['mean']:.3f}% mean, {s['median']:.3f}% median, {s['fail']:.2f}% failures, "
          f"{res.n_fitted / ck.wall:.0f} frames/s wall, {res.n_fitted / ck.cpu:.0f} per CPU second, confidence "
          f"Spearman {rho:.3f}; re-initialised {int(res.reinitialised.sum())}, rejected {int(res.failed.sum())}",
          flush=True)
    return row, tracker, res, rho, rho_res, t_train


def _variants(P, tracker, t_train):
    """The rows beside the session protocol in the same run: the last stop's tracker, the baseline path (no
    robust refits, run recovery, wide fits or growth: before issue 14), forward only, one run without
    resets (every frame, then every 8th: 8x the motion), 10 annotated frames, the video file decoded."""
    from _track_cases import _LAST_STOP, last_stop

    from facedisk.annotate._track import Tracker, track_frames

    rows = []
    with _Clock() as ck:
        res = track_frames(P.bgr, P.anchors, tracker=last_stop([P.bgr[k] for k in P.train], P.truth[P.train]),
                           progress=False)
    rows.append(P.row(f"ours: {_LAST_STOP.removeprefix('one pass, ')}", res, ck, t_train)[0])
    print(f"ours, last stop: {rows[-1][1]['mean']:.3f}% mean, {rows[-1][3]:.0f} per CPU second", flush=True)
    plain = Tracker(tracker.fitter, tracker.detector, tracker.calibration, n_train=tracker.n_train,
                    options=dict(tracker.options, robust_trigger=np.inf, recover=False, wide_clamp=0.0))
    with _Clock() as ck:
        res = track_frames(P.bgr, P.anchors, tracker=plain, progress=False, grow_rounds=0)
    rows.append(P.row("ours, baseline path (no robust refits, run recovery, wide fits or growth)", res, ck,
                      t_train)[0])
    print(f"ours baseline path: {rows[-1][1]['mean']:.3f}% mean, {rows[-1][3]:.0f} per CPU second", flush=True)
    pred_f, fps_f, cps_f = _forward_only(tracker, P.bgr, P.truth, P.train)
    s_f = _scores(pred_f, P.truth, P.scored)
    rows.append(("ours: forward only (each frame from the previous)", s_f, fps_f, cps_f, t_train))
    print(f"ours forward: {s_f['mean']:.3f}% mean, {s_f['fail']:.2f}% failures, {fps_f:.0f} frames/s wall, "
          f"{cps_f:.0f} per CPU second", flush=True)
    rows += _no_resets(P, tracker, t_train)
    rows.append(_ten_annotated(P))
    rows.append(_from_video(P, tracker, t_train))
    return rows


def _no_resets(P, tracker, t_train):
    """Stress: one run from frame 0, never reset to the annotations; every frame, then every 8th."""
    rows = []
    for step in (1, 8):
        idx = [k for k in range(1, P.n) if P.scored[k] and k % step == 0]
        with _Clock() as ck:
            S, *_ = tracker.run((P.bgr[k] for k in idx), P.truth[0])
        full = np.full(P.truth.shape, np.nan)
        full[idx] = S
        m = np.zeros(P.n, bool)
        m[idx] = True
        s_s = _scores(full, P.truth, m)
        label = ("ours: one run from frame 0, no resets" if step == 1 else
                 f"ours: every {step}th frame ({step}x the motion), one run, no resets")
        rows.append((label, s_s, len(idx) / ck.wall, len(idx) / ck.cpu, t_train))
        print(f"{label}: {s_s['mean']:.3f}% mean, {s_s['fail']:.2f}% failures", flush=True)
    return rows


def _ten_annotated(P):
    """Fewer annotations: the 10 frames 0, 100, ..., 900 (scored on the same 980 frames)."""
    from facedisk.annotate._track import Tracker, track_frames

    train10 = np.arange(0, P.n, 100)
    t10 = time.perf_counter()
    tracker10 = Tracker.from_estimate([P.bgr[k] for k in train10], P.truth[train10])
    t10 = time.perf_counter() - t10
    with _Clock() as ck:
        res = track_frames(P.bgr, {int(k): P.truth[k] for k in train10}, tracker=tracker10, progress=False)
    row, s = P.row("ours: session protocol, only 10 annotated frames (0, 100, ..., 900)", res, ck, t10)
    print(f"ours, 10 annotations: {s['mean']:.3f}% mean, {s['fail']:.2f}% failures", flush=True)
    return row


def _from_video(P, tracker, t_train):
    """The session protocol reading the MJPG video file (decoding included)."""
    from facedisk.annotate._track import track_frames
    from facedisk.capture._sources import VideoFileSource

    src = VideoFileSource(P.video)
    with _Clock() as ck:
        res = track_frames(src, P.anchors, tracker=tracker, progress=False)
    src.close()
    row, s = P.row("ours: reading the MJPG video file (decoding included)", res, ck, t_train)
    print(f"ours from video: {s['mean']:.3f}% mean, {res.n_fitted / ck.wall:.0f} frames/s wall", flush=True)
    return row


def _peers(P, res, args):
    """menpofit's two fitters on the first ``--peer-frames`` frames, same training frames; ``(rows, note)``."""
    rows, note = [], ""
    npf = min(int(args.peer_frames), P.n)
    pmask = P.scored.copy()
    pmask[npf:] = False
    ours_sub = _scores(res.landmarks, P.truth, pmask)
    for algo, label in (("wiberg", "menpofit 0.7.1 HolisticAAM + WibergInverseCompositional"),
                        ("projectout", "menpofit 0.7.1 HolisticAAM + ProjectOutInverseCompositional")):
        pred, pfps, pcps, ptrain, wall = _peer(args.peers_python, algo, npf, P.train)
        full = np.full(P.truth.shape, np.nan)
        full[:npf] = pred
        sp = _scores(full, P.truth, pmask)
        rows.append((label + ("" if npf == P.n else f" (frames 0-{npf - 1})"), sp, pfps, pcps, ptrain))
        print(f"{label}: {sp['mean']:.3f}% mean, {sp['fail']:.2f}% failures, {pfps:.1f} frames/s "
              f"({wall:.0f} s)", flush=True)
    if npf < P.n:
        note = (f"menpofit ran on frames 0-{npf - 1} only ({int(pmask.sum())} scored frames); on the "
                f"same frames ours scores {ours_sub['mean']:.3f}% mean, {ours_sub['fail']:.2f}% failures.")
    return rows, note


def _mean_shape_row(P, tracker):
    """The baseline: the mean shape placed in the Haar face box (the placement learnt on the annotated frames)."""
    pred_b, fps_b, cps_b, n_learnt = _baseline(tracker, P.bgr, P.truth, P.train)
    s_b = _scores(pred_b, P.truth, P.scored)
    print(f"baseline: {s_b['mean']:.3f}% mean, {s_b['fail']:.2f}% failures, {fps_b:.0f} frames/s", flush=True)
    return (f"baseline: mean shape in the Haar face box (placement from {n_learnt} frames)", s_b, fps_b, cps_b, 0.0)


def _hard_cases(P):
    """The hard cases (``bench/_track_cases.py``); ``(rows, lines, the sample actor's lines)``."""
    import _track_cases

    rows, lines = _track_cases.unseen_extremes(P.bgr, P.truth, _scores, tfd.nme)
    print("\n".join(lines), flush=True)
    for tilt in (50, 60):  # the protocol that loses runs: a head-tilt cluster no anchor shows, 2x the motion
        tilt_rows, tilt_lines = _track_cases.tilt_held_out(P.bgr, P.truth, _scores, tfd.nme, tilt_percentile=tilt)
        rows.extend(tilt_rows)
        lines += ["", *tilt_lines]
        print("\n".join(tilt_lines), flush=True)
    pose_rows, pose_lines = _track_cases.pose_unseen(P.bgr, P.truth, _scores)
    rows.extend(pose_rows)
    lines += ["", *pose_lines]
    print("\n".join(pose_lines), flush=True)
    sample_lines = _track_cases.sample_cases(HERE.parent / "sample_videos")
    if sample_lines:
        print("\n".join(sample_lines), flush=True)
    return rows, lines, sample_lines


def _example_strip(P, res, s):
    """The median frame and the three worst, drawn outside the project; ``(png, frames)``."""
    err_all = np.full(P.n, np.nan)
    err_all[P.scored] = s["nme"]
    idx = np.flatnonzero(P.scored)
    by_err = idx[np.argsort(err_all[idx])]
    picks = [int(by_err[len(by_err) // 2])] + [int(k) for k in by_err[::-1][:3]]
    png = tfd.CACHE / "track_examples.png"  # frames of the shared data: never written into the project
    _examples(P.bgr, res.landmarks, P.truth, err_all, picks, png)
    return png, picks


def main(argv=None):
    args = _args(argv)
    cv2.setNumThreads(1)
    bgr, _, truth, video = tfd.load()
    P = _Protocol(np.ascontiguousarray(bgr), truth, video)  # in memory: decoding is not counted twice
    dec = _decoding(P.bgr, video)
    row, tracker, res, rho, rho_res, t_train = _session(P)
    rows = [row] + _variants(P, tracker, t_train)
    peer_rows, peer_note = ([], "") if args.no_peers else _peers(P, res, args)
    rows += peer_rows + [_mean_shape_row(P, tracker)]
    case_lines, sample_lines = [], None
    if not args.no_cases:
        case_rows, case_lines, sample_lines = _hard_cases(P)
        rows += case_rows
    sa = _sample_actor(tfd.CACHE / "sample_actor")
    if sa is not None:
        print(f"sample actor: {sa['mean']:.3f}% mean, {sa['fail']:.2f}% failures, {sa['fps']:.0f} frames/s", flush=True)
    png, picks = _example_strip(P, res, rows[0][1])
    lines = _report(argv, dec, rows, res, rho, rho_res, peer_note, case_lines, sample_lines, sa, png, picks)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    _write_json(args.out.with_suffix(".json"), dec, rho, rows)
    return 0


def _report(argv, dec, rows, res, rho, rho_res, peer_note, case_lines, sample_lines, sa, png, picks):
    """The benchmark's markdown, line by line."""
    (dec_wall, dec_cpu), (dec4_wall, dec4_cpu), dec_ref = dec["mjpg"], dec["mp4v"], dec["ref"]
    lines = [
        "# Tracker benchmark: talking-face-dev at 360x288, 20 annotated frames, one core",
        "",
        f"Command: `.venv/bin/python bench/bench_track.py{' '.join([''] + (argv or sys.argv[1:]))}` "
        f"({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores shared with other jobs, BLAS/OpenCV limited to one thread).",
        "",
        "Protocol: frames 0-999 of the FGNet talking face, downscaled by 2 (INTER_AREA), landmarks mapped to the "
        "half-resolution grid; the 20 frames 0, 50, ..., 950 are the only training data and are given as "
        "annotations; the other 980 frames are tracked and scored: NME = mean point-to-point error / pupil "
        "distance (FGNet points 31 and 36, about 56 px here); failure = NME > 8%.",
        "",
        f"Plain decoding of the same frames in this run: MJPG AVI {dec_wall:.0f} frames/s wall "
        f"({dec_cpu:.0f} per CPU second), mp4v {dec4_wall:.0f} frames/s wall ({dec4_cpu:.0f} per CPU second). "
        f"Speed is given per second of wall time and per second of this process's CPU time (the machine's 2 "
        f"cores are shared with other jobs, so wall time is inflated by waiting); the ratio is CPU-time speed "
        f"over the faster decoder's CPU-time speed ({dec_ref:.0f} frames/s).",
        "",
        "| method | mean NME % | median NME % | failures % (>8%) | mean NME % without failures | max NME % "
        "| frames/s (wall) | frames/s (CPU) | x decoding | training s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, sc, f, c, tt in rows:
        lines.append(f"| {label} | {sc['mean']:.3f} | {sc['median']:.3f} | {sc['fail']:.2f} | {sc['mean_ok']:.3f} | "
                     f"{sc['max']:.2f} | "
                     f"{f:.1f} | {c:.1f} | {c / dec_ref:.3f} | {tt:.2f} |")
    lines += [
        "",
        f"Confidence (session protocol) vs true NME over the 980 tracked frames: Spearman rank correlation "
        f"**{rho:.3f}** (confidence negated; residual alone: {rho_res:.3f}). Re-initialised frames: "
        f"{int(res.reinitialised.sum())}; rejected (failure not recovered): {int(res.failed.sum())}.",
    ]
    if peer_note:
        lines += ["", peer_note]
    if case_lines:
        lines += ["", *case_lines]
    if sample_lines:
        lines += ["", "The sample actor's development cases (`capture/_sample_cases.py`, exact truth, NME by the "
                  "iBUG eye-centre distance; anchors 0, 60, 120, 180, 340, 400, 460 but for the missing "
                  "expression, whose 20 anchors never show joy):", "", *sample_lines]
    lines += ["", _sample_actor_line(sa)]
    lines += ["", f"`{png}` (outside the project, the data may not be copied into it): truth (red) and ours "
              f"(green) on frames {picks} (the median error, then the three worst)."]
    lines += ["", "Goal (issue 6): mean NME <= 1.0%, failures <= 0.3%, >= 300 frames/s on one core. Goal (issue 14), "
              "on held-out real video: one pass from 20 annotated frames <= 1.0% and <= 0.3% failures; after one "
              "round correcting the (<= 20) frames `facedisk review` lists and retracking <= 0.70% and <= 0.10%; "
              ">= 300 frames per CPU second in the fitting loop at 360x288 (the forward-only row: each frame "
              "fitted from the previous; the session-protocol row is the whole pass, its backward runs, refits and "
              "coverage growth's retraining included, beside its baseline path in the same run; the video-file "
              "row adds decoding)."]
    return lines + ["", NOTES]


def _sample_actor_line(sa):
    if sa is None:
        return "Sample actor: not generated here (`facedisk sample-actor`), not measured."
    return (f"Sample actor (`sample_videos/`, {sa['n_frames']} frames, {sa['n_annotated']} bootstrap `.pts`), "
            "the stable chain `facedisk import` / `landmarks import --pts` / `track` / `landmarks export --npy`, "
            "scored against its exact truth (NME by the iBUG eye-centre distance) over the "
            f"{sa['n']} tracked frames: mean **{sa['mean']:.3f}%**, median {sa['median']:.3f}%, failures "
            f"{sa['fail']:.2f}%, max {sa['max']:.2f}%; {sa['fps']:.0f} frames/s wall (decoding included, "
            f"training excluded); the whole `track` command {sa['wall_s']:.1f} s.")


def _write_json(path, dec, rho, rows):
    path.write_text(json.dumps({
        "decode_fps_cpu": {"mjpg": dec["mjpg"][1], "mp4v": dec["mp4v"][1]},
        "decode_fps_wall": {"mjpg": dec["mjpg"][0], "mp4v": dec["mp4v"][0]}, "spearman": rho,
        "rows": [{"method": lab, "mean": sc["mean"], "median": sc["median"], "fail": sc["fail"],
                  "mean_ok": sc["mean_ok"], "max": sc["max"], "fps_wall": f, "fps_cpu": c, "train_s": tt}
                 for lab, sc, f, c, tt in rows]}, indent=2))


if __name__ == "__main__":
    sys.exit(main())

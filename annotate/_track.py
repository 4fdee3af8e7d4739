"""Tracking a video from a few annotated frames with a person-specific AAM.

The tracker's orchestration (the fitting math is :class:`model.AAMFitter`):

* **bootstrap**: an :class:`~model.AAMFitter` trained on the annotated frames only (manual and
  corrected ones), plus a confidence calibration learnt from them by leave-some-out fits and a
  face-detector placement learnt from them;
* **runs**: every annotated frame starts a forward run (to the next annotated frame) and a backward
  run (to the previous one); each frame starts from the previous frame's result. In a gap between
  two annotated frames the forward run covers the whole gap and the backward run goes on until it
  agrees with the forward one for a few frames; where both exist, the more confident wins;
* **confidence** per frame: a predicted error (in units of the face's RMS radius) from the fit
  residual and the shape's distance to the model, calibrated on held-out annotated frames, mapped
  to ``[0, 1]``;
* **occlusion**: a residual far over the run's recent median gets a robust fit at every level
  (``model.AAMFitter(robust="all")``), judged by its inlier pixels; every point keeps a confidence;
* **failure detection**: a residual jump over the run's recent median, a shape outside the model's
  bounds, or a jump in scale; a **wide fit** first (the shape clipped at ``wide_clamp`` instead of the
  fitter's clamp: a few annotated frames under-estimate the face's range, and an unseen tilt lies
  beyond their bounds without the face being lost), then **re-initialisation**: fits from a grid of
  positions around the last good shape and from the Haar face detector's boxes
  (``cv2.data.haarcascades``), the best residual wins; a run lost in both directions, or tracked on
  at a confidence near 0 (an unseen expression or tilt held in a wrong minimum), is **recovered**
  from several hypotheses (:mod:`._recover`);
* **coverage growth**: where failed or low-confidence runs remain, confident tracked frames that
  extend the training set's coverage join the model (weighted below a person's) and those runs are
  tracked again with it from both ends (``grow_margin`` frames beyond them), for a few rounds
  (:func:`track_frames`);
* **parallel**: the gaps are independent units of work, shared among ``workers`` processes, each
  opening its own frame source.
"""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from ._checks import check_count

__all__ = ["Tracker", "TrackResult", "track_frames", "track_session"]

_log = logging.getLogger("facedisk.annotate")

#: Rounds of coverage growth after a tracking pass, where it lost runs (see :func:`track_frames`).
GROW_ROUNDS = 2

@dataclass
class TrackResult:
    """Landmarks and per-frame quality of a tracked video.

    Attributes
    ----------
    landmarks : (n_frames, P, 2) float32
        NaN where a frame was not tracked. Annotated frames hold their annotation.
    confidence : (n_frames,) float32
        In ``[0, 1]`` (1 for annotated frames); NaN where not tracked.
    predicted_error : (n_frames,) float32
        The calibrated error prediction, in units of the face's RMS radius.
    residual : (n_frames,) float32
        The fit residual (fraction of texture variance unexplained).
    failed : (n_frames,) bool
        A failure was detected and no re-initialisation recovered it.
    reinitialised : (n_frames,) bool
        A failure was detected and the frame re-initialised.
    direction : (n_frames,) int8
        +1 forward, -1 backward, 0 annotated, -2 not tracked.
    seconds : float
        Wall time of the tracking (after training).
    train_seconds : float
    n_fitted : int
        Frames fitted (both directions counted).
    point_confidence : (n_frames, P) float32
        Per point, in ``[0, 1]`` (see ``model.FitResult.point_confidence``: low where something covers
        it); NaN where not tracked (and on annotated frames).
    """

    landmarks: np.ndarray
    confidence: np.ndarray
    predicted_error: np.ndarray
    residual: np.ndarray
    failed: np.ndarray
    reinitialised: np.ndarray
    direction: np.ndarray
    seconds: float = 0.0
    train_seconds: float = 0.0
    n_fitted: int = 0
    info: dict = field(default_factory=dict)
    point_confidence: np.ndarray = None

    @property
    def frames_per_second(self) -> float:
        n = int(np.sum(self.direction != -2) - np.sum(self.direction == 0))
        return n / self.seconds if self.seconds > 0 else float("nan")


def _grey(img) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img


def _rms_radius(shape) -> float:
    c = shape - shape.mean(axis=0)
    return float(np.sqrt((c ** 2).sum(axis=1).mean()))


def _haar_cascade():
    """OpenCV's frontal-face Haar cascade (``cv2.data.haarcascades``)."""
    path = os.path.join(cv2.data.haarcascades, "haarcascade_frontalface_default.xml")
    cascade = cv2.CascadeClassifier(path)
    if cascade.empty():  # pragma: no cover - broken OpenCV install
        raise OSError(f"{path}: cannot load the Haar cascade")
    return cascade


class _Detector:
    """Haar face detector with a box -> shape placement learnt from the annotated frames."""

    def __init__(self, images, shapes, mean_shape):
        self.cascade = _haar_cascade()
        rel = []
        step = max(1, len(images) // 8)  # a few frames are enough to learn the placement
        for img, s in list(zip(images, shapes))[::step]:
            box = self._best_box(img, s)
            if box is not None:
                x, y, w, h = box
                rel.append((s - (x, y)) / (w, h))
        if rel:
            self.template = np.mean(rel, axis=0)
        else:  # no detection on the annotated frames: mean shape spanning the box
            m = mean_shape - mean_shape.min(axis=0)
            self.template = 0.1 + 0.8 * m / m.max(axis=0)
        self.n_learnt = len(rel)

    def __getstate__(self):  # an OpenCV cascade does not pickle (Dask workers): reloaded from OpenCV's file
        return {k: v for k, v in self.__dict__.items() if k != "cascade"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.cascade = _haar_cascade()

    def detect(self, grey):
        g = _grey(grey)
        side = min(g.shape[:2])
        faces = self.cascade.detectMultiScale(g, scaleFactor=1.15, minNeighbors=4,
                                              minSize=(side // 8, side // 8))
        return [tuple(int(v) for v in f) for f in faces] if len(faces) else []

    def _best_box(self, img, shape):
        lo, hi = shape.min(axis=0), shape.max(axis=0)
        best, best_iou = None, 0.3
        for (x, y, w, h) in self.detect(img):
            ix = max(0.0, min(hi[0], x + w) - max(lo[0], x))
            iy = max(0.0, min(hi[1], y + h) - max(lo[1], y))
            inter = ix * iy
            union = (hi - lo).prod() + w * h - inter
            iou = inter / union
            if iou > best_iou:
                best, best_iou = (x, y, w, h), iou
        return best

    def shapes(self, grey):
        return [self.template * (w, h) + (x, y) for (x, y, w, h) in self.detect(grey)]


class Tracker:
    """A person-specific tracker: fitter, confidence calibration and re-initialisation.

    Build with :meth:`from_estimate`; :meth:`run` tracks a sequence of frames from a start shape.

    Attributes
    ----------
    held_out_error : (n_train,) ndarray of float64
        Each training frame's error (in units of its face's RMS radius) fitted, from near its own
        shape, by the confidence calibration's model of the other folds; NaN where it was not held out
        (no calibration, or a frame the tracker added). :func:`check_annotations` reads it.
    """

    def __init__(self, fitter, detector, calibration, *, n_train, options, library=None, held_out_error=None):
        self.fitter = fitter
        self.detector = detector
        self.library = library  # the training frames' patches: starting shapes for a recovery
        self.calibration = np.asarray(calibration, float)  # log err = c0 + c1 log res + c2 dist
        self.n_train = int(n_train)
        self.options = dict(options)
        # each training frame fitted by the calibration's model of the others (NaN: not held out)
        self.held_out_error = (np.full(self.n_train, np.nan) if held_out_error is None
                               else np.asarray(held_out_error, np.float64))

    @classmethod
    def from_estimate(cls, images, landmarks, *, weights=None, fitter_options=None, calibrate=True, seed=0,
                      residual_jump=4.0, residual_floor=0.08, residual_lost=0.3, bounds=2.5,
                      scale_jump=0.15, robust_trigger=4.0, robust_floor=0.05, recover=True,
                      recover_below=0.2, wide_clamp=10.0, grow_below=0.5, grow_margin=25) -> "Tracker":
        """Train the fitter on annotated frames and calibrate the confidence on them.

        Parameters
        ----------
        images : sequence of (H, W) or (H, W, 3) uint8
            The annotated frames.
        landmarks : (N, P, 2) array_like
            Their landmarks (all finite), N >= 3.
        weights : (N,) array_like, optional
            Each frame's weight in the models (1: a person's; less: a frame the tracker added). The
            confidence is then calibrated on the frames of weight 1 or more (a tracked frame is its own
            label: its fit would look more accurate than the tracker is).
        fitter_options : dict, optional
            Fitter options changed from the defaults of :class:`model.FitterOptions` (its field names:
            ``n_shape``, ``levels``...). Without ``levels``, the default levels move one image octave
            up per doubling of the face size past about 140 pixels, so large faces track at the speed
            of small ones.
        calibrate : bool
            Learn the residual -> error mapping from held-out annotated frames (about a second);
            otherwise use a generic mapping.
        seed : int
            Seed of the calibration's perturbations.
        residual_jump, residual_floor : float
            A fit fails when its residual exceeds ``max(residual_floor, residual_jump * median)`` of the
            run's recent residuals.
        residual_lost : float
            A failed fit that re-initialisation cannot move is kept as an unusual appearance
            (occlusion, closed eyes) when its residual is below this, else it stays a failure.
        bounds : float
            A fit fails when its shape's Mahalanobis distance exceeds ``bounds * sqrt(k)``.
        scale_jump : float
            A fit fails when its scale changes by more than this fraction from the previous frame.
        robust_trigger, robust_floor : float
            A frame whose residual exceeds ``max(robust_floor, robust_trigger * median)`` of the run's
            recent plain fits is fitted again robustly at every level (an occluder, say), and judged
            by the residual of its inlier pixels (``inf``: never, the plain tracker).
        recover : bool
            Re-initialise the runs a unit lost in both directions from several hypotheses
            (:func:`recover_runs`).
        recover_below : float
            Stretches tracked at a confidence below this are recovered as lost runs too (an unseen
            expression or tilt tracked into a wrong minimum; 0: only the failed runs).
        wide_clamp : float
            A fit that fails is first fitted again from the previous shape with its shape parameters
            clipped at this many standard deviations instead of the fitter's ``clamp`` (a few annotated
            frames under-estimate how far a face varies: an unseen tilt or expression lies beyond their
            bounds), judged against ``bounds`` scaled alike; the run fits that wide until a fit lies
            inside the bounds again. Only if the wide fit fails too is the frame re-initialised (0, or
            no more than ``clamp``: never, re-initialise at once).
        grow_below : float
            :func:`track_frames`' coverage growth takes place only where a unit holds a failed frame or a
            stretch tracked below this confidence, and tracks again only those stretches (and
            ``grow_margin`` frames either side).
        grow_margin : int
            Frames either side of a lost stretch that coverage growth tracks again with it, within its
            gap, from the frames beyond them (the rest of the gap keeps its fit).
        """
        from facedisk.model import AAMFitter

        L = np.asarray(landmarks, dtype=np.float64)
        imgs = [_grey(im) for im in images]
        if L.ndim != 3 or L.shape[0] != len(imgs) or L.shape[2] != 2:
            raise ValueError(f"landmarks: expected ({len(imgs)}, P, 2) (one shape per image), got {L.shape}")
        if L.shape[0] < 3:
            raise ValueError(f"landmarks: expected at least 3 annotated frames, got {L.shape[0]}")
        if not np.all(np.isfinite(L)):
            raise ValueError("landmarks: the annotated frames must have all their points placed")
        fitter = AAMFitter.from_estimate(imgs, L, options=_fitter_options(fitter_options, L), weights=weights)
        detector = _Detector(imgs, L, fitter.mean_shape)
        calib, held = np.array([np.log(0.02) - 0.5 * np.log(0.01), 0.5, 0.0]), None
        if calibrate and L.shape[0] >= 6:
            calib, held = _calibrate(imgs, L, fitter, seed=seed, weights=weights)
        from ._recover import AppearanceLibrary

        return cls(fitter, detector, calib, n_train=L.shape[0], library=AppearanceLibrary(imgs, L),
                   held_out_error=held,
                   options=dict(residual_jump=residual_jump, residual_floor=residual_floor,
                                residual_lost=residual_lost, bounds=bounds, scale_jump=scale_jump,
                                robust_trigger=robust_trigger, robust_floor=robust_floor, recover=bool(recover),
                                recover_below=float(recover_below), wide_clamp=float(wide_clamp),
                                grow_below=float(grow_below), grow_margin=int(grow_margin)))

    # ------------------------------------------------------------------ quality
    def predicted_error(self, residual, distance):
        """Predicted error in units of the face's RMS radius."""
        c = self.calibration
        return np.exp(c[0] + c[1] * np.log(np.maximum(residual, 1e-6)) + c[2] * distance)

    def confidence(self, residual, distance):
        """Confidence in [0, 1]: ``1 / (1 + (predicted_error / 0.05)**2)`` (0.5 at 5% of the radius)."""
        e = self.predicted_error(residual, distance)
        return 1.0 / (1.0 + (e / 0.05) ** 2)

    def _occluded(self, r, recent):
        """Whether a fit may be partly covered: its residual well over the run's recent median and over
        a floor (below it, what the model misses is a blink or an expression, better fitted plainly)."""
        if len(recent) < 5 or not np.isfinite(r.residual):
            return False
        o = self.options
        return bool(r.residual > max(o["robust_floor"], o["robust_trigger"] * float(np.median(recent))))

    def _failed(self, r, recent, prev_scale, *, bound=None):
        """Whether fit ``r`` failed: not finite, its residual over the ``recent`` residuals' jump, its shape
        farther than ``bound`` (default: the options' bounds) outside the model, or a jump in scale."""
        o = self.options
        if not (np.isfinite(r.residual) and np.all(np.isfinite(r.shape))):
            return True
        med = float(np.median(recent)) if recent else 0.0  # first frame of a run: the floor alone
        if _fit_residual(r) > max(o["residual_floor"], o["residual_jump"] * med):
            return True
        if r.shape_distance > (self._bound(r) if bound is None else bound):
            return True
        if prev_scale is not None:
            scale = float(np.hypot(r.pose[0, 0], r.pose[1, 0]))
            if abs(scale / prev_scale - 1.0) > o["scale_jump"]:
                return True
        return False

    def _bound(self, r, clamp=None) -> float:
        """The shape-distance bound of fit ``r``: the options' ``bounds * sqrt(k)``, scaled by ``clamp`` over
        the trained clamp for a fit made with a wider one."""
        b = self.options["bounds"] * np.sqrt(len(r.params))
        return b if clamp is None else b * float(clamp) / self.fitter.options.clamp

    def _wide_fit(self, r, prev, pyramid, recent, prev_scale):
        """A failed fit ``r`` refitted from ``prev`` with the shape clipped at the options' ``wide_clamp``
        standard deviations (an unseen tilt or expression lies beyond the bounds of a few annotated
        frames); ``(fit, failed, clamp the run goes on with)``: the wide fit where it passes the failure
        tests (the bound scaled alike), else ``(r, True, None)``."""
        wide = float(self.options.get("wide_clamp", 0.0))
        if wide <= self.fitter.options.clamp:
            return r, True, None
        rw = self.fitter(None, prev, pyramid=pyramid, start_level=1, clamp=wide)
        if self._failed(rw, recent, prev_scale, bound=self._bound(rw, wide)):
            return r, True, None
        return rw, False, wide

    def reinitialise(self, grey, last_good, *, pyramid=None, previous=None, robust=False, extra=(),
                     clean_residual=None):
        """Best fit (lowest residual) from positions around ``last_good`` and from face detections.

        With ``previous`` (the shape the failed fit started from), a robust (Huber) fit from it is
        tried too, for partial occlusions; with ``robust``, that fit is robust at every level (an occluded
        face, judged by its inlier residual; ``clean_residual``: its inlier scale, see
        ``model.AAMFitter.__call__``). ``extra``: more starting shapes (the hypotheses of a recovery).
        """
        fit = self.fitter
        pyr = fit.prepare(grey) if pyramid is None else pyramid
        best = None
        if previous is not None:
            best = fit(None, previous, pyramid=pyr, start_level=1, robust="all" if robust else True,
                       clean_residual=clean_residual)
        starts = list(extra)
        if last_good is not None:
            rad = _rms_radius(last_good)
            for dx in (-0.3, 0.0, 0.3):
                for dy in (-0.3, 0.0, 0.3):
                    starts.append(last_good + (dx * rad, dy * rad))
        starts.extend(self.detector.shapes(grey))
        for s in starts:
            r = fit(None, s, pyramid=pyr)
            if best is None or _fit_residual(r) < _fit_residual(best):
                best = r
        return best

    # ------------------------------------------------------------------ one run
    def run(self, frames, start_shape, *, stop=None, with_points=False, reference=()):
        """Track ``frames`` in order, the first one starting from ``start_shape``.

        Parameters
        ----------
        frames : iterable of (H, W) or (H, W, 3) uint8
        start_shape : (P, 2) array_like
            The annotated shape of the frame just before the first one (in run order).
        stop : callable, optional
            ``stop(i, shape, confidence) -> bool``, checked after each frame: end the run early.

        with_points : bool
            Also return each point's confidence (``model.FitResult.point_confidence``).
        reference : sequence of float
            Residuals of the frames before (the run this one resumes): the failure and occlusion
            tests' reference from the first frame on (empty: the floors alone at first).

        Returns
        -------
        shapes (n, P, 2), residual (n,), distance (n,), failed (n,), reinit (n,) arrays, and with
        ``with_points`` the point confidence (n, P)
        """
        prev = good = np.asarray(start_shape, dtype=np.float64)
        prev_scale = wide_now = None
        recent = deque(reference, maxlen=25)
        rows = []
        for i, img in enumerate(frames):
            r, failed, reinit, occluded, wide_now = self._track_one(img, prev, good, recent, prev_scale, wide_now)
            if not failed and not occluded:  # the run's reference: its plain fits
                recent.append(r.residual)
            if not failed:
                prev = good = r.shape
                prev_scale = float(np.hypot(r.pose[0, 0], r.pose[1, 0]))
            else:
                prev = good
            rows.append((r.shape, r.residual, r.shape_distance, failed, reinit, r.point_confidence))
            if stop is not None and stop(i, r.shape, float(self.confidence(r.residual, r.shape_distance))):
                break
        return _run_arrays(rows, prev.shape[0], with_points=with_points)

    def _track_one(self, img, prev, good, recent, prev_scale, wide_now):
        """One frame of :meth:`run`, fitted from ``prev`` (``good``: the run's last good shape);
        ``(fit, failed, reinitialised, occluded, the clamp the run goes on with)``."""
        pyr = self.fitter.prepare(img, around=prev)
        r, clean = self._fit_from(pyr, prev, recent, clamp=wide_now)
        failed = self._failed(r, recent, prev_scale, bound=self._bound(r, wide_now))
        if failed and not wide_now:  # beyond the few annotated frames' bounds, say: fit wider first
            r, failed, wide_now = self._wide_fit(r, prev, pyr, recent, prev_scale)
        elif wide_now and not failed and r.shape_distance <= self._bound(r):
            wide_now = None  # back inside the model's bounds: plain fits again
        reinit = failed
        if failed:
            r, failed = self._reinitialised(img, r, good, prev, recent, clean=clean)
        return r, failed, reinit, clean is not None, wide_now

    def _fit_from(self, pyramid, prev, recent, *, clamp):
        """The fit from ``prev``, fitted again robustly where something the model cannot explain covers
        part of the face (:meth:`_occluded`); ``(fit, clean)``: ``clean`` the run's recent median residual
        for a robust fit (the scale of its inliers), None for a plain one."""
        r = self.fitter(None, prev, pyramid=pyramid, start_level=1, clamp=clamp)
        if not self._occluded(r, recent):
            return r, None
        clean = float(np.median(recent))
        return self.fitter(None, prev, pyramid=pyramid, start_level=1, robust="all", clean_residual=clean,
                           clamp=clamp), clean

    def _reinitialised(self, img, r, good, prev, recent, *, clean):
        """A failed fit ``r`` re-initialised (:meth:`reinitialise`, robustly where the face was covered:
        ``clean`` not None); ``(fit, failed)``. A failure that every start converges back to is an unusual
        appearance (occlusion, closed eyes), not a lost face: kept unless its residual is over
        ``residual_lost`` (its confidence says how unusual)."""
        r2 = self.reinitialise(_grey(img), good, previous=prev, robust=clean is not None, clean_residual=clean)
        best = r2 if r2 is not None and _fit_residual(r2) < _fit_residual(r) else r
        if not self._failed(best, recent, None):
            return best, False
        moved = np.linalg.norm(best.shape - r.shape, axis=1).mean() > 0.05 * _rms_radius(best.shape)
        return best, bool(moved or _fit_residual(best) > self.options["residual_lost"])


def _run_arrays(rows, n_points, *, with_points):
    """:meth:`Tracker.run`'s arrays from its rows ``(shape, residual, distance, failed, reinit, point
    confidence)``."""
    n = len(rows)
    cols = list(zip(*rows)) if rows else [()] * 6
    out = (np.asarray(cols[0], np.float64).reshape(n, n_points, 2), np.asarray(cols[1]), np.asarray(cols[2]),
           np.asarray(cols[3], bool), np.asarray(cols[4], bool))
    return out + (np.asarray(cols[5], np.float32).reshape(n, n_points),) if with_points else out


def _fit_residual(r) -> float:
    """The residual a fit is judged by: over its inlier pixels for a robust fit, else over all."""
    return r.inlier_residual if np.isfinite(r.inlier_residual) else r.residual


def _fitter_options(fitter_options, landmarks):
    """The defaults of ``model.FitterOptions`` changed by ``fitter_options`` (a dict).

    Without ``levels`` there, larger faces get the same levels one octave up per doubling of the
    face size past ~140 px (the same speed).
    """
    from facedisk.model import FitterOptions

    changes = dict(fitter_options or {})
    opts = FitterOptions().replace(**changes)
    if "levels" in changes:
        return opts
    L = np.asarray(landmarks, dtype=np.float64)
    size = float(np.mean((L.max(axis=1) - L.min(axis=1)).max(axis=1)))
    shift = max(0, int(round(np.log2(max(size, 1.0) / 140.0))))
    return opts.replace(levels=tuple((o + shift, d) for o, d in opts.levels))


def _calibrate(imgs, L, fitter, *, seed=0, n_folds=4, n_starts=4, weights=None):
    """Fit ``log err = c0 + c1 log residual`` on held-out annotated frames (perturbed starts).

    Each fold's fitter has the options and reference frames of ``fitter``. With ``weights``, only a
    person's frames (weight 1) are held out: a frame the tracker added is its own label, and a fit of
    it would look more accurate than the tracker is.

    Returns ``(coef (3,), held (N,))``: ``held`` is each held-out frame's error (in units of its face's RMS
    radius) fitted from its own shape's nearest perturbation by the model of the other folds, NaN for
    the frames not held out.
    """
    from facedisk.model import AAMFitter

    rng = np.random.default_rng(seed)
    N = L.shape[0]
    w = np.ones(N) if weights is None else np.asarray(weights, np.float64)
    person = np.flatnonzero(w >= 1.0) if (w >= 1.0).sum() >= n_folds else np.arange(N)
    order = rng.permutation(person)
    folds = np.array_split(order, n_folds)
    rows, errs = [], []
    held_error = np.full(N, np.nan)
    for held in folds:
        keep = np.setdiff1d(np.arange(N), held)
        if len(keep) < 3:
            continue
        f = AAMFitter.from_estimate([imgs[i] for i in keep], L[keep], options=fitter.options, like=fitter,
                                    weights=None if weights is None else w[keep])
        for i in held:
            pyr = f.prepare(imgs[i], around=L[i])  # as tracking prepares a frame (resized if need be)
            rad = _rms_radius(L[i])
            for j in range(n_starts):
                amp = (0.03, 0.1, 0.25, 0.45)[j % 4]
                start = L[i] + rng.normal(0, amp * rad / np.sqrt(2), 2)
                r = f(None, start, pyramid=pyr)
                err = np.linalg.norm(r.shape - L[i], axis=1).mean() / rad
                rows.append((1.0, np.log(max(r.residual, 1e-6))))
                errs.append(np.log(max(err, 1e-4)))
                if j == 0:
                    held_error[i] = err
    X = np.asarray(rows)
    y = np.asarray(errs)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    return np.array([coef[0], coef[1], 0.0]), held_error


# ---------------------------------------------------------------------------- whole videos
class _Range:
    """Frames ``lo .. hi - 1``, read sequentially; reversible by blocks. A source's are made grey as they
    are read (a block of 256 HD frames is 0.5 GB so, 1.6 GB in colour); an array's are its own."""

    def __init__(self, frames, lo, hi, *, block=256):
        self.frames, self.lo, self.hi, self.block = frames, int(lo), int(hi), int(block)
        self.is_array = isinstance(frames, np.ndarray)
        self.tail = deque(maxlen=self.block)  # the last frames read forward: (k, grey)

    def __len__(self):
        return self.hi - self.lo

    def _read(self, k):
        return self.frames[k] if self.is_array else _grey(self.frames.read(k))

    def __iter__(self):
        for k in range(self.lo, self.hi):
            g = self._read(k)
            if not self.is_array:
                self.tail.append((k, g))
            yield g

    def __reversed__(self):
        k = self.hi - 1
        cached = {i: g for i, g in self.tail}
        while k >= self.lo and k in cached:
            yield cached[k]
            k -= 1
        cached = None
        while k >= self.lo:
            start = max(self.lo, k - self.block + 1)
            chunk = [self._read(i) for i in range(start, k + 1)]
            yield from reversed(chunk)
            k = start - 1


class _Frames:
    """Frames by index, from an array or a frame source."""

    def __init__(self, frames):
        self.frames = frames
        self.is_array = isinstance(frames, np.ndarray)

    def __len__(self):
        return len(self.frames)

    def one(self, k):
        return _grey(self.frames[k] if self.is_array else self.frames.read(k))

    def range(self, lo, hi):
        return _Range(self.frames, lo, hi)


def _one_thread(fn):
    """Run ``fn`` with one BLAS and one OpenCV thread: the per-frame systems and images are small, and
    the results are then the same in every engine (threaded reductions, the Haar detector's candidate
    order, vary from run to run)."""
    import functools

    from threadpoolctl import threadpool_limits

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        before = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                return fn(*args, **kwargs)
        finally:
            cv2.setNumThreads(before)

    return wrapper


def _units(n_frames, anchors):
    """Work units: (kind, a, b) with a, b anchors (or -1 / n for the ends)."""
    a = sorted(anchors)
    units = []
    if a[0] > 0:
        units.append(("back", -1, a[0]))
    for lo, hi in zip(a[:-1], a[1:]):
        if hi - lo > 1:
            units.append(("gap", lo, hi))
    if a[-1] < n_frames - 1:
        units.append(("fwd", a[-1], n_frames))
    return units


@_one_thread
def _run_unit(tracker, frames, anchors, unit, *, agree_frames=3, agree_tol=0.02):
    """Track one unit; returns (frames idx, shapes, residual, distance, failed, reinit, direction,
    point confidence).

    A gap is tracked forward over it all and backward until the backward run agrees with the forward
    one; they meet at the one frame that keeps the more confident of the two on each side. Runs that
    both lost are then recovered (:func:`recover_runs`).
    """
    from ._recover import recover_runs

    kind, a, b = unit
    idx = _unit_frames(unit)
    if kind == "fwd":
        out = tracker.run(frames.range(a + 1, b), anchors[a], with_points=True)
        direction = np.ones(len(idx), np.int8)
    elif kind == "back":
        idx = idx[::-1]  # in run order
        out = tracker.run(reversed(frames.range(0, b)), anchors[b], with_points=True)
        direction = -np.ones(len(idx), np.int8)
    else:
        out, direction = _gap(tracker, frames.range(a + 1, b), anchors[a], anchors[b], agree_frames=agree_frames,
                              agree_tol=agree_tol)
    if tracker.options.get("recover", True):
        out = recover_runs(tracker, frames, idx, out, low=tracker.options.get("recover_below", 0.0))
    S, R, D, F, I, PC = out
    return idx, S, R, D, F, I, direction, PC


def _gap(tracker, imgs, first, last, *, agree_frames, agree_tol):
    """Forward over the gap, backward until agreeing; the meeting frame where each is most confident."""
    S, R, D, F, I, PC = tracker.run(imgs, first, with_points=True)
    conf_f = tracker.confidence(R, D)
    conf_f[F] = 0.0
    n = len(S)
    agree = [0]

    def stop(i, shape, conf):
        j = n - 1 - i
        d = np.linalg.norm(shape - S[j], axis=1).mean() / _rms_radius(shape)
        agree[0] = agree[0] + 1 if d < agree_tol else 0
        return agree[0] >= agree_frames

    Sb, Rb, Db, Fb, Ib, PCb = tracker.run(reversed(imgs), last, stop=stop, with_points=True)
    direction = np.ones(n, np.int8)
    m = len(Sb)
    if m:
        conf_b = tracker.confidence(Rb, Db)[::-1]  # positions n - m .. n - 1, in frame order
        conf_b[Fb[::-1]] = 0.0
        cut = _meeting(conf_f[n - m:], conf_b)
        jj = np.arange(n - m + cut, n)
        kb = n - 1 - jj  # their places in the backward run
        S[jj], R[jj], D[jj], F[jj], I[jj], PC[jj] = Sb[kb], Rb[kb], Db[kb], Fb[kb], Ib[kb] | I[jj], PCb[kb]
        direction[jj] = -1
    return [S, R, D, F, I, PC], direction


def _meeting(conf_f, conf_b) -> int:
    """The cut ``c`` (forward before it, backward from it) with the most total confidence."""
    total = np.concatenate([[0.0], np.cumsum(conf_f)]) + np.concatenate([np.cumsum(conf_b[::-1])[::-1], [0.0]])
    return int(np.argmax(total))


_WORKER = {}


def _worker_unit(unit):
    w = _WORKER
    if "frames" not in w:
        w["frames"] = _Frames(w["open"]())
    return unit, _run_unit(w["tracker"], w["frames"], w["anchors"], unit)


def _die_with_parent(parent: int) -> None:
    """Pool initializer: the worker ends as soon as ``parent`` does, even by SIGKILL.

    Linux: the kernel sends the worker SIGKILL when its parent dies (``PR_SET_PDEATHSIG``);
    elsewhere, or when that is refused, a thread checks twice a second that the parent lives.
    """
    import signal
    import sys
    import threading

    armed = False
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            armed = ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent:  # the parent died before the worker got this far
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def process_pool(workers: int):
    """A pool of ``workers`` forked processes that die with this one (SIGKILL and SIGTERM included).

    Parameters
    ----------
    workers : int
        Processes (>= 1).

    Returns
    -------
    pool : concurrent.futures.ProcessPoolExecutor or None
        None where ``fork`` is not available (the caller then works in this process). A worker that
        dies (the kernel's out-of-memory killer) fails its task with ``BrokenProcessPool`` instead of
        leaving the caller waiting for it.
    """
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    check_count("workers", workers, 1)
    if "fork" not in mp.get_all_start_methods():
        return None
    return ProcessPoolExecutor(int(workers), mp_context=mp.get_context("fork"), initializer=_die_with_parent,
                               initargs=(os.getpid(),))


def _pool_results(pool, fn, items):
    """``fn(item)`` for each item, computed in ``pool``, in the order they finish.

    Raises
    ------
    ChildProcessError
        A worker process died before finishing (killed for memory, or by a signal): one line, and the
        caller's results so far are left as they are.
    """
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

    futures = [pool.submit(fn, item) for item in items]
    try:
        for f in as_completed(futures):
            yield f.result()
    except BrokenProcessPool:
        raise ChildProcessError(f"a worker process died before finishing its work ({len(futures)} tasks; "
                                f"out of memory? try fewer --workers)") from None


def _opencv_before_fork() -> None:
    """OpenCV's thread pool does not survive ``fork``: a child that sets OpenCV's thread count waits
    for ever on the parent's pool threads, which it does not have (``pthread_cond_destroy`` with
    waiters). So the pool is stopped (one thread) before each fork, and both sides get the count back."""
    _FORK_OPENCV_THREADS.append(cv2.getNumThreads())
    cv2.setNumThreads(1)


def _opencv_after_fork() -> None:
    if _FORK_OPENCV_THREADS:
        cv2.setNumThreads(_FORK_OPENCV_THREADS.pop())


_FORK_OPENCV_THREADS: list[int] = []
if hasattr(os, "register_at_fork"):  # POSIX
    os.register_at_fork(before=_opencv_before_fork, after_in_parent=_opencv_after_fork,
                        after_in_child=_opencv_after_fork)


def _check_anchors(anchors, n, tracker) -> dict:
    """``{frame: (P, 2) float64}`` of the annotated frames, checked against the video and the tracker."""
    if not isinstance(anchors, dict) or not anchors:
        raise ValueError(f"anchors: expected a non-empty dict {{frame: (P, 2) shape}}, got {type(anchors).__name__}")
    anchors = {int(k): np.asarray(v, dtype=np.float64) for k, v in anchors.items()}
    bad = [k for k in anchors if not 0 <= k < n]
    if bad:
        raise ValueError(f"anchors: frames must lie in [0, {n}), got {sorted(bad)[:10]}")
    shapes = {v.shape for v in anchors.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2 or next(iter(shapes))[1] != 2:
        raise ValueError(f"anchors: expected (P, 2) shapes, all alike, got {sorted(shapes)}")
    bad = [k for k, v in anchors.items() if not np.all(np.isfinite(v))]
    if bad:
        raise ValueError(f"anchors: frames {sorted(bad)[:10]} have missing (NaN) or infinite points")
    if tracker is not None and next(iter(shapes))[0] != tracker.fitter.n_points:
        raise ValueError(f"anchors: the tracker has {tracker.fitter.n_points} points, the anchors "
                         f"{next(iter(shapes))[0]}")
    return anchors


@_one_thread
def _train_on_anchors(src, anchors, fitter_options) -> Tracker:
    keys = sorted(anchors)
    return Tracker.from_estimate([src.one(k) for k in keys], np.stack([anchors[k] for k in keys]),
                                 fitter_options=fitter_options)


class _Outputs:
    """The per-frame arrays of a :class:`TrackResult`, the annotated frames set, filled by work units."""

    def __init__(self, n, anchors):
        P = next(iter(anchors.values())).shape[0]
        self.landmarks = np.full((n, P, 2), np.nan, np.float32)
        self.residual = np.full(n, np.nan, np.float32)
        self.distance = np.full(n, np.nan, np.float32)
        self.failed = np.zeros(n, bool)
        self.reinitialised = np.zeros(n, bool)
        self.direction = np.full(n, -2, np.int8)
        self.point_confidence = np.full((n, P), np.nan, np.float32)
        for k, v in anchors.items():
            self.landmarks[k] = v
            self.direction[k] = 0
        self.n_fitted = 0

    def add(self, out) -> int:
        """Store a :func:`_run_unit` result; returns the number of frames it fitted."""
        idx, S, R, D, F, I, Dir, PC = out
        self.landmarks[idx], self.residual[idx], self.distance[idx] = S, R, D
        self.point_confidence[idx] = PC
        self.failed[idx], self.reinitialised[idx], self.direction[idx] = F, I, Dir
        self.n_fitted += len(idx)
        return len(idx)

    def result(self, tracker, **kwargs) -> TrackResult:
        """The :class:`TrackResult`, with the tracker's confidence of every fitted frame."""
        n = len(self.direction)
        pred = np.full(n, np.nan, np.float32)
        conf = np.full(n, np.nan, np.float32)
        fitted = (self.direction != -2) & (self.direction != 0)
        pred[fitted] = tracker.predicted_error(self.residual[fitted], self.distance[fitted])
        conf[fitted] = tracker.confidence(self.residual[fitted], self.distance[fitted])
        conf[self.failed] = 0.0
        conf[self.direction == 0] = 1.0
        return TrackResult(landmarks=self.landmarks, confidence=conf, predicted_error=pred, residual=self.residual,
                           failed=self.failed, reinitialised=self.reinitialised, direction=self.direction,
                           n_fitted=self.n_fitted, point_confidence=self.point_confidence, **kwargs)


class _Progress:
    """The tqdm bar over the frames to track and the throttled ``callback(frames_done, frames_total)``."""

    def __init__(self, total, progress, callback, *, desc="tracking"):
        from tqdm import tqdm

        self.total, self.done, self.callback = int(total), 0, callback
        self.bar = tqdm(total=total, desc=desc, unit="frame", disable=None if progress is None else not progress)
        self.last_call = -np.inf

    def update(self, k) -> None:
        self.done += k
        self.bar.update(k)
        self._report(min(self.done, self.total))

    def _report(self, done, *, final=False) -> None:
        now = time.perf_counter()
        if self.callback is not None and (final or now - self.last_call >= 0.05):
            self.last_call = now
            self.callback(int(done), self.total)

    def close(self) -> None:
        self.bar.close()

    def finish(self) -> None:
        """The callback's last call (always made)."""
        self._report(self.total, final=True)


def _run_units(tracker, src, anchors, units, store, *, workers, open_frames):
    """Track every unit, in this process or shared among ``workers`` forked ones; ``store(out)`` each."""
    _WORKER.clear()
    _WORKER.update(tracker=tracker, anchors=anchors, open=(lambda: src.frames) if open_frames is None else open_frames)
    if src.is_array:
        _WORKER["frames"] = src
    try:
        pool = process_pool(workers) if int(workers) > 1 and len(units) >= 2 else None
        if pool is None:  # one process (or no fork)
            for u in units:
                store(_run_unit(tracker, src, anchors, u))
            return
        order = sorted(units, key=lambda u: -(u[2] - u[1]))  # longest units first, for balance
        done = False
        try:
            for _, out in _pool_results(pool, _worker_unit, order):
                store(out)
            done = True
        finally:  # on an error, the units not started are dropped and nothing waits for those running
            pool.shutdown(wait=done, cancel_futures=True)
    finally:
        _WORKER.clear()


def _check_run_options(*, workers, grow_rounds, fitter_options, n_review=0) -> None:
    """Refuse a tracking run's options of the wrong type or range (before a frame is read or a file opened)."""
    for name, value, low in (("workers", workers, 1), ("grow_rounds", grow_rounds, 0), ("n_review", n_review, 0)):
        check_count(name, value, low)
    if fitter_options is not None and not isinstance(fitter_options, dict):
        raise ValueError(f"fitter_options: expected a dict of model.FitterOptions changes, got "
                         f"{type(fitter_options).__name__}")


def track_frames(frames, anchors, *, tracker=None, workers=1, progress=None, fitter_options=None,
                 open_frames=None, progress_callback=None, grow_rounds=GROW_ROUNDS) -> TrackResult:
    """Track a sequence from its annotated frames.

    Parameters
    ----------
    frames : (n, H, W) or (n, H, W, 3) uint8 ndarray, or a FrameSource
        The video (grey or BGR). A source must support ``len`` and frame-exact ``read(k)``.
    anchors : dict {frame: (P, 2) array_like}
        The annotated frames (at least 3 for a new tracker; all points finite).
    tracker : Tracker, optional
        A trained tracker (default: one trained on ``anchors``).
    workers : int
        Processes tracking gaps in parallel (1: in this process). With more than one and a source,
        ``open_frames`` must open a new source in each worker.
    progress : bool or None
        tqdm bar over frames (None: only on a terminal).
    fitter_options : dict, optional
        Fitter options changed from the defaults of :class:`model.FitterOptions`, when training
        (see :meth:`Tracker.from_estimate`).
    open_frames : callable, optional
        ``open_frames() -> FrameSource``, for workers (default: use ``frames``, an array or re-openable).
    progress_callback : callable, optional
        ``progress_callback(frames_done, frames_total)``, called from this thread as work units
        finish (at most about 20 times a second, always once at the end of the pass; the rounds of
        coverage growth after it show their own bars).
    grow_rounds : int
        Rounds of coverage growth after the pass, where it holds failed or low-confidence runs
        (below the tracker's ``grow_below``; elsewhere nothing changes): confident frames that extend
        the training set's coverage (:func:`grow_training`) are added to the model, weighted below a
        person's and kept from round to round, and those runs are tracked again with it from both
        ends, the tracker's ``grow_margin`` frames beyond them within their gap. 0: never.

    Returns
    -------
    TrackResult
    """
    _check_run_options(workers=workers, grow_rounds=grow_rounds, fitter_options=fitter_options)
    n = len(frames)
    anchors = _check_anchors(anchors, n, tracker)
    src = _Frames(frames)
    t0 = time.perf_counter()
    trained_here = tracker is None
    if trained_here:
        tracker = _train_on_anchors(src, anchors, fitter_options)
    t_train = time.perf_counter() - t0
    units = _units(n, anchors)
    out = _Outputs(n, anchors)
    t1 = time.perf_counter()
    prog = _Progress(n - len(anchors), progress, progress_callback)
    try:
        _run_units(tracker, src, anchors, units, lambda o: prog.update(out.add(o)), workers=workers,
                   open_frames=open_frames)
    finally:
        prog.close()
    prog.finish()
    info = _pass_info(tracker, units, workers=int(workers), on_anchors=trained_here)
    result = out.result(tracker, seconds=time.perf_counter() - t1, train_seconds=t_train, info=info)
    return _grow(result, src, anchors, units, tracker, rounds=grow_rounds, workers=workers, open_frames=open_frames,
                 progress=progress)


def _pass_info(tracker, units, *, on_anchors, **more) -> dict:
    """A pass's ``TrackResult.info``: its units, the tracker's calibration and, for a tracker trained on the
    annotated frames (``on_anchors``), each one's held-out fit error (``Tracker.held_out_error``, in
    their order), and ``more``."""
    info = {"units": len(units), **more, "calibration": [float(c) for c in tracker.calibration]}
    if on_anchors:
        info["held_out_error"] = [None if not np.isfinite(e) else float(e) for e in tracker.held_out_error]
    return info


def _grow(result, src, anchors, units, tracker, *, rounds, workers, open_frames, progress=False):
    """``result`` after ``rounds`` rounds of coverage growth (:func:`_grow_round`; each a no-op where no run is
    lost), each round's model trained with ``tracker``'s fitter and tracker options."""
    grown, images = {}, {}
    fitter_options = tracker.fitter.options.as_dict()
    for r in range(int(rounds)):
        result, grown = _grow_round(result, src, anchors, units, fitter_options, grown, images,
                                    options=tracker.options, workers=workers, open_frames=open_frames,
                                    progress=progress, index=r + 1)
    return result


def _grow_round(result, src, anchors, units, fitter_options, grown, images, *, options, workers, open_frames,
                progress=False, index=1):
    """One round of coverage growth: retrain with confident tracked frames added (those of earlier
    rounds kept, with their shapes as ``result`` tracked them), track the lost runs again
    (:func:`_lost_spans`); ``(result, grown)``. ``images``: the training frames read so far, by frame
    (filled here)."""
    from ._recover import _read_once, grow_training

    low = _lost_frames(result, below=options["grow_below"])
    lost = _lost_units(low, units)
    if not lost:
        return result, grown
    extra = grow_training(result, src, anchors, grown=grown, images=images)
    if not extra:
        return result, grown
    grown = {k: (result.landmarks[k].astype(np.float64), w) for k, (_, w) in grown.items()} | extra
    keys = sorted(anchors) + sorted(grown)
    shapes = np.stack([anchors[k] for k in sorted(anchors)] + [grown[k][0] for k in sorted(grown)])
    weights = [1.0] * len(anchors) + [grown[k][1] for k in sorted(grown)]
    t0 = time.perf_counter()
    tracker = Tracker.from_estimate(_read_once(src, keys, images), shapes, weights=weights,
                                    fitter_options=fitter_options, **options)
    t1 = time.perf_counter()
    spans, ends = _lost_spans(result, low, lost, anchors, margin=options["grow_margin"])
    out = _Outputs(len(src), anchors)
    n_frames = sum(len(_unit_frames(u)) for u in spans)
    prog = _Progress(n_frames, progress, None, desc=f"coverage growth {index}")
    try:
        _run_units(tracker, src, anchors | ends, spans, lambda o: prog.update(out.add(o)), workers=workers,
                   open_frames=open_frames)
    finally:
        prog.close()
    new = out.result(tracker)
    info = dict(result.info, grown=sorted(grown), regrown_units=len(lost) + result.info.get("regrown_units", 0),
                regrown_frames=n_frames + result.info.get("regrown_frames", 0))
    return _merged(result, new, seconds=result.seconds + time.perf_counter() - t1,
                   train_seconds=result.train_seconds + t1 - t0, info=info), grown


def _unit_frames(unit) -> np.ndarray:
    """The frames a work unit (:func:`_units`) tracks, ascending."""
    kind, a, b = unit
    return np.arange(0, b) if kind == "back" else np.arange(a + 1, b)


def _lost_frames(result, *, below, min_length=3) -> np.ndarray:
    """``(n_frames,)`` bool: the frames of the lost runs, stretches holding a failed frame or ``min_length``
    frames in a row below confidence ``below``."""
    from ._recover import _low_runs

    conf = np.nan_to_num(np.asarray(result.confidence, np.float64), nan=1.0)  # NaN: an annotated frame
    lost = np.zeros(len(conf), bool)
    for a, b in _low_runs(np.asarray(result.failed), conf, low=below, min_low=min_length):
        lost[a:b] = True
    return lost


def _lost_units(low, units) -> list:
    """The units holding a frame of ``low``, the ``(n_frames,)`` bool mask of the lost runs
    (:func:`_lost_frames`)."""
    return [u for u in units if low[_unit_frames(u)].any()]


def _lost_spans(result, low, units, anchors, *, margin):
    """The stretches of ``units`` that coverage growth tracks again: each lost run (``low``, the mask of
    :func:`_lost_frames`) and ``margin`` frames either side, within its unit, as work units whose ends are
    the frames beyond them (annotated, or tracked outside any lost run: their shapes in ``ends``);
    ``(spans, ends)``."""
    from ._review import _runs

    n = len(low)
    spans, ends = [], {}
    for unit in units:
        kind, lo, hi = unit
        first = _unit_frames(unit)[0]
        for a, b in _runs(low[first:hi], merge_gap=2 * margin):
            start, stop = first + a - margin - 1, first + b + margin  # the frames the span starts from
            if kind == "back" and start < 0:
                spans.append(("back", -1, min(stop, hi)))
            elif kind == "fwd" and stop >= n:
                spans.append(("fwd", max(start, lo), n))
            else:
                spans.append(("gap", max(start, lo, 0), min(stop, hi, n - 1)))
            ends |= {k: result.landmarks[k].astype(np.float64) for k in spans[-1][1:]
                     if 0 <= k < n and k not in anchors}
    return spans, ends


def _merged(old, new, **kwargs) -> TrackResult:
    """``old`` with the frames ``new`` tracked (its ``direction`` not -2) replaced by ``new``'s."""
    m = (new.direction != -2) & (new.direction != 0)
    fields = ("landmarks", "confidence", "predicted_error", "residual", "failed", "reinitialised", "direction",
              "point_confidence")
    arrays = {}
    for name in fields:
        a, b = getattr(old, name), getattr(new, name)
        if a is not None and b is not None:  # (a result may come without point confidences)
            a = np.array(a, copy=True)
            a[m] = b[m]
        arrays[name] = a
    return TrackResult(**arrays, n_fitted=old.n_fitted + new.n_fitted, **kwargs)


# ---------------------------------------------------------------------------- sessions
def track_session(session, *, workers=1, progress=None, fitter_options=None, n_review=20,
                  source="tracker:aam", progress_callback=None, from_proposals=False,
                  grow_rounds=GROW_ROUNDS) -> TrackResult:
    """Retrain from a session's manual and corrected frames and track every other frame.

    Manual and corrected landmarks are never overwritten. Tracked frames get status ``TRACKED``
    with their confidence; frames whose failure was not recovered get ``REJECTED`` (landmarks
    kept, confidence 0); every point keeps its own confidence (``Session.point_confidence``). The
    frames of :func:`review_session`'s list (one per failed or low-confidence run, then those that
    would most reduce the error) are marked "to review" (replacing the tracker's earlier marks,
    keeping anyone else's), and the iteration is recorded in the session.

    Parameters
    ----------
    session : Session or str or Path
        An open writable session, or the path of one (opened and closed here).
    workers : int
        Processes tracking gaps between annotated frames in parallel.
    progress : bool or None
        tqdm bar (None: only on a terminal).
    fitter_options : dict, optional
        Fitter options changed from the defaults of :class:`model.FitterOptions` (see
        :meth:`Tracker.from_estimate`).
    n_review : int
        Frames to mark "to review".
    source : str
        Recorded as the landmarks' source.
    progress_callback : callable, optional
        ``progress_callback(frames_done, frames_total)`` as frames are tracked (see
        :func:`track_frames`; at most about 20 calls a second).
    from_proposals : bool
        Also train on the frames with status ``PROPOSED`` (``facedisk prelabel``'s), as they are:
        the zero-click start. The proposals keep their status (the tracker never writes over them).
    grow_rounds : int
        Rounds of coverage growth where the pass loses runs (see :func:`track_frames`; 0: none).

    Returns
    -------
    TrackResult
    """
    from facedisk.capture import Session

    _check_run_options(workers=workers, grow_rounds=grow_rounds, fitter_options=fitter_options, n_review=n_review)
    if not isinstance(session, Session):
        with Session.open(session, mode="r+") as s:
            return track_session(s, workers=workers, progress=progress, fitter_options=fitter_options,
                                 n_review=n_review, source=source, progress_callback=progress_callback,
                                 from_proposals=from_proposals, grow_rounds=grow_rounds)
    anchors, protected = _session_anchors(session, from_proposals=from_proposals)
    src = session.source()
    try:
        result = track_frames(src, anchors, workers=workers, progress=progress, fitter_options=fitter_options,
                              open_frames=session.source, progress_callback=progress_callback,
                              grow_rounds=grow_rounds)
    finally:
        src.close()
    _save_tracking(session, result, anchors, protected, workers=workers, fitter_options=fitter_options,
                  n_review=n_review, source=source)
    return result


def _session_anchors(session, *, from_proposals=False):
    """The annotated frames a writable session is tracked from, and which frames a person holds.

    Returns
    -------
    anchors : dict {frame: (P, 2) float64 ndarray}
        The manual and corrected frames with all their points (at least 3).
    protected : (n_frames,) bool ndarray
        Manual and corrected frames (never overwritten).
    """
    from facedisk.capture import Status

    if session.mode != "r+":
        raise ValueError(f"session: {session.path} is open read-only; open it with mode='r+'")
    lm = session.landmarks
    protected = np.isin(session.status, [int(Status.MANUAL), int(Status.CORRECTED)])
    train = protected | (from_proposals & (session.status == int(Status.PROPOSED)))
    complete = np.isfinite(lm).all(axis=(1, 2))
    keys = np.flatnonzero(train & complete)
    partial = np.flatnonzero(train & ~complete & np.isfinite(lm).any(axis=(2, 1)))
    if partial.size:
        _log.warning("%s: %d annotated frame(s) with some points missing are not trained on (frames %s); "
                     "place their missing points in 'facedisk annotate'", session.path, partial.size,
                     ", ".join(map(str, partial[:10].tolist())) + (", ..." if partial.size > 10 else ""))
    if len(keys) < 3:
        raise ValueError(f"{session.path}: tracking needs at least 3 frames with all their landmarks "
                         f"manual or corrected, found {len(keys)} (import some with "
                         "'facedisk landmarks import SESSION.h5 --pts DIR')")
    anchors = {int(k): lm[k].astype(np.float64) for k in keys}
    _refuse_unusable_anchors(session, anchors)
    return anchors, protected


def _refuse_unusable_anchors(session, anchors: dict) -> None:
    """Refuse to train on a frame whose landmarks cannot be a face (``facedisk.capture.face_problems``)."""
    from facedisk.capture import face_problems

    problems = face_problems(np.stack(list(anchors.values())), session.frame_size)
    bad = [(k, p) for k, p in zip(anchors, problems) if p]
    if bad:
        k, problem = bad[0]
        files = session.file_numbers
        frame = f"frame {k}" + ("" if files is None else f" (image file {int(files[k])})")
        raise ValueError(f"{session.path}: {frame}'s landmarks cannot be trained on: {problem} ({len(bad)} "
                         "such frame(s); correct them in 'facedisk annotate' or import them again with "
                         "'facedisk landmarks import ... --force')")


def _save_tracking(session, result, anchors, protected, *, workers, fitter_options, n_review, source):
    """Store a :class:`TrackResult` in the session (one batch): landmarks, review marks, the iteration.

    Manual and corrected (``protected``) frames are left as they are; see :func:`track_session`.
    """
    from facedisk.capture import Status
    from ._review import review_frames

    fitted = (result.direction != -2) & (result.direction != 0) & ~protected
    ok = fitted & ~result.failed
    bad = fitted & result.failed
    # the list `facedisk review` gives of the session as it is about to be written
    items = review_frames(result.landmarks, np.where(bad, 0.0, result.confidence), tracked=fitted, failed=bad,
                          n=n_review)
    review = np.asarray([it["frame"] for it in items], np.int64)
    old = [f for f, why in session.review_reasons.items() if str(why).startswith("tracker")]
    with session.batch():
        for frames, status in ((ok, Status.TRACKED), (bad, Status.REJECTED)):
            if frames.any():
                f = np.flatnonzero(frames)
                confidence = result.confidence[f] if status == Status.TRACKED else np.zeros(len(f), np.float32)
                session.set_landmarks(f, result.landmarks[f], status=status, source=source, confidence=confidence,
                                      point_confidence=result.point_confidence[f])
        if old:
            session.clear_review(np.asarray(sorted(old)), source=source)
        if len(review):
            session.set_review(review, [it["reason"] for it in items], source=source)
        record = _iteration_record(result, anchors, fitted, review, iteration=len(session.iterations) + 1,
                                   workers=workers, fitter_options=fitter_options)
        session.append_iteration(record, source=source)


def _iteration_record(result, anchors, fitted, review, *, iteration, workers, fitter_options) -> dict:
    """The session's record of a tracking pass: what it was trained on, what it tracked, how fast, the
    review list it left, its calibration and options."""
    from facedisk.model import FitterOptions

    keys = sorted(anchors)
    ok, bad = fitted & ~result.failed, fitted & result.failed
    e = result.predicted_error[fitted]
    return {
        "iteration": iteration,
        "time": time.time(),
        "n_annotated": int(len(keys)),
        "annotated_frames": [int(k) for k in keys],
        "n_tracked": int(ok.sum()),
        "n_rejected": int(bad.sum()),
        "n_reinitialised": int(result.reinitialised[fitted].sum()),
        "frames_per_second": float(result.frames_per_second),
        "seconds": float(result.seconds),
        "train_seconds": float(result.train_seconds),
        "workers": int(workers),
        "mean_confidence": float(np.nanmean(result.confidence[fitted])) if fitted.any() else None,
        "median_predicted_error": float(np.median(e)) if e.size else None,
        "review": [int(k) for k in review],
        "grown_frames": [int(k) for k in result.info.get("grown", [])],
        "calibration": result.info.get("calibration"),
        "held_out_error": result.info.get("held_out_error"),
        "fitter_options": {k: (list(v) if isinstance(v, tuple) else v)
                           for k, v in FitterOptions().replace(**(fitter_options or {})).as_dict().items()},
    }

"""Quality report of the tracking stage of a session (HTML with PNG figures, and report.json).

:func:`write_track_report` reads a session (``Session.open(path, mode="r")``) and writes, through
:class:`model._report.Report`: the confidence over the frames with the annotated, rejected and
to-review frames marked; the frame-to-frame landmark motion and its largest jumps; a histogram of
the confidence; the counts per status; the tracker's iterations (training frames, speed,
re-initialisations); thumbnails of the lowest-confidence and to-review frames with their landmarks;
and, given a ground truth, the error per frame (NME, in % of the inter-ocular distance) and the
Spearman correlation of the confidence with it. Every figure's numbers are in ``report.json``.
"""

from __future__ import annotations

import logging
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["write_track_report", "ocular_points", "interocular_distance", "nme"]

_log = logging.getLogger("facedisk.annotate")

#: Characters a line of a thumbnail's title holds (2.1 inches at 7.5 points).
_TITLE_WIDTH = 34
_STATUS_COLOURS = {"NONE": "#bbbbbb", "MANUAL": "#2ca02c", "TRACKED": "#1f77b4", "CORRECTED": "#9467bd",
                   "REJECTED": "#d62728", "PROPOSED": "#e377c2"}


# --------------------------------------------------------------------------- normaliser
def ocular_points(scheme):
    """The points whose centres give a scheme's inter-ocular distance.

    The pupils when the scheme names them (``left_pupil``/``right_pupil`` points, or a ``pupils``
    group of two points: fgnet68's 31 and 36), else the centres of the ``left_eye`` and
    ``right_eye`` groups (ibug68: 36-41 and 42-47; imm58), else None.

    Parameters
    ----------
    scheme : LandmarkScheme or str

    Returns
    -------
    (left, right, label) : (tuple of int, tuple of int, str), or None
    """
    from facedisk.capture import get_scheme

    sch = get_scheme(scheme)
    names = list(sch.point_names)
    if "left_pupil" in names and "right_pupil" in names:
        return (names.index("left_pupil"),), (names.index("right_pupil"),), "pupils"
    pupils = sch.groups.get("pupils", ())
    if len(pupils) == 2:
        return (pupils[0],), (pupils[1],), "pupils"
    le, re_ = sch.groups.get("left_eye", ()), sch.groups.get("right_eye", ())
    if le and re_:
        return tuple(le), tuple(re_), "eye centres"
    return None


def interocular_distance(landmarks, scheme):
    """Per-frame normalising distance of landmarks of a scheme.

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) or (n_points, 2) array_like
    scheme : LandmarkScheme or str

    Returns
    -------
    distance : (n_frames,) float64
        The inter-ocular distance (:func:`ocular_points`); for a scheme without eyes the diagonal of
        the landmarks' bounding box. NaN where the points are missing.
    label : str
        What was measured (``"pupils"``, ``"eye centres"``, ``"bounding-box diagonal"``).
    """
    L = np.asarray(landmarks, np.float64)
    if L.ndim == 2:
        L = L[None]
    if L.ndim != 3 or L.shape[2] != 2:
        raise ValueError(f"landmarks: expected (n_frames, n_points, 2), got shape {L.shape}")
    pts = ocular_points(scheme)
    if pts is None:
        lo, hi = np.min(L, axis=1), np.max(L, axis=1)  # NaN propagates
        return np.linalg.norm(hi - lo, axis=1), "bounding-box diagonal"
    left, right, label = pts
    d = np.linalg.norm(L[:, list(left)].mean(axis=1) - L[:, list(right)].mean(axis=1), axis=1)
    return d, label


def nme(landmarks, truth, scheme):
    """Mean point-to-point error per frame in % of the truth's inter-ocular distance.

    Parameters
    ----------
    landmarks, truth : (n_frames, n_points, 2) array_like
    scheme : LandmarkScheme or str

    Returns
    -------
    errors : (n_frames,) float64
        NaN where either has no landmarks.
    label : str
        The normaliser (see :func:`interocular_distance`).
    """
    L, T = np.asarray(landmarks, np.float64), np.asarray(truth, np.float64)
    if L.shape != T.shape:
        raise ValueError(f"truth: expected the landmarks' shape {L.shape}, got {T.shape}")
    d, label = interocular_distance(T, scheme)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = 100.0 * np.linalg.norm(L - T, axis=2).mean(axis=1) / d
    e[~np.isfinite(e)] = np.nan
    return e, label


# --------------------------------------------------------------------------- helpers
def _load_truth(truth, shape):
    if isinstance(truth, (str, Path)):
        p = Path(truth)
        try:
            if p.suffix.lower() == ".npz":
                with np.load(p, allow_pickle=False) as z:
                    if "landmarks" not in z.files:
                        raise ValueError(f"{p}: expected a 'landmarks' array, the file has {sorted(z.files)}")
                    arr = np.asarray(z["landmarks"])
            else:
                arr = np.load(p, allow_pickle=False)
        except FileNotFoundError:
            raise FileNotFoundError(f"{p}: no such ground-truth file") from None
        except (OSError, ValueError) as exc:
            if str(exc).startswith(str(p)):
                raise
            raise ValueError(f"{p}: cannot read the ground truth: {exc}") from None
        where = str(p)
    else:
        arr, where = np.asarray(truth), "truth"
    if arr.ndim != 3 or arr.shape[2] != 2 or not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{where}: expected landmarks (n_frames, n_points, 2), got shape {arr.shape}")
    if arr.shape != tuple(shape):
        raise ValueError(f"{where}: expected landmarks of the session's shape {tuple(shape)} "
                         f"(n_frames, n_points, 2), got {arr.shape}")
    return arr.astype(np.float64)


def _nan_stats(v):
    v = np.asarray(v, np.float64)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0, "mean": None, "median": None, "p90": None, "max": None}
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def _motion(L, iod):
    """Per frame (from the previous one): mean and max point displacement in % of the IOD."""
    n = L.shape[0]
    mean = np.full(n, np.nan)
    peak = np.full(n, np.nan)
    if n > 1:
        d = np.linalg.norm(np.diff(L, axis=0), axis=2)  # (n-1, P)
        norm = 0.5 * (iod[1:] + iod[:-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = np.isfinite(d).all(axis=1) & (norm > 0)
            mean[1:][ok] = 100.0 * d[ok].mean(axis=1) / norm[ok]
            peak[1:][ok] = 100.0 * d[ok].max(axis=1) / norm[ok]
    return mean, peak


def _spread(order, gap, n):
    """The first ``n`` frames of ``order`` at least ``gap`` frames apart."""
    picks = []
    for k in order:
        if len(picks) >= n:
            break
        if all(abs(int(k) - q) >= gap for q in picks):
            picks.append(int(k))
    return picks


def _thumbnail_frames(conf, status, review, has_lm, n):
    from facedisk.capture import Status

    auto = np.isin(status, [int(Status.TRACKED), int(Status.REJECTED)]) & has_lm
    c = np.where(np.isfinite(conf), conf, 0.0)
    rev = [int(k) for k in review if has_lm[k]]
    rev.sort(key=lambda k: (c[k], k))
    gap = max(1, len(status) // (4 * max(n, 1)))  # not a run of neighbours of one bad stretch
    low = _spread(np.flatnonzero(auto)[np.argsort(c[auto], kind="stable")], gap, n)
    picks = []
    # alternate: the lowest-confidence frames and the frames to review, so both are shown
    for a, b in zip(low + [None] * len(rev), rev + [None] * len(low)):
        for k in (a, b):
            if k is not None and k not in picks and len(picks) < n:
                picks.append(k)
        if len(picks) >= n:
            break
    return sorted(picks, key=lambda k: (c[k], k))


def _draw(ax, img, pts, scheme, *, truth=None):
    from matplotlib.collections import LineCollection

    ax.imshow(img[..., ::-1] if img.ndim == 3 else img, cmap=None if img.ndim == 3 else "gray",
              interpolation="bilinear")
    ok = np.isfinite(pts).all(axis=1)
    if ok.any():
        P = pts[ok]
        lo, hi = P.min(axis=0), P.max(axis=0)
        c, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max() * 1.3 + 4
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] + half, c[1] - half)
    if truth is not None:
        tk = np.isfinite(truth).all(axis=1)
        ax.scatter(truth[tk, 0], truth[tk, 1], s=6, c="white", marker="+", linewidths=0.6, zorder=2)
    cols = scheme.point_colours()
    if len(scheme.edges):
        e = [(a, b) for a, b in scheme.edges if ok[a] and ok[b]]
        if e:
            segs = [pts[[a, b]] for a, b in e]
            ax.add_collection(LineCollection(segs, colors=[cols[a] for a, _ in e], linewidths=0.8, zorder=3))
    ax.scatter(pts[ok, 0], pts[ok, 1], s=4, c=[cols[i] for i in np.flatnonzero(ok)], zorder=4)
    ax.set_xticks([])
    ax.set_yticks([])


# --------------------------------------------------------------------------- the report
#: The most frames :func:`write_track_report` draws (20 rows of 6: a figure a page can hold).
TRACK_REPORT_MAX_THUMBNAILS = 120


def write_track_report(session_path, directory, *, truth=None, n_thumbnails: int = 12, n_jumps: int = 10,
                       title: str | None = None) -> Path:
    """Write the tracking report of a session (PNG figures, report.json, index.html).

    Parameters
    ----------
    session_path : str, Path or Session
        The session file (opened read-only here), or an open session.
    directory : str or Path
        The report folder (created; files of the same names replaced).
    truth : str, Path or (n_frames, n_points, 2) array_like, optional
        Ground-truth landmarks: an ``.npz`` with a ``landmarks`` array (as
        ``sample_videos/sample_actor_truth.npz``), an ``.npy`` file or an array. Adds the error
        per frame (NME in % of the inter-ocular distance, :func:`nme`) and the Spearman
        correlation of the confidence with it.
    n_thumbnails : int
        Lowest-confidence and to-review frames drawn with their landmarks (only those decoded), at most
        :data:`TRACK_REPORT_MAX_THUMBNAILS`.
    n_jumps : int
        Largest frame-to-frame motions listed.
    title : str, optional
        Page title (default ``"Tracking: <session file name>"``).

    Returns
    -------
    Path
        The ``index.html`` written.
    """
    from facedisk.capture import Session

    if isinstance(session_path, Session):
        return _write(session_path, directory, truth=truth, n_thumbnails=n_thumbnails, n_jumps=n_jumps,
                      title=title)
    with Session.open(session_path, mode="r") as s:
        return _write(s, directory, truth=truth, n_thumbnails=n_thumbnails, n_jumps=n_jumps, title=title)


def _write(s, directory, *, truth, n_thumbnails, n_jumps, title):
    from facedisk.model import Report

    if int(n_thumbnails) < 0 or int(n_jumps) < 0:
        raise ValueError(f"n_thumbnails, n_jumps: expected non-negative counts, got {n_thumbnails}, {n_jumps}")
    if int(n_thumbnails) > TRACK_REPORT_MAX_THUMBNAILS:
        raise ValueError(f"n_thumbnails: expected at most {TRACK_REPORT_MAX_THUMBNAILS} frames, got {n_thumbnails}")
    d = _Track.read(s, truth)
    rep = Report(directory, title or f"Tracking: {s.path.name}")
    _add_overview(rep, s, d)
    _add_status_counts(rep, d)
    _add_confidence_timeline(rep, d)
    _add_confidence_histogram(rep, d)
    _add_motion(rep, d, n_jumps=int(n_jumps))
    _add_iterations(rep, d)
    _add_annotation_check(rep, d)
    if d.review.size:
        _add_review_table(rep, d)
    # before the thumbnails: they show the error
    err = None if d.truth is None else _add_truth_error(rep, d)
    _add_thumbnails(rep, s, d, err, n_thumbnails=int(n_thumbnails))
    return rep.write()


@dataclass
class _Track:
    """What the report reads of a session, read once."""

    landmarks: np.ndarray  # (n, P, 2) float64, NaN where none
    truth: np.ndarray | None  # (n, P, 2) float64, the ground truth
    status: np.ndarray  # (n,) int64 Status values
    confidence: np.ndarray  # (n,) float64, NaN where none
    review: np.ndarray  # (R,) frames to review
    reasons: dict  # frame -> why it is to review
    iterations: list  # the tracker's recorded iterations (dicts)
    scheme: object  # LandmarkScheme
    n_frames: int
    by_status: dict  # Status name -> (k,) frames
    counts: dict  # Status name -> number of frames

    @classmethod
    def read(cls, s, truth) -> "_Track":
        """Read session ``s`` (and load ``truth``, checked against its landmarks' shape)."""
        from facedisk.capture import Status

        L = np.asarray(s.landmarks, np.float64)
        T = None if truth is None else _load_truth(truth, L.shape)
        status = np.asarray(s.status).astype(np.int64)
        by = {st.name: np.flatnonzero(status == int(st)) for st in Status}
        return cls(landmarks=L, truth=T, status=status, confidence=np.asarray(s.confidence, np.float64),
                   review=s.review_frames, reasons=s.review_reasons, iterations=s.iterations, scheme=s.scheme,
                   n_frames=s.n_frames, by_status=by, counts={k: int(v.size) for k, v in by.items()})

    @property
    def frames(self) -> np.ndarray:
        """(n,) frame numbers."""
        return np.arange(self.n_frames)

    @property
    def has_landmarks(self) -> np.ndarray:
        """(n,) bool: every point finite."""
        return np.isfinite(self.landmarks).all(axis=(1, 2))

    @property
    def annotated(self) -> np.ndarray:
        """Frames with a person's landmarks (manual, corrected)."""
        from facedisk.capture import Status

        return np.flatnonzero(np.isin(self.status, [int(Status.MANUAL), int(Status.CORRECTED)]))

    @property
    def auto(self) -> np.ndarray:
        """(n,) bool: the tracker's frames (tracked, rejected)."""
        from facedisk.capture import Status

        return np.isin(self.status, [int(Status.TRACKED), int(Status.REJECTED)])

    @property
    def auto_confidence(self) -> np.ndarray:
        """The finite confidences of the tracker's frames."""
        return self.confidence[self.auto & np.isfinite(self.confidence)]

    def status_name(self, k: int) -> str:
        from facedisk.capture import Status

        return Status(self.status[k]).name


def _frame_xlim(ax, n):
    ax.set_xlim(-0.01 * n - 0.5, 1.01 * n - 0.5)


def _conf_cell(c):
    """A table cell of a confidence: empty when NaN."""
    return "" if not np.isfinite(c) else float(c)


# --------------------------------------------------------------------------- sections
def _add_overview(rep, s, d: _Track) -> None:
    """The session's description, and its numbers in report.json."""
    n, its = d.n_frames, d.iterations
    rep.add_text(f"Session {s.path} ({n} frames, {s.frame_size[0]}x{s.frame_size[1]}, {s.fps:g} fps, scheme "
                 f"{d.scheme.name}, video {s.video_path.name}); {len(its)} tracker iteration"
                 f"{'s' if len(its) != 1 else ''} recorded.")
    rep.add_json("session", str(s.path))
    rep.add_json("video", str(s.video_path))
    rep.add_json("n_frames", n)
    rep.add_json("scheme", d.scheme.name)
    rep.add_json("status_counts", d.counts)
    rep.add_json("n_review", int(d.review.size))
    rep.add_json("n_iterations", len(its))
    rep.add_json("confidence", _nan_stats(d.auto_confidence))


def _add_status_counts(rep, d: _Track) -> None:
    """Frames per status: a bar chart and a table."""
    from facedisk.model import new_figure

    rep.add_heading("Frames per status")
    n, counts = d.n_frames, d.counts
    fig, ax = new_figure(figsize=(6.4, 2.8))
    names = list(counts)
    bars = ax.barh(names[::-1], [counts[k] for k in names[::-1]],
                   color=[_STATUS_COLOURS[k] for k in names[::-1]])
    ax.bar_label(bars, labels=[f"{counts[k]} ({100 * counts[k] / max(n, 1):.1f}%)" for k in names[::-1]],
                 padding=3, fontsize=8)
    ax.set_xlim(0, max(1, max(counts.values())) * 1.25)
    ax.set_xlabel("frames")
    ax.set_title(f"{n} frames; {d.review.size} to review")
    rep.add_figure("status_counts", fig, "Frames per landmark status (manual: annotated by a person; corrected: "
                   "a person's correction of a tracked frame; tracked; rejected: a failure the tracker did not "
                   "recover; proposed: a generic landmarker's unchecked proposal; none: no landmarks).",
                   data={"counts": counts, "n_frames": n, "n_review": int(d.review.size)})
    rep.add_table("status", [[k, counts[k], f"{100 * counts[k] / max(n, 1):.1f}%"] for k in names],
                  header=["status", "frames", "share"], caption="Frames per status")


def _add_confidence_timeline(rep, d: _Track) -> None:
    """The confidence over the frames (and 1 - confidence on a log scale), the other statuses marked."""
    rep.add_heading("Confidence over the video")
    by = d.by_status
    rep.add_figure("confidence_timeline", _fig_confidence_timeline(d), "Confidence of each tracked frame (1: the "
                   "calibrated predicted error is 0; 0.5 at 5% of the face's radius); ticks above: annotated frames "
                   "(manual, corrected; faint lines through both panels); crosses: rejected frames; triangles: "
                   "frames to review; grey: frames without landmarks. Below, 1 - confidence on a log scale (clipped "
                   "at 1e-5), where the dips of a confident track show.",
                   data={"frames": d.frames, "confidence": d.confidence, "status": d.status,
                         "manual": by["MANUAL"], "corrected": by["CORRECTED"], "rejected": by["REJECTED"],
                         "review": d.review, "review_reasons": {int(k): v for k, v in d.reasons.items()}})


def _fig_confidence_timeline(d: _Track):
    from facedisk.model import new_figure

    fig, (ax, ax2) = new_figure(2, 1, figsize=(11, 5.2), sharex=True, height_ratios=(1.6, 1))
    shown = np.where(d.auto, d.confidence, np.nan)
    _plot_confidence(ax, ax2, d, shown)
    # below: the doubt, 1 - confidence, on a log scale (the dips of a confident track show)
    ax2.plot(d.frames, np.clip(1.0 - shown, 1e-5, 1.0), lw=0.7, color=_STATUS_COLOURS["TRACKED"])
    if d.review.size:
        _plot_review(ax, ax2, d)
    rejected = d.by_status["REJECTED"]
    if rejected.size:
        ax2.scatter(rejected, np.ones(rejected.size), marker="x", s=18, color=_STATUS_COLOURS["REJECTED"], zorder=4)
    _shade_runs(d.by_status["NONE"], (ax, ax2))
    _frame_xlim(ax, d.n_frames)
    ax.set_ylim(-0.08, 1.08)
    ax.set_ylabel("confidence")
    ax.grid(alpha=0.3)
    fig.legend(loc="outside upper center", fontsize=8, ncol=5, frameon=False)
    ax2.set_yscale("log")
    ax2.set_ylim(1e-5, 1.5)
    ax2.set_xlabel("frame")
    ax2.set_ylabel("1 - confidence")
    ax2.grid(alpha=0.3)
    return fig


def _plot_confidence(ax, ax2, d: _Track, shown):
    """The tracked confidence; ticks (and faint lines through both panels) at annotated frames; rejected ones."""
    ax.plot(d.frames, shown, lw=0.7, color=_STATUS_COLOURS["TRACKED"], label="confidence (tracked)")
    for st in ("MANUAL", "CORRECTED"):
        f = d.by_status[st]
        if f.size:
            ax.scatter(f, np.full(f.size, 1.04), marker="|", s=60, color=_STATUS_COLOURS[st],
                       label=f"{st.lower()} ({f.size})", zorder=4, clip_on=False)
            for a in (ax, ax2):
                a.vlines(f, 0, 1, transform=a.get_xaxis_transform(), colors=_STATUS_COLOURS[st], lw=0.4,
                         alpha=0.35, zorder=0)
    f = d.by_status["REJECTED"]
    if f.size:
        ax.scatter(f, np.full(f.size, -0.04), marker="x", s=18, color=_STATUS_COLOURS["REJECTED"],
                   label=f"rejected ({f.size})", zorder=4, clip_on=False)


def _plot_review(ax, ax2, d: _Track):
    """Triangles at the frames to review, in both panels."""
    review, conf = d.review, d.confidence
    # no confidence: 1 on an annotated frame (a person's landmarks), else 0
    yv = np.where(np.isfinite(conf[review]), conf[review], np.where(np.isin(review, d.annotated), 1.0, 0.0))
    ax.scatter(review, yv, marker="v", s=22, facecolors="none", edgecolors="tab:orange",
               label=f"to review ({review.size})", zorder=5)
    ax2.scatter(review, np.clip(1.0 - yv, 1e-5, 1.0), marker="v", s=22, facecolors="none",
                edgecolors="tab:orange", zorder=5)


def _shade_runs(frames, axes):
    """Shade the runs of consecutive ``frames`` (sorted) on every axis of ``axes``."""
    if not frames.size:
        return
    br = np.flatnonzero(np.diff(frames) > 1)
    starts, stops = np.r_[frames[0], frames[br + 1]], np.r_[frames[br], frames[-1]]
    for a, b in zip(starts, stops):
        for x in axes:
            x.axvspan(a - 0.5, b + 0.5, color="#dddddd", lw=0, zorder=0)


def _add_confidence_histogram(rep, d: _Track) -> None:
    """Histogram of the tracked and rejected frames' confidence (stacked)."""
    from facedisk.capture import Status
    from facedisk.model import new_figure

    fig, ax = new_figure(figsize=(6.4, 3.2))
    edges = np.linspace(0.0, 1.0, 41)
    hist = {}
    for st in ("TRACKED", "REJECTED"):
        v = d.confidence[(d.status == int(Status[st])) & np.isfinite(d.confidence)]
        hist[st.lower()] = np.histogram(np.clip(v, 0, 1), bins=edges)[0]
    ax.bar(edges[:-1], hist["tracked"], width=np.diff(edges), align="edge", color=_STATUS_COLOURS["TRACKED"],
           label="tracked")
    ax.bar(edges[:-1], hist["rejected"], width=np.diff(edges), align="edge", bottom=hist["tracked"],
           color=_STATUS_COLOURS["REJECTED"], label="rejected")
    conf_auto = d.auto_confidence
    if conf_auto.size:
        ax.set_yscale("symlog", linthresh=1)
    ax.set_xlim(0, 1)
    ax.set_xlabel("confidence")
    ax.set_ylabel("frames")
    ax.legend(fontsize=8)
    stats = _nan_stats(conf_auto)
    ax.set_title("no tracked frames" if not stats["n"] else
                 f"{stats['n']} frames: median {stats['median']:.3f}, mean {stats['mean']:.3f}", fontsize=10)
    rep.add_figure("confidence_histogram", fig, "Histogram of the confidence of the tracked and rejected frames "
                   "(40 bins; the vertical axis is linear to 1 frame, then logarithmic).",
                   data={"bin_edges": edges, **hist, "stats": stats})


def _add_motion(rep, d: _Track, *, n_jumps: int) -> None:
    """The frame-to-frame landmark motion, its ``n_jumps`` largest jumps (figure, table, report.json)."""
    rep.add_heading("Frame-to-frame motion")
    iod, iod_label = interocular_distance(d.landmarks, d.scheme)
    mean_m, peak_m = _motion(d.landmarks, iod)
    order = np.argsort(np.where(np.isfinite(mean_m), -mean_m, np.inf), kind="stable")
    top = _spread([k for k in order if np.isfinite(mean_m[k])], 5, n_jumps)  # distinct events
    motion_stats = _nan_stats(mean_m)
    rep.add_figure("motion", _fig_motion(d.frames, mean_m, peak_m, top, iod_label),
                   f"Displacement of the landmarks from the previous frame, in % of the frame's "
                   f"inter-ocular distance ({iod_label}): mean over the points, and the largest point; red: the "
                   "largest jumps, at least 5 frames apart (a tracking failure, a seam where a run meets an annotated "
                   "frame, or a fast movement).",
                   data={"frames": d.frames, "mean": mean_m, "max_point": peak_m, "normaliser": iod_label,
                         "largest": top, "stats": motion_stats})
    rep.add_table("largest_jumps", [[k, float(mean_m[k]), float(peak_m[k]), d.status_name(k),
                                     _conf_cell(d.confidence[k])] for k in top],
                  header=["frame", "mean motion %", "largest point %", "status", "confidence"],
                  caption="Largest frame-to-frame motions (from the previous frame)")
    rep.add_json("motion", {"normaliser": iod_label, **motion_stats,
                            "largest": [{"frame": k, "mean": float(mean_m[k]), "max_point": float(peak_m[k])}
                                        for k in top]})


def _fig_motion(frames, mean_m, peak_m, top, iod_label):
    """Mean and largest point motion per frame, the ``top`` frames marked."""
    from facedisk.model import new_figure

    fig, ax = new_figure(figsize=(11, 3.4))
    ax.plot(frames, peak_m, lw=0.5, color="#aaaaaa", label="largest point")
    ax.plot(frames, mean_m, lw=0.8, color="tab:blue", label="mean over points")
    if top:
        ax.scatter(top, mean_m[top], color="tab:red", s=18, zorder=4, label=f"{len(top)} largest")
        for k in top:
            ax.annotate(str(k), (k, mean_m[k]), textcoords="offset points", xytext=(2, 3), fontsize=7,
                        color="tab:red")
    _frame_xlim(ax, len(frames))
    ax.set_ylim(bottom=0)
    ax.set_xlabel("frame")
    ax.set_ylabel(f"motion (% of {iod_label})")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    return fig


_ITERATION_KEYS = ("iteration", "n_annotated", "n_tracked", "n_rejected", "n_reinitialised", "frames_per_second",
                   "seconds", "train_seconds", "workers", "mean_confidence", "median_predicted_error")


def _add_iterations(rep, d: _Track) -> None:
    """The tracker's iterations: training frames, speed, re-initialisations (figure, table, report.json)."""
    rep.add_heading("Tracker iterations")
    iterations = d.iterations
    if not iterations:
        rep.add_text("No tracker iteration is recorded in this session (run 'facedisk track').")
        rep.add_json("last_iteration", None)
        return
    from facedisk.model import new_figure

    last = iterations[-1]
    keys = _ITERATION_KEYS
    rep.add_json("last_iteration", {k: last.get(k) for k in keys + ("annotated_frames", "review", "calibration")})
    its = [it.get("iteration", i + 1) for i, it in enumerate(iterations)]
    fps = [it.get("frames_per_second") or 0.0 for it in iterations]
    rein = [it.get("n_reinitialised", 0) for it in iterations]
    rej = [it.get("n_rejected", 0) for it in iterations]
    fig, axes = new_figure(1, 3, figsize=(12, 3.2), width_ratios=(2.2, 1, 1))
    _plot_training_frames(axes[0], iterations, its, n=d.n_frames)
    _plot_speed(axes[1], its, fps, train_seconds=last.get("train_seconds", 0))
    _plot_reinitialisations(axes[2], its, rein, rej)
    rep.add_figure("iterations", fig, "Each tracker iteration: its training (manual and corrected) frames "
                   "over the video (the last in green), its tracking speed, and its re-initialised and "
                   "rejected frames.",
                   data={"iteration": its, "annotated_frames": [it.get("annotated_frames", []) for it in iterations],
                         "frames_per_second": fps, "train_seconds": [it.get("train_seconds") for it in iterations],
                         "seconds": [it.get("seconds") for it in iterations], "n_reinitialised": rein,
                         "n_rejected": rej, "n_tracked": [it.get("n_tracked") for it in iterations]})
    rep.add_table("iteration_table", [[it.get(k, "") if it.get(k) is not None else "" for k in keys]
                                      for it in iterations],
                  header=list(keys), caption="Recorded tracker iterations")


def _add_annotation_check(rep, d: _Track) -> None:
    """The last iteration's annotated frames that a model of the others fits far off (text, table, report.json)."""
    from ._annotation_check import check_iteration

    check = check_iteration(d.iterations[-1]) if d.iterations else None
    if check is None:
        rep.add_json("annotation_check", None)
        return
    rep.add_heading("Annotated frames")
    rep.add_json("annotation_check", {"median_held_out_error": check.median, "all_off": check.all_off,
                                      "frames": [{"frame": int(k), "held_out_error": float(e)}
                                                 for k, e in zip(check.frames, check.errors)]})
    if not check:
        rep.add_text(f"Each annotated frame, fitted by a model of the others, lands near its points (median "
                     f"{100 * check.median:.1f}% of the face's radius): none to check.")
        return
    line = check.describe()
    rep.add_text(line[:1].upper() + line[1:])
    if len(check.frames):
        rep.add_table("annotation_check", [[int(k), f"{100 * e:.1f}%"] for k, e in zip(check.frames, check.errors)],
                      header=["frame", "held-out fit error (% of the face's radius)"],
                      caption="Annotated frames to check, the farthest first")


def _plot_training_frames(ax, iterations, its, *, n):
    """One row of ticks per iteration at its training frames, the last in green."""
    for i, it in enumerate(iterations):
        fr = np.asarray(it.get("annotated_frames", []), np.int64)
        ax.scatter(fr, np.full(fr.size, its[i]), marker="|", s=120,
                   color="tab:green" if i == len(iterations) - 1 else "#999999")
    _frame_xlim(ax, n)
    ax.set_yticks(its)
    ax.set_ylim(min(its) - 0.6, max(its) + 0.6)
    ax.set_xlabel("frame")
    ax.set_ylabel("iteration")
    ax.set_title(f"training frames (last: {iterations[-1].get('n_annotated')})", fontsize=10)


def _plot_speed(ax, its, fps, *, train_seconds):
    """Frames per second of each iteration, the last in blue."""
    b = ax.bar(its, fps, color=["#999999"] * (len(its) - 1) + ["tab:blue"])
    ax.bar_label(b, labels=[f"{v:.0f}" for v in fps], fontsize=8)
    ax.set_xticks(its)
    ax.set_xlabel("iteration")
    ax.set_ylabel("frames / s")
    ax.set_title(f"speed (last: {fps[-1]:.0f} frames/s, training {train_seconds:.1f} s)", fontsize=10)


def _plot_reinitialisations(ax, its, rein, rej):
    """Re-initialised and rejected frames of each iteration, side by side."""
    w = 0.38
    b1 = ax.bar(np.asarray(its) - w / 2, rein, w, color="tab:orange", label="re-initialised")
    b2 = ax.bar(np.asarray(its) + w / 2, rej, w, color=_STATUS_COLOURS["REJECTED"], label="rejected")
    ax.bar_label(b1, fontsize=8)
    ax.bar_label(b2, fontsize=8)
    ax.set_xticks(its)
    ax.set_ylim(0, max(1, max(rein + rej)) * 1.25)
    ax.set_xlabel("iteration")
    ax.set_ylabel("frames")
    ax.legend(fontsize=8)
    ax.set_title("re-initialisations", fontsize=10)


def _add_review_table(rep, d: _Track) -> None:
    """The frames to review, with their reasons."""
    rep.add_table("review", [[int(k), d.reasons.get(int(k), ""), d.status_name(k), _conf_cell(d.confidence[k])]
                             for k in d.review],
                  header=["frame", "reason", "status", "confidence"], caption="Frames to review")


def _add_truth_error(rep, d: _Track) -> np.ndarray:
    """The NME of every frame against the truth and its Spearman correlation with the confidence.

    Returns
    -------
    err : (n,) ndarray
        NME in % of the truth's inter-ocular distance (NaN where either has no landmarks).
    """
    rep.add_heading("Error against the ground truth")
    err, label = nme(d.landmarks, d.truth, d.scheme)
    by, conf = d.by_status, d.confidence
    per = {st: _nan_stats(err[by[st]]) for st in ("MANUAL", "CORRECTED", "TRACKED", "REJECTED")}
    sel = d.auto & np.isfinite(err) & np.isfinite(conf)
    spearman = _spearman(conf, err, sel)
    worst = [int(k) for k in np.argsort(np.where(np.isfinite(err), -err, np.inf), kind="stable")[:10]
             if np.isfinite(err[k])]
    from facedisk.model import new_figure

    fig, axes = new_figure(1, 2, figsize=(12, 3.6), width_ratios=(2.4, 1))
    _plot_nme(axes[0], d, err, label=label, tracked=per["TRACKED"])
    _plot_nme_against_confidence(axes[1], conf[sel], err[sel], spearman)
    rep.add_figure("nme", fig, f"Mean point-to-point error of each frame against the ground truth, in % of the "
                   f"truth's inter-ocular distance ({label}; {d.scheme.name}); right: the error against the "
                   "confidence of the tracked and rejected frames, and their Spearman rank correlation (a good "
                   "confidence is strongly negative).",
                   data={"frames": d.frames, "nme": err, "normaliser": label, "per_status": per,
                         "spearman": spearman, "worst": worst})
    rep.add_table("nme_per_status", [[st.lower(), v["n"], v["mean"], v["median"], v["p90"], v["max"]]
                                     for st, v in per.items() if v["n"]],
                  header=["status", "frames", "mean %", "median %", "90th pct %", "max %"],
                  caption=f"NME per status (% of the {label} distance)")
    rep.add_json("nme", {"normaliser": label, "per_status": per, "spearman": spearman, "worst": worst})
    return err


def _spearman(conf, err, sel) -> dict:
    """``{"rho", "p", "n"}`` of the confidence against the error over ``sel``; None below 3 varying frames."""
    rho = p = None
    if sel.sum() >= 3 and np.ptp(conf[sel]) > 0 and np.ptp(err[sel]) > 0:
        from scipy.stats import spearmanr

        r = spearmanr(conf[sel], err[sel])
        rho, p = float(r.statistic), float(r.pvalue)
    return {"rho": rho, "p": p, "n": int(sel.sum())}


def _plot_nme(ax, d: _Track, err, *, label, tracked):
    """The NME over the frames: a line through the tracker's frames, marks at the others."""
    ax.plot(d.frames, np.where(d.auto, err, np.nan), lw=0.7, color=_STATUS_COLOURS["TRACKED"], label="tracked")
    for st in ("MANUAL", "CORRECTED", "REJECTED"):
        f = d.by_status[st][np.isfinite(err[d.by_status[st]])]
        if f.size:
            ax.scatter(f, err[f], s=14, marker="x" if st == "REJECTED" else "o",
                       color=_STATUS_COLOURS[st], label=f"{st.lower()} ({f.size})", zorder=4)
    _frame_xlim(ax, d.n_frames)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("frame")
    ax.set_ylabel(f"NME (% of {label})")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    t = tracked
    ax.set_title("no tracked frame with a truth" if not t["n"] else
                 f"tracked: mean {t['mean']:.2f}%, median {t['median']:.2f}%, max {t['max']:.2f}%", fontsize=10)


def _plot_nme_against_confidence(ax, conf, err, spearman):
    """The tracker's frames' NME against their confidence, titled with the Spearman rho."""
    rho = spearman["rho"]
    ax.scatter(conf, err, s=4, alpha=0.5, color=_STATUS_COLOURS["TRACKED"])
    ax.set_xlabel("confidence")
    ax.set_ylabel("NME (%)")
    ax.grid(alpha=0.3)
    ax.set_title("Spearman rho: n/a" if rho is None else f"Spearman rho {rho:.2f} (n = {spearman['n']})",
                 fontsize=10)


def _add_thumbnails(rep, s, d: _Track, err, *, n_thumbnails: int) -> None:
    """The lowest-confidence and to-review frames, decoded, with their landmarks (and the truth)."""
    rep.add_heading("Least confident frames and frames to review")
    picks = _thumbnail_frames(d.confidence, d.status, d.review, d.has_landmarks, n_thumbnails)
    if not picks:
        rep.add_text("No tracked frame to show.")
    else:
        images = _decode(s, picks, rep)
        if images is not None:
            fig, thumbs = _fig_thumbnails(d, picks, images, err)
            rep.add_figure("thumbnails", fig, f"The {len(picks)} lowest-confidence and to-review frames (most "
                           "doubtful first), decoded from the video, with their landmarks"
                           + ("; white crosses: the ground truth" if d.truth is not None else "")
                           + "; title: frame, status, confidence and why it is shown (its reason for review, or among "
                           "the lowest confidences, those at least a few frames apart).",
                           data={"frames": picks, "thumbnails": thumbs}, dpi=110)
    rep.add_json("thumbnails", picks)


def _decode(s, frames, rep):
    """The images of ``frames`` from the session's video; None (and a note in ``rep`` and to the person, on
    logger ``facedisk``) when it cannot be read."""
    try:
        src = s.source()
    except (OSError, ValueError) as exc:
        rep.add_text(f"No thumbnails: {exc}")
        _log.warning("the report has no thumbnails: %s", exc)
        return None
    try:
        return [src.read(k) for k in frames]
    finally:
        src.close()


def _fig_thumbnails(d: _Track, picks, images, err):
    """A grid of the ``picks`` frames (at most 6 a row) with their landmarks; returns the figure and its rows."""
    from facedisk.model import new_figure

    ncols = min(6, len(picks))
    nrows = -(-len(picks) // ncols)
    fig, axes = new_figure(nrows, ncols, figsize=(2.1 * ncols, 2.6 * nrows), squeeze=False)
    thumbs = []
    for i, ax in enumerate(axes.ravel()):
        if i >= len(picks):
            ax.set_axis_off()
            continue
        k = picks[i]
        _draw(ax, images[i], d.landmarks[k], d.scheme, truth=None if d.truth is None else d.truth[k])
        st = d.status_name(k)
        c = d.confidence[k]
        why = d.reasons.get(k, "")
        ax.set_title(_thumbnail_title(k, st, c, None if err is None else err[k], why), fontsize=7.5,
                     color=_STATUS_COLOURS[st])
        thumbs.append({"frame": k, "status": st, "confidence": float(c), "review": why,
                       "nme": None if err is None else float(err[k])})
    return fig, thumbs


def _thumbnail_title(k, status, conf, err, why) -> str:
    """``"<frame>: <status> <confidence>, NME <err>%"`` and, below, why the frame is shown."""
    head = f"{k}: {status.lower()}" + ("" if not np.isfinite(conf) else f" {conf:.2f}")
    if err is not None and np.isfinite(err):
        head += f", NME {err:.2f}%"
    below = f"review: {why.replace('tracker: ', '')}" if why else "lowest confidence"
    return head + "\n" + textwrap.fill(below, width=_TITLE_WIDTH)  # a thumbnail is ~35 characters wide

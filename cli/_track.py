"""Tracking commands: ``suggest`` (frames to annotate first), ``track`` (the AAM tracker) and
``report-track`` (the tracking report of a session).

Heavy imports happen inside the handlers.
"""

from __future__ import annotations

from ._args import default_of, nonnegative_int, output_folder, positive_int


def _defaults():
    """The library's defaults of the options below (their one home is each function's signature)."""
    from facedisk.annotate import TRACK_REPORT_MAX_THUMBNAILS, suggest_frames, track_session, write_track_report

    return {"n": default_of(suggest_frames, "n"), "seed": default_of(suggest_frames, "seed"),
            "workers": default_of(track_session, "workers"), "review": default_of(track_session, "n_review"),
            "thumbnails": default_of(write_track_report, "n_thumbnails"), "max_thumbnails": TRACK_REPORT_MAX_THUMBNAILS,
            "grow": default_of(track_session, "grow_rounds")}


def register(subparsers):
    """Add ``suggest``, ``track`` and ``report-track`` to ``subparsers``."""
    d = _defaults()
    p = subparsers.add_parser(
        "suggest", help="pick the frames to annotate first (spread over the video and over what it shows)",
        description="Decode the session's video once and print the frames to annotate first: one frame in "
                    "each equal stretch of the video (stretches holding a manual/corrected frame skipped), the "
                    "most varied stretches first, each the one least like those picked or annotated so far "
                    "among the stretch's typical frames (the first, with none yet, the stretch's most typical "
                    "frame). The frames are also marked 'to review' in the session (reason 'suggest: "
                    "annotate') unless --no-mark.")
    p.add_argument("session", help="the session file (.h5)")
    p.add_argument("--n", type=positive_int, default=d["n"], help="number of frames (default %(default)s)")
    p.add_argument("--seed", type=nonnegative_int, default=d["seed"],
                   help="shifts the stretches' bounds: another set of frames alike (default %(default)s)")
    p.add_argument("--no-mark", action="store_true", help="only print, do not mark them in the session")
    p.set_defaults(func=_suggest)

    p = subparsers.add_parser(
        "track", help="retrain the AAM from the annotated frames and track the video",
        description="Train a person-specific AAM on the session's manual and corrected frames, "
                    "track every other frame forward and backward from each of them (the more "
                    "confident result wins where runs meet), detect and re-initialise failures, "
                    "store the landmarks (status tracked, or rejected where a failure was not "
                    "recovered) with a per-frame confidence (where the pass loses runs, frames it "
                    "tracked confidently join the model and those gaps are tracked again), mark the "
                    "least reliable frames 'to review' and record the iteration; a warning names "
                    "the annotated frames that a model of the other annotated frames fits far from "
                    "their points (check them). Manual and corrected landmarks are never "
                    "overwritten. Run it again after correcting frames: it retrains with them.")
    p.add_argument("session", nargs="+", help="the session file(s) (.h5)")
    p.add_argument("--workers", type=positive_int, default=d["workers"],
                   help="processes in parallel (default %(default)s): one session's gaps between annotated "
                        "frames in a process pool, or, with several sessions, a local Dask cluster sharing "
                        "the gaps of all of them")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="send the work to a running Dask cluster ('dask scheduler', 'dask worker ADDRESS'; "
                        "the workers open the videos by path, this process writes the sessions; --workers "
                        "is then not used)")
    p.add_argument("--review", type=nonnegative_int, default=d["review"],
                   help="frames to mark 'to review' (default %(default)s)")
    p.add_argument("--report", type=output_folder, default=None, metavar="DIR",
                   help="write the tracking report (index.html, PNG figures, report.json) into this folder "
                        "after tracking; with several sessions, one sub-folder per session")
    p.add_argument("--grow-rounds", type=nonnegative_int, default=d["grow"], metavar="N",
                   help="rounds of coverage growth where the pass loses runs: frames it tracked confidently "
                        "join the model and those gaps are tracked again (default %(default)s; 0: none)")
    p.add_argument("--from-proposals", action="store_true",
                   help="also train on the frames 'facedisk prelabel' proposed, unchecked (the zero-click "
                        "start; they stay proposed)")
    p.set_defaults(func=_track)

    p = subparsers.add_parser(
        "report-track", help="write the tracking report of a session",
        description="Write the quality report of a session's tracking (index.html with PNG figures, and "
                    "report.json with every figure's numbers): confidence over the frames with the annotated, "
                    "rejected and to-review frames marked, frame-to-frame motion and its largest jumps, a "
                    "confidence histogram, frames per status, the tracker's iterations, thumbnails of the "
                    "least confident frames with their landmarks and, with --truth, the error per frame (NME, "
                    "% of the inter-ocular distance) and its Spearman correlation with the confidence. The "
                    "session is only read.")
    p.add_argument("session", help="the session file (.h5)")
    p.add_argument("--out", type=output_folder, required=True, metavar="DIR", help="the report folder (created)")
    p.add_argument("--truth", default=None, metavar="FILE.npz",
                   help="ground-truth landmarks: an .npz with a 'landmarks' array (n_frames, n_points, 2), "
                        "e.g. sample_videos/sample_actor_truth.npz, or an .npy")
    p.add_argument("--thumbnails", type=nonnegative_int, default=d["thumbnails"],
                   help=f"frames drawn with their landmarks (default %(default)s, at most {d['max_thumbnails']})")
    p.set_defaults(func=_report_track)


def _suggest(args):
    import sys

    import numpy as np

    from facedisk.capture import Session
    from facedisk.annotate import suggest_frames

    if args.n < 1:
        raise ValueError(f"--n: expected a positive number of frames, got {args.n}")
    mode = "r" if args.no_mark else "r+"
    with Session.open(args.session, mode=mode) as s:
        frames = suggest_frames(s, n=args.n, seed=args.seed)
        if not args.no_mark and len(frames):
            s.set_review(frames, "suggest: annotate", source="suggest")
        files = s.file_numbers
        numbers = None if files is None else files[np.asarray(frames, np.int64)]
    print(" ".join(str(int(f)) for f in frames))
    if len(frames) < args.n:
        print(f"{args.session}: note: {len(frames)} frames suggested of the {args.n} asked (one a stretch of "
              "the video, none in a stretch that holds an annotated frame)", file=sys.stderr)
    if numbers is not None:
        print(f"{args.session}: these are frame indices; their image files are numbered "
              f"{' '.join(str(int(k)) for k in numbers)} ('landmarks import' matches .pts files by these)",
              file=sys.stderr)
    return 0


def _report(name, res, workers):
    import numpy as np

    from facedisk.annotate import check_annotations

    fitted = (res.direction != 0) & (res.direction != -2)
    n = int(fitted.sum())
    med = float(np.nanmedian(res.confidence[fitted])) if n else float("nan")
    line = (f"{name}: tracked {n} frames from {int((res.direction == 0).sum())} annotated ones in "
            f"{res.seconds:.2f} s: {res.frames_per_second:.1f} frames/s (training {res.train_seconds:.2f} s, "
            f"{workers} worker{'s' if workers != 1 else ''}); {int(res.reinitialised[fitted].sum())} "
            f"re-initialised, {int(res.failed[fitted].sum())} rejected, median confidence {med:.2f}")
    if res.info.get("held_out_error"):
        check = check_annotations(np.flatnonzero(res.direction == 0), res.info["held_out_error"])
        line += f"\n{name}: warning: {check.describe(numbers=_file_numbers(name))}" if check else ""
    return line


def _file_numbers(path):
    """``Session.file_numbers`` of the session file ``path`` (a copy)."""
    from facedisk.capture import Session

    with Session.open(path, mode="r") as s:
        files = s.file_numbers
        return None if files is None else files.copy()


def _report_dirs(sessions, report):
    """One report folder per session: ``report`` itself for one, ``report/<stem>`` for several."""
    from pathlib import Path

    if report is None:
        return {p: None for p in sessions}
    root = Path(report)
    if len(sessions) == 1:
        return {sessions[0]: root}
    out, used = {}, set()
    for p in sessions:
        stem = Path(p).stem or "session"
        name, i = stem, 2
        while name in used:  # the same file name in two folders
            name, i = f"{stem}_{i}", i + 1
        used.add(name)
        out[p] = root / name
    return out


def _write_report(path, directory):
    from facedisk.annotate import write_track_report

    return f"{path}: report {write_track_report(path, directory)}"


def _one_session(job):
    from facedisk.annotate import track_session

    path, workers, review, report, from_proposals, grow = job
    try:
        res = track_session(path, workers=workers, n_review=review, progress=False, from_proposals=from_proposals,
                            grow_rounds=grow)
        line = _report(path, res, workers)
        if report is not None:
            line += "\n" + _write_report(path, report)
        return path, line, None
    except (ValueError, OSError) as exc:
        return path, None, str(exc)


def _check_sessions(paths) -> None:
    """Open each session once for reading, so that a missing or damaged one is named before any is tracked."""
    from facedisk.capture import Session

    for p in paths:
        Session.open(p, mode="r").close()


def _named(path, message: str) -> str:
    """``message`` about the session ``path``, starting with its name once."""
    return message if message.startswith(str(path)) else f"{path}: {message}"


def _distinct_files(paths):
    """``paths`` without repeats of one file (``M1.h5``, ``./M1.h5``, a link to it), in order."""
    import os

    seen, out = set(), []
    for p in paths:
        real = os.path.realpath(p)
        if real not in seen:
            seen.add(real)
            out.append(p)
    return out


def _track_cluster(sessions, reports, args):
    """The sessions on a Dask cluster (``--scheduler``, or a local one of ``--workers``); written here."""
    import time
    from pathlib import Path

    from facedisk.annotate import track_sessions

    t0 = time.perf_counter()
    results = track_sessions(sessions, scheduler=args.scheduler, workers=args.workers, n_review=args.review,
                             from_proposals=args.from_proposals, grow_rounds=args.grow_rounds)
    errors = []
    for path in sessions:
        res = results[Path(path)]
        if isinstance(res, Exception):
            errors.append(_named(path, str(res).splitlines()[0] if str(res) else type(res).__name__))
            continue
        print(_report(path, res, res.info["workers"]), flush=True)
        if reports[path] is not None:
            print(_write_report(path, reports[path]))
    where = args.scheduler or f"a local Dask cluster of {args.workers} workers"
    print(f"{len(sessions) - len(errors)} of {len(sessions)} sessions tracked on {where} in "
          f"{time.perf_counter() - t0:.1f} s")
    if errors:
        raise ValueError("; ".join(errors))
    return 0


def _report_track(args):
    from facedisk.annotate import TRACK_REPORT_MAX_THUMBNAILS, write_track_report

    if args.thumbnails > TRACK_REPORT_MAX_THUMBNAILS:  # (nonnegative_int refused the negative)
        raise ValueError(f"--thumbnails: expected at most {TRACK_REPORT_MAX_THUMBNAILS} frames, got {args.thumbnails}")
    index = write_track_report(args.session, args.out, truth=args.truth, n_thumbnails=args.thumbnails)
    print(f"wrote {index}")
    return 0


def _track(args):
    import time

    from facedisk.annotate import track_session

    if args.workers < 1:
        raise ValueError(f"--workers: expected a positive number of processes, got {args.workers}")
    if args.review < 0:
        raise ValueError(f"--review: expected a non-negative number of frames, got {args.review}")
    sessions = _distinct_files(args.session)
    _check_sessions(sessions)
    reports = _report_dirs(sessions, args.report)
    if args.scheduler is not None or (len(sessions) > 1 and args.workers > 1):
        return _track_cluster(sessions, reports, args)
    if len(sessions) == 1:
        res = track_session(sessions[0], workers=args.workers, n_review=args.review,
                            from_proposals=args.from_proposals, grow_rounds=args.grow_rounds)
        print(_report(sessions[0], res, args.workers))
        if reports[sessions[0]] is not None:
            print(_write_report(sessions[0], reports[sessions[0]]))
        return 0
    t0 = time.perf_counter()  # several sessions, one process: one after the other
    jobs = [(p, 1, args.review, reports[p], args.from_proposals, args.grow_rounds) for p in sessions]
    errors = []
    for path, line, err in map(_one_session, jobs):
        if err:
            errors.append(_named(path, err))
        else:
            print(line, flush=True)
    print(f"{len(sessions) - len(errors)} of {len(sessions)} sessions tracked in {time.perf_counter() - t0:.1f} s")
    if errors:
        raise ValueError("; ".join(errors))
    return 0

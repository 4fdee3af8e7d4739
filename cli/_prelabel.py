"""``prelabel``: a generic landmarker's proposals on frames nobody annotated (status proposed).

Also the frame-list argument it shares with ``landmarks accept`` (``--frames 0-99:10,250``).
Heavy imports happen inside the handler.
"""

from __future__ import annotations

import argparse

from ._args import default_of


def frame_spec(text: str):
    """``--frames``: comma-separated frames and inclusive ranges ``A-B`` or ``A-B:STEP``, or ``all``.

    Returns a function of the session's frame count giving the sorted ``(K,)`` int64 frames, so a
    range is checked against the video it is meant for.
    """
    import numpy as np

    text = text.strip()
    if text.lower() == "all":
        return lambda n: np.arange(n, dtype=np.int64)
    runs = []
    try:
        for part in filter(None, (p.strip() for p in text.split(","))):
            rng, _, step = part.partition(":")
            lo, dash, hi = rng.partition("-")
            lo = int(lo)
            hi = int(hi) if dash else lo
            step = int(step) if step else 1
            if lo < 0 or hi < lo or step < 1:
                raise ValueError(part)
            runs.append((lo, hi, step))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected frames like '0-99:10,250,300-310' or 'all', got {text!r}") from None
    if not runs:
        raise argparse.ArgumentTypeError("expected at least one frame")

    def frames(n):
        last = max(lo + (hi - lo) // step * step for lo, hi, step in runs)  # (checked before any range is made)
        if last >= n:
            raise ValueError(f"--frames: frame {last} is past the video's last frame ({n - 1})")
        return np.unique(np.concatenate([np.arange(lo, hi + 1, step) for lo, hi, step in runs])).astype(np.int64)

    return frames


def register(subparsers):
    """Add ``prelabel`` to ``subparsers``."""
    from facedisk.annotate import prelabel_session

    p = subparsers.add_parser(
        "prelabel", help="propose landmarks with a generic landmarker (status proposed)",
        description="Find the face on each asked frame, put a generic landmarker's points on it and "
                    "map them to the session's scheme (iBUG-68 directly, other schemes through their "
                    "semantic anchors); with 3 frames annotated by hand, the person-specific AAM refines "
                    "them. Proposals get status proposed: never training data, never written over manual "
                    "or corrected frames; accept them in 'facedisk annotate' or with 'facedisk landmarks "
                    "accept'. Frames where no face is found are named and left as they were.")
    p.add_argument("session", help="the session file (.h5)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--frames", type=frame_spec, metavar="SPEC",
                       help="frames to label: '0-99:10,250,300-310' (inclusive ranges, optional step) or 'all'")
    which.add_argument("--suggested", action="store_true",
                       help="the frames 'facedisk suggest' flagged (picked now when none are)")
    p.add_argument("--model", default=default_of(prelabel_session, "landmarker"),
                   help="landmarker: auto (the best installed), dlib68 (extra prelabel-dlib, non-commercial "
                        "weights) or box (the template in the face box) (default %(default)s)")
    p.add_argument("--detector", default=default_of(prelabel_session, "detector"),
                   choices=("auto", "haar", "dlib"), help="face detector (default %(default)s)")
    p.add_argument("--no-refine", action="store_true",
                   help="do not refine with the person-specific AAM (trained on the manual/corrected frames)")
    p.set_defaults(func=_prelabel)


def _suggested(session):
    """Frames flagged by ``suggest``, or freshly suggested ones."""
    import numpy as np

    from facedisk.annotate import suggest_frames

    flagged = [k for k, why in session.review_reasons.items() if str(why).startswith("suggest")]
    if flagged:
        return np.asarray(sorted(flagged), dtype=np.int64)
    return np.sort(np.asarray(suggest_frames(session), dtype=np.int64))


def _prelabel(args):
    from facedisk.annotate import prelabel_session
    from facedisk.capture import Session

    with Session.open(args.session, mode="r+") as s:
        frames = _suggested(s) if args.suggested else args.frames(s.n_frames)
        result = prelabel_session(s, frames, landmarker=args.model, detector=args.detector,
                                  refine=not args.no_refine)
    print(f"{args.session}: {result.summary()}")
    return 0

"""``facedisk review``: the frames of a tracked session a person should correct first.

The same list ``facedisk track --review N`` marks and the napari panel walks
(:func:`facedisk.annotate.review_session`). Heavy imports happen inside the handler.
"""

from __future__ import annotations

from ._args import default_of, nonnegative_int


def register(subparsers):
    """Add ``review`` to ``subparsers``."""
    from facedisk.annotate import review_session

    p = subparsers.add_parser(
        "review", help="list the tracked frames to correct first (most useful first)",
        description="List the frames of a tracked session to correct first, most useful first: one frame "
                    "per failed or low-confidence run (where the error peaks; the middle of a failed run), "
                    "then the frames whose correction would most reduce the error (like many uncertain "
                    "frames, in shape or in time). The session is only read; 'facedisk track --review N' "
                    "marks the same list in the session.")
    p.add_argument("session", help="the session file (.h5)")
    p.add_argument("--n", type=nonnegative_int, default=default_of(review_session, "n"),
                   help="at most this many frames (default %(default)s)")
    p.add_argument("--json", action="store_true",
                   help='print JSON: {"session", "frames": [{"frame", "reason", "confidence"}, ...]}')
    p.set_defaults(func=_review)


def _review(args):
    import json
    from pathlib import Path

    from facedisk.annotate import review_session

    path = Path(args.session)  # (a missing file, a folder, another file: Session.open's one line)
    items = review_session(path, n=args.n)
    if args.json:
        print(json.dumps({"session": str(path), "frames": items}, indent=1))
        return 0
    if not items:
        print(f"{path}: {_why_empty(path, args.n)}")
        return 0
    for it in items:
        conf = "-" if it["confidence"] is None else f"{it['confidence']:.2f}"
        file = f"  file {it['file_number']:>7}" if "file_number" in it else ""
        print(f"{it['frame']:>7}{file}  confidence {conf:>4}  {it['reason']}")
    return 0


def _why_empty(path, n: int) -> str:
    """Why the review list of the session ``path`` is empty, in words."""
    from facedisk.capture import Session, Status

    if n == 0:
        return "nothing listed (--n 0)"
    with Session.open(path, mode="r") as s:
        tracked = int(((s.status == Status.TRACKED) | (s.status == Status.REJECTED)).sum())
    if not tracked:
        return "nothing to review: no frame is tracked yet (run 'facedisk track' first)"
    return f"nothing to review (none of the {tracked} tracked frames is failed or uncertain)"

"""``facedisk annotate SESSION.h5``: the napari annotation workstation.

napari and Qt are imported inside the handler only, so ``facedisk --help`` works without Qt.
"""

from __future__ import annotations

from pathlib import Path

from ._args import nonnegative_int
from ._gui import add_screenshot_option


def register(subparsers):
    """Add ``annotate`` to ``subparsers``."""
    p = subparsers.add_parser(
        "annotate",
        help="annotate and correct a session's landmarks in napari",
        description=(
            "Open SESSION.h5 in napari: the video, its landmarks coloured by status, and a "
            "panel to jump between flagged, unannotated and low-confidence frames, accept or "
            "correct them (edits are written to the session at once), and retrain and track."
        ),
    )
    p.add_argument("session", type=Path, help="session file (.h5)")
    p.add_argument("--frame", type=nonnegative_int, default=None, help="frame to show first")
    p.add_argument("--user", default=None, help="name recorded with each edit (default: login name)")
    add_screenshot_option(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    from facedisk.annotate import is_session_file, open_workstation
    from facedisk.capture import Session

    from ._gui import check_screenshot_path, import_napari, show

    path = args.session
    if not path.is_file():
        raise OSError(f"{path}: no such session file")
    if not is_session_file(path):
        raise ValueError(f"{path}: not a facedisk session (cannot be opened as one)")
    check_screenshot_path(args.screenshot)
    Session.open(path, "r+").close()  # OSError now, before any window, when another process writes it
    napari = import_napari()
    viewer, widget = open_workstation(path, show=True, user=args.user)

    def first_frame():
        if args.frame is not None:
            n = viewer.dims.nsteps[0]
            if not 0 <= args.frame < n:
                raise ValueError(f"--frame: expected 0 <= frame < {n}, got {args.frame}")
            widget.set_frame(args.frame)

    return show(napari, viewer, setup=first_frame, screenshot=args.screenshot, size=(1400, 860),
                close=widget.close_session)

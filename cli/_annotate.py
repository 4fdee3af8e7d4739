"""``facedisk annotate SESSION.h5``: the napari annotation workstation.

napari and Qt are imported inside the handler only, so ``facedisk --help`` works without Qt.
"""

from __future__ import annotations

from pathlib import Path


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
    p.add_argument("--frame", type=int, default=None, help="frame to show first")
    p.add_argument("--user", default=None, help="name recorded with each edit (default: login name)")
    p.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        help="write a PNG of the window and exit instead of running the GUI",
    )
    p.set_defaults(func=_run)


def _run(args) -> int:
    path = args.session
    if not path.is_file():
        raise OSError(f"{path}: no such session file")
    from facedisk.annotate import is_session_file

    if not is_session_file(path):
        raise ValueError(f"{path}: not a facedisk session (cannot be opened as one)")
    from facedisk.capture import Session

    Session.open(path, "r+").close()  # OSError now, before any window, when another process writes it
    from ._gui import import_napari, window_screenshot

    napari = import_napari()

    from facedisk.annotate._viewer import _open_viewer

    viewer, widget = _open_viewer(path, show=True, user=args.user)
    try:
        if args.frame is not None:
            n = viewer.dims.nsteps[0]
            if not 0 <= args.frame < n:
                raise ValueError(f"--frame: expected 0 <= frame < {n}, got {args.frame}")
            widget.set_frame(args.frame)
        if args.screenshot is not None:
            window_screenshot(viewer, args.screenshot, size=(1400, 860))
            return 0
        napari.run()
    finally:
        widget.close_session()
        viewer.close()
    return 0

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
    p.add_argument("session", type=Path, help="session file (.h5), or a folder of images (e.g. an avatar's "
                   "A-database: its session is FOLDER/session.h5, made on first use)")
    p.add_argument("--scheme", default=None, metavar="S",
                   help="landmark scheme of a new image folder's session (default ibug68; e.g. toon43)")
    p.add_argument("--frame", type=nonnegative_int, default=None, help="frame to show first")
    p.add_argument("--user", default=None, help="name recorded with each edit (default: login name)")
    add_screenshot_option(p)
    p.set_defaults(func=_run)


def folder_session(folder: Path, scheme=None) -> Path:
    """The session of an image folder (``FOLDER/session.h5``), made with ``scheme`` when there is none yet."""
    from facedisk.capture import Session

    path = folder / "session.h5"
    if not path.is_file():
        Session.create(path, video=folder, scheme=scheme or "ibug68").close()
        print(f"facedisk annotate: made {path} for the images of {folder} (scheme {scheme or 'ibug68'})")
    elif scheme is not None:
        with Session.open(path, "r") as s:
            have = getattr(s.scheme, "name", s.scheme)
        if have != scheme:
            raise ValueError(f"{path}: the folder's session has the scheme {have}, not {scheme} (--scheme)")
    return path


def _run(args) -> int:
    from facedisk.annotate import is_session_file, open_workstation
    from facedisk.capture import Session

    from ._gui import check_screenshot_path, import_napari, show

    path = folder_session(args.session, args.scheme) if args.session.is_dir() else args.session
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

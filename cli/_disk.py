"""``facedisk disk BUNDLE.h5``: the interactive control disk in napari.

napari and Qt are imported inside the handler only, so ``facedisk --help`` works without Qt.
"""

from __future__ import annotations

from pathlib import Path


def register(subparsers):
    """Add ``disk`` to ``subparsers``."""
    p = subparsers.add_parser(
        "disk",
        help="explore a bundle's control disk interactively in napari",
        description=(
            "Open BUNDLE.h5's control disk in napari: the unit disk with its numbered expression "
            "directions and a thumbnail of each extreme; click or drag a point to see the face it "
            "synthesizes; add waypoints (w), play the path (p) and export it as .mp4 or .gif."
        ),
    )
    p.add_argument("bundle", type=Path, help="model bundle (.h5, from 'facedisk build')")
    p.add_argument("--at", default=None, metavar="X,Y", help="point to show first (default: the centre)")
    p.add_argument(
        "--path",
        default=None,
        metavar="X1,Y1:X2,Y2:...",
        help="waypoints to start with (as for 'facedisk animate --path'; ';' also separates)",
    )
    p.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        help="write a PNG of the window and exit instead of running the GUI",
    )
    p.set_defaults(func=_run)


def _run(args) -> int:
    path = args.bundle
    if not path.is_file():
        raise OSError(f"{path}: no such bundle file")
    from ._args import parse_point, parse_points

    at = parse_point(args.at) if args.at else None
    waypoints = parse_points(args.path, min_points=1) if args.path else []
    from ._gui import import_napari, window_screenshot

    napari = import_napari()

    from facedisk.annotate._disk_viewer import _open_disk

    viewer, widget = _open_disk(path, show=True)
    try:
        for w in waypoints:
            widget.add_waypoint(w)
        if at is not None:
            widget.set_point(at)
        if args.screenshot is not None:
            window_screenshot(viewer, args.screenshot, size=(1400, 780))
            return 0
        napari.run()
    finally:
        widget.stop()
        viewer.close()
    return 0

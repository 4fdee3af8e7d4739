"""``facedisk disk BUNDLE.h5``: the interactive control disk in napari.

napari and Qt are imported inside the handler only, so ``facedisk --help`` works without Qt.
"""

from __future__ import annotations

from pathlib import Path

from ._args import disk_point, disk_waypoints
from ._gui import add_screenshot_option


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
    p.add_argument("--at", default=None, type=disk_point, metavar="X,Y",
                   help="point to show first (default: the centre)")
    p.add_argument(
        "--path",
        default=None,
        type=disk_waypoints,
        metavar="X1,Y1:X2,Y2:...",
        help="waypoints to start with (as for 'facedisk animate --path'; ';' also separates)",
    )
    add_screenshot_option(p)
    p.set_defaults(func=_run)


def _run(args) -> int:
    from facedisk.annotate import open_disk

    from ._gui import check_screenshot_path, import_napari, show

    path = args.bundle
    if not path.is_file():
        raise OSError(f"{path}: no such bundle file")
    check_screenshot_path(args.screenshot)
    napari = import_napari()
    viewer, widget = open_disk(path, show=True)

    def first_point():
        for w in args.path or []:
            widget.add_waypoint(w)
        if args.at is not None:
            widget.set_point(args.at)

    return show(napari, viewer, setup=first_point, screenshot=args.screenshot, size=(1400, 780), close=widget.stop)

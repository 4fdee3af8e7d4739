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
        metavar="X,Y;X,Y;...",
        help="waypoints to start with (semicolon-separated points)",
    )
    p.add_argument(
        "--screenshot",
        type=Path,
        default=None,
        help="write a PNG of the window and exit instead of running the GUI",
    )
    p.set_defaults(func=_run)


def _point(text, name):
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name}: expected X,Y (two numbers), got {text!r}") from None
    return x, y


def _run(args) -> int:
    path = args.bundle
    if not path.is_file():
        raise OSError(f"{path}: no such bundle file")
    at = _point(args.at, "--at") if args.at else None
    waypoints = [_point(t, "--path") for t in args.path.split(";") if t.strip()] if args.path else []
    try:
        import napari
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise OSError(f"napari is not installed ({exc}); pip install 'facedisk[gui]'") from exc

    from ._disk_viewer import _open_disk

    viewer, widget = _open_disk(path, show=True)
    try:
        for w in waypoints:
            widget.add_waypoint(w)
        if at is not None:
            widget.set_point(at)
        if args.screenshot is not None:
            from qtpy.QtWidgets import QApplication

            viewer.window.resize(1400, 780)
            for _ in range(5):
                QApplication.processEvents()
            viewer.reset_view()
            for _ in range(3):
                QApplication.processEvents()
            viewer.screenshot(str(args.screenshot), canvas_only=False)
            print(f"wrote {args.screenshot}")
            return 0
        napari.run()
    finally:
        widget.stop()
        viewer.close()
    return 0

"""What the GUI commands (``annotate``, ``disk``) share: importing napari, the ``--screenshot``
option, and running a window (or saving a PNG of it)."""

from __future__ import annotations

from pathlib import Path


def add_screenshot_option(parser) -> None:
    """``--screenshot PNG``: save the window instead of running the GUI."""
    parser.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                        help="write a PNG of the window and exit instead of running the GUI")


def check_screenshot_path(path) -> None:
    """An OSError before any window opens when ``path`` cannot be written as a PNG."""
    if path is None:
        return
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"--screenshot: expected a .png file, got {str(path)!r}")
    if not path.parent.is_dir():
        raise OSError(f"{path.parent}: no such folder for --screenshot")


def show(napari, viewer, *, setup, screenshot, size: tuple[int, int], close) -> int:
    """Run ``setup()``, then the napari event loop, or save ``screenshot``; ``close()`` at the end.

    Parameters
    ----------
    napari : module
    viewer : napari.Viewer
    setup : callable
        Puts the window in its first state (may raise ValueError).
    screenshot : Path or None
    size : (int, int)
        Window width and height for the screenshot.
    close : callable
        Releases what the window holds (the session, the player); the viewer closes after it.
    """
    try:
        setup()
        if screenshot is not None:
            window_screenshot(viewer, screenshot, size=size)
        else:
            napari.run()
    finally:
        close()
        viewer.close()
    return 0


def import_napari():
    """napari, or an OSError saying how to install it."""
    try:
        import napari
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise OSError(f"napari is not installed ({exc}); pip install 'facedisk[gui]'") from exc
    return napari


def window_screenshot(viewer, path, *, size: tuple[int, int]) -> None:
    """Resize the window to ``size`` (w, h), let Qt lay it out, and save a PNG of it to ``path``."""
    from qtpy.QtWidgets import QApplication

    viewer.window.resize(*size)
    for _ in range(5):
        QApplication.processEvents()
    viewer.reset_view()
    for _ in range(3):
        QApplication.processEvents()
    viewer.screenshot(str(path), canvas_only=False)
    print(f"wrote {path}")

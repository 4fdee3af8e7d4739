"""What the GUI commands (``annotate``, ``disk``) share: importing napari, and a window screenshot."""

from __future__ import annotations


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

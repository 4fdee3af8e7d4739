"""Open a facedisk session in napari: the video as a lazy image, the landmarks as Points.

The layers are built Qt-free by :mod:`annotate._layers` (the napari reader builds the same);
:func:`open_workstation` makes the viewer, adds them and docks the annotation widget
(:class:`annotate._widget.AnnotateWidget`). napari and Qt are imported when a window opens.
"""

from __future__ import annotations

from pathlib import Path

from ._layers import POINTS_LAYER, session_layer_data

__all__ = ["open_session", "open_workstation"]


def open_session(path, *, viewer=None, show: bool = True, user=None):
    """Open a session in napari, ready to annotate.

    Parameters
    ----------
    path : str or Path
        A facedisk session ``.h5`` (see :class:`capture.Session`).
    viewer : napari.Viewer, optional
        Add to this viewer instead of making one.
    show : bool
        Show the window (a new viewer only).
    user : str, optional
        Recorded with every edit (default: the login name).

    Returns
    -------
    napari.Viewer
        With layers ``video`` (lazy), ``edges`` and ``landmarks`` and the annotation widget
        docked on the right.
    """
    return open_workstation(path, viewer=viewer, show=show, user=user)[0]


def open_workstation(path, *, viewer=None, show: bool = True, user=None, confirm=None):
    """:func:`open_session`, returning the annotation widget too.

    Parameters
    ----------
    path, viewer, show, user
        As for :func:`open_session`.
    confirm : callable, optional
        ``confirm(message) -> bool`` before replacing a human's landmarks (default: a Yes/No
        dialog; see :class:`annotate._widget.AnnotateWidget`).

    Returns
    -------
    viewer : napari.Viewer
    widget : AnnotateWidget
        The docked panel; ``widget.close_session()`` releases the session file (closing the
        window does too).

    Raises
    ------
    OSError
        No such file, or another process writes the session; no window is left open.
    """
    import napari

    from ._widget import AnnotateWidget

    path = Path(path)
    if not path.is_file():
        raise OSError(f"{path}: no such session file")
    layers = session_layer_data(path)  # bad files fail here, before any window opens
    own = viewer is None
    if own:
        viewer = napari.Viewer(title=f"facedisk annotate - {path.name}", show=show)
    try:
        for data, kwargs, kind in layers:
            getattr(viewer, f"add_{kind}")(data, **kwargs)
        widget = AnnotateWidget(viewer, session_path=path, user=user, confirm=confirm)
    except BaseException:
        if own:
            viewer.close()
        raise
    viewer.window.add_dock_widget(widget, name="facedisk", area="right")
    widget.hook_window()  # the session file is released when the window closes
    viewer.dims.axis_labels = ("frame", "y", "x")
    points = viewer.layers[POINTS_LAYER]
    viewer.layers.selection.active = points
    points.mode = "select"  # dragging moves points at once (no add mode: a frame has all or none)
    return viewer, widget


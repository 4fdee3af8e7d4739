"""Open a curated database in napari: walk its excluded frames by reason, include or exclude them.

The frame shown (``frame`` layer) with its landmarks (``landmarks``: green when included, red
when not), and the panel (:class:`annotate._db_widget.DatabaseWidget`) with the filter, the
gate values of the frame and the decisions; keys ``b``/``n`` walk, ``i``/``x``/``u`` decide.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["open_database"]


def open_database(db_path, *, viewer=None, show: bool = True, filter: str = "excluded"):
    """Open a database for review in napari.

    Parameters
    ----------
    db_path : str or Path
        A database ``.h5`` (``facedisk db create``).
    viewer : napari.Viewer, optional
        Add to this viewer instead of making one.
    show : bool
        Show the window (a new viewer only).
    filter : str
        The frames walked first (``excluded``, a reason, ``included`` or ``all``).

    Returns
    -------
    viewer : napari.Viewer
    widget : DatabaseWidget
        The panel (``widget.review`` is the Qt-free :class:`annotate._db_logic.DatabaseReview`).

    Raises
    ------
    OSError, ValueError
        No such file, not a database, or its sessions changed (no window is opened).
    """
    import napari

    from facedisk.capture import Database

    from . import _db_widget as dw
    from ._db_logic import DatabaseReview

    path = Path(db_path)
    db = Database.open(path)  # bad files and changed sessions fail here, before any window opens
    review = DatabaseReview(db)
    review.set_filter(filter)
    own = viewer is None
    if own:
        viewer = napari.Viewer(title=f"facedisk db - {path.name}", show=show)
    try:
        first = review.image(0)
        viewer.add_image(np.zeros_like(first), name=dw.FRAME_LAYER, rgb=first.ndim == 3)
        viewer.add_points(np.zeros((0, 2)), name=dw.POINTS_LAYER, size=3, face_color="#40ff80", border_width=0)
        widget = dw.DatabaseWidget(viewer, review)
    except BaseException:
        review.close()
        if own:
            viewer.close()
        raise
    viewer.window.add_dock_widget(widget, name="curated database", area="right")
    for key, fn in (("n", lambda: widget.step(1)), ("b", lambda: widget.step(-1)), ("i", lambda: widget.decide(True)),
                    ("x", lambda: widget.decide(False)), ("u", lambda: widget.decide(None))):
        viewer.bind_key(key, lambda v, fn=fn: fn(), overwrite=True)
    viewer.layers.selection.active = viewer.layers[dw.FRAME_LAYER]
    viewer.reset_view()
    return viewer, widget

"""What the napari/Qt test modules share: their marks, the display probe, event processing.

Use ``from _gui import GUI_MARKS, process_events`` and ``pytestmark = GUI_MARKS``; the
``qt_display`` fixture (skip without napari, Qt or a display) is in conftest.py.
"""

from __future__ import annotations

import pytest

GUI_MARKS = [
    pytest.mark.gui,
    # napari 0.9.2 and npe2 0.10 still use pydantic-1 style options that pydantic 2.14 deprecates.
    pytest.mark.filterwarnings("ignore:`json_encoders` is deprecated:DeprecationWarning"),
    pytest.mark.filterwarnings("ignore:Using extra keyword arguments on `Field` is deprecated:DeprecationWarning"),
    pytest.mark.filterwarnings("ignore:`allow_mutation` is deprecated:DeprecationWarning"),
]


def process_events(n: int = 3) -> None:
    """Let Qt handle pending events ``n`` times."""
    from qtpy.QtWidgets import QApplication

    for _ in range(n):
        QApplication.processEvents()

"""The database review's dock widget: a thin Qt layer over :class:`annotate._db_logic.DatabaseReview`.

A filter (excluded frames, one reason, included, all) with counts, the frame's gate values
against their thresholds, and buttons (keys) to walk (``b`` back, ``n`` next) and decide
(``i`` include, ``x`` exclude, ``u`` back to the gates). Decisions are saved at once.
"""

from __future__ import annotations

import numpy as np
from qtpy.QtGui import QFont
from qtpy.QtWidgets import QComboBox, QGridLayout, QLabel, QPushButton, QVBoxLayout, QWidget

__all__ = ["DatabaseWidget", "FRAME_LAYER", "POINTS_LAYER"]

FRAME_LAYER = "frame"
POINTS_LAYER = "landmarks"


class DatabaseWidget(QWidget):
    """Panel of the database review.

    Parameters
    ----------
    viewer : napari.Viewer
        With the layers of :func:`annotate._db_viewer.open_database`.
    review : DatabaseReview
    """

    def __init__(self, viewer, review, parent=None):
        super().__init__(parent)
        self.viewer = viewer
        self.review = review
        self.filter_box = QComboBox()
        self.filter_box.setToolTip("which frames to walk: the excluded ones, one reason, the included ones, all")
        self.filter_box.currentIndexChanged.connect(lambda _i: self._filter_changed())
        self.readout = QLabel()
        self.readout.setFont(QFont("monospace"))
        self.readout.setWordWrap(True)
        buttons = [("back (b)", lambda: self.step(-1)), ("next (n)", lambda: self.step(1)),
                   ("include (i)", lambda: self.decide(True)), ("exclude (x)", lambda: self.decide(False)),
                   ("gates decide (u)", lambda: self.decide(None))]
        grid = QGridLayout()
        self.buttons = {}
        for k, (text, fn) in enumerate(buttons):
            b = QPushButton(text)
            b.clicked.connect(fn)
            self.buttons[text.split(" (")[0]] = b
            grid.addWidget(b, k // 2, k % 2)
        lay = QVBoxLayout(self)
        lay.addWidget(QLabel("<b>curated database</b>: walk the frames, include or exclude"))
        lay.addWidget(self.filter_box)
        lay.addLayout(grid)
        lay.addWidget(self.readout)
        lay.addStretch(1)
        self._fill_filters()
        self.show_row()

    def _fill_filters(self, keep: str | None = None) -> None:
        self.filter_box.blockSignals(True)
        self.filter_box.clear()
        names = []
        for name, count in self.review.filters():
            self.filter_box.addItem(f"{name} ({count})", name)
            names.append(name)
        want = keep or self.review.filter
        if want in names:
            self.filter_box.setCurrentIndex(names.index(want))
        self.filter_box.blockSignals(False)

    def _filter_changed(self) -> None:
        name = self.filter_box.currentData()
        if name:
            self.review.set_filter(name)
            self.show_row()

    def set_filter(self, name: str) -> None:
        self.review.set_filter(name)
        self._fill_filters(name)
        self.show_row()

    def step(self, delta: int) -> None:
        self.review.step(delta)
        self.show_row()

    def decide(self, include) -> None:
        self.review.decide(include)
        self._fill_filters()
        self.show_row()

    def show_row(self) -> None:
        """Put the current row's frame, landmarks and values in the viewer and the panel."""
        self.readout.setText(self.review.text())
        row = self.review.row
        if row is None:
            return
        self.viewer.layers[FRAME_LAYER].data = self.review.image()
        L = self.review.landmarks()
        ok = np.isfinite(L).all(1)
        self.viewer.layers[POINTS_LAYER].data = L[ok][:, ::-1]  # napari wants (row, column)
        info = self.review.info()
        self.viewer.layers[POINTS_LAYER].face_color = "#40ff80" if info["included"] else "#ff4060"
        self.viewer.status = self.readout.text().splitlines()[1]

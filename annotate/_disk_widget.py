"""The disk control's dock widget: a thin Qt layer over :mod:`annotate._disk_logic`.

Clicking or dragging in the disk moves the current point (the ``point`` layer) and the
synthesized face (the ``face`` layer) follows at once, through a small cache of faces. Waypoints
are added with a button or the ``w`` key; "play path" walks the face along the path (constant
speed, a ``QTimer``); "export" writes it as mp4 or gif through ``Bundle.animate``. Clicking a
direction's face outside the rim names it with an emotion (a menu; saved in the bundle's labels,
``facedisk.model.save_labels``), and the disk redraws its emotion sectors.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from qtpy.QtCore import QTimer
from qtpy.QtGui import QCursor
from qtpy.QtWidgets import (
    QDoubleSpinBox,
    QFileDialog,
    QGridLayout,
    QInputDialog,
    QLabel,
    QMenu,
    QPushButton,
    QVBoxLayout,
    QWidget,
)

from . import _disk_logic as dl
from ._disk_viewer import THUMB, disk_layers

__all__ = ["DiskWidget"]

DISK_LAYER = "disk"
POINT_LAYER = "point"
WAYPOINTS_LAYER = "waypoints"
PATH_LAYER = "path"
FACE_LAYER = "face"

FPS = 25.0


class DiskWidget(QWidget):
    """Panel of the disk control.

    Parameters
    ----------
    viewer : napari.Viewer
        With the layers made by :func:`annotate._disk_viewer.open_disk`.
    bundle : model.Bundle
    geometry : annotate._disk_logic.DiskGeometry
    face_size : (h, w)
        Size the faces are rendered at.
    """

    def __init__(self, viewer, bundle, geometry, *, face_size=(256, 256), parent=None):
        super().__init__(parent)
        self._init_state(viewer, bundle, geometry, face_size)
        self._make_controls()
        self._connect_controls()
        self._lay_out()
        self.set_point((0.0, 0.0))

    # ------------------------------------------------------------------ construction
    def _init_state(self, viewer, bundle, geometry, face_size) -> None:
        """The model side: bundle, faces and their cache, the point, the path and the play timer."""
        self.viewer = viewer
        self.bundle = bundle
        self.geometry = geometry
        self.face_size = tuple(int(v) for v in face_size)
        self.angles = np.asarray(bundle.disk.angles, dtype=np.float64)
        self.faces = bundle.faces("both")
        self.cache = dl.FaceCache(self._render, maxsize=512, decimals=2)
        self.xy = np.zeros(2)
        self.waypoints: list[np.ndarray] = []
        self.path_xy = np.zeros((0, 2))
        self._play_i = 0
        self.timer = QTimer(self)
        self.timer.setInterval(int(round(1000 / FPS)))
        self.timer.timeout.connect(self._step)

    def _make_controls(self) -> None:
        """The readout and status labels, the speed spin box and the buttons (not yet connected)."""
        self.readout = QLabel()
        self.readout.setWordWrap(True)
        self.status = QLabel()
        self.status.setWordWrap(True)
        self.speed = QDoubleSpinBox()
        self.speed.setRange(0.05, 5.0)
        self.speed.setSingleStep(0.05)
        self.speed.setValue(0.5)
        self.speed.setSuffix(" radii/s")
        self.speed.setToolTip("speed of the face along the path when playing and exporting")
        self.add_btn = QPushButton("add waypoint (w)")
        self.add_btn.setToolTip("append the current point to the path")
        self.clear_btn = QPushButton("clear path")
        self.play_btn = QPushButton("play path (p)")
        self.export_btn = QPushButton("export...")
        self.export_btn.setToolTip("write the path as an animation (.mp4 or .gif)")
        self.centre_btn = QPushButton("neutral (centre)")

    def _connect_controls(self) -> None:
        """Wire the spin box and the buttons to the path and point methods."""
        self.speed.valueChanged.connect(lambda _v: self._draw_path())
        self.add_btn.clicked.connect(lambda: self.add_waypoint())
        self.clear_btn.clicked.connect(lambda: self.clear_path())
        self.play_btn.clicked.connect(lambda: self.toggle_play())
        self.export_btn.clicked.connect(lambda: self._export_dialog())
        self.centre_btn.clicked.connect(lambda: self.set_point((0.0, 0.0)))

    def _control_grid(self) -> QGridLayout:
        """The buttons and the speed box, two columns."""
        grid = QGridLayout()
        grid.addWidget(self.add_btn, 0, 0)
        grid.addWidget(self.clear_btn, 0, 1)
        grid.addWidget(self.play_btn, 1, 0)
        grid.addWidget(self.export_btn, 1, 1)
        grid.addWidget(QLabel("speed"), 2, 0)
        grid.addWidget(self.speed, 2, 1)
        grid.addWidget(self.centre_btn, 3, 0, 1, 2)
        return grid

    def _lay_out(self) -> None:
        """The panel, top to bottom: title, face names, readout, controls, status."""
        grid = self._control_grid()
        lay = QVBoxLayout(self)
        lay.addWidget(QLabel("<b>control disk</b>: click or drag in the disk"))
        lay.addWidget(QLabel("faces, left to right: " + " | ".join(f.name for f in self.faces)))
        lay.addWidget(self.readout)
        lay.addLayout(grid)
        lay.addWidget(self.status)
        lay.addStretch(1)

    # ------------------------------------------------------------------ faces
    def _render(self, xy) -> np.ndarray:
        return dl.faces_image(self.faces, xy, size=self.face_size)  # the actor and every avatar, side by side

    def face(self, xy) -> np.ndarray:
        return self.cache.get(xy)

    # ------------------------------------------------------------------ the current point
    def set_point(self, xy) -> np.ndarray:
        """Move the current point to ``xy`` (clamped onto the disk); update face and panel."""
        self.xy = dl.clamp_to_disk(np.asarray(xy, dtype=np.float64).reshape(2))
        pts = self.viewer.layers[POINT_LAYER]
        rc = self.geometry.to_canvas(self.xy)[None]
        if not np.allclose(pts.data, rc):
            pts.data = rc
        self.viewer.layers[FACE_LAYER].data = self.face(self.xy)
        r, phi = dl.polar(self.xy)
        k = dl.nearest_direction(self.angles, self.xy)
        emotion = self.bundle.emotion_at(self.xy)
        self.readout.setText(
            f"x = {self.xy[0]:+.3f}, y = {self.xy[1]:+.3f}<br>"
            f"radius {r:.3f}, angle {np.degrees(phi):.1f}&deg;<br>"
            f"nearest direction: <b>{k}</b> (at {np.degrees(self.angles[k]):.1f}&deg;)<br>"
            + (f"emotion: <b>{emotion[0]}</b> {emotion[1]:.2f}" if emotion else
               "emotion: no labels (click a direction's face to name it)")
        )
        return self.xy

    def set_point_canvas(self, rc) -> np.ndarray:
        """Move the current point to canvas position ``(row, col)`` (outside: onto the rim)."""
        return self.set_point(self.geometry.from_canvas(np.asarray(rc, dtype=np.float64)[-2:], clamp=True))

    def on_mouse_drag(self, viewer, event):
        """Viewer drag callback: a press left of the face (in the disk, or outside it: onto the
        rim) and the drag that follows move the point."""
        pos = np.asarray(event.position, dtype=np.float64)[-2:]
        if pos[1] >= self.geometry.size:
            return  # on the face: not ours
        k = dl.thumbnail_at(self.geometry, self.angles, pos, thumb=THUMB)
        if k is not None:  # a direction's face: go to its extreme and name it
            self.set_point((np.cos(self.angles[k]), np.sin(self.angles[k])))
            self._label_menu(k)
            return
        self.stop()
        self.set_point_canvas(pos)
        yield
        while event.type == "mouse_move":
            self.set_point_canvas(np.asarray(event.position, dtype=np.float64)[-2:])
            yield

    # ------------------------------------------------------------------ emotion labels
    def label_direction(self, index: int, name: str | None, *, free: bool = False) -> None:
        """Name direction ``index`` (``None``: remove its label), save it in the bundle, redraw the sectors."""
        from facedisk.model import EmotionLabels, save_labels

        labels = self.bundle.labels or EmotionLabels()
        labels = (labels.unlabelled("direction", index) if name is None
                  else labels.labelled("direction", index, name, free=free))
        save_labels(self.bundle.path, labels)
        self.bundle.labels = labels
        self._redraw_disk()
        self.status.setText(f"direction {index}: {name or 'label removed'} (saved in {Path(self.bundle.path).name})")

    def _redraw_disk(self) -> None:
        self.viewer.layers[DISK_LAYER].data = disk_layers(self.bundle, size=self.geometry.size, thumb=THUMB)[1]
        self.set_point(self.xy)

    def _label_menu(self, index: int) -> None:
        """The menu of names for direction ``index`` (Ekman's six, another name, remove)."""
        from facedisk.model import EKMAN

        menu = QMenu(self)
        current = self.bundle.labels.directions.get(index) if self.bundle.labels else None
        menu.addSection(f"direction {index}" + (f": {current.name}" if current else ""))
        picks = {menu.addAction(name): name for name in EKMAN}
        other = menu.addAction("other name...")
        remove = menu.addAction("remove label") if current else None
        chosen = menu.exec(QCursor.pos())
        try:
            if chosen in picks:
                self.label_direction(index, picks[chosen])
            elif chosen is other:
                text, ok = QInputDialog.getText(self, "name the direction", f"direction {index}:")
                if ok and text.strip():
                    self.label_direction(index, text, free=True)
            elif chosen is not None and chosen is remove:
                self.label_direction(index, None)
        except (ValueError, OSError) as exc:
            self.status.setText(f"label not saved: {exc}")

    # ------------------------------------------------------------------ the path
    def add_waypoint(self, xy=None) -> int:
        """Append ``xy`` (default: the current point) to the path; returns the number of waypoints."""
        p = self.xy if xy is None else dl.clamp_to_disk(np.asarray(xy, dtype=np.float64).reshape(2))
        self.waypoints.append(np.array(p))
        self._draw_path()
        return len(self.waypoints)

    def clear_path(self) -> None:
        self.stop()
        self.waypoints = []
        self._draw_path()

    def _step_length(self) -> float:
        return float(self.speed.value()) / FPS

    def _draw_path(self) -> None:
        wp = np.array(self.waypoints).reshape(-1, 2)
        self.viewer.layers[WAYPOINTS_LAYER].data = self.geometry.to_canvas(wp) if len(wp) else np.zeros((0, 2))
        self.path_xy = dl.resample_path(wp, step=self._step_length()) if len(wp) >= 2 else np.zeros((0, 2))
        shapes = self.viewer.layers[PATH_LAYER]
        shapes.data = []
        if len(wp) >= 2:
            shapes.add_paths([self.geometry.to_canvas(wp)], edge_color="#ffcc66", edge_width=2.5)
        self.status.setText(f"{len(wp)} waypoints" + (f", {len(self.path_xy)} frames at {FPS:g} fps"
                                                      if len(wp) >= 2 else ""))

    def toggle_play(self) -> None:
        if self.timer.isActive():
            self.stop()
        else:
            self.play()

    def play(self) -> bool:
        """Walk the face along the path (needs 2 waypoints); False when there is no path."""
        if len(self.waypoints) < 2:
            self.status.setText("add at least 2 waypoints to play a path")
            return False
        self.path_xy = dl.resample_path(np.array(self.waypoints), step=self._step_length())
        self._play_i = 0
        self.play_btn.setText("stop (p)")
        self.timer.start()
        return True

    def stop(self) -> None:
        if self.timer.isActive():
            self.timer.stop()
        self.play_btn.setText("play path (p)")

    def _step(self) -> None:
        if self._play_i >= len(self.path_xy):
            self.stop()
            return
        self.set_point(self.path_xy[self._play_i])
        self._play_i += 1

    def export(self, path, *, size=None) -> Path:
        """Write the path as an animation (``.mp4``/``.gif``) of every face, side by side."""
        if len(self.waypoints) < 2:
            raise ValueError("export: add at least 2 waypoints first")
        xy = dl.resample_path(np.array(self.waypoints), step=self._step_length())
        if len(xy) < 2:
            xy = np.vstack([xy, xy])
        # the resampled points are the frames: one frame per segment, constant speed
        from facedisk.model import animate_faces

        out = animate_faces(self.faces, xy, path, fps=FPS, frames_per_segment=1,
                            size=self.face_size if size is None else size)
        self.status.setText(f"wrote {out}")
        return out

    def _export_dialog(self) -> None:
        name, _ = QFileDialog.getSaveFileName(self, "export the path", "path.mp4", "Video (*.mp4 *.gif)")
        if name:
            try:
                self.export(name)
            except (ValueError, OSError) as exc:
                self.status.setText(f"export failed: {exc}")

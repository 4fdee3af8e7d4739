"""The annotation dock widget: a thin Qt layer over :class:`annotate._edit.EditController`.

The widget reaches the session only through its controller and builds its layers with
:mod:`annotate._layers`. Frame slider synced with the viewer's frame axis; previous/next
buttons over flagged, unannotated, low-confidence or annotated frames; accept, undo, place the
mean shape, save; "retrain and track" and "suggest frames" run the controller's jobs in a napari
``thread_worker`` (tracking with a determinate progress bar: frames tracked of frames to track).
Dragging points in the ``landmarks`` layer edits the session at once (a frame a human annotated
asks first).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from qtpy.QtCore import QEvent, QObject, Qt, Signal, Slot
from qtpy.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QMessageBox,
    QPushButton,
    QSlider,
    QVBoxLayout,
    QWidget,
)

from . import _layers
from ._edit import NAVIGATION_KINDS, NAVIGATION_LABELS, ConfirmationRequired, EditController, status_name
from ._layers import EDGES_LAYER, IMAGE_LAYER, POINTS_LAYER

__all__ = ["AnnotateWidget"]


class _TrackProgress(QObject):
    """A napari progress bar fed with ``(frames_done, frames_total)`` from the tracker's thread.

    ``changed`` is emitted in the worker; the slot runs in the GUI thread (queued connection).
    """

    changed = Signal(int, int)

    def __init__(self, desc, parent=None):
        from napari.utils import progress

        super().__init__(parent)
        self.bar = progress(total=0, desc=desc)
        self.done = self.total = 0
        self.changed.connect(self.apply)

    @Slot(int, int)
    def apply(self, done, total):
        if self.bar is None:
            return
        if total != self.bar.total:
            self.bar.total = int(total)
        self.bar.update(int(done) - self.bar.n)
        self.done, self.total = int(done), int(total)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


#: The key to the landmarks' border colours, under the buttons.
_LEGEND = (
    "point borders: <b style='color:#ffffff'>manual</b>, <b style='color:#33ff33'>corrected</b>, "
    "<b style='color:#999999'>tracked</b> (dark, translucent), <b style='color:#ff3333'>rejected</b>, "
    "<b style='color:#ff33ff'>proposed</b> (to check); faint: placed, not saved yet"
)


def _wrapped_label(text: str = "") -> QLabel:
    label = QLabel(text)
    label.setWordWrap(True)
    return label


def _button(text: str, slot, tip: str | None = None) -> QPushButton:
    """A push button that calls ``slot`` when clicked."""
    b = QPushButton(text)
    if tip is not None:
        b.setToolTip(tip)
    b.clicked.connect(slot)
    return b


class AnnotateWidget(QWidget):
    """Dock widget that edits one session shown in ``napari_viewer``.

    Parameters
    ----------
    napari_viewer : napari.Viewer
    session_path : str or Path, optional
        The session; default: the one whose layers are in the viewer (the reader's).
    user : str, optional
        Recorded with every edit (default: the login name).
    confirm : callable, optional
        ``confirm(message) -> bool`` before replacing a human's landmarks; default: a
        Yes/No dialog. Tests pass their own.
    """

    def __init__(self, napari_viewer, session_path=None, *, user=None, confirm=None):
        super().__init__()
        self.viewer = napari_viewer
        self.controller: EditController | None = None
        self._confirm = confirm or self._ask
        self._syncing = False
        self._worker = None
        self._closed = False
        self._user = user
        self._build_ui()
        if session_path is None:
            session_path = self._find_session_path()
        if session_path is not None:
            self.attach(session_path)
        else:
            self.info.setText("Open a facedisk session (.h5) to annotate.")
            self.viewer.layers.events.inserted.connect(self._on_layer_inserted)

    # ---------------------------------------------------------------------------------------
    # UI
    # ---------------------------------------------------------------------------------------
    def _build_ui(self) -> None:
        """The panel, top to bottom: title, frame slider, frame info, navigation, edit buttons,
        legend, summary and messages; disabled until a session is attached."""
        lay = QVBoxLayout(self)
        self.title = QLabel("facedisk")
        self.title.setStyleSheet("font-weight: bold")
        lay.addWidget(self.title)
        lay.addLayout(self._frame_row())
        self.info = _wrapped_label()
        lay.addWidget(self.info)
        lay.addLayout(self._navigation_grid())
        lay.addLayout(self._edit_grid())
        self.summary, self.message = _wrapped_label(), _wrapped_label()
        for label in (_wrapped_label(_LEGEND), self.summary, self.message):
            lay.addWidget(label)
        lay.addStretch(1)
        self._buttons = [
            self.prev_btn, self.next_btn, self.accept_btn, self.mean_btn,
            self.undo_btn, self.save_btn, self.track_btn, self.suggest_btn, self.slider,
            self.fit_btn, self.accept_seen_btn, self.occluded_btn,
        ]  # fmt: skip
        self._enable(False)

    def _frame_row(self) -> QHBoxLayout:
        """The frame slider (synced with the viewer's frame axis) and the frame number."""
        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setMinimum(0)
        self.slider.valueChanged.connect(self._on_slider)
        self.frame_label = QLabel("frame -")
        row = QHBoxLayout()
        row.addWidget(self.slider, 1)
        row.addWidget(self.frame_label)
        return row

    def _navigation_grid(self) -> QGridLayout:
        """'go to' a kind of frame (with its confidence threshold), previous / next."""
        self.kind = QComboBox()
        for k in NAVIGATION_KINDS:
            self.kind.addItem(NAVIGATION_LABELS[k], k)
        self.threshold = QDoubleSpinBox()
        self.threshold.setRange(0.0, 1.0)
        self.threshold.setSingleStep(0.05)
        self.threshold.setValue(0.5)
        self.threshold.setToolTip("confidence below which a tracked frame counts as low")
        self.prev_btn = _button("< previous", lambda: self.go_next(direction=-1))
        self.next_btn = _button("next >", lambda: self.go_next(direction=1))
        nav = QGridLayout()
        nav.addWidget(QLabel("go to"), 0, 0)
        nav.addWidget(self.kind, 0, 1, 1, 2)
        nav.addWidget(QLabel("threshold"), 1, 0)
        nav.addWidget(self.threshold, 1, 1, 1, 2)
        nav.addWidget(self.prev_btn, 2, 1)
        nav.addWidget(self.next_btn, 2, 2)
        return nav

    def _edit_grid(self) -> QGridLayout:
        """The edit and job buttons, two a row."""
        self.accept_btn = _button("accept frame", self.accept_frame,
                                  "keep this frame's tracked landmarks as correct (status: corrected)")
        self.mean_btn = _button("place mean shape", self.place_mean_shape,
                                "start this frame from the mean of the annotated shapes")
        self.undo_btn = _button("undo", self.undo)
        self.save_btn = _button("save", self.save)
        self.suggest_btn = _button("suggest frames", lambda: self.suggest(),
                                   "pick frames to annotate first (spread over the video) and flag them for review")
        self.track_btn = _button("retrain and track", lambda: self.retrain_and_track(),
                                 "retrain the tracker on the manual and corrected frames, then track the video")
        self.fit_btn = _button("fit model", self.fit_frame,
                               "fit the person's AAM (from 3 annotated frames) from this frame's points")
        self.accept_seen_btn = _button("accept seen proposals", self.accept_seen,
                                       "accept every proposal shown since the last time (status: manual)")
        self.occluded_btn = _button("occluded", self.toggle_occluded,
                                    "mark this frame occluded (a hand, hair, an object in front of the face), "
                                    "or clear the mark; a curated database leaves it out")
        grid = QGridLayout()
        rows = ((self.mean_btn, self.accept_btn), (self.fit_btn, self.accept_seen_btn),
                (self.undo_btn, self.save_btn), (self.suggest_btn, self.track_btn), (self.occluded_btn,))
        for r, pair in enumerate(rows):
            for col, b in enumerate(pair):
                grid.addWidget(b, r, col)
        return grid

    def _enable(self, on: bool) -> None:
        for b in self._buttons:
            b.setEnabled(on)
        if on and self.controller is not None:
            self.undo_btn.setEnabled(self.controller.can_undo)

    def _ask(self, message: str) -> bool:
        ans = QMessageBox.question(
            self, "facedisk: replace landmarks?", message,
            QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No,
            QMessageBox.StandardButton.No,
        )  # fmt: skip
        return ans == QMessageBox.StandardButton.Yes

    def say(self, text: str) -> None:
        """Show a one-line message under the buttons (and in the viewer's status bar)."""
        self.message.setText(text)
        try:
            self.viewer.status = text
        except Exception:  # noqa: BLE001 - the status bar is a nicety
            pass

    # ---------------------------------------------------------------------------------------
    # closing: release the session file when the window closes
    # ---------------------------------------------------------------------------------------
    def event(self, ev):  # noqa: D102 - Qt override
        if ev.type() in (QEvent.Type.ParentChange, QEvent.Type.Show):
            self.hook_window()
        return super().event(ev)

    def hook_window(self) -> None:
        """Close the session when the top-level window that holds this widget closes."""
        win = self.window()
        if win is not self and win is not getattr(self, "_hooked", None):
            win.installEventFilter(self)
            self._hooked = win

    def eventFilter(self, obj, ev):  # noqa: D102 - Qt override
        if obj is getattr(self, "_hooked", None) and ev.type() == QEvent.Type.Close:
            self.close_session()
        return False

    # ---------------------------------------------------------------------------------------
    # session
    # ---------------------------------------------------------------------------------------
    def _find_session_path(self):
        for layer in self.viewer.layers:
            p = (layer.metadata or {}).get("facedisk_session")
            if p:
                return Path(p)
        return None

    def _on_layer_inserted(self, event) -> None:
        if self.controller is None:
            p = (event.value.metadata or {}).get("facedisk_session")
            if p and POINTS_LAYER in self.viewer.layers:
                self.attach(p)

    @property
    def session_path(self) -> Path | None:
        """The session file edited (None before :meth:`attach`)."""
        return None if self.controller is None else self.controller.path

    def attach(self, session_path) -> None:
        """Open ``session_path`` for editing and connect to its layers in the viewer."""
        self.controller = c = EditController.open(session_path, user=self._user)
        self._closed = False
        self.edges = _layers.scheme_edges(c.scheme, c.n_points)
        self.point_rgba = _layers.scheme_colours(c.scheme, c.n_points)
        self.title.setText(f"facedisk - {c.path.name}")
        self.slider.setMaximum(c.n_frames - 1)
        if POINTS_LAYER not in self.viewer.layers:
            kw = _layers.points_layer_kwargs(c.landmarks, c.status, c.scheme, path=c.path,
                                             point_confidence=c.point_confidence)
            self.viewer.add_points(kw.pop("data"), **kw)
        self.points.events.data.connect(self._on_points_data)
        self._bind_keys()
        self.viewer.dims.events.current_step.connect(self._on_dims)
        self._enable(True)
        self.refresh_frame()
        self._update_summary()

    #: Keyboard shortcuts (viewer-wide): key -> (method name, label).
    SHORTCUTS = {
        "Shift-N": ("_key_next", "next"),
        "Shift-B": ("_key_previous", "previous"),
        "Shift-A": ("accept_frame", "accept frame"),
        "Shift-M": ("place_mean_shape", "place mean shape"),
        "Shift-F": ("fit_frame", "fit model"),
        "Shift-U": ("undo", "undo"),
        "Shift-O": ("toggle_occluded", "occluded"),
    }

    def _bind_keys(self) -> None:
        for key, (name, _) in self.SHORTCUTS.items():
            method = getattr(self, name)
            self.viewer.bind_key(key, lambda viewer, m=method: m(), overwrite=True)
        buttons = {"next": self.next_btn, "previous": self.prev_btn, "accept frame": self.accept_btn,
                   "place mean shape": self.mean_btn, "undo": self.undo_btn, "fit model": self.fit_btn,
                   "occluded": self.occluded_btn}  # fmt: skip
        for key, (_, label) in self.SHORTCUTS.items():
            b = buttons[label]
            b.setToolTip((b.toolTip() + " " if b.toolTip() else "") + f"[{key}]")

    def _key_next(self):
        return self.go_next(direction=1) if self.controller is not None else None

    def _key_previous(self):
        return self.go_next(direction=-1) if self.controller is not None else None

    def close_session(self) -> None:
        """Close the session file (edits are already written); a running job closes it when done."""
        self._closed = True
        if self.controller is not None:
            self.controller.close()
        if self._worker is None:
            self._enable(False)

    @property
    def points(self):
        return self.viewer.layers[POINTS_LAYER]

    @property
    def frame(self) -> int:
        return int(self.viewer.dims.current_step[0])

    def set_frame(self, k: int) -> None:
        """Show frame ``k`` (moves the viewer's frame axis; the slider follows)."""
        step = list(self.viewer.dims.current_step)
        step[0] = int(k)
        self.viewer.dims.current_step = tuple(step)

    # ---------------------------------------------------------------------------------------
    # events
    # ---------------------------------------------------------------------------------------
    def _on_slider(self, value: int) -> None:
        if not self._syncing and self.controller is not None and value != self.frame:
            self.set_frame(value)

    def _on_dims(self, event=None) -> None:
        self.refresh_frame()

    def _busy(self) -> bool:
        """True (and says why) while the session cannot be edited: closed, or a job runs."""
        if self._worker is not None:
            self.say("busy: wait for the tracker or the frame suggestion to finish")
            return True
        if self.controller is None or not self.controller.is_open:
            self.say("no session open for editing")
            return True
        return False

    def _on_points_data(self, event) -> None:
        if self._syncing or self.controller is None:
            return
        action = str(getattr(event, "action", ""))
        if action in ("changed", "added", "removed") and self._busy():
            self.sync_points()  # edits are refused while busy: show the session's state again
            return
        if action == "changed":
            rows = np.asarray(event.data_indices, dtype=np.int64)
            frames = np.unique(np.asarray(self.points.features["frame"])[rows]) if rows.size else []
            for k in frames:
                self._commit_frame(int(k))
        elif action in ("added", "removed"):
            self.say("Points are not added or removed one by one: use 'place mean shape' on a new frame.")
            self.sync_points()

    def _layer_frame_xy(self, k: int) -> np.ndarray:
        """``(n_points, 2)`` ``(x, y)`` of frame ``k`` as the landmarks layer draws it (NaN: none)."""
        lay = self.points
        rows = _layers.frame_rows(lay.features["frame"], k)
        lm = _layers.points_to_landmarks(
            lay.data[rows], np.full(len(rows), 0), lay.features["point"].to_numpy()[rows],
            n_frames=1, n_points=self.controller.n_points,
        )  # fmt: skip
        return lm[0]

    def _commit_frame(self, k: int) -> None:
        """Write the layer's points of frame ``k`` to the session (after a drag)."""
        try:
            edit = self.controller.commit_frame(k, self._layer_frame_xy(k), confirm=self._confirm)
        except ValueError as exc:
            self.say(str(exc))
            self.sync_points()
            return
        except ConfirmationRequired:
            self.say(f"frame {k}: edit discarded, the annotation was kept")
            self.sync_points()
            return
        if edit is not None:
            self._after_edit(f"frame {k}: saved as {status_name(edit.status_after)} by {edit.who}")

    def _after_edit(self, text: str) -> None:
        self.update_colours()
        self.refresh_frame()
        self._update_summary()
        self.undo_btn.setEnabled(self.controller.can_undo)
        self.say(text)

    # ---------------------------------------------------------------------------------------
    # actions
    # ---------------------------------------------------------------------------------------
    def go_next(self, *, direction: int = 1, kind: str | None = None):
        """Jump to the next (``direction=-1``: previous) frame of the chosen kind."""
        c = self.controller
        if c is None:
            return None
        kind = kind or self.kind.currentData()
        threshold = self.threshold.value()
        k = c.find_frame(self.frame, kind=kind, direction=direction, threshold=threshold)
        if k is None:
            self.say(c.no_frame_message(kind, threshold=threshold))
            return None
        self.set_frame(k)
        return k

    def accept_frame(self):
        """Keep the current frame's landmarks as checked by the user."""
        if self._busy():
            return None
        k = self.frame
        try:
            edit = self.controller.accept(k)
        except ValueError as exc:
            self.say(str(exc))
            return None
        if edit is None:
            self.say(f"frame {k} is already annotated by hand")
            return None
        self._after_edit(f"frame {k}: accepted ({status_name(edit.status_after)})")
        return edit

    def toggle_occluded(self):
        """Mark the current frame occluded, or clear the mark (stored in the session)."""
        if self._busy():
            return None
        k = self.frame
        mark = self.controller.toggle_occluded(k)
        self.refresh_frame()
        self.say(f"frame {k}: {'marked occluded' if mark else 'occluded mark cleared'}")
        return mark

    def place_mean_shape(self):
        """Put the mean annotated shape on the current frame, as points to drag into place.

        A frame that already has landmarks keeps them (drag them instead). The placed points
        are written to the session when they are first moved or the frame is accepted.
        """
        return self._move_points(lambda k: self.controller.place_mean_shape(k, image_size=self._image_size()),
                                 "mean shape placed; drag the points, then 'accept frame'")

    def fit_frame(self):
        """Fit the person-specific AAM on the current frame from its placed or proposed points."""
        return self._move_points(lambda k: self.controller.fit_frame(k),
                                 "model fitted; nudge the points, then 'accept frame'")

    def _move_points(self, move, done: str):
        """``move(frame)`` the current frame's points in the working copy, then show them and say ``done``."""
        if self._busy():
            return None
        k = self.frame
        try:
            xy = move(k)
        except ValueError as exc:
            self.say(str(exc))
            return None
        self.sync_points()
        self.refresh_frame()
        self.say(f"frame {k}: {done}")
        return xy

    def accept_seen(self):
        """Accept every proposal shown since the last time (a stretch the user has checked)."""
        if self._busy():
            return []
        edits = self.controller.accept_seen()
        self.controller.seen.clear()
        self._after_edit(f"accepted {len(edits)} proposals as manual" if edits else "no proposal shown to accept")
        return edits

    def _image_size(self) -> tuple[int, int]:
        """``(width, height)`` of the video layer (640 x 480 without one)."""
        if IMAGE_LAYER not in self.viewer.layers:
            return 640, 480
        h, w = self.viewer.layers[IMAGE_LAYER].data.shape[1:3]
        return int(w), int(h)

    def undo(self):
        """Undo the last edit."""
        if self._busy():
            return None
        e = self.controller.undo()
        if e is None:
            self.say("nothing to undo")
            return None
        self.sync_points()
        self.set_frame(e.frame)
        self._after_edit(f"frame {e.frame}: edit undone")
        return e

    def save(self) -> None:
        """Fold the session's journal into its ``.h5`` file (every edit is already on disk)."""
        if self._busy():
            return None
        self.controller.save()
        self.say(f"saved {self.controller.path.name}")

    def _start(self, worker, message: str, done, failed):
        """Start a napari worker, the panel disabled until it calls ``done(result)`` or ``failed(exc)``."""
        self._enable(False)
        self.say(message)
        worker.returned.connect(done)
        worker.errored.connect(failed)
        self._worker = worker
        worker.start()
        return worker

    def retrain_and_track(self, *, track_kwargs=None):
        """Retrain the tracker on the annotated frames and track the video, in a thread.

        The session is closed while the tracker writes it, then reopened and redrawn
        (:meth:`EditController.track`); napari's progress bar counts the frames tracked.

        Returns
        -------
        napari.qt.threading.FunctionWorker
        """
        from napari.qt.threading import thread_worker

        if self._busy():
            return None
        c = self.controller
        relay = _TrackProgress(f"tracking {c.path.name}", parent=self)  # determinate: frames done / total
        kwargs = {**(track_kwargs or {}), "progress_callback": relay.changed.emit}  # applied in the GUI thread
        self.track_progress = relay
        worker = thread_worker(lambda: c.track(**kwargs))()
        worker.finished.connect(relay.close)
        return self._start(worker, "tracking...", self._tracking_done, self._tracking_failed)

    def suggest(self, *, n: int = 20):
        """Pick ``n`` frames to annotate first (:func:`suggest_frames`), in a thread; flag them.

        Returns
        -------
        napari.qt.threading.FunctionWorker
        """
        from napari.qt.threading import thread_worker

        if self._busy():
            return None
        c = self.controller
        worker = thread_worker(lambda: c.suggest(n=n), progress={"desc": "reading frames"})()
        return self._start(worker, "choosing frames to annotate...", self._suggest_done, self._suggest_failed)

    def _job_over(self, text: str) -> None:
        self._worker = None
        if self._closed:
            self.controller.close()  # the window closed while the job ran
            return
        self.sync_points()
        self.refresh_frame()
        self._update_summary()
        self._enable(True)
        self.say(text)

    def _suggest_done(self, frames) -> None:
        self._job_over(f"{len(frames)} frames suggested: 'go to flagged for review', then 'next'")

    def _suggest_failed(self, exc) -> None:
        self._job_over(f"suggesting frames failed: {exc}")

    def _tracking_done(self, result) -> None:
        self._job_over("tracking done: " + self.controller.describe_tracking(result))

    def _tracking_failed(self, exc) -> None:
        self._job_over(f"tracking failed: {exc}")

    # ---------------------------------------------------------------------------------------
    # drawing
    # ---------------------------------------------------------------------------------------
    def sync_points(self) -> None:
        """Redraw the landmarks layer from the controller's working copy."""
        c = self.controller
        kw = _layers.points_layer_kwargs(c.landmarks, c.status, c.scheme, path=c.path,
                                         point_confidence=c.point_confidence)
        lay = self.points
        self._syncing = True
        try:
            lay.selected_data = set()
            lay.data = kw["data"]
            lay.features = kw["features"]
            lay.face_color = kw["face_color"]
            lay.border_color = kw["border_color"]
        finally:
            self._syncing = False

    def update_colours(self) -> None:
        """Recolour points after a status change (data unchanged)."""
        lay = self.points
        frames, points = lay.features["frame"].to_numpy(), lay.features["point"].to_numpy()
        face, border = _layers.point_colours(self.point_rgba, self.controller.status, frames, points)
        self._syncing = True
        try:
            lay.face_color = face
            lay.border_color = border
        finally:
            self._syncing = False

    def refresh_frame(self) -> None:
        """Slider, frame label, status line and the current frame's edges."""
        c = self.controller
        if c is None:
            return
        k = min(max(self.frame, 0), c.n_frames - 1)
        self._syncing = True
        try:
            self.slider.setValue(k)
        finally:
            self._syncing = False
        self.frame_label.setText(f"{k} / {c.n_frames - 1}")
        c.show(k)
        self.info.setText(c.frame_info(k))
        if EDGES_LAYER in self.viewer.layers:
            lay = self.viewer.layers[EDGES_LAYER]
            vec, colours = _layers.frame_edges(c.landmarks[k], self.edges, k, self.point_rgba)
            lay.data = vec
            if len(vec):
                lay.edge_color = colours

    def _update_summary(self) -> None:
        self.summary.setText(self.controller.summary())

"""The annotation dock widget: a thin Qt layer over :mod:`annotate._logic`.

Frame slider synced with the viewer's frame axis; previous/next buttons over flagged,
unannotated, low-confidence or annotated frames; accept, undo, place the mean shape, save;
"retrain and track" runs the tracker in a napari ``thread_worker`` with a determinate napari
progress bar (frames tracked of frames to track). Dragging points in the ``landmarks`` layer
edits the session at once (a frame a human annotated asks first).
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

from . import _edit as _logic
from ._viewer import EDGES_LAYER, IMAGE_LAYER, POINTS_LAYER, points_layer_kwargs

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


_KIND_LABELS = {
    "flagged": "flagged for review",
    "unannotated": "without landmarks",
    "low_confidence": "low confidence",
    "annotated": "annotated by hand",
}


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
        self.controller: _logic.EditController | None = None
        self.session_path: Path | None = None
        self._confirm = confirm or self._ask
        self._syncing = False
        self._worker = None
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
        lay = QVBoxLayout(self)
        self.title = QLabel("facedisk")
        self.title.setStyleSheet("font-weight: bold")
        lay.addWidget(self.title)

        self.slider = QSlider(Qt.Orientation.Horizontal)
        self.slider.setMinimum(0)
        self.slider.valueChanged.connect(self._on_slider)
        self.frame_label = QLabel("frame -")
        row = QHBoxLayout()
        row.addWidget(self.slider, 1)
        row.addWidget(self.frame_label)
        lay.addLayout(row)

        self.info = QLabel("")
        self.info.setWordWrap(True)
        lay.addWidget(self.info)

        nav = QGridLayout()
        self.kind = QComboBox()
        for k in _logic.NAVIGATION_KINDS:
            self.kind.addItem(_KIND_LABELS[k], k)
        self.threshold = QDoubleSpinBox()
        self.threshold.setRange(0.0, 1.0)
        self.threshold.setSingleStep(0.05)
        self.threshold.setValue(0.5)
        self.threshold.setToolTip("confidence below which a tracked frame counts as low")
        self.prev_btn = QPushButton("< previous")
        self.next_btn = QPushButton("next >")
        self.prev_btn.clicked.connect(lambda: self.go_next(direction=-1))
        self.next_btn.clicked.connect(lambda: self.go_next(direction=1))
        nav.addWidget(QLabel("go to"), 0, 0)
        nav.addWidget(self.kind, 0, 1, 1, 2)
        nav.addWidget(QLabel("threshold"), 1, 0)
        nav.addWidget(self.threshold, 1, 1, 1, 2)
        nav.addWidget(self.prev_btn, 2, 1)
        nav.addWidget(self.next_btn, 2, 2)
        lay.addLayout(nav)

        grid = QGridLayout()
        self.accept_btn = QPushButton("accept frame")
        self.accept_btn.setToolTip("keep this frame's tracked landmarks as correct (status: corrected)")
        self.mean_btn = QPushButton("place mean shape")
        self.mean_btn.setToolTip("start this frame from the mean of the annotated shapes")
        self.undo_btn = QPushButton("undo")
        self.save_btn = QPushButton("save")
        self.suggest_btn = QPushButton("suggest frames")
        self.suggest_btn.setToolTip("pick diverse frames to annotate first and flag them for review")
        self.track_btn = QPushButton("retrain and track")
        self.track_btn.setToolTip("retrain the tracker on the manual and corrected frames, then track the video")
        self.accept_btn.clicked.connect(self.accept_frame)
        self.mean_btn.clicked.connect(self.place_mean_shape)
        self.undo_btn.clicked.connect(self.undo)
        self.save_btn.clicked.connect(self.save)
        self.track_btn.clicked.connect(lambda: self.retrain_and_track())
        self.suggest_btn.clicked.connect(lambda: self.suggest())
        grid.addWidget(self.mean_btn, 0, 0)
        grid.addWidget(self.accept_btn, 0, 1)
        grid.addWidget(self.undo_btn, 1, 0)
        grid.addWidget(self.save_btn, 1, 1)
        grid.addWidget(self.suggest_btn, 2, 0)
        grid.addWidget(self.track_btn, 2, 1)
        lay.addLayout(grid)

        legend = QLabel(
            "point borders: <b style='color:#ffffff'>manual</b>, <b style='color:#33ff33'>corrected</b>, "
            "<b style='color:#999999'>tracked</b> (dark, translucent), <b style='color:#ff3333'>rejected</b>; "
            "faint: placed, not saved yet"
        )
        legend.setWordWrap(True)
        lay.addWidget(legend)
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        lay.addWidget(self.summary)
        self.message = QLabel("")
        self.message.setWordWrap(True)
        lay.addWidget(self.message)
        lay.addStretch(1)
        self._buttons = [
            self.prev_btn, self.next_btn, self.accept_btn, self.mean_btn,
            self.undo_btn, self.save_btn, self.track_btn, self.suggest_btn, self.slider,
        ]  # fmt: skip
        self._enable(False)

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

    def attach(self, session_path) -> None:
        """Open ``session_path`` for editing and connect to its layers in the viewer."""
        from facedisk.capture import Session

        self.session_path = Path(session_path)
        self.session = Session.open(self.session_path, "r+")
        self.controller = _logic.EditController(self.session, user=self._user)
        c = self.controller
        self.scheme = getattr(self.session, "scheme", None)
        self.edges = _logic.scheme_edges(self.scheme, c.n_points)
        self.point_rgba = _logic.scheme_colours(self.scheme, c.n_points)
        self.title.setText(f"facedisk - {self.session_path.name}")
        self.slider.setMaximum(c.n_frames - 1)
        if POINTS_LAYER not in self.viewer.layers:
            kw = points_layer_kwargs(c.landmarks, c.status, self.scheme, path=self.session_path)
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
        "Shift-U": ("undo", "undo"),
    }

    def _bind_keys(self) -> None:
        for key, (name, _) in self.SHORTCUTS.items():
            method = getattr(self, name)
            self.viewer.bind_key(key, lambda viewer, m=method: m(), overwrite=True)
        buttons = {"next": self.next_btn, "previous": self.prev_btn, "accept frame": self.accept_btn,
                   "place mean shape": self.mean_btn, "undo": self.undo_btn}  # fmt: skip
        for key, (_, label) in self.SHORTCUTS.items():
            b = buttons[label]
            b.setToolTip((b.toolTip() + " " if b.toolTip() else "") + f"[{key}]")

    def _key_next(self):
        return self.go_next(direction=1) if self.controller is not None else None

    def _key_previous(self):
        return self.go_next(direction=-1) if self.controller is not None else None

    def close_session(self) -> None:
        """Close the session file (edits are already written)."""
        s = getattr(self, "session", None)
        if s is not None:
            close = getattr(s, "close", None)
            if close is not None:
                close()
        self.session = None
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
        if getattr(self, "session", None) is None or self.controller is None:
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
        lay = self.points
        rows = _logic.frame_rows(lay.features["frame"], k)
        lm = _logic.points_to_landmarks(
            lay.data[rows], np.full(len(rows), 0), lay.features["point"].to_numpy()[rows],
            n_frames=1, n_points=self.controller.n_points,
        )  # fmt: skip
        return lm[0]

    def _commit_frame(self, k: int) -> None:
        """Write the layer's points of frame ``k`` to the session (after a drag)."""
        xy = self._layer_frame_xy(k)
        before = self.controller.landmarks[k]
        if np.array_equal(np.isfinite(xy), np.isfinite(before)) and np.allclose(
            xy[np.isfinite(xy)], before[np.isfinite(before)], atol=1e-6
        ):
            return  # nothing moved on this frame
        if not np.all(np.isfinite(xy)):
            self.say(f"frame {k}: some points are missing; place the mean shape first")
            self.sync_points()
            return
        try:
            edit = self.controller.apply_edit(k, xy, confirm=self._confirm)
        except _logic.ConfirmationRequired:
            self.say(f"frame {k}: edit discarded, the annotation was kept")
            self.sync_points()
            return
        self._after_edit(f"frame {k}: saved as {self._status_name(edit.status_after)} by {edit.who}")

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
        mask = _logic.navigation_mask(
            c.status, kind=kind, review=c.review, confidence=c.confidence, threshold=self.threshold.value()
        )
        k = _logic.next_frame(self.frame, mask, direction=direction)
        if k is None:
            text = f"no frame {_KIND_LABELS[kind]}"
            if kind == "low_confidence":
                text += f" (below {self.threshold.value():.2f})"
                from facedisk.capture import Status

                tracked = np.flatnonzero((c.status == int(Status.TRACKED)) & np.isfinite(c.confidence))
                if tracked.size:
                    j = int(tracked[np.argmin(c.confidence[tracked])])
                    text += f"; the lowest is {c.confidence[j]:.2f}, at frame {j}"
            self.say(text)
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
        self._after_edit(f"frame {k}: accepted ({self._status_name(edit.status_after)})")
        return edit

    def place_mean_shape(self):
        """Put the mean annotated shape on the current frame, as points to drag into place.

        A frame that already has landmarks keeps them (drag them instead). The placed points
        are written to the session when they are first moved or the frame is accepted.
        """
        if self._busy():
            return None
        c = self.controller
        k = self.frame
        if np.all(np.isfinite(c.landmarks[k])):
            self.say(f"frame {k} already has landmarks: drag them, or undo")
            return None
        try:
            mean = _logic.mean_shape(c.landmarks, c.status, template=_logic.template_shape(self.scheme, c.n_points))
        except ValueError as exc:
            self.say(str(exc))
            return None
        w, h = self.viewer.layers[IMAGE_LAYER].data.shape[2:0:-1] if IMAGE_LAYER in self.viewer.layers else (640, 480)
        xy = _logic.place_shape(mean, c.landmarks, c.status, k, image_size=(w, h))
        c.landmarks[k] = xy  # working copy only: status stays NONE until an edit or accept
        self.sync_points()
        self.refresh_frame()
        self.say(f"frame {k}: mean shape placed; drag the points, then 'accept frame'")
        return xy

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
        """Fold the session's journal into its ``.h5`` file.

        Every edit is already durable when it is made (the session journals it); saving
        rewrites the ``.h5`` file whole (atomically) so that it alone holds everything.
        """
        if self._busy():
            return None
        s = self.session
        fn = getattr(s, "compact", None) or getattr(s, "flush", None)
        if callable(fn):
            fn()
        self.say(f"saved {self.session_path.name}")

    def retrain_and_track(self, *, track_kwargs=None):
        """Retrain the tracker on the annotated frames and track the video, in a thread.

        The session is closed while the tracker writes it, then reopened and redrawn.

        Returns
        -------
        napari.qt.threading.FunctionWorker
        """
        from napari.qt.threading import thread_worker

        from facedisk.annotate import track_session

        if self._busy():
            return None
        path = self.session_path
        kwargs = dict(track_kwargs or {})
        self.close_session()
        self._enable(False)
        self.say("tracking...")
        relay = _TrackProgress(f"tracking {path.name}", parent=self)  # determinate: frames done / total
        kwargs["progress_callback"] = relay.changed.emit  # emitted in the worker, applied in the GUI thread

        @thread_worker
        def _run():
            return track_session(path, **kwargs)

        worker = _run()
        worker.finished.connect(relay.close)
        worker.returned.connect(self._tracking_done)
        worker.errored.connect(self._tracking_failed)
        self.track_progress = relay
        self._worker = worker
        worker.start()
        return worker

    def suggest(self, *, n: int = 20):
        """Pick ``n`` diverse frames to annotate first (k-means), in a thread; flag them.

        Returns
        -------
        napari.qt.threading.FunctionWorker
        """
        from napari.qt.threading import thread_worker

        from facedisk.annotate import suggest_frames

        if self._busy():
            return None
        session = self.session
        self._enable(False)
        self.say("choosing frames to annotate...")

        @thread_worker(progress={"desc": "reading frames"})
        def _run():
            return suggest_frames(session, n=n)

        def _done(frames):
            self._worker = None
            frames = np.asarray(frames, dtype=np.int64)
            todo = frames[~_logic.navigation_mask(self.controller.status, kind="annotated")[frames]]
            if todo.size:
                self.session.set_review(todo, "suggest: annotate", source=self.controller.source)
            self.controller.reload()
            self._enable(True)
            self.refresh_frame()
            self._update_summary()
            self.say(f"{todo.size} frames suggested: 'go to flagged for review', then 'next'")

        def _failed(exc):
            self._worker = None
            self._enable(True)
            self.say(f"suggesting frames failed: {exc}")

        worker = _run()
        worker.returned.connect(_done)
        worker.errored.connect(_failed)
        self._worker = worker
        worker.start()
        return worker

    def _reopen(self) -> None:
        from facedisk.capture import Session

        self.session = Session.open(self.session_path, "r+")
        self.controller.session = self.session
        self.controller.reload()
        self.controller.undo_stack.clear()  # the tracker rewrote the session
        self.sync_points()
        self.refresh_frame()
        self._update_summary()
        self._enable(True)

    def _tracking_done(self, result) -> None:
        self._worker = None
        self._reopen()
        its = getattr(self.session, "iterations", None) or []
        self.say("tracking done: " + _describe_result(result, its[-1] if its else None))

    def _tracking_failed(self, exc) -> None:
        self._worker = None
        self._reopen()
        self.say(f"tracking failed: {exc}")

    # ---------------------------------------------------------------------------------------
    # drawing
    # ---------------------------------------------------------------------------------------
    def sync_points(self) -> None:
        """Redraw the landmarks layer from the controller's working copy."""
        c = self.controller
        kw = points_layer_kwargs(c.landmarks, c.status, self.scheme, path=self.session_path)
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
        c = self.controller
        lay = self.points
        frames = lay.features["frame"].to_numpy()
        face, border = _logic.point_colours(self.point_rgba, c.status, frames, lay.features["point"].to_numpy())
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
        conf = c.confidence[k]
        parts = [f"status: {self._status_name(c.status[k])}"]
        parts.append("confidence: " + ("-" if not np.isfinite(conf) else f"{conf:.2f}"))
        if c.review[k]:
            why = c.reasons.get(k, "")
            parts.append("to review" + (f" ({why})" if why else ""))
        self.info.setText("   ".join(parts[:2]) + ("\n" + parts[2] if len(parts) > 2 else ""))
        if EDGES_LAYER in self.viewer.layers:
            lay = self.viewer.layers[EDGES_LAYER]
            vec, kept = _logic.edge_vectors(c.landmarks[k], self.edges, k, return_index=True)
            lay.data = vec
            if len(vec):
                lay.edge_color = self.point_rgba[self.edges[kept, 0]]

    def _update_summary(self) -> None:
        c = self.controller
        from facedisk.capture import Status

        counts = {s.name.lower(): int(np.sum(c.status == int(s))) for s in Status}
        flagged = int(np.sum(_logic.navigation_mask(c.status, kind="flagged", review=c.review)))
        self.summary.setText(
            ", ".join(f"{v} {k}" for k, v in counts.items() if v) + f"; {flagged} flagged to review"
        )

    @staticmethod
    def _status_name(code) -> str:
        from facedisk.capture import Status

        return Status(int(code)).name.lower()


def _describe_result(result, iteration=None) -> str:
    """One line on a tracking run: the session's recorded iteration, else the result."""
    if isinstance(iteration, dict) and "n_tracked" in iteration:
        it = iteration
        fps = it.get("frames_per_second")
        text = f"iteration {it.get('iteration', '?')}: {it['n_tracked']} frames tracked"
        if it.get("n_rejected"):
            text += f", {it['n_rejected']} rejected"
        if isinstance(fps, (int, float)) and np.isfinite(fps):
            text += f" at {fps:.0f} frames/s"
        return text + f", {len(it.get('review', []))} flagged to review"
    if result is None:
        return "ok"
    if isinstance(result, str):
        return result
    fps = getattr(result, "frames_per_second", None)
    if isinstance(fps, float) and np.isfinite(fps):
        return f"{fps:.0f} frames/s"
    return type(result).__name__

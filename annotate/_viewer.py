"""Open a facedisk session in napari: the video as a lazy image, the landmarks as Points.

:class:`VideoFrames` and :func:`session_layer_data` are Qt-free (the napari reader uses
them); :func:`open_session` makes the viewer and docks the annotation widget.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from . import _edit as _logic

__all__ = ["VideoFrames", "open_session", "points_layer_kwargs", "session_layer_data"]

#: Layer names; the widget finds its layers by these and by ``metadata["facedisk_session"]``.
IMAGE_LAYER = "video"
POINTS_LAYER = "landmarks"
EDGES_LAYER = "edges"


class VideoFrames:
    """A video as a read-only ``(n_frames, H, W, 3)`` uint8 RGB array that decodes on demand.

    Indexing decodes only the frames asked for, through the source's frame-exact
    ``read(k)``, and keeps the last ``cache`` frames; the video is never decoded as a whole.
    napari slices it one frame at a time.

    Parameters
    ----------
    source : capture.FrameSource
        With ``len(source)``, ``source.size`` ``(w, h)`` and ``source.read(k)`` returning a
        ``(H, W, 3)`` BGR or ``(H, W)`` grey uint8 image.
    cache : int
        Decoded frames kept (LRU).
    max_frames : int
        Most frames one index may ask for (a 3-D view of a long video would otherwise decode
        all of it into memory); more raise ``ValueError``.
    """

    def __init__(self, source, *, cache: int = 32, max_frames: int = 256):
        self.source = source
        n = len(source)
        if n <= 0:
            raise ValueError(f"source: expected at least one frame, got {n}")
        w, h = (int(v) for v in source.size)
        self.shape = (n, h, w, 3)
        self.dtype = np.dtype(np.uint8)
        self.ndim = 4
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_size = max(1, int(cache))
        self.max_frames = int(max_frames)
        self._lock = threading.Lock()
        self.decoded = 0  # frames decoded so far (tests check the laziness)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def __len__(self) -> int:
        return self.shape[0]

    def frame(self, k: int) -> np.ndarray:
        """Frame ``k`` as ``(H, W, 3)`` RGB uint8."""
        n = self.shape[0]
        k = int(k)
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError(f"frame {k} out of range for a video of {n} frames")
        with self._lock:
            img = self._cache.get(k)
            if img is not None:
                self._cache.move_to_end(k)
                return img
            raw = np.asarray(self.source.read(k))
            self.decoded += 1
            if raw.ndim == 2:
                img = np.repeat(raw[..., None], 3, axis=2)
            else:
                img = np.ascontiguousarray(raw[..., 2::-1])  # BGR -> RGB
            img = img.astype(np.uint8, copy=False)
            img.flags.writeable = False
            self._cache[k] = img
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
            return img

    def __getitem__(self, key):
        if not isinstance(key, tuple):
            key = (key,)
        if key and key[0] is Ellipsis:
            key = (slice(None),) * (self.ndim - len(key) + 1) + key[1:]
        first, rest = key[0], key[1:]
        if isinstance(first, (int, np.integer)):
            return self.frame(int(first))[rest] if rest else self.frame(int(first))
        idx = np.atleast_1d(np.arange(self.shape[0])[first])
        if idx.size > self.max_frames:
            raise ValueError(
                f"VideoFrames: refusing to decode {idx.size} frames at once (at most {self.max_frames}); "
                "view the video one frame at a time (2-D)"
            )
        stack = np.stack([self.frame(int(k)) for k in np.atleast_1d(idx)])
        return stack[(slice(None),) + rest] if rest else stack

    def __array__(self, dtype=None, copy=None):
        raise TypeError(
            "VideoFrames: refusing to decode the whole video into memory; index frames instead"
        )

    def __repr__(self) -> str:
        return f"VideoFrames(shape={self.shape}, dtype=uint8)"


def _read_session(path):
    """Arrays and the frame source of a session (opened read-only, closed again)."""
    from facedisk.capture import Session

    with Session.open(path, "r") as s:
        landmarks = np.array(s.landmarks, dtype=np.float64)
        status = np.array(s.status).astype(np.int64)
        confidence = np.array(s.confidence, dtype=np.float64)
        scheme = s.scheme
        source = s.source()
    return landmarks, status, confidence, scheme, source


def point_names(scheme, n_points: int) -> np.ndarray:
    names = getattr(scheme, "names", None) or getattr(scheme, "point_names", None)
    if names is not None and len(names) == n_points:
        return np.asarray([str(n) for n in names])
    return np.asarray([str(i) for i in range(n_points)])


def points_layer_kwargs(landmarks, status, scheme, *, path=None) -> dict:
    """Keyword arguments of the landmarks Points layer (data, features, colours).

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
    status : (n_frames,) array_like of int
    scheme : capture.LandmarkScheme or None
    path : str or Path, optional
        The session file, kept in the layer's metadata.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    n_points = lm.shape[1]
    data, frames, points = _logic.landmarks_to_points(lm)
    rgba = _logic.scheme_colours(scheme, n_points)
    face, border = _logic.point_colours(rgba, status, frames, points)
    names = point_names(scheme, n_points)
    return {
        "data": data,
        "features": {"frame": frames, "point": points, "name": names[points]},
        "face_color": face,
        "border_color": border,
        "border_width": 0.2,
        "size": max(4.0, 0.022 * _extent(lm)),
        "name": POINTS_LAYER,
        "ndim": 3,
        "metadata": {"facedisk_session": str(path) if path else None, "point_rgba": rgba},
    }


def _extent(lm: np.ndarray) -> float:
    finite = lm[np.all(np.isfinite(lm), axis=-1)]
    if finite.size == 0:
        return 300.0
    return float(max(np.ptp(finite[:, 0]), np.ptp(finite[:, 1]), 100.0))


def edge_colour(scheme, edges, landmarks_frame, n_points):
    """Per-edge RGBA colours (the colour of the edge's first point) of the drawn edges."""
    rgba = _logic.scheme_colours(scheme, n_points)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    xy = np.asarray(landmarks_frame, dtype=np.float64)
    ok = np.all(np.isfinite(xy[e[:, 0]]), axis=1) & np.all(np.isfinite(xy[e[:, 1]]), axis=1)
    return rgba[e[ok, 0]] if ok.any() else "cyan"


def session_layer_data(path):
    """napari layer-data tuples of a session: the video, the landmarks, the edges of frame 0.

    Parameters
    ----------
    path : str or Path
        A facedisk session ``.h5``.

    Returns
    -------
    list of (data, kwargs, layer_type)
    """
    path = Path(path)
    landmarks, status, _, scheme, source = _read_session(path)
    frames = VideoFrames(source)
    meta = {"facedisk_session": str(path)}
    image = (
        frames,
        {"name": IMAGE_LAYER, "rgb": True, "contrast_limits": (0, 255), "metadata": meta, "multiscale": False},
        "image",
    )
    pkw = points_layer_kwargs(landmarks, status, scheme, path=path)
    data = pkw.pop("data")
    points = (data, pkw, "points")
    edges = _logic.scheme_edges(scheme, landmarks.shape[1])
    vec = _logic.edge_vectors(landmarks[0], edges, 0)
    vectors = (
        vec,
        {
            "name": EDGES_LAYER,
            "ndim": 3,
            "edge_width": max(1.0, 0.006 * _extent(landmarks)),
            "edge_color": edge_colour(scheme, edges, landmarks[0], landmarks.shape[1]),
            "vector_style": "line",
            "opacity": 0.7,
            "metadata": {"facedisk_session": str(path), "edges": edges},
        },
        "vectors",
    )
    return [image, vectors, points]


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
    return _open_viewer(path, viewer=viewer, show=show, user=user)[0]


def _open_viewer(path, *, viewer=None, show=True, user=None, confirm=None):
    """:func:`open_session`, returning ``(viewer, widget)`` (``confirm``: see the widget)."""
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

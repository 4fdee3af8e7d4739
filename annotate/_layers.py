"""The napari layers of a session, built Qt-free: the lazy video, the landmarks, the edges.

Both the window (:mod:`annotate._viewer`), the dock widget (:mod:`annotate._widget`) and the
napari reader (:mod:`annotate._reader`) build their layers here, so none of them imports another
and this module imports neither napari nor Qt (it is tested without a display):

- the layer names the widget finds its layers by;
- :class:`VideoFrames`, a video as a lazy ``(n_frames, H, W, 3)`` RGB array;
- converting between session landmarks ``(n_frames, n_points, 2)`` in **(x, y)** order and
  napari Points data ``(M, 3)`` rows ``(frame, y, x)`` (napari uses row/column order);
- per-point colours: the scheme's group colour (:meth:`capture.LandmarkScheme.point_rgba`) with
  an opacity and a border that say the frame's status;
- the scheme's edges of one frame as napari Vectors data;
- the keyword arguments of the layers, and :func:`session_layer_data` (the reader's tuples).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ._checks import check_count

__all__ = [
    "EDGES_LAYER",
    "IMAGE_LAYER",
    "POINTS_LAYER",
    "VideoFrames",
    "edge_vectors",
    "edges_layer_kwargs",
    "frame_edges",
    "frame_rows",
    "landmarks_to_points",
    "point_colours",
    "points_layer_kwargs",
    "points_to_landmarks",
    "scheme_colours",
    "scheme_edges",
    "session_layer_data",
]

#: Layer names; the widget finds its layers by these and by ``metadata["facedisk_session"]``.
IMAGE_LAYER = "video"
POINTS_LAYER = "landmarks"
EDGES_LAYER = "edges"


# --------------------------------------------------------------------------------------------
# the video
# --------------------------------------------------------------------------------------------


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
        if not all(hasattr(source, a) for a in ("read", "size", "__len__")):
            raise ValueError(f"source: expected a capture.FrameSource (capture.open_source(path) opens one), got "
                             f"{type(source).__name__}")
        for name, value in (("cache", cache), ("max_frames", max_frames)):
            check_count(name, value, 1, expected="a number of frames >= 1")
        self.source = source
        n = len(source)
        if n <= 0:
            raise ValueError(f"source: expected at least one frame, got {n}")
        w, h = (int(v) for v in source.size)
        self.shape = (n, h, w, 3)
        self.dtype = np.dtype(np.uint8)
        self.ndim = 4
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_size = int(cache)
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
            img = _to_rgb(self.source.read(k))
            self.decoded += 1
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
        stack = np.stack([self.frame(int(k)) for k in idx])
        return stack[(slice(None),) + rest] if rest else stack

    def __array__(self, dtype=None, copy=None):
        raise TypeError(
            "VideoFrames: refusing to decode the whole video into memory; index frames instead"
        )

    def __repr__(self) -> str:
        return f"VideoFrames(shape={self.shape}, dtype=uint8)"


def _to_rgb(raw) -> np.ndarray:
    """A decoded ``(H, W, 3)`` BGR or ``(H, W)`` grey frame as a read-only ``(H, W, 3)`` RGB uint8."""
    raw = np.asarray(raw)
    img = np.repeat(raw[..., None], 3, axis=2) if raw.ndim == 2 else np.ascontiguousarray(raw[..., 2::-1])
    img = img.astype(np.uint8, copy=False)
    img.flags.writeable = False
    return img


# --------------------------------------------------------------------------------------------
# landmarks <-> napari Points
# --------------------------------------------------------------------------------------------


def _as_landmarks(landmarks, name="landmarks") -> np.ndarray:
    arr = np.asarray(landmarks, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 2:
        raise ValueError(f"{name}: expected an (n_frames, n_points, 2) array of (x, y), got shape {arr.shape}")
    return arr


def landmarks_to_points(landmarks):
    """Session landmarks to napari Points rows.

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
        ``(x, y)`` pixel coordinates, NaN where a frame (or a point) has none.

    Returns
    -------
    data : (M, 3) ndarray of float64
        One row ``(frame, y, x)`` per finite landmark, ordered by frame then point.
    frames : (M,) ndarray of int64
        The frame of each row.
    points : (M,) ndarray of int64
        The point index (in the scheme) of each row.
    """
    lm = _as_landmarks(landmarks)
    ok = np.all(np.isfinite(lm), axis=-1)
    frames, points = np.nonzero(ok)
    xy = lm[frames, points]
    data = np.column_stack([frames.astype(np.float64), xy[:, 1], xy[:, 0]])
    return data, frames.astype(np.int64), points.astype(np.int64)


def points_to_landmarks(data, frames, points, *, n_frames, n_points):
    """napari Points rows back to session landmarks.

    Parameters
    ----------
    data : (M, 3) array_like
        ``(frame, y, x)`` rows (the frame coordinate is ignored: ``frames`` says where a row
        belongs, so a point dragged in 2-D keeps its frame).
    frames, points : (M,) array_like of int
        Frame and point index of each row (the layer's ``features``).
    n_frames, n_points : int
        Shape of the result.

    Returns
    -------
    landmarks : (n_frames, n_points, 2) ndarray of float64
        ``(x, y)``, NaN where no row gives a point.
    """
    d = np.asarray(data, dtype=np.float64).reshape(-1, 3) if len(data) else np.zeros((0, 3))
    f = np.asarray(frames, dtype=np.int64).ravel()
    p = np.asarray(points, dtype=np.int64).ravel()
    if not (len(d) == len(f) == len(p)):
        raise ValueError(
            f"frames, points: expected one entry per data row ({len(d)}), got {len(f)} and {len(p)}"
        )
    if len(f) and (f.min() < 0 or f.max() >= n_frames or p.min() < 0 or p.max() >= n_points):
        raise ValueError(
            f"frames, points: expected frames in [0, {n_frames}) and points in [0, {n_points}), "
            f"got frames [{f.min()}, {f.max()}] and points [{p.min()}, {p.max()}]"
        )
    out = np.full((n_frames, n_points, 2), np.nan)
    out[f, p, 0] = d[:, 2]
    out[f, p, 1] = d[:, 1]
    return out


def frame_rows(frames, frame: int) -> np.ndarray:
    """Indices of the Points rows that belong to ``frame``; ``frames`` is ``(M,)`` int."""
    return np.flatnonzero(np.asarray(frames) == int(frame))


# --------------------------------------------------------------------------------------------
# colours and edges
# --------------------------------------------------------------------------------------------

#: The colour of every point when there is no scheme to colour them by.
_NO_SCHEME_RGBA = (1.0, 0.85, 0.0, 1.0)


def scheme_colours(scheme, n_points: int) -> np.ndarray:
    """Per-point RGBA colours: the scheme's group colours (:meth:`capture.LandmarkScheme.point_rgba`).

    Parameters
    ----------
    scheme : capture.LandmarkScheme or None
        None, or a scheme of another number of points, colours every point alike.
    n_points : int

    Returns
    -------
    colours : (n_points, 4) ndarray of float64
    """
    if scheme is not None and scheme.n_points == n_points:
        return scheme.point_rgba()
    return np.tile(_NO_SCHEME_RGBA, (n_points, 1))


def scheme_edges(scheme, n_points: int) -> np.ndarray:
    """The scheme's connections as an ``(E, 2)`` int array of point indices below ``n_points`` (may be empty)."""
    if scheme is None:
        return np.zeros((0, 2), dtype=np.int64)
    e = np.asarray(scheme.edges, dtype=np.int64).reshape(-1, 2)
    return e[np.all((e >= 0) & (e < n_points), axis=1)]


#: How a frame's status changes the look of its points: (face alpha, border RGBA).
_STATUS_STYLE = {
    "NONE": (0.35, (0.75, 0.75, 0.75, 1.0)),  # placed, not yet saved
    "MANUAL": (1.0, (1.0, 1.0, 1.0, 1.0)),
    "TRACKED": (0.7, (0.1, 0.1, 0.1, 1.0)),
    "CORRECTED": (1.0, (0.2, 1.0, 0.2, 1.0)),
    "REJECTED": (0.5, (1.0, 0.0, 0.0, 1.0)),
    "PROPOSED": (0.6, (1.0, 0.0, 1.0, 1.0)),  # a generic landmarker's proposal: magenta, to check
}


#: Points the tracker trusts less than this (``Session.point_confidence``) are drawn fainter, orange-bordered.
LOW_POINT_CONFIDENCE = 0.5
LOW_POINT_BORDER = (1.0, 0.55, 0.0, 1.0)


def point_colours(point_rgba, frame_status, frames, points):
    """Face and border colours of Points rows from the scheme and the frame's status.

    The face keeps the scheme's colour (so groups stay recognisable) with an opacity that
    says how much to trust it (tracked points are translucent); the border says the status
    (white manual, green corrected, dark tracked, red rejected, magenta proposed, grey
    placed-not-saved).

    Parameters
    ----------
    point_rgba : (n_points, 4) array_like
        Per-point colours (:func:`scheme_colours`).
    frame_status : (n_frames,) array_like of int
        :class:`capture.Status` of every frame.
    frames, points : (M,) array_like of int
        Frame and point of each row.

    Returns
    -------
    face, border : (M, 4) ndarray of float64
    """
    from facedisk.capture import Status

    rgba = np.asarray(point_rgba, dtype=np.float64)
    f = np.asarray(frames, dtype=np.int64)
    face = rgba[np.asarray(points, dtype=np.int64)].copy()
    border = np.zeros((len(f), 4))
    row_status = np.asarray(frame_status).astype(np.int64)[f]
    for name, (alpha, bcol) in _STATUS_STYLE.items():
        sel = row_status == int(Status[name])
        face[sel, 3] = alpha
        border[sel] = bcol
    return face, border


def edge_vectors(landmarks_frame, edges, frame: int, *, return_index: bool = False):
    """One frame's scheme edges as napari Vectors data.

    Parameters
    ----------
    landmarks_frame : (n_points, 2) array_like
        ``(x, y)`` of the frame's points (NaN where none; edges touching them are dropped).
    edges : (E, 2) array_like of int
    frame : int
    return_index : bool
        Also return which edges were kept.

    Returns
    -------
    vectors : (E', 2, 3) ndarray
        ``[[frame, y0, x0], [0, y1 - y0, x1 - x0]]`` per edge (napari's start + projection).
    kept : (E',) ndarray of int
        Rows of ``edges`` drawn (with ``return_index``).
    """
    xy = np.asarray(landmarks_frame, dtype=np.float64)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if e.size == 0:
        empty = np.zeros((0, 2, 3))
        return (empty, np.zeros(0, np.int64)) if return_index else empty
    a, b = xy[e[:, 0]], xy[e[:, 1]]
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    a, b = a[ok], b[ok]
    out = np.zeros((len(a), 2, 3))
    out[:, 0, 0] = frame
    out[:, 0, 1] = a[:, 1]
    out[:, 0, 2] = a[:, 0]
    out[:, 1, 1] = b[:, 1] - a[:, 1]
    out[:, 1, 2] = b[:, 0] - a[:, 0]
    return (out, np.flatnonzero(ok)) if return_index else out


def frame_edges(landmarks_frame, edges, frame: int, point_rgba):
    """The edges drawn on ``frame`` and their colours (the colour of each edge's first point).

    Parameters
    ----------
    landmarks_frame : (n_points, 2) array_like
    edges : (E, 2) array_like of int
    frame : int
    point_rgba : (n_points, 4) array_like
        Per-point colours (:func:`scheme_colours`).

    Returns
    -------
    vectors : (E', 2, 3) ndarray
        As :func:`edge_vectors`.
    colours : (E', 4) ndarray of float64
    """
    vec, kept = edge_vectors(landmarks_frame, edges, frame, return_index=True)
    first = np.asarray(edges, dtype=np.int64).reshape(-1, 2)[kept, 0]
    return vec, np.asarray(point_rgba, dtype=np.float64)[first].reshape(-1, 4)


# --------------------------------------------------------------------------------------------
# layers
# --------------------------------------------------------------------------------------------


def _point_names(scheme, n_points: int) -> np.ndarray:
    if scheme is not None and scheme.n_points == n_points:
        return np.asarray(scheme.point_names)
    return np.asarray([str(i) for i in range(n_points)])


def _extent(lm: np.ndarray) -> float:
    """Pixels across the landmarks (at least 100; 300 without any), to size points and edges."""
    finite = lm[np.all(np.isfinite(lm), axis=-1)]
    if finite.size == 0:
        return 300.0
    return float(max(np.ptp(finite[:, 0]), np.ptp(finite[:, 1]), 100.0))


def points_layer_kwargs(landmarks, status, scheme, *, path=None, point_confidence=None) -> dict:
    """Keyword arguments of the landmarks Points layer (data, features, colours).

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
    status : (n_frames,) array_like of int
    scheme : capture.LandmarkScheme or None
    path : str or Path, optional
        The session file, kept in the layer's metadata.
    point_confidence : (n_frames, n_points) array_like, optional
        The tracker's confidence in each point (``Session.point_confidence``): a feature of the layer,
        and points below :data:`LOW_POINT_CONFIDENCE` are drawn fainter with an orange border
        (something covers them).

    Returns
    -------
    dict
        For ``viewer.add_points(**kwargs)``; ``data`` is ``(M, 3)`` rows ``(frame, y, x)``.
    """
    lm = _as_landmarks(landmarks)
    n_points = lm.shape[1]
    data, frames, points = landmarks_to_points(lm)
    rgba = scheme_colours(scheme, n_points)
    face, border = point_colours(rgba, status, frames, points)
    features = {"frame": frames, "point": points, "name": _point_names(scheme, n_points)[points]}
    if point_confidence is not None:
        pc = np.asarray(point_confidence, np.float64)[frames, points]
        features["confidence"] = pc
        low = pc < LOW_POINT_CONFIDENCE  # NaN (none) is not low
        face[low, 3] *= np.clip(pc[low] / LOW_POINT_CONFIDENCE, 0.25, 1.0)
        border[low] = LOW_POINT_BORDER
    if not len(data):  # napari cannot take (0, 4) colour arrays (a session with no landmarks yet)
        face, border = rgba[0], np.ones(4)
    return {
        "data": data,
        "features": features,
        "face_color": face,
        "border_color": border,
        "border_width": 0.2,
        "size": max(4.0, 0.022 * _extent(lm)),
        "name": POINTS_LAYER,
        "ndim": 3,
        "metadata": {"facedisk_session": str(path) if path else None, "point_rgba": rgba},
    }


def edges_layer_kwargs(landmarks, scheme, *, frame: int = 0, path=None) -> dict:
    """Keyword arguments of the edges Vectors layer, showing ``frame``'s edges.

    Parameters
    ----------
    landmarks : (n_frames, n_points, 2) array_like
    scheme : capture.LandmarkScheme or None
    frame : int
    path : str or Path, optional
        The session file, kept in the layer's metadata.

    Returns
    -------
    dict
        For ``viewer.add_vectors(**kwargs)``; ``data`` is ``(E', 2, 3)``.
    """
    lm = _as_landmarks(landmarks)
    n_points = lm.shape[1]
    edges = scheme_edges(scheme, n_points)
    vec, colours = frame_edges(lm[frame], edges, frame, scheme_colours(scheme, n_points))
    return {
        "data": vec,
        "name": EDGES_LAYER,
        "ndim": 3,
        "edge_width": max(1.0, 0.006 * _extent(lm)),
        "edge_color": colours if len(colours) else "cyan",
        "vector_style": "line",
        "opacity": 0.7,
        "metadata": {"facedisk_session": str(path) if path else None, "edges": edges},
    }


def _read_session(path):
    """Arrays and the frame source of a session (opened read-only, closed again)."""
    from facedisk.capture import Session

    with Session.open(path, "r") as s:
        landmarks = np.array(s.landmarks, dtype=np.float64)
        status = np.array(s.status).astype(np.int64)
        scheme = s.scheme
        source = s.source()
        point_confidence = np.array(s.point_confidence)
    return landmarks, status, scheme, source, point_confidence


def session_layer_data(path):
    """napari layer-data tuples of a session: the video, the edges of frame 0, the landmarks.

    Parameters
    ----------
    path : str or Path
        A facedisk session ``.h5``.

    Returns
    -------
    list of (data, kwargs, layer_type)
        ``image`` (a lazy :class:`VideoFrames`), ``vectors`` and ``points``, in drawing order.
    """
    path = Path(path)
    landmarks, status, scheme, source, point_confidence = _read_session(path)
    image_kwargs = {"name": IMAGE_LAYER, "rgb": True, "contrast_limits": (0, 255),
                    "metadata": {"facedisk_session": str(path)}, "multiscale": False}  # fmt: skip
    layers = [(VideoFrames(source), image_kwargs, "image")]
    for kwargs, kind in ((edges_layer_kwargs(landmarks, scheme, path=path), "vectors"),
                         (points_layer_kwargs(landmarks, status, scheme, path=path,
                                              point_confidence=point_confidence), "points")):  # fmt: skip
        layers.append((kwargs.pop("data"), kwargs, kind))
    return layers

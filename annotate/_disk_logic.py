"""The interactive disk control's logic, Qt-free (tested without a viewer).

Disk coordinates are ``(x, y)`` in the unit disk with **y up**; the disk image is a square of
``size`` pixels whose canvas coordinates are napari's ``(row, col)``, pixel centres at integers.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

__all__ = [
    "DiskGeometry",
    "FaceCache",
    "clamp_to_disk",
    "disk_image",
    "emotion_overlay",
    "nearest_direction",
    "polar",
    "resample_path",
    "thumbnail_at",
]


def _xy(xy, name="xy") -> tuple[np.ndarray, bool]:
    a = np.asarray(xy, dtype=np.float64)
    single = a.ndim == 1
    a = np.atleast_2d(a)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{name}: expected (M, 2) or (2,) points, got shape {np.shape(xy)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected finite points, got NaN or infinite values")
    return a, single


class DiskGeometry:
    """Mapping between disk points and the canvas pixels of a ``size`` x ``size`` disk image.

    Parameters
    ----------
    size : int
        Side of the square image, pixels.
    margin : float
        Pixels between the rim and the image border (room for numbers and thumbnails).
    """

    def __init__(self, size: int = 640, *, margin: float = 100.0):
        size = int(size)
        margin = float(margin)
        if size < 16:
            raise ValueError(f"size: expected at least 16 pixels, got {size}")
        if not 0 <= margin < size / 2 - 4:
            raise ValueError(f"margin: expected 0 <= margin < {size / 2 - 4:g}, got {margin:g}")
        self.size = size
        self.margin = margin
        self.centre = (size - 1) / 2.0
        self.radius = size / 2.0 - margin

    def to_canvas(self, xy) -> np.ndarray:
        """Disk points ``(M, 2)`` or ``(2,)`` (x, y up) to canvas ``(row, col)`` of the same shape."""
        a, single = _xy(xy)
        rc = np.stack([self.centre - a[:, 1] * self.radius, self.centre + a[:, 0] * self.radius], axis=1)
        return rc[0] if single else rc

    def from_canvas(self, rc, *, clamp: bool = False) -> np.ndarray:
        """Canvas ``(row, col)`` to disk points ``(x, y)``; ``clamp`` projects outside points on the rim."""
        a, single = _xy(rc, "rc")
        xy = np.stack([(a[:, 1] - self.centre) / self.radius, (self.centre - a[:, 0]) / self.radius], axis=1)
        if clamp:
            xy = clamp_to_disk(xy)
        return xy[0] if single else xy


def clamp_to_disk(xy) -> np.ndarray:
    """Points outside the unit disk projected radially onto the rim (inside points unchanged)."""
    a, single = _xy(xy)
    r = np.linalg.norm(a, axis=1)
    out = np.where((r > 1.0)[:, None], a / np.maximum(r, 1e-300)[:, None], a)
    return out[0] if single else out


def polar(xy) -> tuple[np.ndarray, np.ndarray]:
    """``(radius, angle)`` of disk points, angle in radians in ``[0, 2 pi)`` counter-clockwise from +x."""
    a, single = _xy(xy)
    r = np.linalg.norm(a, axis=1)
    phi = np.mod(np.arctan2(a[:, 1], a[:, 0]), 2 * np.pi)
    return (r[0], phi[0]) if single else (r, phi)


def nearest_direction(angles, xy) -> int:
    """Index of the direction whose angle is nearest (on the circle) to the point's angle."""
    ang = np.asarray(angles, dtype=np.float64).ravel()
    if ang.size == 0:
        raise ValueError("angles: expected at least one direction")
    _, phi = polar(np.asarray(xy, dtype=np.float64).reshape(2))
    d = np.abs(np.angle(np.exp(1j * (ang - phi))))
    return int(np.argmin(d))


def resample_path(waypoints, *, step: float = 0.02, closed: bool = False) -> np.ndarray:
    """Points along the polyline through ``waypoints`` at constant speed (equal arc length apart).

    Parameters
    ----------
    waypoints : (P, 2) array_like
        Disk points (clamped into the disk first); ``P >= 2``.
    step : float
        Arc length between consecutive points (disk radii); the last step is adjusted so that
        the path ends exactly at the last waypoint.
    closed : bool
        Return to the first waypoint.

    Returns
    -------
    xy : (N, 2) ndarray
        Starts at the first waypoint, ends at the last; consecutive points equally far apart
        along the path.
    """
    wp, _ = _xy(waypoints, "waypoints")
    if len(wp) < 2:
        raise ValueError(f"waypoints: expected at least 2 points, got {len(wp)}")
    if not step > 0:
        raise ValueError(f"step: expected a positive arc length, got {step}")
    wp = clamp_to_disk(wp)
    if closed:
        wp = np.vstack([wp, wp[:1]])
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total == 0:
        return wp[:1].copy()
    n = max(1, int(np.ceil(total / step - 1e-9)))
    t = np.linspace(0.0, total, n + 1)
    keep = np.concatenate([[True], seg > 0])  # drop repeated waypoints (zero-length segments)
    s, wp = s[keep], wp[keep]
    return np.stack([np.interp(t, s, wp[:, 0]), np.interp(t, s, wp[:, 1])], axis=1)


def faces_image(faces, xy, *, size) -> np.ndarray:
    """Every face at disk point ``xy``, side by side (the actor's, then each avatar's: paper figure 6).

    Parameters
    ----------
    faces : sequence of facedisk.model.Face
    xy : (2,) array_like
    size : (h, w)
        Each face's size.

    Returns
    -------
    image : (h, n * w + 4 * (n - 1), 3) uint8 ndarray
        RGB (napari's order).
    """
    from facedisk.model import side_by_side

    bgr = side_by_side([f.synthesize(np.asarray(xy, dtype=np.float64), size=tuple(size))[0] for f in faces],
                       background=0)
    return np.ascontiguousarray(bgr[..., ::-1])


class FaceCache:
    """A small LRU cache of synthesized faces keyed by the point rounded to ``decimals``.

    Parameters
    ----------
    render : callable
        ``render((x, y)) -> image``; called with the rounded point.
    maxsize : int
        Faces kept.
    decimals : int
        Rounding of the key (2: a 0.01 grid, a few pixels of the disk image).
    """

    def __init__(self, render, *, maxsize: int = 256, decimals: int = 2):
        if int(maxsize) < 1:
            raise ValueError(f"maxsize: expected a positive number of faces, got {maxsize}")
        self.render = render
        self.maxsize = int(maxsize)
        self.decimals = int(decimals)
        self._faces: OrderedDict[tuple[float, float], np.ndarray] = OrderedDict()
        self.hits = 0
        self.misses = 0

    def key(self, xy) -> tuple[float, float]:
        x, y = clamp_to_disk(np.asarray(xy, dtype=np.float64).reshape(2))
        k = (round(float(x), self.decimals), round(float(y), self.decimals))
        return (k[0] + 0.0, k[1] + 0.0)  # no -0.0 keys

    def __len__(self) -> int:
        return len(self._faces)

    def __contains__(self, xy) -> bool:
        return self.key(xy) in self._faces

    def get(self, xy) -> np.ndarray:
        """The face at ``xy`` (rendered at the rounded point on a miss)."""
        k = self.key(xy)
        img = self._faces.get(k)
        if img is not None:
            self._faces.move_to_end(k)
            self.hits += 1
            return img
        self.misses += 1
        img = np.asarray(self.render(np.array(k)))
        self._faces[k] = img
        if len(self._faces) > self.maxsize:
            self._faces.popitem(last=False)
        return img

    def clear(self) -> None:
        self._faces.clear()


# --------------------------------------------------------------------------- the disk image
_BG = (24, 24, 28)
_DISK = (44, 46, 54)
_RIM = (200, 200, 210)
_RAY = (120, 170, 230)
_TEXT = (255, 220, 120)


def thumbnail_centres(geometry: DiskGeometry, angles, *, thumb: int) -> np.ndarray:
    """Canvas ``(row, col)`` centres of the thumbnails, just outside the rim at each angle."""
    ang = np.asarray(angles, dtype=np.float64).ravel()
    rad = 1.0 + (22.0 + thumb / 2.0) / geometry.radius
    return geometry.to_canvas(np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1).reshape(-1, 2))


def thumbnail_at(geometry: DiskGeometry, angles, rc, *, thumb: int) -> int | None:
    """The direction whose thumbnail (:func:`thumbnail_centres`) is under canvas ``(row, col)``, or ``None``.

    Where thumbnails overlap, the one whose centre is nearest wins.
    """
    cen = thumbnail_centres(geometry, angles, thumb=thumb)
    d = np.abs(cen - np.asarray(rc, dtype=np.float64).reshape(1, 2)[:, -2:])
    inside = np.flatnonzero((d <= thumb / 2.0).all(axis=1))
    if inside.size == 0:
        return None
    return int(inside[np.argmin(np.linalg.norm(d[inside], axis=1))])


def emotion_overlay(bundle) -> tuple[list | None, list | None]:
    """What the disk image shows of a bundle's emotion labels: direction texts and sector wedges.

    Returns
    -------
    labels : list of K str or None
        ``"3 joy"`` for a labelled direction, ``"3"`` otherwise; ``None`` without labels.
    sectors : list of (start, width, name, (r, g, b)) or None
        Each sector (radians, counter-clockwise, y up) and its uint8 colour.
    """
    from facedisk.model import emotion_colour

    sectors = bundle.sectors()
    if not sectors:
        return None, None
    names = bundle.labels.names("direction", bundle.disk.n_directions)
    texts = [f"{i} {n}" if n else str(i) for i, n in enumerate(names)]
    return texts, [(s.start, s.width, s.name, tuple(int(round(255 * c)) for c in emotion_colour(s.name)))
                   for s in sectors]


def _draw_sectors(img, c: int, R: int, sectors, ss: int) -> None:
    """Wedges of the sectors' colours over the disk (a third of the colour), the names at 0.62 of the radius."""
    import cv2

    for start, width, name, colour in sectors:
        mix = tuple(int(round(0.35 * a + 0.65 * b)) for a, b in zip(colour, _DISK))
        a0, a1 = -np.degrees(start + width), -np.degrees(start)  # OpenCV: clockwise, y down
        cv2.ellipse(img, (c, c), (R, R), 0.0, a0, a1, mix, -1, cv2.LINE_AA)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for start, width, name, colour in sectors:
        mid = start + width / 2
        (tw, th), _ = cv2.getTextSize(name, font, 0.6 * ss, 2 * ss)
        org = (int(round(c + 0.62 * R * np.cos(mid) - tw / 2)), int(round(c - 0.62 * R * np.sin(mid) + th / 2)))
        light = tuple(int(round(0.45 * v + 0.55 * 255)) for v in colour)
        cv2.putText(img, name, org, font, 0.6 * ss, _BG, 5 * ss, cv2.LINE_AA)
        cv2.putText(img, name, org, font, 0.6 * ss, light, 2 * ss, cv2.LINE_AA)


def disk_image(angles, *, geometry: DiskGeometry | None = None, thumbnails=None, thumb: int = 64,
               labels=None, sectors=None) -> np.ndarray:
    """The disk background: the unit circle, a ray and a number per direction, optional thumbnails.

    Parameters
    ----------
    angles : (K,) array_like
        Directions' angles (radians, counter-clockwise from +x, y up).
    geometry : DiskGeometry, optional
        Default ``DiskGeometry(640, margin=thumb + 40)``.
    thumbnails : sequence of K (h, w, 3) uint8 RGB images, optional
        Each direction's extreme, drawn outside the rim at its angle (resized to ``thumb``).
    thumb : int
        Thumbnail side, pixels.
    labels : sequence of K str, optional
        Default ``"0" ... "K-1"`` (the report's numbering).
    sectors : sequence of (start, width, name, (r, g, b)), optional
        Emotion sectors drawn under the rays (:func:`emotion_overlay`).

    Returns
    -------
    image : (size, size, 3) uint8 RGB
    """
    import cv2

    ang = np.asarray(angles, dtype=np.float64).ravel()
    if not np.all(np.isfinite(ang)):
        raise ValueError("angles: expected finite angles")
    g = geometry or DiskGeometry(640, margin=thumb + 40)
    labels = [str(i) for i in range(len(ang))] if labels is None else [str(s) for s in labels]
    if len(labels) != len(ang):
        raise ValueError(f"labels: expected {len(ang)} labels, got {len(labels)}")
    if thumbnails is not None and len(thumbnails) != len(ang):
        raise ValueError(f"thumbnails: expected {len(ang)} images, got {len(thumbnails)}")
    ss = 2  # drawn at twice the size, then shrunk: smooth lines
    img = np.empty((g.size * ss, g.size * ss, 3), np.uint8)
    img[:] = _BG
    c = int(round(g.centre * ss + (ss - 1) / 2))
    R = int(round(g.radius * ss))
    _draw_disk(img, c, R, ang, sectors, ss)
    _draw_numbers(img, c, R, ang, labels, ss)
    out = cv2.resize(img, (g.size, g.size), interpolation=cv2.INTER_AREA)
    if thumbnails is not None:
        _paste_thumbnails(out, thumbnail_centres(g, ang, thumb=thumb), thumbnails, thumb)
    return out


def _draw_disk(img, c, R, ang, sectors, ss):
    """The disk of radius ``R`` about ``(c, c)`` (``ss`` pixels a pixel): sectors, rings, rim, one ray per angle."""
    import cv2

    cv2.circle(img, (c, c), R, _DISK, -1, cv2.LINE_AA)
    if sectors:
        _draw_sectors(img, c, R, sectors, ss)
    for frac in (0.25, 0.5, 0.75):
        cv2.circle(img, (c, c), int(round(R * frac)), (70, 72, 82), 1 * ss, cv2.LINE_AA)
    cv2.circle(img, (c, c), R, _RIM, 2 * ss, cv2.LINE_AA)
    for a in ang:
        end = (int(round(c + R * np.cos(a))), int(round(c - R * np.sin(a))))
        cv2.line(img, (c, c), end, _RAY, 1 * ss, cv2.LINE_AA)
        cv2.circle(img, end, 4 * ss, _RAY, -1, cv2.LINE_AA)
    cv2.circle(img, (c, c), 4 * ss, _RIM, -1, cv2.LINE_AA)


def _draw_numbers(img, c, R, ang, labels, ss):
    """Each ray's label just inside the rim, beside the ray's end, outlined in the background colour."""
    import cv2

    font = cv2.FONT_HERSHEY_SIMPLEX
    for a, text in zip(ang, labels):
        scale, th = 0.6 * ss, 1 * ss
        (tw, tht), _ = cv2.getTextSize(text, font, scale, th)
        rad = R - 16 * ss
        px, py = c + rad * np.cos(a + 0.05), c - rad * np.sin(a + 0.05)
        org = (int(round(px - tw / 2)), int(round(py + tht / 2)))
        cv2.putText(img, text, org, font, scale, _BG, th + 3 * ss, cv2.LINE_AA)
        cv2.putText(img, text, org, font, scale, _TEXT, th, cv2.LINE_AA)


def _paste_thumbnails(out, centres, thumbnails, thumb):
    """Each thumbnail (grey or RGB uint8) resized to ``thumb`` pixels and framed at its ``(row, col)`` centre,
    clipped to ``out``."""
    import cv2

    size = out.shape[0]
    for (r0, c0), t in zip(centres, thumbnails):
        t = np.asarray(t)
        if t.ndim == 2:
            t = np.repeat(t[..., None], 3, axis=2)
        if t.dtype != np.uint8 or t.ndim != 3 or t.shape[2] != 3:
            raise ValueError(f"thumbnails: expected (h, w, 3) uint8 images, got {t.dtype} {t.shape}")
        t = cv2.resize(t, (thumb, thumb), interpolation=cv2.INTER_AREA)
        top, left = int(round(r0 - thumb / 2)), int(round(c0 - thumb / 2))
        r_lo, c_lo = max(top, 0), max(left, 0)
        r_hi, c_hi = min(top + thumb, size), min(left + thumb, size)
        if r_hi > r_lo and c_hi > c_lo:
            out[r_lo:r_hi, c_lo:c_hi] = t[r_lo - top:r_hi - top, c_lo - left:c_hi - left]
            cv2.rectangle(out, (c_lo, r_lo), (c_hi - 1, r_hi - 1), _RAY, 1)

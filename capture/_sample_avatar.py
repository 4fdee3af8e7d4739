"""The demo avatar: a cartoon character drawn in code, driven by the sample actor's expression channels.

A stylised face (flat colours, OpenCV shapes: head, hair, ears, eyes with pupils, brows, nose, mouth
with teeth and tongue, blush and a few expression lines) on its own landmark scheme, ``toon43``
(43 points, :mod:`capture._schemes`; the neutral face is the package data file
``capture/data/sample_avatar_toon43.pts``). Its rig (:class:`AvatarRig`) has the channels of the
sample actor's (:data:`capture._sample_actor.EXPRESSIONS`), each a displacement field of the 43
points, exaggerated as a cartoon is; mixtures add, ``blink`` closes the upper lids.

So the demo stands in for the artist: the key sheet names the actor's key frames, the truth file
their activations, and :func:`write_a_database` draws the character making the same expressions, with
its landmarks (``ID.png`` + ``ID.pts``), which ``facedisk avatar add`` reads. Everything is generated:
no image, font or drawing comes from elsewhere (licence-clean).
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

import numpy as np

from ._landmark_io import read_pts, write_pts
from ._sample_actor import EXPRESSIONS, _catmull

__all__ = ["AVATAR_SCHEME", "AvatarRig", "SampleAvatar", "write_a_database"]

#: The avatar's landmark scheme (``capture.get_scheme(AVATAR_SCHEME)``).
AVATAR_SCHEME = "toon43"
#: Drawing size (pixels, square) of the avatar's neutral points.
CANVAS = 256
#: The neutral face's 43 points (package data, also the scheme's template).
NEUTRAL_PTS = Path(str(importlib.resources.files("facedisk.capture") / "data" / "sample_avatar_toon43.pts"))

# Point indices of the scheme (see capture._schemes._toon43).
_OUTLINE = np.arange(0, 16)
_BROW_L, _BROW_R = np.array([16, 17, 18]), np.array([21, 20, 19])  # outer, middle, inner
_EYE_L, _EYE_R = np.array([22, 23, 24, 25]), np.array([28, 27, 26, 29])  # outer, top, inner, bottom
_NOSE = np.array([31, 30, 32])
_LIPS = np.arange(33, 41)
_MOUTH_IN = (33, 41, 37, 42)  # left corner, inner upper, right corner, inner lower
#: The face is drawn shrunk about this point by this factor, leaving room for the dropped jaw.
_PLACE, _PLACE_SCALE = np.array([128.0, 112.0]), 0.82
#: Left point -> its mirror image (x -> 256 - x).
_MIRROR_PAIRS = ((16, 21), (17, 20), (18, 19), (22, 28), (23, 27), (24, 26), (25, 29), (31, 32), (33, 37),
                 (34, 36), (40, 38), (15, 1), (14, 2), (13, 3), (12, 4), (11, 5), (10, 6), (9, 7))


def _jaw(chin: float) -> dict:
    """The lower face dropping by ``chin`` pixels at the chin (the outline, the lower lip, the mouth's inside)."""
    return {8: (0, chin), 9: (0, 0.85 * chin), 10: (0, 0.55 * chin), 11: (0, 0.22 * chin),
            39: (0, 0.9 * chin), 40: (0, 0.8 * chin), 42: (0, chin), 33: (0, 0.3 * chin)}


def _add(*tables) -> dict:
    out: dict = {}
    for t in tables:
        for k, (dx, dy) in t.items():
            ox, oy = out.get(k, (0.0, 0.0))
            out[k] = (ox + dx, oy + dy)
    return out


def _tables() -> dict:
    """Per channel (but ``blink``), displacements (pixels) of the image-left and middle points."""
    brows = {16: (0, 0), 17: (0, 0), 18: (0, 0)}
    return {
        # a wide smile: corners up and out, teeth showing, cheeks pushing the lower lids up
        "joy": _add(brows, {33: (-12, -14), 34: (-4, -6), 35: (0, -3), 40: (-5, 2), 39: (0, 6), 41: (0, -3),
                            42: (0, 9), 25: (0, -7), 22: (0, -2), 12: (-3, -3), 17: (0, -3)}),
        # brows shot up, eyes wide, a round open mouth
        "surprise": _add({16: (0, -14), 17: (0, -22), 18: (0, -18), 23: (0, -9), 25: (0, 4)}, _jaw(30),
                         {33: (9, 0), 34: (3, -3), 35: (0, -3), 41: (0, -4)}),
        # brows up and drawn together, eyes wide, lips stretched sideways, mouth a little open
        "fear": _add({16: (0, -6), 17: (2, -13), 18: (7, -18), 23: (0, -10), 25: (0, 3)}, _jaw(12),
                     {33: (-14, 4), 34: (-6, 0), 41: (0, -2)}),
        # brows down and in, glaring lids, lips pressed, nostrils flared
        "anger": _add({16: (0, 3), 17: (3, 9), 18: (9, 16), 23: (0, 7), 25: (0, -4), 31: (-5, 0),
                       33: (5, 5), 34: (1, 3), 35: (0, 3), 40: (0, -3), 39: (0, -5), 41: (0, 2), 42: (0, -2)}),
        # upper lip raised (teeth bared), nose wrinkled up, brows lowered, lower lids up
        "disgust": _add({16: (0, 4), 17: (1, 6), 18: (4, 8), 25: (0, -6), 30: (0, -7), 31: (0, -8),
                         34: (0, -11), 35: (0, -9), 41: (0, -9), 33: (2, 2), 39: (0, -2), 42: (0, -1)}),
        # inner brows up, outer down, lids heavy, mouth corners down, chin up
        "sadness": _add({16: (0, 8), 17: (0, -2), 18: (4, -14), 23: (0, 5), 33: (3, 14), 34: (0, 4),
                         35: (0, 2), 39: (0, -3), 40: (0, 2), 8: (0, -4), 9: (0, -3)}),
        "jaw_open": _add(_jaw(34), {33: (3, 6)}),
    }


def _mirrored(table: dict, n: int) -> np.ndarray:
    d = np.zeros((n, 2))
    for k, v in table.items():
        d[k] = v
    for left, right in _MIRROR_PAIRS:
        if left in table:
            d[right] = (-table[left][0], table[left][1])
    return d


class AvatarRig:
    """The avatar's expression rig on the ``toon43`` points.

    Each channel of :data:`EXPRESSIONS` but ``blink`` is a displacement field (pixels of the
    :data:`CANVAS`-pixel neutral face), scaled by its activation in [0, 1]; mixtures add. ``blink``
    closes each upper lid onto the lower one by its fraction.

    Attributes
    ----------
    neutral : (43, 2) ndarray
        The neutral face.
    basis : (7, 43, 2) ndarray
        The displacement fields.
    """

    expressions = EXPRESSIONS

    def __init__(self):
        self.neutral = np.asarray(read_pts(NEUTRAL_PTS, n_points=43), np.float64)
        tables = _tables()
        self.basis = np.stack([_mirrored(tables[name], 43) for name in EXPRESSIONS[:-1]])

    def __call__(self, activations) -> np.ndarray:
        """The points ``(43, 2)`` of ``activations`` ((8,) in [0, 1], the order of :data:`EXPRESSIONS`)."""
        a = np.asarray(activations, np.float64)
        if a.shape != (len(EXPRESSIONS),) or not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
            raise ValueError(f"activations: expected {len(EXPRESSIONS)} values in [0, 1], got {a}")
        p = self.neutral + np.tensordot(a[:-1], self.basis, axes=1)
        for eye in (_EYE_L, _EYE_R):
            top, bottom = eye[1], eye[3]
            p[top] = p[top] + a[-1] * 0.96 * (p[bottom] - p[top])
        return p


# --------------------------------------------------------------------------- drawing
_SUB = 4  # sub-pixel bits of the cv2 drawing calls
_COL = {  # BGR, flat
    "back": (226, 214, 196), "skin": (118, 178, 246), "skin_dark": (84, 136, 214), "hair": (96, 52, 40),
    "line": (40, 34, 44), "white": (250, 250, 250), "iris": (120, 84, 30), "pupil": (20, 16, 18),
    "lips": (74, 74, 196), "mouth": (40, 24, 92), "teeth": (244, 244, 240), "tongue": (120, 120, 236),
    "blush": (128, 128, 246),
}


class SampleAvatar:
    """Draws the demo avatar.

    Parameters
    ----------
    size : int, optional
        Output image size (square), at least 64; the face is drawn for :data:`CANVAS` and scaled.
    """

    def __init__(self, *, size: int = CANVAS):
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 64:
            raise ValueError(f"size: expected an int >= 64, got {size!r}")
        import cv2

        self.size = int(size)
        self.rig = AvatarRig()
        self._cv2 = cv2

    def landmarks(self, activations) -> np.ndarray:
        """The 43 points ``(43, 2)`` of ``activations`` in the output image's pixels."""
        k = self.size / CANVAS
        return (_PLACE + _PLACE_SCALE * (self.rig(activations) - _PLACE)) * k

    def render(self, activations) -> tuple[np.ndarray, np.ndarray]:
        """Draw the avatar making ``activations`` ((8,) in [0, 1]).

        Returns
        -------
        image : (size, size, 3) uint8 ndarray
            BGR.
        landmarks : (43, 2) ndarray
            Where its points are in the image.
        """
        a = np.asarray(activations, np.float64)
        p = self.landmarks(a)
        img = np.empty((self.size, self.size, 3), np.uint8)
        img[:] = _COL["back"]
        k = self.size / CANVAS * _PLACE_SCALE
        self._head(img, p, k)
        self._lines(img, p, a, k)
        for eye in (_EYE_L, _EYE_R):
            self._eye(img, p[eye], k)
        for brow in (_BROW_L, _BROW_R):
            self._curve(img, p[brow], _COL["hair"], 7 * k)
        self._curve(img, p[_NOSE], _COL["skin_dark"], 3.5 * k)
        self._mouth(img, p, k)
        return img, p

    # ------------------------------------------------------------------ parts
    def _poly(self, img, pts, colour, *, closed=True, fill=True, width=0.0):
        cv2 = self._cv2
        q = np.round(np.asarray(pts) * (1 << _SUB)).astype(np.int32)[None]
        if fill:
            cv2.fillPoly(img, q, colour, cv2.LINE_AA, _SUB)
        if width > 0:
            cv2.polylines(img, q, closed, colour, max(1, int(round(width))), cv2.LINE_AA, _SUB)

    def _curve(self, img, pts, colour, width):
        self._poly(img, _catmull(pts, n=10), colour, closed=False, fill=False, width=width)

    def _blend(self, img, mask_pts, colour, alpha):
        """Blend a filled polygon into ``img`` with opacity ``alpha`` (the blush, expression lines)."""
        if alpha <= 0.01:
            return
        layer = img.copy()
        self._poly(layer, mask_pts, colour)
        self._cv2.addWeighted(layer, float(alpha), img, 1 - float(alpha), 0, dst=img)

    def _head(self, img, p, k):
        outline = _catmull(p[_OUTLINE], n=8, closed=True)
        cv2 = self._cv2
        for side, sign in ((12, -1), (4, 1)):  # ears, behind the head
            c = p[side] + (sign * 4 * k, 4 * k)
            cv2.ellipse(img, tuple(int(v) for v in np.round(c * (1 << _SUB))), (int(16 * k * 16), int(24 * k * 16)),
                        0, 0, 360, _COL["skin_dark"], -1, cv2.LINE_AA, _SUB)
        self._poly(img, outline, _COL["skin"], width=2.5 * k)
        self._poly(img, outline, _COL["line"], fill=False, width=2.5 * k)
        # hair: the crown down to a fringe above the brows (it follows the outline, not the brows)
        crown = p[[13, 14, 15, 0, 1, 2, 3]]
        fringe_y = 0.5 * (p[13, 1] + p[3, 1]) - 26 * k
        xs = np.linspace(p[3, 0], p[13, 0], 9)
        fringe = np.column_stack([xs, fringe_y + np.where(np.arange(9) % 2, 14 * k, 0.0)])
        self._poly(img, np.vstack([_catmull(crown, n=8), fringe]), _COL["hair"])
        for cheek in (p[25] + (-4 * k, 24 * k), p[29] + (4 * k, 24 * k)):  # blush
            t = np.linspace(0, 2 * np.pi, 24)
            self._blend(img, cheek + np.column_stack([15 * k * np.cos(t), 8 * k * np.sin(t)]), _COL["blush"], 0.45)

    def _eye(self, img, q, k):
        """White of the eye through outer, top, inner, bottom; iris and pupil clipped to it; the lash line."""
        cv2 = self._cv2
        shape = _catmull(q, n=10, closed=True)
        self._poly(img, shape, _COL["white"])
        mask = np.zeros(img.shape[:2], np.uint8)
        self._poly(mask, shape, 255)
        c = 0.5 * (q[0] + q[2])
        r = 0.26 * np.linalg.norm(q[2] - q[0])
        iris = img.copy()
        cv2.circle(iris, tuple(int(v) for v in np.round(c * (1 << _SUB))), int(r * 16), _COL["iris"], -1,
                   cv2.LINE_AA, _SUB)
        cv2.circle(iris, tuple(int(v) for v in np.round(c * (1 << _SUB))), int(0.5 * r * 16), _COL["pupil"], -1,
                   cv2.LINE_AA, _SUB)
        inside = mask > 127
        img[inside] = iris[inside]
        self._curve(img, q[[0, 1, 2]], _COL["line"], 3.5 * k)

    def _mouth(self, img, p, k):
        lips = _catmull(p[_LIPS], n=8, closed=True)
        self._poly(img, lips, _COL["lips"])
        opening = _catmull(p[list(_MOUTH_IN)], n=10, closed=True)
        gap = p[42, 1] - p[41, 1]
        if gap > 2.5 * k:
            cv2 = self._cv2
            self._poly(img, opening, _COL["mouth"])
            mask = np.zeros(img.shape[:2], np.uint8)
            self._poly(mask, opening, 255)
            parts = img.copy()
            top = p[41, 1]
            cv2.rectangle(parts, (0, int(top - 20 * k)), (img.shape[1], int(top + 7 * k)), _COL["teeth"], -1)
            tongue_c = p[42] - (0, 5 * k)
            cv2.ellipse(parts, (int(tongue_c[0]), int(tongue_c[1])), (int(16 * k), int(9 * k)), 0, 0, 360,
                        _COL["tongue"], -1, cv2.LINE_AA)
            inside = mask > 127
            img[inside] = parts[inside]
        self._poly(img, _catmull(p[[33, 41, 37]], n=10), _COL["line"], closed=False, fill=False, width=2.0 * k)

    def _lines(self, img, p, a, k):
        """Expression lines, as opaque as their channel: furrow (anger), nose (disgust), smile lines (joy)."""
        joy, anger, disgust = a[0], a[3], a[4]
        for sx in (-1, 1):  # the furrow between the brows
            x = 128 * k + sx * 6 * k
            y = 0.5 * (p[18, 1] + p[19, 1])
            self._blend(img, _band(np.array([[x, y - 8 * k], [x + sx * 2 * k, y + 8 * k]]), 1.6 * k),
                        _COL["skin_dark"], 0.9 * anger)
            self._blend(img, _band(p[30] + np.array([[sx * 4 * k, -26 * k], [sx * 10 * k, -20 * k]]), 1.6 * k),
                        _COL["skin_dark"], 0.9 * disgust)
            corner = p[33] if sx < 0 else p[37]
            arc = corner + np.array([[sx * 2 * k, -14 * k], [sx * 8 * k, -2 * k], [sx * 4 * k, 10 * k]])
            self._blend(img, _band(_catmull(arc, n=6), 1.6 * k), _COL["skin_dark"], 0.9 * joy)


def _band(line, half_width):
    """A polygon of half-width ``half_width`` around the polyline ``line`` (M, 2)."""
    d = np.gradient(np.asarray(line, np.float64), axis=0)
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return np.vstack([line + half_width * nrm, (line - half_width * nrm)[::-1]])


def write_a_database(directory, ids, activations, *, size: int = CANVAS) -> list[Path]:
    """Draw the avatar for each A-database entry: ``ID.png`` and ``ID.pts`` in ``directory``.

    Parameters
    ----------
    directory : str or Path
        Created if needed.
    ids : sequence of str
        The entries' ids (the key sheet's manifest).
    activations : (n, 8) array_like
        Each entry's expression activations (the truth of the actor's frame).
    size : int, optional
        Image size.

    Returns
    -------
    images : list of Path
    """
    import cv2

    A = np.asarray(activations, np.float64)
    if A.ndim != 2 or len(A) != len(ids):
        raise ValueError(f"activations: expected ({len(ids)}, {len(EXPRESSIONS)}), got shape {A.shape}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    avatar = SampleAvatar(size=size)
    written = []
    for i, a in zip(ids, A):
        img, pts = avatar.render(np.clip(a, 0, 1))
        path = out / f"{i}.png"
        if not cv2.imwrite(str(path), img):
            raise OSError(f"{path}: could not write the image")
        write_pts(out / f"{i}.pts", pts)
        written.append(path)
    return written

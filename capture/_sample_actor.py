"""The synthetic sample actor: a real photograph animated by a landmark-driven expression rig.

The base is scikit-image's ``astronaut`` photograph (Eileen Collins, NASA, public domain),
annotated once by hand with the 68 iBUG-300W points (``capture/data/astronaut_ibug68.pts``,
0-based (x, y) pixel coordinates). A one-time warp turns the photograph's broad smile into a
neutral, closed-mouth face (the *neutral canvas*); each frame then

1. moves the 68 points with the :class:`ExpressionRig` (FACS-like displacements in units of the
   inter-ocular distance, continuous intensities, any mixture),
2. applies the head pose as a similarity about the face centre,
3. warps the neutral canvas with a thin-plate spline through the moved points, a ring of head
   points that follow the pose only, and fixed anchors on the background and the suit,
4. paints the texture that geometry cannot give: the mouth cavity with teeth and tongue inside
   the inner-lip contour, the closing upper eyelids, and shaded wrinkles (forehead lines, brow
   furrow, crow's feet, nasolabial folds, nose wrinkles, chin),
5. adds a slow lighting drift, a slight optical blur and sensor noise.

:func:`render_sample_actor` renders a whole performance and writes ``sample_videos/``.
"""

from __future__ import annotations

import importlib.resources
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._landmark_io import read_pts, write_pts

__all__ = [
    "EXPRESSIONS",
    "ExpressionRig",
    "SampleActor",
    "sample_performance",
    "render_sample_actor",
]

#: Names of the rig's channels, in the order of the ``activations`` columns.
EXPRESSIONS = ("joy", "surprise", "fear", "anger", "disgust", "sadness", "jaw_open", "blink")

#: Output frame size (width = height) in pixels.
FRAME_SIZE = 320
#: Frames per second of the performance.
FPS = 25.0

#: The photo's 68 iBUG points, placed by hand (package data, also the ibug68 scheme's template).
BASE_PTS = Path(str(importlib.resources.files("facedisk.capture") / "data" / "astronaut_ibug68.pts"))

# Photo -> frame: c = (p - _CROP_ORIGIN) * _CROP_SCALE  (a 232 x 232 photo window).
_CROP_ORIGIN = np.array([108.0, -14.0])
_CROP_SCALE = FRAME_SIZE / 232.0
# Rows of smooth backdrop added above the photograph (the crop starts above its top edge).
_PAD = 48
# The neutral canvas is kept at twice the output resolution.
_HI = 2

# Mirror pairs of the iBUG 68 scheme (image-left index -> image-right index).
_MIRROR = np.arange(68)
for _a, _b in (
    [(k, 16 - k) for k in range(8)]
    + [(17 + k, 26 - k) for k in range(5)]
    + [(31, 35), (32, 34), (36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46)]
    + [(48, 54), (49, 53), (50, 52), (55, 59), (56, 58), (60, 64), (61, 63), (65, 67)]
):
    _MIRROR[_a], _MIRROR[_b] = _b, _a

# Head outline (hair, temples), photo coordinates: follows the head pose, not the expression.
_HEAD_RING = np.array(
    [
        (168, 126), (154, 112), (147, 90), (147, 65), (157, 44), (174, 27), (195, 16),
        (218, 9), (243, 8), (268, 14), (289, 29), (301, 50), (307, 75), (305, 100),
        (297, 122), (285, 140), (273, 151),
    ],
    dtype=float,
)
# Fixed points on the suit and the helmet ring, photo coordinates.
_BODY_ANCHORS = np.array(
    [(147, 151), (130, 162), (285, 181), (300, 198), (302, 172), (172, 208), (272, 208),
     (222, 232), (120, 200), (325, 205)],
    dtype=float,
)


# --------------------------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------------------------
def _face_frame(shape):
    """Origin-free face frame of a 68-point shape: (iod, ex, ey) with ex along the eye line."""
    el = shape[36:42].mean(0)
    er = shape[42:48].mean(0)
    d = er - el
    iod = float(np.hypot(*d))
    ex = d / iod
    ey = np.array([-ex[1], ex[0]])
    return iod, ex, ey


def _mirror_table(left):
    """Complete a {index: (dx, dy)} table on image-left and centre points by mirroring dx."""
    disp = np.zeros((68, 2))
    for k, (dx, dy) in left.items():
        disp[k] = (dx, dy)
        m = _MIRROR[k]
        if m != k:
            disp[m] = (-dx, dy)
    return disp


def _jaw_drop(chin, lower_lip):
    """Displacements of an opening jaw (dy > 0 is down), in units of the inter-ocular distance."""
    t = {}
    for k, w in zip(range(0, 9), (0.0, 0.0, 0.01, 0.04, 0.12, 0.30, 0.55, 0.82, 1.0)):
        t[k] = (0.03 * w if k < 8 else 0.0, chin * w)
    for k in range(2, 8):
        t[k] = (abs(t[k][0]) * 0.5, t[k][1])  # the cheeks draw in a little
    t.update(
        {
            48: (0.045, 0.10 * lower_lip),
            60: (0.04, 0.12 * lower_lip),
            59: (0.03, 0.62 * lower_lip),
            58: (0.01, 0.92 * lower_lip),
            57: (0.0, 1.0 * lower_lip),
            67: (0.02, 0.80 * lower_lip),
            66: (0.0, 0.88 * lower_lip),
            49: (0.02, 0.0),
            61: (0.01, 0.01),
        }
    )
    return t


def _add_jaw_drop(table, chin, lower_lip):
    """Add the displacements of an opening jaw (:func:`_jaw_drop`) to ``table``, in place."""
    for k, (dx, dy) in _jaw_drop(chin, lower_lip).items():
        table[k] = (table.get(k, (0, 0))[0] + dx, table.get(k, (0, 0))[1] + dy)


def _joy():
    """Joy: AU6 cheek raiser + AU12 lip corner puller (+ AU25 lips part)."""
    return {
        48: (-0.10, -0.10), 60: (-0.09, -0.085),
        49: (-0.06, -0.07), 50: (-0.025, -0.045), 51: (0.0, -0.04),
        61: (-0.035, -0.075), 62: (0.0, -0.075),
        59: (-0.075, -0.02), 58: (-0.03, 0.05), 57: (0.0, 0.06),
        67: (-0.05, 0.05), 66: (0.0, 0.07),
        40: (0.0, -0.07), 41: (0.0, -0.07), 36: (0.0, -0.02), 39: (0.0, -0.008),
        37: (0.0, 0.012), 38: (0.0, 0.01),
        17: (0.0, 0.025), 18: (0.0, 0.015), 19: (0.0, 0.008),
        31: (-0.02, -0.02), 32: (-0.01, -0.01),
        1: (-0.012, 0.0), 2: (-0.02, -0.01), 3: (-0.025, -0.02), 4: (-0.02, -0.015),
        5: (-0.01, 0.01), 6: (0.0, 0.02), 7: (0.0, 0.03), 8: (0.0, 0.035),
    }


def _surprise():
    """Surprise: AU1+2 brows raised and arched, AU5 upper lids up, AU26 jaw drop."""
    s = {
        17: (0.0, -0.15), 18: (0.0, -0.20), 19: (0.0, -0.23), 20: (0.0, -0.225),
        21: (0.0, -0.19),
        37: (0.0, -0.07), 38: (0.0, -0.07), 36: (0.0, -0.01), 39: (0.0, 0.0),
        40: (0.0, 0.018), 41: (0.0, 0.018),
    }
    _add_jaw_drop(s, 0.28, 0.34)
    s.update({48: (0.07, 0.07), 60: (0.07, 0.08), 49: (0.03, 0.0), 59: (0.05, 0.20)})
    return s


def _fear():
    """Fear: AU1+2+4 brows raised and drawn together (flat), AU5 lids, AU20 lip stretch, AU25/26."""
    f = {
        17: (0.0, -0.06), 18: (0.0, -0.09), 19: (0.01, -0.12), 20: (0.03, -0.15),
        21: (0.055, -0.165),
        37: (0.0, -0.085), 38: (0.0, -0.085), 36: (0.0, -0.01), 39: (0.0, -0.005),
        40: (0.0, -0.012), 41: (0.0, -0.012),
    }
    _add_jaw_drop(f, 0.18, 0.30)
    f.update({48: (-0.11, 0.075), 60: (-0.10, 0.08), 49: (-0.07, 0.035), 50: (-0.03, 0.015), 51: (0.0, 0.01),
              61: (-0.04, -0.02), 62: (0.0, -0.025), 59: (-0.09, 0.20), 58: (-0.04, 0.28), 67: (-0.06, 0.24)})
    for k in (4, 5, 6):
        f[k] = (f[k][0] - 0.02, f[k][1])
    f[31] = (-0.01, 0.0)
    return f


def _anger():
    """Anger: AU4 brows lowered and drawn together, AU5+7 glare, AU23/24 lips pressed, nostrils."""
    return {
        17: (0.0, 0.02), 18: (0.01, 0.05), 19: (0.03, 0.085), 20: (0.055, 0.115),
        21: (0.08, 0.12),
        37: (0.0, 0.02), 38: (0.01, 0.035), 39: (0.0, 0.0),
        40: (0.0, -0.03), 41: (0.0, -0.03), 36: (0.0, -0.005),
        27: (0.0, 0.03),
        31: (-0.035, -0.005), 32: (-0.01, 0.0),
        48: (0.03, 0.045), 60: (0.03, 0.04),
        49: (0.02, 0.04), 50: (0.0, 0.035), 51: (0.0, 0.035),
        61: (0.0, 0.005), 62: (0.0, 0.005),
        59: (0.02, -0.01), 58: (0.0, -0.05), 57: (0.0, -0.05),
        67: (0.0, -0.003), 66: (0.0, -0.003),
        7: (0.0, -0.02), 8: (0.0, -0.025),
    }


def _disgust():
    """Disgust: AU9 nose wrinkler + AU10 upper lip raiser + AU17, brows lowered."""
    return {
        17: (0.0, 0.02), 18: (0.0, 0.04), 19: (0.02, 0.06), 20: (0.04, 0.075),
        21: (0.055, 0.08),
        40: (0.0, -0.04), 41: (0.0, -0.04), 36: (0.0, -0.01), 37: (0.0, 0.02),
        38: (0.0, 0.025),
        27: (0.0, 0.02), 28: (0.0, 0.0), 29: (0.0, -0.025), 30: (0.0, -0.03),
        31: (-0.02, -0.075), 32: (-0.005, -0.06), 33: (0.0, -0.055),
        49: (-0.005, -0.095), 50: (0.0, -0.115), 51: (0.0, -0.10),
        61: (0.0, -0.085), 62: (0.0, -0.07),
        48: (0.01, -0.005), 60: (0.01, -0.02),
        59: (0.0, -0.02), 58: (0.0, -0.045), 57: (0.0, -0.045),
        67: (0.0, -0.02), 66: (0.0, -0.015),
        7: (0.0, -0.02), 8: (0.0, -0.025), 3: (-0.01, -0.02), 4: (-0.01, -0.02),
    }


def _sadness():
    """Sadness: AU1+4 inner brows raised and drawn together, AU15 corners down, AU17 chin up."""
    return {
        17: (0.0, 0.045), 18: (0.0, 0.02), 19: (0.01, -0.025), 20: (0.03, -0.075),
        21: (0.05, -0.12),
        37: (0.0, 0.035), 38: (0.0, 0.03), 39: (0.0, -0.01), 36: (0.0, 0.01),
        48: (0.025, 0.10), 60: (0.025, 0.09),
        49: (0.01, 0.03), 50: (0.0, 0.005), 51: (0.0, 0.0),
        59: (0.015, 0.04), 58: (0.0, -0.015), 57: (0.0, -0.03),
        61: (0.0, 0.012), 67: (0.0, -0.01), 66: (0.0, -0.025),
        7: (0.0, -0.02), 8: (0.0, -0.025), 6: (0.0, -0.01),
    }


def _expression_tables():
    """The rig: per-expression displacement fields (68, 2) in face-frame IOD units."""
    e = {"joy": _joy(), "surprise": _surprise(), "fear": _fear(), "anger": _anger(), "disgust": _disgust(),
         "sadness": _sadness(), "jaw_open": _jaw_drop(0.34, 0.42)}
    return {k: _mirror_table(v) for k, v in e.items()}


class ExpressionRig:
    """A landmark expression rig on the iBUG 68-point scheme.

    Each expression is a displacement field in a face frame (x along the eye line, y down,
    unit = inter-ocular distance of the neutral shape); an activation ``a`` in [0, 1] scales
    it, mixtures add. ``blink`` is not linear: it closes the upper lid onto the lower one by
    the fraction ``a``, whatever the other channels did to the eye.

    Parameters
    ----------
    neutral : (68, 2) array_like
        The neutral shape, (x, y) pixel coordinates.
    """

    expressions = EXPRESSIONS

    def __init__(self, neutral):
        neutral = np.asarray(neutral, dtype=float)
        if neutral.shape != (68, 2) or not np.all(np.isfinite(neutral)):
            raise ValueError(f"neutral: expected a finite (68, 2) array, got shape {neutral.shape}")
        self.neutral = neutral
        self.iod, self.ex, self.ey = _face_frame(neutral)
        tables = _expression_tables()
        basis = np.stack([tables[name] for name in EXPRESSIONS[:-1]])  # (7, 68, 2) face frame
        # to image axes, in pixels
        self.basis = self.iod * (basis[..., :1] * self.ex + basis[..., 1:] * self.ey)

    def _check(self, activations):
        a = np.asarray(activations, dtype=float)
        if a.shape != (len(EXPRESSIONS),):
            raise ValueError(
                f"activations: expected shape ({len(EXPRESSIONS)},), got {a.shape}"
            )
        if not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
            raise ValueError(f"activations: expected values in [0, 1], got {a}")
        return a

    def open_eyed(self, activations):
        """The shape without the blink channel: (68, 2) ndarray."""
        a = self._check(activations)
        return self.neutral + np.tensordot(a[:-1], self.basis, axes=1)

    def __call__(self, activations):
        """Shape for ``activations`` ((8,) array_like in [0, 1]): a (68, 2) ndarray."""
        a = self._check(activations)
        shape = self.neutral + np.tensordot(a[:-1], self.basis, axes=1)
        return _apply_blink(shape, a[-1])


def _apply_blink(shape, b):
    shape = shape.copy()
    if b > 0:
        for up, lo in ((37, 41), (38, 40), (43, 47), (44, 46)):
            pu, pl = shape[up].copy(), shape[lo].copy()
            shape[up] = pu + b * 0.93 * (pl - pu)
            shape[lo] = pl + b * 0.07 * (pu - pl)
    return shape


# --------------------------------------------------------------------------------------------
# thin-plate spline
# --------------------------------------------------------------------------------------------
def _tps_fit(src, dst, reg=1e-6):
    """Coefficients of the 2-D thin-plate spline mapping ``src`` (K, 2) onto ``dst`` (K, 2)."""
    k = len(src)
    d2 = ((src[:, None, :] - src[None, :, :]) ** 2).sum(-1)
    kmat = _tps_kernel(d2)
    kmat[np.diag_indices(k)] += reg
    p = np.hstack([np.ones((k, 1)), src])
    a = np.zeros((k + 3, k + 3))
    a[:k, :k] = kmat
    a[:k, k:] = p
    a[k:, :k] = p.T
    rhs = np.zeros((k + 3, 2))
    rhs[:k] = dst
    coef = np.linalg.solve(a, rhs)
    return src, coef


def _tps_kernel(d2):
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 0.5 * d2 * np.log(d2)
    u[d2 == 0] = 0.0
    return u


def _tps_eval(model, pts):
    src, coef = model
    k = len(src)
    out = np.empty((len(pts), 2))
    step = 20000
    for i in range(0, len(pts), step):
        q = pts[i : i + step]
        dx = q[:, :1] - src[None, :, 0]
        dy = q[:, 1:] - src[None, :, 1]
        out[i : i + step] = _tps_kernel(dx * dx + dy * dy) @ coef[:k] + coef[k] + q @ coef[k + 1 :]
    return out


# --------------------------------------------------------------------------------------------
# curves and masks
# --------------------------------------------------------------------------------------------
def _catmull(points, n=8, closed=False):
    """Catmull-Rom spline through ``points`` (M, 2), ``n`` samples per segment."""
    p = np.asarray(points, dtype=float)
    if closed:
        ext = np.vstack([p[-1], p, p[0], p[1]])
    else:
        ext = np.vstack([2 * p[0] - p[1], p, 2 * p[-1] - p[-2]])
    out = []
    t = np.linspace(0, 1, n, endpoint=False)[:, None]
    segs = len(p) if closed else len(p) - 1
    for i in range(segs):
        p0, p1, p2, p3 = ext[i], ext[i + 1], ext[i + 2], ext[i + 3]
        out.append(
            0.5
            * (
                2 * p1
                + (-p0 + p2) * t
                + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2
                + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3
            )
        )
    if not closed:
        out.append(p[-1:])
    return np.vstack(out)


_SUB = 4  # sub-pixel bits for cv2 drawing


def _fill_mask(shape_hw, polygon, blur=0.0):
    import cv2

    m = np.zeros(shape_hw, np.float32)
    pts = np.round((np.asarray(polygon) + 0.5) * (1 << _SUB) - 0.5).astype(np.int32)
    cv2.fillPoly(m, [pts], 1.0, lineType=cv2.LINE_AA, shift=_SUB)
    if blur > 0:
        m = cv2.GaussianBlur(m, (0, 0), blur)
    return m


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


# --------------------------------------------------------------------------------------------
# the actor
# --------------------------------------------------------------------------------------------
@dataclass
class _Lighting:
    gain: float = 1.0
    grad_x: float = 0.0
    grad_y: float = 0.0
    warmth: float = 0.0


def _check_pose(pose):
    """``pose`` as a (4,) float array, checked (rotation within 30 degrees, scale in [0.5, 2])."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose: expected 4 finite values, got {pose}")
    if not (-30 <= pose[0] <= 30 and 0.5 <= pose[1] <= 2.0):
        raise ValueError(f"pose: expected |rotation| <= 30 deg and scale in [0.5, 2], got {pose}")
    return pose


def _check_lighting(lighting):
    """``lighting`` (None for the neutral light) as a :class:`_Lighting`, checked."""
    lv = np.asarray(lighting if lighting is not None else (1, 0, 0, 0), dtype=float)
    if lv.shape != (4,) or not np.all(np.isfinite(lv)) or not 0.2 <= lv[0] <= 5:
        raise ValueError(f"lighting: expected (gain in [0.2, 5], grad_x, grad_y, warmth), got {lv}")
    return _Lighting(*lv)


class SampleActor:
    """Renders frames of the sample actor.

    Parameters
    ----------
    size : int, optional
        Output frame size in pixels (square), at least 128.

    Attributes
    ----------
    rig : ExpressionRig
        The rig, on the neutral shape in output-frame pixel coordinates.
    centre : (2,) ndarray
        The fixed point of the head pose (rotation and scale are about it).
    """

    def __init__(self, *, size=FRAME_SIZE):
        if not isinstance(size, (int, np.integer)) or size < 128:
            raise ValueError(f"size: expected an int >= 128, got {size!r}")
        import cv2
        from skimage.data import astronaut

        self.size = int(size)
        self._scale = _CROP_SCALE * self.size / FRAME_SIZE
        photo = np.ascontiguousarray(astronaut()[:, :, ::-1]).astype(np.float32)
        photo = _pad_top(photo)
        base = read_pts(BASE_PTS, n_points=68)
        self.base_photo = base
        base_c = self._to_canvas(base)
        neutral = _neutralise(base_c)
        self.rig = ExpressionRig(neutral)
        self.centre = neutral[[27, 28, 29, 30, 33, 51, 62]].mean(0) * 0.5 + neutral[
            36:48
        ].mean(0) * 0.5
        self.head_ring = self._to_canvas(_catmull(_HEAD_RING, n=3))
        s = self.size
        border = []
        for t in np.linspace(-0.02, 1.02, 11):
            v = t * (s - 1)
            border += [(v, -0.02 * s), (v, 1.02 * s), (-0.02 * s, v), (1.02 * s, v)]
        # a fixed outer ring keeps the background beyond it still
        outer = self.centre + 1.4 * (self._to_canvas(_HEAD_RING) - self.centre)
        outer = outer[np.all((outer > 0.03 * s) & (outer < 0.97 * s), axis=1)]
        self.anchors = np.vstack([np.array(border), self._to_canvas(_BODY_ANCHORS), outer])
        shifted = base + (0, _PAD)
        self.photo_teeth = _teeth_texture(photo, shifted)
        filled = _soften_folds(_close_photo_mouth(photo, shifted))
        self.neutral_canvas = self._build_neutral_canvas(filled, base_c, neutral)
        # the coarse grid on which the per-frame warp is evaluated
        self._grid_n = 96
        g = (np.arange(self._grid_n) + 0.5) * s / self._grid_n - 0.5
        gx, gy = np.meshgrid(g, g)
        self._grid = np.column_stack([gx.ravel(), gy.ravel()])
        yy, xx = np.mgrid[0:s, 0:s].astype(np.float32)
        self._xx, self._yy = xx, yy
        self._cv2 = cv2

    # ---- setup ------------------------------------------------------------------------------
    def _to_canvas(self, p):
        return (np.asarray(p, dtype=float) - _CROP_ORIGIN) * self._scale

    def _build_neutral_canvas(self, photo, base_c, neutral):
        """Resample the photo into the neutral canvas (twice the output resolution)."""
        import cv2

        s = self.size
        hi = s * _HI
        ctrl_src = np.vstack([neutral, self.head_ring, self.anchors])
        ctrl_dst = np.vstack([base_c, self.head_ring, self.anchors])
        u = (np.arange(hi) + 0.5) / _HI - 0.5
        ux, uy = np.meshgrid(u, u)
        with _one_blas_thread():
            c = _piecewise_affine(ctrl_src, ctrl_dst, np.column_stack([ux.ravel(), uy.ravel()]))
        p = c / self._scale + _CROP_ORIGIN + (0, _PAD)
        mx = p[:, 0].reshape(hi, hi).astype(np.float32)
        my = p[:, 1].reshape(hi, hi).astype(np.float32)
        return cv2.remap(
            photo, mx, my, interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT_101
        )

    # ---- geometry ---------------------------------------------------------------------------
    def pose_matrix(self, pose):
        """2x3 similarity of ``pose`` = (rotation_deg, scale, tx, ty) about :attr:`centre`."""
        rot, scale, tx, ty = (float(v) for v in pose)
        th = np.deg2rad(rot)
        r = scale * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        t = self.centre - r @ self.centre + np.array([tx, ty])
        return np.hstack([r, t[:, None]])

    def landmarks(self, activations, pose=(0.0, 1.0, 0.0, 0.0)):
        """Ground-truth landmarks of a frame: (68, 2) ndarray, output pixel coordinates."""
        a = self.rig(activations)
        m = self.pose_matrix(pose)
        return a @ m[:, :2].T + m[:, 2]

    # ---- rendering --------------------------------------------------------------------------
    def render(self, activations, pose=(0.0, 1.0, 0.0, 0.0), *, lighting=None, noise_seed=None):
        """Render one frame.

        Parameters
        ----------
        activations : (8,) array_like
            Intensities in [0, 1] of :data:`EXPRESSIONS`.
        pose : (4,) array_like, optional
            ``rotation_deg, scale, tx, ty`` of the head (similarity about :attr:`centre`).
        lighting : (4,) array_like, optional
            ``gain, grad_x, grad_y, warmth``; None for the neutral light (1, 0, 0, 0).
        noise_seed : int or sequence of int, optional
            Seed of the sensor noise; None renders without noise.

        Returns
        -------
        image : (size, size, 3) ndarray of uint8
            The frame, BGR.
        landmarks : (68, 2) ndarray of float64
            Where the 68 points are in the frame.
        """
        with _one_blas_thread():
            return self._render(activations, pose, lighting=lighting, noise_seed=noise_seed)

    def _render(self, activations, pose, *, lighting, noise_seed):
        a = self.rig._check(activations)
        pose = _check_pose(pose)
        light = _check_lighting(lighting)
        m = self.pose_matrix(pose)

        def posed(p):
            return p @ m[:, :2].T + m[:, 2]

        shape_open = self.rig.open_eyed(a)
        final_open = posed(shape_open)
        final = posed(_apply_blink(shape_open, a[-1]))
        img = self._warp(final_open, posed(self.head_ring))
        iod, ex, ey = _face_frame(final_open)
        img = self._wrinkles(img, a, final, iod, ex, ey)
        img = self._mouth(img, final, posed(self.rig.neutral), iod, ex, ey)
        img = self._eyelids(img, final_open, final, a[-1], iod, ex, ey)
        img = self._light(img, light)
        return self._camera(img, noise_seed), final

    def _warp(self, shape, ring):
        """The neutral canvas warped so that its face lies on ``shape`` (open-eyed) and its head outline on ``ring``:
        a thin-plate spline maps each output pixel back into the canvas (the anchors stay put)."""
        cv2 = self._cv2
        src = np.vstack([shape, ring, self.anchors])
        dst = np.vstack([self.rig.neutral, self.head_ring, self.anchors])
        model = _tps_fit(src, dst)
        s = self.size
        g = self._grid_n
        mp = _tps_eval(model, self._grid).reshape(g, g, 2).astype(np.float32)
        mp = cv2.resize(mp, (s, s), interpolation=cv2.INTER_CUBIC)
        mx = (mp[..., 0] + 0.5) * _HI - 0.5
        my = (mp[..., 1] + 0.5) * _HI - 0.5
        return cv2.remap(
            self.neutral_canvas, mx, my, interpolation=cv2.INTER_CUBIC,
            borderMode=cv2.BORDER_REFLECT_101,
        )

    def _camera(self, img, noise_seed):
        """The camera: a slight optical blur (it also keeps the mp4 small), sensor noise (none when ``noise_seed``
        is None) and 8-bit quantisation."""
        img = self._cv2.GaussianBlur(img, (0, 0), 0.5)
        if noise_seed is not None:
            rng = np.random.default_rng(noise_seed)
            sigma = 0.9 + 0.06 * np.sqrt(np.clip(img, 0, 255))
            img = img + sigma * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    # ---- texture layers ---------------------------------------------------------------------
    def _light(self, img, light):
        s = self.size
        u = (self._xx / (s - 1) - 0.5)
        v = (self._yy / (s - 1) - 0.5)
        f = light.gain * (1 + light.grad_x * u + light.grad_y * v)
        w = np.array([1 - light.warmth, 1.0, 1 + light.warmth], np.float32)
        return img * f[..., None] * w

    def _mouth(self, img, shape, neutral, iod, ex, ey):
        """Mouth interior inside the inner-lip contour: cavity, tongue, teeth.

        The upper teeth are fixed to the skull (their edge where the closed lips meet in the
        neutral face), the lower ones to the jaw (they follow the chin): raising the upper lip
        bares more of the upper teeth and the gum, opening the jaw shows the lower teeth.
        """
        inner = shape[60:68]
        gap = np.mean([(inner[7 - k] - inner[k]) @ ey for k in (1, 2, 3)])  # the opening: 67-61, 66-62, 65-63
        img = self._lip_seam(img, shape, iod, gap)
        if gap < 0.01 * iod:
            return img
        poly = _catmull(inner, n=10, closed=True)
        mask = _fill_mask(img.shape[:2], poly, blur=0.5)
        if mask.max() <= 0:
            return img
        x0, y0 = np.floor(poly.min(0)).astype(int) - 2
        x1, y1 = np.ceil(poly.max(0)).astype(int) + 3
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.size), min(y1, self.size)
        if x1 <= x0 or y1 <= y0:
            return img
        m = _mouth_coordinates(shape, neutral, self._xx[y0:y1, x0:x1], self._yy[y0:y1, x0:x1], ex, ey)
        layer = _cavity(m, gap, iod)
        layer = _lower_teeth(layer, m, self.photo_teeth, float((shape[8] - neutral[8]) @ ey), iod)
        layer = self._upper_teeth(layer, m, iod)
        layer = layer * _lip_shadow(m, iod)[..., None]
        mk = mask[y0:y1, x0:x1, None]
        img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - mk) + layer * mk
        return img

    def _lip_seam(self, img, shape, iod, gap):
        """The line between the lips: a soft dark seam, always there, fading as the lips part."""
        cv2 = self._cv2
        seam = np.zeros(img.shape[:2], np.float32)
        up = _catmull(np.vstack([shape[48], shape[61:64], shape[54]]), n=10)
        lo = _catmull(np.vstack([shape[54], shape[65:68], shape[48]]), n=10)[::-1]
        mid = 0.5 * (up + lo) if len(up) == len(lo) else up
        pts = np.round((mid + 0.5) * 16 - 0.5).astype(np.int32)
        wt = np.sin(np.linspace(0, np.pi, len(pts))) ** 0.5
        for i in range(len(pts) - 1):
            cv2.line(seam, tuple(pts[i]), tuple(pts[i + 1]), float(0.15 + 0.85 * wt[i]),
                     max(1, int(0.018 * iod)), cv2.LINE_AA, _SUB)
        seam = cv2.GaussianBlur(seam, (0, 0), 0.035 * iod)
        taper = np.clip(1.0 - gap / (0.05 * iod), 0, 1)
        return img * (1 - 0.32 * taper * seam[..., None] * np.float32([0.9, 0.95, 1.0]))

    def _upper_teeth(self, layer, m, iod):
        """The upper teeth from the photograph over ``layer``, their edge fixed below the neutral lip line,
        and the gum above them (a raised upper lip bares it)."""
        th = 0.15 * iod
        up_edge = m.seam_v + 0.06 * iod  # incisal display below the relaxed upper lip
        tv = 1 + (m.vn - up_edge) / th  # 0 at the gum, 1 at the incisal edge
        teeth = self.photo_teeth
        tu = np.clip((m.un * 0.5 + 0.5) * (teeth.shape[1] - 1), 0, teeth.shape[1] - 1)
        tvv = np.clip(tv * (teeth.shape[0] - 1), 0, teeth.shape[0] - 1)
        tex = self._cv2.remap(teeth, tu.astype(np.float32), tvv.astype(np.float32), self._cv2.INTER_LINEAR)
        edge = 1.0 - 0.04 * np.cos(m.un * 14)  # slightly scalloped incisal edge
        tmask = _smoothstep((edge - tv) / 0.1) * _smoothstep((0.95 - np.abs(m.un)) / 0.25)
        shade = (0.45 + 0.55 * (1 - np.clip(m.side_n, 0, 1) ** 2))[..., None]
        gum = (tv < 0.02)[..., None]
        tcol = np.where(gum, np.float32([105, 115, 185]) * shade, tex * shade)
        layer = layer * (1 - tmask[..., None]) + tcol * tmask[..., None]
        gmask = (_smoothstep((0.05 - tv) / 0.08) * _smoothstep((0.95 - np.abs(m.un)) / 0.25))
        return layer * (1 - gmask[..., None]) + (np.float32([100, 110, 178]) * shade) * gmask[..., None]

    def _eyelids(self, img, open_shape, shape, b, iod, ex, ey):
        """Paint the closing upper lids: skin from above the eye sliding down, lashes at the margin."""
        if b <= 0.02:
            return img
        cover = _smoothstep((b - 0.75) / 0.25)  # near closure the lid meets the lower lid
        soft = self._cv2.GaussianBlur(img, (0, 0), sigmaX=0.6, sigmaY=1.4)
        for idx_up, idx_lo in (([36, 37, 38, 39], [36, 41, 40, 39]),
                               ([45, 44, 43, 42], [45, 46, 47, 42])):
            self._eyelid(img, soft, _catmull(open_shape[idx_up], n=12), _catmull(shape[idx_up], n=12),
                         _catmull(open_shape[idx_lo], n=12), b, cover, iod, ey)
        return img

    def _eyelid(self, img, soft, uo, uc, lo, b, cover, iod, ey):
        """One upper lid painted into ``img`` (in place): its open (``uo``) and closing (``uc``) margins and the
        open lower lid ``lo`` as curves, ``b`` the blink, ``cover`` how far it meets the lower lid."""
        bottom = uc + cover * (np.maximum((lo - uc) @ ey, 0)[:, None] + 1.2) * ey
        top = uo - 0.035 * iod * ey
        reach = 0.08 * iod  # the skin above the lid that slides down with it
        topx, topy = _by_x(top)
        botx, boty = _by_x(bottom)
        poly = np.vstack([top - reach * ey, bottom[::-1]])
        x0, y0 = np.floor(poly.min(0)).astype(int) - 4
        x1, y1 = np.ceil(poly.max(0)).astype(int) + 5
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, self.size), min(y1, self.size)
        if x1 <= x0 or y1 <= y0:
            return
        xx = self._xx[y0:y1, x0:x1]
        yy = self._yy[y0:y1, x0:x1]
        ct = np.interp(xx, topx, topy)
        cb = np.interp(xx, botx, boty)
        frac = np.clip((yy - ct) / np.maximum(cb - ct, 1e-3), 0, 1)  # 0 at the top, 1 at the lid margin
        start = ct - reach
        lid = self._lid_skin(soft, xx, yy, start, cb, np.interp(xx, *_by_x(lo)), frac, reach, cover, iod)
        # lashes: a dark brown margin, a little below the lid edge
        edge = np.clip(np.minimum(xx - topx[0], topx[-1] - xx) / (0.08 * iod), 0.3, 1.0)
        lash = edge * np.exp(-(((yy - cb + 0.3) / (0.014 * iod + 0.5)) ** 2))
        lid = lid * (1 - 0.7 * lash[..., None]) + 0.7 * lash[..., None] * np.float32([35, 42, 58])
        inside = _smoothstep((yy - start) / (0.02 * iod)) * _smoothstep((cb + 1.0 - yy) / 1.0)
        xl, xr = topx[0], topx[-1]
        inside *= _smoothstep((xx - xl) / 1.5) * _smoothstep((xr - xx) / 1.5)
        mk = np.clip(inside * min(1.0, b * 2.0), 0, 1)[..., None]
        img[y0:y1, x0:x1] = img[y0:y1, x0:x1] * (1 - mk) + lid * mk

    def _lid_skin(self, soft, xx, yy, start, cb, lo_y, frac, reach, cover, iod):
        """The lid's skin at the pixels ``(xx, yy)``: the skin above the open lid (from ``start``) stretched
        down over the eye to the margin ``cb`` (seamless at the top, where it is the skin itself), blended as
        it closes toward the skin under the lower lid ``lo_y`` (so the lid matches both sides), shaded as a
        rounded lid over the eyeball: a little darker toward the margin, a faint fold."""
        cv2 = self._cv2
        sy = start + (yy - start) * reach / (cb - start)
        src = cv2.remap(soft, xx, sy.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        by = lo_y + 0.07 * iod + np.clip(lo_y - yy, 0, None) * 0.3
        below = cv2.remap(soft, xx, by.astype(np.float32), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        w = (cover * 0.55 * _smoothstep(frac))[..., None]
        src = src * (1 - w) + below * w
        shade = 0.99 - 0.07 * frac**2 - 0.035 * np.exp(-(((frac - 0.08) / 0.1) ** 2))
        return src * shade[..., None]

    def _wrinkles(self, img, a, shape, iod, ex, ey):
        """The expressions' creases (activations ``a``) shaded into ``img``: each crease drawn dark, with a
        highlight beside it, both blurred."""
        creases = _Creases(img.shape[:2], shape, iod, ex, ey, self._cv2)
        for draw in _CREASES:
            draw(creases, *a[:6])
        return creases.shade(img)

def _by_x(curve):
    """A curve's ``(x, y)`` coordinates ordered by x (to interpolate y at any x)."""
    order = np.argsort(curve[:, 0])
    return curve[order, 0], curve[order, 1]

class _Creases:
    """Where the sample actor's creases are drawn: a dark and a light (highlight) layer of the frame, in
    the face's frame ``shape`` (68 points), ``iod`` and its axes ``ex``, ``ey``."""

    def __init__(self, size, shape, iod, ex, ey, cv2):
        self.dark = np.zeros(size, np.float32)
        self.light = np.zeros(size, np.float32)
        self.shape, self.iod, self.ex, self.ey, self.cv2 = shape, iod, ex, ey, cv2

    def at(self, k, dx=0.0, dy=0.0):
        """Point ``k`` (or the mean of the points ``k``) moved by ``(dx, dy)`` eye distances along the face."""
        base = self.shape[k] if np.ndim(k) == 0 else np.mean(self.shape[list(k)], 0)
        return base + self.iod * (dx * self.ex + dy * self.ey)

    def line(self, points, w, width=0.02, hl=0.5, hl_off=0.025, n=6):
        """Draw a crease along ``points`` with strength ``w`` (scalar or per-point)."""
        if np.all(np.asarray(w) <= 0.01):
            return
        cv2, iod = self.cv2, self.iod
        c = _catmull(np.asarray(points), n=n)
        ww = np.interp(np.linspace(0, 1, len(c)), np.linspace(0, 1, len(points)),
                       np.broadcast_to(np.asarray(w, float), (len(points),)))
        th = max(1, int(round(width * iod)))
        # tangent normal for the highlight offset (below / outside the crease)
        tang = np.gradient(c, axis=0)
        nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-6)
        nrm *= np.sign((nrm @ self.ey).sum() + 1e-9)
        for i in range(len(c) - 1):
            wi = 0.5 * (ww[i] + ww[i + 1])
            if wi <= 0.01:
                continue
            p = np.round((c[i : i + 2] + 0.5) * 16 - 0.5).astype(np.int32)
            cv2.line(self.dark, tuple(p[0]), tuple(p[1]), float(wi), th, cv2.LINE_AA, _SUB)
            q = c[i : i + 2] + hl_off * iod * nrm[i : i + 2]
            q = np.round((q + 0.5) * 16 - 0.5).astype(np.int32)
            cv2.line(self.light, tuple(q[0]), tuple(q[1]), float(wi * hl), th + 1, cv2.LINE_AA, _SUB)

    def shade(self, img):
        """``img`` with the creases drawn: darker, slightly reddish-brown, their highlights lighter."""
        if self.dark.max() <= 0:
            return img
        cv2 = self.cv2
        sig = max(0.8, 0.018 * self.iod)
        dark = cv2.GaussianBlur(self.dark, (0, 0), sig)
        light = cv2.GaussianBlur(self.light, (0, 0), sig * 1.6)
        k_dark = np.float32([0.36, 0.38, 0.29])
        return img * ((1 - dark[..., None] * k_dark) * (1 + 0.10 * light[..., None]))


def _forehead_lines(c, joy, sur, fear, ang, dis, sad):
    """Forehead lines above the brows, following them (surprise); central for fear and sadness."""
    shape, iod, ex, ey = c.shape, c.iod, c.ex, c.ey
    brow = np.vstack([shape[17:22], 0.5 * (shape[21] + shape[22]), shape[22:27]])
    cx = ((brow - c.at((21, 22))) @ ex) / iod
    central = np.exp(-((cx / 0.42) ** 2))
    w_f = np.clip(sur * 1.0 + (fear * 0.85 + sad * 0.8) * central + 0.15 * sur * central, 0, 1.2)
    lat = np.exp(-((cx / 0.62) ** 6))  # lines fade out toward the temples
    for k, off in enumerate((0.075, 0.15, 0.225)):
        pts = brow - off * iod * ey + 0.01 * np.sin(cx * (3 + k))[:, None] * iod * ey
        c.line(pts[1:-1], (w_f * lat)[1:-1] * (1.0 - 0.15 * k), width=0.018, hl=0.6, hl_off=0.022)


def _brow_furrow(c, joy, sur, fear, ang, dis, sad):
    """Vertical lines between the brows: anger, and some disgust, fear and sadness."""
    shape, iod, ex, ey = c.shape, c.iod, c.ex, c.ey
    w_b = np.clip(ang * 1.0 + dis * 0.55 + fear * 0.45 + sad * 0.45, 0, 1)
    for side in (0.38, 0.62):
        top = shape[21] + side * (shape[22] - shape[21])
        pts = [top + iod * (0.02 * (side - 0.5) * ex - 0.09 * ey),
               top + iod * (-0.0 * ex + 0.0 * ey),
               top + iod * (-0.04 * (side - 0.5) * ex + 0.07 * ey)]
        c.line(pts, [0.3 * w_b, w_b, 0.5 * w_b], width=0.02, hl=0.5, hl_off=0.02)


def _nasal_root(c, joy, sur, fear, ang, dis, sad):
    """The procerus line across the nasal root: anger, disgust."""
    w_p = np.clip(ang * 0.55 + dis * 0.8, 0, 1)
    c.line([c.at(27, -0.08, 0.03), c.at(27, 0.0, 0.015), c.at(27, 0.08, 0.03)], w_p, width=0.016, hl=0.5)


def _nose_wrinkles(c, joy, sur, fear, ang, dis, sad):
    """Wrinkles on the sides of the nose: disgust."""
    for side in (-1, 1):
        for k, off in enumerate((0.0, 0.05)):
            pts = [c.at(28, side * 0.04, 0.02 + off), c.at(28, side * 0.09, 0.035 + off),
                   c.at(28, side * 0.14, 0.07 + off)]
            c.line(pts, dis * (0.9 - 0.3 * k), width=0.016, hl=0.5)


def _crows_feet(c, joy, sur, fear, ang, dis, sad):
    """Crow's feet at the outer eye corners: joy (and the cheek push of disgust)."""
    shape, iod, ex, ey = c.shape, c.iod, c.ex, c.ey
    w_c = np.clip(joy * 1.0 + dis * 0.3, 0, 1)
    for corner, sgn in ((36, -1), (45, 1)):
        for ang_deg, ln in ((-28, 0.12), (0, 0.15), (25, 0.12), (48, 0.09)):
            th_ = np.deg2rad(ang_deg)
            d = np.cos(th_) * sgn * ex + np.sin(th_) * ey
            start = shape[corner] + iod * 0.05 * sgn * ex
            pts = [start, start + d * ln * 0.5 * iod + 0.01 * iod * ey, start + d * ln * iod + 0.02 * iod * ey]
            c.line(pts, [0.3 * w_c, 1.2 * w_c, 0.4 * w_c], width=0.016, hl=0.4)


def _infraorbital(c, joy, sur, fear, ang, dis, sad):
    """The infraorbital furrow under each eye: joy."""
    for lid in ((41, 40), (46, 47)):
        pts = [c.at(lid[0], 0.0, 0.07), c.at(lid, 0.0, 0.085), c.at(lid[1], 0.02 * 0, 0.08)]
        c.line(pts, [0.4 * joy, 0.8 * joy, 0.4 * joy], width=0.02, hl=0.6)


def _nasolabial(c, joy, sur, fear, ang, dis, sad):
    """The nasolabial folds: joy, disgust, a little in anger, sadness and fear."""
    w_n = np.clip(joy * 1.0 + dis * 1.0 + ang * 0.25 + sad * 0.3 + fear * 0.2, 0, 1.3)
    for ala, corner, sgn in ((31, 48, -1), (35, 54, 1)):
        pts = [c.at(ala, sgn * 0.045, -0.04), c.at(ala, sgn * 0.09, 0.04),
               c.at(corner, sgn * 0.075, -0.05), c.at(corner, sgn * 0.06, 0.07)]
        c.line(pts, [0.4 * w_n, w_n, 0.8 * w_n, 0.1 * w_n], width=0.035, hl=0.7, hl_off=0.04 * sgn * 0 + 0.035)


def _mentolabial(c, joy, sur, fear, ang, dis, sad):
    """The mentolabial sulcus above the chin boss: sadness, disgust, anger."""
    w_m = np.clip(sad * 0.8 + dis * 0.45 + ang * 0.4, 0, 1)
    c.line([c.at(58, 0.0, 0.07), c.at(57, 0.0, 0.085), c.at(56, 0.0, 0.07)], w_m, width=0.03, hl=0.6)


#: The creases, in the order they are drawn.
_CREASES = (_forehead_lines, _brow_furrow, _nasal_root, _nose_wrinkles, _crows_feet, _infraorbital, _nasolabial,
            _mentolabial)

def _mouth_coordinates(shape, neutral, xx, yy, ex, ey):
    """The mouth's coordinates at the pixels ``(xx, yy)``: ``uu`` along the corners (-1 .. 1), ``vv`` down
    from their middle, the inner lips' heights ``up_v``, ``lo_v`` there and ``depth`` between them (0 top,
    1 bottom); the same in the neutral mouth (the teeth do not stretch with the lips): ``un``, ``vn``, the
    neutral lip line ``seam_v`` and ``side_n`` (``|un|``, clipped at 1.5)."""
    from types import SimpleNamespace

    c_l, c_r = shape[60], shape[64]
    width = float(np.hypot(*(c_r - c_l)))
    mc = 0.5 * (c_l + c_r)
    dxy = np.stack([xx - mc[0], yy - mc[1]], -1)
    uu = (dxy @ ex) / (0.5 * width)  # -1 .. 1 corner to corner
    vv = dxy @ ey
    up_c = _catmull(np.vstack([c_l, shape[61:64], c_r]), n=16)
    lo_c = _catmull(np.vstack([c_l, shape[67:64:-1], c_r]), n=16)
    up_v = np.interp(uu, ((up_c - mc) @ ex) / (0.5 * width), (up_c - mc) @ ey)
    lo_v = np.interp(uu, ((lo_c - mc) @ ex) / (0.5 * width), (lo_c - mc) @ ey)
    depth = np.clip((vv - up_v) / np.maximum(lo_v - up_v, 1e-3), 0, 1)
    n_l, n_r = neutral[60], neutral[64]
    wn = float(np.hypot(*(n_r - n_l)))
    mn = 0.5 * (n_l + n_r)
    dn = np.stack([xx - mn[0], yy - mn[1]], -1)
    un = (dn @ ex) / (0.5 * wn)
    seam_c = _catmull(neutral[60:65], n=16)
    seam_v = np.interp(un, ((seam_c - mn) @ ex) / (0.5 * wn), (seam_c - mn) @ ey)
    return SimpleNamespace(uu=uu, vv=vv, up_v=up_v, lo_v=lo_v, depth=depth, un=un, vn=dn @ ey, seam_v=seam_v,
                           side_n=np.clip(np.abs(un), 0, 1.5))


def _cavity(m, gap, iod):
    """The mouth's cavity (:func:`_mouth_coordinates` ``m``): dark red-brown, darkest at the back (centre),
    lighter near the lips, with the tongue a rounded pinkish mound at the bottom as the mouth opens."""
    open_ = np.clip(gap / (0.35 * iod), 0, 1)
    side = np.clip(np.abs(m.uu), 0, 1)
    cav = np.float32([38, 36, 84]) * (0.5 + 0.5 * side[..., None] ** 2)
    tongue = np.clip(1 - ((m.uu / 0.62) ** 2 + ((m.depth - 1.05) / 0.45) ** 2), 0, 1)
    tongue = _smoothstep(tongue * 3) * np.clip((open_ - 0.2) * 2.5, 0, 1)
    tcol = np.float32([70, 78, 150]) * (0.55 + 0.45 * m.depth[..., None])
    return cav * (1 - tongue[..., None]) + tcol * tongue[..., None]


def _lower_teeth(layer, m, photo_teeth, chin_drop, iod):
    """The lower teeth over ``layer``: they follow the chin (``chin_drop``, pixels down from the neutral),
    just behind the upper ones when the mouth is closed."""
    tooth = photo_teeth.reshape(-1, 3).mean(0)
    lo_edge = m.seam_v + 0.02 * iod + chin_drop * 0.9 + 0.008 * iod * np.cos(m.un * 12)
    lv = (m.vn - lo_edge) / (0.12 * iod)  # 0 at their edge, 1 toward the gum
    lmask = _smoothstep(lv / 0.08) * _smoothstep((0.72 - np.abs(m.un)) / 0.3)
    gaps = 1 - 0.10 * np.exp(-((np.sin(m.un * 16.0) / 0.22) ** 2))
    lcol = tooth * np.float32([0.92, 0.96, 1.0]) * (0.55 + 0.35 * (1 - np.clip(m.side_n, 0, 1) ** 2))[..., None]
    lcol = lcol * gaps[..., None] * (1.0 - 0.2 * np.clip(lv, 0, 1))[..., None]
    return layer * (1 - lmask[..., None]) + lcol * lmask[..., None]


def _lip_shadow(m, iod):
    """The lips' shadow onto the inside of the mouth, a factor per pixel."""
    return 1 - 0.25 * np.exp(-np.clip(m.vv - m.up_v, 0, None) / (0.025 * iod)) - 0.25 * np.exp(
        -np.clip(m.lo_v - m.vv, 0, None) / (0.03 * iod))


def _piecewise_affine(src, dst, pts):
    """Piecewise-affine map of ``pts`` (P, 2), triangles of ``dst``'s Delaunay carried to ``src``.

    The triangulation is made on ``dst`` (the photograph, where the lips are apart), so the
    triangles between the inner lips collapse in ``src`` and the teeth drop out exactly.
    """
    from matplotlib.tri import Triangulation
    from scipy.spatial import Delaunay

    tri = Delaunay(dst).simplices
    # orient all triangles counter-clockwise in src; drop those that collapse or flip
    a, b, c = src[tri[:, 0]], src[tri[:, 1]], src[tri[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ad, bd, cd = dst[tri[:, 0]], dst[tri[:, 1]], dst[tri[:, 2]]
    area_d = (bd[:, 0] - ad[:, 0]) * (cd[:, 1] - ad[:, 1]) - (bd[:, 1] - ad[:, 1]) * (
        cd[:, 0] - ad[:, 0]
    )
    keep = area * np.sign(area_d) > 1e-6
    tri = tri[keep]
    finder = Triangulation(src[:, 0], src[:, 1], tri).get_trifinder()
    idx = finder(pts[:, 0], pts[:, 1])
    if np.any(idx < 0):  # outside every triangle (never inside the frame): nearest centroid
        cen = src[tri].mean(1)
        bad = np.nonzero(idx < 0)[0]
        d = ((pts[bad, None, :] - cen[None]) ** 2).sum(-1)
        idx[bad] = np.argmin(d, axis=1)
    t = tri[idx]
    a, b, c = src[t[:, 0]], src[t[:, 1]], src[t[:, 2]]
    v0, v1, v2 = b - a, c - a, pts - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    l1 = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / den
    l0 = 1 - l1 - l2
    return l0[:, None] * dst[t[:, 0]] + l1[:, None] * dst[t[:, 1]] + l2[:, None] * dst[t[:, 2]]


def _pad_top(photo):
    """Add :data:`_PAD` rows of smooth backdrop (the top row, blurred) above the photograph."""
    import cv2

    top = cv2.GaussianBlur(photo[:6], (0, 0), sigmaX=10, sigmaY=1).mean(0, keepdims=True)
    pad = np.repeat(top, _PAD, axis=0)
    out = np.vstack([pad, photo])
    # blend the seam
    k = 8
    w = np.linspace(0, 1, k)[:, None, None].astype(np.float32)
    out[_PAD : _PAD + k] = pad[:k] * (1 - w) + photo[:k] * w
    return out


# Nasolabial folds of the photograph's smile, photo coordinates (softened for the neutral).
_FOLDS = [
    np.array([(206, 124), (200, 131), (197, 138), (197.5, 145), (200, 151)], float),
    np.array([(243, 123), (249.5, 130), (252.5, 137), (252.5, 144), (250, 151)], float),
]


def _soften_folds(photo):
    import cv2

    m = np.zeros(photo.shape[:2], np.float32)
    for f in _FOLDS:
        c = _catmull(f + (0, _PAD), n=8)
        pts = np.round((c + 0.5) * 16 - 0.5).astype(np.int32)
        cv2.polylines(m, [pts], False, 1.0, thickness=5, lineType=cv2.LINE_AA, shift=_SUB)
    m = cv2.GaussianBlur(m, (0, 0), 2.0)[..., None]
    blurred = cv2.GaussianBlur(photo, (0, 0), 4.0)
    # keep the local mean brightness: lift the fold to the surrounding level
    return photo * (1 - 0.8 * m) + blurred * 0.8 * m


_BLAS = None


def _one_blas_thread():
    """Context limiting BLAS to one thread (the per-frame systems are small)."""
    global _BLAS
    from threadpoolctl import ThreadpoolController

    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


def _neutralise(base):
    """The neutral, closed-mouth shape from the smiling photograph's landmarks."""
    iod, ex, ey = _face_frame(base)
    d = np.zeros((68, 2))
    gaps = {}
    for u, l in ((61, 67), (62, 66), (63, 65)):
        gaps[u] = gaps[l] = (base[l] - base[u]) @ ey
    for u in (61, 62, 63):
        d[u] += 0.32 * gaps[u] * ey
    for l in (65, 66, 67):
        d[l] -= (0.68 * gaps[l] - 0.012 * iod) * ey
    g = gaps[62]
    for k, f in ((56, 0.62), (57, 0.64), (58, 0.62), (55, 0.42), (59, 0.42)):
        d[k] -= f * g * ey
    for k, f in ((8, 0.45), (7, 0.4), (9, 0.4), (6, 0.3), (10, 0.3), (5, 0.18), (11, 0.18),
                 (4, 0.07), (12, 0.07)):
        d[k] -= f * g * ey
    for k in (49, 50, 51, 52, 53):
        d[k] += 0.012 * iod * ey
    # the smile's corners: in and down
    for k, sgn in ((48, 1), (60, 1), (54, -1), (64, -1)):
        d[k] += iod * (0.055 * sgn * ex + 0.07 * ey)
    for k, sgn in ((49, 1), (59, 1), (53, -1), (55, -1)):
        d[k] += iod * (0.03 * sgn * ex + 0.03 * ey)
    # relax the smile's raised lower lids a little
    for k in (40, 41, 46, 47):
        d[k] += 0.012 * iod * ey
    return base + d


def _teeth_texture(photo, base):
    """The photograph's upper teeth unrolled to a (rows, cols, 3) strip (lip line at the top)."""
    import cv2

    _, ex, _ = _face_frame(base)
    up = _catmull(np.vstack([base[60], base[61:64], base[64]]), n=20)
    lo = _catmull(np.vstack([base[60], base[67:64:-1], base[64]]), n=20)
    cols, rows = 96, 20
    t = np.linspace(0.0, 1.0, cols)
    # parametrise both curves by arc position along the mouth axis
    mc = 0.5 * (base[60] + base[64])
    w = float(np.hypot(*(base[64] - base[60])))
    uu = ((up - mc) @ ex) / (0.5 * w) * 0.5 + 0.5
    ul = ((lo - mc) @ ex) / (0.5 * w) * 0.5 + 0.5
    upv = np.column_stack([np.interp(t, uu, up[:, 0]), np.interp(t, uu, up[:, 1])])
    lov = np.column_stack([np.interp(t, ul, lo[:, 0]), np.interp(t, ul, lo[:, 1])])
    # the teeth show between the lips; keep the middle of the gap (no lip pixels)
    s = np.linspace(0.24, 0.93, rows)[:, None, None]
    grid = upv[None] + s * (lov - upv)[None]
    # toward the corners the gap closes: pull samples toward the middle of the mouth
    grid[..., 0] = mc[0] + (grid[..., 0] - mc[0]) * 0.82
    tex = cv2.remap(photo, grid[..., 0].astype(np.float32), grid[..., 1].astype(np.float32),
                    cv2.INTER_LINEAR)
    return tex.astype(np.float32)


def _close_photo_mouth(photo, base):
    """The photograph with the teeth and the dark mouth corners inpainted from the lips."""
    import cv2

    up = _catmull(np.vstack([base[48], base[60:65], base[54]]), n=12)
    lo = _catmull(np.vstack([base[54], base[64], base[65:68], base[60], base[48]]), n=12)
    mask = _fill_mask(photo.shape[:2], np.vstack([up, lo]), blur=0.0)
    mask = cv2.dilate((mask > 0.3).astype(np.uint8), np.ones((3, 3), np.uint8))
    img8 = np.clip(photo + 0.5, 0, 255).astype(np.uint8)
    filled = cv2.inpaint(img8, mask, 4, cv2.INPAINT_TELEA).astype(np.float32)
    m = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 0.8)[..., None]
    m = np.maximum(m, mask[..., None].astype(np.float32))
    return photo * (1 - m) + filled * m


# --------------------------------------------------------------------------------------------
# the performance
# --------------------------------------------------------------------------------------------
def _events(rng):
    """The list of target activation vectors (one per event), in a shuffled order."""
    n = len(EXPRESSIONS)
    ev = []
    for i, name in enumerate(EXPRESSIONS[:7]):
        for level in (0.3, 0.6, 1.0) + ((0.8,) if name != "jaw_open" else ()):
            v = np.zeros(n)
            v[i] = np.clip(level + rng.uniform(-0.06, 0.0), 0, 1)
            ev.append(v)
    # held eye closure (sleepy, long blink)
    for level in (0.5, 1.0):
        v = np.zeros(n)
        v[7] = level
        ev.append(v)
    pairs = [("joy", "surprise"), ("fear", "surprise"), ("anger", "disgust"),
             ("sadness", "fear"), ("joy", "jaw_open"), ("disgust", "jaw_open"),
             ("sadness", "anger"), ("surprise", "jaw_open"), ("anger", "jaw_open"),
             ("joy", "sadness"), ("disgust", "sadness"), ("fear", "jaw_open"),
             ("joy", "disgust"), ("anger", "fear")]
    for a_, b_ in pairs:
        v = np.zeros(n)
        v[EXPRESSIONS.index(a_)] = rng.uniform(0.5, 1.0)
        v[EXPRESSIONS.index(b_)] = rng.uniform(0.4, 0.9)
        ev.append(v)
    order = rng.permutation(len(ev))
    return [ev[i] for i in order]


def sample_performance(n_frames=3000, *, seed=0):
    """The scripted performance: per-frame activations, pose and lighting.

    Neutral first, then every expression at several intensities with eased transitions,
    mixtures of two, spontaneous blinks, small head motion and a slow lighting drift.

    Parameters
    ----------
    n_frames : int
        Number of frames, >= 1.
    seed : int
        Seed of the numpy Generator; the same seed gives the same performance.

    Returns
    -------
    activations : (n_frames, 8) ndarray of float32
    pose : (n_frames, 4) ndarray of float32
        ``rotation_deg, scale, tx, ty``.
    lighting : (n_frames, 4) ndarray of float32
        ``gain, grad_x, grad_y, warmth``.
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ValueError(f"n_frames: expected an int >= 1, got {n_frames!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames, dtype=float)
    act = _eased(_keyframes(rng, n_frames), t)
    act[:, 7] = np.maximum(act[:, 7], _blinks(rng, n_frames))
    ramp = _smoothstep(t / 120.0)  # still at the start
    rot = np.clip(ramp * _smooth_noise(rng, t, 15.0, (11.0, 5.3, 2.9)), -10, 10)
    scale = np.clip(1 + ramp * _smooth_noise(rng, t, 0.15, (17.0, 7.1, 3.7)), 0.9, 1.1)
    tx = ramp * _smooth_noise(rng, t, 0.04 * FRAME_SIZE, (13.0, 6.7, 3.1))
    ty = ramp * _smooth_noise(rng, t, 0.025 * FRAME_SIZE, (9.7, 4.3, 2.3))
    pose = np.column_stack([rot, scale, tx, ty])
    lighting = np.column_stack([1.0 + _smooth_noise(rng, t, 0.16, (37.0, 19.0)),  # a slow drift
                                _smooth_noise(rng, t, 0.25, (29.0, 13.0)), _smooth_noise(rng, t, 0.12, (23.0, 11.0)),
                                _smooth_noise(rng, t, 0.06, (41.0, 17.0))])
    return act.astype(np.float32), pose.astype(np.float32), lighting.astype(np.float32)


def _keyframes(rng, n_frames):
    """The performance's keyframes ``[(frame, activations (8,)), ...]``: neutral, then each of
    :func:`_events` eased in, held, and (mostly) back to neutral, over and over (a little weaker each
    time round)."""
    n = len(EXPRESSIONS)
    keys = [(0, np.zeros(n)), (60, np.zeros(n))]
    f = 60
    events = _events(rng)
    k = 0
    while f < n_frames:
        target = events[k % len(events)]
        if k and k % len(events) == 0:
            target = np.clip(target * rng.uniform(0.7, 1.0), 0, 1)
        k += 1
        f += int(rng.integers(12, 24))  # ease in
        keys.append((f, target))
        f += int(rng.integers(10, 36))  # hold
        keys.append((f, target))
        if rng.random() < 0.6:  # back to neutral, else straight on to the next one
            f += int(rng.integers(12, 22))
            keys.append((f, np.zeros(n)))
            f += int(rng.integers(4, 20))
            keys.append((f, np.zeros(n)))
    return keys


def _eased(keys, t):
    """The activations at the frames ``t`` between ``keys`` (:func:`_keyframes`), smoothstep-eased."""
    kf = np.array([q[0] for q in keys], float)
    kv = np.array([q[1] for q in keys])
    idx = np.clip(np.searchsorted(kf, t, side="right") - 1, 0, len(kf) - 2)
    span = np.maximum(kf[idx + 1] - kf[idx], 1)
    w = _smoothstep((t - kf[idx]) / span)[:, None]
    return kv[idx] * (1 - w) + kv[idx + 1] * w


def _blinks(rng, n_frames):
    """Spontaneous blinks ``(n_frames,)``: every 2-6 s, about 8 frames each (closing faster than opening)."""
    blink = np.zeros(n_frames)
    f = int(rng.integers(64, 90))  # the first after the neutral start
    while f < n_frames:
        depth = 1.0 if rng.random() < 0.8 else rng.uniform(0.5, 0.9)
        shape = np.concatenate([np.linspace(0, 1, 4)[1:], [1.0] * int(rng.integers(0, 3)),
                                np.linspace(1, 0, 6)[1:]]) * depth
        shape = _smoothstep(shape)
        seg = slice(f, min(f + len(shape), n_frames))
        blink[seg] = np.maximum(blink[seg], shape[: seg.stop - seg.start])
        f += int(rng.integers(50, 150))
    return blink


def _smooth_noise(rng, t, amp, periods):
    """A smooth random walk at the frames ``t``: ``amp`` times the mean of sinusoids of ``periods`` seconds,
    random phases and amplitudes."""
    out = np.zeros(len(t))
    for p in periods:
        ph = rng.uniform(0, 2 * np.pi)
        out += np.sin(2 * np.pi * t / (p * FPS) + ph) * rng.uniform(0.6, 1.0)
    out /= len(periods)
    return amp * out


# --------------------------------------------------------------------------------------------
# the whole sample
# --------------------------------------------------------------------------------------------
def _farthest_points(features, k, first=0):
    chosen = [first]
    d = np.linalg.norm(features - features[first], axis=1)
    while len(chosen) < min(k, len(features)):
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(features - features[i], axis=1))
    return sorted(chosen)


def _label(a):
    """'joy 0.80', 'anger 0.70 + jaw_open 0.45' or 'neutral'."""
    order = np.argsort(-a)
    if a[order[0]] < 0.05:
        return "neutral"
    out = f"{EXPRESSIONS[order[0]]} {a[order[0]]:.2f}"
    if a[order[1]] >= 0.15:
        out += f" + {EXPRESSIONS[order[1]]} {a[order[1]]:.2f}"
    return out


def _contact_sheet(frames, labels, path):
    import cv2

    h, w = frames[0].shape[:2]
    cols = 6
    rows = int(np.ceil(len(frames) / cols))
    th, tw = (h * 13) // 20, (w * 13) // 20
    sheet = np.full((rows * (th + 18), cols * tw, 3), 255, np.uint8)
    for i, (f, lab) in enumerate(zip(frames, labels)):
        r, c = divmod(i, cols)
        y, x = r * (th + 18), c * tw
        sheet[y : y + th, x : x + tw] = cv2.resize(f, (tw, th), interpolation=cv2.INTER_AREA)
        cv2.putText(sheet, lab[0], (x + 3, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(sheet, lab[1], (x + 2, y + th + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.34,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), sheet)


def render_sample_actor(out_dir, *, seed=0, n_frames=3000, progress=None):
    """Render the sample actor's performance and write it to ``out_dir``.

    Writes ``sample_actor.mp4`` (25 fps, mp4v), ``sample_actor_truth.npz`` (landmarks,
    activations, expressions, pose, seed), ``bootstrap/frame_NNNNN.pts`` (20 frames chosen by
    farthest-point sampling on activations and pose, the first one neutral) and
    ``contact_sheet.png`` (24 frames labelled with their dominant expression).

    Parameters
    ----------
    out_dir : str or os.PathLike
        Output folder (created if needed).
    seed : int
        Seed of the performance and of the sensor noise.
    n_frames : int
        Number of frames (>= 24).
    progress : bool or None
        Show a tqdm progress bar (None: only on a terminal).

    Returns
    -------
    summary : dict
        ``n_frames``, ``seconds`` (generation time), ``video_bytes``, ``decoded_frames``.
    """
    import cv2

    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 24:
        raise ValueError(f"n_frames: expected an int >= 24, got {n_frames!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an int >= 0, got {seed!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir: {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cv2.setNumThreads(1)
    act, pose, light = sample_performance(n_frames, seed=seed)
    video = out / "sample_actor.mp4"
    sheet_idx = _sheet_frames(act, 24)
    landmarks, sheet = _write_video(video, act, pose, light, seed=seed, keep=sheet_idx, progress=progress)
    np.savez_compressed(out / "sample_actor_truth.npz", landmarks=landmarks, activations=act.astype(np.float32),
                        expressions=np.array(EXPRESSIONS, dtype="<U16"), pose=pose.astype(np.float32),
                        seed=np.int64(seed))
    _write_bootstrap(out / "bootstrap", act, pose, landmarks)
    labels = [(f"frame {i}", _label(act[i])) for i in sorted(sheet)]
    _contact_sheet([sheet[i] for i in sorted(sheet)], labels, out / "contact_sheet.png")
    decoded = _count_frames(video)
    summary = {
        "n_frames": int(n_frames),
        "decoded_frames": decoded,
        "seconds": round(time.perf_counter() - t0, 1),
        "video_bytes": video.stat().st_size,
    }
    if decoded != n_frames:
        raise OSError(f"{video}: decoded {decoded} frames, wrote {n_frames}")
    (out / "generation.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _write_video(video, act, pose, light, *, seed, keep, progress):
    """Render the performance into ``video`` (mp4v, written beside it and moved in place when whole);
    ``(landmarks (n, 68, 2) float32, {frame: image} of the frames in keep)``."""
    import cv2
    from tqdm import tqdm

    actor = SampleActor()
    n_frames = len(act)
    tmp = video.with_name("sample_actor.part.mp4")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (actor.size, actor.size))
    if not writer.isOpened():
        raise OSError(f"{tmp}: cannot open an mp4v video writer")
    landmarks = np.empty((n_frames, 68, 2), np.float32)
    kept = {}
    try:
        for i in tqdm(range(n_frames), desc="sample-actor", unit="frame",
                      disable=None if progress is None else not progress):
            img, landmarks[i] = actor.render(act[i], pose[i], lighting=light[i], noise_seed=(seed, i))
            writer.write(img)
            if i in keep:
                kept[i] = img
    finally:
        writer.release()
    os.replace(tmp, video)
    return landmarks, kept


def _write_bootstrap(boot, act, pose, landmarks):
    """The 20 bootstrap annotations in ``boot`` (replacing any there): farthest-point sampling on the
    activations and the pose, the first frame (neutral) first."""
    boot.mkdir(exist_ok=True)
    for old in boot.glob("frame_*.pts"):
        old.unlink()
    feats = np.hstack([act, (pose - pose.mean(0)) / np.maximum(pose.std(0), 1e-6) * 0.25])
    for i in _farthest_points(feats, 20, first=0):
        write_pts(boot / f"frame_{i:05d}.pts", landmarks[i])


def _count_frames(video) -> int:
    """How many frames OpenCV decodes from ``video``."""
    import cv2

    cap = cv2.VideoCapture(str(video))
    decoded = 0
    while cap.read()[0]:
        decoded += 1
    cap.release()
    return decoded


def _sheet_frames(act, k):
    """``k`` frames for the contact sheet: neutral, every channel alone at its peak and at a
    middle intensity, then the strongest mixtures of two (each pair once)."""
    n, m = act.shape
    chosen = [0]

    def add(i):
        if i is not None and all(abs(i - c) > 8 for c in chosen) and len(chosen) < k:
            chosen.append(int(i))

    def alone(j):
        others = np.delete(act, j, axis=1)
        return others.max(1) < 0.08

    for target in (None, 0.55):
        for j in range(m):
            ok = alone(j) & (act[:, j] > 0.2)
            if target is not None and j == m - 1:
                continue
            if not ok.any():
                continue
            cand = np.nonzero(ok)[0]
            if target is None:
                add(int(cand[np.argmax(act[cand, j])]))
            else:
                add(int(cand[np.argmin(np.abs(act[cand, j] - target))]))
    pairs = []
    for j in range(m - 1):
        for q in range(j + 1, m - 1):
            others = np.delete(act, [j, q], axis=1)
            score = np.minimum(act[:, j], act[:, q]) * (others.max(1) < 0.08)
            i = int(np.argmax(score))
            if score[i] > 0.25:
                pairs.append((score[i], i))
    for _, i in sorted(pairs, reverse=True):
        add(i)
    for i in np.linspace(0, n - 1, 4 * k).astype(int):  # fill, if short
        add(int(i))
    return set(chosen)

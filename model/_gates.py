"""Quality gates of a curated expression database: per-frame values and decisions, on arrays.

A frame of a session enters a build only when it passes every gate. Each gate turns
per-frame measurements into one value and compares it with a threshold; most values are
*robust z-scores against the session itself* (median and MAD over its frames), so that the
defaults hold across actors, cameras and lighting, and a fault that lasts a third of the
video still stands out. The measurements come from :func:`frame_features` (one image and its
landmarks: no video here).

Gates (names in :data:`GATES`; the reason a frame is excluded is the gate's name):

``status``      the session's status (rejected, none) makes the frame unusable.
``confidence``  the tracker's confidence below :attr:`GateOptions.min_confidence`.
``outside``     points outside the image: up to :attr:`GateOptions.outside_margin` inter-ocular
                distances they are clamped (with a note), beyond it the frame is dropped.
``occlusion``   something in front of the face: the texture of each face region (and of the neck
                below the chin) *not explained by the shape* (predicted by the frames of the session
                whose shapes are nearest, spread over time so that a long occlusion does not predict
                itself), as a robust Mahalanobis score per region; the frame's value is the largest;
                hysteresis over consecutive frames; frames a person marked "occluded" are occluded
                whatever the score (:func:`occlusion_scores`).
``blur``        the face's high-frequency energy (Laplacian over gradient energy) and the
                directional imbalance of its gradients (motion blur), against the session.
``pose``        roll, scale and two out-of-plane proxies (nose offset between the eyes, nose
                height between eyes and mouth), against the session, with floors in degrees/ratios.
``lighting``    the face's brightness, contrast and colour balance against the session. Flagged
                for review (values, counts, report) but not a reason to exclude by default
                (:attr:`GateOptions.lighting_excludes`).
``duplicate``   near-identical neighbours in appearance space (aligned shape and a coarse face
                texture, PCA-whitened) thinned to at most :attr:`GateOptions.duplicate_max` per
                cell of side :attr:`GateOptions.duplicate_cell` (around leaders:
                :func:`appearance_cells`), spread over time.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ._checks import check_number

__all__ = ["GATES", "REASONS", "GateOptions", "FaceLayout", "GateResult", "frame_features", "feature_size",
           "run_gates", "clamp_outside", "robust_z", "occlusion_scores", "appearance_vectors",
           "appearance_cells"]

#: The gates, in the order they are applied.
GATES = ("status", "confidence", "outside", "occlusion", "blur", "pose", "lighting", "duplicate")
#: The reasons a frame can be excluded for (a person's exclusion is ``manual``).
REASONS = ("status", "confidence", "outside", "occlusion", "blur", "pose", "duplicate", "manual")
#: Regions of the face whose texture the occlusion gate watches: (name, half-width, half-height) in iod.
REGIONS = (("mouth", 0.55, 0.30), ("nose", 0.30, 0.28), ("eye_l", 0.25, 0.16), ("eye_r", 0.25, 0.16),
           ("cheek_l", 0.22, 0.22), ("cheek_r", 0.22, 0.22), ("jaw_l", 0.2, 0.22), ("jaw_r", 0.2, 0.22),
           ("chin", 0.35, 0.18), ("chin_tip", 0.3, 0.12), ("under_chin", 0.3, 0.12), ("brows", 0.65, 0.14),
           ("neck", 0.4, 0.3))
#: Features per region: Lab mean (3) and spread (3), log gradient energy, 4 orientation shares, 4x4 structure.
_PER_REGION = 3 + 3 + 1 + 4 + 16
#: Global features: lighting (L mean, L spread, a mean, b mean), blur (2), pose (4), a coarse face (8x8).
_N_LIGHT, _N_BLUR, _N_POSE, _THUMB = 4, 2, 4, 8
#: The canonical face frame (iod units, eye midpoint at 0, eyes on the x axis): x and y extents (down to the
#: neck below the chin, where a hand under the chin shows).
_CANVAS = ((-1.25, 1.25), (-0.85, 3.0))
#: Lowest y (iod) of the part of the canvas the lighting and the coarse face are measured on (the face).
_FACE_BOTTOM = 2.3
_MAD = 1.4826
#: RMS radius of a face's landmarks in inter-ocular distances (iBUG 68: 0.75, FGNet 68: 0.86).
_RADIUS_PER_IOD = 0.8
#: Each region's occlusion distance is divided by this quantile of it over the session's clear-looking frames.
_REGION_QUANTILE = 0.9
#: Most reference frames the occlusion gate's shape neighbours are drawn from (per session).
_MAX_POOL = 1500
#: The most appearance dimensions duplicate cells are drawn in (cells in more are each frame's own).
_MAX_DUPLICATE_DIMS = 64
#: Pose away from the session's median that the pose gate's value 1 stands for: roll (degrees), log
#: scale, nose offset between the eyes (iod; ~0.25 is a ~25 degree turn), nose height between eyes and mouth.
_POSE_TOLERANCE = np.array([20.0, math.log(1.5), 0.25, 0.25])
_STATUS_USABLE = (1, 2, 3)  # MANUAL, TRACKED, CORRECTED


@dataclass(frozen=True)
class GateOptions:
    """Thresholds of :func:`run_gates`; the fields are the defaults (their one home).

    The defaults were chosen on the dev case (``facedisk.capture`` dev sample with planted faults)
    and checked on real clear video (talking-face-dev: the share of clear frames called faulty);
    see ``docs/database.md`` for the measurements.

    Attributes
    ----------
    min_confidence : float
        Tracked frames below this confidence are out (the tracker's 0.25 is a predicted error of
        ~9% of the face's radius).
    outside_margin : float
        Points outside the image by up to this many inter-ocular distances are clamped (noted);
        beyond, the frame is out.
    occlusion : float
        Robust score (1 is the 90th percentile of a session's clear frames) above which a frame is
        occluded. The dev case's clear frames called fall from 9% at 6 to 4.5% at 7 and level off
        (4.1% at 8, 3.8% at 9-10): 8 is one above that knee (docs/database.md).
    occlusion_low : float
        Hysteresis: neighbours of occluded frames above this score are occluded too.
    blur, lighting : float
        Robust z-scores above which a frame is blurred, lit unusually.
    pose : float
        Share of the pose tolerance (20 degrees of roll, a scale of 1.5, a ~25 degree turn or nod
        away from the session's median pose) above which a frame is posed unusually.
    lighting_excludes : bool
        Whether a lighting outlier is excluded (under reason ``pose``-like review: off by default).
    duplicate_cell : float
        Side of a duplicate cell in whitened appearance units.
    duplicate_max : int
        Frames kept per cell.
    duplicate_dims : int
        Appearance dimensions of the duplicate cells.
    """

    min_confidence: float = 0.25
    outside_margin: float = 0.05
    occlusion: float = 8.0
    occlusion_low: float = 6.0
    blur: float = 5.0
    pose: float = 1.0
    lighting: float = 5.0
    lighting_excludes: bool = False
    duplicate_cell: float = 0.5
    duplicate_max: int = 6
    duplicate_dims: int = 4

    def __post_init__(self):
        for name in ("outside_margin", "occlusion", "occlusion_low", "blur", "pose", "lighting", "duplicate_cell"):
            check_number(name, getattr(self, name), low=0.0)
        check_number("min_confidence", self.min_confidence, low=0.0, high=1.0, kind="a confidence")
        check_number("duplicate_max", self.duplicate_max, integer=True, low=1, kind="a positive integer")
        check_number("duplicate_dims", self.duplicate_dims, integer=True, low=1, high=_MAX_DUPLICATE_DIMS,
                     kind="a number of dimensions")

    def thresholds(self) -> dict:
        """The threshold of each gate (JSON-able)."""
        return {"status": "usable (manual, tracked, corrected)", "confidence": self.min_confidence,
                "outside": self.outside_margin, "occlusion": self.occlusion, "blur": self.blur, "pose": self.pose,
                "lighting": self.lighting, "duplicate": {"cell": self.duplicate_cell, "max": self.duplicate_max,
                                                         "dims": self.duplicate_dims}}

    def to_dict(self) -> dict:
        return asdict(self)


# --------------------------------------------------------------------------- the face's layout
@dataclass(frozen=True)
class FaceLayout:
    """Which landmarks are the eyes, the nose and the mouth, from a scheme's groups.

    Build with :meth:`from_groups`.

    Attributes
    ----------
    n_points : int
    left_eye, right_eye, nose, mouth : tuple of int
        Point indices (left is the image left).
    jaw : tuple of int
        The face outline's points (may be empty: the jaw regions then sit at fixed offsets).
    """

    n_points: int
    left_eye: tuple
    right_eye: tuple
    nose: tuple
    mouth: tuple
    jaw: tuple = ()

    def __post_init__(self):
        n = check_number("n_points", self.n_points, integer=True, low=1)
        for name in ("left_eye", "right_eye", "nose", "mouth", "jaw"):
            bad = [i for i in getattr(self, name) if not 0 <= i < n]
            if bad:
                raise ValueError(f"{name}: expected point indices in [0, {n}), got {bad}")

    @classmethod
    def from_groups(cls, groups: dict, n_points: int) -> "FaceLayout":
        """The layout of a scheme's ``groups`` (name to point indices: ``left_eye``, ``nose*``, ``*lip``...)."""
        def pick(*keys, exclude=()):
            idx = sorted({int(i) for g, ix in groups.items() if any(k in g for k in keys)
                          and not any(x in g for x in exclude) for i in ix})
            return tuple(idx)

        lay = cls(n_points=int(n_points), left_eye=pick("left_eye"), right_eye=pick("right_eye"),
                  nose=pick("nose", "nostril"), mouth=pick("lip", "mouth"), jaw=pick("jaw", "outline"))
        missing = [k for k in ("left_eye", "right_eye", "nose", "mouth") if not getattr(lay, k)]
        if missing:
            raise ValueError(f"groups: expected groups naming {', '.join(missing)} (e.g. 'left_eye', 'nose', "
                             f"'outer_lip'), got {sorted(groups)}")
        return lay

    def frame_points(self, landmarks) -> dict:
        """Eye, nose and mouth centres, inter-ocular distance and eye-line angle of ``(N, P, 2)`` landmarks."""
        L = np.asarray(landmarks, np.float64)
        el, er = L[:, self.left_eye].mean(1), L[:, self.right_eye].mean(1)
        d = er - el
        return {"el": el, "er": er, "nose": L[:, self.nose].mean(1), "mouth": L[:, self.mouth].mean(1),
                "iod": np.hypot(d[:, 0], d[:, 1]), "roll": np.degrees(np.arctan2(d[:, 1], d[:, 0]))}


def feature_size(layout: FaceLayout) -> int:
    """Length of :func:`frame_features`' vector."""
    return len(REGIONS) * _PER_REGION + _N_LIGHT + _N_BLUR + _N_POSE + _THUMB * _THUMB


def _slices():
    """Where each part lies in the feature vector."""
    n_reg = len(REGIONS) * _PER_REGION
    a = n_reg
    out = {"regions": slice(0, n_reg), "light": slice(a, a + _N_LIGHT)}
    a += _N_LIGHT
    out["blur"] = slice(a, a + _N_BLUR)
    a += _N_BLUR
    out["pose"] = slice(a, a + _N_POSE)
    a += _N_POSE
    out["thumb"] = slice(a, a + _THUMB * _THUMB)
    return out


# --------------------------------------------------------------------------- per-frame features
def frame_features(image, landmarks, layout: FaceLayout, *, res: int = 32) -> np.ndarray:
    """The measurements the gates use of one frame: region textures, lighting, blur, pose, a coarse face.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        The frame, BGR.
    landmarks : (P, 2) array_like
        Its landmarks (x, y).
    layout : FaceLayout
        The scheme's eyes, nose and mouth.
    res : int, optional
        Pixels per inter-ocular distance of the canonical face the regions are measured on (8 to 256).

    Returns
    -------
    features : (F,) float32 ndarray
        See :func:`feature_size`; NaN everywhere when the eyes coincide.
    """
    import cv2

    res = check_number("res", res, integer=True, low=8, high=256, kind="a number of pixels")
    L = np.asarray(landmarks, np.float64)
    _check_points(L[None], layout)
    fp = {k: v[0] for k, v in layout.frame_points(L[None]).items()}
    out = np.full(feature_size(layout), np.nan, np.float32)
    if not fp["iod"] > 1.0:
        return out
    s = _slices()
    canvas, to_canvas = _canonical_face(image, fp, res)
    lab = cv2.cvtColor(canvas, cv2.COLOR_BGR2Lab).astype(np.float32)
    centres = _region_centres({k: to_canvas(v) for k, v in fp.items() if k in ("el", "er", "nose", "mouth")},
                              to_canvas(L[list(layout.jaw)]) if layout.jaw else None)
    out[s["regions"]] = _region_stats(cv2.integral(_channels(lab), sdepth=cv2.CV_64F),
                                      _boxes([centres[name] for name, _, _ in REGIONS], res, lab.shape[:2])).ravel()
    face = lab[:round((_FACE_BOTTOM - _CANVAS[1][0]) * res)]
    Lc = face[..., 0]
    out[s["light"]] = (Lc.mean(), Lc.std(), face[..., 1].mean(), face[..., 2].mean())
    out[s["blur"]] = _sharpness(image, L)
    out[s["pose"]] = _pose_proxies(fp)
    thumb = cv2.resize(Lc, (_THUMB, _THUMB), interpolation=cv2.INTER_AREA).ravel()
    out[s["thumb"]] = (thumb - thumb.mean()) / (thumb.std() + 1e-3)
    return out


def _canonical_face(image, fp: dict, res: int):
    """The face warped (similarity through the eyes) onto the canonical frame, and a map of points into it."""
    import cv2

    c = (fp["el"] + fp["er"]) / 2
    u = (fp["er"] - fp["el"]) / fp["iod"]
    v = np.array([-u[1], u[0]])
    (x0, x1), (y0, y1) = _CANVAS
    w, h = int(round((x1 - x0) * res)), int(round((y1 - y0) * res))
    corners = c + fp["iod"] * np.array([[x * u + y * v for x in (x0, x1)] for y in (y0, y1)]).reshape(-1, 2)
    lo = np.clip(np.floor(corners.min(0)).astype(int) - 2, 0, None)
    hi = np.minimum(np.ceil(corners.max(0)).astype(int) + 3, image.shape[1::-1])
    if np.any(hi - lo < 4):
        lo, hi = np.zeros(2, int), np.array(image.shape[1::-1])
    img = image[lo[1]:hi[1], lo[0]:hi[0]]  # the face's box: warp and halve only what is needed
    f = 1.0
    while fp["iod"] * f > 2.0 * res and min(img.shape[:2]) > 16:
        img = cv2.pyrDown(img)  # anti-alias: halve until near the canvas scale
        f /= 2
    m = np.empty((2, 3))
    m[:, 0], m[:, 1] = f * fp["iod"] / res * u, f * fp["iod"] / res * v
    m[:, 2] = f * (c - lo + fp["iod"] * (x0 * u + y0 * v))
    canvas = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_REPLICATE)

    def to_canvas(p):  # (..., 2) image points -> canonical iod units
        d = np.asarray(p, np.float64) - c
        return np.stack([d @ u, d @ v], axis=-1) / fp["iod"]

    return canvas, to_canvas


def _region_centres(cp: dict, jaw=None) -> dict:
    """Centres (iod units, canonical frame) of :data:`REGIONS` from the eye, nose and mouth centres.

    With the outline's points ``jaw`` ((J, 2), canonical), the jaw regions straddle the outline
    a little below the mouth, the chin tip straddles its lowest point (where a hand under the
    chin or on the jaw shows first) and the neck lies below it (where a fist under the chin
    shows); without, they sit at fixed offsets from the mouth.
    """
    el, er, nose, mouth = cp["el"], cp["er"], cp["nose"], cp["mouth"]
    corner_l, corner_r = mouth + (-0.45, 0.0), mouth + (0.45, 0.0)
    out = {"mouth": mouth, "nose": nose, "eye_l": el, "eye_r": er,
           "cheek_l": (el + corner_l) / 2 + (-0.12, 0.05), "cheek_r": (er + corner_r) / 2 + (0.12, 0.05),
           "jaw_l": mouth + (-0.5, 0.32), "jaw_r": mouth + (0.5, 0.32), "chin": mouth + (0.0, 0.45),
           "chin_tip": mouth + (0.0, 0.66), "under_chin": mouth + (0.0, 0.95), "brows": (el + er) / 2 + (0.0, -0.4),
           "neck": mouth + (0.0, 1.25)}
    if jaw is not None and len(jaw) >= 3:
        J = np.asarray(jaw, np.float64)
        out["chin_tip"] = J[np.argmax(J[:, 1])] + (0.0, -0.1)
        out["under_chin"] = J[np.argmax(J[:, 1])] + (0.0, 0.15)
        out["neck"] = J[np.argmax(J[:, 1])] + (0.0, 0.45)
        level = mouth[1] + 0.3
        for name, side in (("jaw_l", J[:, 0] < mouth[0]), ("jaw_r", J[:, 0] >= mouth[0])):
            if side.any():
                p = J[side][np.argmin(np.abs(J[side][:, 1] - level))]
                out[name] = p + (0.15 if name == "jaw_l" else -0.15, 0.0)  # just inside the outline
    return out


def _boxes(centres, res: int, shape_hw) -> np.ndarray:
    """(R, 4) ``x, y, w, h`` (canvas pixels) of the :data:`REGIONS` boxes about ``centres`` (R, 2) (canonical
    iod units): at least 4x4 pixels, inside the canvas."""
    (x0, _), (y0, _) = _CANVAS
    H, W = shape_hw
    half = np.array([(hw, hh) for _, hw, hh in REGIONS])
    size = np.maximum(4, np.round(2 * half * res)).astype(np.int64)
    corner = np.round((np.asarray(centres, np.float64) - (x0, y0)) * res - size / 2).astype(np.int64)
    corner = np.minimum(np.maximum(corner, 0), np.array([W, H]) - size)
    return np.hstack([corner, size])


def _channels(lab) -> np.ndarray:
    """(H, W, 11) per-pixel sums of the region statistics: Lab, Lab squared, gradient energy, its 4 orientations
    (the gradient's direction modulo 180 degrees in bins of 45)."""
    import cv2

    gx = cv2.Sobel(lab[..., 0], cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(lab[..., 0], cv2.CV_32F, 0, 1, ksize=3)
    mag2 = gx * gx + gy * gy
    bins = (cv2.phase(gx, gy) * np.float32(4 / np.pi)).astype(np.int32) & 3  # [0, 360) degrees in 8 bins, mod 4
    out = np.empty(lab.shape[:2] + (11,), np.float32)
    out[..., :3] = lab
    np.multiply(lab, lab, out=out[..., 3:6])
    out[..., 6] = mag2
    for j in range(4):
        np.multiply(mag2, bins == j, out=out[..., 7 + j])
    return out


def _box_sums(integral, x, y, w, h) -> np.ndarray:
    """Sums of boxes ``[y, y + h) x [x, x + w)`` (arrays of one shape S) of an (H + 1, W + 1, C) integral image:
    (S..., C)."""
    return integral[y + h, x + w] - integral[y, x + w] - integral[y + h, x] + integral[y, x]


def _region_stats(integral, boxes) -> np.ndarray:
    """(R, 27) colour mean and spread, log gradient energy, orientation shares and 4x4 structure (the L mean
    of 4x4 cells, less their mean, over the L spread + 2) of each box (R, 4) from the channels' integral."""
    x, y, w, h = boxes.T
    m = _box_sums(integral, x, y, w, h) / (w * h)[:, None]
    mean, sd = m[:, :3], np.sqrt(np.maximum(m[:, 3:6] - m[:, :3] ** 2, 0))
    hist = m[:, 7:11] / (m[:, 6:7] + 1e-6)
    cut = np.arange(5) / 4
    cx = x[:, None] + np.round(w[:, None] * cut).astype(np.int64)  # the 4x4 cells' edges
    cy = y[:, None] + np.round(h[:, None] * cut).astype(np.int64)
    X0, Y0 = cx[:, None, :-1], cy[:, :-1, None]
    W4, H4 = cx[:, None, 1:] - X0, cy[:, 1:, None] - Y0
    small = (_box_sums(integral[..., :1], X0, Y0, W4, H4)[..., 0] / (W4 * H4)).reshape(len(boxes), 16)
    small = (small - small.mean(1, keepdims=True)) / (sd[:, :1] + 2.0)
    return np.hstack([mean, sd, np.log(m[:, 6:7] + 1.0), hist, small])


def _sharpness(image, landmarks) -> tuple:
    """(log Laplacian over gradient energy, log directional imbalance) of the face's box, at full resolution."""
    import cv2

    h, w = image.shape[:2]
    x0, y0 = np.floor(landmarks.min(0)).astype(int)
    x1, y1 = np.ceil(landmarks.max(0)).astype(int)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return np.nan, np.nan
    g = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY).astype(np.float32)
    lap = cv2.Laplacian(g, cv2.CV_32F, ksize=1)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    exx, eyy, exy = float((gx * gx).mean()), float((gy * gy).mean()), float((gx * gy).mean())
    tr, det = exx + eyy, exx * eyy - exy * exy
    disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
    lam1, lam2 = tr / 2 + disc, max(tr / 2 - disc, 1e-6)
    return math.log(float((lap * lap).mean()) + 1e-3) - math.log(tr + 1e-3), math.log(lam1 / lam2)


def _pose_proxies(fp: dict) -> tuple:
    """(roll degrees, log iod, nose offset between the eyes, nose height between eyes and mouth)."""
    c = (fp["el"] + fp["er"]) / 2
    u = (fp["er"] - fp["el"]) / fp["iod"]
    v = np.array([-u[1], u[0]])
    nose, mouth = fp["nose"] - c, fp["mouth"] - c
    yaw = float(nose @ u) / fp["iod"]
    pitch = float(nose @ v) / max(float(mouth @ v), 1e-6)
    return fp["roll"], math.log(fp["iod"]), yaw, pitch


# --------------------------------------------------------------------------- robust statistics
def robust_z(values, *, floor=1e-6, inliers=None) -> np.ndarray:
    """``|x - median| / (1.4826 MAD)`` along axis 0 (NaN-aware), the scale at least ``floor``.

    Parameters
    ----------
    values : (N,) or (N, D) array_like
    floor : float or (D,) array_like, optional
        Smallest scale (keeps a still session from calling every wiggle an outlier).
    inliers : (N,) bool array_like, optional
        Rows the median and MAD are taken over (default: all).

    Returns
    -------
    z : ndarray
        Of the shape of ``values``: NaN where a value is NaN, and throughout a column that has no value
        (in the ``inliers`` rows: e.g. a measure no frame gave), without a warning; all 0 when no value at
        all is finite.
    """
    x = np.asarray(values, np.float64)
    ref = x if inliers is None else x[np.asarray(inliers, bool)]
    if not np.isfinite(ref).any():
        return np.zeros_like(x)
    columns = ref.reshape(len(ref), -1)
    med = _column_medians(columns)
    mad = _column_medians(np.abs(columns - med))
    return np.abs(x - med.reshape(ref.shape[1:])) / np.maximum(_MAD * mad.reshape(ref.shape[1:]), floor)


def _column_medians(a: np.ndarray) -> np.ndarray:
    """``(D,)``: the median of each column of ``a`` ``(N, D)`` over its non-NaN values; NaN (and no warning)
    for a column with none."""
    out = np.full(a.shape[1], np.nan)
    seen = ~np.isnan(a).all(axis=0)
    out[seen] = np.nanmedian(a[:, seen], axis=0)
    return out


def _shape_descriptor(landmarks, rows, n_modes: int = 10) -> np.ndarray:
    """Aligned shapes of ``rows`` (similarity onto their mean) in their first PCA modes, whitened."""
    from ._procrustes import generalized_procrustes

    L = np.asarray(landmarks, np.float64)[rows]
    if len(L) < 3:
        return np.zeros((len(L), 0))
    g = generalized_procrustes(L, max_iter=20)
    return _whitened_pca(g.aligned.reshape(len(L), -1), n_modes)


def _whitened_pca(X, n_modes: int) -> np.ndarray:
    """(N, k) scores of the rows of ``X`` on their first ``n_modes`` principal axes, unit variance."""
    X = np.asarray(X, np.float64)
    X = X - X.mean(0)
    k = min(n_modes, len(X) - 1, X.shape[1])
    w, V = np.linalg.eigh(X.T @ X / len(X))
    order = np.argsort(w)[::-1][:k]
    return (X @ V[:, order]) / np.sqrt(np.maximum(w[order], 1e-12))


# --------------------------------------------------------------------------- gates
@dataclass
class GateResult:
    """What :func:`run_gates` decided for each frame.

    Attributes
    ----------
    values : dict of str to (N,) float64 ndarray
        Each gate's value per frame (NaN where it was not measured).
    failed : dict of str to (N,) bool ndarray
        Whether each gate calls the frame out.
    clamped : (N,) bool ndarray
        Frames whose points a little outside the image were clamped (a note, not a reason).
    landmarks : (N, P, 2) float64 ndarray
        The landmarks with those points clamped into the image.
    options : GateOptions
    """

    values: dict
    failed: dict
    clamped: np.ndarray
    landmarks: np.ndarray
    options: GateOptions = field(default_factory=GateOptions)

    def reasons(self, excludes=None) -> list:
        """Each frame's list of reasons (gate names, in :data:`GATES` order; lighting only when it excludes)."""
        names = [g for g in GATES if g != "lighting" or self.options.lighting_excludes]
        stack = np.stack([self.failed[g] for g in names], axis=1)
        return [[names[j] for j in np.flatnonzero(row)] for row in stack]

    def excluded(self) -> np.ndarray:
        names = [g for g in GATES if g != "lighting" or self.options.lighting_excludes]
        return np.any([self.failed[g] for g in names], axis=0)


def clamp_outside(landmarks, frame_size, *, margin: float = GateOptions.outside_margin, iod=None):
    """Points outside the image: clamp those within ``margin`` (inter-ocular distances), flag the frames beyond.

    Parameters
    ----------
    landmarks : (N, P, 2) array_like
        Landmarks (x, y); the image spans ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.
    frame_size : (2,) tuple of int
        ``(W, H)``.
    margin : float, optional
        Largest distance outside, in inter-ocular distances (or pixels when ``iod`` is 1), that is clamped.
    iod : (N,) array_like, optional
        Each frame's inter-ocular distance (default: the points' RMS radius / 0.8, about it for 68 points).

    Returns
    -------
    landmarks : (N, P, 2) float64 ndarray
        Clamped into the image (every frame; frames beyond the margin too, for display).
    distance : (N,) float64 ndarray
        How far the farthest point is outside, in inter-ocular distances (0 inside).
    clamped : (N,) bool ndarray
        Frames with points outside but within the margin.
    dropped : (N,) bool ndarray
        Frames with a point beyond the margin.
    """
    L = np.array(landmarks, np.float64)
    if L.ndim != 3 or L.shape[2] != 2:
        raise ValueError(f"landmarks: expected an (N, P, 2) array, got shape {L.shape}")
    w, h = frame_size
    lo = np.array([-0.5, -0.5])
    hi = np.array([w - 0.5, h - 0.5])
    out = np.nan_to_num(np.maximum(lo - L, 0) + np.maximum(L - hi, 0))
    dist = np.hypot(out[..., 0], out[..., 1]).max(axis=1) if L.shape[1] else np.zeros(len(L))
    if iod is None:
        iod = _radius_iod(L)
    dist = np.nan_to_num(dist / np.maximum(np.asarray(iod, np.float64), 1e-6))
    inner = np.clip(L, lo + 1e-3, hi - 1e-3)
    dropped = dist > margin
    clamped = (dist > 0) & ~dropped
    return np.where(np.isnan(L), L, inner), dist, clamped, dropped


def _radius_iod(L) -> np.ndarray:
    """A face-size proxy in pixels, about the inter-ocular distance: the points' RMS radius / 0.8 (1 where none)."""
    out = np.ones(len(L))
    ok = np.isfinite(L).all(axis=(1, 2))
    if ok.any():
        c = L[ok] - L[ok].mean(1, keepdims=True)
        out[ok] = np.sqrt((c ** 2).sum(-1).mean(1)) / _RADIUS_PER_IOD
    return out


def run_gates(features, landmarks, status, confidence, frame_size, *, layout: FaceLayout, session=None,
              frame=None, marked_occluded=None, options: GateOptions | None = None) -> GateResult:
    """Every gate's value and decision for frames of one or more sessions.

    Parameters
    ----------
    features : (N, F) array_like
        :func:`frame_features` of each frame (NaN rows for frames without landmarks).
    landmarks : (N, P, 2) array_like
        The frames' landmarks (NaN where none).
    status : (N,) array_like of int
        Session status codes (1 manual, 2 tracked, 3 corrected; others unusable).
    confidence : (N,) array_like of float
        Tracker confidence (NaN: not tracked, e.g. manual).
    frame_size : (N, 2) array_like or (2,) tuple of int
        Image ``(W, H)`` of each frame (or of all).
    layout : FaceLayout
    session : (N,) array_like of int, optional
        Each frame's session: the robust statistics are per session (default: one session).
    frame : (N,) array_like of int, optional
        Each frame's number in its session (default: the row), for the temporal rules; rows
        of a session are in frame order.
    marked_occluded : (N,) array_like of bool, optional
        Frames a person marked occluded: occluded, and kept out of the statistics.
    options : GateOptions, optional

    Returns
    -------
    result : GateResult
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: threads only wait on each other
        return _run_gates(features, landmarks, status, confidence, frame_size, layout=layout, session=session,
                          frame=frame, marked_occluded=marked_occluded, options=options)


def _run_gates(features, landmarks, status, confidence, frame_size, *, layout, session, frame, marked_occluded,
               options) -> GateResult:
    opts = GateOptions() if options is None else options
    if not isinstance(opts, GateOptions):
        raise ValueError(f"options: expected GateOptions or None, got {type(opts).__name__}")
    F = np.asarray(features, np.float64)
    L = np.asarray(landmarks, np.float64)
    n = len(F)
    if F.ndim != 2 or F.shape[1] != feature_size(layout):
        raise ValueError(f"features: expected an (N, {feature_size(layout)}) array, got shape {F.shape}")
    if L.shape[:1] != (n,) or L.ndim != 3:
        raise ValueError(f"landmarks: expected ({n}, P, 2), got shape {L.shape}")
    _check_points(L, layout)
    st = _per_frame("status", status, n, integer=True)
    conf = _per_frame("confidence", confidence, n)
    sess = np.zeros(n, int) if session is None else _per_frame("session", session, n, integer=True)
    frames = np.arange(n) if frame is None else _per_frame("frame", frame, n, integer=True)
    marked = np.zeros(n, bool) if marked_occluded is None else _per_frame("marked_occluded", marked_occluded, n,
                                                                          integer=True) != 0
    size = np.broadcast_to(_frame_sizes(frame_size, n), (n, 2))
    values = {g: np.full(n, np.nan) for g in GATES}
    failed = {g: np.zeros(n, bool) for g in GATES}
    has = np.isfinite(L).all(axis=(1, 2))
    values["status"] = st.astype(np.float64)
    failed["status"] = ~np.isin(st, _STATUS_USABLE) | ~has
    values["confidence"] = conf
    failed["confidence"] = (st == 2) & (np.nan_to_num(conf, nan=1.0) < opts.min_confidence) & ~failed["status"]
    clampedL, clamped = L.copy(), np.zeros(n, bool)
    iod = layout.frame_points(np.where(has[:, None, None], L, 0))["iod"]
    for s_id in np.unique(sess):
        rows = np.flatnonzero((sess == s_id) & has)
        if len(rows):
            cl, dist, c, d = clamp_outside(L[rows], tuple(size[rows[0]]), margin=opts.outside_margin, iod=iod[rows])
            clampedL[rows], clamped[rows] = cl, c
            values["outside"][rows], failed["outside"][rows] = dist, d
    base = ~failed["status"] & ~failed["outside"] & np.isfinite(F).all(1)
    for s_id in np.unique(sess):
        rows = np.flatnonzero((sess == s_id) & base)
        _session_gates(F[rows], L[rows], rows, frames[rows], marked[rows], values, failed, opts)
    failed["occlusion"] |= marked & has
    ok = base & ~failed["occlusion"] & ~failed["blur"] & ~failed["pose"] & ~failed["confidence"]
    _duplicates(F, L, ok, sess, values, failed, opts)
    return GateResult(values=values, failed=failed, clamped=clamped, landmarks=clampedL, options=opts)


def _check_points(L: np.ndarray, layout: FaceLayout) -> None:
    """Landmarks ``(..., P, 2)`` of the layout's ``P`` points, or a ``ValueError`` naming ``landmarks``."""
    if L.shape[-2:] != (layout.n_points, 2):
        raise ValueError(f"landmarks: expected {layout.n_points} (x, y) points a frame (the layout's), got shape "
                         f"{L.shape}")


def _per_frame(name: str, value, n: int, *, integer: bool = False) -> np.ndarray:
    """``value`` as one number per frame ``(n,)`` (whole numbers as int64 with ``integer``), or a ``ValueError``."""
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers (one per frame), got {type(value).__name__}") from None
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},) (one per frame), got {a.shape}")
    whole = np.isfinite(a) & (a == np.round(a))
    if integer and not whole.all():
        raise ValueError(f"{name}: expected whole numbers, got {a[~whole][0]!r}")
    return a.astype(np.int64) if integer else a


def _frame_sizes(frame_size, n: int) -> np.ndarray:
    """``frame_size`` as ``(2,)`` or ``(n, 2)`` positive finite ``(W, H)``, or a ``ValueError`` naming it."""
    try:
        size = np.asarray(frame_size, np.float64)
    except (TypeError, ValueError):
        size = np.full(1, np.nan)
    if size.shape not in ((2,), (n, 2)) or not (np.isfinite(size) & (size > 0)).all():
        raise ValueError(f"frame_size: expected a positive (W, H) or ({n}, 2) of them, got {frame_size!r:.80}")
    return size


def _session_gates(F, L, rows, times, marked, values, failed, opts: GateOptions) -> None:
    """The robust gates (blur, pose, lighting, occlusion) of one session's measured frames."""
    if len(rows) < 5:
        return
    s = _slices()
    blur = F[:, s["blur"]] * (-1, 1)  # low sharpness, high imbalance
    zb = _one_sided(blur, floor=(0.08, 0.08))
    values["blur"][rows] = zb.max(1)
    failed["blur"][rows] = values["blur"][rows] > opts.blur
    dev = np.abs(F[:, s["pose"]] - np.nanmedian(F[:, s["pose"]], axis=0))
    values["pose"][rows] = (dev / _POSE_TOLERANCE).max(1)
    failed["pose"][rows] = values["pose"][rows] > opts.pose
    zl = robust_z(F[:, s["light"]], floor=(3.0, 2.0, 1.5, 1.5))
    values["lighting"][rows] = zl.max(1)
    failed["lighting"][rows] = values["lighting"][rows] > opts.lighting
    score = occlusion_scores(F[:, s["regions"]], L, times=times, pose=F[:, s["pose"]],
                             exclude=marked | failed["blur"][rows] | failed["pose"][rows])
    values["occlusion"][rows] = score
    failed["occlusion"][rows] = _hysteresis(score, opts.occlusion, opts.occlusion_low)


def _one_sided(x, *, floor) -> np.ndarray:
    """Robust z-scores of the excess above the median only (0 below it)."""
    x = np.asarray(x, np.float64)
    med = np.nanmedian(x, axis=0)
    mad = np.nanmedian(np.abs(x - med), axis=0)
    return np.maximum(x - med, 0) / np.maximum(_MAD * mad, floor)


def _hysteresis(score, high: float, low: float) -> np.ndarray:
    """Frames above ``high``, grown over consecutive rows above ``low``."""
    seed = score > high
    weak = score > min(low, high)
    out = seed.copy()
    for step in (1, -1):  # forward then backward sweeps
        order = range(len(score)) if step == 1 else range(len(score) - 1, -1, -1)
        prev = False
        for i in order:
            out[i] = out[i] or (prev and weak[i])
            prev = out[i]
    return out


def occlusion_scores(region_features, landmarks, *, times=None, pose=None, exclude=None, k: int = 15,
                     gap: int = 12, window: int = 50, n_iter: int = 2, trim: float = 0.8) -> np.ndarray:
    """Per-frame occlusion score: the largest robust Mahalanobis residual over the face regions.

    Each frame's region statistics are predicted from its shape: the median over the ``k``
    frames of the session whose aligned shapes are nearest (whitened PCA modes), at least
    ``gap`` frames away in time and at most one from each ``window`` frames (so a long stretch
    of occlusion, a hand held under the chin for seconds, does not predict itself: its own
    frames are the nearest shapes), taken from the frames that look clear (``n_iter`` rounds,
    each keeping the ``trim`` share of the pool that scores lowest). The residual's Mahalanobis
    distance per region (its covariance winsorised at 3 MADs per statistic, so that the
    occluded frames do not widen it) is divided by its 90th percentile over the pool, so that
    a region that varies with expression (eyes, chin) weighs less than one that should not
    (nose, cheeks): a clear frame scores ~1 or less. A shape the session rarely shows (its
    neighbours ``rarity`` times farther than a typical frame's) is predicted less well: its
    score is divided by ``sqrt(rarity)``. A hand, a cup or hair over a region makes it large
    even when the person's own appearance model has learnt it, because the shape does not
    predict it.

    Parameters
    ----------
    region_features : (N, R * D) array_like
        The region part of :func:`frame_features` (finite: leave frames without it out).
    landmarks : (N, P, 2) array_like
        The frames' landmarks.
    times : (N,) array_like of int, optional
        Frame numbers (default ``0..N-1``).
    pose : (N, 4) array_like, optional
        Roll, log scale and the out-of-plane proxies (the pose part of :func:`frame_features`):
        neighbours are then also near in pose and scale (the background beside the jaw, the
        sharpness of a small face).
    exclude : (N,) bool array_like, optional
        Frames never in the pool (marked occluded, blurred...).
    k, gap, window, n_iter, trim : optional
        Neighbours (at least 1), their least distance in frames, the frames of a window giving one neighbour
        at most (0: no limit), pool rounds (0 to 100), the share of the pool kept each round (in (0, 1]).

    Returns
    -------
    score : (N,) float64 ndarray
    """
    k, gap, window, n_iter, trim = _occlusion_options(k, gap, window, n_iter, trim)
    X = _finite_rows("region_features", region_features, landmarks)
    n = len(X)
    t = np.arange(n) if times is None else _per_frame("times", times, n, integer=True)
    S = _shape_descriptor(landmarks, np.arange(n))
    if pose is not None:
        P = np.asarray(pose, np.float64)
        S = np.hstack([S, (P - np.median(P, 0)) / np.maximum(_MAD * np.median(np.abs(P - np.median(P, 0)), 0),
                                                              _POSE_TOLERANCE / 4)])
    pool = np.ones(n, bool) if exclude is None else _per_frame("exclude", exclude, n, integer=True) == 0
    R = len(REGIONS)
    score, dist = np.zeros(n), np.ones(n)
    for _ in range(n_iter + 1):
        if pool.sum() < k + 2:
            break
        pred, dist = _neighbour_median(S, X, t, pool, k=k, gap=gap, window=window)
        per_region = _region_mahalanobis(X - pred, pool, R)
        score = (per_region / np.quantile(per_region[pool], _REGION_QUANTILE, axis=0)).max(1)
        pool = pool & (score <= np.quantile(score[pool], trim))
    rarity = dist / max(float(np.median(dist)), 1e-12)  # a shape the session rarely shows is predicted less well
    return score / np.sqrt(np.maximum(rarity, 1.0))


def _finite_rows(name: str, features, landmarks) -> np.ndarray:
    """``features`` as a finite (N, D) float64 array, one row per frame of ``landmarks``, or a ``ValueError``
    (one NaN row would make every frame's score NaN)."""
    X = np.asarray(features, np.float64)
    if X.ndim != 2 or np.shape(landmarks)[:1] != X.shape[:1]:
        raise ValueError(f"{name}: expected (N, D), one row per frame of landmarks {np.shape(landmarks)}, got "
                         f"shape {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError(f"{name}: expected finite values, got NaN or infinite in "
                         f"{int((~np.isfinite(X).all(1)).sum())} rows (leave those frames out)")
    return X


def _occlusion_options(k, gap, window, n_iter, trim) -> tuple:
    """The options of :func:`occlusion_scores`, each checked (a ``ValueError`` naming it)."""
    return (check_number("k", k, integer=True, low=1), check_number("gap", gap, integer=True, low=0),
            check_number("window", window, integer=True, low=0),
            check_number("n_iter", n_iter, integer=True, low=0, high=100),
            check_number("trim", trim, low=0.0, high=1.0, inclusive=(False, True)))


def _neighbour_median(S, X, t, pool, *, k: int, gap: int, window: int = 0, block: int = 512) -> np.ndarray:
    """Per row, the median of ``X`` over its ``k`` nearest pool rows in ``S`` at least ``gap`` away in ``t``
    (one per ``window`` of ``t`` while there are enough), and the mean distance to them."""
    P = np.flatnonzero(pool)
    if len(P) > _MAX_POOL:  # evenly over time: the cost stays linear in the frames
        P = P[np.linspace(0, len(P) - 1, _MAX_POOL).round().astype(int)]
    Sp, XpT, tp = S[P], np.ascontiguousarray(X[P].T, np.float32), t[P]
    k = min(k, len(P) - 1)
    out, dist = np.empty_like(X), np.empty(len(S))
    for a in range(0, len(S), block):
        q = S[a:a + block]
        d = np.maximum((q * q).sum(1)[:, None] + (Sp * Sp).sum(1)[None] - 2 * q @ Sp.T, 0.0)
        d[np.abs(t[a:a + block, None] - tp[None]) < gap] = np.inf
        nn = _nearest_spread(d, tp // window, k) if window else np.argpartition(d, k, axis=1)[:, :k]
        near = XpT[:, nn]  # (D, block, k): the median (the middle one) along the last, contiguous axis
        out[a:a + block] = np.partition(near, k // 2, axis=2)[:, :, k // 2].T
        dist[a:a + block] = np.sqrt(np.take_along_axis(d, nn, axis=1)).mean(1)
    return out, np.nan_to_num(dist, nan=0.0, posinf=0.0)


def _nearest_spread(d, group, k: int, *, candidates: int = 4):
    """(B, k) columns of the ``k`` smallest of each row of ``d`` (B, M), the first of each ``group`` (M,) before
    any second one (among the ``candidates * k`` nearest)."""
    m = min(candidates * k, d.shape[1] - 1)
    near = np.argpartition(d, m, axis=1)[:, :m]
    near = np.take_along_axis(near, np.argsort(np.take_along_axis(d, near, axis=1), axis=1), axis=1)
    g = group[near]  # (B, m), nearest first: rank each among the earlier ones of its group
    order = np.argsort(g, axis=1, kind="stable")
    gs = np.take_along_axis(g, order, axis=1)
    pos = np.arange(m)
    start = np.maximum.accumulate(np.where(np.c_[np.ones(len(g), bool), gs[:, 1:] != gs[:, :-1]], pos, 0), axis=1)
    repeat = np.empty_like(order)
    np.put_along_axis(repeat, order, pos - start, axis=1)
    pick = np.argsort(repeat * m + pos, axis=1)[:, :k]
    return np.take_along_axis(near, pick, axis=1)


def _region_mahalanobis(resid, keep, n_regions: int, *, clip: float = 3.0) -> np.ndarray:
    """(N, R) robust Mahalanobis distances of each region's residuals, ~1 for a typical frame.

    Each statistic is scaled by its MAD and the covariance taken over the ``keep`` rows winsorised
    at ``clip`` (a long occluded stretch would otherwise widen it and hide itself).
    """
    n, d_all = resid.shape
    d = d_all // n_regions
    out = np.zeros((n, n_regions))
    for r in range(n_regions):
        E = resid[:, r * d:(r + 1) * d]
        med = np.median(E[keep], axis=0)
        Z = E - med
        Z = Z / np.maximum(_MAD * np.median(np.abs(Z[keep]), axis=0), 1e-6)
        C = np.cov(np.clip(Z[keep], -clip, clip), rowvar=False) + 1e-6 * np.eye(d)
        C = 0.9 * C + 0.1 * np.diag(np.diag(C))  # shrink towards the diagonal
        m2 = np.einsum("ij,jk,ik->i", Z, np.linalg.inv(C), Z)
        out[:, r] = np.sqrt(m2 / np.median(m2[keep]))
    return out


def appearance_vectors(features, landmarks, *, dims: int = GateOptions.duplicate_dims) -> np.ndarray:
    """Frames in a small whitened appearance space: ``dims`` aligned-shape modes and ``dims`` coarse-face modes.

    Parameters
    ----------
    features : (N, F) array_like
        :func:`frame_features` of the frames (finite; N >= 2).
    landmarks : (N, P, 2) array_like
        Their landmarks (finite).
    dims : int, optional
        1 to 64.

    Returns
    -------
    vectors : (N, <= 2 * dims) float64 ndarray
    """
    dims = check_number("dims", dims, integer=True, low=1, high=_MAX_DUPLICATE_DIMS)
    F = _finite_rows("features", features, landmarks)
    if len(F) < 2:
        raise ValueError(f"features: expected at least 2 frames, got {len(F)}")
    S = _shape_descriptor(landmarks, np.arange(len(F)), n_modes=dims)
    return np.hstack([S, _whitened_pca(F[:, _slices()["thumb"]], dims)])


def appearance_cells(vectors, side: float) -> np.ndarray:
    """Cells of side ``side`` around leaders: each row, in order, joins the first leader within ``side / 2``
    (in every coordinate) or leads a new cell (a fixed grid would cut a tight cluster in up to 2^D cells).

    Parameters
    ----------
    vectors : (N, D) array_like
    side : float

    Returns
    -------
    cell : (N,) int ndarray
        Each row's cell, numbered in order of first appearance.
    """
    A = np.asarray(vectors, np.float64)
    leaders = np.empty_like(A)
    cell = np.empty(len(A), np.int64)
    n_lead = 0
    for i, a in enumerate(A):
        if n_lead:
            d = np.abs(leaders[:n_lead] - a).max(1)
            j = int(np.argmin(d))
            if d[j] <= side / 2:
                cell[i] = j
                continue
        leaders[n_lead] = a
        cell[i] = n_lead
        n_lead += 1
    return cell


def _duplicates(F, L, ok, sess, values, failed, opts: GateOptions) -> None:
    """Thin near-identical frames (per session) to ``duplicate_max`` per appearance cell, spread in time."""
    for s_id in np.unique(sess):
        rows = np.flatnonzero((sess == s_id) & ok)
        if len(rows) <= opts.duplicate_max:
            continue
        A = appearance_vectors(F[rows], L[rows], dims=opts.duplicate_dims)
        cell_id = appearance_cells(A, opts.duplicate_cell)
        counts = np.bincount(cell_id)
        values["duplicate"][rows] = counts[cell_id]
        for c in np.flatnonzero(counts > opts.duplicate_max):
            members = rows[cell_id == c]
            keep = members[np.unique(np.linspace(0, len(members) - 1, opts.duplicate_max).round().astype(int))]
            failed["duplicate"][np.setdiff1d(members, keep)] = True

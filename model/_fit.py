"""Active Appearance Model fitting: inverse-compositional Lucas-Kanade, project-out, multi-resolution.

The fitter is person-specific and built for tracking speed:

* shape model ``s = A(q) (s0 + S p) + t(q)``: a global similarity ``q = (a, b, tx, ty)``
  (``A = [[1 + a, -b], [b, 1 + a]]``) over a PCA shape model orthogonal to the similarity
  directions of the mean, so that the pose and the deformation separate exactly (a
  :class:`model.ShapeModel` per level, aligned onto the level's reference shape);
* appearance: mean texture ``A0`` and a few PCA modes orthogonal to the constant texture
  (brightness) and to ``A0`` itself (contrast) (a :class:`model.TextureModel` per level, in
  float64, of the unnormalised grey levels), that whole subspace *projected out*: the error image is
  measured orthogonally to it, so the fit is invariant to lighting gain and bias and to the
  modelled appearance changes;
* image channels (``FitterOptions.features``): at the finest level, the grey levels and their
  gradient normalised by its local RMS (feature-based AAMs), each channel with its own constant
  projected out, the texture laid out channel after channel; the gradient is turned from the image's
  axes into the reference frame's by the pose's rotation, so that a head tilted as no training frame
  is leaves the texture as it is; a fit near a given shape (tracking) resizes the image region where
  the face is smaller or larger than every training face (``FitterOptions.scale_band``), so that the
  pixel-sized smoothing, boxes and reference frames see a face leaning back or forward as they saw the
  training faces;
* inverse-compositional updates: the steepest-descent images ``grad(A0) dW/d(q, p)``, projected out,
  and the inverse of their Hessian are precomputed once per level, so that an iteration costs one
  sparse ``(M, P)`` product (the image positions of the M reference pixels), one ``cv2.remap`` of
  the M pixels and one ``(n, M)`` matrix-vector product;
* the composition ``W(q, p) o W(dq, dp)^-1`` is made on the mesh vertices (Matthews & Baker 2004:
  each vertex moved by the mean affine map of its triangles), then projected back onto the model;
* a pyramid of levels (coarse to fine), each with its own reference frame sized to the face at
  that image scale, and an optional ring of pixels just outside the face outline so that the
  contrast of the face against the background pins the outline points;
* an optional robust (Huber) reweighting at the finest level, and an occlusion-robust fit at every
  level (``robust="all"``: the appearance fitted by reweighted least squares with Cauchy weights of
  each pixel's local error energy, so a hand is neither projected onto the modes nor spread over the
  other pixels); per-point confidences (the pixel weights around each mesh vertex);
* weighted training samples (``weights=``: e.g. tracked frames added below a person's);
* the options and their defaults (those of tracking): :class:`FitterOptions`.

The fitter is trained from images and landmarks, not from an :class:`model.AppearanceModel`: its
levels need their own reference frames (one per octave, with the ring) and textures sampled there
without photometric normalisation, which a single-frame appearance model does not hold; the two
share the model classes instead.

References: Matthews & Baker, "Active Appearance Models Revisited", IJCV 60(2), 2004;
Tzimiropoulos & Pantic, "Optimization problems for fast AAM fitting in-the-wild", ICCV 2013;
Antonakos, Alabort-i-Medina, Tzimiropoulos & Zafeiriou, "Feature-based Lucas-Kanade and Active
Appearance Models", IEEE TIP 24(9), 2015.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse

from ._aam import ShapeModel, TextureModel, _errors_renamed
from ._checks import check_number
from ._pca import orthonormal_columns
from ._procrustes import generalized_procrustes
from ._warp import ReferenceFrame, _check_image, triangulate

__all__ = ["AAMFitter", "FitResult", "FitterOptions"]

SCHEMA_VERSION = 1
#: The image channels a fitter can fit (``FitterOptions.features``).
FEATURES = ("grey+gradients", "grey")
#: The axes the gradient channels are measured along (``FitterOptions.gradient_axes``).
GRADIENT_AXES = ("frame", "image")
#: Floor (grey levels per pixel) of the gradient's local RMS that normalises it: flat skin's noise
#: stays small instead of being blown up to unit orientation vectors.
GRADIENT_FLOOR = 4.0
#: ``cv2.remap`` samples at most SHRT_MAX pixels along a map's side: a level's pixels (sampled as one column,
#: those fitted and those read around them) stay under it.
_MAX_FRAME_PIXELS = 32767


@dataclass(frozen=True)
class FitterOptions:
    """Training and fitting options of :class:`AAMFitter`; the defaults are those of tracking.

    Change some with :meth:`replace` (or ``AAMFitter.from_estimate(..., n_shape=5)``).

    Attributes
    ----------
    levels : tuple of (int, float)
        Pyramid levels ``(octave, detail)``, coarse to fine: the image is downsampled by
        ``2**octave`` and the reference frame is ``detail`` times the face's size at that octave (an integer
        octave >= 0, a detail in (0, 1]: a frame larger than the face holds no more of it).
    n_shape : int
        Maximum number of shape PCA modes (at least 1; at most ``N - 1`` are found).
    n_appearance : int
        Maximum number of appearance PCA modes (0: the mean texture alone).
    ring : int
        Width in reference pixels of the band outside the face outline that is fitted too (at most 32).
    blur : float
        Gaussian sigma (pixels, at most 64) applied to each image before its pyramid is built.
    gradient_sigma : float
        Gaussian sigma (pixels, at most 64) smoothing the template before its gradient (0: none).
    max_iter : tuple of int
        Iteration caps, one per level (an int is repeated for every level).
    tol : float
        Stop a level when no vertex moves more than this (image pixels of its octave).
    clamp : float
        Shape parameters are clipped to ``+- clamp`` standard deviations.
    min_mode_std : float
        Floor of each shape mode's standard deviation, as a fraction of the face's RMS radius per
        point. A few annotated frames under-estimate how far the minor modes vary (20 frames without
        a laugh or a tilt vary by 0.05% of the face along modes that a laugh moves by 6%), and a clip at
        ``clamp`` of that estimate keeps the unseen expression out of reach; the floor bounds the clip
        and the Mahalanobis distance (:attr:`FitResult.shape_distance`) from below (0: none).
    robust : bool
        Huber reweighting of the residual at the finest level (slower).
    features : {"grey+gradients", "grey"}
        The image channels the finest level fits: the grey levels and their gradient (x, y), smoothed by
        ``feature_sigma`` and divided by its RMS over a box 6 sigma wide, as in feature-based AAMs
        (Antonakos et al. 2015); or the grey levels alone. The normalised gradient changes less than the
        grey levels do with an expression the training frames lack (teeth, creases, shading), so the
        model explains the right shape better on such frames. The coarser levels fit the grey levels
        alone (with the gradients there too, fits are no better: docs/tracking.md).
    feature_sigma : float
        Gaussian sigma (pixels of each octave, at most 64) of the gradients.
    feature_weight : float
        Scale of the normalised gradient channels against the grey levels (their RMS is about 1).
    gradient_axes : {"frame", "image"}
        The axes the gradient channels are measured along: the reference frame's (the image's gradient
        turned by the pose's rotation, so that a tilt of the head changes none of the texture, as for the
        grey levels), or the image's x and y (the fitter before 2026-12-16: a head tilted 15 degrees further
        than the training frames fits with 30% more error, docs/tracking.md).
    scale_band : float
        A fit near a given shape (``AAMFitter.prepare(image, around=shape)``, as in tracking) resizes the
        image region where the face is smaller or larger than every training face by more than this
        factor (log2: 0.1 is 7%; ``inf``: never, the fitter before 2026-12-16), to the nearest training
        size. The smoothing and the boxes of the gradient channels, the blur and the reference frames are
        in pixels: a face that leans back from the camera to 0.7 of the training faces' size fits with
        26% more error otherwise. A face within the training sizes is fitted as it is.
    """

    levels: tuple = ((2, 1.0), (1, 1.0), (0, 0.6))
    n_shape: int = 10
    n_appearance: int = 18
    ring: int = 2
    blur: float = 0.7
    gradient_sigma: float = 0.0
    max_iter: tuple = (8, 4, 3)
    tol: float = 0.05
    clamp: float = 3.0
    min_mode_std: float = 0.03
    robust: bool = False
    features: str = "grey+gradients"
    feature_sigma: float = 2.0
    feature_weight: float = 40.0
    gradient_axes: str = "frame"
    scale_band: float = 0.1

    def __post_init__(self):
        levels = _checked_levels(self.levels)
        caps = _iteration_caps(self.max_iter, len(levels))
        for name in _OPTION_RANGES:
            _check_option(name, getattr(self, name))
        if not isinstance(self.robust, (bool, np.bool_)):
            raise ValueError(f"robust: expected True or False, got {self.robust!r}")
        if self.features not in FEATURES:
            raise ValueError(f"features: expected one of {', '.join(map(repr, FEATURES))}, got {self.features!r}")
        if self.gradient_axes not in GRADIENT_AXES:
            raise ValueError(f"gradient_axes: expected one of {', '.join(map(repr, GRADIENT_AXES))}, got "
                             f"{self.gradient_axes!r}")
        object.__setattr__(self, "levels", levels)
        object.__setattr__(self, "max_iter", caps)

    def replace(self, **changes) -> "FitterOptions":
        """A copy with some options changed (``TypeError`` for a name that is not an option)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """``{option: value}`` of every option."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


#: The numeric options of :class:`FitterOptions`: ``(integer, lower bound, bound allowed, upper bound)``. The
#: smoothing sigmas are in pixels (a wider Gaussian only blurs the face away, and slowly); the ring's band and the
#: frame it widens stay within OpenCV's remap limits. Only ``scale_band`` may be infinite (never resize).
_OPTION_RANGES = {
    "n_shape": (True, 1, True, np.inf), "n_appearance": (True, 0, True, np.inf), "ring": (True, 0, True, 32),
    "blur": (False, 0.0, True, 64.0), "gradient_sigma": (False, 0.0, True, 64.0), "tol": (False, 0.0, False, np.inf),
    "clamp": (False, 0.0, False, np.inf), "min_mode_std": (False, 0.0, True, np.inf),
    "feature_sigma": (False, 0.0, False, 64.0), "feature_weight": (False, 0.0, False, np.inf),
    "scale_band": (False, 0.0, True, np.inf),
}


def _check_option(name: str, value):
    """``value`` of the numeric option ``name`` of :class:`FitterOptions` (or of a call's own ``clamp``), refused
    naming it where it is of the wrong type or out of the option's range (:data:`_OPTION_RANGES`)."""
    integer, low, inclusive, high = _OPTION_RANGES[name]
    band = name == "scale_band"
    return check_number(name, value, integer=integer, low=low, high=high, inclusive=(inclusive, True), infinite=band,
                        kind="a log2 factor (inf: never resize)" if band else None)


def _checked_levels(levels) -> tuple:
    """``levels`` as ``((octave, detail), ...)``: a non-empty sequence of pairs, each octave an integer >= 0 and
    each detail in (0, 1] (a reference frame larger than the face holds no more of it); refused naming it."""
    pairs = list(levels) if np.iterable(levels) and not isinstance(levels, str) else []
    if not pairs or any(isinstance(p, str) or not np.iterable(p) or len(p) != 2 for p in pairs):
        raise ValueError(f"levels: expected a non-empty sequence of (octave, detail) pairs, got {levels!r}")
    return tuple((check_number("levels", o, integer=True, low=0, kind="(octave, detail) pairs with an octave"),
                  check_number("levels", d, low=0.0, high=1.0, inclusive=(False, True),
                               kind="(octave, detail) pairs with a detail")) for o, d in pairs)


def _iteration_caps(max_iter, n_levels: int) -> tuple:
    """``max_iter`` as one positive integer cap per level (an integer: the same at every level), refused
    naming it."""
    caps = max_iter if np.iterable(max_iter) else [max_iter] * n_levels
    if isinstance(caps, str) or len(caps) != n_levels:
        raise ValueError(f"max_iter: expected {n_levels} positive caps (one per level) or one for every level, "
                         f"got {max_iter!r}")
    return tuple(check_number("max_iter", c, integer=True, low=1) for c in caps)


@dataclass(frozen=True)
class FitResult:
    """The result of one :class:`AAMFitter` call.

    Attributes
    ----------
    shape : (P, 2) ndarray
        Fitted landmarks in image pixels ``(x, y)``.
    params : (k,) ndarray
        Shape parameters of the finest level, in units of their standard deviation.
    pose : (2, 3) ndarray
        Similarity from the model's (unit-norm, centred) mean shape to the image.
    residual : float
        Fraction of the warped grey levels' variance (after removing their mean) that the appearance
        subspace does not explain, at the finest level: 0 is a perfect fit, ~1 no face (1 where the
        texture has under a quarter of the mean texture's contrast).
    n_iter : int
        Iterations made over all levels.
    converged : bool
        The last level's update fell below the tolerance before its iteration cap.
    shape_distance : float
        Mahalanobis norm of the shape parameters (``sqrt(sum((p / sigma)**2))``); large values mean a
        shape outside the model's bounds.
    point_confidence : (P,) ndarray
        Per point, in ``[0, 1]``: the mean robust (Huber) weight of the finest level's pixels around it
        (1: its texture is what the model expects; low: something the model cannot explain covers it,
        e.g. an occluder).
    inlier_residual : float
        Of a fit with ``robust="all"``: the residual over the inlier pixels (their robust weights); NaN
        otherwise.
    """

    shape: np.ndarray
    params: np.ndarray
    pose: np.ndarray
    residual: float
    n_iter: int
    converged: bool
    shape_distance: float
    point_confidence: np.ndarray = None
    inlier_residual: float = float("nan")


def _to_grey_float(image, name="image") -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    elif img.ndim != 2:
        raise ValueError(f"{name}: expected a (H, W) grey or (H, W, 3) BGR image, got shape {img.shape}")
    _check_image(img, name)
    return img.astype(np.float32, copy=False)


def _face_sizes(shapes) -> np.ndarray:
    """The size of each face ``(N,)``: the norm of its centred landmarks, of ``shapes`` ``(N, P, 2)`` (pixels)."""
    s = np.asarray(shapes, np.float64)
    cen = s - s.mean(axis=1, keepdims=True)
    return np.sqrt((cen ** 2).sum(axis=(1, 2)))


def _rotated(points) -> np.ndarray:
    """``points`` ``(P, 2)`` turned by 90 degrees about the origin."""
    return np.stack([-points[:, 1], points[:, 0]], axis=1)


def _to_size(grey, size, target, band):
    """``grey`` (H, W) resized by ``target / size`` (area averaging to shrink), where that factor's log2
    exceeds ``band`` in magnitude (``inf``: never); ``(image, (x, y) scale)``, the scale of whole pixels."""
    f = float(target) / float(size) if size > 0 else 1.0
    if not np.isfinite(float(band)) or abs(np.log2(f)) <= float(band):
        return grey, (1.0, 1.0)
    h, w = grey.shape
    dst = (max(1, round(w * f)), max(1, round(h * f)))
    out = cv2.resize(grey, dst, interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
    return out, (dst[0] / w, dst[1] / h)


def _pyramid(img: np.ndarray, n: int, options: "FitterOptions") -> list[np.ndarray]:
    """The grey image ``img`` at octaves 0 to ``n - 1``; at the finest level's octave, the fitted channels
    (:func:`_channels`)."""
    if options.blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), options.blur)
    out = [img]
    for _ in range(n - 1):
        out.append(cv2.pyrDown(out[-1]))
    finest = options.levels[-1][0]
    return [_channels(level, options) if octave == finest else level for octave, level in enumerate(out)]


def _channels(grey: np.ndarray, options: "FitterOptions") -> np.ndarray:
    """The image channels a fit samples: ``grey`` (H, W) float32 itself, or (H, W, 3) float32 with its
    gradient (x, y), of the image smoothed by ``feature_sigma``, divided by its RMS over a box 6 sigma wide
    (floored at GRADIENT_FLOOR grey levels a pixel) and times ``feature_weight``."""
    if options.features == "grey":
        return grey
    sigma = float(options.feature_sigma)
    width = 2 * int(np.ceil(3.0 * sigma)) + 1  # the Gaussian cut at 3 sigma; the RMS over a box as wide
    smooth = cv2.GaussianBlur(grey, (width, width), sigma)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)  # OpenCV's own loops, in place where it can: the function a fifth faster than numpy
    energy = cv2.boxFilter(cv2.multiply(mag, mag, dst=mag), -1, (width, width))
    energy += (8.0 * GRADIENT_FLOOR) ** 2  # Sobel: 8 x the slope
    k = float(options.feature_weight) / cv2.sqrt(energy, dst=energy)
    return cv2.merge([grey, cv2.multiply(gx, k, dst=gx), cv2.multiply(gy, k, dst=gy)])


def _similarity_basis(s0: np.ndarray) -> np.ndarray:
    """Orthonormal (2P, 4) basis of the similarity motions of ``s0`` (centred)."""
    P = s0.shape[0]
    rot = _rotated(s0)
    tx = np.tile([1.0, 0.0], (P, 1))
    ty = np.tile([0.0, 1.0], (P, 1))
    B = np.stack([s0.ravel(), rot.ravel(), tx.ravel(), ty.ravel()], axis=1)
    q, _ = np.linalg.qr(B)
    return q


def _extrapolated_barycentric(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray):
    """Triangle (the one the point is least outside of) and barycentric weights (may be < 0)."""
    from ._warp import _barycentric

    lam = _barycentric(points, vertices, triangles)  # (N, T, 3)
    t = np.argmax(lam.min(axis=-1), axis=1)
    return t, lam[np.arange(len(points)), t]


class _Pyramid(list):
    """The fitted channels (float32, (H, W) or (H, W, C)) by octave, of the image region whose top-left pixel
    is ``offset``, resized by ``scale`` (pyramid pixels per image pixel along x and y)."""

    def __init__(self, levels, offset=(0, 0), scale=(1.0, 1.0)):
        super().__init__(levels)
        self.offset = np.asarray(offset, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self._resized = bool(np.any(self.scale != 1.0))

    def from_image(self, points) -> np.ndarray:
        """Image coordinates ``(..., 2)`` -> this pyramid's octave 0 (pixel centres kept aligned)."""
        s = np.asarray(points, np.float64) - self.offset
        return (s + 0.5) * self.scale - 0.5 if self._resized else s

    def to_image(self, points) -> np.ndarray:
        """Octave-0 coordinates ``(..., 2)`` of this pyramid -> the image's."""
        s = np.asarray(points, np.float64)
        return ((s + 0.5) / self.scale - 0.5 if self._resized else s) + self.offset


def _level_frame(shapes, *, detail, s0_unit, triangles, ring) -> ReferenceFrame:
    """The reference frame of a pyramid level: the unit mean shape ``s0_unit`` at the training faces' mean
    size (the norm of the centred shapes) times ``detail``, with a margin for the ``ring``."""
    unit = s0_unit * (float(_face_sizes(shapes).mean()) * float(detail))
    extent = float((unit.max(0) - unit.min(0)).max())
    margin = int(ring) + 3
    return ReferenceFrame.from_shape(unit, size=int(round(extent)) + 2 * margin + 1, triangles=triangles,
                                     margin=margin)


def _pixel_masks(frame, *, ring) -> tuple[np.ndarray, np.ndarray]:
    """``(fit_mask, ext_mask)`` (H, W) bool: the fitted pixels (the frame's interior dilated by ``ring``
    pixels) and those with 2 more pixels around them."""
    inner = frame.mask
    k = 2 * int(ring) + 1
    fit_mask = cv2.dilate(inner.astype(np.uint8), np.ones((k, k), np.uint8)) > 0 if ring > 0 else inner
    return fit_mask, cv2.dilate(fit_mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0


def _barycentric_basis(frame, grid) -> scipy.sparse.csr_matrix:
    """``(M, P)`` sparse: each pixel of ``grid`` ((M, 2) x, y) as barycentric weights of the mesh vertices,
    its own triangle's inside the frame, the nearest triangle's extrapolated outside it."""
    xs, ys = grid[:, 0].astype(np.int64), grid[:, 1].astype(np.int64)
    tri_idx = np.full(len(grid), -1, np.int64)
    bary = np.zeros((len(grid), 3))
    lin = np.full((frame.height, frame.width), -1, np.int64)
    lin[frame.pixels[:, 1], frame.pixels[:, 0]] = np.arange(frame.n_pixels)
    pos = lin[ys, xs]
    inside = pos >= 0
    tri_idx[inside] = frame.triangle_index[pos[inside]]
    bary[inside] = frame.barycentric[pos[inside]]
    out = ~inside
    if out.any():
        tri_idx[out], bary[out] = _extrapolated_barycentric(grid[out], frame.shape, frame.triangles)
    rows = np.repeat(np.arange(len(grid)), 3)
    basis = scipy.sparse.csr_matrix((bary.ravel(), (rows, frame.triangles[tri_idx].ravel())),
                                    shape=(len(grid), len(frame.shape)))
    basis.sum_duplicates()
    return basis


class _Level:
    """One pyramid level: reference frame, shape and appearance models, precomputed IC update.

    Attributes
    ----------
    shape_model : ShapeModel
        Aligned onto the level's reference shape ``s0``, orthogonal to its similarity motions (unit
        norm: ``S = shape_model.components.T``; ``sigma = sqrt(max(eigenvalues, min_mode_std**2)) * scale``,
        the modes' standard deviations in frame pixels, floored).
    texture_model : TextureModel
        Of the fitted pixels' channels (``n_channels``: the grey levels, and at the finest level their
        normalised gradient; channel after channel; no normalisation, float64), orthogonal to each
        channel's constant texture and to its mean ``A0``; ``U`` spans the constants, ``A0`` and its modes.
    S, sigma, U, R : ndarray
        What the Lucas-Kanade update reads of the models (besides the warp tables).
    steer : bool
        The gradient channels are turned into the frame's axes (``FitterOptions.gradient_axes``).
    """

    _GEOMETRY = ("frame", "s0", "scale", "n_points", "B", "B_ext", "n_pixels", "u", "_ext", "_grid")

    def __init__(self, images, shapes, *, octave, detail, s0_unit, triangles, options, geometry=None, weights=None):
        self.octave = int(octave)
        f = 2.0 ** -self.octave
        shapes = shapes * f  # image coordinates at this pyramid octave
        if geometry is not None:  # the reference frame and warp tables of another level (same mean)
            for name in self._GEOMETRY:
                setattr(self, name, getattr(geometry, name))
        else:
            self._build_geometry(shapes, detail=detail, s0_unit=s0_unit, triangles=triangles, ring=options.ring)
        self.n_channels = 1 if images[0].ndim == 2 else int(images[0].shape[2])
        self.steer = self.n_channels == 3 and options.gradient_axes == "frame"
        tex = self._training_textures(images, shapes)
        if weights is not None:  # weighted samples: each one's deviation from the weighted mean scaled
            shapes, tex = self._weighted(shapes, tex, np.asarray(weights, np.float64))
        self._build_models(shapes, tex, n_shape=options.n_shape, n_appearance=options.n_appearance,
                           min_mode_std=options.min_mode_std)
        grad = self._template_gradient(tex.mean(axis=0), options.gradient_sigma)
        self._precompute_update(grad)
        self._precompute_composition()

    def _build_geometry(self, shapes, *, detail, s0_unit, triangles, ring):
        """The level's reference frame, its centred shape ``s0`` and the fitted pixels' basis ``B`` (the
        frame's interior and a ``ring`` outside the outline; ``B_ext`` also the pixels around them that
        the template's gradient reads)."""
        frame = _level_frame(shapes, detail=detail, s0_unit=s0_unit, triangles=triangles, ring=ring)
        self.frame = frame
        c0 = frame.shape.mean(axis=0)
        self.s0 = frame.shape - c0  # centred reference shape, frame pixels
        self.scale = float(np.linalg.norm(self.s0))
        self.n_points = self.s0.shape[0]
        fit_mask, ext_mask = _pixel_masks(frame, ring=ring)
        ys, xs = np.nonzero(ext_mask)
        if len(ys) >= _MAX_FRAME_PIXELS:
            raise ValueError(f"levels: expected reference frames of under {_MAX_FRAME_PIXELS} pixels (OpenCV's remap "
                             f"limit), got {len(ys)} at octave {self.octave} (detail {detail}): lower the detail or "
                             "the ring, or fit the face an octave up")
        grid = np.stack([xs, ys], axis=1).astype(np.float64)
        B_ext = _barycentric_basis(frame, grid)
        is_fit = fit_mask[ys, xs]
        self.B = B_ext[np.flatnonzero(is_fit)].tocsr()
        self.B_ext = B_ext
        self.n_pixels = self.B.shape[0]
        self.u = grid[is_fit] - c0  # centred reference coordinates of the fitted pixels
        self._ext = (frame.height, frame.width, ext_mask, ys, xs, is_fit)
        self._grid = grid

    def _training_textures(self, images, shapes) -> np.ndarray:
        """Textures ``(N, C * M_ext)`` float32 of the training images at the extended pixels (exact warps),
        channel after channel."""
        tex = np.empty((len(images), self.n_channels * self.B_ext.shape[0]), np.float32)
        s0r = _rotated(self.s0)
        for i, (img, s) in enumerate(zip(images, shapes)):
            pts = np.asarray(self.B_ext @ s, np.float32)
            d = s - s.mean(axis=0)  # the shape's rotation from s0: the direction of (s0 . d, s0r . d)
            tex[i] = self._planar(cv2.remap(img, pts[:, 0:1], pts[:, 1:2], cv2.INTER_LINEAR,
                                            borderMode=cv2.BORDER_REPLICATE),
                                  float((self.s0 * d).sum()), float((s0r * d).sum()))
        return tex

    def _planar(self, sampled, a, b) -> np.ndarray:
        """``(M, 1[, C])`` samples of ``cv2.remap`` as one texture ``(C * M,)``, channel after channel,
        under a pose whose rotation is that of ``[[a, -b], [b, a]]``.

        The gradient channels are the image's (along its x and y axes): with
        ``FitterOptions.gradient_axes="frame"`` (:attr:`steer`) they are turned into the reference
        frame's axes here, so that a head tilted further than the training frames show leaves the
        texture as it is (as it leaves the grey levels).
        """
        n = float(np.hypot(a, b))
        if self.steer and n > 0:  # (gx, gy) along the image's axes -> along the frame's (a, b), (-b, a)
            c, s = a / n, b / n
            sampled = cv2.transform(sampled, np.array([[1, 0, 0], [0, c, s], [0, -s, c]], np.float32))
        return sampled.reshape(len(sampled), self.n_channels).T.ravel()

    def _per_pixel(self, values) -> np.ndarray:
        """The mean over the channels ``(M,)`` of per-channel values ``(C * M,)``."""
        return values.reshape(self.n_channels, -1).mean(axis=0)

    def _centred(self, tex) -> np.ndarray:
        """``tex`` (C * M,) float64 less each channel's mean."""
        planes = np.asarray(tex, np.float64).reshape(self.n_channels, -1)
        return (planes - planes.mean(axis=1, keepdims=True)).ravel()

    def _channel_constants(self) -> np.ndarray:
        """``(C, C * M)``: each channel's constant texture (brightness, and the gradients' bias)."""
        return np.kron(np.eye(self.n_channels), np.ones((1, self.n_pixels)))

    def _weighted(self, shapes, tex, weights):
        """Shapes (aligned onto the level's mean) and textures whose deviations from their weighted
        means are scaled by ``sqrt(w / mean(w))``: the PCA of these is the weighted PCA."""
        from ._aam import _aligned

        g = np.sqrt(weights / weights.mean())[:, None]
        ref = self.s0 / np.linalg.norm(self.s0)
        flat = _aligned(shapes, ref)[0].reshape(len(shapes), -1)
        flat = ref.ravel() + g * (flat - ref.ravel())
        t = tex.astype(np.float64)
        mean = np.average(t, axis=0, weights=weights)
        return flat.reshape(shapes.shape), (mean + g * (t - mean)).astype(np.float32)

    def _build_models(self, shapes, tex, *, n_shape, n_appearance, min_mode_std):
        """The level's :class:`ShapeModel` and :class:`TextureModel`, and what the fit reads of them."""
        s0 = self.s0
        with _errors_renamed(shapes="landmarks"):
            self.shape_model = ShapeModel.from_estimate(shapes, mean=s0, orthogonal_to=_similarity_basis(s0).T,
                                                        n_components=n_shape)
        fit_tex = np.ascontiguousarray(tex[:, np.tile(self._ext[5], self.n_channels)])
        a0 = fit_tex.astype(np.float64).mean(axis=0)
        constants = self._channel_constants()
        with _errors_renamed(textures="images"):
            self.texture_model = TextureModel.from_estimate(
                fit_tex, normalise="none", svd="exact", n_components=n_appearance,
                orthogonal_to=np.concatenate([constants, a0[None]]), dtype=np.float64, memory_limit=np.inf)
        self.S = self.shape_model.components.T  # (2P, k) orthonormal, orthogonal to the similarity
        # frame pixels; s0 has unit norm, so a per-point RMS of f times its RMS radius is a norm of f
        self.sigma = np.sqrt(np.maximum(self.shape_model.eigenvalues, float(min_mode_std) ** 2)) * self.scale
        self.n_shape = self.shape_model.n_components
        tm = self.texture_model
        self.A0 = tm.mean
        base = np.concatenate([constants, tm.mean[None]]).T
        self.U = orthonormal_columns(np.concatenate([base, tm.components.T], axis=1))  # (C * M, C + 1 + n_a)
        self._U32 = self.U.astype(np.float32)  # the per-frame errors in the textures' precision, as the update (R32)
        self._a0_std = float(self.A0[:self.n_pixels].std())  # of the grey levels
        self.n_appearance = tm.n_components

    def _template_gradient(self, a0_ext, gradient_sigma) -> np.ndarray:
        """Gradient ``(C * M, 2)`` of the mean texture in the reference frame, at the fitted pixels, channel
        after channel."""
        H, W, ext_mask, ys, xs, is_fit = self._ext
        fy, fx = ys[is_fit], xs[is_fit]
        if gradient_sigma > 0:  # the mask's own blur: the same for every channel
            wts = np.maximum(cv2.GaussianBlur(ext_mask.astype(np.float32), (0, 0), gradient_sigma), 1e-6)
        out = []
        for plane in np.asarray(a0_ext).reshape(self.n_channels, -1):
            img = np.zeros((H, W), np.float32)
            img[ys, xs] = plane
            if gradient_sigma > 0:
                img = cv2.GaussianBlur(img, (0, 0), gradient_sigma) / wts
                img[~ext_mask] = 0
            gy, gx = np.gradient(img.astype(np.float64))
            out.append(np.stack([gx[fy, fx], gy[fy, fx]], axis=1))
        return np.concatenate(out)

    def _precompute_update(self, grad) -> None:
        """Steepest-descent images ``grad(A0) dW/d(q, p)`` projected out, Hessian and update matrix."""
        P, M, n_s, u = self.n_points, self.n_pixels, self.n_shape, self.u
        JS = (self.B @ self.S.reshape(P, 2, n_s).reshape(P, 2 * n_s)).reshape(M, 2, n_s)  # dW/dp = B S
        Jq = np.zeros((M, 2, 4))
        Jq[:, 0, 0], Jq[:, 0, 1], Jq[:, 0, 2] = u[:, 0], -u[:, 1], 1
        Jq[:, 1, 0], Jq[:, 1, 1], Jq[:, 1, 3] = u[:, 1], u[:, 0], 1
        J = np.concatenate([Jq, JS], axis=2)  # (M, 2, 4 + k)
        SD = np.einsum("cmd,mdn->cmn", grad.reshape(-1, M, 2), J).reshape(-1, J.shape[2])  # channel after channel
        SD = SD - self.U @ (self.U.T @ SD)
        self.SD = SD
        self.H = SD.T @ SD
        self.R = np.linalg.solve(self.H, SD.T)  # (4 + k, M)
        self.R32 = self.R.astype(np.float32)
        # pixel positions in the reference frame are linear in p: u + G p (B reproduces affine maps)
        G = np.concatenate([JS[:, 0, :], JS[:, 1, :]], axis=0)  # (2M, k)
        self._G = np.ascontiguousarray(G, np.float32)
        self._u = np.ascontiguousarray(np.concatenate([u[:, 0], u[:, 1]]), np.float32)

    def _precompute_composition(self) -> None:
        """Per-triangle inverse edge matrices, vertex <- triangle averaging, vertex Jacobians."""
        s0, P, n_s, S = self.s0, self.n_points, self.n_shape, self.S
        tri = self.frame.triangles
        self.tri = tri
        E0 = np.stack([s0[tri[:, 1]] - s0[tri[:, 0]], s0[tri[:, 2]] - s0[tri[:, 0]]], axis=-1)  # (T, 2, 2)
        self.E0inv = np.linalg.inv(E0)
        Tn = tri.shape[0]
        inc = np.zeros((P, Tn))
        inc[tri[:, 0], np.arange(Tn)] = 1
        inc[tri[:, 1], np.arange(Tn)] = 1
        inc[tri[:, 2], np.arange(Tn)] = 1
        self.vavg = inc / inc.sum(axis=1, keepdims=True)
        Jqv = np.zeros((P, 2, 4))
        Jqv[:, 0, 0], Jqv[:, 0, 1], Jqv[:, 0, 2] = s0[:, 0], -s0[:, 1], 1
        Jqv[:, 1, 0], Jqv[:, 1, 1], Jqv[:, 1, 3] = s0[:, 1], s0[:, 0], 1
        self.Jv = np.concatenate([Jqv, S.reshape(P, 2, n_s)], axis=2).reshape(2 * P, 4 + n_s)
        self._s0n2 = float((s0 ** 2).sum())
        # vertex Jacobians of the piecewise-affine warp s0 -> shape are linear in the shape: K
        K = np.stack([self._vertex_jacobians(e.reshape(P, 2)).ravel() for e in np.eye(2 * P)], axis=1)
        self._KS = K @ S  # (4P, k): Jacobians at s0 + S p are I + (KS p)
        self._s0f = s0.ravel()
        self._s0r = _rotated(s0).ravel()

    def _vertex_jacobians(self, shape):
        """(P, 2, 2) mean affine map (s0 -> shape) of the triangles around each vertex."""
        tri = self.tri
        Ec = np.stack([shape[tri[:, 1]] - shape[tri[:, 0]], shape[tri[:, 2]] - shape[tri[:, 0]]], axis=-1)
        L = Ec @ self.E0inv  # (T, 2, 2)
        return (self.vavg @ L.reshape(-1, 4)).reshape(-1, 2, 2)

    # ------------------------------------------------------------------ pose/params <-> shape
    def project(self, shape):
        """(A (2, 2), t (2,), p (k,)) of an image shape at this level's octave."""
        mu = shape.mean(axis=0)
        d = (shape - mu).ravel()
        a = float(self._s0f @ d) / self._s0n2
        b = float(self._s0r @ d) / self._s0n2
        A = np.array([[a, -b], [b, a]])
        Ainv = np.array([[a, b], [-b, a]]) / (a * a + b * b)
        ref = d.reshape(-1, 2) @ Ainv.T
        p = self.S.T @ (ref.ravel() - self._s0f)
        return A, mu, p

    def shape_ref(self, p):
        return self.s0 + (self.S @ p).reshape(-1, 2)

    def sample(self, img, A, t, p):
        """Texture (C * M,) float32 of ``img`` (the level's channels) under the pose (A, t) and shape
        parameters p."""
        q = self._u + self._G @ p.astype(np.float32)
        M = self.n_pixels
        px, py = q[:M], q[M:]
        a, b = float(A[0, 0]), float(A[1, 0])
        mx = a * px - b * py + float(t[0])
        my = b * px + a * py + float(t[1])
        return self._planar(cv2.remap(img, mx.reshape(M, 1), my.reshape(M, 1), cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REPLICATE), a, b)

    def residual(self, tex, *, errors=None):
        """Fraction of the grey levels' variance (about their mean) outside the appearance subspace: the
        grey channel's part of :meth:`errors` (``errors``, when they are at hand), so that the failure
        tests' floors mean the same whatever channels are fitted."""
        M = self.n_pixels
        t = np.asarray(tex[:M], np.float64)
        c = t - t.mean()
        cc = float(c @ c)
        if cc < (0.25 * self._a0_std) ** 2 * M:
            return 1.0  # hardly any contrast (a blank or saturated region): not a face
        if errors is None and self.n_channels == 1:
            proj = self.U.T @ t
            return max(float(t @ t) - float(proj @ proj), 0.0) / cc
        e = (self.errors(tex) if errors is None else errors)[:M]
        return float(e @ e) / cc

    def errors(self, tex):
        """The texture's error ``(C * M,)`` float64 orthogonal to the appearance subspace."""
        t = np.asarray(tex, np.float32)
        return (t - self._U32 @ (self._U32.T @ t)).astype(np.float64)

    @staticmethod
    def huber_weights(e, k=1.5):
        """Huber weights (one per error) of errors ``e`` at ``k`` robust standard deviations (MAD)."""
        a = np.abs(e)
        sd = 1.4826 * float(np.median(a)) + 1e-6
        return np.minimum(1.0, k * sd / np.maximum(a, 1e-12))

    @staticmethod
    def cauchy_weights(e, k=2.385, sd=None):
        """Cauchy weights (one per error) of errors ``e`` at ``k`` standard deviations ``sd`` (default: from the
        lower quartile of ``|e|``, right with up to 3/4 outliers): an outlier's weight falls as the square
        of its error (an occluder hardly counts)."""
        if sd is None:
            sd = float(np.quantile(np.abs(e), 0.25)) / 0.3186
        return 1.0 / (1.0 + (e / (k * (sd + 1e-6))) ** 2)

    def _neighbourhood(self):
        """``(M, M)`` sparse mean over each fitted pixel's 5 x 5 neighbours in the reference frame."""
        if not hasattr(self, "_nbr"):
            u = np.round(self.u).astype(np.int64)
            u -= u.min(axis=0)
            W = int(u[:, 0].max()) + 1
            lin = u[:, 1] * W + u[:, 0]
            order = np.argsort(lin)
            rows, cols = [], []
            for dy in range(-2, 3):
                for dx in range(-2, 3):
                    q = lin + dy * W + dx
                    j = np.searchsorted(lin[order], q)
                    j = np.minimum(j, len(lin) - 1)
                    hit = lin[order][j] == q
                    rows.append(np.flatnonzero(hit))
                    cols.append(order[j[hit]])
            r, c = np.concatenate(rows), np.concatenate(cols)
            A = scipy.sparse.csr_matrix((np.ones(len(r)), (r, c)), shape=(self.n_pixels, self.n_pixels))
            self._nbr = scipy.sparse.diags(1.0 / np.asarray(A.sum(axis=1)).ravel()) @ A
        return self._nbr

    def occlusion_weights(self, e, *, sd=None, k=2.385):
        """Cauchy weights ``(C * M,)`` of the errors' local RMS (5 x 5 neighbourhoods, every channel): an
        occluder is a blob of large errors, so its pixels are rejected together where single noisy pixels
        are not; a pixel's channels share its weight. ``sd``: the error of a clean fit (default: from the
        errors themselves)."""
        local = np.sqrt(self._neighbourhood() @ self._per_pixel(e * e))
        return np.tile(self.cauchy_weights(local, k=k, sd=sd), self.n_channels)

    def robust_errors(self, tex, *, clean=None, weights=None, n_iter=2):
        """Errors and weights ``(C * M,)``: the appearance fitted by reweighted least squares, so an
        occluder is neither projected onto the modes nor spread over the other pixels
        (:meth:`occlusion_weights`).

        ``clean``: the residual of a clean fit of this face (the inliers' error scale: ``sqrt(clean)``
        times the texture's standard deviation). ``weights``: a previous iteration's, to start from
        (one reweighting then).
        """
        t = tex.astype(np.float64)
        sd = None if clean is None else float(np.sqrt(max(clean, 1e-6) * np.mean(self._centred(t) ** 2)))
        U = self.U
        if weights is None:
            w = self.occlusion_weights(t - U @ (U.T @ t), sd=sd)
        else:
            w, n_iter = weights, 1
        for _ in range(int(n_iter)):
            Uw = U * w[:, None]
            e = t - U @ np.linalg.solve(Uw.T @ U + 1e-9 * np.eye(U.shape[1]), Uw.T @ t)
            w = self.occlusion_weights(e, sd=sd)
        return e, w

    def inlier_residual(self, tex, e, w):
        """:meth:`residual` over the inlier pixels: errors ``e`` and weights ``w`` of :meth:`robust_errors`."""
        M = self.n_pixels
        t, e, w = np.asarray(tex[:M], np.float64), e[:M], w[:M]
        c = t - np.average(t, weights=w)
        cc = float(w @ (c * c))
        if cc < (0.25 * self._a0_std) ** 2 * float(w.sum()):
            return 1.0
        return float(w @ (e * e)) / cc

    def point_confidence(self, tex, weights=None, *, errors=None):
        """Per mesh vertex ``(P,)`` in ``[0, 1]``: the mean pixel weight around it.

        ``weights``: a robust fit's (:meth:`robust_errors`); otherwise the Cauchy weights of the plain
        errors' local energy at the scale of their RMS (cheap: no median; ``errors``: :meth:`errors` of
        ``tex``, when they are at hand).
        """
        if not hasattr(self, "_Bt"):
            self._Bt = self.B.T.tocsr()
            self._Bt_sum = np.maximum(np.asarray(self._Bt.sum(axis=1)).ravel(), 1e-12)
        # (clipped: the ring's pixels, extrapolated from their nearest triangle, weigh in with negative
        # barycentric weights, which can take a mean a little outside [0, 1])
        if weights is not None:
            return np.clip((self._Bt @ self._per_pixel(weights)) / self._Bt_sum, 0.0, 1.0)
        e2 = self._per_pixel((self.errors(tex) if errors is None else errors) ** 2)
        local = np.maximum((self._Bt @ e2) / self._Bt_sum, 0.0)  # mean squared error around each vertex
        k2 = 2.385 ** 2 * float(e2.mean()) + 1e-12
        return np.minimum(1.0, (1.0 + float(e2.mean()) / k2) / (1.0 + local / k2))  # 1 at the mean error

    def fit(self, img, shape, *, max_iter, tol, clamp, robust, clean=None):
        """Lucas-Kanade iterations at this level; returns (shape, A, t, p, n_iter, converged, texture,
        robust weights or None)."""
        A, t, p = self.project(shape)
        n = 0
        converged = False
        lim = clamp * self.sigma
        w = None
        for n in range(1, max_iter + 1):
            tex = self.sample(img, A, t, p)
            if robust:
                if robust == "all":  # robust appearance, occluder weights carried over the iterations
                    e, w = self.robust_errors(tex, clean=clean, weights=w)
                else:
                    e = self.errors(tex)
                    w = self.huber_weights(e)
                SDw = self.SD * w[:, None]
                dpq = np.linalg.solve(self.SD.T @ SDw, SDw.T @ e)
            else:
                dpq = self.R32 @ tex
            # compose W(q, p) o W(dq, dp)^-1 on the vertices: each vertex of the current shape moves
            # by the mean affine map of its triangles (linear in p: I + KS p) applied to the
            # first-order inverse increment
            delta = -(self.Jv @ dpq).reshape(-1, 2)  # W(dq,dp)^-1(s0) - s0
            Lp = (self._KS @ p).reshape(-1, 2, 2)
            dx, dy = delta[:, 0], delta[:, 1]
            new_ref = self.shape_ref(p) + delta
            new_ref[:, 0] += Lp[:, 0, 0] * dx + Lp[:, 0, 1] * dy
            new_ref[:, 1] += Lp[:, 1, 0] * dx + Lp[:, 1, 1] * dy
            A1, t1, p1 = self.project(new_ref @ A.T + t)
            if not (np.isfinite(p1).all() and np.isfinite(t1).all() and A1[0, 0] ** 2 + A1[1, 0] ** 2 > 1e-8):
                break  # degenerate update (e.g. the shape collapsed): keep the last valid state
            A, t, p = A1, t1, p1
            np.clip(p, -lim, lim, out=p)
            step = float(np.abs(delta).max()) * float(np.hypot(A[0, 0], A[1, 0]))
            if step < tol:
                converged = True
                break
        return self.shape_ref(p) @ A.T + t, A, t, p, n, converged, tex, (w if robust == "all" else None)


def _check_like(like, options: FitterOptions, n_points: int) -> None:
    """Refuse a ``like`` fitter (:meth:`AAMFitter.from_estimate`) whose reference frames and warp tables are not
    those of ``options``' levels and ring, for landmarks of ``n_points`` points."""
    if not isinstance(like, AAMFitter):
        raise ValueError(f"like: expected an AAMFitter, got {type(like).__name__}")
    if (like.options.levels, like.options.ring) != (options.levels, options.ring):
        raise ValueError(f"like: expected a fitter of these levels {options.levels} and ring {options.ring}, got "
                         f"levels {like.options.levels} and ring {like.options.ring}")
    if like.n_points != n_points:
        raise ValueError(f"like: expected a fitter of {n_points} points (the landmarks'), got {like.n_points}")


class AAMFitter:
    """Person-specific AAM fitter (inverse compositional, project-out, multi-resolution).

    Build with :meth:`from_estimate` from a few annotated images; call it on an image with an
    initial shape (for tracking: the previous frame's result).

    Attributes
    ----------
    levels : list
        The pyramid levels, coarse to fine (reference frame, shape and texture models, precomputed
        update).
    mean_shape : (P, 2) ndarray
        The Procrustes mean of the training shapes (centred, unit norm); ``FitResult.pose`` maps it
        into the image.
    triangles : (T, 3) ndarray of int
    options : FitterOptions
        The training options.
    face_sizes : (float, float) or None
        The smallest and the largest training face (:func:`_face_sizes`, image pixels): a fit near a given
        shape brings a face outside that range to its nearest end (``FitterOptions.scale_band``); None:
        never.
    """

    def __init__(self, levels, *, mean_shape, triangles, options: FitterOptions, face_sizes=None):
        self.levels = levels
        self.mean_shape = mean_shape
        self.triangles = triangles
        self.options = options
        self.face_sizes = None if face_sizes is None else (float(face_sizes[0]), float(face_sizes[1]))
        self.n_points = int(mean_shape.shape[0])

    @classmethod
    def from_estimate(cls, images, landmarks, *, options: FitterOptions | None = None, triangles=None,
                      like: "AAMFitter | None" = None, weights=None, **changes) -> "AAMFitter":
        """Train the fitter from annotated images.

        Parameters
        ----------
        images : sequence of (H, W) or (H, W, 3) uint8 arrays
            Training images (grey, or BGR).
        landmarks : (N, P, 2) array_like
            Their landmarks, ``(x, y)`` pixels; all finite; N >= 2.
        options : FitterOptions, optional
            Pyramid levels, numbers of modes, iteration caps... (default: ``FitterOptions()``).
        triangles : (T, 3) array_like of int, optional
            Triangulation of the mean shape (default: Delaunay without slivers).
        like : AAMFitter, optional
            Reuse this fitter's mean shape, triangulation and per-level reference frames and warp
            tables (the same levels, ring and number of points, else ``ValueError``): models of the
            same face from other frames, e.g. the held-out folds of a calibration.
        weights : (N,) array_like, optional
            Positive weight of each training image in the shape and appearance models (default: all
            alike), e.g. frames a tracker added below a person's.
        **changes
            Options changed from ``options`` (the fields of :class:`FitterOptions`: ``levels``,
            ``n_shape``, ``n_appearance``, ``ring``, ``blur``, ``gradient_sigma``, ``max_iter``,
            ``tol``, ``clamp``, ``robust``).

        Returns
        -------
        AAMFitter
        """
        L = np.asarray(landmarks, dtype=np.float64)
        if L.ndim != 3 or L.shape[2] != 2:
            raise ValueError(f"landmarks: expected an (N, P, 2) array, got shape {L.shape}")
        if not np.all(np.isfinite(L)):
            raise ValueError("landmarks: contains NaN or infinite coordinates")
        imgs = list(images)
        if len(imgs) != L.shape[0]:
            raise ValueError(f"images: expected {L.shape[0]} images (one per shape), got {len(imgs)}")
        if L.shape[0] < 2:
            raise ValueError(f"landmarks: expected at least 2 annotated images, got {L.shape[0]}")
        opts = (FitterOptions() if options is None else options).replace(**changes)
        if weights is not None:
            weights = np.asarray(weights, np.float64)
            if weights.shape != (L.shape[0],) or not np.all(np.isfinite(weights) & (weights > 0)):
                raise ValueError(f"weights: expected {L.shape[0]} positive weights (one per image), got "
                                 f"shape {weights.shape}")
        if like is not None:
            _check_like(like, opts, L.shape[1])
            s0_unit, tris = like.mean_shape, like.triangles
        else:
            with _errors_renamed(shapes="landmarks"):
                s0_unit = generalized_procrustes(L).mean
            tris = triangulate(s0_unit) if triangles is None else np.asarray(triangles, np.int32)
        n_oct = max(o for o, _ in opts.levels) + 1
        pyrs = [_pyramid(_to_grey_float(im, "images"), n_oct, opts) for im in imgs]
        built = [
            _Level([p[o] for p in pyrs], L, octave=o, detail=d, s0_unit=s0_unit, triangles=tris, options=opts,
                   geometry=None if like is None else like.levels[i], weights=weights)
            for i, (o, d) in enumerate(opts.levels)
        ]
        sizes = _face_sizes(L)
        return cls(built, mean_shape=s0_unit, triangles=tris, options=opts, face_sizes=(sizes.min(), sizes.max()))

    def __repr__(self) -> str:
        lv = ", ".join(f"octave {l.octave}: {l.n_pixels} px, {l.n_shape} shape / {l.n_appearance} appearance modes"
                       for l in self.levels)
        return f"AAMFitter({self.n_points} points; {lv})"

    # ------------------------------------------------------------------
    @property
    def n_octaves(self) -> int:
        return max(lv.octave for lv in self.levels) + 1

    def prepare(self, image, *, around=None, margin=0.6):
        """The image pyramid a fit samples (float32: grey, and the fitted channels at the finest level), reusable
        for several starts.

        Parameters
        ----------
        image : (H, W) or (H, W, 3) uint8
        around : (P, 2) array_like, optional
            Only the region around this shape (its box grown by ``margin`` times its size on each
            side) is prepared: faster, for fits that start near it.
        margin : float

        Returns
        -------
        _Pyramid
        """
        img = np.asarray(image)
        if img.ndim not in (2, 3):
            raise ValueError(f"image: expected a (H, W) grey or (H, W, 3) BGR image, got shape {img.shape}")
        ox = oy = 0
        if around is not None:
            s = np.asarray(around, dtype=np.float64)
            if s.shape != (self.n_points, 2) or not np.isfinite(s).all():
                raise ValueError(f"around: expected finite ({self.n_points}, 2) points, got shape {s.shape}"
                                 + (" with NaN or infinite values" if s.shape == (self.n_points, 2) else ""))
            lo, hi = s.min(axis=0), s.max(axis=0)
            pad = margin * (hi - lo).max() + 8
            step = 2 ** (self.n_octaves - 1)
            x0 = max(0, int(np.floor((lo[0] - pad) / step)) * step)
            y0 = max(0, int(np.floor((lo[1] - pad) / step)) * step)
            x1 = min(img.shape[1], int(np.ceil(hi[0] + pad)))
            y1 = min(img.shape[0], int(np.ceil(hi[1] + pad)))
            if x1 - x0 >= 4 * step and y1 - y0 >= 4 * step:
                img = img[y0:y1, x0:x1]
                ox, oy = x0, y0
        grey, scale = _to_grey_float(img), (1.0, 1.0)
        if around is not None:
            grey, scale = self._to_training_size(grey, float(_face_sizes(s[None])[0]))
        return _Pyramid(_pyramid(grey, self.n_octaves, self.options), (ox, oy), scale)

    def _to_training_size(self, grey, size):
        """``grey`` resized so that a face of ``size`` pixels has a size the training faces have: the
        nearest end of their range (:func:`_to_size`; none inside it)."""
        if self.face_sizes is None:
            return grey, (1.0, 1.0)
        return _to_size(grey, size, float(np.clip(size, *self.face_sizes)), self.options.scale_band)

    def _call_options(self, max_iter, start_level, robust, clean_residual, clamp) -> tuple:
        """:meth:`__call__`'s own options, each refused naming it where it is wrong; ``(iteration caps, start
        level, clamp)``, the trained ones for None."""
        o = self.options
        if not (robust is None or isinstance(robust, (bool, np.bool_)) or (isinstance(robust, str) and robust == "all")):
            raise ValueError(f"robust: expected True, False, 'all' or None, got {robust!r}")
        if clean_residual is not None:
            check_number("clean_residual", clean_residual, low=0.0)
        return (o.max_iter if max_iter is None else _iteration_caps(max_iter, len(self.levels)),
                check_number("start_level", start_level, integer=True, low=0, high=len(self.levels) - 1),
                o.clamp if clamp is None else _check_option("clamp", clamp))

    def inlier_residual(self, shape, *, pyramid, clean_residual=None) -> float:
        """The residual over the inlier pixels (as a ``robust="all"`` fit measures it) of ``shape`` as it
        is, at the finest level: to compare a plain fit with a robust one on the same terms.

        Parameters
        ----------
        shape : (P, 2) array_like
        pyramid : _Pyramid
            The result of :meth:`prepare` for the image.
        clean_residual : float, optional
            See :meth:`__call__`.
        """
        lv = self.levels[-1]
        f = 2.0 ** lv.octave
        A, t, p = lv.project(pyramid.from_image(shape) / f)
        tex = lv.sample(pyramid[lv.octave], A, t, p)
        e, w = lv.robust_errors(tex, clean=clean_residual)
        return lv.inlier_residual(tex, e, w)

    def __call__(self, image, initial_shape, *, max_iter=None, start_level=0, pyramid=None,
                 robust=None, clean_residual=None, clamp=None) -> FitResult:
        """Fit the model to ``image`` starting from ``initial_shape``.

        Parameters
        ----------
        image : (H, W) or (H, W, 3) uint8 array
            Grey or BGR image (ignored when ``pyramid`` is given).
        initial_shape : (P, 2) array_like
            Starting landmarks, image pixels.
        max_iter : int or sequence of int, optional
            Iteration caps per level, each >= 1 (an int: the same at every level; default: the trained ones).
        start_level : int
            Skip the first (coarsest) levels, e.g. when tracking from a close start (0 to the number of
            levels less one).
        pyramid : list of arrays, optional
            The result of :meth:`prepare` for this image.
        robust : bool or "all", optional
            Huber-reweighted residual at the finest level (default: the trained option); ``"all"``: at
            every level fitted, the appearance itself fitted robustly (Cauchy weights), the
            ``point_confidence`` and ``inlier_residual`` of those weights (an occluder then drags none
            of the levels).
        clean_residual : float, optional
            With ``robust="all"``: the residual of a clean fit of this face (a tracker's recent median),
            the scale that tells an occluder's errors from the inliers' (default: from each texture; >= 0).
        clamp : float, optional
            Shape parameters clipped to ``+- clamp`` standard deviations (default: the trained option; > 0),
            e.g. wider for a shape the few training frames do not span.

        Returns
        -------
        FitResult

        Raises
        ------
        ValueError
            An ``initial_shape`` of the wrong shape or not finite; an empty image, or a float one with NaN or
            infinite values; an option above of the wrong type or out of its range.
        """
        s = np.asarray(initial_shape, dtype=np.float64)
        if s.shape != (self.n_points, 2):
            raise ValueError(f"initial_shape: expected ({self.n_points}, 2), got shape {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("initial_shape: contains NaN or infinite coordinates")
        caps, start, clamp = self._call_options(max_iter, start_level, robust, clean_residual, clamp)
        pyr = self.prepare(image) if pyramid is None else pyramid
        if not isinstance(pyr, _Pyramid):
            pyr = _Pyramid(pyr)
        s = pyr.from_image(s)
        o = self.options
        robust_all = isinstance(robust, str)  # "all"
        robust_fine = o.robust if robust is None else bool(robust)
        n_total = 0
        converged = False
        last = len(self.levels) - 1
        A = t = p = None
        for li in range(start, len(self.levels)):
            lv = self.levels[li]
            f = 2.0 ** lv.octave
            shape_l, A, t, p, n, converged, tex, w = lv.fit(pyr[lv.octave], s / f, max_iter=caps[li], tol=o.tol,
                                                         clamp=clamp, clean=clean_residual,
                                                         robust="all" if robust_all else robust_fine and li == last)
            s = shape_l * f
            n_total += n
        lv = self.levels[last]
        f = 2.0 ** lv.octave
        plain = None if robust_all else lv.errors(tex)
        res = lv.residual(tex, errors=plain)  # of the last iteration's texture (the final update is below tol)
        inlier = float("nan")
        if robust_all:
            e, w = lv.robust_errors(tex, clean=clean_residual, weights=w)
            inlier = lv.inlier_residual(tex, e, w)
        s = pyr.to_image(s)
        pose = np.concatenate([A * (lv.scale * f) / pyr.scale[:, None], pyr.to_image(t * f)[:, None]], axis=1)
        sp = p / lv.sigma
        return FitResult(shape=s, params=sp, pose=pose, residual=res, n_iter=n_total, converged=bool(converged),
                         shape_distance=float(np.sqrt(sp @ sp)),
                         point_confidence=lv.point_confidence(tex, w if robust_all else None, errors=plain),
                         inlier_residual=inlier)

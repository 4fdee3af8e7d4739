"""Reference frame and piecewise-affine warps (image <-> reference frame).

A :class:`ReferenceFrame` is a shape (usually the Procrustes mean) placed in a small image, a
triangulation of its points and the mask of the pixels it covers. For every masked pixel the
triangle it lies in and its barycentric weights are computed once, so that sampling a texture
under any shape is a sparse ``(M, P)`` product (the image coordinates of every reference pixel)
followed by one bilinear remap.

Two back-ends sample the images: ``"opencv"`` (``cv2.remap``, default) and ``"kornia"``
(``kornia.geometry.transform.remap`` over a batch, torch on CPU or GPU). Both interpolate
bilinearly at the exact (float) coordinates with the border replicated; OpenCV returns the
image's type (uint8 samples rounded), kornia float32, so they agree within a grey level.

Conventions: points are ``(x, y)``, pixel centres at integer coordinates; images ``(H, W)`` or
``(H, W, C)``; textures ``(M,)`` or ``(M, C)`` float32 in the image's units (grey levels).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy import ndimage
from scipy.spatial import Delaunay

from ._checks import MAX_SIDE

__all__ = ["ReferenceFrame", "warp_to_reference", "warp_from_reference", "triangulate"]

SCHEMA_VERSION = 1
_BACKENDS = ("opencv", "kornia")
_REMAP_COLS = 32000  # cv2.remap needs map dimensions < 32767 (one row: no thread overhead)


# --------------------------------------------------------------------------- triangulation
def _angles(pts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Interior angles (T, 3) in degrees."""
    p = pts[tris]
    out = np.empty(tris.shape)
    for k in range(3):
        u = p[:, (k + 1) % 3] - p[:, k]
        v = p[:, (k + 2) % 3] - p[:, k]
        cos = np.sum(u * v, axis=1) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
        out[:, k] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return out


def _check_planar(pts: np.ndarray, name: str) -> None:
    """Refuse points ``(P, 2)`` that all lie on one line (or at one place): no triangle spans them."""
    centred = pts - pts.mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-9 * max(float(np.abs(centred).max()), 1e-300)) < 2:
        raise ValueError(f"{name}: expected points spanning a plane, got all {len(pts)} on one line")


def _boundary_mask(tris: np.ndarray) -> np.ndarray:
    """Triangles with at least one edge used by no other triangle."""
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, inv, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    single = (counts[inv.ravel()] == 1).reshape(3, -1)
    return single.any(axis=0)


def triangulate(points, *, min_angle: float = 8.0, outline=None) -> np.ndarray:
    """Delaunay triangulation of a shape, without boundary slivers.

    Parameters
    ----------
    points : (P, 2) array_like
        The shape (usually the mean shape).
    min_angle : float
        Triangles on the boundary whose smallest angle is below this (degrees) are dropped,
        repeatedly, as long as every point stays in some triangle.
    outline : (K,) array_like of int, optional
        Indices of a closed polygon (e.g. the face outline and brows); triangles whose centroid
        lies outside it are dropped.

    Returns
    -------
    triangles : (T, 3) ndarray of int32
        Counter-clockwise in ``(x, y)`` (positive signed area with y pointing down is not assumed).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise ValueError(f"points: expected a (P, 2) array with P >= 3, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: contains NaN or infinite coordinates")
    _check_planar(pts, "points")
    tris = Delaunay(pts).simplices.astype(np.int32)
    if outline is not None:
        from matplotlib.path import Path

        idx = np.asarray(outline, dtype=np.intp)
        poly = Path(pts[idx])
        keep = poly.contains_points(pts[tris].mean(axis=1))
        tris = tris[keep]
    if min_angle > 0:
        while True:
            small = _angles(pts, tris).min(axis=1) < min_angle
            cand = np.flatnonzero(small & _boundary_mask(tris))
            removed = False
            for t in cand[np.argsort(_angles(pts, tris[cand]).min(axis=1))]:
                rest = np.delete(tris, t, axis=0)
                if np.unique(rest).size == np.unique(tris).size:
                    tris = rest
                    removed = True
                    break
            if not removed:
                break
    return np.ascontiguousarray(tris)


def _edges(vertices: np.ndarray, triangles: np.ndarray) -> tuple:
    """The corners ``(T, 3, 2)`` of each triangle, its two edges from the first corner ``(T, 2)`` and their
    determinant ``(T,)`` (1e-12 for a degenerate triangle)."""
    p = vertices[triangles]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    return p, e1, e2, np.where(np.abs(det) < 1e-12, 1e-12, det)


def _barycentric(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N, T, 3) barycentric coordinates of ``points`` (N, 2) in every triangle of ``vertices`` (may be < 0; a
    degenerate triangle divides by 1e-12)."""
    p, e1, e2, det = _edges(vertices, triangles)
    d = points[:, None, :] - p[None, :, 0]  # (N, T, 2)
    l1 = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
    l2 = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
    return np.stack([1 - l1 - l2, l1, l2], axis=-1)


def _lowest_barycentric(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(G, T) the least barycentric coordinate of each of ``points`` ((G, 3) homogeneous) in each triangle of
    ``vertices`` (>= 0 inside it), as :func:`_barycentric`'s minimum: the second and third coordinates are affine
    in the point, so two (G, 3) x (3, T) products, without the (G, T, 3) array (3-4x faster on the ONNX
    export's grids)."""
    p, e1, e2, det = _edges(vertices, triangles)
    x0, y0 = p[:, 0, 0], p[:, 0, 1]
    second = np.stack([e2[:, 1], -e2[:, 0], y0 * e2[:, 0] - x0 * e2[:, 1]]) / det  # (3, T)
    third = np.stack([-e1[:, 1], e1[:, 0], x0 * e1[:, 1] - y0 * e1[:, 0]]) / det
    l1, l2 = points @ second, points @ third
    return np.minimum(np.minimum(1.0 - l1 - l2, l1), l2)


def _rasterise_exact(vertices: np.ndarray, triangles: np.ndarray, height: int, width: int):
    """Triangle index (H, W) (-1 outside) and barycentric weights (H, W, 3) of each pixel centre."""
    index = np.full((height, width), -1, np.int32)
    bary = np.zeros((height, width, 3), np.float64)
    best = np.full((height, width), -np.inf)
    for t, (i0, i1, i2) in enumerate(triangles):
        p0, p1, p2 = vertices[i0], vertices[i1], vertices[i2]
        lo = np.floor(np.minimum(np.minimum(p0, p1), p2)).astype(int)
        hi = np.ceil(np.maximum(np.maximum(p0, p1), p2)).astype(int)
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], width - 1), min(hi[1], height - 1)
        if x1 < x0 or y1 < y0:
            continue
        m = np.array([[p1[0] - p0[0], p2[0] - p0[0]], [p1[1] - p0[1], p2[1] - p0[1]]])
        det = np.linalg.det(m)
        if abs(det) < 1e-12:
            continue
        inv = np.linalg.inv(m)
        ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        d = np.stack([xs - p0[0], ys - p0[1]], axis=-1)
        l12 = d @ inv.T
        lam = np.concatenate([1.0 - l12.sum(axis=-1, keepdims=True), l12], axis=-1)
        score = lam.min(axis=-1)  # > -eps inside; largest wins on shared edges
        sub_best = best[y0 : y1 + 1, x0 : x1 + 1]
        take = (score >= -1e-9) & (score > sub_best)
        sub_best[take] = score[take]
        index[y0 : y1 + 1, x0 : x1 + 1][take] = t
        bary[y0 : y1 + 1, x0 : x1 + 1][take] = lam[take]
    return index, bary


# --------------------------------------------------------------------------- reference frame
class ReferenceFrame:
    """A shape placed in a small image, with its triangulation and per-pixel warp tables.

    Build with :meth:`from_shape`. Attributes
    ----------
    shape : (P, 2) ndarray
        The shape in frame pixels ``(x, y)``.
    triangles : (T, 3) ndarray of int32
    height, width : int
    mask : (H, W) ndarray of bool
        Pixels whose centre lies in a triangle.
    n_pixels : int
        ``M``, the number of masked pixels (row-major order).
    pixels : (M, 2) ndarray of int
        ``(x, y)`` of each masked pixel.
    triangle_index : (M,) ndarray of int32
    barycentric : (M, 3) ndarray of float64
    transform : (2, 3) ndarray
        Similarity from the coordinates of the shape given to :meth:`from_shape` to frame pixels.
    size, margin : int
        The parameters it was built with.
    """

    def __init__(self, shape, triangles, *, height: int, width: int, size: int, margin: int, transform=None):
        self.shape = np.ascontiguousarray(shape, dtype=np.float64)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int32)
        self.height = int(height)
        self.width = int(width)
        self.size = int(size)
        self.margin = int(margin)
        self.transform = np.array([[1.0, 0, 0], [0, 1.0, 0]]) if transform is None else np.asarray(transform, float)
        P = self.shape.shape[0]
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or self.triangles.shape[0] < 1:
            raise ValueError(f"triangles: expected a (T, 3) integer array, got shape {self.triangles.shape}")
        if self.triangles.min() < 0 or self.triangles.max() >= P:
            raise ValueError(f"triangles: indices must lie in [0, {P}), got [{self.triangles.min()}, {self.triangles.max()}]")
        index, bary = _rasterise_exact(self.shape, self.triangles, self.height, self.width)
        self.mask = index >= 0
        if not self.mask.any():
            raise ValueError("shape: the triangles cover no pixel of the reference frame")
        ys, xs = np.nonzero(self.mask)
        self.pixels = np.stack([xs, ys], axis=1)
        self.triangle_index = index[ys, xs]
        self.barycentric = bary[ys, xs]
        self.n_pixels = int(xs.size)
        M = self.n_pixels
        rows = np.repeat(np.arange(M), 3)
        cols = self.triangles[self.triangle_index].ravel()
        self._weights = scipy.sparse.csr_matrix((self.barycentric.ravel(), (rows, cols)), shape=(M, P))
        self._weights.sum_duplicates()
        # flat index of the nearest masked pixel, for every frame pixel (texture -> frame image)
        lin = np.full((self.height, self.width), -1, np.int64)
        lin[ys, xs] = np.arange(M)
        _, (iy, ix) = ndimage.distance_transform_edt(~self.mask, return_indices=True)
        self._fill_index = lin[iy, ix].ravel()

    # -- construction
    @classmethod
    def from_shape(cls, shape, *, size: int = 128, triangles=None, margin: int = 2, min_angle: float = 8.0,
                   outline=None) -> "ReferenceFrame":
        """Place ``shape`` in a frame whose larger side is ``size`` pixels.

        Parameters
        ----------
        shape : (P, 2) array_like
            Usually the Procrustes mean shape (any scale, any position).
        size : int
            Larger side of the frame in pixels (at most :data:`model._checks.MAX_SIDE`); the shape spans
            ``size - 2 * margin - 1`` of it.
        triangles : (T, 3) array_like of int, optional
            Triangulation to use (default: :func:`triangulate` of ``shape``).
        margin : int
            Pixels left around the shape.
        min_angle, outline
            Passed to :func:`triangulate` when ``triangles`` is None.

        Returns
        -------
        ReferenceFrame
        """
        s = np.asarray(shape, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != 2 or s.shape[0] < 3:
            raise ValueError(f"shape: expected a (P, 2) array with P >= 3, got shape {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("shape: contains NaN or infinite coordinates")
        if int(margin) < 0:
            raise ValueError(f"margin: expected a non-negative integer, got {margin}")
        if int(size) < 2 * int(margin) + 8:
            raise ValueError(f"size: expected at least {2 * int(margin) + 8} pixels for margin {margin}, got {size}")
        if int(size) > MAX_SIDE:
            raise ValueError(f"size: expected at most {MAX_SIDE} pixels, got {size}")
        lo, hi = s.min(axis=0), s.max(axis=0)
        extent = float((hi - lo).max())
        if extent <= 0:
            raise ValueError("shape: all its points are at one place")
        _check_planar(s, "shape")
        scale = (int(size) - 2 * int(margin) - 1) / extent
        transform = np.array([[scale, 0.0, margin - scale * lo[0]], [0.0, scale, margin - scale * lo[1]]])
        fs = s * scale + transform[:, 2]
        width = int(np.ceil(fs[:, 0].max() - 1e-9)) + int(margin) + 1
        height = int(np.ceil(fs[:, 1].max() - 1e-9)) + int(margin) + 1
        if triangles is None:
            tris = triangulate(fs, min_angle=min_angle, outline=outline)
        else:
            tris = np.asarray(triangles)
            if tris.ndim != 2 or tris.shape[1] != 3 or not np.issubdtype(tris.dtype, np.integer):
                raise ValueError(f"triangles: expected a (T, 3) integer array, got {tris.dtype} {tris.shape}")
        return cls(fs, tris, height=height, width=width, size=int(size), margin=int(margin), transform=transform)

    def scaled(self, factor: float) -> "ReferenceFrame":
        """The same frame at ``factor`` times the resolution (same triangles), e.g. for a pyramid.

        ``transform`` of the result still maps the original shape's coordinates to its pixels.
        """
        if not factor > 0:
            raise ValueError(f"factor: expected a positive number, got {factor}")
        size = max(2 * self.margin + 8, int(round((self.size - 2 * self.margin - 1) * factor)) + 2 * self.margin + 1)
        new = ReferenceFrame.from_shape(self.shape, size=size, triangles=self.triangles, margin=self.margin)
        T = new.transform
        new.transform = np.concatenate([T[:, :2] @ self.transform[:, :2],
                                        (T[:, :2] @ self.transform[:, 2] + T[:, 2])[:, None]], axis=1)
        return new

    # -- properties
    @property
    def n_points(self) -> int:
        return int(self.shape.shape[0])

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def __repr__(self) -> str:
        return (f"ReferenceFrame({self.width}x{self.height}, {self.n_points} points, "
                f"{self.n_triangles} triangles, {self.n_pixels} pixels)")

    # -- warps
    def sample_points(self, shape_in_image) -> np.ndarray:
        """Image coordinates of every masked reference pixel under the piecewise-affine warp.

        Parameters
        ----------
        shape_in_image : (P, 2) or (N, P, 2) array_like
            The shape in the image.

        Returns
        -------
        coords : (M, 2) or (N, M, 2) ndarray of float32
            ``(x, y)`` in the image of each masked pixel (``pixels`` order).
        """
        s = np.asarray(shape_in_image, dtype=np.float64)
        if s.shape[-2:] != (self.n_points, 2) or s.ndim not in (2, 3):
            raise ValueError(f"shape_in_image: expected ({self.n_points}, 2) or (N, {self.n_points}, 2), got {s.shape}")
        if s.ndim == 2:
            return np.asarray(self._weights @ s, dtype=np.float32)
        N = s.shape[0]
        flat = np.ascontiguousarray(s.transpose(1, 0, 2).reshape(self.n_points, 2 * N))
        out = np.asarray(self._weights @ flat, dtype=np.float32).reshape(self.n_pixels, N, 2)
        return np.ascontiguousarray(out.transpose(1, 0, 2))

    def image_from_texture(self, texture, *, fill: str | float = 0.0) -> np.ndarray:
        """The texture as a frame image ``(H, W[, C])`` float32.

        ``fill`` is the value outside the mask, or ``"nearest"`` to extend the texture outwards.
        """
        tex = np.asarray(texture, dtype=np.float32)
        if tex.shape[0] != self.n_pixels or tex.ndim not in (1, 2):
            raise ValueError(f"texture: expected ({self.n_pixels},) or ({self.n_pixels}, C), got {tex.shape}")
        if isinstance(fill, str):
            if fill != "nearest":
                raise ValueError(f"fill: expected a number or 'nearest', got {fill!r}")
            return tex[self._fill_index].reshape((self.height, self.width) + tex.shape[1:])
        out = np.full((self.height, self.width) + tex.shape[1:], fill, np.float32)
        out[self.mask] = tex
        return out

    def texture_from_image(self, image) -> np.ndarray:
        """The masked pixels of a frame image ``(H, W[, C])`` as a texture ``(M[, C])``."""
        img = np.asarray(image)
        if img.shape[:2] != (self.height, self.width):
            raise ValueError(f"image: expected ({self.height}, {self.width}[, C]), got {img.shape}")
        return img[self.mask]

    # -- persistence
    def save(self, group) -> None:
        """Write to an h5py group (datasets ``shape``, ``triangles``, ``transform``; attributes)."""
        for key in ("shape", "triangles", "transform"):
            if key in group:
                del group[key]
            group.create_dataset(key, data=getattr(self, key))
        group.attrs["schema_version"] = SCHEMA_VERSION
        group.attrs["kind"] = "ReferenceFrame"
        for key in ("height", "width", "size", "margin", "n_pixels"):
            group.attrs[key] = getattr(self, key)

    @classmethod
    def load(cls, group) -> "ReferenceFrame":
        """Read a frame written by :meth:`save`; validates the schema and the stored sizes."""
        where = f"{getattr(group.file, 'filename', '?')}:{getattr(group, 'name', '?')}"
        if group.attrs.get("kind") != "ReferenceFrame":
            raise ValueError(f"{where}: not a ReferenceFrame group (kind={group.attrs.get('kind')!r})")
        version = int(group.attrs.get("schema_version", -1))
        if version != SCHEMA_VERSION:
            raise ValueError(f"{where}: ReferenceFrame schema_version {version} is not supported (expected {SCHEMA_VERSION})")
        try:
            frame = cls(group["shape"][()], group["triangles"][()], height=int(group.attrs["height"]),
                        width=int(group.attrs["width"]), size=int(group.attrs["size"]),
                        margin=int(group.attrs["margin"]), transform=group["transform"][()])
        except KeyError as exc:
            raise ValueError(f"{where}: ReferenceFrame group lacks {exc}") from None
        if frame.n_pixels != int(group.attrs.get("n_pixels", frame.n_pixels)):
            raise ValueError(f"{where}: stored n_pixels {int(group.attrs['n_pixels'])} != recomputed {frame.n_pixels}")
        return frame

    def __eq__(self, other) -> bool:
        if not isinstance(other, ReferenceFrame):
            return NotImplemented
        return (self.height == other.height and self.width == other.width and np.array_equal(self.shape, other.shape)
                and np.array_equal(self.triangles, other.triangles))

    __hash__ = None


# --------------------------------------------------------------------------- helpers
def _check_backend(backend: str) -> None:
    if backend not in _BACKENDS:
        raise ValueError(f"backend: expected one of {_BACKENDS}, got {backend!r}")


def _check_image(img: np.ndarray, name: str, *, finite: bool = True) -> None:
    """Refuse an empty image, or (``finite``) a float one with NaN or infinite values, as argument ``name``
    (integer images are finite: their values are not read)."""
    if img.size == 0:
        raise ValueError(f"{name}: expected a non-empty image, got shape {img.shape}")
    if finite and img.dtype.kind in "fc" and not np.isfinite(img).all():
        raise ValueError(f"{name}: expected finite values, got NaN or infinite ones")


def _batch_args(images, shapes, frame: ReferenceFrame):
    """Normalise to (list of images, (N, P, 2) float64, single?)."""
    s = np.asarray(shapes, dtype=np.float64)
    if s.ndim == 2:
        single = True
        s = s[None]
        imgs = [np.asarray(images)]
    elif s.ndim == 3:
        single = False
        imgs = list(images) if not isinstance(images, np.ndarray) else [images[i] for i in range(images.shape[0])]
    else:
        raise ValueError(f"shapes: expected ({frame.n_points}, 2) or (N, {frame.n_points}, 2), got shape {s.shape}")
    if s.shape[1:] != (frame.n_points, 2):
        raise ValueError(f"shapes: expected {frame.n_points} (x, y) points per shape (the frame's), got shape {s.shape[1:]}")
    if len(imgs) != s.shape[0]:
        raise ValueError(f"images: expected {s.shape[0]} images (one per shape), got {len(imgs)}")
    if not np.all(np.isfinite(s)):
        raise ValueError("shapes: contains NaN or infinite coordinates")
    for i, im in enumerate(imgs):
        if im.ndim not in (2, 3) or (im.ndim == 3 and im.shape[2] not in (1, 3, 4)):
            raise ValueError(f"images: image {i} should be (H, W) or (H, W, C), got shape {im.shape}")
        _check_image(im, "images" if single else f"images: image {i}", finite=False)  # NaN in, NaN out
    return imgs, s, single


def _torch_device(device):
    import torch

    return torch.device("cpu" if device is None else device)


def _remap_cv(image: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Bilinear samples (M[, C]) of ``image`` at (M, 2) coords (border replicated)."""
    import cv2

    M = coords.shape[0]
    cols = min(M, _REMAP_COLS)
    rows = -(-M // cols)
    pad = rows * cols - M
    c = coords if pad == 0 else np.concatenate([coords, np.zeros((pad, 2), np.float32)])
    c = c.reshape(rows, cols, 2)
    img = image
    if img.dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        img = img.astype(np.float32)
    out = cv2.remap(img, c, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    out = out.reshape((rows * cols,) + image.shape[2:])[:M]
    return out


def _remap_kornia(images: list[np.ndarray], coords: np.ndarray, device) -> np.ndarray:
    """Batch of equally sized images (N, H, W[, C]), coords (N, M, 2) -> (N, M[, C]) float32."""
    import torch
    from kornia.geometry.transform import remap

    dev = _torch_device(device)
    arr = np.stack(images)
    chan = arr.ndim == 4
    t = torch.from_numpy(np.ascontiguousarray(arr)).to(dev, torch.float32)
    t = t.permute(0, 3, 1, 2) if chan else t[:, None]
    q = torch.from_numpy(np.ascontiguousarray(coords)).to(dev, torch.float32)
    with torch.no_grad():
        out = remap(t, q[:, None, :, 0], q[:, None, :, 1], mode="bilinear", padding_mode="border",
                    align_corners=True, normalized_coordinates=False)
    out = out[:, :, 0].permute(0, 2, 1) if chan else out[:, 0, 0]
    return out.cpu().numpy()


# --------------------------------------------------------------------------- image -> frame
def warp_to_reference(images, shapes, frame: ReferenceFrame, *, backend: str = "opencv", device=None,
                      coords=None) -> np.ndarray:
    """Sample the texture of each image under its shape (piecewise-affine, bilinear).

    Parameters
    ----------
    images : (H, W[, C]) array_like, or a sequence / (N, H, W[, C]) array of them
        Grey or colour images (any number type; uint8 usual). Images of a batch may differ in size.
    shapes : (P, 2) or (N, P, 2) array_like
        Shape of the face in each image, ``(x, y)`` pixels; ``P = frame.n_points``.
    frame : ReferenceFrame
    backend : {"opencv", "kornia"}
        ``cv2.remap`` per image, or kornia's batched remap (torch).
    device : str or torch.device, optional
        Torch device for the kornia back-end (default CPU).
    coords : (M, 2) or (N, M, 2) array_like, optional
        Precomputed ``frame.sample_points(shapes)``.

    Returns
    -------
    textures : (M[, C]) float32 for one image, (N, M[, C]) for a batch
        In the images' units (grey levels for uint8); pixels outside an image take the nearest
        border value.
    """
    _check_backend(backend)
    imgs, s, single = _batch_args(images, shapes, frame)
    if coords is not None:
        coords = np.asarray(coords, dtype=np.float32).reshape(s.shape[0], frame.n_pixels, 2)
    tails = {im.shape[2:] for im in imgs}
    if len(tails) > 1:
        raise ValueError(f"images: all images must have the same number of channels, got {sorted(tails)}")
    tail = tails.pop() if imgs else ()
    out = np.empty((len(imgs), frame.n_pixels) + tail, np.float32)
    if backend == "opencv":
        W = frame._weights
        for i, im in enumerate(imgs):
            ci = np.asarray(W @ s[i], dtype=np.float32) if coords is None else coords[i]
            out[i] = _remap_cv(im, ci)
    else:
        c = frame.sample_points(s) if coords is None else coords
        groups: dict[tuple, list[int]] = {}
        for i, im in enumerate(imgs):
            groups.setdefault(im.shape, []).append(i)
        for idx in groups.values():
            out[idx] = _remap_kornia([imgs[i] for i in idx], c[idx], device)
    return out[0] if single else out


# --------------------------------------------------------------------------- frame -> image
def _image_to_frame_affines(shape: np.ndarray, frame: ReferenceFrame) -> np.ndarray:
    """Per-triangle affine (T + 1, 2, 3) mapping image coords to frame coords (last row: sentinel)."""
    tri = frame.triangles
    p = shape[tri]  # (T, 3, 2) image
    q = frame.shape[tri]  # (T, 3, 2) frame
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    ok = np.abs(det) > 1e-12
    d = np.where(ok, det, 1.0)
    inv = np.empty((tri.shape[0], 2, 2))  # inverse of [e1 e2]
    inv[:, 0, 0] = e2[:, 1] / d
    inv[:, 0, 1] = -e2[:, 0] / d
    inv[:, 1, 0] = -e1[:, 1] / d
    inv[:, 1, 1] = e1[:, 0] / d
    Q = np.stack([q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]], axis=-1)  # (T, 2, 2) columns
    L = Q @ inv
    A = np.zeros((tri.shape[0] + 1, 2, 3))
    A[:-1, :, :2] = L
    A[:-1, :, 2] = q[:, 0] - np.einsum("tij,tj->ti", L, p[:, 0])
    A[:-1][~ok] = 0.0
    A[-1, :, 2] = -10.0  # outside: far from the frame
    return A


def _render_one(texture: np.ndarray, shape: np.ndarray, frame: ReferenceFrame, out: np.ndarray, backend: str,
                device, mask_out: np.ndarray | None):
    """Draw ``texture`` into ``out`` under ``shape`` (in place; ``mask_out`` gains the pixels drawn)."""
    box = _pixel_box(shape, out.shape[:2])
    if box is None:
        return
    labels, outside = _triangle_labels(shape, frame, box)
    valid = labels != outside
    if not valid.any():
        return
    mx, my = _frame_coordinates(labels, _image_to_frame_affines(shape, frame), box)
    x0, y0, x1, y1 = box
    _remap_into(out[y0 : y1 + 1, x0 : x1 + 1], _frame_image(texture, frame, out.dtype), mx, my, valid, backend, device)
    if mask_out is not None:
        mask_out[y0 : y1 + 1, x0 : x1 + 1] |= valid


def _pixel_box(shape, size):
    """``(x0, y0, x1, y1)``: the pixels of an image of ``size`` ``(H, W)`` around ``shape`` (inclusive), None
    where it lies outside."""
    H, W = size
    lo = np.floor(shape.min(axis=0)).astype(int) - 1
    hi = np.ceil(shape.max(axis=0)).astype(int) + 1
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], W - 1), min(hi[1], H - 1)
    return None if x1 < x0 or y1 < y0 else (x0, y0, x1, y1)


def _triangle_labels(shape, frame, box):
    """Each pixel of ``box``'s triangle of ``shape`` (``cv2.fillConvexPoly``, 1/16 pixel corners): uint8
    labels (outside: 255) below 255 triangles, whose gathers go through ``cv2.LUT`` (about 2x faster than
    ``np.take``), int32 otherwise (outside: -1); ``(labels, outside)``."""
    import cv2

    x0, y0, x1, y1 = box
    small = frame.n_triangles < 255
    outside = 255 if small else -1
    labels = np.full((y1 - y0 + 1, x1 - x0 + 1), outside, np.uint8 if small else np.int32)
    corners = np.round((shape - (x0, y0)) * 16.0).astype(np.int32)[frame.triangles]  # (T, 3, 2), 1/16 px
    for t, tri in enumerate(corners):
        cv2.fillConvexPoly(labels, tri, t, cv2.LINE_8, 4)
    return labels, outside


def _frame_coordinates(labels, affines, box):
    """``(mx, my)``: where each pixel of ``box`` lies in the reference frame, by its triangle's affine map
    (``affines`` ``(T + 1, 2, 3)``, the last one for the pixels outside), float32."""
    import cv2

    x0, y0, x1, y1 = box
    A = affines.astype(np.float32).reshape(-1, 6)
    if labels.dtype == np.uint8:
        table = np.empty((6, 256), np.float32)
        table[:] = A[-1][:, None]
        table[:, :len(A) - 1] = A[:-1].T

        def gather(k):
            return cv2.LUT(labels, table[k])
    else:
        def gather(k):
            return np.take(A[:, k], labels)
    xs = np.arange(x0, x1 + 1, dtype=np.float32)[None, :]
    ys = np.arange(y0, y1 + 1, dtype=np.float32)[:, None]
    maps = []
    for k in (0, 3):  # m = a x + b y + c, in place
        m = gather(k)
        m *= xs
        t = gather(k + 1)
        t *= ys
        m += t
        m += gather(k + 2)
        maps.append(m)
    return maps


def _frame_image(texture, frame, dtype):
    """``texture`` as the reference frame's image, in ``dtype`` where that is uint8 (rounded, clipped) or
    float."""
    if dtype == np.uint8:
        tex = np.clip(texture, 0, 255)
        tex += 0.5
        tex = tex.astype(np.uint8)
    elif dtype in (np.float32, np.float64):
        tex = texture.astype(dtype, copy=False)
    else:
        tex = texture
    return tex[frame._fill_index].reshape((frame.height, frame.width) + tex.shape[1:])


def _remap_into(view, ref, mx, my, valid, backend, device):
    """``ref`` sampled bilinearly at ``(mx, my)`` into ``view``'s ``valid`` pixels (``cv2.remap`` or kornia)."""
    import cv2

    if backend == "opencv" and ref.dtype == view.dtype:
        # pixels outside the face map far outside the frame: BORDER_TRANSPARENT leaves them as they are
        res = cv2.remap(ref, mx, my, cv2.INTER_LINEAR, dst=view, borderMode=cv2.BORDER_TRANSPARENT)
        if res is view or np.shares_memory(res, view):
            return
        patch = res  # OpenCV could not write in place
    elif backend == "opencv":
        patch = cv2.remap(ref, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    else:
        coords = np.stack([mx.ravel(), my.ravel()], axis=-1)[None]
        patch = _remap_kornia([ref.astype(np.float32)], coords, device)[0].reshape(mx.shape + ref.shape[2:])
        if view.dtype == np.uint8:
            patch = np.clip(np.rint(patch), 0, 255).astype(np.uint8)
    patch = patch.astype(view.dtype, copy=False)
    np.copyto(view, patch.reshape(view.shape), where=valid.reshape(valid.shape + (1,) * (view.ndim - 2)))


def warp_from_reference(textures, shapes, frame: ReferenceFrame, *, canvas=None, size=None, backend: str = "opencv",
                        device=None, return_mask: bool = False):
    """Render textures into images under shapes (piecewise-affine, bilinear).

    For each render the triangle index of the target shape is rasterised once
    (``cv2.fillConvexPoly``), each covered pixel is mapped back to the frame by its triangle's
    affine map and the frame image is sampled there (``cv2.remap`` or kornia).

    Parameters
    ----------
    textures : (M[, C]) or (N, M[, C]) array_like
        Textures in ``frame``'s pixel order (grey levels).
    shapes : (P, 2) or (N, P, 2) array_like
        Where to draw each face, ``(x, y)`` image pixels.
    frame : ReferenceFrame
    canvas : (H, W[, C]) array_like, optional
        Background drawn over (copied, not modified); for a batch, one canvas for all or (N, H, W[, C]).
    size : (height, width), optional
        Output size when ``canvas`` is None (default: just enough for the shape); background black.
    backend : {"opencv", "kornia"}
    device : torch device for kornia.
    return_mask : bool
        Also return the bool mask ``(H, W)`` (``(N, H, W)``) of the pixels drawn, for compositing.

    Returns
    -------
    image : (H, W[, C]) ndarray (``(N, H, W[, C])`` for a batch)
        uint8 when there is no canvas or the canvas is uint8 (rounded, clipped), else the canvas type.
    mask : (H, W) bool ndarray, only with ``return_mask``.
    """
    _check_backend(backend)
    tex, s, single = _checked_renders(textures, shapes, frame)
    if canvas is not None:
        out = _canvases(canvas, len(s), tex.shape[2:], single=single)
    else:
        out = np.zeros((len(s),) + _render_size(size, s) + tex.shape[2:], np.uint8)
    masks = np.zeros(out.shape[:3], bool) if return_mask else None
    for i in range(len(s)):
        _render_one(tex[i], s[i], frame, out[i], backend, device, None if masks is None else masks[i])
    if single:
        return (out[0], masks[0]) if return_mask else out[0]
    return (out, masks) if return_mask else out


def _checked_renders(textures, shapes, frame) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(textures (N, M[, C]) float32, shapes (N, P, 2) float64, single)``: one render (``single``) or a
    batch, checked against ``frame``."""
    tex = np.asarray(textures, dtype=np.float32)
    s = np.asarray(shapes, dtype=np.float64)
    single = s.ndim == 2
    if single:
        s, tex = s[None], tex[None]
    if s.ndim != 3 or s.shape[1:] != (frame.n_points, 2):
        raise ValueError(f"shapes: expected ({frame.n_points}, 2) or (N, {frame.n_points}, 2), got {np.shape(shapes)}")
    if not np.all(np.isfinite(s)):
        raise ValueError("shapes: contains NaN or infinite coordinates")
    if tex.ndim not in (2, 3) or tex.shape[0] != s.shape[0] or tex.shape[1] != frame.n_pixels:
        raise ValueError(f"textures: expected ({frame.n_pixels}[, C]) per shape ({s.shape[0]} shapes), "
                         f"got shape {np.shape(textures)}")
    return tex, s, single


def _canvases(canvas, n: int, channels: tuple, *, single: bool) -> np.ndarray:
    """``(n, H, W[, C])``: copies of ``canvas`` (one for all the renders, or one each for a batch) to draw
    over, checked against the textures' ``channels`` (``()`` or ``(C,)``)."""
    cv = np.asarray(canvas)
    if cv.ndim == len(channels) + 3 and not single:
        if cv.shape[0] != n:
            raise ValueError(f"canvas: expected {n} canvases, got {cv.shape[0]}")
        out = cv.copy()
    elif cv.ndim in (2, 3):
        out = np.repeat(cv[None], n, axis=0)
    else:
        raise ValueError(f"canvas: expected (H, W[, C]), got shape {cv.shape}")
    if channels and (out.ndim != 4 or out.shape[3] != channels[0]):
        raise ValueError(f"canvas: expected {channels[0]} channels like the textures, got shape {cv.shape}")
    if not channels and out.ndim != 3:
        raise ValueError(f"canvas: grey textures need a (H, W) canvas, got shape {cv.shape}")
    return out


def _render_size(size, s: np.ndarray) -> tuple[int, int]:
    """``(h, w)`` of a render without a canvas: ``size``, or just enough for the shapes ``s`` (N, P, 2)."""
    if size is None:
        return int(np.ceil(s[..., 1].max())) + 2, int(np.ceil(s[..., 0].max())) + 2
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"size: expected (height, width), got {size!r}") from None
    if h < 1 or w < 1:
        raise ValueError(f"size: expected positive (height, width), got {size!r}")
    return h, w

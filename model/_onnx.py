"""The ONNX synthesizer: one graph from disk points to faces, for engines that run ONNX.

:func:`export_onnx` writes one standard-opset graph (no custom operators) that does what
``Face.synthesize`` does with numpy and OpenCV, for a batch of points at once:

1. ``disk_xy`` ``[N, 2]`` -> projected on the unit disk -> the thin-plate spline (CM2 for the
   actor, CM1 for an avatar; evaluated in float64) -> ``c`` ``[N, n_c]``;
2. ``c`` -> ``landmarks`` ``[N, P, 2]`` (image pixels at the default pose) and the texture,
   rounded to grey levels as the numpy path rounds it, laid out as the reference frame's image
   (``texture`` ``[N, Hf, Wf, 3]`` uint8 RGB: what a host that rasterises the mesh itself draws; with
   ``image``, the product computes each distinct column of the padded frame image once, and each face's
   is laid out from them in the ``Loop``);
3. the piecewise-affine warp into the shape, in a ``Loop`` over the faces (one face's tensors stay in
   the CPU's cache): the inverse map (image -> frame) is evaluated exactly on a coarse grid of image
   points (8 pixels apart at 256): each point starts from the triangle a table gives it for the nearest
   of 32 x 32 disk cells, whose map sends it into the frame, where the frame's triangle-id raster
   names the triangle it is in for this face, whose map is applied; the map is interpolated to every
   pixel by two matrix products (it is continuous and affine inside triangles); with ``sampling=
   "nearest"`` (the default) the frame image is upsampled 4 x 4 per texel by one matrix product (exact
   bilinear samples) and each pixel reads the sample nearest its frame point (one ``GatherElements``,
   a read a channel), with ``"bilinear"`` it reads the four texels around it and blends them as the numpy
   path does (four times the reads); pixels outside the face (a signed distance to its outline, read at
   the grid points and interpolated alike) read black (two black columns stored beside the frame image);
4. ``image`` ``[N, S, S, 3]`` uint8 RGB (left out with ``image=False``: the light graph for hosts that
   draw the mesh, :func:`write_mesh`, themselves).

A non-finite ``disk_xy`` row gives a black image and NaN ``landmarks`` and ``c`` (the graph has no
way to raise); :class:`OnnxSynthesizer` refuses such input with a ``ValueError`` before running.
The metadata (``metadata_props``) names the bundle, its sha256, the face, the opset, the sizes and,
when the bundle has labelled directions, its emotion sectors (JSON, key ``"sectors"``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from ._checks import check_number, check_output_file
from ._disk import ControlDisk

__all__ = ["OPSET", "SAMPLINGS", "OnnxFace", "OnnxSynthesizer", "bundle_metadata", "export_onnx", "onnx_graph",
           "write_mesh"]

#: The ai.onnx opset of the exported graphs (GridSample needs 16; 17 runs on onnxruntime >= 1.12,
#: onnxruntime-web, Unity Sentis and Unreal NNE).
OPSET = 17
#: Image pixels between the points of the coarse grid on which the inverse warp is evaluated exactly (at
#: most; a whole number), and the fewest points per side (small images: the step shrinks).
GRID_STEP = 8
GRID_MIN_NODES = 33
#: Cells per side of the table of each grid point's triangle over the disk (the triangle the point
#: lies in for the face at the cell's centre: where the point's search starts).
DISK_CELLS = 32
#: Resolution (cells per frame pixel) of the frame's triangle-id raster that corrects the start.
RASTER_SCALE = 4
#: Texture samples per frame pixel and axis: the frame image is upsampled (bilinearly, exactly) by
#: this factor and each image pixel reads the sample nearest its frame point.
PHASES = 4
#: How the image reads the texture (see :func:`onnx_graph`), and the default.
SAMPLINGS = ("nearest", "bilinear")
SAMPLING = "nearest"
#: Frame pixels of replicated border around the frame image (bilinear taps never leave it).
PAD = 2
#: Black (zero) columns stored at the right of each row of the padded frame image: their texels read
#: black in both samplings (what the pixels outside the face read).
BLACK_COLUMNS = 2
#: A pixel is drawn when its frame point is at most this far (image pixels) outside the face: OpenCV's
#: fillConvexPoly, which decides it in the numpy path, also fills the pixels its edges pass through (the
#: value that matches its pixels best; it cannot match them all: see docs/onnx.md).
MASK_OUTSET = 0.5
#: The sides (pixels) a graph's images may have, and the most onnxruntime threads a synthesizer asks for. The
#: graph's table of each grid point's triangle per disk cell grows with the side's square: the export of the build
#: tests' actor took 16 s at 512, 68 s at 1024 and 195 s at 2048 (77 MiB) on a shared 2-core host, so 4096
#: (about 13 minutes) is refused.
MIN_SIZE, MAX_SIZE = 8, 2048
MAX_THREADS = 1024


def _check_side(size) -> int:
    """The image side ``size`` as an int, or a ``ValueError`` naming ``size``."""
    return check_number("size", size, integer=True, low=MIN_SIZE, high=MAX_SIZE, kind="a side in pixels")


# --------------------------------------------------------------------------- what a face needs
@dataclass(frozen=True)
class _FaceArrays:
    """Everything the graph bakes in for one face, as arrays (float64 unless said)."""

    name: str
    tps_points: np.ndarray  # (K, 2)
    tps_kernel: np.ndarray  # (K, n_c) weights of r^2 log r
    tps_linear: np.ndarray  # (2, n_c) weights of x, y
    tps_constant: np.ndarray  # (n_c,)
    epsilon: float
    shape0: np.ndarray  # (2P,) landmarks of c = 0, image pixels
    shape_c: np.ndarray  # (n_c, 2P)
    tex0: np.ndarray  # (C * Hp * Ws,) float32, frame image (padded, channel-first, RGB order, Ws = Wp + BLACK_COLUMNS)
    tex_c: np.ndarray  # (n_c, C * Hp * Ws) float32
    tex_ids: np.ndarray  # (C * Hp * Ws,) int64: the model's texture column behind each (-1: a black column)
    channels: int
    frame: object  # ReferenceFrame
    frame_scale: float  # image pixels per frame pixel
    frame_offset: np.ndarray  # (2,) image = frame * scale + offset


def _tps_of(face):
    """The thin-plate spline (points, values, smoothing) behind ``face.mapping``."""
    m = face.mapping
    owner = getattr(m, "__self__", None)
    if isinstance(owner, ControlDisk):
        m = owner.cm2
    if not all(hasattr(m, a) for a in ("points", "values", "smoothing")):
        raise ValueError(f"face {face.name!r}: its disk mapping is not a thin-plate spline; ONNX export cannot "
                         "express it")
    return m


def _tps_weights(tps):
    """(points, kernel weights, linear weights, constant, epsilon) of the spline, as scipy evaluates it."""
    from scipy.interpolate import RBFInterpolator

    rbf = RBFInterpolator(tps.points, tps.values, kernel="thin_plate_spline", smoothing=tps.smoothing)
    powers = np.asarray(rbf.powers)
    if rbf.kernel != "thin_plate_spline" or rbf.neighbors is not None:
        raise ValueError(f"the spline uses kernel {rbf.kernel!r} with neighbors={rbf.neighbors}; ONNX export "
                         "expresses a global thin-plate spline only")
    if powers.shape[0] > 3 or (powers.sum(axis=1) > 1).any():
        raise ValueError(f"the spline's polynomial has degree {int(powers.sum(axis=1).max())}; ONNX export "
                         "expresses degree 1 at most")
    K = len(rbf.y)
    coeffs = np.asarray(rbf._coeffs, np.float64)
    linear = np.zeros((2, coeffs.shape[1]))
    constant = np.zeros(coeffs.shape[1])
    for row, p in zip(coeffs[K:], powers):  # monomials of (x - shift) / scale
        if p.sum() == 0:
            constant += row
        else:
            axis = int(np.argmax(p))
            linear[axis] += row / rbf._scale[axis]
            constant -= row * rbf._shift[axis] / rbf._scale[axis]
    return np.asarray(rbf.y, np.float64), coeffs[:K], linear, constant, float(rbf.epsilon)


def _padded_fill(frame) -> np.ndarray:
    """Texture index (Hp * Wp,) of the nearest masked pixel for every pixel of the padded frame image."""
    from scipy import ndimage

    mask = np.pad(frame.mask, PAD)
    lin = np.full(mask.shape, -1, np.int64)
    ys, xs = np.nonzero(mask)
    lin[ys, xs] = np.arange(len(ys))
    _, (iy, ix) = ndimage.distance_transform_edt(~mask, return_indices=True)
    return lin[iy, ix].ravel()


def _face_arrays(face, size: int) -> _FaceArrays:
    model = face.model
    frame = model.frame
    pose = model.default_pose((size, size))
    if abs(pose[0, 1]) > 0 or abs(pose[1, 0]) > 0:
        raise ValueError("the default pose rotates the face; ONNX export expects a scale and a shift")
    s, off = float(pose[0, 0]), pose[:, 2]
    points, kernel, linear, constant, eps = _tps_weights(_tps_of(face))
    shape0 = (model._shape0.reshape(-1, 2) * s + off).ravel()
    shape_c = model._shape_c * s
    C = model.n_channels
    fill = _padded_fill(frame)
    order = [2, 1, 0] if C == 3 else [0]  # BGR (OpenCV's order) -> RGB
    cols = (fill[None, :] * C + np.asarray(order)[:, None]).ravel()  # channel-first
    tex0 = _with_black_columns(np.asarray(model._tex0_phot, np.float32)[cols], frame, C)
    tex_c = _with_black_columns(np.asarray(model._tex_c_phot, np.float32)[:, cols], frame, C)
    ids = _with_black_columns(cols + 1, frame, C) - 1
    return _FaceArrays(face.name, points, kernel, linear, constant, eps, shape0, shape_c, tex0, tex_c, ids, C, frame,
                       s, np.asarray(off, np.float64))


def _with_black_columns(images: np.ndarray, frame, channels: int) -> np.ndarray:
    """Padded frame images ``images`` (..., C * Hp * Wp) as (..., C * Hp * Ws): BLACK_COLUMNS zero columns
    at the right of each row."""
    hp, wp = frame.height + 2 * PAD, frame.width + 2 * PAD
    rows = images.reshape(*images.shape[:-1], channels, hp, wp)
    out = np.zeros((*rows.shape[:-1], wp + BLACK_COLUMNS), images.dtype)
    out[..., :wp] = rows
    return out.reshape(*images.shape[:-1], -1)


# --------------------------------------------------------------------------- the frame's rasters
def _triangle_raster(frame) -> np.ndarray:
    """Triangle id (Hr, Wr) int64 at every raster cell of the padded frame; outside: the nearest triangle."""
    from scipy import ndimage

    from ._warp import _rasterise_exact

    r = RASTER_SCALE
    h, w = (frame.height + 2 * PAD) * r, (frame.width + 2 * PAD) * r
    verts = (frame.shape + PAD) * r
    index, _ = _rasterise_exact(verts, frame.triangles, h, w)
    _, (iy, ix) = ndimage.distance_transform_edt(index < 0, return_indices=True)
    return index[iy, ix].astype(np.int64)


def _boundary_edges(triangles: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    return uniq[counts == 1]


def _signed_distance(frame, scale: float) -> np.ndarray:
    """Signed distance (Hp, Wp) float32 in image pixels to the face's outline, positive inside, plus MASK_OUTSET."""
    from ._warp import _rasterise_exact

    hp, wp = frame.height + 2 * PAD, frame.width + 2 * PAD
    verts = frame.shape + PAD
    inside = _rasterise_exact(verts, frame.triangles, hp, wp)[0] >= 0
    ys, xs = np.mgrid[0:hp, 0:wp]
    q = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    edges = verts[_boundary_edges(frame.triangles)]  # (E, 2, 2)
    a, d = edges[:, 0], edges[:, 1] - edges[:, 0]
    t = np.clip(np.einsum("qed,ed->qe", q[:, None] - a[None], d) / np.maximum((d * d).sum(1), 1e-12), 0, 1)
    dist = np.linalg.norm(q[:, None] - (a[None] + t[..., None] * d[None]), axis=2).min(axis=1).reshape(hp, wp)
    return (np.where(inside, dist, -dist) * scale + MASK_OUTSET).astype(np.float32)


def _interpolation_matrix(size: int) -> np.ndarray:
    """(S, n) linear interpolation of ``size`` pixels from the coarse grid's n nodes along one axis."""
    n, step = grid_nodes(size), grid_step(size)
    pos = np.arange(size) / step
    lo = np.floor(pos).astype(int)
    B = np.zeros((size, n))
    B[np.arange(size), lo] = 1 - (pos - lo)
    B[np.arange(size), lo + 1] = pos - lo
    return B


# --------------------------------------------------------------------------- graph building
class _Graph:
    """Nodes and initializers of an ONNX graph, with generated names."""

    def __init__(self, scope: str = ""):
        self.nodes, self.initializers, self._n, self.scope = [], [], 0, scope

    def _name(self, prefix: str) -> str:
        self._n += 1
        return f"{self.scope}{prefix}_{self._n}"

    def const(self, value, dtype=np.float32) -> str:
        from onnx import numpy_helper

        name = self._name("k")
        self.initializers.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, op_type: str, *inputs, outputs=None, n_out: int = 1, **attrs):
        from onnx import helper

        outs = list(outputs) if outputs else [self._name(op_type.lower()) for _ in range(n_out)]
        self.nodes.append(helper.make_node(op_type, list(inputs), outs, **attrs))
        return outs[0] if len(outs) == 1 else outs

    def ints(self, *values) -> str:
        return self.const(values, np.int64)


def _stage_input(g: _Graph, xy: str):
    """(points on the disk [N, 2], row is non-finite [N, 1] bool)."""
    bad2 = g.op("IsNaN", g.op("Sub", xy, xy))  # NaN for NaN and +-inf
    bad = g.op("Cast", g.op("ReduceMax", g.op("Cast", bad2, to=1), axes=[1], keepdims=1), to=9)
    x0 = g.op("Where", bad2, g.const(0.0), xy)
    r = g.op("Sqrt", g.op("ReduceSum", g.op("Mul", x0, x0), g.ints(1), keepdims=1))
    return g.op("Div", x0, g.op("Max", r, g.const(1.0))), bad


def _stage_tps(g: _Graph, xy: str, f: _FaceArrays) -> tuple[str, tuple[str, str]]:
    """(c [N, n_c] float32, the spline's terms in float64: its kernels at the K points [N, K] and the points
    [N, 2]): the thin-plate spline in float64."""
    x = g.op("Cast", xy, to=11)
    diff = g.op("Sub", g.op("Unsqueeze", x, g.ints(1)), g.const(f.tps_points[None], np.float64))
    r2 = g.op("Mul", g.op("ReduceSum", g.op("Mul", diff, diff), g.ints(2), keepdims=0),
              g.const(f.epsilon**2, np.float64))
    log = g.op("Log", g.op("Max", r2, g.const(1e-300, np.float64)))  # r^2 log r = r2 log(r2) / 2; 0 at r = 0
    phi = g.op("Mul", g.op("Mul", r2, g.const(0.5, np.float64)), log)
    c = g.op("Add", g.op("MatMul", phi, g.const(f.tps_kernel, np.float64)),
             g.op("MatMul", x, g.const(f.tps_linear, np.float64)))
    return g.op("Cast", g.op("Add", c, g.const(f.tps_constant, np.float64)), to=1), (phi, x)


def _stage_texture(g: _Graph, c: str, terms: tuple[str, str], f: _FaceArrays, *, distinct: bool = False) -> str:
    """The frame images [N, C * Hp * Ws] in grey levels, not yet rounded (with ``distinct``, only their distinct
    columns, [N, U]: see :func:`_distinct_columns`): ``c`` [N, n_c] times the texture modes, or, when the
    spline has fewer terms than c has parameters, its ``terms`` ([N, K], [N, 2]) times the modes folded into
    the spline's weights (the same product in fewer multiplications: 0.007 grey levels apart at most on the
    real-video bundle, 186 parameters from 137 terms)."""
    weights, bias = _texture_weights(f)
    x = c if weights is None else g.op("Cast", g.op("Concat", *terms, axis=1), to=1)
    weights = f.tex_c if weights is None else weights
    if distinct:
        first, _ = _distinct_columns(f)
        weights, bias = weights[:, first], bias[first]
    return g.op("Add", g.op("MatMul", x, g.const(weights)), g.const(bias))


def _distinct_columns(f: _FaceArrays) -> tuple[np.ndarray, np.ndarray]:
    """(first (U,): a column of the frame images for each distinct one (the model's texture columns, once each,
    and one black column), expand (C * Hp * Ws,): the frame images' columns as places among them).

    The frame image repeats the face's border outwards (its padding, the reference frame outside the mask)
    and carries black columns: about a third of its columns repeat another, and its product need not
    compute them twice."""
    _, first, expand = np.unique(f.tex_ids, return_index=True, return_inverse=True)
    return first, expand.ravel()


def _texture_weights(f: _FaceArrays) -> tuple[np.ndarray | None, np.ndarray]:
    """(weights [K + 2, C * Hp * Ws] float32 of the spline's terms, or None where c's own product is smaller;
    the constant texture [C * Hp * Ws]), computed in float64."""
    if len(f.tps_points) + 2 >= f.tex_c.shape[0]:
        return None, f.tex0
    modes = f.tex_c.astype(np.float64)
    weights = np.concatenate([f.tps_kernel, f.tps_linear]) @ modes
    return weights.astype(np.float32), (f.tps_constant @ modes + f.tex0).astype(np.float32)


def _rounded(g: _Graph, t: str) -> str:
    """Grey levels ``t`` rounded as the numpy path rounds its texture."""
    return g.op("Floor", g.op("Add", g.op("Clip", t, g.const(0.0), g.const(255.0)), g.const(0.5)))


def _frames(g: _Graph, t: str, f: _FaceArrays) -> str:
    """Frame images ``t`` [..., C * Hp * Ws] as [..., C, Hp, Ws]."""
    return g.op("Reshape", t, g.ints(-1, f.channels, _padded_size(f)[0], _stride(f)))


def _texture_output(g: _Graph, ref: str, f: _FaceArrays, *, output: str | None = "texture") -> str:
    """[N, Hf, Wf, 3] uint8 RGB from rounded frame images ``ref`` [N, C, Hp, Ws]: without their padding."""
    h, w = f.frame.height, f.frame.width
    t = g.op("Slice", ref, g.ints(PAD, PAD), g.ints(PAD + h, PAD + w), g.ints(2, 3))
    t = g.op("Transpose", g.op("Cast", t, to=2), perm=[0, 2, 3, 1])
    if f.channels == 1:
        t = g.op("Expand", t, g.ints(1, 1, 1, 3))
    return g.op("Identity", t, outputs=[output] if output else None)


def _stage_affines(g: _Graph, lm: str, f: _FaceArrays) -> str:
    """Per-triangle inverse affine maps [N, T * 6] (rows of 2 x 3) of image pixels to padded frame pixels."""
    fr = f.frame
    tri = fr.triangles
    T = len(tri)
    v = g.op("Reshape", g.op("Gather", lm, g.ints(*tri.ravel()), axis=1), g.ints(-1, T, 3, 2))
    p0, p1, p2 = g.op("Split", v, g.ints(1, 1, 1), axis=2, n_out=3)  # [N, T, 1, 2]
    e = g.op("Concat", g.op("Sub", p1, p0), g.op("Sub", p2, p0), axis=2)  # [N, T, 2, 2] rows e1, e2
    inv = _inverse_2x2(g, g.op("Transpose", e, perm=[0, 1, 3, 2]))  # barycentric 1, 2 of an offset from p0
    p0c = g.op("Transpose", p0, perm=[0, 1, 3, 2])  # [N, T, 2, 1]
    bary = g.op("Concat", inv, g.op("Neg", g.op("MatMul", inv, p0c)), axis=3)  # [N, T, 2, 3]
    q = fr.shape[tri] + PAD  # (T, 3, 2)
    Q = np.stack([q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]], axis=-1)  # (T, 2, 2) columns
    # frame point = q0 + Q @ (barycentric 1, 2)
    A = g.op("Add", g.op("MatMul", g.const(Q), bary), g.const(np.concatenate([np.zeros((T, 2, 2)), q[:, 0, :, None]],
                                                                               axis=2)))
    return g.op("Reshape", A, g.ints(-1, T * 6))


def _inverse_2x2(g: _Graph, M: str) -> str:
    """Inverse of [N, T, 2, 2] matrices (degenerate ones: a huge finite inverse)."""
    a, b, c, d = (g.op("Slice", M, g.ints(i, j), g.ints(i + 1, j + 1), g.ints(2, 3))
                  for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    det = g.op("Sub", g.op("Mul", a, d), g.op("Mul", b, c))
    tiny = g.const(1e-9)
    det = g.op("Where", g.op("Less", g.op("Abs", det), tiny), tiny, det)
    row0 = g.op("Concat", d, g.op("Neg", b), axis=3)
    row1 = g.op("Concat", g.op("Neg", c), a, axis=3)
    return g.op("Div", g.op("Concat", row0, row1, axis=2), det)


def grid_step(size: int) -> int:
    """Image pixels between the coarse grid's points for ``size`` x ``size`` images (GRID_STEP, fewer for small
    images)."""
    return max(1, min(GRID_STEP, int(size) // (GRID_MIN_NODES - 1)))


def grid_nodes(size: int) -> int:
    """Points per side of the coarse grid: ``grid_step(size)`` pixels apart from pixel 0, the last past pixel S - 1
    (every pixel lies in a grid cell, the last cell maybe partly past the image)."""
    return (int(size) - 1) // grid_step(size) + 2


def _grid_nodes(size: int) -> np.ndarray:
    """(G, 3) homogeneous image points of the coarse grid, rows then columns."""
    t = np.arange(grid_nodes(size)) * float(grid_step(size))
    ys, xs = np.meshgrid(t, t, indexing="ij")
    return np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=1)


def _disk_cells() -> np.ndarray:
    """(D * D, 2) centres of the disk table's cells over [-1, 1]^2, projected on the unit disk, rows then columns."""
    t = np.linspace(-1.0, 1.0, DISK_CELLS)
    ys, xs = np.meshgrid(t, t, indexing="ij")
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    return xy / np.maximum(np.linalg.norm(xy, axis=1, keepdims=True), 1.0)


def _triangles_at(shape: np.ndarray, triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(G,) the triangle of ``shape`` each of ``points`` ((G, 3) homogeneous) lies in: the last one drawn where they
    overlap (as the numpy path draws them), the least outside one for points outside the face."""
    from ._warp import _lowest_barycentric

    low = _lowest_barycentric(points, shape, triangles)  # (G, T)
    T = len(triangles)
    return np.argmax(np.where(low >= -1e-9, 2.0 + np.arange(T) / T, low), axis=1)


def _disk_table(face, f: _FaceArrays, size: int) -> np.ndarray:
    """(D * D, G) uint8 (int32 past 255 triangles): the triangle each grid point of ``face`` lies in, per disk cell."""
    lm = face.landmarks(_disk_cells(), size=(size, size))
    nodes = _grid_nodes(size)
    table = np.stack([_triangles_at(shape, f.frame.triangles, nodes) for shape in lm])
    return table.astype(np.uint8 if f.frame.n_triangles < 256 else np.int32)


def _stage_start(g: _Graph, xy: str, face, f: _FaceArrays, size: int) -> str:
    """[N, G] int64: each grid point's triangle for the disk cell nearest each point ``xy`` (on the unit disk)."""
    cell = g.op("Round", g.op("Mul", g.op("Add", xy, g.const(1.0)), g.const(0.5 * (DISK_CELLS - 1))))
    flat = g.op("ReduceSum", g.op("Mul", cell, g.const([1.0, float(DISK_CELLS)])), g.ints(1), keepdims=0)
    rows = g.op("Gather", g.const(_disk_table(face, f, size), None), g.op("Cast", flat, to=7), axis=0)
    return g.op("Cast", rows, to=7)


def _body_map(b: _Graph, A: str, start: str, f: _FaceArrays, size: int) -> str:
    """Frame points [1, G, 2] (padded frame pixels) of one face's grid points, from its maps ``A`` [1, T * 6] and
    start triangles ``start`` [1, G].

    The start triangle (the table's, for a nearby face) maps the point into the frame; the frame's
    triangle-id raster there names the triangle the point is in for this face (the start's neighbour
    when the start was wrong: faces of one disk cell differ by a pixel or two), whose map is applied.
    Near an edge either map gives nearly the same point (the warp is continuous). Where the shape folds
    (eyelids crossing near the disk's rim) the numpy path draws the last of the overlapping triangles and
    its map jumps; interpolated between grid points, pixels within a grid cell of the fold then differ
    from it (the one known departure from its pixels besides the sampling, see docs/onnx.md).
    """
    raster = _triangle_raster(f.frame)
    nodes = _grid_nodes(size)
    at = partial(_evaluate, b, A, b.const(nodes[:, 0]), b.const(nodes[:, 1]), len(nodes))
    cell = b.op("Min", b.op("Max", b.op("Round", b.op("Mul", at(start), b.const(float(RASTER_SCALE)))), b.const(0.0)),
                b.const([[raster.shape[1] - 1.0], [raster.shape[0] - 1.0]]))
    flat = b.op("ReduceSum", b.op("Mul", cell, b.const([[1.0], [float(raster.shape[1])]])), b.ints(1), keepdims=0)
    idx = b.op("GatherElements", b.const(raster.ravel()[None], np.int64), b.op("Cast", flat, to=7), axis=1)
    return b.op("Transpose", at(idx), perm=[0, 2, 1])


def _evaluate(g: _Graph, A: str, gx: str, gy: str, G: int, idx: str) -> str:
    """The maps of triangles ``idx`` [1, G] applied to the grid points: frame points [1, 2, G]."""
    entry = g.const((np.arange(2)[None, :] * 3 + np.arange(3)[:, None]).reshape(1, 6, 1), np.int64)  # [col, row]
    gi = g.op("Add", g.op("Mul", g.op("Unsqueeze", idx, g.ints(1)), g.const(6, np.int64)), entry)  # [1, 6, G]
    a = g.op("GatherElements", A, g.op("Reshape", gi, g.ints(0, -1)), axis=1)
    c0, c1, c2 = g.op("Split", g.op("Reshape", a, g.ints(0, 3, 2, G)), g.ints(1, 1, 1), axis=1, n_out=3)
    return g.op("Squeeze", g.op("Add", g.op("Add", g.op("Mul", c0, gx), g.op("Mul", c1, gy)), c2), g.ints(1))


def _padded_size(f: _FaceArrays) -> tuple[int, int]:
    return f.frame.height + 2 * PAD, f.frame.width + 2 * PAD


def _stride(f: _FaceArrays) -> int:
    """Ws: the stored rows' length (the padded frame's and the black columns)."""
    return _padded_size(f)[1] + BLACK_COLUMNS


def _phase_weights() -> np.ndarray:
    """(F * F, 4) bilinear weights of the taps (y, x), (y, x + 1), (y + 1, x), (y + 1, x + 1) at the
    sub-texel offsets (k_y / F, k_x / F), row k_y * F + k_x."""
    k = np.arange(PHASES) / PHASES
    ky, kx = (a.ravel() for a in np.meshgrid(k, k, indexing="ij"))
    return np.stack([(1 - ky) * (1 - kx), (1 - ky) * kx, ky * (1 - kx), ky * kx], axis=1)


def _body_samples(b: _Graph, planes: str, f: _FaceArrays) -> str:
    """One face's frame image upsampled PHASES times per axis, [C * L * F * F] laid out [C, L, F * F]: for each
    channel and texel t_y * Ws + t_x (L = (Hp - 1) * Ws - 1 of them, the black columns' included), the
    bilinear samples at its F * F sub-texel offsets (a pixel's neighbours read the same few cache lines).
    One matrix product of the four shifted frame images (``planes`` [C, Hp, Ws], each tap a contiguous
    slice of a channel's rows): exact bilinear values, not a resampling."""
    C, (hp, _), ws = f.channels, _padded_size(f), _stride(f)
    L = (hp - 1) * ws - 1
    rows = b.op("Reshape", planes, b.ints(C, hp * ws))
    taps = [b.op("Slice", rows, b.ints(o), b.ints(o + L), b.ints(1)) for o in (0, 1, ws, ws + 1)]
    taps = b.op("Reshape", b.op("Concat", *taps, axis=0), b.ints(4, C * L))
    return b.op("Reshape", b.op("Gemm", taps, b.const(_phase_weights().T), transA=1), b.ints(-1))


def _body_coarse(b: _Graph, p: str, bad: str, f: _FaceArrays, size: int, sampling: str) -> str:
    """[3, n, n] at one face's grid points (frame points ``p`` [1, G, 2]): the frame point (NaN -> 0; for
    ``"nearest"`` in samples, x, y times PHASES + 0.5, floored: the nearest sample), clipped inside what
    is read, and the signed distance to the outline (-1 for a bad row)."""
    hp, wp = _padded_size(f)
    n = grid_nodes(size)
    p = b.op("Where", b.op("IsNaN", p), b.const(0.0), p)
    top = 1.0 - 0.5 / PHASES - 1e-3 if sampling == "nearest" else 0.001  # nearest: the last sample is at Wp - 1 - 1 / F
    p = b.op("Min", b.op("Max", p, b.const(0.0)), b.const([wp - 1 - top, hp - 1 - top]))
    norm = b.op("Sub", b.op("Mul", p, b.const([2.0 / (wp - 1), 2.0 / (hp - 1)])), b.const(1.0))
    sdf = b.const(_signed_distance(f.frame, f.frame_scale)[None, None])
    dist = b.op("GridSample", sdf, b.op("Reshape", norm, b.ints(1, n, n, 2)), mode="bilinear", padding_mode="border",
                align_corners=1)  # [1, 1, n, n]
    dist = b.op("Reshape", b.op("Where", bad, b.const(-1.0), dist), b.ints(1, n, n))
    if sampling == "nearest":
        p = b.op("Add", b.op("Mul", p, b.const(float(PHASES))), b.const(0.5))
    return b.op("Concat", b.op("Reshape", b.op("Transpose", p, perm=[0, 2, 1]), b.ints(2, n, n)), dist, axis=0)


def _interpolated(b: _Graph, X: str, size: int) -> tuple[str, str]:
    """The coarse planes ``X`` [3, n, n] at every pixel: (frame point [2, S * S], signed distance [1, S * S]), by
    two matrix products (the map is continuous and affine inside triangles): along x from the grid's
    columns, then along y within each grid row's cell, from its two rows (a product of two terms a pixel,
    not of one per grid row)."""
    n, step = grid_nodes(size), grid_step(size)
    rows = b.op("Split", b.op("MatMul", X, b.const(_interpolation_matrix(size).T)), b.ints(2, 1), axis=0,
                n_out=2)  # [k, n, S]
    t = np.arange(step) / step
    weights = b.const(np.stack([1 - t, t], axis=1))  # [step, 2]
    return tuple(_within_cells(b, r, k, weights, n, step, size) for r, k in zip(rows, (2, 1)))


def _within_cells(b: _Graph, rows: str, k: int, weights: str, n: int, step: int, size: int) -> str:
    """[k, S * S] from ``k`` planes' values at the grid rows ``rows`` [k, n, S]: each cell's ``step`` pixel rows
    from its two grid rows (one batched product), the rows past the image cut."""
    pair = [b.op("Unsqueeze", b.op("Slice", rows, b.ints(lo), b.ints(lo + n - 1), b.ints(1)), b.ints(2))
            for lo in (0, 1)]
    cells = b.op("Reshape", b.op("Concat", *pair, axis=2), b.ints(k * (n - 1), 2, size))
    out = b.op("Reshape", b.op("MatMul", weights, cells), b.ints(k, (n - 1) * step, size))
    if (n - 1) * step > size:
        out = b.op("Slice", out, b.ints(0), b.ints(size), b.ints(1))
    return b.op("Reshape", out, b.ints(k, size * size))


def _as_image(b: _Graph, planes: str, size: int) -> str:
    """[S, S, 3] uint8 from channel planes [3 * S * S] float (truncated: they hold value + 0.5)."""
    vals = b.op("Reshape", b.op("Cast", planes, to=2), b.ints(3, size * size))
    return b.op("Reshape", b.op("Transpose", vals, perm=[1, 0]), b.ints(size, size, 3))


def _outside_reads(b: _Graph, flat: str, dist: str, black: float) -> str:
    """Read indices ``flat`` [1, S * S] with the pixels outside the outline (``dist`` < 0) sent to ``black``
    (past every index inside): ``Max`` with :func:`_outside_ramp` (a ``Where`` costs ten times more)."""
    return b.op("Max", flat, _outside_ramp(b, dist, black))


def _outside_ramp(b: _Graph, dist: str, black: float) -> str:
    """``black`` where the signed distance ``dist`` is negative (outside the outline), 0 on it and inside: a
    clipped ramp so steep (1e30 per pixel) that no pixel of a real outline falls on its slope (at 1e9 a pixel
    within 0.0005 px outside read some sample between: a stray colour on the outline)."""
    return b.op("Clip", b.op("Mul", dist, b.const(-1e30)), b.const(0.0), b.const(float(black)))


def _body_warp_bilinear(b: _Graph, X: str, planes: str, f: _FaceArrays, size: int) -> str:
    """One face [S, S, 3] uint8 from its coarse planes ``X`` [3, n, n] and frame image ``planes`` [C, Hp, Ws]:
    the four texels around each pixel's frame point are read (``GatherElements``) and blended bilinearly,
    as the numpy path does; pixels outside the outline read black texels (of the black columns, past
    every texel a pixel inside reads: x <= Wp - 2)."""
    (hp, wp), ws = _padded_size(f), _stride(f)
    L, SS = hp * ws, size * size
    tex = b.op("Reshape", planes, b.ints(1, -1))
    q, dist = _interpolated(b, X, size)
    whole = b.op("Floor", q)
    frac = b.op("Sub", q, whole)
    flat = _outside_reads(b, b.op("MatMul", b.const([[1.0, ws]]), whole), dist, float((hp - 2) * ws + wp))
    flat = b.op("Cast", b.op("Reshape", flat, b.ints(1, 1, SS)), to=6)  # int32
    chan = np.arange(3) * L if f.channels == 3 else np.zeros(3, int)  # grey: three reads of one plane
    offs = (np.array([0, 1, ws, ws + 1])[None, :] + chan[:, None]).reshape(3, 4, 1)
    taps = b.op("Add", flat, b.const(offs, np.int32))  # [3, 4, SS]
    vals = b.op("GatherElements", tex, b.op("Reshape", taps, b.ints(1, -1)), axis=1)
    w = b.op("Reshape", b.op("Concat", b.op("Sub", b.const(1.0), frac), frac, axis=0), b.ints(2, 2, SS))
    wx, wy = b.op("Split", w, b.ints(1, 1), axis=1, n_out=2)  # [2, 1, SS]: (1 - f, f) along x and along y
    W = b.op("Reshape", b.op("Mul", wy, b.op("Reshape", wx, b.ints(1, 2, SS))), b.ints(1, 4, SS))
    return _as_image(b, b.op("ReduceSum", b.op("Mul", b.op("Reshape", vals, b.ints(3, 4, SS)), W), b.ints(1),
                             keepdims=0), size)


def _body_warp_nearest(b: _Graph, X: str, planes: str, f: _FaceArrays, size: int) -> str:
    """One face [S, S, 3] uint8 from its coarse planes ``X`` [3, n, n] and frame image ``planes`` [C, Hp, Ws].

    The coarse planes are interpolated to every pixel (two matrix products: the map is continuous and
    affine inside triangles); each pixel reads, for each channel, the upsampled frame image's sample
    nearest its frame point (one ``GatherElements``: about a nanosecond a read, where ``GridSample``
    takes twenty), at an index looked up from its floored sample point (:func:`_read_index`). Pixels
    outside the outline read black samples.
    """
    samples = _body_samples(b, planes, f)
    u, dist = _interpolated(b, X, size)
    table, black, chan = _read_index(f)
    parts = b.op("GatherElements", b.const(table), b.op("Cast", u, to=6), axis=1)  # u > 0: the cast floors
    flat = b.op("MatMul", b.const([[1.0, 1.0]]), parts)  # [1, SS]: the x and y parts summed
    flat = b.op("Cast", _outside_reads(b, flat, dist, black), to=6)
    idx = b.op("Add", flat, b.const(chan, np.int32))  # [3, SS]
    return _as_image(b, b.op("GatherElements", samples, b.op("Reshape", idx, b.ints(-1)), axis=0), size)


def _read_index(f: _FaceArrays) -> tuple[np.ndarray, int, np.ndarray]:
    """A pixel's read index in :func:`_body_samples`' layout, looked up by its sample point (x, y) = F * texel +
    phase: ((2, T) float32 table whose rows give x's and y's part of the index, the index outside pixels
    read, (3, 1) offsets per channel).

    The index (c * L + t_y * Ws + t_x) * K + p_x + F * p_y (K = F * F samples a texel) is
    X(x) + Y(y) + K L c, with X(x) = x + (K - F) floor(x / F) and Y(y) = F y + (K Ws - F^2) floor(y / F):
    one lookup of the two floored coordinates in the table (in place of four floors and their sums).
    Texel (Hp - 2, Wp), in the black columns, reads black at every phase and lies past every texel a
    channel-0 read inside the face reaches (t_x <= Wp - 2), so ``Max`` sends an outside pixel there. A grey
    face reads its one channel three times."""
    F, (hp, wp), ws = PHASES, _padded_size(f), _stride(f)
    K, L = F * F, (hp - 1) * ws - 1
    if K * L >= 2**24:  # the channels' offsets are added in int32
        raise ValueError(f"the reference frame ({f.frame.width}x{f.frame.height}) is too large for the graph's "
                         "float32 read index")
    v = np.arange(F * max(hp, wp))  # past every sample point inside the frame: F * (Wp - 2) + 1 at most
    table = np.stack([v + (K - F) * (v // F), F * v + (K * ws - F * F) * (v // F)]).astype(np.float32)
    chan = np.arange(3) * K * L if f.channels == 3 else np.zeros(3, int)
    return table, ((hp - 2) * ws + wp) * K, chan.reshape(3, 1)


def _stage_faces(g: _Graph, A: str, start: str, bad: str, t: str, f: _FaceArrays, size: int, sampling: str) -> None:
    """``image`` [N, S, S, 3] and ``texture`` uint8 from the frame images' distinct columns ``t`` [N, U]: a
    ``Loop`` over the faces, each rounded, laid out as its frame image, mapped and warped on its own.

    One face's tensors (a few MB) stay in the CPU's cache from op to op: about five times faster per
    element than the same ops over the whole batch, which go through memory.
    """
    from onnx import TensorProto, helper

    b = _Graph(scope="face_")
    i = b.op("Unsqueeze", "i", b.ints(0))
    p = _body_map(b, b.op("Gather", A, i, axis=0), b.op("Gather", start, i, axis=0), f, size)  # [1, G, 2]
    bad_i = b.op("Unsqueeze", b.op("Gather", bad, i, axis=0), b.ints(2, 3))
    row = _rounded(b, b.op("Gather", t, i, axis=0))  # [1, U]: the distinct columns
    ref = _frames(b, b.op("GatherElements", row, b.const(_distinct_columns(f)[1][None], np.int64), axis=1), f)
    tex = b.op("Squeeze", _texture_output(b, ref, f, output=None), b.ints(0))
    planes = b.op("Add", b.op("Squeeze", ref, b.ints(0)), b.const(0.5))  # the cast truncates: + 0.5 rounds
    warp = _body_warp_nearest if sampling == "nearest" else _body_warp_bilinear
    img = warp(b, _body_coarse(b, p, bad_i, f, size, sampling), planes, f, size)
    b.op("Identity", "cond", outputs=["cond_out"])
    b.op("Identity", img, outputs=["face"])
    b.op("Identity", tex, outputs=["face_texture"])
    value = helper.make_tensor_value_info
    inputs = [value("i", TensorProto.INT64, []), value("cond", TensorProto.BOOL, [])]
    outputs = [value("cond_out", TensorProto.BOOL, []), value("face", TensorProto.UINT8, [size, size, 3]),
               value("face_texture", TensorProto.UINT8, [f.frame.height, f.frame.width, 3])]
    body = helper.make_graph(b.nodes, "one_face", inputs, outputs, initializer=b.initializers)
    n = g.op("Squeeze", g.op("Slice", g.op("Shape", A), g.ints(0), g.ints(1)), g.ints(0))
    g.op("Loop", n, "", outputs=["image", "texture"], body=body)


def onnx_graph(face, *, size: int = 256, image: bool = True, sampling: str = SAMPLING, metadata: dict | None = None):
    """The ONNX model (an ``onnx.ModelProto``) of ``face`` at ``size`` x ``size`` pixels.

    Parameters
    ----------
    face : Face
        ``bundle.face("actor")`` or an avatar: an appearance model and its thin-plate-spline mapping.
    size : int
        Height and width of the ``image`` output (``landmarks`` are in its pixels).
    image : bool
        With the ``image`` output; without, the graph is the light one hosts that draw the mesh
        themselves want (``landmarks``, ``texture``, ``c``: no warp).
    sampling : {"nearest", "bilinear"}
        How ``image`` reads the texture: the nearest of PHASES x PHASES bilinear samples per texel (about
        three times faster; 0.5-0.7 grey levels mean abs from the numpy path's pixels on real faces), or
        bilinearly from the texels as the numpy path does (about 0.2).
    metadata : dict, optional
        String-valued ``metadata_props`` to add.

    Returns
    -------
    model : onnx.ModelProto

    Raises
    ------
    ValueError
        ``size`` is not an integer from 8 to 2048, ``sampling`` not one of :data:`SAMPLINGS`.
    """
    size = _check_side(size)
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling: expected one of {', '.join(SAMPLINGS)}, got {sampling!r}")
    f = _face_arrays(face, size)
    g = _Graph()
    xy, bad = _stage_input(g, "disk_xy")
    c, terms = _stage_tps(g, xy, f)
    nan = g.const(np.nan)
    g.op("Where", bad, nan, c, outputs=["c"])
    lm = g.op("Add", g.op("MatMul", c, g.const(f.shape_c)), g.const(f.shape0))
    lm = g.op("Reshape", lm, g.ints(-1, f.frame.n_points, 2))  # explicit P: an empty batch reshapes too
    g.op("Where", g.op("Unsqueeze", bad, g.ints(2)), nan, lm, outputs=["landmarks"])
    t = _stage_texture(g, c, terms, f, distinct=image)
    if image:
        _stage_faces(g, _stage_affines(g, lm, f), _stage_start(g, xy, face, f, size), bad, t, f, size, sampling)
    else:
        _texture_output(g, _frames(g, _rounded(g, t), f), f)
    return _model(g, f, size, image=image, metadata={"sampling": sampling if image else "none", **(metadata or {})})


def _model(g: _Graph, f: _FaceArrays, size: int, *, image: bool, metadata: dict | None):
    """The checked ModelProto of the graph ``g`` built for face ``f``, with its metadata."""
    import onnx
    from onnx import TensorProto, helper

    P, n_c = f.frame.n_points, f.shape_c.shape[0]
    outputs = [helper.make_tensor_value_info("image", TensorProto.UINT8, ["N", size, size, 3])] if image else []
    outputs += [helper.make_tensor_value_info("landmarks", TensorProto.FLOAT, ["N", P, 2]),
                helper.make_tensor_value_info("c", TensorProto.FLOAT, ["N", n_c]),
                helper.make_tensor_value_info("texture", TensorProto.UINT8, ["N", f.frame.height, f.frame.width, 3])]
    graph = helper.make_graph(g.nodes, f"facedisk_{f.name}", [helper.make_tensor_value_info(
        "disk_xy", TensorProto.FLOAT, ["N", 2])], outputs, initializer=g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="facedisk",
                              doc_string=f"facedisk synthesizer: disk point -> face ({f.name})")
    model.ir_version = min(model.ir_version, 8)  # onnxruntime-web and older runtimes
    props = {"face": f.name, "opset": str(OPSET), "size": str(size), "colour": "RGB",
             "frame": json.dumps({"width": f.frame.width, "height": f.frame.height}), **(metadata or {})}
    onnx.helper.set_model_props(model, {k: str(v) for k, v in props.items()})
    onnx.checker.check_model(model)
    return model


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def bundle_metadata(bundle) -> dict:
    """The ONNX metadata of a bundle: its file name and sha256, and its emotion sectors when labelled."""
    out = {}
    if bundle.path is not None and Path(bundle.path).is_file():
        out["bundle"] = Path(bundle.path).name
        out["sha256"] = _sha256(Path(bundle.path))
    table = getattr(bundle, "sector_table", lambda: None)()
    if table is not None:
        out["sectors"] = json.dumps(table)
    return out


def export_onnx(bundle, path, *, face: str = "actor", size: int = 256, image: bool = True,
                sampling: str = SAMPLING) -> Path:
    """Write the ONNX synthesizer of one face of ``bundle`` to ``path``.

    Parameters
    ----------
    bundle : Bundle
    path : str or Path
        The ``.onnx`` file (an ONNX model there is replaced atomically; any other file is never
        overwritten: ``FileExistsError``).
    face : str
        ``"actor"`` or the name of one of the bundle's avatars.
    size : int
        Height and width of the faces.
    image : bool
        With the ``image`` output (see :func:`onnx_graph`).
    sampling : {"nearest", "bilinear"}
        How the image reads the texture (see :func:`onnx_graph`).

    Returns
    -------
    path : Path

    Raises
    ------
    FileExistsError
        ``path`` is a file that is not an ONNX model (a bundle given as the output, say).
    IsADirectoryError, FileNotFoundError
        ``path`` is a folder, or its folder does not exist.
    """
    import os

    path = check_output_file(path)
    if path.is_file() and path.stat().st_size and not _is_onnx(path):  # an empty file holds nothing to lose
        raise FileExistsError(f"{path}: exists and is not an ONNX model; refusing to overwrite it")
    model = onnx_graph(bundle.face(face), size=size, image=image, sampling=sampling, metadata=bundle_metadata(bundle))
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_bytes(model.SerializeToString())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _is_onnx(path: Path) -> bool:
    """Whether the file at ``path`` parses as an ONNX model with a graph."""
    from google.protobuf.message import DecodeError
    from onnx import ModelProto

    model = ModelProto()
    try:
        model.ParseFromString(path.read_bytes())
    except (DecodeError, RuntimeWarning):
        return False
    return model.HasField("graph")


# --------------------------------------------------------------------------- running it
class OnnxSynthesizer:
    """An exported synthesizer run by onnxruntime.

    Parameters
    ----------
    model : str, Path, bytes or onnx.ModelProto
        The ``.onnx`` file (or its bytes) :func:`export_onnx` wrote.
    threads : int, optional
        onnxruntime's intra-op threads, 0 to 1024 (``None`` or 0: all cores).

    Attributes
    ----------
    metadata : dict
        The graph's ``metadata_props`` (bundle, sha256, face, opset, size, ...).
    size : int
    """

    def __init__(self, model, *, threads: int | None = None):
        import onnxruntime as ort

        if hasattr(model, "SerializeToString"):
            model = model.SerializeToString()
        elif not isinstance(model, (bytes, bytearray)):
            p = Path(model)
            if not p.is_file():
                raise FileNotFoundError(f"{p}: no such ONNX file")
            model = p.read_bytes()
        so = ort.SessionOptions()
        so.intra_op_num_threads = 0 if threads is None else check_number("threads", threads, integer=True, low=0,
                                                                          high=MAX_THREADS)
        so.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(model, so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ValueError(f"not a model onnxruntime can run ({str(exc).splitlines()[0]})") from None
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self.size = int(self.metadata.get("size", 0))

    def __call__(self, xy) -> dict:
        """Run the graph at disk points ``xy`` ((N, 2) or (2,)).

        Returns
        -------
        outputs : dict
            ``image`` (N, S, S, 3) uint8 RGB, ``landmarks`` (N, P, 2), ``c`` (N, n_c), ``texture``
            (N, Hf, Wf, 3) uint8 RGB.
        """
        pts = np.asarray(xy, np.float64)
        if pts.ndim == 1:
            pts = pts[None]
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"xy: expected (N, 2) disk points, got shape {np.shape(xy)}")
        if not np.isfinite(pts).all():
            raise ValueError("xy: expected finite disk coordinates")
        r = np.hypot(pts[:, 0], pts[:, 1])[:, None]  # onto the disk as the graph does, before float32 overflows
        pts = (pts / np.maximum(r, 1.0)).astype(np.float32)
        names = [o.name for o in self.session.get_outputs()]
        return dict(zip(names, self.session.run(names, {"disk_xy": pts})))

    def synthesize(self, xy) -> list[np.ndarray]:
        """Faces at disk points ``xy`` as ``Bundle.synthesize`` returns them (BGR uint8, OpenCV's order)."""
        out = self(xy)
        if "image" not in out:
            raise ValueError("the graph has no image output (exported without it, for hosts that draw the mesh)")
        return [np.ascontiguousarray(im[..., ::-1]) for im in out["image"]]


class OnnxFace:
    """A face (``Face``'s synthesis interface) whose faces come from its ONNX graph, run by onnxruntime.

    The graph is built in memory for each image size asked for and kept.

    Parameters
    ----------
    face : Face
        ``bundle.face("actor")`` or an avatar.
    metadata : dict, optional
        The graphs' metadata (:func:`bundle_metadata`).
    threads : int, optional
        onnxruntime's intra-op threads (``None``: all cores).
    sampling : {"nearest", "bilinear"}
        How the graphs' images read the texture (see :func:`onnx_graph`).
    """

    def __init__(self, face, *, metadata: dict | None = None, threads: int | None = None, sampling: str = SAMPLING):
        self.face = face
        self.sampling = sampling
        self.name = face.name
        self.model = face.model
        self._metadata = dict(metadata or {})
        self._threads = threads
        self._runs: dict[int, OnnxSynthesizer] = {}

    def __repr__(self):
        return f"OnnxFace({self.name!r})"

    def synthesizer(self, size: int = 256) -> OnnxSynthesizer:
        """The onnxruntime session of the graph at ``size`` x ``size`` (built on first use)."""
        size = _check_side(size)
        if size not in self._runs:
            graph = onnx_graph(self.face, size=size, sampling=self.sampling, metadata=self._metadata)
            self._runs[size] = OnnxSynthesizer(graph, threads=self._threads)
        return self._runs[size]

    @staticmethod
    def _side(size) -> int:
        try:
            h, w = (256, 256) if size is None else size
        except (TypeError, ValueError):
            raise ValueError(f"size: expected (height, width), got {size!r}") from None
        if h != w:
            raise ValueError(f"size: the ONNX synthesizer makes square images, got {h}x{w}")
        return h

    def synthesize(self, xy, *, size=None) -> list[np.ndarray]:
        """The faces at disk points ``xy`` ((M, 2) or (2,)), BGR uint8 as ``Face.synthesize`` gives them."""
        return self.synthesizer(self._side(size)).synthesize(xy)

    def landmarks(self, xy, *, size) -> np.ndarray:
        """(M, P, 2) landmarks, image pixels of the faces :meth:`synthesize` makes at ``size``."""
        return self.synthesizer(self._side(size))(xy)["landmarks"].astype(np.float64)


# --------------------------------------------------------------------------- the mesh
def _mesh_arrays(face, size: int) -> dict:
    model = face.model
    fr = model.frame
    pose = model.default_pose((size, size))
    mean = fr.shape * pose[0, 0] + pose[:, 2]
    uv = (fr.shape + 0.5) / np.array([fr.width, fr.height])
    return {"positions": mean, "uv": uv, "triangles": fr.triangles.astype(np.int64),
            "texture_size": [fr.width, fr.height]}


def write_mesh(face, path, *, size: int = 256) -> Path:
    """Write the reference-frame mesh of ``face`` (``.json`` or ``.glb``) for hosts that rasterise it.

    Vertex ``i`` is landmark ``i`` of the graph's ``landmarks`` output (image pixels, y down); its UV
    addresses the graph's ``texture`` output (origin top-left, pixel centres at ``(i + 0.5) / W``).
    The positions stored are the mean face's at ``size``.

    Parameters
    ----------
    face : Face
    path : str or Path
        ``.json`` (readable arrays) or ``.glb`` (glTF 2.0 binary: POSITION (x, -y, 0), TEXCOORD_0, indices).
    size : int

    Returns
    -------
    path : Path

    Raises
    ------
    ValueError
        ``size`` is not an integer from 8 to 2048, ``path`` has another suffix.
    IsADirectoryError, FileNotFoundError
        ``path`` is a folder, or its folder does not exist.
    """
    path = check_output_file(path)
    size = _check_side(size)
    m = _mesh_arrays(face, size)
    if path.suffix.lower() == ".json":
        doc = {"face": face.name, "image_size": [size, size], "landmarks_output": "landmarks",
               "texture_output": "texture", "uv_origin": "top-left", "texture_size": m["texture_size"],
               "positions": np.round(m["positions"], 4).tolist(), "uv": np.round(m["uv"], 6).tolist(),
               "triangles": m["triangles"].tolist()}
        path.write_text(json.dumps(doc, indent=1))
    elif path.suffix.lower() == ".glb":
        path.write_bytes(_glb(m, face.name))
    else:
        raise ValueError(f"{path}: expected a .json or .glb mesh file, got suffix {path.suffix!r}")
    return path


def _glb(m: dict, name: str) -> bytes:
    """A glTF 2.0 binary holding one indexed triangle mesh."""
    import struct

    pos = np.zeros((len(m["positions"]), 3), np.float32)
    pos[:, 0], pos[:, 1] = m["positions"][:, 0], -m["positions"][:, 1]  # glTF: y up
    uv = m["uv"].astype(np.float32)
    idx = m["triangles"].astype(np.uint32).ravel()
    blobs = [pos.tobytes(), uv.tobytes(), idx.tobytes()]
    offsets = np.cumsum([0] + [len(b) for b in blobs])
    views = [{"buffer": 0, "byteOffset": int(o), "byteLength": len(b)} for o, b in zip(offsets, blobs)]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
         "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
        {"bufferView": 1, "componentType": 5126, "count": len(uv), "type": "VEC2"},
        {"bufferView": 2, "componentType": 5125, "count": len(idx), "type": "SCALAR"},
    ]
    doc = {"asset": {"version": "2.0", "generator": "facedisk"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0, "name": name}],
           "meshes": [{"name": name, "primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2}]}],
           "buffers": [{"byteLength": int(offsets[-1])}], "bufferViews": views, "accessors": accessors}
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary = b"".join(blobs)
    binary += b"\0" * (-len(binary) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)

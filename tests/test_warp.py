"""Reference frame and piecewise-affine warps: planted affine warps, back-end agreement, round trips."""

from __future__ import annotations

import re

import cv2
import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import ReferenceFrame, generalized_procrustes, warp_from_reference, warp_to_reference
from facedisk.model._procrustes import apply_similarity
from facedisk.model._warp import triangulate

from _aam_data import talking_face


def _smooth_image(h=240, w=320, channels=None, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 255, (h // 8, w // 8) + (() if channels is None else (channels,))).astype(np.float32)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    img = cv2.GaussianBlur(img, (0, 0), 3)
    return np.clip(img, 0, 255).astype(np.uint8)


def _face_like_shape(seed=0, n=30):
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n - 6))
    outer = np.stack([np.cos(ang) * 1.0, np.sin(ang) * 1.3], axis=1)
    inner = rng.uniform(-0.5, 0.5, (6, 2))
    return np.concatenate([outer, inner])


@pytest.fixture(scope="module")
def frame():
    return ReferenceFrame.from_shape(_face_like_shape(), size=64)


def test_frame_geometry(frame):
    assert max(frame.height, frame.width) == 64
    assert frame.mask.shape == (frame.height, frame.width)
    assert frame.n_pixels == frame.mask.sum() == frame.triangle_index.shape[0] == frame.barycentric.shape[0]
    assert_allclose(frame.barycentric.sum(axis=1), 1.0, atol=1e-12)
    assert frame.barycentric.min() >= -1e-9
    # the shape spans size - 2 margin - 1 pixels and sits margin pixels in
    ext = frame.shape.max(axis=0) - frame.shape.min(axis=0)
    assert_allclose(ext.max(), 64 - 2 * frame.margin - 1)
    assert_allclose(frame.shape.min(axis=0), frame.margin)
    # transform maps the input shape to the frame shape
    assert_allclose(apply_similarity(frame.transform, _face_like_shape()), frame.shape, atol=1e-9)
    # the mask is the (nearly convex) shape: its area matches the triangles' area
    p = frame.shape[frame.triangles]
    u, v = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum()
    assert abs(frame.n_pixels - area) < 0.08 * area


def test_sample_points_identity_and_affine(frame):
    # under the frame's own shape, each masked pixel samples itself
    assert_allclose(frame.sample_points(frame.shape), frame.pixels, atol=1e-4)
    A = np.array([[1.3, 0.2, 40.0], [-0.1, 0.9, 25.0]])
    got = frame.sample_points(apply_similarity(A, frame.shape))
    assert_allclose(got, apply_similarity(A, frame.pixels), atol=1e-3)
    batch = frame.sample_points(np.stack([frame.shape, apply_similarity(A, frame.shape)]))
    assert batch.shape == (2, frame.n_pixels, 2)
    assert_allclose(batch[1], got, atol=1e-5)


@pytest.mark.parametrize("backend", ["opencv", "kornia"])
@pytest.mark.parametrize("channels", [None, 3])
def test_planted_affine_warp_recovered(frame, backend, channels):
    """Texture of image I under shape S == texture of affine-warped I under A(S)."""
    img = _smooth_image(channels=channels)
    S = apply_similarity(np.array([[1.5, 0, 80.0], [0, 1.5, 60.0]]), frame.shape)
    A = np.array([[0.9, -0.25, 30.0], [0.3, 1.1, -20.0]])
    warped = cv2.warpAffine(img, A, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC)
    t0 = warp_to_reference(img, S, frame, backend=backend)
    t1 = warp_to_reference(warped, apply_similarity(A, S), frame, backend=backend)
    assert t0.shape == ((frame.n_pixels,) if channels is None else (frame.n_pixels, 3))
    assert t0.dtype == np.float32
    assert np.abs(t0 - t1).mean() < 0.6
    assert np.abs(t0 - t1).max() < 4
    # and a wrong shape gives a clearly different texture
    t2 = warp_to_reference(warped, S, frame, backend=backend)
    assert np.abs(t0 - t2).mean() > 5


def test_backends_agree_and_batches(frame):
    rng = np.random.default_rng(5)
    imgs = [rng.integers(0, 256, (120, 150, 3), dtype=np.uint8) for _ in range(3)]
    imgs.append(rng.integers(0, 256, (100, 170, 3), dtype=np.uint8))  # another size in the batch
    shapes = np.stack([apply_similarity(np.array([[1.2, 0.1, 20 + i], [-0.1, 1.2, 10.0]]), frame.shape)
                       for i in range(4)])
    a = warp_to_reference(imgs, shapes, frame, backend="opencv")
    b = warp_to_reference(imgs, shapes, frame, backend="kornia")
    assert a.shape == b.shape == (4, frame.n_pixels, 3)
    assert np.abs(a - b).max() <= 1.0  # 1/255 of the range (noise: the hardest case)
    assert_allclose(a[2], warp_to_reference(imgs[2], shapes[2], frame), atol=0)
    fimg = imgs[0].astype(np.float32)
    assert np.abs(warp_to_reference(fimg, shapes[0], frame) - warp_to_reference(fimg, shapes[0], frame,
                                                                                 backend="kornia")).max() < 1e-2


def test_render_round_trip(frame):
    img = _smooth_image(channels=3, seed=1)
    S = apply_similarity(np.array([[1.1, 0.3, 100.0], [-0.3, 1.1, 70.0]]), frame.shape)
    tex = warp_to_reference(img, S, frame)
    for backend in ("opencv", "kornia"):
        out, mask = warp_from_reference(tex, S, frame, canvas=np.zeros_like(img), backend=backend, return_mask=True)
        assert out.shape == img.shape and out.dtype == np.uint8
        err = np.abs(out.astype(float) - img)[mask]
        assert abs(mask.sum() - frame.n_pixels * (1.1**2 + 0.3**2)) < 0.1 * frame.n_pixels
        assert err.mean() < 1.0, err.mean()
        assert (out[~mask] == 0).all()
    # over a background: pixels outside the face are the background's
    bg = np.full_like(img, 77)
    out, mask = warp_from_reference(tex, S, frame, canvas=bg, return_mask=True)
    assert (out[~mask] == 77).all() and (bg == 77).all()
    # grey, size argument, batch
    g = warp_from_reference(np.stack([tex[:, 1], tex[:, 1]]), np.stack([S, S + 5]), frame, size=(300, 360))
    assert g.shape == (2, 300, 360)
    assert_allclose(g[1][80:, 80:], np.roll(np.roll(g[0], 5, 0), 5, 1)[80:, 80:], atol=2)


def test_frame_scaled_and_save_load(frame, tmp_path):
    half = frame.scaled(0.5)
    ext = np.ptp(half.shape, axis=0).max() / np.ptp(frame.shape, axis=0).max()
    assert abs(ext - 0.5) < 0.02
    assert np.array_equal(half.triangles, frame.triangles)
    assert_allclose(apply_similarity(half.transform, _face_like_shape()), half.shape, atol=1e-9)
    big = frame.scaled(5.0)  # > 32767 masked pixels: remap maps are split in rows
    assert big.n_pixels > 32767
    img = _smooth_image(640, 640)
    S = apply_similarity(np.array([[1.0, 0, 5.0], [0, 1.0, 5.0]]), big.shape)
    t = warp_to_reference(img, S, big)
    assert_allclose(t, img[big.pixels[:, 1] + 5, big.pixels[:, 0] + 5], atol=0.51)
    with h5py.File(tmp_path / "f.h5", "w") as f:
        frame.save(f.create_group("frame"))
    with h5py.File(tmp_path / "f.h5", "r") as f:
        back = ReferenceFrame.load(f["frame"])
    assert back == frame
    assert np.array_equal(back.mask, frame.mask)
    assert_allclose(back.barycentric, frame.barycentric)
    assert_allclose(back.transform, frame.transform)
    with h5py.File(tmp_path / "f.h5", "a") as f:
        f["frame"].attrs["schema_version"] = 99
    with h5py.File(tmp_path / "f.h5", "r") as f, pytest.raises(ValueError, match="schema_version 99"):
        ReferenceFrame.load(f["frame"])


def test_triangulate_drops_slivers():
    from facedisk.model._warp import _angles, _boundary_mask

    pts = np.random.default_rng(1).uniform(size=(40, 2))
    full = triangulate(pts, min_angle=0)
    pruned = triangulate(pts, min_angle=8)
    assert _angles(pts, full)[_boundary_mask(full)].min() < 2  # Delaunay has boundary slivers here
    assert len(pruned) < len(full)
    assert np.unique(pruned).size == 40  # every point kept
    assert _angles(pts, pruned)[_boundary_mask(pruned)].min() >= 8
    # pruned triangles are a subset of Delaunay's
    assert {tuple(sorted(t)) for t in pruned} <= {tuple(sorted(t)) for t in full}


def test_real_face_warp(shared_data):
    images, shapes = talking_face(shared_data, [0, 250, 500])
    mean = generalized_procrustes(shapes).mean
    fr = ReferenceFrame.from_shape(mean, size=96)
    a = warp_to_reference(images, shapes, fr)
    b = warp_to_reference(images, shapes, fr, backend="kornia")
    assert np.abs(a - b).max() <= 1.0
    # the same face at three moments: textures are alike once warped (a broken warp would not be)
    assert np.abs(a[0] - a[1]).mean() < 20
    shifted = warp_to_reference(images[1], shapes[1] + 25, fr)
    assert np.abs(a[0] - shifted).mean() > np.abs(a[0] - a[1]).mean() * 1.5
    out, mask = warp_from_reference(a[0], shapes[0], fr, canvas=np.zeros_like(images[0]), return_mask=True)
    # rendering at 96 px and comparing to the 720x576 frame: low-pass error only
    assert np.abs(out.astype(float) - images[0])[mask].mean() < 6


def test_bad_input(frame):
    img = _smooth_image()
    with pytest.raises(ValueError, match="backend"):
        warp_to_reference(img, frame.shape, frame, backend="numpy")
    with pytest.raises(ValueError, match="shapes: expected 30"):
        warp_to_reference(img, frame.shape[:10], frame)
    bad = frame.shape.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        warp_to_reference(img, bad, frame)
    with pytest.raises(ValueError, match="images: expected 2 images"):
        warp_to_reference([img], np.stack([frame.shape, frame.shape]), frame)
    with pytest.raises(ValueError, match="textures"):
        warp_from_reference(np.zeros(5), frame.shape, frame)
    with pytest.raises(ValueError, match="canvas"):
        warp_from_reference(np.zeros((frame.n_pixels, 3)), frame.shape, frame, canvas=np.zeros((50, 50)))
    with pytest.raises(ValueError, match="size"):
        ReferenceFrame.from_shape(frame.shape, size=5)
    with pytest.raises(ValueError, match=re.escape("size: expected at most 4096 pixels, got 5000")):
        ReferenceFrame.from_shape(frame.shape, size=5000)
    assert ReferenceFrame.from_shape(frame.shape, size=32.0).size == 32
    with pytest.raises(ValueError, match="shape: expected"):
        ReferenceFrame.from_shape(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="triangles"):
        ReferenceFrame.from_shape(frame.shape, triangles=np.array([[0, 1, 99]]))
    # points on one line (some at one place) span no triangle: named, not a QhullError
    for line in (np.c_[np.arange(5.0), np.arange(5.0)], np.array([[0, 0], [0, 0], [0, 0], [1, 1.0]])):
        with pytest.raises(ValueError, match=f"^shape: expected points spanning a plane, got all {len(line)} on one line"):
            ReferenceFrame.from_shape(line)
        with pytest.raises(ValueError, match="^points: expected points spanning a plane"):
            triangulate(line)
    with pytest.raises(ValueError, match=r"^images: image 1: expected a non-empty image, got shape \(0, 4\)"):
        warp_to_reference([img, np.zeros((0, 4), np.uint8)], np.stack([frame.shape, frame.shape]), frame)


def test_render_many_triangles():
    """More than 254 triangles: the int32 label path of the renderer."""
    rng = np.random.default_rng(4)
    pts = np.concatenate([rng.uniform(0, 1, (200, 2)), [[0, 0], [1, 0], [0, 1], [1, 1]]])
    fr = ReferenceFrame.from_shape(pts, size=80, min_angle=0)
    assert fr.n_triangles > 255
    img = _smooth_image(channels=3, seed=2)
    S = apply_similarity(np.array([[1.2, 0.2, 60.0], [-0.2, 1.2, 50.0]]), fr.shape)
    tex = warp_to_reference(img, S, fr)
    out, mask = warp_from_reference(tex, S, fr, canvas=np.zeros_like(img), return_mask=True)
    assert abs(mask.sum() - fr.n_pixels * (1.2**2 + 0.2**2)) < 0.1 * fr.n_pixels
    assert np.abs(out.astype(float) - img)[mask].mean() < 1.0

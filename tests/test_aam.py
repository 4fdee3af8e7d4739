"""Appearance model: real-data round trips, planted answers, streaming PCA, save/load, bad input."""

from __future__ import annotations

import re

import h5py
import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import (AppearanceModel, ReferenceFrame, ShapeModel, TextureModel, similarity_align,
                            warp_from_reference)
from facedisk.model._procrustes import apply_similarity

from _aam_data import talking_face

TRAIN = list(range(0, 900, 6))
TEST = list(range(3, 900, 18))


@pytest.fixture(scope="module")
def real(shared_data):
    imgs, L = talking_face(shared_data, TRAIN + TEST, grey=True)
    n = len(TRAIN)
    model = AppearanceModel.from_estimate(imgs[:n], L[:n], size=96, progress=False)
    return model, imgs[:n], L[:n], imgs[n:], L[n:]


def _shape_rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


def test_real_model_structure(real):
    model, imgs, L, _, _ = real
    n = len(imgs)
    assert model.params.shape == (n, model.n_params)
    vr = model.variance_ratio
    assert 0.979 <= vr.sum() <= 1 and np.all(np.diff(vr) <= 1e-12)
    assert 5 <= model.n_params < 120
    assert model.shape_model.variance_ratio.sum() >= 0.98
    assert model.texture_model.variance_ratio.sum() >= 0.98
    ws = np.sqrt(model.texture_model.total_variance / model.shape_model.total_variance)
    assert_allclose(model.shape_weight, ws)
    # params of the training samples are their projections
    c = model.project_batch(imgs[:20], L[:20])
    assert_allclose(c, model.params[:20], atol=2e-3 * np.sqrt(model.eigenvalues[0]))
    # a single projection is the batch one
    assert_allclose(model.project(imgs[5], L[5]), c[5], atol=1e-4)
    # and c is the definition: Phi ([Ws bs | bt] - mean)
    _, det = model.project_batch(imgs[:5], L[:5], return_details=True)
    bt = model.texture_model.project(det["texture"])
    b = np.concatenate([model.shape_weight * det["shape_params"], bt], axis=1)
    assert_allclose((b - model.b_mean) @ model.components.T, c[:5], atol=1e-3 * np.sqrt(model.eigenvalues[0]))


def test_real_held_out_reconstruction(real):
    model, _, _, imgs, L = real
    c, det = model.project_batch(imgs, L, return_details=True)
    shapes = np.stack([model.shape_instance(ci, pose=p) for ci, p in zip(c, det["pose"])])
    rms = _shape_rms(shapes, L)
    assert rms < 2.0, rms  # px on 720x576 frames (inter-pupil ~112 px)
    tex = np.stack([model.texture_instance(ci, offsets=o, scales=s)
                    for ci, o, s in zip(c, det["offsets"], det["scales"])])
    trms = float(np.sqrt(np.mean((tex - det["texture"]) ** 2)))
    assert trms < 8.0, trms  # grey levels
    # a wrong warp (landmarks shifted by 12 px) gives textures the model cannot explain
    c2, det2 = model.project_batch(imgs, L + 12.0, return_details=True)
    tex2 = np.stack([model.texture_instance(ci, offsets=o, scales=s)
                     for ci, o, s in zip(c2, det2["offsets"], det2["scales"])])
    assert np.sqrt(np.mean((tex2 - det2["texture"]) ** 2)) > 1.5 * trms
    # the pose maps the frame's mean shape near the landmarks
    s0 = apply_similarity(det["pose"][0], model.frame.shape)
    assert _shape_rms(s0, L[0]) < 15


def test_real_render_over_the_image(real):
    model, _, _, imgs, L = real
    i = 4
    c, det = model.project(imgs[i], L[i], return_details=True)
    out, mask = model.render(c, pose=det["pose"], canvas=imgs[i], offsets=det["offsets"], scales=det["scales"],
                             return_mask=True)
    assert out.shape == imgs[i].shape and out.dtype == np.uint8
    assert mask.sum() > 0.5 * model.frame.n_pixels * (det["pose"][0, 0] ** 2 + det["pose"][1, 0] ** 2)
    err = np.abs(out.astype(float) - imgs[i])[mask].mean()
    assert err < 10, err
    assert (out[~mask] == imgs[i][~mask]).all()
    # default pose: centred, fitting the size; background black
    img = model.render(np.zeros(model.n_params), size=(200, 160))
    assert img.shape == (200, 160)
    ys, xs = np.nonzero(img)
    assert abs(xs.mean() - 80) < 12 and abs(ys.mean() - 100) < 14
    assert 60 < img[img > 0].mean() < 220


def test_save_load_equality(real, tmp_path):
    model, imgs, L, _, _ = real
    with h5py.File(tmp_path / "m.h5", "w") as f:
        model.save(f.create_group("aam"))
    with h5py.File(tmp_path / "m.h5", "r") as f:
        back = AppearanceModel.load(f["aam"])
    assert back.frame == model.frame
    for a, b in [(back.components, model.components), (back.eigenvalues, model.eigenvalues),
                 (back.params, model.params), (back.texture_model.components, model.texture_model.components),
                 (back.shape_model.components, model.shape_model.components), (back.b_mean, model.b_mean)]:
        assert np.array_equal(a, b)
    assert back.shape_weight == model.shape_weight and back.color == model.color
    assert_allclose(back.project(imgs[0], L[0]), model.project(imgs[0], L[0]), atol=0)
    c = model.params[1]
    assert np.array_equal(back.render(c, size=(128, 128)), model.render(c, size=(128, 128)))
    with h5py.File(tmp_path / "m.h5", "a") as f:
        f["aam"].attrs["schema_version"] = 7
    with h5py.File(tmp_path / "m.h5", "r") as f, pytest.raises(ValueError, match="schema_version 7"):
        AppearanceModel.load(f["aam"])
    with h5py.File(tmp_path / "m.h5", "a") as f:
        f["aam"].attrs["schema_version"] = 1
        del f["aam/texture/mean"]
    with h5py.File(tmp_path / "m.h5", "r") as f, pytest.raises(ValueError, match="m.h5.*'mean'"):
        AppearanceModel.load(f["aam"])


def test_streaming_texture_pca_matches_exact(real, tmp_path):
    model, imgs, L, _, _ = real
    from facedisk.model import warp_to_reference

    tex = warp_to_reference(imgs[:80], L[:80], model.frame.scaled(0.4))  # ~900 pixels: D x D covariance
    exact = TextureModel.from_estimate(tex, svd="exact", max_components=20, variance=1.0)
    with h5py.File(tmp_path / "t.h5", "w") as f:
        f["t"] = tex
    with h5py.File(tmp_path / "t.h5", "r") as f:
        rand = TextureModel.from_estimate(f["t"], svd="randomized", max_components=20, variance=1.0, chunk_size=16)
        cov = TextureModel.from_estimate(f["t"], svd="exact", max_components=20, variance=1.0, chunk_size=16,
                                         memory_limit=1e5)
    assert_allclose(rand.total_variance, exact.total_variance, rtol=1e-5)
    assert_allclose(cov.eigenvalues, exact.eigenvalues, rtol=1e-3)
    assert_allclose(rand.eigenvalues[:8], exact.eigenvalues[:8], rtol=2e-2)
    # same leading subspace (absolute cosines of the first modes)
    cos = np.abs(np.sum(rand.components[:5] * exact.components[:5], axis=1))
    assert cos.min() > 0.98, cos
    assert_allclose(exact.offsets, rand.offsets, rtol=1e-5)


def test_generator_and_spill_to_disk(real):
    model, imgs, L, _, _ = real
    sub = slice(0, 40)
    a = AppearanceModel.from_estimate(imgs[sub], L[sub], size=64, progress=False)
    b = AppearanceModel.from_estimate((im for im in imgs[sub]), L[sub], size=64, progress=False,
                                      memory_limit=1e5, svd="randomized")
    assert_allclose(b.texture_model.eigenvalues[:5], a.texture_model.eigenvalues[:5], rtol=0.03)
    assert abs(a.n_params - b.n_params) <= 3
    assert_allclose(np.abs(b.params[:, 0]), np.abs(a.params[:, 0]), atol=0.05 * np.abs(a.params[:, 0]).max())


def _planted(n=40, seed=0):
    """Synthetic faces: one planted shape mode, one planted texture mode correlated with it, random poses."""
    rng = np.random.default_rng(seed)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    base = np.concatenate([np.stack([np.cos(ang), 1.2 * np.sin(ang)], 1), [[0.0, 0.0], [0.3, -0.3], [-0.3, -0.3]]])
    mode = np.zeros_like(base)
    mode[[16, 17, 18], 1] = [0.3, -0.1, -0.1]  # "mouth" and "brows"
    frame = ReferenceFrame.from_shape(base, size=48)
    yy, xx = np.mgrid[: frame.height, : frame.width]
    t0 = (100 + 40 * np.sin(xx / 5.0) * np.cos(yy / 7.0))[frame.mask]
    tmode = (25 * np.cos(xx / 3.0 + yy / 4.0))[frame.mask]
    a = rng.uniform(-1, 1, n)
    images, shapes, poses = [], [], []
    for i in range(n):
        s = base + a[i] * mode
        sc, th = rng.uniform(40, 60), rng.uniform(-0.3, 0.3)
        P = np.array([[sc * np.cos(th), -sc * np.sin(th), rng.uniform(90, 110)],
                      [sc * np.sin(th), sc * np.cos(th), rng.uniform(90, 110)]])
        S = apply_similarity(P, s)
        tex = t0 + a[i] * tmode
        # textures are given in the planted frame; render them under the planted shape in frame pixels
        img = warp_from_reference(tex, S, frame, size=(200, 200))
        images.append(img)
        shapes.append(S)
        poses.append(P)
    return images, np.array(shapes), a, mode


def test_planted_modes_recovered():
    images, shapes, a, mode = _planted()
    model = AppearanceModel.from_estimate(images, shapes, size=48, progress=False, normalise="none")
    assert model.shape_model.n_components == 1
    # the shape mode is the planted one (up to sign), in the aligned space
    m = model.shape_model.components[0].reshape(-1, 2)
    planted = mode - mode.mean(axis=0)
    cos = abs(np.sum(m * planted)) / np.linalg.norm(planted) / np.linalg.norm(m)
    assert cos > 0.97, cos
    # the appearance parameters track the planted amplitude (one dominant, correlated mode)
    assert model.variance_ratio[0] > 0.8
    r = np.corrcoef(model.params[:, 0], a)[0, 1]
    assert abs(r) > 0.99, r
    # held-out projection of the planted shapes reproduces them
    c, det = model.project_batch(images[:5], shapes[:5], return_details=True)
    rec = np.stack([model.shape_instance(ci, pose=p) for ci, p in zip(c, det["pose"])])
    assert _shape_rms(rec, shapes[:5]) < 0.5  # px, faces ~100 px across (98% of the appearance variance)
    full = AppearanceModel.from_estimate(images, shapes, size=48, progress=False, normalise="none",
                                         appearance_variance=1.0, shape_variance=1.0)
    c, det = full.project_batch(images[:5], shapes[:5], return_details=True)
    rec = np.stack([full.shape_instance(ci, pose=p) for ci, p in zip(c, det["pose"])])
    assert _shape_rms(rec, shapes[:5]) < 1e-3


def test_rgb_model(shared_data):
    imgs, L = talking_face(shared_data, range(0, 400, 40))
    model = AppearanceModel.from_estimate(imgs, L, size=48, color="rgb", progress=False)
    assert model.n_channels == 3 and model.texture_model.mean.size == 3 * model.frame.n_pixels
    c = model.project(imgs[2], L[2])
    out = model.render(c, size=(64, 64))
    assert out.shape == (64, 64, 3)
    face = out[out.sum(axis=2) > 0]
    assert face[:, 2].mean() > face[:, 0].mean()  # skin: more red than blue (BGR)
    grey = AppearanceModel.from_estimate(imgs, L, size=48, progress=False, backend="kornia")
    assert grey.render(grey.params[0], canvas=np.zeros((60, 60, 3), np.uint8)).shape == (60, 60, 3)


# ------------------------------------------------------------------ bad input
def _tiny():
    images, shapes, _, _ = _planted(n=8, seed=3)
    return images, shapes


def test_a_large_frame_is_sampled_in_fewer_images_at_a_time(monkeypatch):
    """The warp's batch shrinks to keep a chunk's textures within an eighth of ``memory_limit`` (a 5000-pixel
    frame asked for 52 GiB at its first chunk); the model is the same."""
    import facedisk.model._aam as aam

    images, shapes = _tiny()
    whole = AppearanceModel.from_estimate(images, shapes, size=64, progress=False, memory_limit=np.inf)
    batches = []
    warp = aam.warp_to_reference
    monkeypatch.setattr(aam, "warp_to_reference",
                        lambda imgs, L, *a, **k: batches.append(len(L)) or warp(imgs, L, *a, **k))
    limit = 8 * 2 * whole.frame.n_pixels * (1 + 2) * 4  # 2 rows of grey textures and their coordinates
    small = AppearanceModel.from_estimate(images, shapes, size=64, progress=False, memory_limit=limit)
    assert batches == [2] * (len(images) // 2)
    assert_allclose(small.params, whole.params, atol=1e-6)
    assert_allclose(small.texture_model.mean, whole.texture_model.mean, atol=1e-6)


def test_bad_landmarks():
    images, shapes = _tiny()
    ragged = [s for s in shapes]
    ragged[2] = ragged[2][:-1]
    with pytest.raises(ValueError, match="landmarks: sample 2 .*mismatched landmark counts"):
        AppearanceModel.from_estimate(images, ragged, progress=False)
    bad = shapes.copy()
    bad[3, 5, 0] = np.nan
    with pytest.raises(ValueError, match="landmarks: sample 3 has NaN"):
        AppearanceModel.from_estimate(images, bad, progress=False)
    out = shapes.copy()
    out[4, 2] = [250.0, 10.0]
    with pytest.raises(ValueError, match="landmarks: sample 4 has 1 points outside its 200x200 image"):
        AppearanceModel.from_estimate(images, out, progress=False)
    with pytest.raises(ValueError, match="images: expected 8 images"):
        AppearanceModel.from_estimate(images[:7], shapes, progress=False)
    with pytest.raises(ValueError, match="images: expected 8 images .* got 7"):
        AppearanceModel.from_estimate(iter(images[:7]), shapes, progress=False)
    with pytest.raises(ValueError, match="landmarks: expected an \\(N, P, 2\\)"):
        AppearanceModel.from_estimate(images, shapes[..., 0], progress=False)


def test_too_few_samples_and_zero_variance():
    images, shapes = _tiny()
    with pytest.raises(ValueError, match="landmarks: need at least 3 samples"):
        AppearanceModel.from_estimate(images[:2], shapes[:2], progress=False)
    with pytest.raises(ValueError, match="max_texture_components: 20 modes need at least 21 samples"):
        AppearanceModel.from_estimate(images, shapes, max_texture_components=20, progress=False)
    same = np.repeat(shapes[:1], 8, axis=0)
    with pytest.raises(ValueError, match="zero shape variance"):
        AppearanceModel.from_estimate([images[0]] * 8, same, progress=False)
    flat = [np.full((200, 200), 90, np.uint8)] * 8
    with pytest.raises(ValueError, match="images: texture 0 has zero variance"):
        AppearanceModel.from_estimate(flat, shapes, progress=False)
    with pytest.raises(ValueError, match="images: zero texture variance"):
        AppearanceModel.from_estimate(flat, shapes, progress=False, normalise="mean")
    with pytest.raises(ValueError, match="shape_variance"):
        AppearanceModel.from_estimate(images, shapes, shape_variance=1.5, progress=False)
    with pytest.raises(ValueError, match="color"):
        AppearanceModel.from_estimate(images, shapes, color="hsv", progress=False)
    with pytest.raises(ValueError, match="color='rgb' needs"):
        AppearanceModel.from_estimate(images, shapes, color="rgb", progress=False)


def test_bad_use_of_a_model():
    images, shapes = _tiny()
    model = AppearanceModel.from_estimate(images, shapes, size=48, progress=False)
    with pytest.raises(ValueError, match="landmarks: expected 19 points"):
        model.project(images[0], shapes[0][:10])
    moved = shapes[0] + [60.0, 0.0]
    with pytest.raises(ValueError, match="landmarks: sample 0 has .* points outside its 200x200 image"):
        model.project(images[0], moved)
    assert np.all(np.isfinite(model.project(images[0], moved, allow_outside=True)))
    with pytest.raises(ValueError, match="c: expected"):
        model.reconstruct(np.zeros(model.n_params + 1))
    with pytest.raises(ValueError, match="c: contains NaN"):
        model.render(np.full(model.n_params, np.nan))
    with pytest.raises(ValueError, match="pose"):
        model.render(np.zeros(model.n_params), pose=np.eye(2))
    for size in ((0, 5), (100_000, 100_000), (50.5, 40), 64, (True, 40)):  # (100 000)^2: 28 GiB, then MemoryError
        with pytest.raises(ValueError, match=re.escape(f"size: expected (height, width), whole pixels from 1 to 4096, "
                                                       f"got {size!r}")):
            model.render(np.zeros(model.n_params), size=size)
    assert model.render(np.zeros(model.n_params), size=(np.int64(30), 40.0)).shape[:2] == (30, 40)
    with pytest.raises(ValueError, match="shapes: need at least 3"):
        ShapeModel.from_estimate(shapes[:2])


def test_aam_report(real, tmp_path):
    import json

    import cv2

    from facedisk.model import write_aam_report

    model, _, _, imgs, L = real
    e = model.reconstruction_errors(imgs, L)
    assert e["shape_rms"].shape == (len(imgs),) and np.all(e["texture_rms"] > 0)
    page = write_aam_report(model, tmp_path / "rep", errors={"shape_rms": e["shape_rms"],
                                                              "texture_rms": e["texture_rms"]})
    assert page.is_file()
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    for name in ("variance", "mean_face", "modes", "errors"):
        assert cv2.imread(str(tmp_path / "rep" / f"{name}.png")) is not None, name
    dims = data["dims_for_variance"]
    for key in ("shape", "texture", "combined"):
        d = [dims[key][t] for t in ("0.75", "0.90", "0.98")]
        assert d[0] <= d[1] <= d[2]
    assert dims["combined"]["0.98"] == model.n_params
    assert_allclose(data["figures"]["variance"]["data"]["combined"]["variance_ratio"], model.variance_ratio)
    assert_allclose(data["errors"]["shape_rms"]["median"], np.median(e["shape_rms"]))
    mean_face = cv2.imread(str(tmp_path / "rep" / "mean_face.png"), cv2.IMREAD_GRAYSCALE)
    assert 60 < mean_face[mean_face > 0].mean() < 220


def test_pca_helpers():
    from facedisk.model._pca import cumulative_dims, n_components_for, thin_pca

    ev = np.array([5.0, 3.0, 1.0, 0.5, 0.5])
    assert n_components_for(ev, 10.0, 0.5) == 1
    assert n_components_for(ev, 10.0, 0.8) == 2
    assert n_components_for(ev, 10.0, 0.9) == 3
    assert n_components_for(ev, 10.0, 1.0) == 5
    assert n_components_for(ev, 10.0, 1.0, max_components=2) == 2
    assert cumulative_dims(ev / 10.0) == {0.75: 2, 0.90: 3, 0.98: 5}
    assert cumulative_dims(ev[:2] / 10.0)[0.98] is None
    with pytest.raises(ValueError, match="variance"):
        n_components_for(ev, 10.0, 0.0)
    rng = np.random.default_rng(0)
    D = rng.normal(size=(50, 4)) * [5.0, 2.0, 1.0, 0.1]
    D -= D.mean(axis=0)
    w, Vt, scores = thin_pca(D)
    s = np.linalg.svd(D, compute_uv=False)
    assert_allclose(w, s**2, rtol=1e-10)
    assert_allclose(scores @ Vt, D, atol=1e-10)


def _similarity_rows(mean):
    """(4, 2P) similarity motions of a (P, 2) shape: scale, rotation, x and y translation."""
    P = mean.shape[0]
    rot = np.stack([-mean[:, 1], mean[:, 0]], axis=1)
    return np.stack([mean.ravel(), rot.ravel(), np.tile([1.0, 0.0], P), np.tile([0.0, 1.0], P)])


def test_shape_model_given_mean_orthogonal_and_exact_count():
    rng = np.random.default_rng(3)
    base = rng.normal(size=(12, 2)) * 40
    modes = rng.normal(size=(3, 24))
    shapes = []
    for i in range(9):
        s = base + (rng.normal(size=3) * [3.0, 2.0, 1.0] @ modes).reshape(12, 2)
        a = rng.uniform(-0.2, 0.2)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) * rng.uniform(0.8, 1.2)
        shapes.append(s @ R.T + rng.uniform(-20, 20, 2))
    shapes = np.asarray(shapes)
    ref = base * 3.0 + 7.0  # any scale and place: the model centres it and scales it to unit norm
    unit = (ref - ref.mean(axis=0)) / np.linalg.norm(ref - ref.mean(axis=0))
    sim = _similarity_rows(unit)
    m = ShapeModel.from_estimate(shapes, mean=ref, orthogonal_to=sim, n_components=5)
    assert_allclose(m.mean, unit, atol=1e-12)
    assert m.n_components == 5  # exactly the count asked for, whatever the share of variance
    assert_allclose(m.components @ m.components.T, np.eye(5), atol=1e-10)
    assert np.abs(m.components @ sim.T).max() < 1e-10  # no similarity motion in the modes
    assert np.all(np.diff(m.eigenvalues) <= 0)
    # the deviations are measured from the given mean, after one similarity per shape
    T = [similarity_align(s, unit) for s in shapes]
    D = np.stack([s @ t[:, :2].T + t[:, 2] for s, t in zip(shapes, T)]).reshape(9, -1) - unit.ravel()
    Q = np.linalg.qr(sim.T)[0]
    D -= (D @ Q) @ Q.T
    assert_allclose(m.total_variance, np.sum(D * D) / 8, rtol=1e-10)
    sv = np.linalg.svd(D, compute_uv=False)
    assert_allclose(m.eigenvalues, sv[:5] ** 2 / 8, rtol=1e-8)
    # more modes asked than the data holds: all there are; two samples are enough with n_components
    assert ShapeModel.from_estimate(shapes[:4], mean=ref, n_components=10).n_components == 4
    assert ShapeModel.from_estimate(shapes[:2], mean=ref, n_components=3).n_components == 2
    with pytest.raises(ValueError, match="shapes: need at least 3"):
        ShapeModel.from_estimate(shapes[:2], mean=ref)
    with pytest.raises(ValueError, match="n_components: expected at least 1"):
        ShapeModel.from_estimate(shapes, n_components=0)
    with pytest.raises(ValueError, match="max_components: give n_components or max_components"):
        ShapeModel.from_estimate(shapes, n_components=2, max_components=2)
    with pytest.raises(ValueError, match=r"mean: expected a finite \(12, 2\)"):
        ShapeModel.from_estimate(shapes, mean=ref[:5])
    with pytest.raises(ValueError, match=r"orthogonal_to: expected finite \(K, 24\)"):
        ShapeModel.from_estimate(shapes, orthogonal_to=sim[:, :10])


def test_texture_model_orthogonal_float64_and_exact_count(tmp_path):
    rng = np.random.default_rng(4)
    n, M = 15, 200
    mean = rng.uniform(50, 200, M)
    modes = np.linalg.qr(rng.normal(size=(M, 4)))[0].T
    gain, bias = rng.uniform(0.7, 1.3, n), rng.uniform(-20, 20, n)
    tex = (gain[:, None] * (mean + (rng.normal(size=(n, 4)) * [30, 20, 10, 5]) @ modes) + bias[:, None])
    tex = tex.astype(np.float32)
    a0 = tex.astype(np.float64).mean(axis=0)
    left_out = np.stack([np.ones(M), a0])
    m = TextureModel.from_estimate(tex, normalise="none", n_components=3, orthogonal_to=left_out,
                                   dtype=np.float64)
    assert m.mean.dtype == np.float64 and m.components.dtype == np.float64
    assert_allclose(m.mean, a0, rtol=1e-12)
    assert m.n_components == 3
    assert np.abs(m.components @ np.linalg.qr(left_out.T)[0]).max() < 1e-10
    # float64 PCA of the centred textures projected off the left-out span, as an SVD gives it
    Q = np.linalg.qr(left_out.T)[0]
    R = tex.astype(np.float64) - a0
    R -= (R @ Q) @ Q.T
    sv = np.linalg.svd(R, compute_uv=False)
    assert_allclose(m.total_variance, np.sum(R * R) / (n - 1), rtol=1e-10)
    assert_allclose(m.eigenvalues, sv[:3] ** 2 / (n - 1), rtol=1e-9)
    assert_allclose(m.params, R @ m.components.T, atol=1e-8 * sv[0])
    # randomized PCA and the streamed covariance leave out the same span
    for kw in ({"svd": "randomized"}, {"svd": "exact", "memory_limit": 1}):
        r = TextureModel.from_estimate(tex, normalise="none", n_components=3, orthogonal_to=left_out, **kw)
        assert_allclose(r.total_variance, m.total_variance, rtol=1e-5)
        assert_allclose(r.eigenvalues, m.eigenvalues, rtol=1e-4)
        assert np.abs(r.components.astype(np.float64) @ Q).max() < 1e-5
    assert TextureModel.from_estimate(tex, normalise="none", n_components=0).n_components == 0
    with h5py.File(tmp_path / "t.h5", "w") as f:
        m.save(f.create_group("t"))
    with h5py.File(tmp_path / "t.h5", "r") as f:
        back = TextureModel.load(f["t"])
    assert back.components.dtype == np.float64
    assert_allclose(back.components, m.components, rtol=0, atol=0)
    with pytest.raises(ValueError, match="n_components: expected at least 0"):
        TextureModel.from_estimate(tex, n_components=-1)


def test_texture_model_precision_and_streaming_options_are_checked():
    T = np.random.default_rng(0).normal(100, 20, size=(8, 50)).astype(np.float32)
    for kwargs, words in [({"dtype": np.int32}, "dtype: expected numpy.float32 or numpy.float64, got"),
                          ({"dtype": "foo"}, "dtype: expected numpy.float32 or numpy.float64, got 'foo'"),
                          ({"chunk_size": 0}, "chunk_size: expected an integer >= 1, got 0"),
                          ({"chunk_size": -1}, "chunk_size: expected an integer >= 1, got -1"),
                          ({"n_iter": -1, "svd": "randomized"}, "n_iter: expected an integer >= 0, got -1"),
                          ({"memory_limit": -1}, "memory_limit: expected a number >= 0, got -1")]:
        with pytest.raises(ValueError, match=f"^{words}"):
            TextureModel.from_estimate(T, **kwargs)
    assert TextureModel.from_estimate(T, dtype="float64", memory_limit=np.inf).components.dtype == np.float64

"""AAM fitting: planted similarity on a synthetic texture; real frames from perturbed starts."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import AAMFitter, FitResult, FitterOptions, ShapeModel, TextureModel

from _track_data import TRAIN, half_res, nme


def _texture(h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 255, (h // 10, w // 10)).astype(np.float32)
    img = cv2.GaussianBlur(cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC), (0, 0), 2.5)
    return np.clip(img, 0, 255).astype(np.uint8)


def _similarity(scale, angle_deg, tx, ty):
    a = np.radians(angle_deg)
    return np.array([[scale * np.cos(a), -scale * np.sin(a), tx], [scale * np.sin(a), scale * np.cos(a), ty]])


def _planted(seed=0, n=12):
    """Images of one texture under known similarities, with the planted shapes."""
    rng = np.random.default_rng(seed)
    tex = _texture(seed=seed)
    ang = np.linspace(0, 2 * np.pi, 11, endpoint=False)
    base = np.concatenate([np.stack([160 + 60 * np.cos(ang), 120 + 70 * np.sin(ang)], 1),
                           [[140, 100], [180, 100], [160, 125], [160, 150]]])
    imgs, shapes = [], []
    for _ in range(n):
        T = _similarity(rng.uniform(0.9, 1.1), rng.uniform(-8, 8), 0, 0)
        T[:, 2] = (160, 120) - T[:, :2] @ (160, 120) + rng.uniform(-10, 10, 2)
        imgs.append(cv2.warpAffine(tex, T, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT))
        shapes.append(base @ T[:, :2].T + T[:, 2] + rng.normal(0, 0.15, base.shape))
    return imgs, np.asarray(shapes), tex, base


def test_planted_similarity_recovered():
    imgs, shapes, tex, base = _planted()
    fit = AAMFitter.from_estimate(imgs, shapes, levels=((1, 1.0), (0, 1.0)), n_shape=3, n_appearance=3,
                                  max_iter=(20, 20), tol=0.005)
    T = _similarity(1.04, 5.0, 0, 0)
    T[:, 2] = (160, 120) - T[:, :2] @ (160, 120) + (6.0, -4.0)
    img = cv2.warpAffine(tex, T, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    truth = base @ T[:, :2].T + T[:, 2]
    start = truth + (5.0, -4.0)
    r = fit(img, start)
    assert isinstance(r, FitResult)
    assert_allclose(r.shape, truth, atol=0.6)
    assert r.residual < 0.05
    assert r.n_iter >= 2
    # the pose maps the unit mean shape onto the fit
    assert_allclose(fit.mean_shape @ r.pose[:, :2].T + r.pose[:, 2], r.shape, atol=2.0)


def test_validation():
    imgs, shapes, *_ = _planted(n=5)
    with pytest.raises(ValueError, match="landmarks"):
        AAMFitter.from_estimate(imgs, shapes[:, :, 0])
    with pytest.raises(ValueError, match="images"):
        AAMFitter.from_estimate(imgs[:3], shapes)
    with pytest.raises(ValueError, match="levels"):
        AAMFitter.from_estimate(imgs, shapes, levels=((-1, 1.0),))
    fit = AAMFitter.from_estimate(imgs, shapes, levels=((0, 1.0),), max_iter=3)
    with pytest.raises(ValueError, match="initial_shape"):
        fit(imgs[0], shapes[0][:5])
    with pytest.raises(ValueError, match="image"):
        fit(np.zeros((4, 4, 2), np.uint8), shapes[0])


@pytest.fixture(scope="module")
def real(shared_data):
    imgs, shapes = half_res(shared_data, TRAIN)
    fit = AAMFitter.from_estimate(list(imgs), shapes)
    test_idx = [25, 133, 260, 377, 488, 612, 745, 868, 921, 990]
    timgs, tshapes = half_res(shared_data, test_idx)
    return fit, timgs, tshapes


def test_real_frames_from_perturbed_start(real):
    fit, imgs, truth = real
    rng = np.random.default_rng(1)
    errs, start_errs = [], []
    for img, s in zip(imgs, truth):
        c = s.mean(axis=0)
        T = _similarity(rng.uniform(0.95, 1.05), rng.uniform(-4, 4), 0, 0)
        start = (s - c) @ T[:, :2].T + c + rng.uniform(-6, 6, 2)  # ~10% of the pupil distance
        r = fit(img, start)
        errs.append(nme(r.shape, s)[0])
        start_errs.append(nme(start, s)[0])
    errs = np.asarray(errs)
    assert np.mean(start_errs) > 6.0
    assert errs.mean() < 1.6, errs
    assert errs.max() < 3.5, errs


def test_residual_separates_face_from_background(real):
    fit, imgs, truth = real
    good = fit(imgs[0], truth[0])
    off = truth[0] + (150.0, 0.0)  # over the blue background and the image border
    bad = fit(imgs[0], off, max_iter=(1, 1, 1))
    assert good.residual < 0.05
    assert bad.residual > 4 * good.residual
    assert good.converged or good.n_iter > 0


def test_fitter_options_defaults_and_checks():
    o = FitterOptions()
    assert o.levels == ((2, 1.0), (1, 1.0), (0, 0.6)) and o.max_iter == (8, 4, 3)
    assert (o.n_shape, o.n_appearance, o.ring, o.blur, o.tol, o.clamp, o.robust) == (10, 18, 2, 0.7, 0.05, 3.0, False)
    assert o.min_mode_std == 0.03 and o.scale_band == 0.1
    assert (o.features, o.feature_sigma, o.feature_weight, o.gradient_axes) == ("grey+gradients", 2.0, 40.0, "frame")
    two = o.replace(levels=[(1, 1.0), (0, 0.5)], max_iter=5)
    assert two.levels == ((1, 1.0), (0, 0.5)) and two.max_iter == (5, 5)
    assert o.levels == ((2, 1.0), (1, 1.0), (0, 0.6))  # unchanged (frozen)
    assert set(o.as_dict()) == {"levels", "n_shape", "n_appearance", "ring", "blur", "gradient_sigma", "max_iter",
                                "tol", "clamp", "min_mode_std", "robust", "features", "feature_sigma",
                                "feature_weight", "gradient_axes", "scale_band"}
    with pytest.raises(ValueError, match="max_iter: expected 2 positive caps"):
        o.replace(levels=((1, 1.0), (0, 1.0)))
    with pytest.raises(ValueError, match="levels"):
        FitterOptions(levels=())
    with pytest.raises(ValueError, match="n_shape"):
        o.replace(n_shape=0)
    with pytest.raises(ValueError, match="n_appearance"):
        o.replace(n_appearance=-1)
    with pytest.raises(ValueError, match="min_mode_std"):
        o.replace(min_mode_std=-0.01)
    with pytest.raises(ValueError, match=r"features: expected one of 'grey\+gradients', 'grey', got 'hog'"):
        o.replace(features="hog")
    with pytest.raises(ValueError, match=r"gradient_axes: expected one of 'frame', 'image', got 'world'"):
        o.replace(gradient_axes="world")
    with pytest.raises(ValueError, match=r"scale_band: expected a log2 factor \(inf: never resize\) >= 0, got -0.5"):
        o.replace(scale_band=-0.5)
    assert o.replace(scale_band=np.inf).scale_band == np.inf
    for name, value, words in [("feature_sigma", 0.0, "a number in (0, 64], got 0.0"), ("feature_weight", -1, "> 0"),
                               ("ring", 1.5, "an integer in [0, 32], got 1.5"), ("ring", -1, "in [0, 32], got -1"),
                               ("blur", "x", "a number in [0, 64], got 'x'"), ("blur", np.nan, "got nan"),
                               ("gradient_sigma", -0.1, "in [0, 64]"), ("tol", 0, "a number > 0, got 0"),
                               ("clamp", np.inf, "got inf"), ("n_shape", "3", "an integer >= 1, got '3'"),
                               ("n_appearance", True, "an integer >= 0, got True"), ("robust", "yes", "True or False"),
                               ("scale_band", np.nan, "got nan"), ("scale_band", -np.inf, "got -inf")]:
        with pytest.raises(ValueError, match=f"^{name}: expected .*{re.escape(words)}"):
            o.replace(**{name: value})
    assert o.replace(ring=np.int64(3), blur=1, tol=np.float32(0.1), robust=np.True_).ring == 3
    with pytest.raises(TypeError):
        o.replace(shape_modes=3)


def test_fitter_options_refuse_bad_levels_caps_and_huge_sigmas():
    """Levels, caps and sigmas that used to pass (NaN detail), fail in Python (a string, None) or hang in OpenCV
    (a sigma of 1e5 pixels, a ring of 1000, a detail of 1e4) are refused naming the option."""
    o = FitterOptions()
    for levels, words in [("ab", "a non-empty sequence of (octave, detail) pairs, got 'ab'"),
                          (((0, np.nan),), "a detail in (0, 1], got nan"),
                          (((0, 1e4),), "a detail in (0, 1], got 10000.0"),
                          (((1.7, 1.0),), "an octave >= 0, got 1.7"), ((0, 1.0), "pairs, got (0, 1.0)")]:
        with pytest.raises(ValueError, match=f"^levels: expected .*{re.escape(words)}"):
            o.replace(levels=levels, max_iter=3)
    for caps, words in [(None, "an integer >= 1, got None"), (np.nan, "an integer >= 1, got nan"),
                        ([1.5, 2, 3], "an integer >= 1, got 1.5"), ("abc", "3 positive caps")]:
        with pytest.raises(ValueError, match=f"^max_iter: expected .*{re.escape(words)}"):
            o.replace(max_iter=caps)
    for name, value, words in [("blur", 1e5, "a number in [0, 64], got 100000.0"), ("ring", 1000, "in [0, 32]"),
                               ("feature_sigma", 1e5, "in (0, 64]"), ("gradient_sigma", 65, "in [0, 64]")]:
        with pytest.raises(ValueError, match=f"^{name}: expected .*{re.escape(words)}"):
            o.replace(**{name: value})
    assert o.replace(blur=64, ring=32, levels=((1, 1), (0, 1.0)), max_iter=np.int64(2)).max_iter == (2, 2)


def test_a_reference_frame_past_opencvs_remap_limit_is_refused_naming_the_levels():
    imgs, shapes, *_ = _planted(n=3)
    big = [cv2.resize(im, (960, 720)) for im in imgs]  # a face 3 times as large: 170 000 pixels at detail 1
    with pytest.raises(ValueError, match=r"^levels: expected reference frames of under 32767 pixels .* at octave 0 "
                                         r"\(detail 1.0\)"):
        AAMFitter.from_estimate(big, shapes * 3, levels=((0, 1.0),), max_iter=3, n_shape=2, n_appearance=2)


def _small_fitter(levels=((1, 1.0), (0, 1.0))):
    imgs, shapes, *_ = _planted(n=5)
    return AAMFitter.from_estimate(imgs, shapes, levels=levels, max_iter=3, n_shape=2, n_appearance=2), imgs, shapes


def test_like_must_share_the_levels_ring_and_points():
    fit, imgs, shapes = _small_fitter()
    with pytest.raises(ValueError, match=re.escape("like: expected a fitter of these levels ((0, 1.0),) and ring 2, "
                                                   "got levels ((1, 1.0), (0, 1.0)) and ring 2")):
        AAMFitter.from_estimate(imgs, shapes, levels=((0, 1.0),), max_iter=3, like=fit)
    with pytest.raises(ValueError, match="^like: expected a fitter of these levels .* and ring 3, got .* ring 2$"):
        AAMFitter.from_estimate(imgs, shapes, options=fit.options, ring=3, like=fit)
    with pytest.raises(ValueError, match=re.escape("like: expected a fitter of 10 points (the landmarks'), got 15")):
        AAMFitter.from_estimate(imgs, shapes[:, :10], options=fit.options, like=fit)
    with pytest.raises(ValueError, match="^like: expected an AAMFitter, got str"):
        AAMFitter.from_estimate(imgs, shapes, options=fit.options, like="fit")


def test_call_options_are_checked():
    fit, imgs, shapes = _small_fitter()
    img, start = imgs[0], shapes[0]
    for kwargs, words in [({"start_level": 5}, r"start_level: expected an integer in \[0, 1\], got 5"),
                          ({"start_level": -1}, "start_level: expected .*got -1"),
                          ({"max_iter": [-1, -1]}, "max_iter: expected an integer >= 1, got -1"),
                          ({"max_iter": [2]}, "max_iter: expected 2 positive caps"),
                          ({"robust": "yes"}, "robust: expected True, False, 'all' or None, got 'yes'"),
                          ({"clamp": -1}, "clamp: expected a number > 0, got -1"),
                          ({"clamp": np.nan}, "clamp: .*got nan"),
                          ({"robust": "all", "clean_residual": -1}, "clean_residual: expected a number >= 0, got -1"),
                          ({"robust": "all", "clean_residual": np.nan}, "clean_residual: .*got nan")]:
        with pytest.raises(ValueError, match=f"^{words}"):
            fit(img, start, **kwargs)
    # an int cap is every level's, as FitterOptions takes it
    assert_allclose(fit(img, start, max_iter=3).shape, fit(img, start, max_iter=(3, 3)).shape)
    assert fit(img, start, max_iter=1, start_level=1).n_iter == 1


def test_prepare_refuses_a_region_that_is_no_shape():
    fit, imgs, shapes = _small_fitter(levels=((0, 1.0),))
    P = fit.n_points
    for around, words in [(shapes[0][:5], "got shape (5, 2)"), (shapes[0].ravel(), f"got shape ({2 * P},)"),
                          (np.full((P, 2), np.nan), f"got shape ({P}, 2) with NaN or infinite values")]:
        with pytest.raises(ValueError, match=re.escape(f"around: expected finite ({P}, 2) points, {words}") + "$"):
            fit.prepare(imgs[0], around=around)
    assert fit.prepare(imgs[0], around=shapes[0]) is not None


def test_empty_and_non_finite_images_are_refused():
    from facedisk.model import AppearanceModel, ReferenceFrame, warp_to_reference

    fit, imgs, shapes = _small_fitter(levels=((0, 1.0),))
    for bad in (np.full((240, 320), np.nan, np.float32), np.full((240, 320), np.inf), np.zeros((0, 0), np.uint8)):
        with pytest.raises(ValueError, match="^image: expected (finite values|a non-empty image)"):
            fit(bad, shapes[0])
        with pytest.raises(ValueError, match="^images: expected (finite values|a non-empty image)"):
            AAMFitter.from_estimate([bad] * 5, shapes, options=fit.options)
    with pytest.raises(ValueError, match=re.escape("images: expected a non-empty image, got shape (0, 0)")):
        warp_to_reference(np.zeros((0, 0), np.uint8), shapes[0], ReferenceFrame.from_shape(shapes[0], size=32))
    am = AppearanceModel.from_estimate(imgs, shapes, size=32)
    nan_edge = np.where(np.arange(320) < 5, np.nan, imgs[0]).astype(np.float32)  # NaN columns outside the face
    with pytest.raises(ValueError, match="^image: image 0: expected finite values"):
        am.project(nan_edge, shapes[0])
    assert np.isfinite(fit(imgs[0].astype(np.float32), shapes[0]).residual)


def test_gradient_channels_of_a_planted_ramp():
    """The channels of a ramp of slope a (grey levels a pixel) along x: the grey levels, then the normalised
    gradient 40 a / sqrt(a^2 + 4^2) along x (its RMS floored at 4 grey levels a pixel) and 0 along y."""
    from facedisk.model._fit import _channels

    opts = FitterOptions()
    for a in (2.0, 4.0, 12.0):
        grey = np.tile(np.arange(64, dtype=np.float32) * np.float32(a), (48, 1))
        ch = _channels(grey, opts)
        assert ch.shape == (48, 64, 3) and ch.dtype == np.float32
        inner = ch[14:-14, 14:-14]  # beyond the smoothing's and the box's reach from the border
        assert_allclose(inner[..., 0], grey[14:-14, 14:-14])
        assert_allclose(inner[..., 1], 40.0 * a / np.sqrt(a * a + 16.0), rtol=1e-5)
        assert_allclose(inner[..., 2], 0.0, atol=1e-4)
    assert _channels(grey, opts.replace(features="grey")) is grey


def test_gradient_channels_turn_into_the_frame():
    """A gradient (1, 0) along the image's x axis, sampled under a pose rotated by theta, has the components
    (cos theta, -sin theta) along the frame's axes; the grey levels are left as they are."""
    imgs, shapes, *_ = _planted(n=6)
    lv = AAMFitter.from_estimate(imgs, shapes, levels=((0, 1.0),), max_iter=3, n_shape=2,
                                  n_appearance=2).levels[0]
    M = lv.n_pixels
    sampled = np.zeros((M, 1, 3), np.float32)
    sampled[..., 0], sampled[..., 1] = 7.0, 1.0
    for theta in np.radians([0.0, 30.0, -100.0]):
        tex = lv._planar(sampled.copy(), 1.3 * np.cos(theta), 1.3 * np.sin(theta)).reshape(3, M)
        assert_allclose(tex[0], 7.0)
        assert_allclose(tex[1], np.cos(theta), atol=1e-6)
        assert_allclose(tex[2], -np.sin(theta), atol=1e-6)


def _turned_errors(fit, imgs, truth, angle):
    """Mean error of fits from the true shapes of the frames turned by ``angle`` degrees about the face."""
    e = []
    for img, s in zip(imgs, truth):
        c = s.mean(axis=0)
        T = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), angle, 1.0)
        turned = cv2.warpAffine(img, T, img.shape[1::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        s_turned = s @ T[:, :2].T + T[:, 2]
        e.append(nme(fit(turned, s_turned, start_level=1).shape, s_turned)[0])
    return float(np.mean(e))


def test_a_tilt_the_training_frames_lack_fits_as_upright(real, shared_data):
    """Real frames turned by 15 degrees about the face, fitted from their true shapes, land as close as the
    frames themselves (the 20 training frames tilt by 3-14 degrees). With the gradient channels along the
    image's axes (``gradient_axes="image"``, the fitter before), the turn costs 28-32% more error."""
    fit, imgs, truth = real
    upright = _turned_errors(fit, imgs, truth, 0.0)
    turned = [_turned_errors(fit, imgs, truth, a) for a in (15.0, -15.0)]
    assert_allclose(turned, upright, rtol=0.05)
    along_image = AAMFitter.from_estimate(*half_res(shared_data, TRAIN), gradient_axes="image")
    upright_i = _turned_errors(along_image, imgs, truth, 0.0)
    assert_allclose(upright_i, upright, rtol=0.03)  # upright, the two are alike
    assert min(_turned_errors(along_image, imgs, truth, a) for a in (15.0, -15.0)) > 1.2 * upright_i


def _scaled_errors(fit, imgs, truth, factor):
    """Mean error of fits near the true shapes (``prepare(around=)``, as in tracking) of the frames scaled by
    ``factor`` about the face."""
    e = []
    for img, s in zip(imgs, truth):
        c = s.mean(axis=0)
        T = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), 0.0, factor)
        scaled = cv2.warpAffine(img, T, img.shape[1::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        s_scaled = s @ T[:, :2].T + T[:, 2]
        r = fit(None, s_scaled, pyramid=fit.prepare(scaled, around=s_scaled), start_level=1)
        e.append(nme(r.shape, s_scaled)[0])
    return float(np.mean(e))


def test_a_face_smaller_or_larger_than_the_training_ones_fits_as_well(real, shared_data):
    """Frames scaled by 0.7 and 1.4 about the face (the actor leaning back or forward), fitted near their
    true shapes: the region is resized to the nearest training face's size, so they land within 5% of the
    frames as they are. Without it (``scale_band=inf``, the fitter before), 0.7 costs over 20% more
    error."""
    fit, imgs, truth = real
    as_is = _scaled_errors(fit, imgs, truth, 1.0)
    assert_allclose([_scaled_errors(fit, imgs, truth, f) for f in (0.7, 1.4)], as_is, rtol=0.05)
    never = AAMFitter.from_estimate(*half_res(shared_data, TRAIN), scale_band=np.inf)
    assert_allclose(_scaled_errors(never, imgs, truth, 1.0), as_is, rtol=1e-6)  # within the band: no resize
    assert _scaled_errors(never, imgs, truth, 0.7) > 1.2 * as_is


def test_pyramid_coordinates_of_a_resized_region():
    """A face smaller than every training face: its region is resized to the smallest training size, image
    points map to the pyramid's pixels and back (pixel centres aligned), and the fit's shape and pose come
    back in the image's coordinates. A face of a training size is not resized."""
    imgs, shapes, tex, base = _planted()
    fit = AAMFitter.from_estimate(imgs, shapes, levels=((1, 1.0), (0, 1.0)), n_shape=3, n_appearance=3,
                                  max_iter=(20, 20), tol=0.005)
    T = _similarity(0.8, 3.0, 0, 0)  # the face at 0.8 of the base size (the training faces: 0.9-1.1)
    T[:, 2] = (160, 120) - T[:, :2] @ (160, 120) + (4.0, -3.0)
    img = cv2.warpAffine(tex, T, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    truth = base @ T[:, :2].T + T[:, 2]
    pyr = fit.prepare(img, around=truth)
    size = np.linalg.norm(truth - truth.mean(axis=0))
    assert size < fit.face_sizes[0] * 2 ** -0.1  # smaller than every training face by over 7%
    assert_allclose(pyr.scale, fit.face_sizes[0] / size, rtol=0.01)  # to the smallest one; whole pixels
    assert pyr.scale[0] > 1.1
    assert_allclose(fit.prepare(img, around=shapes[0]).scale, 1.0)  # a training face's size: as it is
    pts = np.array([[10.0, 20.0], [150.5, 99.25]])
    assert_allclose(pyr.to_image(pyr.from_image(pts)), pts, atol=1e-12)
    assert_allclose(pyr.from_image(pyr.offset - 0.5), -0.5)  # the region's corner stays the corner
    r = fit(None, truth + (2.0, -1.5), pyramid=pyr)
    assert_allclose(r.shape, truth, atol=0.6)
    assert_allclose(fit.mean_shape @ r.pose[:, :2].T + r.pose[:, 2], r.shape, atol=2.0)


@pytest.mark.parametrize("features, channels", [("grey+gradients", 3), ("grey", 1)])
def test_levels_hold_shape_and_texture_models(features, channels):
    imgs, shapes, *_ = _planted(n=8)
    opts = FitterOptions(levels=((1, 1.0), (0, 1.0)), n_shape=3, n_appearance=4, max_iter=(5, 5), features=features)
    fit = AAMFitter.from_estimate(imgs, shapes, options=opts, ring=1)
    assert fit.options == opts.replace(ring=1)
    for lv in fit.levels:
        channels_here = channels if lv is fit.levels[-1] else 1  # the coarser levels fit the grey levels
        sm, tm = lv.shape_model, lv.texture_model
        assert isinstance(sm, ShapeModel) and isinstance(tm, TextureModel)
        assert sm.n_components == lv.n_shape == 3 and tm.n_components == lv.n_appearance == 4
        # the fitter's shape basis and deviations are the model's, in frame pixels, floored
        assert_allclose(lv.S, sm.components.T)
        assert_allclose(lv.sigma, np.sqrt(np.maximum(sm.eigenvalues, 0.03 ** 2)) * np.linalg.norm(lv.s0))
        assert_allclose(sm.mean, lv.s0 / np.linalg.norm(lv.s0), atol=1e-12)
        assert_allclose(sm.components @ sm.components.T, np.eye(3), atol=1e-10)
        sim = np.stack([lv.s0.ravel(), np.stack([-lv.s0[:, 1], lv.s0[:, 0]], 1).ravel(),
                        np.tile([1.0, 0.0], fit.n_points), np.tile([0.0, 1.0], fit.n_points)])
        assert np.abs(sm.components @ sim.T).max() < 1e-8
        # appearance: float64 modes (channel after channel) orthogonal to each channel's constant and to the
        # mean texture, all projected out
        M = lv.n_pixels
        assert lv.n_channels == channels_here
        assert tm.components.dtype == np.float64 and tm.mean.shape == (channels_here * M,)
        constants = np.kron(np.eye(channels_here), np.ones((M, 1)))  # (C * M, C)
        assert np.abs(tm.components @ constants).max() < 1e-6 * np.sqrt(M)
        assert np.abs(tm.components @ tm.mean).max() < 1e-8 * np.linalg.norm(tm.mean)
        assert lv.U.shape == (channels_here * M, channels_here + 1 + 4)
        span = np.concatenate([constants, tm.mean[:, None], tm.components.T], axis=1)
        assert_allclose(lv.U @ (lv.U.T @ span), span, atol=1e-8 * np.abs(span).max())
    # another fitter like this one: the same reference frames, models of other frames
    other = AAMFitter.from_estimate(imgs[:5], shapes[:5], options=fit.options, like=fit)
    assert all(a.frame is b.frame for a, b in zip(other.levels, fit.levels))
    assert not np.allclose(other.levels[-1].texture_model.mean, fit.levels[-1].texture_model.mean)


def test_a_training_face_at_one_place_is_named_as_the_landmarks_argument():
    from facedisk.model import AppearanceModel

    rng = np.random.default_rng(0)
    L = rng.uniform(10, 50, (3, 68, 2))
    L[1] = 30.0
    images = [np.full((64, 64), 100, np.uint8)] * 3
    for build in (AAMFitter.from_estimate, AppearanceModel.from_estimate):
        with pytest.raises(ValueError, match="^landmarks: shape 1 has all its points at one place"):
            build(images, L)

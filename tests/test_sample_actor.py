"""The sample actor: rig, renderer, performance, the written sample and the committed one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.capture._sample_actor import (
    BASE_PTS,
    EXPRESSIONS,
    ExpressionRig,
    SampleActor,
    render_sample_actor,
    sample_performance,
)
from facedisk.capture._landmark_io import read_pts

NEUTRAL = np.zeros(8)


def act(**kw):
    a = np.zeros(8)
    for k, v in kw.items():
        a[EXPRESSIONS.index(k)] = v
    return a


@pytest.fixture(scope="module")
def actor():
    return SampleActor()


def grey(img):
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)


def poly_mask(shape_hw, pts, erode=0):
    m = np.zeros(shape_hw, np.uint8)
    cv2.fillPoly(m, [np.round(pts).astype(np.int32)], 1)
    if erode:
        m = cv2.erode(m, np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
    return m.astype(bool)


# ---- base annotation --------------------------------------------------------------------------
def test_base_annotation_is_a_plausible_face():
    p = read_pts(BASE_PTS)
    assert p.shape == (68, 2)
    el, er = p[36:42].mean(0), p[42:48].mean(0)
    iod = np.hypot(*(er - el))
    assert 40 < iod < 55  # the astronaut's face in the 512 x 512 photo
    assert p[8, 1] > p[57, 1] > p[51, 1] > p[33, 1] > p[27, 1] > p[19, 1]  # top to bottom
    assert p[0, 0] < p[36, 0] < p[39, 0] < p[42, 0] < p[45, 0] < p[16, 0]  # left to right
    # the photo is smiling: the inner lips are apart (teeth)
    assert p[66, 1] - p[62, 1] > 0.1 * iod
    # and the points sit on the photo's features: dark eyes, bright teeth, pink lips
    from skimage.data import astronaut

    photo = np.ascontiguousarray(astronaut()[:, :, ::-1])
    g = grey(photo)
    for eye in (p[36:42], p[42:48]):
        inside = poly_mask(g.shape, eye)
        around = poly_mask(g.shape, np.vstack([eye[:4] - (0, 6), eye[3:] + (0, 5)])) & ~inside
        assert g[inside].min() < 60 and np.median(g[inside]) < np.median(g[around]) - 30
    teeth = poly_mask(g.shape, p[60:68], erode=1)
    lips = poly_mask(g.shape, p[48:60]) & ~poly_mask(g.shape, p[60:68])
    assert np.median(g[teeth]) > np.median(g[lips]) + 30
    red = photo[..., 2].astype(float) - photo[..., 1]
    cheek = poly_mask(g.shape, np.array([p[3], p[31], p[48], p[4]]))
    assert np.median(red[lips]) > np.median(red[cheek]) + 10


# ---- the rig ----------------------------------------------------------------------------------
def test_rig_is_linear_in_intensity_and_mixes_by_addition(actor):
    rig = actor.rig
    n = rig.neutral
    assert_allclose(rig(NEUTRAL), n)
    for name in EXPRESSIONS[:-1]:
        full = rig(act(**{name: 1.0})) - n
        half = rig(act(**{name: 0.5})) - n
        assert np.abs(full).max() > 0.05 * rig.iod, name  # each expression moves something
        assert_allclose(half, 0.5 * full, atol=1e-9)
    mix = rig(act(joy=0.7, surprise=0.4)) - n
    assert_allclose(mix, (rig(act(joy=0.7)) - n) + (rig(act(surprise=0.4)) - n), atol=1e-9)


def test_rig_displacements_scale_with_face_size(actor):
    n = actor.rig.neutral
    small = ExpressionRig(n)
    big = ExpressionRig(2.0 * n + 10.0)
    a = act(fear=0.8, jaw_open=0.3, blink=0.5)
    assert_allclose(big(a) - (2.0 * n + 10.0), 2.0 * (small(a) - n), atol=1e-9)


def test_rig_expressions_move_the_right_features(actor):
    rig, n, iod = actor.rig, actor.rig.neutral, actor.rig.iod
    up = -rig.ey  # face-frame "up"

    def rise(a, idx):
        return float(((rig(a)[idx] - n[idx]) @ up).mean() / iod)

    assert rise(act(surprise=1), range(17, 27)) > 0.15  # brows up
    assert rise(act(anger=1), [19, 20, 21, 22, 23, 24]) < -0.05  # brows down
    assert rise(act(sadness=1), [21, 22]) > 0.08 > rise(act(sadness=1), [17, 26])  # oblique
    assert rise(act(joy=1), [48, 54]) > 0.07  # corners up
    assert rise(act(sadness=1), [48, 54]) < -0.07  # corners down
    assert rise(act(disgust=1), [50, 51, 52]) > 0.08  # upper lip raised
    assert rise(act(jaw_open=1), [8]) < -0.3  # chin down
    # anger draws the inner brows together
    d0 = np.hypot(*(n[22] - n[21]))
    d1 = np.hypot(*np.subtract(*rig(act(anger=1))[[22, 21]]))
    assert d1 < d0 - 0.1 * iod
    # blink closes the lids whatever else happens
    for other in (NEUTRAL, act(surprise=1), act(joy=1)):
        a = other.copy()
        a[7] = 1.0
        s = rig(a)
        assert np.abs(s[[37, 38, 43, 44]] - s[[41, 40, 47, 46]]).max() < 0.01 * iod


def test_rig_rejects_bad_input(actor):
    with pytest.raises(ValueError, match="activations"):
        actor.rig(np.zeros(7))
    with pytest.raises(ValueError, match="activations"):
        actor.rig(act(joy=1.2))
    with pytest.raises(ValueError, match="activations"):
        actor.rig(np.full(8, np.nan))
    with pytest.raises(ValueError, match="neutral"):
        ExpressionRig(np.zeros((5, 2)))


# ---- rendering --------------------------------------------------------------------------------
def test_render_is_deterministic_for_a_seed(actor):
    a, pose, light = act(joy=0.6, blink=0.3), (4.0, 1.05, 3.0, -2.0), (1.05, 0.1, -0.05, 0.02)
    img1, lm1 = actor.render(a, pose, lighting=light, noise_seed=(0, 5))
    img2, lm2 = actor.render(a, pose, lighting=light, noise_seed=(0, 5))
    img3, _ = actor.render(a, pose, lighting=light, noise_seed=(1, 5))
    assert img1.shape == (actor.size, actor.size, 3) and img1.dtype == np.uint8
    assert_array_equal(img1, img2)
    assert_array_equal(lm1, lm2)
    assert np.abs(img1.astype(int) - img3).mean() > 0.5  # other noise


def test_landmarks_follow_the_pose(actor):
    a = act(fear=0.5, jaw_open=0.4)
    base = actor.landmarks(a)
    pose = (8.0, 1.08, 12.0, -6.0)
    _, lm = actor.render(a, pose)
    th = np.deg2rad(8.0)
    r = 1.08 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    c = actor.centre
    assert_allclose(lm, (base - c) @ r.T + c + (12.0, -6.0), atol=1e-9)
    assert_allclose(actor.landmarks(a, pose), lm, atol=1e-9)


@pytest.mark.parametrize("pose", [(0.0, 1.0, 0.0, 0.0), (-9.0, 0.92, -15.0, 8.0)])
def test_open_jaw_shows_a_dark_cavity_between_the_inner_lips(actor, pose):
    img_o, lm = actor.render(act(jaw_open=1.0), pose)
    img_n, lm_n = actor.render(NEUTRAL, pose)
    g_o, g_n = grey(img_o), grey(img_n)
    inner = poly_mask(g_o.shape, lm[60:68], erode=2)
    lips = poly_mask(g_o.shape, lm[48:60]) & ~poly_mask(g_o.shape, lm[60:68])
    assert inner.sum() > 150  # the cavity is large
    # the cavity is darker than the lips around it and than the same place closed
    dark = g_o[inner]
    assert np.median(dark) < 0.6 * np.median(g_o[lips])
    assert np.median(dark) < 0.6 * np.median(g_n[inner])
    # and the dark region is where the truth says: its centroid vs the inner-lip polygon's
    mouth_box = poly_mask(g_o.shape, lm[[48, 50, 52, 54, 56, 58]]) | inner
    ys, xs = np.nonzero(mouth_box & (g_o < 60))
    yi, xi = np.nonzero(inner)
    assert_allclose([xs.mean(), ys.mean()], [xi.mean(), yi.mean()], atol=3.0)
    # closed mouth: the inner lips nearly touch
    assert np.abs(lm_n[[61, 62, 63]] - lm_n[[67, 66, 65]]).max() < 2.0


def test_blink_covers_the_eye_between_the_lid_points(actor):
    pose = (5.0, 1.05, 6.0, 4.0)
    img_o, lm_o = actor.render(NEUTRAL, pose)
    img_c, lm_c = actor.render(act(blink=1.0), pose)
    g_o, g_c = grey(img_o), grey(img_c)
    for eye in (range(36, 42), range(42, 48)):
        m = poly_mask(g_o.shape, lm_o[list(eye)], erode=1)
        assert m.sum() > 40
        # open: iris and pupil make the eye dark; closed: skin-coloured lid
        assert g_o[m].mean() < g_c[m].mean() - 20
        assert g_o[m].min() < 60 < np.percentile(g_c[m], 10)
        # the truth: the upper lid points sit on the lower ones
        assert np.abs(lm_c[[37, 38, 43, 44]] - lm_c[[41, 40, 47, 46]]).max() < 1.0
    # the lid matches the skin just below the eye
    cheek = poly_mask(g_o.shape, np.vstack([lm_c[[41, 40]], lm_c[[40, 41]] + (0, 10)]))
    m = poly_mask(g_o.shape, lm_o[36:42], erode=1)
    assert abs(np.median(g_c[m]) - np.median(g_c[cheek])) < 35


def test_background_far_from_the_face_does_not_move(actor):
    pose = (3.0, 1.02, 4.0, 2.0)
    ref, _ = actor.render(NEUTRAL, pose)
    s = actor.size
    corners = [(slice(0, 40), slice(0, 40)), (slice(0, 40), slice(s - 40, s)),
               (slice(120, 180), slice(0, 20)), (slice(120, 180), slice(s - 20, s))]
    for a in (act(surprise=1.0), act(jaw_open=1.0, anger=0.8), act(joy=1.0, blink=1.0)):
        img, _ = actor.render(a, pose)
        face = np.abs(img.astype(int) - ref).max()
        assert face > 60  # the face changed a lot
        for cy, cx in corners:
            d = np.abs(img[cy, cx].astype(int) - ref[cy, cx])
            assert d.max() <= 4 and d.mean() < 0.5


def test_wrinkles_follow_the_expressions(actor):
    """Shaded creases: forehead lines when the brows rise, crow's feet with joy, brow furrow
    with anger, none on a neutral face (the layer alone, on a flat grey skin)."""
    from facedisk.capture._sample_actor import _face_frame

    def creases(a):
        shape = actor.landmarks(a)
        iod, ex, ey = _face_frame(shape)
        flat = np.full((actor.size, actor.size, 3), 180.0, np.float32)
        out = actor._wrinkles(flat.copy(), a, shape, iod, ex, ey)
        return 180.0 - out.mean(2), shape, iod

    d, shape, iod = creases(NEUTRAL)
    assert np.abs(d).max() < 1e-3
    d, shape, iod = creases(act(surprise=1.0))
    top = shape[18:26]
    forehead = poly_mask(d.shape, np.vstack([top - (0, 0.04 * iod), (top - (0, 0.26 * iod))[::-1]]))
    assert d[forehead].max() > 12 and (d[forehead] > 4).mean() > 0.1
    d, shape, iod = creases(act(joy=1.0))
    iodv = shape[45] - shape[36]
    for corner, sgn in ((36, -1), (45, 1)):
        c = shape[corner] + sgn * 0.12 * iodv
        box = d[int(c[1]) - 6 : int(c[1]) + 7, int(c[0]) - 6 : int(c[0]) + 7]
        assert box.max() > 8
    top = shape[18:26]
    forehead = poly_mask(d.shape, np.vstack([top - (0, 0.04 * iod), (top - (0, 0.26 * iod))[::-1]]))
    assert d[forehead].max() < 3
    d, shape, iod = creases(act(anger=1.0))
    g = 0.5 * (shape[21] + shape[22])
    assert d[int(g[1]) - 8 : int(g[1]) + 5, int(g[0]) - 8 : int(g[0]) + 9].max() > 10


def test_render_rejects_bad_input(actor):
    with pytest.raises(ValueError, match="pose"):
        actor.render(NEUTRAL, (0.0, 1.0, 0.0))
    with pytest.raises(ValueError, match="pose"):
        actor.render(NEUTRAL, (45.0, 1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="activations"):
        actor.render(-NEUTRAL - 1)
    with pytest.raises(ValueError, match="lighting"):
        actor.render(NEUTRAL, lighting=(1.0, 0.0))
    with pytest.raises(ValueError, match="size"):
        SampleActor(size=10)


# ---- the performance --------------------------------------------------------------------------
def test_performance_is_deterministic_and_covers_everything():
    a1, p1, l1 = sample_performance(3000, seed=0)
    a2, p2, l2 = sample_performance(3000, seed=0)
    a3, p3, _ = sample_performance(3000, seed=1)
    assert_array_equal(a1, a2)
    assert_array_equal(p1, p2)
    assert_array_equal(l1, l2)
    assert np.abs(a1 - a3).max() > 0.5 and np.abs(p1 - p3).max() > 1.0
    assert a1.shape == (3000, 8) and p1.shape == (3000, 4) and a1.dtype == np.float32
    assert a1.min() >= 0 and a1.max() <= 1
    assert np.all(a1[:50] == 0)  # neutral first
    for j, name in enumerate(EXPRESSIONS):
        peak = a1[:, j]
        assert peak.max() > 0.9, name  # full intensity somewhere
        # many intensities: at least 3 distinct plateaus between 0.2 and 1
        levels = np.unique(np.round(peak[(peak > 0.2)], 1))
        assert len(levels) >= 4, name
    two = (a1[:, :7] > 0.3).sum(1) >= 2
    assert two.sum() > 150  # mixtures of two
    # blinks: many separate closures
    closed = a1[:, 7] > 0.9
    assert np.sum(closed[1:] & ~closed[:-1]) >= 15
    # small head motion, within the stated ranges, and it moves
    assert np.abs(p1[:, 0]).max() <= 10 and np.abs(p1[:, 0]).max() > 6
    assert 0.9 <= p1[:, 1].min() and p1[:, 1].max() <= 1.1 and np.ptp(p1[:, 1]) > 0.08
    assert np.abs(np.diff(p1, axis=0)).max(0)[0] < 1.0  # smooth
    assert np.ptp(l1[:, 0]) > 0.1  # lighting drifts


def test_performance_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="n_frames"):
        sample_performance(0)
    with pytest.raises(ValueError, match="seed"):
        sample_performance(10, seed=-1)
    with pytest.raises(ValueError, match="n_frames"):
        render_sample_actor(tmp_path, n_frames=5)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="out_dir"):
        render_sample_actor(tmp_path / "file", n_frames=30)


def test_cli_reports_bad_arguments(tmp_path, capsys):
    from facedisk.cli import main

    assert main(["sample-actor", "--frames", "3", "--out", str(tmp_path)]) == 2
    assert "n_frames" in capsys.readouterr().err


# ---- a short sample, written end to end -------------------------------------------------------
@pytest.fixture(scope="module")
def short_sample(tmp_path_factory):
    out = tmp_path_factory.mktemp("sample")
    summary = render_sample_actor(out, seed=3, n_frames=40, progress=False)
    return out, summary


def test_short_sample_is_complete_and_consistent(short_sample, actor):
    out, summary = short_sample
    assert summary["decoded_frames"] == 40
    with np.load(out / "sample_actor_truth.npz", allow_pickle=False) as t:
        lm, a, names, pose, seed = (t["landmarks"], t["activations"], t["expressions"],
                                    t["pose"], int(t["seed"]))
    assert lm.shape == (40, 68, 2) and lm.dtype == np.float32
    assert a.shape == (40, 8) and a.dtype == np.float32 and 0 <= a.min() and a.max() <= 1
    assert list(names) == list(EXPRESSIONS)
    assert pose.shape == (40, 4) and pose.dtype == np.float32 and seed == 3
    a_ref, p_ref, l_ref = sample_performance(40, seed=3)
    assert_array_equal(a, a_ref)
    for i in (0, 17, 39):
        assert_allclose(lm[i], actor.landmarks(a[i], pose[i]), atol=1e-3)
    pts = sorted((out / "bootstrap").glob("frame_*.pts"))
    assert len(pts) == 20
    assert pts[0].name == "frame_00000.pts"  # neutral is among them
    for p in pts:
        i = int(p.stem.split("_")[1])
        assert_allclose(read_pts(p), lm[i], atol=1e-3)
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[0] > 100
    # the video decodes to the rendered frames (up to the compression)
    cap = cv2.VideoCapture(str(out / "sample_actor.mp4"))
    ok, f0 = cap.read()
    cap.release()
    assert ok
    ref, _ = actor.render(a[0], pose[0], lighting=l_ref[0])
    assert np.abs(f0.astype(float) - ref).mean() < 4  # compression and noise only


@pytest.mark.slow
def test_same_seed_same_sample(short_sample, tmp_path):
    out, _ = short_sample
    render_sample_actor(tmp_path, seed=3, n_frames=40, progress=False)
    with np.load(out / "sample_actor_truth.npz") as t1, np.load(
        tmp_path / "sample_actor_truth.npz"
    ) as t2:
        for k in ("landmarks", "activations", "pose", "seed"):
            assert_array_equal(t1[k], t2[k])
    c1, c2 = cv2.VideoCapture(str(out / "sample_actor.mp4")), cv2.VideoCapture(
        str(tmp_path / "sample_actor.mp4")
    )
    for _ in range(5):
        assert_array_equal(c1.read()[1], c2.read()[1])
    c1.release()
    c2.release()


# ---- the committed sample ---------------------------------------------------------------------
def test_committed_sample_matches_its_truth(sample_dir):
    video = sample_dir / "sample_actor.mp4"
    assert video.stat().st_size <= 10_000_000
    with np.load(sample_dir / "sample_actor_truth.npz", allow_pickle=False) as t:
        lm, a, names, pose = t["landmarks"], t["activations"], t["expressions"], t["pose"]
        seed = int(t["seed"])
    n = len(lm)
    assert n >= 3000 and lm.shape == (n, 68, 2) and a.shape == (n, 8) and pose.shape == (n, 4)
    assert list(names) == list(EXPRESSIONS)
    assert np.all(np.isfinite(lm)) and 0 <= a.min() and a.max() <= 1
    a_ref, p_ref, _ = sample_performance(n, seed=seed)
    assert_allclose(a, a_ref, atol=1e-6)
    assert_allclose(pose, p_ref, atol=1e-5)
    cap = cv2.VideoCapture(str(video))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(25.0)
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    assert min(w, h) >= 320
    count = 0
    while cap.grab():
        count += 1
    cap.release()
    assert count == n
    pts = sorted((sample_dir / "bootstrap").glob("frame_*.pts"))
    assert len(pts) == 20
    for p in pts:
        i = int(p.stem.split("_")[1])
        assert_allclose(read_pts(p), lm[i], atol=1e-3)
    assert (sample_dir / "contact_sheet.png").is_file()
    assert (sample_dir / "README.md").is_file()

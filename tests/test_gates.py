"""The quality gates (model/_gates.py): planted answers on arrays, and the dev case's planted faults."""

from __future__ import annotations

import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import (GATES, REASONS, FaceLayout, GateOptions, appearance_cells, clamp_outside, feature_size,
                            frame_features, robust_z, run_gates)

from _database_data import make_dev_case, other_faults, precision_recall


def _layout():
    from facedisk.capture import get_scheme

    s = get_scheme("ibug68")
    return FaceLayout.from_groups(s.groups, s.n_points)


def _face(size: float = 150.0, centre: float = 160.0) -> np.ndarray:
    """The ibug68 template, ``size`` pixels across, centred at (centre, centre)."""
    from facedisk.capture import get_scheme

    t = np.asarray(get_scheme("ibug68").template_shape, np.float64)
    t = (t - (t.min(0) + t.max(0)) / 2) / (t.max(0) - t.min(0)).max()
    return t * size + centre


# --------------------------------------------------------------------------- on arrays
def test_reasons_are_the_issue_set_and_gates_name_them():
    assert set(REASONS) == {"status", "confidence", "outside", "occlusion", "blur", "pose", "duplicate", "manual"}
    assert set(GATES) - set(REASONS) == {"lighting"}  # flagged, not a reason unless asked


def test_clamp_outside_clamps_a_fraction_of_a_pixel_and_drops_a_face_leaving():
    rng = np.random.default_rng(0)
    L = rng.uniform(100, 200, (3, 68, 2))
    L[1, 8] = (150, 299.8)  # 0.8 px below a 300-high image's last pixel centre, 0.3 past its edge
    L[2, :20, 0] += 250  # 20 points far to the right
    out, dist, clamped, dropped = clamp_outside(L, (320, 300), iod=np.full(3, 60.0))
    assert clamped.tolist() == [False, True, False]
    assert dropped.tolist() == [False, False, True]
    assert_allclose(dist[1], 0.3 / 60, atol=1e-9)
    assert out[1, 8, 1] < 299.5
    assert_allclose(out[0], L[0])


def test_clamp_outside_keeps_nan_rows_and_checks_its_shape():
    L = np.full((2, 5, 2), np.nan)
    L[0] = 10
    out, dist, clamped, dropped = clamp_outside(L, (64, 64))
    assert np.isnan(out[1]).all() and dist.tolist() == [0.0, 0.0] and not dropped.any()
    with pytest.raises(ValueError, match="landmarks: expected an"):
        clamp_outside(np.zeros((4, 2)), (64, 64))


def test_robust_z_finds_planted_outliers_despite_a_third_of_them():
    rng = np.random.default_rng(1)
    x = rng.normal(5.0, 2.0, 3000)
    x[:1000] += 40  # a third of the frames: the median and MAD still describe the rest
    z = robust_z(x)
    assert (z[:1000] > 6).mean() > 0.99
    assert (z[1000:] > 6).mean() < 0.05


def test_robust_z_of_a_column_without_values_is_nan_without_a_warning():
    rng = np.random.default_rng(1)
    v = rng.normal(size=20)
    z = robust_z(np.c_[v, np.full(20, np.nan)])  # warnings are errors here: "All-NaN slice" would fail
    assert_allclose(z[:, 0], robust_z(v))
    assert np.isnan(z[:, 1]).all()
    # the column without a value among the inlier rows alone
    x = np.c_[v, np.r_[np.full(10, np.nan), v[10:]]]
    z = robust_z(x, inliers=np.arange(20) < 10)
    assert_allclose(z[:, 0], robust_z(v, inliers=np.arange(20) < 10))
    assert np.isnan(z[:, 1]).all()


def test_layout_from_groups_of_two_schemes_and_a_refusal():
    from facedisk.capture import get_scheme

    for name in ("ibug68", "fgnet68"):
        s = get_scheme(name)
        lay = FaceLayout.from_groups(s.groups, s.n_points)
        assert lay.left_eye and lay.right_eye and lay.nose and lay.mouth
    with pytest.raises(ValueError, match="groups: expected groups naming"):
        FaceLayout.from_groups({"jaw": (0, 1, 2)}, 3)
    groups = {"left_eye": (0, 1), "right_eye": (2, 3), "nose": (4,), "mouth": (5, 99)}
    with pytest.raises(ValueError, match=re.escape("mouth: expected point indices in [0, 10), got [99]")):
        FaceLayout.from_groups(groups, 10)  # was taken, and the mouth's mean read past the landmarks
    with pytest.raises(ValueError, match=re.escape("left_eye: expected point indices in [0, 10), got [-1]")):
        FaceLayout.from_groups({**groups, "left_eye": (-1, 1), "mouth": (5,)}, 10)


def test_options_refuse_bad_values():
    with pytest.raises(ValueError, match="occlusion: expected a number >= 0, got -1"):
        GateOptions(occlusion=-1)
    with pytest.raises(ValueError, match="duplicate_max: expected a positive integer"):
        GateOptions(duplicate_max=0)
    for name, value, words in [("min_confidence", 5, r"a confidence in \[0, 1\], got 5"),  # (every tracked frame out)
                               ("duplicate_dims", 10**6, r"a number of dimensions in \[1, 64\], got 1000000"),
                               ("blur", np.nan, "a number >= 0, got nan")]:
        with pytest.raises(ValueError, match=f"^{name}: expected {words}"):
            GateOptions(**{name: value})


def test_appearance_cells_keep_a_tight_cluster_whole_wherever_it_lies():
    rng = np.random.default_rng(5)
    centre = np.full(8, 0.5)  # on a corner of a fixed grid of side 1: it would cut it in 2^8 cells
    A = np.vstack([centre + rng.uniform(-0.1, 0.1, (100, 8)), centre + 3, centre - 3])
    cells = appearance_cells(A, 1.0)
    assert len(set(cells[:100].tolist())) == 1 and len(set(cells.tolist())) == 3


def test_duplicates_thin_a_still_stretch_to_the_bound():
    """Frames that all look the same (one cell) are thinned to duplicate_max; varied frames are kept."""
    lay = _layout()
    rng = np.random.default_rng(2)
    base = _face()
    n = 300
    L = np.repeat(base[None], n, axis=0) + rng.normal(0, 0.05, (n, 68, 2))
    L[200:] += rng.normal(0, 4.0, (100, 68, 2))  # varied shapes
    F = rng.normal(0, 0.01, (n, feature_size(lay)))
    F[200:] += rng.normal(0, 1.0, (100, feature_size(lay)))
    r = run_gates(F, L, np.full(n, 2), np.full(n, 0.9), (320, 320), layout=lay,
                  options=GateOptions(duplicate_max=5, occlusion=1e9, blur=1e9, pose=1e9))
    kept_still = (~r.failed["duplicate"][:200]).sum()
    assert 5 <= kept_still <= 5 * 4  # the still stretch: a handful of cells at most
    assert (~r.failed["duplicate"][200:]).mean() > 0.9


def test_marked_occluded_frames_are_occluded_whatever_their_score():
    lay = _layout()
    rng = np.random.default_rng(3)
    base = _face()
    n = 80
    L = base[None] + rng.normal(0, 1.0, (n, 68, 2))
    F = rng.normal(0, 1.0, (n, feature_size(lay)))
    marked = np.zeros(n, bool)
    marked[[3, 40]] = True
    r = run_gates(F, L, np.full(n, 2), np.full(n, 0.9), (320, 320), layout=lay, marked_occluded=marked)
    assert r.failed["occlusion"][[3, 40]].all()


def test_occlusion_held_with_an_expression_does_not_predict_itself():
    """A hand held on one region for 50 frames while the face holds one expression (a fist under the chin):
    its own frames are the nearest shapes. Neighbours one per 50-frame window at most see it; without
    the window the stretch predicts itself and scores like a clear frame."""
    from facedisk.model import occlusion_scores
    from facedisk.model._gates import _PER_REGION, REGIONS

    rng = np.random.default_rng(0)
    n, held = 600, np.r_[400:450]
    modes = rng.normal(0, 1, (3, 68, 2))
    a = rng.normal(0, 1, (n, 3))
    a[held] = (1.5, 0.0, 0.0) + rng.normal(0, 0.3, (len(held), 3))  # an expression the session shows, held
    L = _face() + np.einsum("nk,kpd->npd", a, modes)
    X = a @ rng.normal(0, 1, (3, len(REGIONS) * _PER_REGION)) + rng.normal(0, 0.3, (n, len(REGIONS) * _PER_REGION))
    X[held, 10 * _PER_REGION:11 * _PER_REGION] += 2.0 * rng.normal(0, 1, _PER_REGION)  # the hand, on one region
    clear = np.setdiff1d(np.arange(n), np.r_[395:455])
    score = occlusion_scores(X, L)
    assert score[held].min() > 2 * np.quantile(score[clear], 0.99)
    alone = occlusion_scores(X, L, window=0)
    assert np.median(alone[held]) < 1.5 * np.quantile(alone[clear], 0.99)


def test_frame_features_shape_and_a_degenerate_face():
    lay = _layout()
    img = np.random.default_rng(4).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    L = _face(150, 120)
    f = frame_features(img, L, lay)
    assert f.shape == (feature_size(lay),) and np.isfinite(f).all()
    assert np.isnan(frame_features(img, np.full((68, 2), 50.0), lay)).all()


# --------------------------------------------------------------------------- the dev case
@pytest.fixture(scope="module")
def dev(tmp_path_factory, sample_dir):
    from facedisk.capture import Database

    case = make_dev_case(tmp_path_factory.mktemp("dev"))
    db = Database.create(case["paths"]["session"].with_name("db.h5"), [case["paths"]["session"]], progress=False)
    return case["truth"], db


#: (gate, least precision, least recall) on the dev case (measured: bench/bench_gates.py).
BOUNDS = [("occlusion", 0.6, 0.95), ("blur", 0.8, 0.8), ("pose", 0.95, 0.95), ("outside", 1.0, 1.0),
          ("status", 1.0, 1.0), ("confidence", 1.0, 1.0)]


@pytest.mark.parametrize("gate, least_precision, least_recall", BOUNDS)
def test_dev_case_gates_recover_the_planted_faults(dev, gate, least_precision, least_recall):
    truth, db = dev
    p, r = precision_recall(db.failed[gate], truth[f"flags_{gate}"], other_faults(truth, but=gate))
    print(f"{gate}: precision {p:.2f} recall {r:.2f}")
    assert p >= least_precision and r >= least_recall


def test_dev_case_few_clear_frames_are_called_occluded(dev):
    """The issue's bound on real video, here on the dev case: at most 10% of the clear frames."""
    truth, db = dev
    clear = ~truth["flags_occlusion"] & ~other_faults(truth, but="occlusion")
    assert db.failed["occlusion"][clear].mean() <= 0.1


def test_dev_case_clamps_the_fraction_of_a_pixel_and_keeps_those_frames(dev):
    truth, db = dev
    f = truth["flags_clamped"]
    assert db.arrays["clamped"][f].all()
    assert not db.failed["outside"][f].any()


def test_dev_case_clear_frames_are_mostly_kept(dev):
    truth, db = dev
    clear = ~other_faults(truth, but="none") & ~truth["flags_clamped"]
    out = np.zeros(len(clear), bool)
    for g in ("occlusion", "blur", "pose", "outside", "status", "confidence"):
        out |= db.failed[g]
    assert out[clear].mean() < 0.1
    # next to nothing occluded is left for the build, nothing well covered
    left = db.arrays["included"] & truth["flags_occlusion"]
    assert left.sum() <= 0.02 * truth["flags_occlusion"].sum()
    assert not (left & (truth["occlusion_cover"] >= 0.2)).any()


def test_bad_per_frame_arrays_and_options_are_refused_by_name():
    """A NaN status warned (a cast), 2.7 was taken as 2, frame_size (320,) or NaN passed (the outside gate never
    fired), a short marked_occluded or exclude broadcast, one NaN feature row made every occlusion score NaN, and
    n_iter=10**9 or res=0 hung or warned: each is named."""
    from facedisk.model import appearance_vectors, occlusion_scores
    from facedisk.model._gates import _slices

    lay = _layout()
    rng = np.random.default_rng(0)
    n = 12
    L = _face()[None] + rng.normal(0, 1.0, (n, 68, 2))
    F = rng.normal(size=(n, feature_size(lay)))
    st, conf = np.full(n, 2), np.full(n, 0.9)

    def gates(**kw):
        args = {"status": st, "confidence": conf, "frame_size": (320, 320), **kw}
        return run_gates(F, L, args.pop("status"), args.pop("confidence"), args.pop("frame_size"), layout=lay, **args)

    assert gates().excluded().shape == (n,)
    for kw, match in (({"status": np.full(n, np.nan)}, r"^status: expected whole numbers, got"),
                      ({"status": np.full(n, 2.7)}, r"^status: expected whole numbers"),
                      ({"confidence": conf[:5]}, rf"^confidence: expected shape \({n},\) \(one per frame\), got \(5,\)"),
                      ({"marked_occluded": [True]}, r"^marked_occluded: expected shape"),
                      ({"frame_size": (320,)}, r"^frame_size: expected a positive \(W, H\)"),
                      ({"frame_size": (np.nan, 320)}, r"^frame_size: expected a positive \(W, H\)"),
                      ({"options": {"blur": 3}}, r"^options: expected GateOptions or None, got dict")):
        with pytest.raises(ValueError, match=match):
            gates(**kw)
    with pytest.raises(ValueError, match=r"^landmarks: expected 68 \(x, y\) points a frame"):
        run_gates(F, L[:, :10], st, conf, (320, 320), layout=lay)
    with pytest.raises(ValueError, match=r"^res: expected a number of pixels in \[8, 256\], got 0"):
        frame_features(np.zeros((320, 320, 3), np.uint8), L[0], lay, res=0)
    R = F[:, _slices()["regions"]]
    for kw, match in (({"n_iter": 10**9}, r"^n_iter: expected an integer in \[0, 100\]"),
                      ({"k": 0}, r"^k: expected an integer >= 1, got 0"),
                      ({"trim": 2}, r"^trim: expected a number in \(0, 1\], got 2"),
                      ({"exclude": [True]}, r"^exclude: expected shape")):
        with pytest.raises(ValueError, match=match):
            occlusion_scores(R, L, **kw)
    R[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"^region_features: expected finite values"):
        occlusion_scores(R, L)
    with pytest.raises(ValueError, match=r"^dims: expected an integer in \[1, 64\], got 0"):
        appearance_vectors(F, L, dims=0)
    with pytest.raises(ValueError, match=r"^features: expected \(N, D\), one row per frame"):
        appearance_vectors(F, L[:5])

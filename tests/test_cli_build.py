"""``facedisk build | inspect | synth | animate`` on a small drawn-face session (fast, known activations)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facedisk.cli import main

EXPR = ("joy", "surprise", "anger", "jaw_open")


def _drawn_face(shape, size, *, avatar=False):
    """A cheap face drawing from 68 iBUG points: skin, brows, eyes, nose, lips, mouth cavity.

    ``avatar=True`` draws a different character (green skin, thick dark brows) with the same geometry:
    the artist's version of an expression for CM1.
    """
    import cv2

    img = np.full((size, size, 3), (90, 110, 130), np.uint8)
    p = np.round(shape).astype(np.int32)
    hull = cv2.convexHull(np.vstack([p[:17], p[17:27] - [0, 8]]))
    cv2.fillConvexPoly(img, hull, (120, 200, 120) if avatar else (150, 180, 220))
    for a, b in ((17, 22), (22, 27)):
        cv2.polylines(img, [p[a:b]], False, (10, 10, 10) if avatar else (40, 60, 80), 4 if avatar else 2)
    for a in (36, 42):
        cv2.fillPoly(img, [p[a:a + 6]], (250, 250, 250))
        c = p[a:a + 6].mean(0).astype(int)
        cv2.circle(img, tuple(int(v) for v in c), 2, (60, 40, 20), -1)
    cv2.polylines(img, [p[27:31]], False, (110, 130, 170), 1)
    cv2.fillPoly(img, [p[48:60]], (90, 90, 190))
    cv2.fillPoly(img, [p[60:68]], (40, 30, 70))
    return img


def make_session(folder: Path, n: int = 240, size: int = 128, seed: int = 0, with_landmarks=None):
    """Write a video of a drawn face performing 4 expressions (and mixtures), and its session."""
    import cv2

    from facedisk.capture import ExpressionRig
    from facedisk.capture._landmark_io import read_pts
    from facedisk.capture._session import Session, Status

    EXPRESSIONS = ExpressionRig.expressions
    base = read_pts(Path(__file__).resolve().parents[1] / "capture" / "data" / "astronaut_ibug68.pts")
    base = (base - base.mean(0)) * (0.55 * size / np.ptp(base[:, 0])) + [size / 2, size / 2 + 4]
    rig = ExpressionRig(base)
    rng = np.random.default_rng(seed)
    cols = [EXPRESSIONS.index(e) for e in EXPR]
    act = np.zeros((n, len(EXPRESSIONS)))
    t = np.arange(n)
    seg = n // 8
    for k in range(8):  # each expression twice, as a ramp up and down; the last two segments mix neighbours
        sl = slice(k * seg, (k + 1) * seg)
        ramp = np.sin(np.pi * (t[sl] - k * seg) / seg) * rng.uniform(0.8, 1.0)
        if k < 6:
            act[sl, cols[k % 4]] = ramp
        else:
            act[sl, cols[k - 6]] = 0.5 * ramp
            act[sl, cols[k - 5]] = 0.5 * ramp
    act[:12] = 0
    video = folder / "drawn.mp4"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (size, size))
    L = []
    for i in range(n):
        shape = rig(act[i]) + 0.3 * rng.standard_normal((68, 2))
        vw.write(_drawn_face(shape, size))
        L.append(shape)
    vw.release()
    L = np.array(L, np.float32)
    np.savez(folder / "drawn_truth.npz", activations=act.astype(np.float32), expressions=np.array(EXPRESSIONS),
             landmarks=L)
    path = folder / "session.h5"
    rows = np.arange(n) if with_landmarks is None else np.asarray(with_landmarks)
    with Session.create(path, video=video, scheme="ibug68") as s:
        s.set_landmarks(rows, L[rows], status=Status.MANUAL, source="test")
    return path, act


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("build")
    session, act = make_session(d)
    bundle = d / "bundle.h5"
    rc = main(["build", str(session), "--out", str(bundle), "--size", "48", "--no-claim", "--neutral-frame", "3"])
    assert rc == 0
    return d, session, bundle, act


def test_build_and_inspect(built, capsys):
    d, session, bundle, act = built
    capsys.readouterr()
    assert main(["inspect", str(bundle), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["n_samples"] == 240
    assert s["neutral_index"] == 3  # the given neutral frame (every frame has landmarks)
    assert s["n_directions"] >= 3
    assert s["tour_proven_optimal"] and s["tour_gap"] <= 1e-9
    assert len(s["tour"]) == s["n_directions"] and sorted(s["tour"]) == list(range(s["n_directions"]))
    assert 0 < s["appearance_model"]["variance_explained"] <= 1
    assert s["inputs"][0]["frames_used"] == 240 and len(s["inputs"][0]["sha256"]) == 64
    assert "appearance_model_s" in s["build_timings_s"]
    assert main(["inspect", str(bundle)]) == 0
    text = capsys.readouterr().out
    assert "tour:" in text and "variance shares" in text


def test_directions_follow_the_known_expressions(built):
    from facedisk.model import load_bundle
    from facedisk.model._report_disk import direction_purity

    d, session, bundle, act = built
    b = load_bundle(bundle)
    from facedisk.capture import ExpressionRig

    rows = direction_purity(b.disk, act, names=ExpressionRig.expressions)
    # jaw_open and surprise both open the drawn mouth; at least three of the four get their own pure direction
    assert len({r["expression"] for r in rows if r["purity"] >= 0.8} & set(EXPR)) >= 3
    # every direction whose extreme shows one expression is pure (the performance also holds strong
    # mixtures of two, whose extremes are directions of their own)
    ext = act[b.disk.extreme_indices]
    single = ext.max(1) >= 0.8 * ext.sum(1)
    assert single.sum() >= 3
    # (>= 0.6 here: on the drawn face jaw_open is surprise without the brows, so their nearest samples mix;
    # the >= 0.8 check on the photographic sample actor is in test_disk_sample_actor.py)
    assert min(r["purity"] for r, one in zip(rows, single) if one) >= 0.6


def test_synth_and_animate(built, capsys):
    import cv2

    d, session, bundle, act = built
    face = d / "face.png"
    assert main(["synth", str(bundle), "--at", "0.6,0.2", "--out", str(face), "--size", "64"]) == 0
    img = cv2.imread(str(face))
    assert img.shape == (64, 64, 3) and img.std() > 5
    centre = d / "centre.png"
    assert main(["synth", str(bundle), "--at", "0,0", "--out", str(centre), "--size", "64"]) == 0
    assert np.abs(cv2.imread(str(centre)).astype(int) - img).mean() > 1  # different expressions
    gif = d / "clip.gif"
    assert main(["animate", str(bundle), "--path", "0,0:0.9,0:0,0.9", "--out", str(gif), "--frames-per-segment",
                 "4", "--size", "48"]) == 0
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 9
    mp4 = d / "clip.mp4"
    assert main(["animate", str(bundle), "--path", "0,0:0.5,0.5", "--out", str(mp4), "--frames-per-segment", "5",
                 "--size", "48"]) == 0
    cap = cv2.VideoCapture(str(mp4))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == 6


def test_errors_are_clear(built, tmp_path, capsys):
    d, session, bundle, act = built
    capsys.readouterr()
    assert main(["synth", str(bundle), "--at", "0.6", "--out", str(tmp_path / "x.png")]) == 2
    assert "X,Y" in capsys.readouterr().err
    assert main(["synth", str(bundle), "--at", "1e308,1e308", "--out", str(tmp_path / "x.png")]) == 2
    assert "expected |X|, |Y| <= 1000" in capsys.readouterr().err  # (its projection on the rim overflowed)
    assert main(["animate", str(bundle), "--path", "0,0", "--out", str(tmp_path / "x.mp4")]) == 2
    assert "at least two points" in capsys.readouterr().err
    assert main(["animate", str(bundle), "--path", "0,0:1,0", "--out", str(tmp_path / "x.avi2")]) == 2
    assert "expected a file ending in .mp4, .avi, .mov, .gif" in capsys.readouterr().err
    (tmp_path / "note.txt").write_text("a file, not a folder")  # refused while parsing, before the face is made
    assert main(["synth", str(bundle), "--at", "0.2,0.1", "--out", str(tmp_path / "note.txt" / "x.png")]) == 2
    assert f"{tmp_path / 'note.txt'} is not a folder this user can write in" in capsys.readouterr().err
    assert main(["inspect", str(tmp_path / "none.h5")]) == 2
    assert "no such bundle" in capsys.readouterr().err
    # --out must never clobber a session
    assert main(["build", str(session), "--out", str(session), "--no-claim"]) == 2
    assert "not a facedisk bundle" in capsys.readouterr().err
    assert main(["inspect", str(session)]) == 2
    assert "not a facedisk bundle" in capsys.readouterr().err
    # one session twice (by another spelling of its path) would count its frames twice; an .npy is no truth .npz
    twice = session.parent / ".." / session.parent.name / session.name
    out = tmp_path / "b.h5"
    assert main(["build", str(session), str(twice), "--out", str(out), "--no-claim"]) == 2
    assert f"{twice}: given twice (as {session} too)" in capsys.readouterr().err
    np.save(tmp_path / "act.npy", act)
    assert main(["build", str(session), "--truth", str(tmp_path / "act.npy"), "--out", str(out), "--no-claim"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "act.npy: is one array (.npy); --truth expects an .npz" in err
    assert not out.exists()


def test_too_few_frames_and_bad_neutral(tmp_path, capsys):
    session, _ = make_session(tmp_path, n=40, with_landmarks=np.arange(5))
    assert main(["build", str(session), "--out", str(tmp_path / "b.h5")]) == 2
    err = capsys.readouterr().err
    assert "only 5 frame(s) with landmarks" in err and str(session) in err
    session2, _ = make_session(tmp_path / "x" if (tmp_path / "x").mkdir() is None else tmp_path, n=40,
                               with_landmarks=np.arange(20))
    assert main(["build", str(session2), "--out", str(tmp_path / "b.h5"), "--neutral-frame", "30"]) == 2
    assert "--neutral-frame 30 has no usable landmarks" in capsys.readouterr().err
    assert not (tmp_path / "b.h5").exists()


@pytest.mark.parametrize("option,value,expected", [
    ("--k", "0", "a positive integer"),
    ("--size", "-3", "a side in pixels in [16, 512]"),
    ("--size", "5000", "a side in pixels in [16, 512]"),  # was a MemoryError after 22 s of sampling
    ("--size", "9.5", "an integer"),
    ("--n-key", "0", "a positive integer"),
    ("--bandwidth", "nan", "a positive number"),
    ("--bandwidth", "0", "a positive number"),
    ("--neutral-frame", "-1", "a non-negative integer"),
])
def test_numeric_options_refuse_meaningless_values(built, tmp_path, capsys, option, value, expected):
    d, session, bundle, act = built
    capsys.readouterr()
    out = tmp_path / "b.h5"
    assert main(["build", str(session), "--out", str(out), f"{option}={value}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and option in err and expected in err and value in err
    assert not out.exists()


def test_help_shows_the_defaults_from_their_one_home(capsys):
    from facedisk.model import BuildOptions

    assert main(["build", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for option, value in (("--k K", BuildOptions.k), ("--size SIZE", BuildOptions.size),
                          ("--n-key N_KEY", BuildOptions.n_key)):
        assert f"{option} " in text and f"(default {value})" in text
    assert f"(default: {BuildOptions.color})" in text


def test_training_samples(built, tmp_path):
    from facedisk.capture import TrainingSamples
    from facedisk.capture._session import Session, Status

    d, session, bundle, act = built
    s = TrainingSamples.from_sessions([session])
    assert len(s) == 240 and s.landmarks.shape == (240, 68, 2) and s.find(7) == 7 and s.find(999) is None
    assert s.inputs()[0]["frames_used"] == 240 and s.provenance(neutral_frame=3)["parameters"] == {
        "neutral_frame": 3, "statuses": ["MANUAL", "TRACKED", "CORRECTED"]}
    ordered = list(s.images([2, 5, 9]))
    shuffled = list(s.images([9, 2, 5, 2]))
    for got, want in zip(shuffled, [ordered[2], ordered[0], ordered[1], ordered[0]]):
        np.testing.assert_array_equal(got, want)
    dense = list(s.images(np.arange(60)))  # decoded through, not by seeking: the same frames
    np.testing.assert_array_equal(dense[9], ordered[2])
    truth = s.truth()
    assert truth.path.name == "drawn_truth.npz" and truth.activations.shape == (240, len(truth.names))
    with pytest.raises(ValueError, match=r"rows: expected rows in \[0, 240\)"):
        s.images([240])
    import shutil

    partial = tmp_path / "partial.h5"  # a copy with rejected frames: those are no samples
    shutil.copy(session, partial)
    with Session.open(partial, mode="r+") as p:
        p.set_status(np.arange(10, 20), Status.REJECTED, source="test", force=True)
    two = TrainingSamples.from_sessions([session, partial])
    assert len(two) == 470 and two.find(15, session=1) is None and two.find(25, session=1) == 240 + 15
    assert two.truth().activations is None  # the truth describes the first session only
    with pytest.raises(FileNotFoundError, match="no such session file"):
        TrainingSamples.from_sessions([tmp_path / "none.h5"])


def test_in_memory_build_equals_the_saved_one(built, tmp_path):
    """The model stage on arrays and an image provider gives the CLI's bundle; saved once, it loads the same."""
    from facedisk.capture import TrainingSamples
    from facedisk.model import build_bundle, load_bundle

    d, session, bundle, act = built
    samples = TrainingSamples.from_sessions([session])
    b = build_bundle(samples.images, samples.landmarks, neutral=samples.find(3), size=48, claim=False,
                     provenance=samples.provenance(neutral_frame=3), progress=False)
    assert b.path is None
    mine, cli = b.summary(), load_bundle(bundle).summary()
    for s in (mine, cli):
        for key in ("path", "build_timings_s", "timings_s"):
            s.pop(key)
    assert mine == cli
    assert b.metadata["neutral"] == {"session": 0, "frame": 3}
    out = b.save(tmp_path / "again.h5")
    assert b.summary() == load_bundle(out).summary()


@pytest.mark.slow
def test_build_with_report_and_claim(tmp_path):
    session, act = make_session(tmp_path, n=200)
    bundle = tmp_path / "b.h5"
    rep = tmp_path / "report"
    assert main(["build", str(session), "--out", str(bundle), "--report", str(rep), "--size", "48"]) == 0
    for name in ("index.html", "report.json", "fig3_space.png", "fig4_hull.png", "fig5_tour.png", "fig6_grid.png",
                 "fig7_strip.png", "continuity.png"):
        assert (rep / name).is_file(), name
    r = json.loads((rep / "report.json").read_text())["report"]
    assert r["truth"].endswith("drawn_truth.npz")  # found beside the video
    assert len(r["purity"]) == r["summary"]["n_directions"]
    claim = r["key_expression_claim"]
    assert claim["images"]["key"]["n_params"] <= claim["n_key"]
    # the appearance model's own report sits beside it, linked, with the errors of its frames
    assert "href='appearance/index.html'" in (rep / "index.html").read_text()
    aam = json.loads((rep / "appearance" / "report.json").read_text())
    assert aam["n_params"] == r["summary"]["n_params"]
    for name in ("variance.png", "mean_face.png", "modes.png", "errors.png"):
        assert (rep / "appearance" / name).is_file(), name
    assert claim["key_unexplained"] >= claim["pca_unexplained"] - 1e-12
    # one save, after the report: the bundle's timings hold the report's
    from facedisk.model import load_bundle

    timings = load_bundle(bundle).metadata["timings"]
    assert {"collect_s", "appearance_model_s", "control_disk_s", "claim_s", "report_s", "total_s"} <= set(timings)
    assert r["summary"]["path"] == str(bundle)
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def test_cm1_drives_a_second_appearance_model(built):
    """CM1: the artist redraws the key expressions on an avatar; the avatar's model follows the disk."""
    from facedisk.model import AppearanceModel, load_bundle
    from facedisk.model._procrustes import apply_similarity, similarity_align

    d, session, bundle, act = built
    b = load_bundle(bundle)
    disk, human = b.disk, b.model
    with np.load(d / "drawn_truth.npz") as z:
        L = z["landmarks"].astype(np.float64)
    key = disk.key_indices
    avatar_imgs = [_drawn_face(L[i], 128, avatar=True) for i in key]
    avatar = AppearanceModel.from_estimate(avatar_imgs, L[key], size=48, color="rgb", progress=False)
    cm1 = disk.avatar_mapping(avatar.params)
    rng = np.random.default_rng(0)
    r = np.sqrt(rng.uniform(0, 1, 12))
    phi = rng.uniform(0, 2 * np.pi, 12)
    xy = np.concatenate([disk.direction_xy, np.stack([r * np.cos(phi), r * np.sin(phi)], 1)])
    hs = human.shape_instance(disk.disk(xy))
    av = avatar.shape_instance(cm1(xy))
    h0 = human.shape_instance(disk.disk([0.0, 0.0]))
    err, motion = [], []
    for a, h in zip(av, hs):
        A = similarity_align(a, h)
        err.append(np.linalg.norm(apply_similarity(A, a) - h, axis=1).mean())
        B = similarity_align(h0, h)
        motion.append(np.linalg.norm(apply_similarity(B, h0) - h, axis=1).mean())
    err, motion = np.array(err), np.array(motion)
    moving = motion > 0.5
    assert moving.sum() >= 5
    # the avatar's face takes the human's expression: its shape error is small next to the expression's motion
    assert np.median(err[moving] / motion[moving]) < 0.35
    img = avatar.render(cm1(disk.direction_xy[0]), size=(64, 64))
    assert img.shape == (64, 64, 3) and img[..., 1].mean() > img[..., 2].mean()  # green avatar


def test_bundle_with_a_broken_appearance_model(built, tmp_path):
    import shutil

    import h5py

    from facedisk.model import load_bundle

    d, session, bundle, act = built
    bad = tmp_path / "bad.h5"
    shutil.copy(bundle, bad)
    with h5py.File(bad, "r+") as f:
        g = f["appearance_model"]
        del g["components"]
        g.create_dataset("components", data=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="appearance_model") as e:
        load_bundle(bad)
    assert str(bad) in str(e.value)

"""The emotion map (issue 17, paper figure 8): labels, sectors, the engine's call, the CLI and the report.

Planted geometry first (sectors, centres, mixtures, arcs on known angles); then the sample actor,
whose expressions are known exactly: a disk of its landmark shapes labelled from its truth must
put every direction in the sector of its true expression, classify the database's samples by
expression, and give faces from the asked sector at the asked radius; then the command line on a
small built bundle (copied: the shared fixture stays unlabelled).
"""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.model import (
    Bundle,
    EmotionLabels,
    arc_path,
    emotion_name,
    emotion_point,
    emotion_sectors,
    mixture_point,
    parse_emotions,
    parse_mixture,
    sector_index,
    truth_names,
)

DEG = np.pi / 180


# --------------------------------------------------------------------------- planted geometry
def test_sectors_split_half_way_between_labelled_neighbours():
    ang = np.array([0, 60, 120, 200, 280]) * DEG
    sec = emotion_sectors(ang, ["joy", "joy", "surprise", None, "anger"])
    assert [s.name for s in sec] == ["joy", "surprise", "anger"]
    assert_allclose([s.start / DEG for s in sec], [320, 90, 200], atol=1e-9)
    assert_allclose([s.width / DEG for s in sec], [130, 110, 120], atol=1e-9)
    assert_allclose(sum(s.width for s in sec), 2 * np.pi, atol=1e-12)
    # the centre: the middle of the sector's labelled directions (the direction itself for one)
    assert_allclose([s.centre / DEG for s in sec], [30, 120, 280], atol=1e-9)
    assert [s.directions for s in sec] == [(0, 1), (2,), (4,)]
    # every angle falls in the sector of its nearest labelled direction
    phi = np.linspace(0, 2 * np.pi, 721)[:-1]
    lab = np.array([0, 60, 120, 280]) * DEG
    nearest = np.argmin(np.abs(np.angle(np.exp(1j * (phi[:, None] - lab[None])))), axis=1)
    want = np.array(["joy", "joy", "surprise", "anger"])[nearest]
    got = np.array([sec[i].name for i in sector_index(sec, phi)])
    off_boundary = np.min(np.abs(np.angle(np.exp(1j * (phi[:, None] - np.array([90, 200, 320])[None] * DEG)))),
                          axis=1) > 1e-6
    assert (got == want)[off_boundary].all()


def test_one_name_all_round_and_no_labels():
    sec = emotion_sectors(np.array([10, 40, 300]) * DEG, ["joy", None, "joy"])
    assert len(sec) == 1 and sec[0].width == pytest.approx(2 * np.pi)
    # centred on its directions (300 .. 10, the short way): 335 degrees
    assert sec[0].centre / DEG == pytest.approx(335)
    assert emotion_sectors([0.0, 1.0, 2.0], [None, None, None]) == []
    with pytest.raises(ValueError, match="sectors"):
        sector_index([], [0.0])


def test_point_and_mixture_planted():
    sec = emotion_sectors(np.array([30, 120, 250]) * DEG, ["joy", "surprise", "sadness"])
    assert_allclose(emotion_point(sec, "joy", 0.7), 0.7 * np.array([math.cos(30 * DEG), math.sin(30 * DEG)]))
    assert_allclose(emotion_point(sec, "happiness", 0.5), emotion_point(sec, "joy", 0.5))  # an alias
    assert_allclose(emotion_point(sec, "neutral", 0.9), [0, 0])
    # joy:0.2+surprise:0.4: radius 0.6 at 2/3 of the way from 30 to 120 degrees (90)
    assert_allclose(mixture_point(sec, [("joy", 0.2), ("surprise", 0.4)]), [0, 0.6], atol=1e-12)
    # the shorter arc: sadness (250) to joy (30) passes through 320, not through 140
    xy = mixture_point(sec, [("sadness", 0.5), ("joy", 0.5)])
    assert_allclose(xy, [math.cos(320 * DEG), math.sin(320 * DEG)], atol=1e-12)
    # weights summing past 1 land on the rim
    assert np.linalg.norm(mixture_point(sec, [("joy", 0.9), ("surprise", 0.9)])) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="intensity"):
        emotion_point(sec, "joy", 1.2)
    with pytest.raises(ValueError, match="'anger' labels no direction"):
        emotion_point(sec, "anger", 0.5)
    with pytest.raises(ValueError, match="neutral"):
        mixture_point(sec, [("joy", 0.5), ("neutral", 0.5)])
    # the names of a mixture read as emotion_point reads them
    assert_allclose(mixture_point(sec, [("Happy", 0.5)]), emotion_point(sec, "happy", 0.5))
    assert_allclose(mixture_point(sec, [("happy", 0.2), ("Surprised ", 0.4)]), [0, 0.6], atol=1e-12)
    with pytest.raises(ValueError, match="neutral"):
        mixture_point(sec, [("Neutral", 0.5), ("joy", 0.5)])


def test_non_finite_angles_are_refused_naming_them():
    sec = emotion_sectors(np.array([30, 120, 250]) * DEG, ["joy", "surprise", "sadness"])
    for phi in (np.nan, np.inf):
        with pytest.raises(ValueError, match=rf"^phi: expected finite angles \(radians\), got {phi}"):
            sector_index(sec, [0.0, phi])
    with pytest.raises(ValueError, match=r"^angles: expected finite angles \(radians\), got nan"):
        emotion_sectors([np.nan, 1, 2], ["joy", "surprise", "sadness"])
    with pytest.raises(ValueError, match=r"^names: expected one per direction \(3 angles\), got 2"):
        emotion_sectors([0, 1, 2], ["joy", "surprise"])


def test_arc_path_follows_the_circle():
    wp = np.array([[0.8 * math.cos(170 * DEG), 0.8 * math.sin(170 * DEG)],
                   [0.4 * math.cos(-170 * DEG), 0.4 * math.sin(-170 * DEG)], [0.0, 0.0]])
    xy = arc_path(wp, frames_per_segment=10)
    assert xy.shape == (21, 2)
    assert_allclose(xy[[0, 10, 20]], wp, atol=1e-12)
    r = np.linalg.norm(xy, axis=1)
    assert_allclose(r[:11], np.linspace(0.8, 0.4, 11), atol=1e-12)  # radius linear in time
    phi = np.degrees(np.mod(np.arctan2(xy[:11, 1], xy[:11, 0]), 2 * np.pi))
    assert_allclose(phi, np.linspace(170, 190, 11), atol=1e-9)  # through 180, the short way
    assert_allclose(np.diff(phi[:11]), 2.0, atol=1e-9)
    # to the centre: a straight ray at the last angle
    assert_allclose(np.degrees(np.mod(np.arctan2(xy[11:20, 1], xy[11:20, 0]), 2 * np.pi)), 190, atol=1e-9)


def test_syntax_and_names():
    assert parse_mixture("joy:0.7") == [("joy", 0.7)]
    assert parse_mixture(" Joy:0.5 + surprise:0.25 ") == [("joy", 0.5), ("surprise", 0.25)]
    assert parse_mixture("neutral") == [("neutral", 0.0)]
    assert parse_emotions("joy:0.8,surprise:0.5,joy:0.2+fear:0.4") == [[("joy", 0.8)], [("surprise", 0.5)],
                                                                       [("joy", 0.2), ("fear", 0.4)]]
    for bad, msg in (("joy:1.5", r"\[0, 1\]"), ("joy:-0.1", r"\[0, 1\]"), ("joy:nan", r"\[0, 1\]"), ("joy", "INTENSITY"),
                     ("a:0.1+b:0.1+c:0.1", "A:WA"), ("joy:x", r"\[0, 1\]"), ("", "EMOTION")):
        with pytest.raises(ValueError, match=msg):
            parse_mixture(bad)
    assert emotion_name("Happy") == "joy"
    with pytest.raises(ValueError, match="free text"):
        emotion_name("smirk")
    assert emotion_name("Lip bite", free=True) == "lip bite"
    with pytest.raises(ValueError, match="letters"):
        emotion_name("a:b", free=True)
    assert truth_names([[0.9, 0.1, 0.0], [0.0, 0.2, 0.6], [0.05, 0.0, 0.02]], ["joy", "fear", "jaw_open"]) == \
        ["joy", "jaw_open", "neutral"]


def test_labels_record_who_and_when_and_refuse_a_neutral_direction():
    lab = EmotionLabels().labelled("direction", 2, "joy", by="ann").labelled("key", 0, "neutral", by="bob")
    assert lab.directions[2].name == "joy" and lab.directions[2].by == "ann" and lab.directions[2].when.endswith("Z")
    assert lab.names("direction", 4) == [None, None, "joy", None]
    assert EmotionLabels().labelled("direction", 1, "sadness").directions[1].by  # the login name
    with pytest.raises(ValueError, match="neutral"):
        lab.labelled("direction", 1, "neutral")
    assert not lab.unlabelled("direction", 2).unlabelled("key", 0)
    with pytest.raises(ValueError, match="direction 9 is out of range"):
        lab.labelled("direction", 9, "joy").check(n_directions=5, n_keys=3)


# --------------------------------------------------------------------------- the sample actor, with its truth
@pytest.fixture(scope="module")
def actor_disk(sample_dir):
    """A disk of the sample actor's landmark shapes (Procrustes + PCA, no video) labelled from its truth."""
    from facedisk.model import ControlDisk, generalized_procrustes

    with np.load(sample_dir / "sample_actor_truth.npz", allow_pickle=False) as z:
        L = z["landmarks"].astype(np.float64)[::2]
        act = z["activations"].astype(np.float64)[::2]
        channels = [str(e) for e in z["expressions"]]
    X = generalized_procrustes(L)[0].reshape(len(L), -1)
    X = X - X.mean(0)
    u, s, _ = np.linalg.svd(X, full_matrices=False)
    disk = ControlDisk.from_estimate(u[:, :30] * s[:30])
    truth = truth_names(act[disk.extreme_indices], channels)
    labels = EmotionLabels()
    for j, name in enumerate(truth):
        labels = labels.labelled("direction", j, name, by="truth", free=True)
    return Bundle(disk=disk, labels=labels), act, channels, truth


def test_every_direction_lies_in_the_sector_of_its_true_expression(actor_disk):
    bundle, act, channels, truth = actor_disk
    disk = bundle.disk
    assert {"joy", "surprise", "fear", "anger", "disgust", "sadness"} <= set(truth)
    for j in range(disk.n_directions):
        assert bundle.emotion_at(disk.direction_xy[j]) == (truth[j], pytest.approx(1.0))
    # and the sectors classify the database: samples of one dominant expression, placed in the
    # disk, lie in the sector of that expression (the paper's figure 8)
    from facedisk.model._report_emotion import sector_agreement

    ag = sector_agreement(disk, bundle.sectors(), act, channels)
    assert ag["n"] > 300 and ag["overall"] >= 0.95, ag["per_expression"]
    assert min(v["share"] for v in ag["per_expression"].values()) >= 0.9, ag["per_expression"]


@pytest.mark.parametrize("intensity", [0.3, 0.6, 1.0])
def test_emotion_points_land_in_their_sector_at_their_radius(actor_disk, intensity):
    bundle, *_ = actor_disk
    disk = bundle.disk
    for name in sorted({s.name for s in bundle.sectors()}):
        xy = bundle.point_for(name, intensity)
        assert np.linalg.norm(xy) == pytest.approx(intensity)
        assert bundle.emotion_at(xy)[0] == name
        # the face's appearance, placed back in the disk, comes from the same sector at nearly that radius
        back, residual = disk.locate(disk.disk(xy)[None])
        assert bundle.emotion_at(back[0])[0] == name
        assert np.linalg.norm(back[0]) == pytest.approx(intensity, abs=0.06)
        assert residual[0] < 0.15


def test_sector_table_is_json_and_a_bundle_without_labels_says_how(actor_disk):
    bundle, *_ = actor_disk
    table = json.loads(json.dumps(bundle.sector_table()))
    assert_allclose(sum(s["width_deg"] for s in table["sectors"]), 360, atol=1e-9)
    for s in table["sectors"]:  # the centre lies in its sector
        assert (s["centre_deg"] - s["start_deg"]) % 360 <= s["width_deg"] + 1e-9
    joy = table["emotions"]["joy"]
    assert_allclose(bundle.point_for("joy", 0.5), 0.5 * np.array([math.cos(joy * DEG), math.sin(joy * DEG)]))
    assert bundle.emotion_at([0.0, 0.0]) == ("neutral", 0.0)
    for bad in ([np.nan, 0.0], [1.0, 2.0, 3.0]):  # (NaN read as neutral; three numbers a reshape error)
        with pytest.raises(ValueError, match=r"^xy: expected one finite disk point \(x, y\)"):
            bundle.emotion_at(bad)
    bare = Bundle(disk=bundle.disk)
    assert bare.sector_table() is None and bare.emotion_at([0.5, 0]) is None
    with pytest.raises(ValueError, match=r"no direction has an emotion label; add them with 'facedisk label"):
        bare.point_for("joy", 0.5)


# --------------------------------------------------------------------------- the bundle file and the command line
@pytest.fixture
def bundle_copy(drawn_bundle, tmp_path):
    out = tmp_path / "b.h5"
    shutil.copy(drawn_bundle, out)
    return out


def _datasets(path):
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: out.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return out


def test_label_command_writes_the_labels_group_only(bundle_copy, capsys):
    from facedisk.cli import main
    from facedisk.model import load_bundle

    assert load_bundle(bundle_copy).labels is None  # an old bundle, without the group, loads
    before = _datasets(bundle_copy)
    assert main(["label", str(bundle_copy), "--direction", "0", "joy", "--direction", "1", "Surprised",
                 "--key", "0", "neutral", "--by", "tester"]) == 0
    b = load_bundle(bundle_copy)
    assert b.labels.directions[0].name == "joy" and b.labels.directions[1].name == "surprise"
    assert b.labels.directions[0].by == "tester" and b.labels.keys[0].name == "neutral"
    after = _datasets(bundle_copy)
    assert sorted(k for k in after if not k.startswith("labels/")) == sorted(before)
    for k, v in before.items():  # every other group's data as it was
        assert np.array_equal(np.asarray(v), np.asarray(after[k])), k
    out = capsys.readouterr().out
    assert "sector joy" in out and "sector surprise" in out
    # inspect --json lists the sectors' angles
    assert main(["inspect", str(bundle_copy), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)["emotion_sectors"]
    assert {r["emotion"] for r in s["sectors"]} == {"joy", "surprise"}
    assert_allclose(sum(r["width_deg"] for r in s["sectors"]), 360, atol=1e-9)
    # free text needs --free; one direction named two ways is refused (not the last one kept); removing a label
    assert main(["label", str(bundle_copy), "--direction", "2", "smirk"]) == 2
    assert "free text" in capsys.readouterr().err
    assert main(["label", str(bundle_copy), "--direction", "1", "surprise", "--direction", "1", "Surprised"]) == 0
    capsys.readouterr()
    assert main(["label", str(bundle_copy), "--direction", "1", "joy", "--direction", "1", "fear"]) == 2
    assert "--direction 1: named twice, 'joy' and 'fear'" in capsys.readouterr().err
    assert load_bundle(bundle_copy).labels.directions[1].name == "surprise"
    assert main(["label", str(bundle_copy), "--direction", "2", "smirk", "--free", "--unlabel-direction", "1"]) == 0
    b = load_bundle(bundle_copy)
    assert b.labels.directions[2].free and 1 not in b.labels.directions


def test_synth_and_animate_by_emotion(bundle_copy, tmp_path, capsys):
    import cv2

    from facedisk.cli import main
    from facedisk.model import load_bundle

    assert main(["synth", str(bundle_copy), "--emotion", "joy:0.7", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "facedisk label" in err  # no labels: how to add them
    assert main(["label", str(bundle_copy), "--direction", "0", "joy", "--direction", "2", "fear"]) == 0
    b = load_bundle(bundle_copy)
    capsys.readouterr()
    assert main(["synth", str(bundle_copy), "--emotion", "joy:0.7", "--out", str(tmp_path / "joy.png"),
                 "--size", "64"]) == 0
    assert "in the joy sector at radius 0.70" in capsys.readouterr().out
    face = cv2.imread(str(tmp_path / "joy.png"))
    assert_allclose(face, b.synthesize(b.point_for("joy", 0.7), size=(64, 64))[0], atol=1)
    for bad, msg in (("anger:0.5", "'anger' labels no direction"), ("joy:1.5", r"\[0, 1\]")):
        assert main(["synth", str(bundle_copy), "--emotion", bad, "--out", str(tmp_path / "y.png")]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and msg.replace("\\", "") in err.replace("\\", "")
    assert not (tmp_path / "y.png").exists()
    gif = tmp_path / "a.gif"
    assert main(["animate", str(bundle_copy), "--emotions", "joy:0.8,fear:0.5,joy:0.3+fear:0.3",
                 "--frames-per-segment", "4", "--size", "48", "--out", str(gif)]) == 0
    assert "9 frames" in capsys.readouterr().out and gif.stat().st_size > 0


def test_label_from_truth_names_each_extreme_by_its_frame(bundle_copy, tmp_path, capsys):
    from facedisk.cli import main
    from facedisk.model import load_bundle

    b = load_bundle(bundle_copy)
    frames = [w["frame"] for w in b.metadata["extremes"]]
    channels = ["joy", "surprise", "fear", "anger", "disgust", "sadness", "jaw_open", "blink"]
    act = np.zeros((max(frames) + 5, len(channels)), np.float32)
    planted = [j % len(channels) for j in range(len(frames))]
    for j, (f, c) in enumerate(zip(frames, planted)):
        act[f, c] = 0.9
    npz = tmp_path / "truth.npz"
    np.savez(npz, activations=act, expressions=np.array(channels))
    # a person's label is kept
    assert main(["label", str(bundle_copy), "--direction", "0", "sadness", "--by", "ann"]) == 0
    assert main(["label", str(bundle_copy), "--from-truth", str(npz)]) == 0
    lab = load_bundle(bundle_copy).labels
    assert lab.directions[0].name == "sadness" and lab.directions[0].by == "ann"
    for j in range(1, len(frames)):
        assert lab.directions[j].name == channels[planted[j]]
        assert lab.directions[j].by == "truth (truth.npz)"
        assert lab.directions[j].free == (channels[planted[j]] in ("jaw_open", "blink"))
    assert main(["label", str(bundle_copy), "--from-truth", str(tmp_path / "none.npz")]) == 2
    assert "no such truth file" in capsys.readouterr().err
    np.save(tmp_path / "act.npy", act)  # the activations alone, as an .npy: one line, not a traceback
    assert main(["label", str(bundle_copy), "--from-truth", str(tmp_path / "act.npy")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "act.npy: is one array (.npy); --from-truth expects an .npz" in err


def test_emotion_report(bundle_copy, tmp_path):
    from facedisk.cli import main

    assert main(["label", str(bundle_copy), "--direction", "0", "joy", "--direction", "1", "anger",
                 "--report", str(tmp_path / "rep")]) == 0
    r = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert {s["emotion"] for s in r["emotion"]["sector_table"]["sectors"]} == {"joy", "anger"}
    assert r["figures"]["fig8_faces"]["data"]["emotions"] == ["anger", "joy"]
    import cv2

    fig = cv2.imread(str(tmp_path / "rep" / "fig8_emotion_map.png"))
    assert fig is not None and fig.std() > 10
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "fig8_emotion_map.png" in html and "fig8_faces.png" in html


def test_disk_image_draws_sectors_and_finds_thumbnails(bundle_copy):
    from facedisk.annotate._disk_logic import (
        DiskGeometry,
        disk_image,
        emotion_overlay,
        thumbnail_at,
        thumbnail_centres,
    )
    from facedisk.model import load_bundle, save_labels

    b = load_bundle(bundle_copy)
    assert emotion_overlay(b) == (None, None)
    save_labels(bundle_copy, EmotionLabels().labelled("direction", 0, "anger"))
    b = load_bundle(bundle_copy)
    texts, wedges = emotion_overlay(b)
    assert texts[0] == "0 anger" and texts[1] == "1"
    g = DiskGeometry(400, margin=104)
    img = disk_image(b.disk.angles, geometry=g, labels=texts, sectors=wedges)
    plain = disk_image(b.disk.angles, geometry=g)
    # one sector all round: red-tinted disk between the rays (anger is red), the plain one grey
    a = b.disk.angles[0] + 0.3
    r, c = np.round(g.to_canvas([0.4 * np.cos(a), 0.4 * np.sin(a)])).astype(int)
    assert img[r, c, 0] > img[r, c, 2] + 20 and abs(int(plain[r, c, 0]) - int(plain[r, c, 2])) < 15
    cen = thumbnail_centres(g, b.disk.angles, thumb=64)
    assert thumbnail_at(g, b.disk.angles, cen[1] + [2, -2], thumb=64) == 1
    assert thumbnail_at(g, b.disk.angles, [g.centre, g.centre], thumb=64) is None


@pytest.mark.slow
def test_a_real_bundle_labelled_by_hand_gives_faces_from_each_label_sector(shared_data):
    """The issue's held-out check on real video: every direction named, every name asked at four
    intensities; the face's appearance, placed back in the disk, lies in that direction's sector."""
    from _aam_data import talking_face

    from facedisk.model import EKMAN, build_bundle

    images, landmarks = talking_face(shared_data, range(0, 1000, 2))
    bundle = build_bundle(images, landmarks, size=48, claim=False, progress=False)
    disk = bundle.disk
    names = list(EKMAN) + [f"other {i}" for i in range(disk.n_directions)]
    labels = EmotionLabels()
    for j in range(disk.n_directions):
        labels = labels.labelled("direction", j, names[j], by="check", free=True)
    bundle.labels = labels
    for j in range(disk.n_directions):
        for r in (0.25, 0.5, 0.75, 1.0):
            xy = bundle.point_for(names[j], r)
            back, _ = disk.locate(disk.disk(xy)[None])
            assert bundle.emotion_at(back[0])[0] == names[j], (j, r)
            assert np.linalg.norm(back[0]) == pytest.approx(r, abs=0.15), (j, r)
    face = bundle.synthesize(bundle.point_for(names[0], 0.8), size=(64, 64))[0]
    assert face.shape == (64, 64, 3) and face.std() > 10

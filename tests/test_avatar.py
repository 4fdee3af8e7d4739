"""The avatar side (issue 11): key sheet out, the A-database in, CM1, both faces from one disk.

On the sample actor (its exact landmarks as the session's) and the demo avatar drawn from the key
frames' true activations: the avatar makes the actor's expression at every direction's rim; CM1
reproduces its A-database; bundles without avatars and of the previous schema still load; a bad
A-database is refused whole; a stand-in avatar made by a known warp of the key sheet makes the
expressions the warp predicts all over the disk.
"""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from facedisk.cli import main

pytestmark = pytest.mark.slow


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def built(sample_dir, tmp_path_factory):
    """A bundle of the sample actor (true landmarks), its key sheet, and the demo avatar's A-database."""
    from facedisk.capture import Session, Status

    root = tmp_path_factory.mktemp("avatar")
    with np.load(sample_dir / "sample_actor_truth.npz", allow_pickle=False) as z:
        L = z["landmarks"].astype(np.float64)
    with Session.create(root / "s.h5", video=sample_dir / "sample_actor.mp4", scheme="ibug68") as s:
        s.set_landmarks(np.arange(len(L)), L, status=Status.MANUAL, source="truth")
    bundle = root / "b.h5"
    assert main(["build", str(root / "s.h5"), "--out", str(bundle), "--no-claim"]) == 0
    assert main(["keysheet", str(bundle), "--out", str(root / "keys")]) == 0
    assert main(["avatar", "sample", str(root / "keys"), "--truth", str(sample_dir / "sample_actor_truth.npz"),
                 "--out", str(root / "art")]) == 0
    with_avatar = root / "b_toon.h5"
    shutil.copy2(bundle, with_avatar)
    assert main(["avatar", "add", str(with_avatar), str(root / "art"), "--name", "toon", "--scheme", "toon43"]) == 0
    return {"root": root, "bundle": bundle, "with_avatar": with_avatar, "keys": root / "keys", "art": root / "art",
            "truth": sample_dir / "sample_actor_truth.npz"}


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- the key sheet
def test_key_sheet_manifest_and_files(built):
    from facedisk.capture import Session, read_pts
    from facedisk.model import load_bundle

    import cv2

    b = load_bundle(built["bundle"])
    m = json.loads((built["keys"] / "manifest.json").read_text())
    entries = m["entries"]
    assert len(entries) == len(b.disk.key_indices)
    kinds = [e["kind"] for e in entries]
    # neutral first, then every direction's extreme (round the disk), then the other key expressions
    assert kinds[0] == "key" and entries[0]["disk_xy"] == [0.0, 0.0]
    k = b.disk.n_directions
    assert kinds[1:k + 1] == ["direction"] * k and set(kinds[k + 1:]) == {"key"}
    assert sorted(e["direction"] for e in entries[1:k + 1]) == list(range(k))
    assert np.all(np.diff([e["angle_deg"] for e in entries[1:k + 1]]) > 0)
    assert len({e["id"] for e in entries}) == len(entries)
    frames = {(e["session"], e["frame"]) for e in entries}
    assert frames == {(s["session"], s["frame"]) for s in b.metadata["key_expressions"]}
    with Session.open(built["root"] / "s.h5") as s:
        L = np.asarray(s.landmarks)
        src = s.source()
        for e in entries[:4]:
            img = cv2.imread(str(built["keys"] / e["image"]))
            pts = read_pts(built["keys"] / e["landmarks"])
            # the .pts are the session's landmarks in the crop's pixels: the crop is the frame's window
            off = L[e["frame"]][0] - pts[0]
            np.testing.assert_allclose(pts + off, L[e["frame"]], atol=1e-6)
            frame = src.read(e["frame"])
            x0, y0 = (int(round(v)) for v in off)
            np.testing.assert_array_equal(frame[y0:y0 + img.shape[0], x0:x0 + img.shape[1]], img)
            assert (pts >= 0).all() and (pts[:, 0] < img.shape[1]).all() and (pts[:, 1] < img.shape[0]).all()
            assert cv2.imread(str(built["keys"] / e["synthesized"])).shape == (256, 256, 3)
        src.close()
    assert (built["keys"] / "contact_sheet.png").is_file() and (built["keys"] / "contact_sheet.pdf").is_file()


# --------------------------------------------------------------------------- the demo avatar
def test_sample_avatar_channels_move_their_parts():
    from facedisk.capture import SampleAvatar, get_scheme
    from facedisk.capture._sample_actor import EXPRESSIONS

    av = SampleAvatar()
    assert get_scheme("toon43").n_points == 43 < 68
    neutral_img, neutral = av.render(np.zeros(8))
    assert neutral_img.shape == (256, 256, 3) and neutral.shape == (43, 2)
    a = np.zeros(8)
    a[EXPRESSIONS.index("jaw_open")] = 1
    assert av.render(a)[1][8, 1] - neutral[8, 1] > 20  # the chin drops
    a[:] = 0
    a[EXPRESSIONS.index("blink")] = 1
    shut = av.render(a)[1]
    assert shut[25, 1] - shut[23, 1] < 0.1 * (neutral[25, 1] - neutral[23, 1])  # the lids meet
    a[:] = 0
    a[EXPRESSIONS.index("surprise")] = 1
    assert (av.render(a)[1][16:22, 1] < neutral[16:22, 1] - 5).all()  # brows up
    # flat colours: a cartoon has few distinct colours, far fewer than a photograph
    assert len(np.unique(neutral_img.reshape(-1, 3), axis=0)) < 2000


def _aligned(points, reference, weights=None):
    """``points`` (P, 2) moved by the least-squares similarity onto ``reference`` (weighted)."""
    from facedisk.model import apply_similarity, similarity_align

    return apply_similarity(similarity_align(points, reference, weights=weights), points)


def _channels(points, neutral, basis, stable):
    """Non-negative channel intensities of a shape: aligned to ``neutral`` on its ``stable`` points (those no
    channel moves much: a jaw drop would pull a whole-face alignment), then NNLS on the rig's ``basis``."""
    from scipy.optimize import nnls

    w = np.zeros(len(points))
    w[stable] = 1.0
    return nnls(basis.reshape(len(basis), -1).T, (_aligned(points, neutral, w) - neutral).ravel())[0]


def _rig_basis(rig, n_channels=8):
    """Each channel's displacement at full intensity ``(n_channels, P, 2)`` (blink's too: it is one lid move)."""
    basis = []
    for j in range(n_channels):
        a = np.zeros(n_channels)
        a[j] = 1.0
        basis.append(rig(a) - rig(np.zeros(n_channels)))
    return np.stack(basis)


#: Points the rigs hardly move: the crown and eye corners (toon43), the jaw's top, nose bridge and eye corners (ibug68).
TOON_STABLE = [0, 1, 2, 3, 13, 14, 15, 22, 24, 26, 28]
ACTOR_STABLE = [0, 16, 27, 28, 36, 39, 42, 45]


def test_avatar_rim_expressions_are_the_actors(built):
    """At each direction's rim, the avatar's dominant expression channel is the actor's (purity printed)."""
    from facedisk.capture import AvatarRig, SampleActor
    from facedisk.capture._sample_actor import EXPRESSIONS
    from facedisk.model import load_bundle

    b = load_bundle(built["with_avatar"])
    actor_rig, toon_rig = SampleActor().rig, AvatarRig()
    rims = b.disk.direction_xy
    actor_pts = b.face("actor").landmarks(rims, size=(256, 256))
    toon_pts = b.face("toon").landmarks(rims, size=(256, 256))
    ab, tb = _rig_basis(actor_rig), _rig_basis(toon_rig)
    rows = []
    for j in range(len(rims)):
        wa = _channels(actor_pts[j], actor_rig.neutral, ab, ACTOR_STABLE)
        wt = _channels(toon_pts[j], toon_rig.neutral, tb, TOON_STABLE)
        ca = int(np.argmax(wa))
        rows.append({"direction": j, "actor": EXPRESSIONS[ca], "toon": EXPRESSIONS[int(np.argmax(wt))],
                     "toon_on_actor_channel": round(float(wt[ca] / wt.max()), 3),
                     "actor_purity": round(float(wa.max() / wa.sum()), 3),
                     "toon_purity": round(float(wt.max() / wt.sum()), 3)})
    print(json.dumps(rows, indent=1))
    # the same channel: the toon's strongest, or within 10% of it (a mixture of two equal channels)
    assert min(r["toon_on_actor_channel"] for r in rows) >= 0.9, rows
    assert sum(r["actor"] == r["toon"] for r in rows) >= len(rows) - 2, rows
    # as pure as the actor's: mixture directions are mixtures on both faces
    assert all(r["toon_purity"] >= r["actor_purity"] - 0.1 for r in rows), rows
    assert min(r["toon_purity"] for r in rows) >= 0.35, rows


def test_cm1_reproduces_the_a_database(built):
    from facedisk.model import load_bundle
    from facedisk.model._report_avatar import reconstruction_rows

    b = load_bundle(built["with_avatar"])
    rows = reconstruction_rows(b.disk, b.avatars["toon"])
    print(json.dumps(rows, indent=1))
    anchors = [r for r in rows if r["kind"] == "direction" or (r["x"], r["y"]) == (0, 0)]
    assert len(anchors) == b.disk.n_directions + 1
    assert max(r["cm1_shape_error"] for r in anchors) <= 0.02  # neutral and the extremes: interpolated
    assert max(r["cm1_shape_error"] for r in rows) <= 0.12  # the others: approximated, as CM2 does the actor's


# --------------------------------------------------------------------------- storage and faces
def test_bundles_without_avatars_and_of_schema_1_still_load(built, tmp_path):
    import h5py

    from facedisk.model import load_bundle

    plain = load_bundle(built["bundle"])
    assert plain.avatars == {} and [f.name for f in plain.faces("both")] == ["actor"]
    old = tmp_path / "v1.h5"
    shutil.copy2(built["bundle"], old)
    with h5py.File(old, "r+") as f:
        f.attrs["schema_version"] = 1
        assert "avatars" not in f
    b = load_bundle(old)
    face = b.synthesize([0.5, 0.2], size=(64, 64))[0]
    np.testing.assert_array_equal(face, plain.synthesize([0.5, 0.2], size=(64, 64))[0])
    assert main(["synth", str(old), "--at", "0.5,0.2", "--out", str(tmp_path / "f.png")]) == 0
    # adding an avatar to the old file raises its schema; saving a bundle keeps its avatars
    with_avatar = load_bundle(built["with_avatar"])
    assert with_avatar.summary()["schema_version"] == 2
    again = with_avatar.save(tmp_path / "again.h5")
    b2 = load_bundle(again)
    np.testing.assert_allclose(b2.face("toon").params([0.3, -0.4]), with_avatar.face("toon").params([0.3, -0.4]))
    assert b2.avatars["toon"].ids == with_avatar.avatars["toon"].ids


def test_synth_both_faces_with_landmarks(built, tmp_path, capsys):
    import cv2

    from facedisk.capture import read_pts

    out = tmp_path / "both.png"
    assert main(["synth", str(built["with_avatar"]), "--at", "0.6,0.2", "--face", "both", "--out", str(out),
                 "--pts", str(tmp_path / "both.pts"), "--size", "128"]) == 0
    img = cv2.imread(str(out))
    assert img.shape == (128, 2 * 128 + 4, 3)
    actor, toon = read_pts(tmp_path / "both.actor.pts"), read_pts(tmp_path / "both.toon.pts")
    assert actor.shape == (68, 2) and toon.shape == (43, 2)
    assert actor[:, 0].max() < 128 and toon[:, 0].min() > 132  # each face's points in its own half
    # the toon's points lie on its drawing: a dark pupil between the eye corners, bright skin on the cheek
    eye = toon[[22, 24]].mean(0).round().astype(int)
    cheek = (0.5 * (toon[25] + toon[33])).round().astype(int)
    assert img[eye[1], eye[0]].mean() < 90 and img[cheek[1], cheek[0]].mean() > 120
    assert main(["synth", str(built["with_avatar"]), "--at", "0.6,0.2", "--face", "nobody",
                 "--out", str(out)]) == 2
    assert "has no face 'nobody' (it has: actor, toon)" in capsys.readouterr().err
    assert main(["inspect", str(built["with_avatar"])]) == 0  # the text lists the bundle's avatars
    assert "avatar toon: scheme toon43 (43 points)" in capsys.readouterr().out
    # the avatar's page, for an avatar added without --report
    assert main(["avatar", "report", str(built["with_avatar"]), "--name", "toon", "--out", str(tmp_path / "rep")]) == 0
    page = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert len(page["reconstruction"]) == 27 and (tmp_path / "rep" / "figure6.png").is_file()
    clip = tmp_path / "clip.gif"
    assert main(["animate", str(built["with_avatar"]), "--path", "0,0:0.9,0", "--face", "toon",
                 "--frames-per-segment", "4", "--out", str(clip)]) == 0 and clip.stat().st_size > 0


# --------------------------------------------------------------------------- a bad A-database
def test_a_bad_a_database_is_refused_whole(built, tmp_path, capsys):
    import cv2

    art = tmp_path / "art"
    shutil.copytree(built["art"], art)
    ids = sorted(p.stem for p in art.glob("*.png"))
    (art / f"{ids[0]}.png").unlink()  # missing
    shutil.copy2(art / f"{ids[1]}.png", art / "extra_99.png")  # extra
    (art / f"{ids[2]}.png").write_bytes(b"not an image")  # unreadable
    pts = (art / f"{ids[3]}.pts").read_text().splitlines()
    (art / f"{ids[3]}.pts").write_text("\n".join(pts[:3] + pts[4:]).replace("n_points: 43", "n_points: 42"))
    bundle = tmp_path / "b.h5"
    shutil.copy2(built["bundle"], bundle)
    before = _sha(bundle)
    assert main(["avatar", "add", str(bundle), str(art), "--name", "bad", "--scheme", "toon43"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Nothing was written" in err
    for what in (f"missing images: {ids[0]}", "extra images (not in the key sheet): extra_99",
                 f"unreadable images: {ids[2]}.png", f"wrong point count (the scheme has 43): {ids[3]} has 42"):
        assert what in err, err
    assert _sha(bundle) == before
    # the actor's scheme by default: the toon's 43 points are the wrong count for iBUG-68
    shutil.rmtree(art)
    shutil.copytree(built["art"], art)
    assert main(["avatar", "add", str(bundle), str(art), "--name", "bad"]) == 2
    assert "wrong point count (the scheme has 68)" in capsys.readouterr().err
    assert main(["avatar", "add", str(bundle), str(art), "--name", "actor", "--scheme", "toon43"]) == 2
    assert "--name" in capsys.readouterr().err
    assert _sha(bundle) == before
    cv2.imwrite(str(art / "x.png"), np.zeros((4, 4, 3), np.uint8))


def test_key_sheet_and_sample_refuse_the_wrong_inputs_in_one_line(built, sample_dir, tmp_path, capsys):
    """A session that is not the bundle's (too few frames) and an .npy where the truth .npz goes: one line each,
    and no key-sheet folder is made."""
    from _video_helpers import make_video

    make_video(tmp_path / "short.mp4", n=100)
    assert main(["import", str(tmp_path / "short.mp4"), str(tmp_path / "short.h5")]) == 0
    capsys.readouterr()
    assert main(["keysheet", str(built["bundle"]), "--out", str(tmp_path / "ks"), "--session",
                 str(tmp_path / "short.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "short.h5: has 100 frames, but the bundle's key expressions of session 0 include frame" in err[-1]
    assert not (tmp_path / "ks").exists()
    np.save(tmp_path / "act.npy", np.zeros((3000, 8)))
    assert main(["avatar", "sample", str(built["keys"]), "--truth", str(tmp_path / "act.npy"),
                 "--out", str(tmp_path / "art")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "act.npy: is one array (.npy); --truth expects an .npz" in err


# --------------------------------------------------------------------------- a stand-in avatar of known effect
def _known_warp(img, pts):
    """A fixed non-similarity transform of a key-sheet image and its points: stretch x, squash y, shear."""
    import cv2

    h, w = img.shape[:2]
    c = np.array([w / 2, h / 2])
    M = np.array([[1.25, 0.12], [0.0, 0.85]])
    out_w, out_h = int(w * 1.5), int(h * 1.1)
    t = np.array([out_w / 2, out_h / 2]) - M @ c
    A = np.hstack([M, t[:, None]])
    return cv2.warpAffine(img, A, (out_w, out_h), borderMode=cv2.BORDER_REFLECT), pts @ M.T + t, M


def test_stand_in_avatar_follows_the_known_transform(built, tmp_path):
    """An avatar made from the key sheet by a known warp (same scheme) makes the warped actor's expressions."""
    import cv2

    from facedisk.capture import read_pts, write_pts
    from facedisk.model import load_bundle

    art = tmp_path / "warped"
    art.mkdir()
    entries = json.loads((built["keys"] / "manifest.json").read_text())["entries"]
    for e in entries:
        img, pts, M = _known_warp(cv2.imread(str(built["keys"] / e["image"])), read_pts(built["keys"] / e["landmarks"]))
        cv2.imwrite(str(art / f"{e['id']}.png"), img)
        write_pts(art / f"{e['id']}.pts", pts)
    bundle = tmp_path / "b.h5"
    shutil.copy2(built["bundle"], bundle)
    assert main(["avatar", "add", str(bundle), str(art), "--name", "warped"]) == 0
    b = load_bundle(bundle)
    r, t = np.meshgrid(np.linspace(0.15, 1, 6), np.linspace(0, 2 * np.pi, 24, endpoint=False))
    xy = np.column_stack([(r * np.cos(t)).ravel(), (r * np.sin(t)).ravel()])
    actor = b.face("actor").landmarks(np.vstack([[0, 0], xy]), size=(256, 256))
    avatar = b.face("warped").landmarks(np.vstack([[0, 0], xy]), size=(256, 256))
    predicted = actor @ M.T  # what the warp predicts, up to a similarity
    iod = np.linalg.norm(predicted[0, 36:42].mean(0) - predicted[0, 42:48].mean(0))

    err = [np.sqrt(((_aligned(a, p) - p) ** 2).sum(1)).mean() / iod for a, p in zip(avatar, predicted)]
    d_avatar = np.stack([_aligned(a, predicted[0]) for a in avatar[1:]]) - _aligned(avatar[0], predicted[0])
    d_pred = predicted[1:] - predicted[0]
    corr = float(np.corrcoef(d_avatar.ravel(), d_pred.ravel())[0, 1])
    print(f"stand-in avatar: shape error mean {np.mean(err):.4f}, max {np.max(err):.4f} of the eye distance; "
          f"displacement correlation {corr:.3f}")
    assert np.max(err) <= 0.05
    assert corr >= 0.8


# --------------------------------------------------------------------------- both faces in the disk window
def test_faces_image_is_every_face_side_by_side(built):
    from facedisk.annotate._disk_logic import faces_image
    from facedisk.model import load_bundle

    b = load_bundle(built["with_avatar"])
    faces = b.faces("both")
    assert [f.name for f in faces] == ["actor", "toon"]
    img = faces_image(faces, (0.6, 0.2), size=(96, 96))
    assert img.shape == (96, 2 * 96 + 4, 3)
    np.testing.assert_array_equal(img[:, :96], faces[0].synthesize([0.6, 0.2], size=(96, 96))[0][..., ::-1])
    np.testing.assert_array_equal(img[:, 100:], faces[1].synthesize([0.6, 0.2], size=(96, 96))[0][..., ::-1])


@pytest.mark.gui
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_disk_window_drives_both_faces(qt_display, built, tmp_path):
    from facedisk.annotate import open_disk

    viewer, widget = open_disk(built["with_avatar"], show=False)
    try:
        face = viewer.layers["face"]
        assert face.data.shape == (256, 2 * 256 + 4, 3)
        before = np.array(face.data)
        rim = widget.bundle.disk.direction_xy[0]
        widget.set_point(rim)
        after = np.array(face.data)
        # both halves follow the point: the actor's and the avatar's
        assert np.abs(after[:, :256].astype(int) - before[:, :256]).mean() > 1
        assert np.abs(after[:, 260:].astype(int) - before[:, 260:]).mean() > 1
        widget.add_waypoint((0, 0))
        widget.add_waypoint(rim)
        clip = widget.export(tmp_path / "both.gif", size=(64, 64))
        assert clip.stat().st_size > 0
    finally:
        widget.stop()
        viewer.close()


def test_a_database_annotated_as_an_image_folder(built, tmp_path):
    """`facedisk annotate DIR` keeps an image folder's landmarks in DIR/session.h5; avatar add reads them."""
    from facedisk.capture import Session, Status, read_pts
    from facedisk.cli._annotate import folder_session
    from facedisk.model import load_bundle

    art = tmp_path / "drawn"
    art.mkdir()
    for png in built["art"].glob("*.png"):
        shutil.copy2(png, art / png.name)
    truth_pts = {p.stem: read_pts(p) for p in built["art"].glob("*.pts")}
    session = folder_session(art, "toon43")
    with Session.open(session, "r+") as s:  # what the napari workstation's edits write
        stems = {int(p.stem.rsplit("_", 1)[1]): p.stem for p in art.glob("*.png")}
        for k, number in enumerate(s.frame_numbers):
            s.set_landmarks([k], truth_pts[stems[int(number)]][None], status=Status.MANUAL, source="test")
    bundle = tmp_path / "b.h5"
    shutil.copy2(built["bundle"], bundle)
    assert main(["avatar", "add", str(bundle), str(art), "--name", "drawn"]) == 0  # the session's scheme
    a = load_bundle(bundle).avatars["drawn"]
    assert a.scheme["name"] == "toon43" and a.metadata["landmarks_from"] == ["session"]
    for i, L in zip(a.ids, a.sample_landmarks):
        np.testing.assert_allclose(L, truth_pts[i], atol=1e-4)
    with pytest.raises(ValueError, match="not ibug68"):
        folder_session(art, "ibug68")

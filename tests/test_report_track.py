"""The tracking report (``facedisk track --report``, ``facedisk report-track``) on a short sample-actor clip."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from _video_helpers import write_sample_clip
from facedisk.cli import main
from facedisk.capture import Session, Status, get_scheme
from facedisk.annotate._report_track import interocular_distance, nme, ocular_points

N_FRAMES = 430  # holds the bootstrap frames 0, 91, 188, 251, 370, 425
PNGS = ("status_counts", "confidence_timeline", "confidence_histogram", "motion", "iterations", "thumbnails")


def _short_session(sample_dir, d, name="s.h5", *, n_frames=N_FRAMES):
    """The first frames of the sample actor (MJPG) and a session with their bootstrap annotations."""
    video = d / "clip.avi"
    if not video.exists():
        write_sample_clip(sample_dir, video, d / "pts", n_frames)
    s = d / name
    assert main(["import", str(video), str(s)]) == 0
    assert main(["landmarks", "import", str(s), "--pts", str(d / "pts")]) == 0
    return s


@pytest.fixture(scope="module")
def tracked(sample_dir, tmp_path_factory):
    """A tracked short session, its report written by ``track --report``, and the truth of its frames."""
    d = tmp_path_factory.mktemp("report_track")
    s = _short_session(sample_dir, d)
    assert main(["track", str(s), "--report", str(d / "report")]) == 0
    truth = np.load(sample_dir / "sample_actor_truth.npz", allow_pickle=False)["landmarks"][:N_FRAMES]
    np.savez(d / "truth.npz", landmarks=truth)
    return d, s, truth


def _figures(directory):
    rep = json.loads((directory / "report.json").read_text())
    return rep, rep["figures"]


def test_track_writes_the_report(tracked, capsys):
    d, s, _ = tracked
    rep_dir = d / "report"
    assert (rep_dir / "index.html").is_file()
    for name in PNGS:
        assert (rep_dir / f"{name}.png").stat().st_size > 2000, name
    assert not (rep_dir / "nme.png").exists()  # no truth given
    rep, fig = _figures(rep_dir)
    html = (rep_dir / "index.html").read_text()
    assert all(f"{name}.png" in html for name in PNGS)
    with Session.open(s) as ses:
        counts = {st.name: int((ses.status == st).sum()) for st in Status}
        review = ses.review_frames.tolist()
        conf = ses.confidence
        it = ses.iterations[-1]
    assert rep["status_counts"] == counts == fig["status_counts"]["data"]["counts"]
    assert counts["MANUAL"] == 6 and counts["TRACKED"] + counts["REJECTED"] == N_FRAMES - 6
    assert rep["tables"]["status"]["rows"][1][:2] == ["MANUAL", 6]
    tl = fig["confidence_timeline"]["data"]
    assert tl["manual"] == [0, 91, 188, 251, 370, 425] and tl["review"] == review and len(review) == 20
    assert len(tl["confidence"]) == N_FRAMES
    np.testing.assert_allclose(np.array(tl["confidence"], float), conf, rtol=1e-6)
    hist = fig["confidence_histogram"]["data"]
    assert sum(hist["tracked"]) == counts["TRACKED"] and sum(hist["rejected"]) == counts["REJECTED"]
    # motion: the listed jumps are the largest, at least 5 frames apart
    mo = fig["motion"]["data"]
    m = np.array([np.nan if v is None else v for v in mo["mean"]])
    assert mo["mean"][0] is None and np.isfinite(m[1:]).all() and len(mo["largest"]) == 10
    assert m[mo["largest"][0]] == pytest.approx(np.nanmax(m))
    assert min(np.diff(sorted(mo["largest"]))) >= 5
    last = rep["last_iteration"]
    assert last["annotated_frames"] == it["annotated_frames"] and last["n_tracked"] == it["n_tracked"]
    assert fig["iterations"]["data"]["frames_per_second"] == [it["frames_per_second"]]
    th = fig["thumbnails"]["data"]
    assert len(th["frames"]) == 12 and set(review) & set(th["frames"])
    lowest = int(np.nanargmin(np.where(np.isin(np.arange(N_FRAMES), tl["manual"]), np.nan, conf)))
    assert lowest in th["frames"]


def test_report_track_with_truth(tracked, capsys):
    d, s, truth = tracked
    out = d / "report_truth"
    assert main(["report-track", str(s), "--out", str(out), "--truth", str(d / "truth.npz")]) == 0
    assert "index.html" in capsys.readouterr().out
    assert (out / "nme.png").stat().st_size > 2000
    rep, fig = _figures(out)
    e = np.array([np.nan if v is None else v for v in fig["nme"]["data"]["nme"]])
    status = np.array(fig["confidence_timeline"]["data"]["status"])
    manual = status == Status.MANUAL
    assert_array_equal(e[manual], 0.0)  # the imported truth, exactly
    tracked_e = e[status == Status.TRACKED]
    assert tracked_e.mean() < 2.0 and np.median(tracked_e) < 2.0
    per = rep["nme"]["per_status"]
    assert per["MANUAL"] == {"n": 6, "mean": 0.0, "median": 0.0, "p90": 0.0, "max": 0.0}
    assert per["TRACKED"]["mean"] == pytest.approx(tracked_e.mean())
    assert rep["nme"]["normaliser"] == "eye centres"
    sp = rep["nme"]["spearman"]
    assert sp["n"] == int((status == Status.TRACKED).sum()) and sp["rho"] < -0.3  # confident = accurate
    # the same errors computed here (iBUG eye centres 36-41 / 42-47)
    with Session.open(s) as ses:
        L = ses.landmarks.astype(float)
    truth = truth.astype(float)
    iod = np.linalg.norm(truth[:, 36:42].mean(1) - truth[:, 42:48].mean(1), axis=1)
    np.testing.assert_allclose(e, 100 * np.linalg.norm(L - truth, axis=2).mean(1) / iod, rtol=1e-9)


def test_planted_corruption_shows_in_the_report(tracked, capsys):
    d, s, truth = tracked
    s2 = d / "corrupt.h5"
    shutil.copy(s, s2)
    bad, rejected, corrected = [60, 150, 300], 200, 320
    with Session.open(s2, mode="r+") as ses:
        L = ses.landmarks.astype(np.float32)
        ses.set_landmarks(bad, L[bad] + np.float32(6.0), status=Status.TRACKED, source="test",
                          confidence=np.full(3, 0.99, np.float32))
        ses.set_status(rejected, Status.REJECTED, source="test")
        ses.set_landmarks([corrected], truth[[corrected]], status=Status.CORRECTED, source="user:test")
    out = d / "report_corrupt"
    assert main(["report-track", str(s2), "--out", str(out), "--truth", str(d / "truth.npz")]) == 0
    _, fig0 = _figures(d / "report_truth")
    rep, fig = _figures(out)
    e0 = np.array(fig0["nme"]["data"]["nme"], float)
    e = np.array(fig["nme"]["data"]["nme"], float)
    assert (e[bad] > e0[bad] + 5.0).all()  # 6 px on an inter-ocular distance of ~70 px: ~8.5%
    assert set(bad) <= set(rep["nme"]["worst"][:3])
    others = np.setdiff1d(np.arange(N_FRAMES), bad + [corrected])
    assert_array_equal(e[others], e0[others])
    assert e[corrected] == 0.0 and e0[corrected] > 0.5
    assert rep["status_counts"]["CORRECTED"] == 1 and rep["status_counts"]["REJECTED"] >= 1
    tl = fig["confidence_timeline"]["data"]
    assert tl["corrected"] == [corrected] and rejected in tl["rejected"]
    # the corrupted frames jump: the motion figure sees them
    jumps = fig["motion"]["data"]["largest"]
    assert all(k in jumps or k + 1 in jumps for k in bad)


def test_report_of_an_untracked_session_and_bad_truth(sample_dir, tmp_path, capsys):
    s = _short_session(sample_dir, tmp_path)
    out = tmp_path / "rep"
    assert main(["report-track", str(s), "--out", str(out)]) == 0
    rep, fig = _figures(out)
    assert rep["last_iteration"] is None and rep["thumbnails"] == [] and "iterations" not in fig
    assert rep["status_counts"]["MANUAL"] == 6 and rep["status_counts"]["NONE"] == N_FRAMES - 6
    np.save(tmp_path / "short.npy", np.zeros((10, 68, 2), np.float32))
    assert main(["report-track", str(s), "--out", str(out), "--truth", str(tmp_path / "short.npy")]) == 2
    err = capsys.readouterr().err
    assert "short.npy: expected landmarks of the session's shape (430, 68, 2)" in err
    assert main(["report-track", str(s), "--out", str(out), "--truth", str(tmp_path / "none.npz")]) == 2
    assert "none.npz: no such ground-truth file" in capsys.readouterr().err
    # a page of thumbnails at most (100000 used to draw a figure hundreds of metres tall, for minutes)
    assert main(["report-track", str(s), "--out", str(tmp_path / "big"), "--thumbnails", "121"]) == 2
    assert "--thumbnails: expected at most 120 frames, got 121" in capsys.readouterr().err
    assert not (tmp_path / "big").exists()
    # tracked frames but the video gone: the report is written, without thumbnails, and says why
    with Session.open(s, mode="r+") as ses:
        ses.set_landmarks([5, 50], ses.landmarks[[0, 0]], status=Status.TRACKED, source="test",
                          confidence=np.array([0.5, 0.6], np.float32))
    (tmp_path / "clip.avi").unlink()
    assert main(["report-track", str(s), "--out", str(out)]) == 0
    rep, fig = _figures(out)
    assert rep["thumbnails"] == [5, 50] and "thumbnails" not in fig
    assert "No thumbnails" in (out / "index.html").read_text() and "video is missing" in (out / "index.html").read_text()
    err = capsys.readouterr().err  # and the person is told, not only the page
    assert "facedisk report-track: note: the report has no thumbnails:" in err and "clip.avi" in err


def test_track_checks_every_session_and_the_report_folder_first(sample_dir, tmp_path, capsys):
    s = _short_session(sample_dir, tmp_path, n_frames=200)
    saved = s.read_bytes()
    (tmp_path / "notes.txt").write_text("a file")
    for argv, words in [(["track", str(s), "--report", str(tmp_path / "notes.txt")], "expected a folder, got the file"),
                        (["report-track", str(s), "--out", str(s)], "expected a folder, got the file"),
                        (["track", str(s), str(tmp_path / "missing.h5")], "missing.h5: no such session file")]:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert words in err and len(err.splitlines()) == 1 and err.count("missing.h5") <= 1, err
        assert s.read_bytes() == saved  # nothing tracked before the refusal


def test_track_several_sessions_one_report_folder_each(sample_dir, tmp_path, capsys):
    a = _short_session(sample_dir, tmp_path, "a.h5", n_frames=200)  # annotated: 0, 91, 188
    b = _short_session(sample_dir, tmp_path, "b.h5", n_frames=200)
    assert main(["track", str(a), str(b), "--report", str(tmp_path / "reports")]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 sessions tracked" in out
    for name in ("a", "b"):
        rep, _ = _figures(tmp_path / "reports" / name)
        assert rep["session"].endswith(f"{name}.h5") and rep["last_iteration"]["n_annotated"] == 3


def test_normaliser_per_scheme():
    assert ocular_points("ibug68") == (tuple(range(36, 42)), tuple(range(42, 48)), "eye centres")
    assert ocular_points("fgnet68") == ((31,), (36,), "pupils")
    assert ocular_points("imm58")[2] == "eye centres"
    from facedisk.capture import LandmarkScheme

    assert ocular_points(LandmarkScheme(name="x", point_names=("a", "b", "c"))) is None
    pts = np.zeros((2, 68, 2))
    pts[:, 31], pts[:, 36] = [10, 0], [40, 0]
    d, label = interocular_distance(pts, get_scheme("fgnet68"))
    assert_array_equal(d, [30.0, 30.0]) and label == "pupils"
    d, label = interocular_distance(np.array([[[0, 0], [3, 4], [1, 1]]]), LandmarkScheme(name="x", point_names="abc"))
    assert_array_equal(d, [5.0]) and label == "bounding-box diagonal"
    e, _ = nme(pts + [3.0, 0.0], pts, "fgnet68")
    assert_array_equal(e, [10.0, 10.0])
    with pytest.raises(ValueError, match="truth: expected the landmarks' shape"):
        nme(pts, pts[:1], "fgnet68")


def test_thumbnail_titles_fit_their_thumbnail():
    """A long review reason wraps to the thumbnail's width instead of running into its neighbours."""
    from facedisk.annotate._report_track import _TITLE_WIDTH, _thumbnail_title

    title = _thumbnail_title(2081, "TRACKED", 0.96, 0.46, "tracker: low-confidence run 2073-2110 (38 frames)")
    lines = title.split("\n")
    assert lines[0] == "2081: tracked 0.96, NME 0.46%"
    assert len(lines) == 3 and all(len(line) <= _TITLE_WIDTH for line in lines)
    assert " ".join(lines[1:]) == "review: low-confidence run 2073-2110 (38 frames)"
    assert _thumbnail_title(5, "TRACKED", float("nan"), None, "").split("\n") == ["5: tracked", "lowest confidence"]

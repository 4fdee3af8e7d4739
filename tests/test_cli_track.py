"""The stable command chain: import, landmarks import --pts, track, landmarks export --npy; suggest."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.cli import main

from _track_data import half_res, nme


def _write_pts(path, pts):
    body = "".join(f"{x:.4f} {y:.4f}\n" for x, y in pts)  # as-is (the import's default origin 0)
    path.write_text(f"version: 1\nn_points: {len(pts)}\n{{\n{body}}}\n")


@pytest.mark.slow
def test_cli_chain(tmp_path, shared_data, capsys):
    idx = list(range(400, 430))
    frames, truth = half_res(shared_data, idx)
    video = tmp_path / "clip.avi"
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, (frames.shape[2], frames.shape[1]))
    for im in frames:
        wr.write(im)
    wr.release()
    pts = tmp_path / "pts"
    pts.mkdir()
    manual = [0, 6, 12, 18, 24, 29]
    for k in manual:
        _write_pts(pts / f"frame_{k:05d}.pts", truth[k])
    s = str(tmp_path / "s.h5")
    assert main(["import", str(video), s, "--scheme", "fgnet68"]) == 0
    assert main(["landmarks", "import", s, "--pts", str(pts)]) == 0
    capsys.readouterr()
    assert main(["track", s]) == 0
    out = capsys.readouterr().out
    assert "frames/s" in out and f"tracked {len(idx) - len(manual)} frames" in out
    assert "warning" not in out  # the annotated frames agree with each other
    npy = tmp_path / "out.npy"
    assert main(["landmarks", "export", s, "--npy", str(npy)]) == 0
    got = np.load(npy, allow_pickle=False)
    assert got.shape == (len(idx), 68, 2) and got.dtype == np.float32
    assert_allclose(got[manual], truth[manual], atol=1e-3)  # manual frames as imported
    others = [k for k in range(len(idx)) if k not in manual]
    e = nme(got[others], truth[others])
    assert e.mean() < 2.0 and e.max() < 5.0, e
    # a second iteration, with two worker processes
    assert main(["track", s, "--workers", "2"]) == 0
    assert main(["landmarks", "export", s, "--npy", str(npy)]) == 2  # a file of the first: not replaced unasked
    assert "out.npy: exists (pass --force to replace it)" in capsys.readouterr().err
    assert main(["landmarks", "export", s, "--npy", str(npy), "--force"]) == 0
    got2 = np.load(npy, allow_pickle=False)
    assert_allclose(got2[manual], truth[manual], atol=1e-3)
    assert nme(got2[others], truth[others]).mean() < 2.0
    from facedisk.capture import Session

    with Session.open(s) as ses:
        assert len(ses.iterations) == 2 and ses.iterations[1]["workers"] == 2
    capsys.readouterr()
    assert main(["suggest", s, "--n", "4"]) == 0
    picked = [int(v) for v in capsys.readouterr().out.split()]
    assert len(picked) == 4 and not set(picked) & set(manual)
    assert main(["track", s, "--workers", "0"]) == 2
    # several sessions, one Dask task each
    s2 = str(tmp_path / "s2.h5")
    assert main(["import", str(video), s2, "--scheme", "fgnet68"]) == 0
    assert main(["landmarks", "import", s2, "--pts", str(pts)]) == 0
    capsys.readouterr()
    assert main(["track", s, s2, "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 sessions tracked" in out and "s2.h5: tracked" in out
    with Session.open(s2) as ses:
        assert len(ses.iterations) == 1
        e2 = nme(ses.landmarks[others], truth[others])
    assert e2.mean() < 2.0

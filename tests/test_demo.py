"""The README's main job, ``facedisk demo``, end to end on a shortened copy of the sample actor."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from facedisk.cli import main

N_FRAMES = 640  # holds 7 of the 20 bootstrap frames


@pytest.fixture(scope="module")
def short_sample(sample_dir, tmp_path_factory):
    import cv2

    out = tmp_path_factory.mktemp("sample")
    cap = cv2.VideoCapture(str(sample_dir / "sample_actor.mp4"))
    writer = None
    for _ in range(N_FRAMES):
        ok, frame = cap.read()
        assert ok
        if writer is None:
            h, w = frame.shape[:2]
            writer = cv2.VideoWriter(str(out / "sample_actor.mp4"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
        writer.write(frame)
    writer.release()
    cap.release()
    with np.load(sample_dir / "sample_actor_truth.npz") as z:
        truth = {k: z[k] for k in z.files}
    for k in ("landmarks", "activations", "pose"):
        truth[k] = truth[k][:N_FRAMES]
    np.savez(out / "sample_actor_truth.npz", **truth)
    (out / "bootstrap").mkdir()
    for pts in sorted((sample_dir / "bootstrap").glob("frame_*.pts")):
        if int(pts.stem.split("_")[1]) < N_FRAMES:
            shutil.copy(pts, out / "bootstrap" / pts.name)
    return out


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(short_sample, tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--sample", str(short_sample)]) == 0
    for name in ("session.h5", "tracked.npy", "bundle.h5", "face.png", "clip.mp4",
                 "report/index.html", "report/appearance/index.html", "report/tracking/index.html"):
        assert (out / name).is_file(), name
    # tracking scored against the exact truth: every frame has landmarks, and they are close to it
    tracked = np.load(out / "tracked.npy")
    assert tracked.shape == (N_FRAMES, 68, 2) and np.isfinite(tracked).all()
    nme = json.loads((out / "report" / "tracking" / "report.json").read_text())["nme"]["per_status"]
    assert nme["MANUAL"]["max"] == 0.0
    assert nme["TRACKED"]["mean"] < 1.5  # percent of the inter-ocular distance
    # the bundle holds a disk with at least three directions and a proven-optimal tour
    summary = json.loads((out / "report" / "report.json").read_text())["report"]["summary"]
    assert summary["n_directions"] >= 3 and summary["tour_proven_optimal"]
    # a second run refuses to replace the session unless forced
    assert main(["demo", "--out", str(out), "--sample", str(short_sample)]) == 2
    assert "exists: pass --force" in capsys.readouterr().err

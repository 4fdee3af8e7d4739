"""The README's main job, ``facedisk demo``, end to end on a shortened copy of the sample actor."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facedisk.cli import main

from conftest import SHORT_SAMPLE_FRAMES as N_FRAMES


@pytest.mark.slow
def test_demo_runs_the_whole_pipeline(short_sample, tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--sample", str(short_sample)]) == 0
    for name in ("session.h5", "tracked.npy", "bundle.h5", "face.png", "clip.mp4",
                 "report/index.html", "report/appearance/index.html", "report/tracking/index.html",
                 "keysheet/manifest.json", "keysheet/contact_sheet.png", "faces.png", "report/avatar_toon/index.html"):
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
    # the demo avatar was drawn for every key expression and added to the bundle (CM1)
    from facedisk.model import load_bundle

    toon = load_bundle(out / "bundle.h5").avatars["toon"]
    assert toon.scheme["name"] == "toon43" and len(toon.ids) == summary["n_key_expressions"]
    # a second run refuses to replace the session unless forced
    assert main(["demo", "--out", str(out), "--sample", str(short_sample)]) == 2
    assert "exists: pass --force" in capsys.readouterr().err
    # --force replaces a session, never a bundle that has the session's name
    (out / "session.h5").unlink()
    (out / "bundle.h5").rename(out / "session.h5")
    assert main(["demo", "--out", str(out), "--sample", str(short_sample), "--force"]) == 2
    assert "session.h5: is a facedisk bundle, not a session" in capsys.readouterr().err
    assert load_bundle(out / "session.h5").avatars["toon"].ids == toon.ids

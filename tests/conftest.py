"""Shared fixtures. Data in ../shared/data is optional: tests that need it skip."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FACEDISK_SHARED_DATA", ROOT.parent / "shared" / "data"))
SAMPLE_DIR = ROOT / "sample_videos"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (real faces); skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real face data not found at {SHARED_DATA} (set FACEDISK_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    """The shipped sample actor folder; skips when the sample has not been generated."""
    if not (SAMPLE_DIR / "sample_actor.mp4").is_file():
        pytest.skip(f"sample actor not found in {SAMPLE_DIR}")
    return SAMPLE_DIR


SHORT_SAMPLE_FRAMES = 640  # holds 7 of the 20 bootstrap frames


@pytest.fixture(scope="session")
def short_sample(sample_dir, tmp_path_factory):
    """A copy of the sample actor's first frames (video, truth, the bootstrap .pts among them)."""
    from _video_helpers import write_sample_clip

    out = tmp_path_factory.mktemp("sample")
    write_sample_clip(sample_dir, out / "sample_actor.mp4", out / "bootstrap", SHORT_SAMPLE_FRAMES)
    with np.load(sample_dir / "sample_actor_truth.npz") as z:
        truth = {k: z[k] for k in z.files}
    for k in ("landmarks", "activations", "pose"):
        truth[k] = truth[k][:SHORT_SAMPLE_FRAMES]
    np.savez(out / "sample_actor_truth.npz", **truth)
    return out


@pytest.fixture(scope="session")
def drawn_bundle(tmp_path_factory) -> Path:
    """A small bundle built from the drawn-face session of test_cli_build (a few seconds)."""
    from test_cli_build import make_session

    from facedisk.cli import main

    d = tmp_path_factory.mktemp("drawn_bundle")
    session, _ = make_session(d, n=160)
    out = d / "bundle.h5"
    assert main(["build", str(session), "--out", str(out), "--size", "48", "--no-claim",
                 "--neutral-frame", "3"]) == 0
    return out


_PROBE = "from qtpy.QtWidgets import QApplication; app = QApplication([]); print('ok')"


@pytest.fixture(scope="module")
def qt_display():
    """Skip unless napari imports and a Qt application can start on this display."""
    pytest.importorskip("napari", reason="napari is not installed (pip install 'facedisk[gui]')")
    pytest.importorskip("qtpy", reason="qtpy is not installed (pip install 'facedisk[gui]')")
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and os.environ.get(
        "QT_QPA_PLATFORM", ""
    ) not in ("offscreen",):
        pytest.skip("no display: install Xvfb (pytest-xvfb then starts one) or set DISPLAY")
    # A Qt platform plugin that cannot load aborts the process: probe in a subprocess first.
    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=60)
    if r.returncode != 0 or "ok" not in r.stdout:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["(no output)"]
        pytest.skip(f"Qt cannot start on this display (missing xcb libraries?): {tail[0]}")

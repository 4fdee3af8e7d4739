"""Recording a live source (a fake camera object) into a session: writer, drops, stops."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.capture import Session
from facedisk.capture._record import open_writer, record_device, record_session

ROOT = Path(__file__).resolve().parents[1]


class FakeCamera:
    """Frames with a planted timestamp sequence (gaps = drops) and known pixels."""

    name = "fake0"

    def __init__(self, times, size=(64, 48), fps=30.0):
        self.times = list(times)
        self.size = size
        self.fps = fps
        self.asked = {"fourcc": "MJPG", "width": 640, "height": 480, "fps": 30}
        self.granted = {"fourcc": "YUYV", "width": size[0], "height": size[1], "fps": fps}
        self.k = 0

    def image(self, k):
        w, h = self.size
        img = np.zeros((h, w, 3), np.uint8)
        img[..., 0] = k % 256
        img[..., 1] = (k * 3) % 256
        img[: h // 2, : w // 2, 2] = 200
        return img

    def read_next(self):
        if self.k >= len(self.times):
            return None
        k = self.k
        self.k += 1
        return self.times[k], 1000.0 + self.times[k], self.image(k)


@pytest.mark.parametrize("codec,suffix", [("auto", ".mkv"), ("mjpg", ".avi")])
def test_record_fake_camera(tmp_path, codec, suffix):
    period = 1 / 30
    keep = np.ones(110, bool)
    keep[[30, 31, 77]] = False  # 3 planted drops
    times = 5000.0 + np.flatnonzero(keep) * period
    cam = FakeCamera(times)
    info = record_session(cam, tmp_path / "rec.h5", codec=codec)
    assert info["video"] == tmp_path / f"rec{suffix}"
    assert info["n_frames"] == 107 and info["dropped"] == 3 and info["stopped_by"] == "end"
    with Session.open(tmp_path / "rec.h5") as s:
        assert s.n_frames == 107
        assert_allclose(s.timestamps, times - times[0], atol=1e-9)
        assert_allclose(s.monotonic, 1000.0 + times, atol=1e-9)
        assert_allclose(s.fps, 30.0)
        rec = s.metadata["recording"]
        assert rec["asked"]["fourcc"] == "MJPG" and rec["granted"]["fourcc"] == "YUYV"
        assert rec["dropped"] == 3 and rec["drops_after_frames"] == [29, 74]
        assert rec["drops_count"] == [2, 1]
        with s.source() as src:
            for k in (0, 50, 106):
                img = src.read(k)
                if codec == "auto":  # FFV1 is lossless
                    assert_array_equal(img, cam.image(k))
                else:
                    assert np.abs(img.astype(int) - cam.image(k)).mean() < 4


def test_record_stops_after_max_frames_and_measures_a_wrong_rate(tmp_path):
    times = np.arange(200) / 15.0  # the driver "granted" 30 fps but delivers 15
    info = record_session(FakeCamera(times), tmp_path / "r.h5", max_frames=60)
    assert info["n_frames"] == 60 and info["stopped_by"] == "frames"
    assert info["dropped"] == 0
    assert_allclose(info["period"], 1 / 15)
    with Session.open(tmp_path / "r.h5") as s:
        assert "disagrees" in s.metadata["recording"]["note"]
        assert_allclose(s.fps, 15.0)


def test_record_errors(tmp_path):
    with pytest.raises(OSError, match="no frames captured"):
        record_session(FakeCamera([]), tmp_path / "e.h5")
    assert not list(tmp_path.iterdir())
    (tmp_path / "x.h5").write_bytes(b"")
    with pytest.raises(FileExistsError, match="x.h5: the session file exists"):
        record_session(FakeCamera([0.0]), tmp_path / "x.h5")
    import h5py

    with h5py.File(tmp_path / "b.h5", "w") as f:  # a bundle is never recorded over, --force or not
        f.attrs["format"] = "facedisk-bundle"
    before = (tmp_path / "b.h5").read_bytes()
    for rec in (lambda: record_session(FakeCamera([0.0]), tmp_path / "b.h5", overwrite=True),
                lambda: record_device("/dev/video-no-such-device", tmp_path / "b.h5", overwrite=True)):
        with pytest.raises(FileExistsError, match="b.h5: is a facedisk bundle, not a session"):
            rec()  # (record_device: before it looks for the device)
    assert (tmp_path / "b.h5").read_bytes() == before and not (tmp_path / "b.mkv").exists()
    (tmp_path / "mine.mkv").write_bytes(b"precious")
    with pytest.raises(FileExistsError, match="mine.mkv: a file of that name exists"):
        record_session(FakeCamera([0.0]), tmp_path / "mine.h5")
    assert (tmp_path / "mine.mkv").read_bytes() == b"precious"
    with pytest.raises(ValueError, match="codec"):
        open_writer(tmp_path / "a.h5", (64, 48), 30, codec="h264")
    with pytest.raises(ValueError, match="out: expected a session file name ending in .h5"):
        record_session(FakeCamera([0.0]), tmp_path / "a.mkv")


RECORDER = textwrap.dedent(r"""
    import sys, time
    import numpy as np
    from facedisk.capture._record import record_session

    class Endless:
        name = "endless"; size = (64, 48); fps = 100.0
        asked = {}; granted = {"fps": 100.0}
        def __init__(self):
            self.k = 0
        def read_next(self):
            time.sleep(0.01)
            k = self.k; self.k += 1
            if k == 10:
                print("recording", flush=True)
            img = np.full((48, 64, 3), k % 256, np.uint8)
            return k / 100.0, time.monotonic(), img

    info = record_session(Endless(), sys.argv[2])
    print("stopped", info["stopped_by"], info["n_frames"], flush=True)
""")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_with_everything_flushed(tmp_path, sig):
    script = tmp_path / "rec.py"
    script.write_text(RECORDER)
    out = tmp_path / "live.h5"
    p = subprocess.Popen([sys.executable, str(script), str(ROOT), str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "recording"
        time.sleep(0.2)
        p.send_signal(sig)
        stdout, stderr = p.communicate(timeout=30)
    finally:
        if p.poll() is None:  # a hung recorder fails this test alone, not the next one's warnings
            p.kill()
            p.communicate()
    assert p.returncode == 0, stderr[-2000:]
    word, how, n = stdout.split()
    assert word == "stopped" and how == "signal" and int(n) > 10
    with Session.open(out) as s:
        assert s.n_frames == int(n) == len(s.timestamps)
        with s.source() as src:  # every frame reached the file, in order
            assert len(src) == int(n)
            for k in (0, int(n) - 1):
                assert_array_equal(src.read(k), np.full((48, 64, 3), k % 256, np.uint8))


def test_record_command_end_to_end_with_a_fake_device(tmp_path, monkeypatch, capsys):
    import facedisk.capture._sources as sources
    from facedisk.cli import main

    opened = {}

    class FakeV4L2(FakeCamera):
        def __init__(self, device, *, fourcc=None, size=None, fps=None):
            opened.update(device=device, fourcc=fourcc, size=size, fps=fps)
            super().__init__(np.arange(500) / 30.0, size=size, fps=fps)
            self.asked = {"fourcc": fourcc, "width": size[0], "height": size[1], "fps": fps}

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            opened["closed"] = True

    monkeypatch.setattr(sources, "V4L2Source", FakeV4L2)
    out = tmp_path / "take1.h5"
    rc = main(["record", "--device", "2", "--size", "80x60", "--fps", "30", "--fourcc", "MJPG",
               "--frames", "45", "--out", str(out)])
    assert rc == 0
    assert opened == {"device": 2, "fourcc": "MJPG", "size": (80, 60), "fps": 30.0, "closed": True}
    assert "recorded 45 frames" in capsys.readouterr().out
    with Session.open(out) as s:
        assert s.n_frames == 45 and s.frame_size == (80, 60)
        assert s.metadata["recording"]["asked"]["fourcc"] == "MJPG"
        assert s.video_path.name == "take1.mkv"
    assert main(["record", "--size", "80by60", "--out", str(tmp_path / "x.h5")]) == 2
    assert "--size: expected WIDTHxHEIGHT" in capsys.readouterr().err

"""The talking-face-dev benchmark data at 360x288, decoded once and cached under /tmp.

The shared data (``../shared/data/talking-face-dev``) holds 1000 JPEG frames at 720x576 with
68 FGNet landmarks each. The tracker's protocol runs at 360x288: frames are downscaled by 2
(``cv2.INTER_AREA``) and the landmarks mapped to the half-resolution pixel grid
(pixel-centre convention: ``x_half = (x + 0.5) / 2 - 0.5``). Nothing is copied into the project.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FACEDISK_SHARED_DATA", ROOT.parent / "shared" / "data"))
TFD = SHARED / "talking-face-dev"
CACHE = Path(os.environ.get("FACEDISK_BENCH_CACHE", "/tmp/facedisk-bench"))

#: FGNet-68 pupil centres (0-based), the normaliser of the NME.
PUPILS = (31, 36)


def read_pts(path):
    """Read a version-1 ``.pts`` file into an ``(n, 2)`` float array."""
    text = Path(path).read_text().split("{", 1)[1].split("}", 1)[0]
    return np.array([[float(v) for v in line.split()] for line in text.strip().splitlines()])


def nme(pred, truth):
    """Point-to-point error normalised by the pupil distance, per frame.

    Parameters
    ----------
    pred, truth : (n_frames, 68, 2) array_like

    Returns
    -------
    (n_frames,) ndarray, in percent.
    """
    pred = np.asarray(pred, float)
    truth = np.asarray(truth, float)
    iod = np.linalg.norm(truth[:, PUPILS[0]] - truth[:, PUPILS[1]], axis=-1)
    err = np.linalg.norm(pred - truth, axis=-1).mean(axis=-1)
    return 100.0 * err / iod


def load(n_frames=1000, *, scale=0.5):
    """Frames (BGR and grey) and landmarks of talking-face-dev at ``scale``, cached.

    Returns
    -------
    bgr : (n, H, W, 3) uint8 (memory-mapped)
    grey : (n, H, W) uint8 (memory-mapped)
    landmarks : (n, 68, 2) float32
    video : Path
        The same frames encoded as an MJPG AVI (quality 95), for decode timing.
    """
    if not TFD.is_dir():
        raise OSError(f"{TFD}: talking-face-dev not found (set FACEDISK_SHARED_DATA)")
    CACHE.mkdir(parents=True, exist_ok=True)
    tag = f"tfd_{n_frames}_{scale:g}"
    f_bgr, f_grey, f_lm = (CACHE / f"{tag}_{k}.npy" for k in ("bgr", "grey", "lm"))
    video = CACHE / f"{tag}.avi"
    if not (f_bgr.exists() and f_grey.exists() and f_lm.exists() and video.exists()):
        bgr, lms = [], []
        for k in range(n_frames):
            img = cv2.imread(str(TFD / "images" / f"franck_{k:05d}.jpg"), cv2.IMREAD_COLOR)
            if img is None:
                raise OSError(f"{TFD / 'images'}: cannot read frame {k}")
            if scale != 1:
                img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            bgr.append(img)
            lms.append((read_pts(TFD / "points" / f"franck_{k:05d}.pts") + 0.5) * scale - 0.5)
        bgr = np.stack(bgr)
        grey = np.stack([cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in bgr])
        h, w = bgr.shape[1:3]
        writer = cv2.VideoWriter(str(video) + ".tmp.avi", cv2.VideoWriter_fourcc(*"MJPG"), 25, (w, h))
        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
        for im in bgr:
            writer.write(im)
        writer.release()
        os.replace(str(video) + ".tmp.avi", video)
        np.save(f_bgr, bgr)
        np.save(f_grey, grey)
        np.save(f_lm, np.asarray(lms, np.float32))
    return (np.load(f_bgr, mmap_mode="r"), np.load(f_grey, mmap_mode="r"),
            np.load(f_lm), video)


def decode_fps(video, *, n_frames=None):
    """Plain decoding of ``video`` with OpenCV (one pass, BGR frames).

    Returns
    -------
    wall_fps, cpu_fps, n : float, float, int
        Frames per second of wall time and of this process's CPU time, frames decoded.
    """
    cap = cv2.VideoCapture(str(video))
    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    while n_frames is None or n < n_frames:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    cap.release()
    return n / dt, n / dc, n


def write_mp4v(frames, path):
    """The frames as an MPEG-4 part 2 (mp4v) file, for a second decode timing."""
    path = Path(path)
    if not path.exists():
        h, w = frames.shape[1:3]
        wr = cv2.VideoWriter(str(path) + ".tmp.mp4", cv2.VideoWriter_fourcc(*"mp4v"), 25, (w, h))
        for im in frames:
            wr.write(np.ascontiguousarray(im))
        wr.release()
        os.replace(str(path) + ".tmp.mp4", path)
    return path

"""Small synthetic videos for the capture tests (made in a tmp dir, never shipped)."""

from __future__ import annotations

import numpy as np


def make_video(path, *, n=60, size=(96, 64), fps=25.0, fourcc="mp4v"):
    """Write ``n`` distinct frames (a moving gradient plus noise) and return them (BGR)."""
    import cv2

    w, h = size
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:h, 0:w]
    frames = []
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened(), f"cannot write {path} with {fourcc}"
    for k in range(n):
        img = np.stack([(xx * 2 + k * 7) % 256, (yy * 3 + k * 5) % 256,
                        ((xx + yy) + k * 11) % 256], axis=-1).astype(np.uint8)
        img = np.clip(img.astype(int) + rng.integers(-20, 20, img.shape), 0, 255).astype(np.uint8)
        writer.write(img)
        frames.append(img)
    writer.release()
    return frames


def write_sample_clip(sample_dir, video, bootstrap, n_frames: int) -> None:
    """The sample actor's first ``n_frames`` as an MJPG ``video``, and its bootstrap .pts among them copied into
    the new folder ``bootstrap``."""
    import shutil
    from pathlib import Path

    import cv2

    sample_dir, bootstrap = Path(sample_dir), Path(bootstrap)
    cap = cv2.VideoCapture(str(sample_dir / "sample_actor.mp4"))
    writer = None
    for _ in range(n_frames):
        ok, frame = cap.read()
        assert ok, f"{sample_dir / 'sample_actor.mp4'}: fewer than {n_frames} frames"
        if writer is None:
            writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25, frame.shape[1::-1])
        writer.write(frame)
    writer.release()
    cap.release()
    bootstrap.mkdir()
    for pts in sorted((sample_dir / "bootstrap").glob("frame_*.pts")):
        if int(pts.stem.split("_")[1]) < n_frames:
            shutil.copy(pts, bootstrap / pts.name)

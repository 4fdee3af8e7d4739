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

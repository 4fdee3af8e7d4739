"""talking-face-dev frames at the tracker's 360x288 protocol, for the fitting and tracking tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

#: Training frames of the tests: 20 frames evenly over the 1000.
TRAIN = tuple(range(0, 1000, 50))


def read_pts(path) -> np.ndarray:
    text = Path(path).read_text()
    body = text.split("{", 1)[1].split("}", 1)[0].split()
    return np.asarray(body, dtype=np.float64).reshape(-1, 2)


def half_res(shared_data: Path, indices):
    """BGR frames (N, 288, 360, 3) uint8 and landmarks (N, 68, 2) at half resolution."""
    root = Path(shared_data) / "talking-face-dev"
    imgs, shapes = [], []
    for i in indices:
        img = cv2.imread(str(root / "images" / f"franck_{i:05d}.jpg"), cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(root / "images" / f"franck_{i:05d}.jpg")
        imgs.append(cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
        shapes.append((read_pts(root / "points" / f"franck_{i:05d}.pts") + 0.5) * 0.5 - 0.5)
    return np.stack(imgs), np.asarray(shapes)


def nme(pred, truth):
    """Per-frame error in % of the pupil distance (FGNet points 31 and 36)."""
    pred, truth = np.asarray(pred, float).reshape(-1, 68, 2), np.asarray(truth, float).reshape(-1, 68, 2)
    iod = np.linalg.norm(truth[:, 31] - truth[:, 36], axis=1)
    return 100 * np.linalg.norm(pred - truth, axis=2).mean(axis=1) / iod

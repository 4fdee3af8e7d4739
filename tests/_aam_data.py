"""Small loaders of the real face data for the appearance-model tests (no project dependency)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def read_pts(path) -> np.ndarray:
    """Points (P, 2) float64 of an iBUG/FGNet ``.pts`` file."""
    text = Path(path).read_text()
    body = text.split("{", 1)[1].split("}", 1)[0].split()
    return np.asarray(body, dtype=np.float64).reshape(-1, 2)


def talking_face(shared_data: Path, indices, *, grey: bool = False):
    """Images (list of (576, 720[, 3]) uint8 BGR/grey) and landmarks (N, 68, 2) of talking-face-dev frames."""
    root = Path(shared_data) / "talking-face-dev"
    images, shapes = [], []
    for i in indices:
        img = cv2.imread(str(root / "images" / f"franck_{i:05d}.jpg"), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
        if img is None:
            raise FileNotFoundError(root / "images" / f"franck_{i:05d}.jpg")
        images.append(img)
        shapes.append(read_pts(root / "points" / f"franck_{i:05d}.pts"))
    return images, np.asarray(shapes)

"""A tiny planted session for the annotation tests (made in a tmp dir, never shipped)."""

from __future__ import annotations

import numpy as np

N_FRAMES = 12
SIZE = (80, 60)  # (w, h)


def frame_image(k: int) -> np.ndarray:
    """Frame ``k`` as BGR: a uniform colour that encodes ``k``, plus a bright pixel at (x=k, y=2k)."""
    w, h = SIZE
    img = np.empty((h, w, 3), np.uint8)
    img[..., 0] = 200  # B
    img[..., 1] = 100  # G
    img[..., 2] = 10 * k  # R
    img[2 * k, k] = 255
    return img


def base_shape() -> np.ndarray:
    """A 68-point (x, y) shape inside the 80x60 frames (the sample actor's base face, scaled)."""
    from facedisk.capture import get_scheme

    t = get_scheme("ibug68").template_shape
    t = (t - t.min(0)) / np.ptp(t, axis=0)
    return t * [40.0, 40.0] + [20.0, 10.0]


def make_session(tmp_path, *, manual=(0, 4), tracked=(1, 2, 3, 5, 6), review=(2, 5)):
    """A session on a 12-frame PNG folder.

    Frames in ``manual`` get the base shape shifted by ``k`` pixels in x (MANUAL, by
    ``user:alice``); ``tracked`` ones the same plus 0.5 px (TRACKED, confidence ``k / 10``);
    ``review`` frames are marked "to review" (reason ``"tracker: jump"``); the rest have none.

    Returns
    -------
    path : Path
        The session file.
    shapes : (N_FRAMES, 68, 2) ndarray
        The planted landmarks (NaN where none).
    """
    import cv2

    from facedisk.capture import Session, Status

    folder = tmp_path / "frames"
    folder.mkdir()
    for k in range(N_FRAMES):
        assert cv2.imwrite(str(folder / f"frame_{k:03d}.png"), frame_image(k))
    path = tmp_path / "session.h5"
    shapes = np.full((N_FRAMES, 68, 2), np.nan)
    base = base_shape()
    with Session.create(path, video=folder, scheme="ibug68") as s:
        for k in manual:
            shapes[k] = base + [k, 0.0]
        for k in tracked:
            shapes[k] = base + [k + 0.5, 0.0]
        if manual:
            m = list(manual)
            s.set_landmarks(m, shapes[m], status=Status.MANUAL, source="user:alice")
        if tracked:
            t = list(tracked)
            s.set_landmarks(t, shapes[t], status=Status.TRACKED, source="tracker:test",
                            confidence=np.asarray(t, np.float32) / 10)
        if review:
            s.set_review(list(review), "tracker: jump", source="tracker:test")
    return path, shapes

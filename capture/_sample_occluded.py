"""The curation dev case: the sample actor with planted faults and their exact per-frame flags.

The first frames of the shipped sample actor (``sample_videos/sample_actor.mp4`` and its
truth) get, each in its own stretch of frames:

- **occluders**: a hand-like skin-coloured shape (palm and fingers, its colour taken from the
  actor's own cheeks in that frame) sliding over the mouth and nose, and an object (a dark
  microphone-like bar with a highlight) crossing the face;
- **motion blur**: bursts of a linear motion kernel over the whole frame;
- **leaving the frame**: the picture (and its landmarks) shifted until part of the face is
  outside; and a few frames with one point a fraction of a pixel outside (to be clamped);
- **lighting** (a dark stretch) and **pose** (a stretch rolled by ~28 degrees);
- **status / confidence**: rejected frames, frames without landmarks, low-confidence frames.

Every frame's truth is exact: ``flags_<name>`` boolean arrays and the occluders' share of the
inner face (``occlusion_cover``). :func:`render_occluded_sample` writes the video, the truth
``.npz`` and a session whose landmarks are the truth plus a little tracking noise.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

import numpy as np

__all__ = ["FAULTS", "render_occluded_sample", "plant_faults"]

#: The planted faults, each a truth flag of :func:`render_occluded_sample`'s ``.npz`` (``flags_<name>``).
FAULTS = ("occlusion", "blur", "outside", "clamped", "lighting", "pose", "status", "confidence")
#: Share of the inner face an occluder must cover for the frame to be called occluded.
OCCLUDED_COVER = 0.08
#: Confidence of the planted low-confidence frames, and the range of the others.
_LOW_CONF, _CONF = 0.05, (0.7, 0.97)


def _sample_dir() -> Path:
    return Path(str(importlib.resources.files("facedisk") / "sample_videos"))


def _schedule(n_frames: int, rng) -> list:
    """``(fault, start, stop, variant)`` stretches in order, with clear frames between them."""
    plan = [("hand", 28, 0), ("blur", 8, 0), ("object", 20, 0), ("status", 6, 0), ("hand", 32, 1),
            ("outside", 30, 0), ("blur", 6, 1), ("lighting", 14, 0), ("hand", 26, 2), ("confidence", 8, 0),
            ("pose", 14, 0), ("object", 22, 1), ("clamped", 5, 0), ("blur", 10, 2), ("hand", 30, 3)]
    need = sum(p[1] for p in plan)
    gap = (n_frames - 60 - need) // len(plan)
    if gap < 12:
        raise ValueError(f"n_frames: expected at least {60 + need + 12 * len(plan)} frames for the planted faults, "
                         f"got {n_frames}")
    out, f = [], 60  # a clear start
    for name, length, variant in plan:
        f += int(rng.integers(gap // 2, gap + 1))
        out.append((name, f, f + length, variant))
        f += length
    return out


def _inner_face(landmarks) -> np.ndarray:
    """Polygon of the inner face (brows, eyes, nose, mouth, lower jaw): the hull of points 2-14, 17-67."""
    import cv2

    pts = np.asarray(landmarks, np.float32)[np.r_[2:15, 17:68]]
    return cv2.convexHull(pts)[:, 0, :]


def _face_frame(landmarks):
    """Eye centres, mouth centre and inter-ocular distance of iBUG-68 ``landmarks``."""
    le, re = landmarks[36:42].mean(0), landmarks[42:48].mean(0)
    mouth = landmarks[48:68].mean(0)
    return le, re, mouth, float(np.linalg.norm(re - le))


def _skin_colour(image, landmarks) -> np.ndarray:
    """Median BGR of the two cheeks (the hand takes the actor's own skin colour)."""
    pts = []
    for a, b in ((1, 31), (15, 35)):
        c = (landmarks[a] * 0.55 + landmarks[b] * 0.45).round().astype(int)
        y, x = np.clip(c[1], 3, image.shape[0] - 4), np.clip(c[0], 3, image.shape[1] - 4)
        pts.append(image[y - 3:y + 4, x - 3:x + 4].reshape(-1, 3))
    return np.median(np.vstack(pts), axis=0).astype(np.float32)


def _hand_mask(shape_hw, landmarks, t: float, variant: int) -> np.ndarray:
    """Soft mask (H, W) float32 of a hand sliding in from below over mouth and nose; ``t`` in [0, 1]."""
    import cv2

    le, re, mouth, iod = _face_frame(landmarks)
    nose = landmarks[30]
    side = 1.0 if variant % 2 else -1.0
    ease = min(1.0, 3.0 * min(t, 1 - t))  # in over the first third, out over the last
    target = mouth * 0.6 + nose * 0.4 + np.array([side * 0.15 * iod, 0.1 * iod * (variant % 3)])
    start = target + np.array([side * 1.2 * iod, 2.2 * iod])
    centre = start + (target - start) * ease
    tilt = np.deg2rad(side * (20 + 10 * variant))
    u = np.array([np.cos(tilt), np.sin(tilt)])  # across the palm
    v = np.array([-u[1], u[0]])  # along the fingers (downwards is +v: fingers point up, -v)
    mask = np.zeros(shape_hw, np.float32)
    sub = 16
    palm = cv2.ellipse2Poly(tuple(int(round(q * sub)) for q in centre),
                            (int(0.55 * iod * sub), int(0.5 * iod * sub)), int(np.rad2deg(tilt)), 0, 360, 8)
    cv2.fillPoly(mask, [palm], 1.0, cv2.LINE_AA, shift=4)
    for k, (off, length) in enumerate(((-0.39, 0.75), (-0.13, 0.9), (0.13, 0.85), (0.38, 0.68))):
        base = centre + u * off * iod - v * 0.3 * iod
        tip = base - v * length * iod + u * 0.05 * iod * (k - 1.5)
        cv2.line(mask, tuple(int(round(q * sub)) for q in base), tuple(int(round(q * sub)) for q in tip), 1.0,
                 max(1, int(0.2 * iod)), cv2.LINE_AA, shift=4)
    thumb = centre - u * side * 0.5 * iod
    cv2.line(mask, tuple(int(round(q * sub)) for q in thumb),
             tuple(int(round(q * sub)) for q in thumb - u * side * 0.45 * iod - v * 0.4 * iod), 1.0,
             max(1, int(0.22 * iod)), cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(mask, (0, 0), 0.8)


def _paint_hand(image, landmarks, mask, rng) -> np.ndarray:
    """The hand in the actor's skin colour, with shading, finger creases and skin noise."""
    import cv2

    skin = _skin_colour(image, landmarks) * rng.uniform(0.84, 0.98, 3).astype(np.float32)
    h, w = mask.shape
    yy = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
    shade = 1.0 + 0.12 * yy - 0.25 * (1 - cv2.GaussianBlur(mask, (0, 0), 4.0))  # darker towards the edges
    grain = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 1.2) * 6
    hand = skin[None, None, :] * shade[..., None] + grain[..., None]
    edges = cv2.Laplacian(mask, cv2.CV_32F, ksize=3)
    hand -= 40 * np.clip(edges, 0, None)[..., None]  # creases where fingers meet
    a = mask[..., None]
    return np.clip(image * (1 - a) + hand * a, 0, 255)


def _object_mask(shape_hw, landmarks, t: float, variant: int) -> np.ndarray:
    """Soft mask of a bar (microphone, bottle) crossing the face from left to right; ``t`` in [0, 1]."""
    import cv2

    le, re, mouth, iod = _face_frame(landmarks)
    y = (mouth[1] if variant == 0 else landmarks[30][1])
    x = landmarks[0][0] - 0.6 * iod + t * (landmarks[16][0] - landmarks[0][0] + 1.2 * iod)
    mask = np.zeros(shape_hw, np.float32)
    sub = 16
    top = (int(round(x * sub)), int(round((y - 1.6 * iod) * sub)))
    bottom = (int(round((x + 0.3 * iod) * sub)), int(round((y + 2.5 * iod) * sub)))
    cv2.line(mask, top, bottom, 1.0, max(1, int(0.42 * iod)), cv2.LINE_AA, shift=4)
    head = (int(round((x - 0.05 * iod) * sub)), int(round((y - 1.4 * iod) * sub)))
    cv2.circle(mask, head, int(0.38 * iod * sub), 1.0, -1, cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(mask, (0, 0), 0.7)


def _paint_object(image, mask, variant: int) -> np.ndarray:
    import cv2

    colour = np.array((40, 40, 45) if variant == 0 else (150, 60, 30), np.float32)
    shine = cv2.GaussianBlur(cv2.erode(mask, np.ones((5, 5), np.uint8)), (0, 0), 2.5)
    body = colour[None, None, :] + 70 * (shine ** 3)[..., None]
    a = mask[..., None]
    return np.clip(image * (1 - a) + body * a, 0, 255)


def _cover(mask, landmarks) -> float:
    """Share of the inner face under ``mask`` (> 0.5)."""
    import cv2

    poly = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(poly, np.round(_inner_face(landmarks)).astype(np.int32), 1)
    area = poly.sum()
    return float(((mask > 0.5) & (poly > 0)).sum() / max(area, 1))


def _motion_blur(image, length: int, angle_deg: float):
    import cv2

    k = np.zeros((length, length), np.float32)
    k[length // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), angle_deg, 1.0)
    k = cv2.warpAffine(k, rot, (length, length))
    return cv2.filter2D(image, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)


def _affine(image, landmarks, m):
    import cv2

    h, w = image.shape[:2]
    out = cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out, landmarks @ m[:, :2].T + m[:, 2]


#: The stretches that put an occluder over the face (their frames are flagged ``occlusion``).
_OCCLUDERS = ("hand", "object")


def _plant_frame(name, shape_hw, img, lm, t, variant, rng):
    """One frame of a ``name`` stretch, ``t`` in [0, 1] through it: the frame, its landmarks, its flag and
    the occluders' share of the inner face (0 for the other faults)."""
    h, w = shape_hw
    if name in _OCCLUDERS:
        img, cover = _occlude(name, shape_hw, img, lm, t, variant, rng)
        return img, lm, np.float32(cover) >= OCCLUDED_COVER, cover
    if name == "blur":
        return _motion_blur(img, 9 + 3 * variant, 25.0 + 60 * variant), lm, True, 0.0
    if name == "outside":
        return (*_shift_out(img, lm, t, w), 0.0)
    if name == "clamped":
        lm[8, 1] = h - 0.5 + rng.uniform(0.1, 0.8)  # the chin 0.1-0.8 px below the image
        return img, lm, True, 0.0
    if name == "lighting":
        return img * 0.3 + 4, lm, True, 0.0
    if name == "pose":
        return (*_roll(img, lm, variant), True, 0.0)
    return img, lm, True, 0.0  # status, confidence: the pixels stay


def _occlude(name, shape_hw, img, lm, t, variant, rng):
    """The frame with a hand or an object over the face, and the share of the inner face it covers."""
    if name == "hand":
        mask = _hand_mask(shape_hw, lm, t, variant)
        img = _paint_hand(img, lm, mask, rng)
    else:
        mask = _object_mask(shape_hw, lm, t, variant)
        img = _paint_object(img, mask, variant)
    return img, _cover(mask, lm)


def _shift_out(img, lm, t, w):
    """The frame and landmarks shifted right until part of the face leaves the image (of width ``w``), and
    whether it does (by more than a twentieth of the eye distance)."""
    _le, _re, _m, iod = _face_frame(lm)
    dx = 1.9 * iod * min(1.0, 3 * min(t, 1 - t) + 0.2)
    img, lm = _affine(img, lm, np.array([[1, 0, dx], [0, 1, 0]], float))
    return img, lm, bool((lm[:, 0] > w - 1 + 0.05 * iod).any())


def _roll(img, lm, variant):
    """The frame and landmarks rolled by 35 degrees about the face's centre (the other way for ``variant`` > 0)."""
    import cv2

    m = cv2.getRotationMatrix2D(tuple(lm.mean(0)), 35.0 * (1 if variant == 0 else -1), 1.0)
    return _affine(img, lm, m)


def plant_faults(frames, landmarks, *, seed: int = 0):
    """Plant the faults of the dev case into ``frames`` (changed in place) and return the truth.

    Parameters
    ----------
    frames : (N, H, W, 3) uint8 ndarray
        BGR frames of the sample actor (changed in place).
    landmarks : (N, 68, 2) array_like
        Their exact iBUG-68 landmarks.
    seed : int, optional
        Seed of the stretches' placement and of the hand's colour jitter.

    Returns
    -------
    truth : dict
        ``landmarks (N, 68, 2) float32`` after the planted motions (points may lie outside the
        image), ``flags_<fault> (N,) bool`` for each of :data:`FAULTS`, ``occlusion_cover (N,)
        float32``, ``stretches`` (``(M,) <U16`` names and ``(M, 2)`` start/stop) and ``status``
        / ``confidence`` for the session.
    """
    frames = np.asarray(frames)
    L = np.array(landmarks, np.float64)
    n, h, w = frames.shape[:3]
    rng = np.random.default_rng(seed)
    flags = {f: np.zeros(n, bool) for f in FAULTS}
    cover = np.zeros(n, np.float32)
    plan = _schedule(n, rng)
    for name, a, b, variant in plan:
        flag = flags["occlusion" if name in _OCCLUDERS else name]
        for i in range(a, b):
            t = (i - a + 0.5) / (b - a)
            img = frames[i].astype(np.float32)
            img, L[i], flag[i], cover[i] = _plant_frame(name, (h, w), img, L[i], t, variant, rng)
            frames[i] = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    status, conf = _statuses(n, flags, rng)
    names = np.array([p[0] for p in plan], "<U16")
    spans = np.array([(p[1], p[2]) for p in plan], np.int64)
    return {"landmarks": L.astype(np.float32), **{f"flags_{k}": v for k, v in flags.items()},
            "occlusion_cover": cover, "stretch_names": names, "stretch_frames": spans,
            "status": status, "confidence": conf, "seed": np.int64(seed)}


def _statuses(n: int, flags: dict, rng):
    """Session statuses (2 tracked; 4 rejected and 0 none in the status stretch) and confidences."""
    status = np.full(n, 2, np.uint8)
    conf = rng.uniform(*_CONF, n).astype(np.float32)
    idx = np.flatnonzero(flags["status"])
    status[idx[::2]] = 4
    status[idx[1::2]] = 0
    conf[status == 0] = np.nan
    conf[flags["confidence"]] = _LOW_CONF
    return status, conf


def render_occluded_sample(out_dir, *, n_frames: int = 900, seed: int = 0, source=None, progress=None) -> dict:
    """Write the dev case: ``occluded_actor.mp4``, ``occluded_actor_flags.npz`` and ``occluded_actor.h5``.

    The flags file is not named ``*_truth.npz``: ``facedisk build --report`` reads that name beside a
    video as expression activations.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (created).
    n_frames : int, optional
        Frames taken from the start of the sample actor (at least the planted stretches need).
    seed : int, optional
        Seed of the planted faults and of the tracking noise.
    source : str or Path, optional
        The sample actor's folder (default: the shipped ``sample_videos``).
    progress : bool or None, optional
        Progress bar while the session is created.

    Returns
    -------
    paths : dict
        ``video``, ``truth`` and ``session`` paths.
    """
    from ._session import Session, Status

    src = Path(source) if source is not None else _sample_dir()
    video, truth_path = src / "sample_actor.mp4", src / "sample_actor_truth.npz"
    for p in (video, truth_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: the sample actor is missing (facedisk sample-actor)")
    with np.load(truth_path, allow_pickle=False) as z:
        base = np.asarray(z["landmarks"], np.float64)
    if not 0 < n_frames <= len(base):
        raise ValueError(f"n_frames: expected 1..{len(base)} (the sample actor's frames), got {n_frames}")
    frames = _read_frames(video, n_frames)
    truth = plant_faults(frames, base[:n_frames], seed=seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"video": out / "occluded_actor.mp4", "truth": out / "occluded_actor_flags.npz",
             "session": out / "occluded_actor.h5"}
    _write_video(paths["video"], frames)
    np.savez_compressed(paths["truth"], **truth)
    rng = np.random.default_rng(seed + 1)
    noisy = truth["landmarks"] + rng.normal(0, 0.3, truth["landmarks"].shape).astype(np.float32)
    noisy[truth["flags_clamped"]] = truth["landmarks"][truth["flags_clamped"]]  # exactly that far outside
    with Session.create(paths["session"], video=paths["video"], overwrite=True, progress=progress) as s, s.batch():
        for code in (Status.TRACKED, Status.REJECTED):
            f = np.flatnonzero(truth["status"] == int(code))
            s.set_landmarks(f, noisy[f], status=code, source="tracker:dev", confidence=truth["confidence"][f])
        manual = np.flatnonzero(truth["status"] == int(Status.TRACKED))[:: max(1, n_frames // 20)][:20]
        s.set_landmarks(manual, truth["landmarks"][manual], status=Status.MANUAL, source="user:dev")
    return paths


def _read_frames(video: Path, n: int) -> np.ndarray:
    import cv2

    cap = cv2.VideoCapture(str(video))
    frames = []
    while len(frames) < n:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    if len(frames) < n:
        raise OSError(f"{video}: decoded {len(frames)} frames, expected {n}")
    return np.stack(frames)


def _write_video(path: Path, frames) -> None:
    import cv2

    h, w = frames.shape[1:3]
    tmp = path.with_name(path.stem + ".part" + path.suffix)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (w, h))
    if not writer.isOpened():
        raise OSError(f"{tmp}: cannot open an mp4v video writer")
    try:
        for img in frames:
            writer.write(img)
    finally:
        writer.release()
    tmp.replace(path)

"""Proposed landmarks: a generic landmarker's points on frames nobody annotated, in any scheme.

The chain, per frame:

1. **find the face** (:func:`annotate._detect.detect_faces`; on a video, the face nearest the one
   proposed on the neighbouring frame when there are several);
2. **generic points**: an iBUG-68 landmarker in the face box (:data:`LANDMARKERS`: ``"dlib68"``,
   dlib's ensemble of regression trees, from the optional ``prelabel-dlib`` extra; ``"box"``, the
   iBUG-68 template put in the box, always there and only a rough start);
3. **the session's scheme**: iBUG-68 points are the proposal as they are; any other scheme's
   template is fitted to them through the semantic anchors both schemes declare
   (:attr:`capture.LandmarkScheme.anchors`): a similarity, then a smoothed thin-plate spline
   through the anchors (:func:`fit_scheme`);
4. **refined** by the person-specific AAM (:class:`model.AAMFitter`) when the session has at least
   3 frames annotated by hand, kept when the fit converges near the proposal.

Proposals are written with status ``PROPOSED`` (never over a person's landmarks, never training
data until a person accepts them: :func:`accept_proposals` makes them ``MANUAL``).
"""

from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ._detect import FaceBox, as_detector_box, box_iou, detect_faces, face_box_of, place_template

__all__ = ["LANDMARKERS", "Landmarker", "Proposal", "PrelabelResult", "available_landmarkers", "fit_scheme",
           "propose", "prelabel_session", "accept_proposals", "training_fitter"]


# ------------------------------------------------------------------------------ landmarkers
@dataclass(frozen=True)
class Landmarker:
    """A generic iBUG-68 landmarker: ``landmarker(grey, box) -> (68, 2)``.

    Attributes
    ----------
    name : str
    licence : str
        The licence of the model's weights, as the README states it.
    predict : callable
        ``predict(grey (H, W) uint8, box FaceBox) -> (68, 2) ndarray``.
    """

    name: str
    licence: str
    predict: object = field(repr=False)

    def __call__(self, grey, box) -> np.ndarray:
        return np.asarray(self.predict(grey, box), dtype=np.float64)


def _dlib_model_path() -> Path:
    """dlib's 68-point model inside the ``face_recognition_models`` package (found without importing
    it: its ``__init__`` needs ``pkg_resources``)."""
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(_NEEDS_EXTRA)
    path = Path(list(spec.submodule_search_locations)[0]) / "models" / "shape_predictor_68_face_landmarks.dat"
    if not path.is_file():
        raise ImportError(f"{path}: dlib's 68-point model is missing from face_recognition_models")
    return path


_NEEDS_EXTRA = "needs the optional extra (non-commercial weights): pip install 'facedisk[prelabel-dlib]'"


@lru_cache(maxsize=1)
def _dlib68() -> Landmarker:
    try:
        import dlib
    except ImportError:
        raise ImportError(_NEEDS_EXTRA) from None

    predictor = dlib.shape_predictor(str(_dlib_model_path()))

    def one(grey, b):
        x, y, w, h = np.round(b).astype(int).tolist()
        s = predictor(grey, dlib.rectangle(x, y, x + w, y + h))
        return np.array([(s.part(i).x, s.part(i).y) for i in range(68)], dtype=np.float64)

    def predict(grey, box):
        return _augmented(one, grey, as_detector_box(box, "dlib"))

    return Landmarker("dlib68", "dlib's 68-point model: trained on iBUG 300-W, non-commercial research only", predict)


#: iBUG-68 point of each point in the mirrored face.
IBUG68_MIRROR = (list(range(16, -1, -1)) + list(range(26, 16, -1)) + [27, 28, 29, 30] + [35, 34, 33, 32, 31]
                 + [45, 44, 43, 42, 47, 46, 39, 38, 37, 36, 41, 40] + [54, 53, 52, 51, 50, 49, 48, 59, 58, 57, 56, 55]
                 + [64, 63, 62, 61, 60, 67, 66, 65])
#: Box jitters of the test-time augmentation: ``(dx, dy, scale)`` in units of the box.
_JITTERS = ((0.04, 0.0, 1.0), (-0.04, 0.0, 1.0), (0.0, 0.04, 1.0), (0.0, -0.04, 1.0), (0.0, 0.0, 1.06),
            (0.0, 0.0, 0.94))


def _augmented(one, grey, box) -> np.ndarray:
    """The per-coordinate median of ``one(grey, box)`` over the box, its mirror image and six jittered
    boxes (test-time augmentation: about 10% off the median error on the iBUG stills, for 8 runs of 1 ms)."""
    x, y, w, h = box
    H, W = grey.shape  # work on the region around the face: dlib copies the image it is given
    x0, y0 = int(max(0, x - 0.5 * w)), int(max(0, y - 0.5 * h))
    crop = np.ascontiguousarray(grey[y0:int(min(H, y + 1.5 * h)), x0:int(min(W, x + 1.5 * w))])
    x, y, cw = x - x0, y - y0, crop.shape[1]
    runs = [one(crop, (x, y, w, h))]
    mirrored = one(np.ascontiguousarray(crop[:, ::-1]), (cw - x - w, y, w, h))
    mirrored[:, 0] = cw - 1 - mirrored[:, 0]
    runs.append(mirrored[IBUG68_MIRROR])
    for dx, dy, sc in _JITTERS:
        runs.append(one(crop, (x + dx * w - (sc - 1) * w / 2, y + dy * h - (sc - 1) * h / 2, w * sc, h * sc)))
    return np.median(runs, axis=0) + (x0, y0)


@lru_cache(maxsize=1)
def _box() -> Landmarker:
    from facedisk.capture import get_scheme

    template = get_scheme("ibug68").template_shape
    return Landmarker("box", "the project's own (the template in the face box)",
                      lambda grey, box: place_template(template, box))


#: The landmarkers by name (``"auto"``: the best one installed).
LANDMARKERS = {"dlib68": _dlib68, "box": _box}


def available_landmarkers() -> list:
    """Names of the landmarkers that can run here, best first."""
    out = ["dlib68"] if importlib.util.find_spec("dlib") and importlib.util.find_spec("face_recognition_models") \
        else []
    return out + ["box"]


def get_landmarker(name="auto") -> Landmarker:
    """The landmarker called ``name`` (``"auto"``: the first of :func:`available_landmarkers`)."""
    if isinstance(name, Landmarker):
        return name
    if name == "auto":
        name = available_landmarkers()[0]
    if name not in LANDMARKERS:
        raise ValueError(f"model: expected 'auto' or one of {sorted(LANDMARKERS)}, got {name!r}")
    try:
        return LANDMARKERS[name]()
    except ImportError as exc:  # the optional extra is missing: say which
        raise ValueError(f"model: {name}: {exc}") from None


# ------------------------------------------------------------------------------ schemes
def _is_ibug68(scheme) -> bool:
    from facedisk.capture import get_scheme

    return scheme.point_names == get_scheme("ibug68").point_names


def fit_scheme(generic, scheme, *, smoothing: float = 0.05) -> np.ndarray:
    """A scheme's shape from iBUG-68 points, through the anchors both declare.

    The scheme's template is mapped onto the anchors of the generic points by a similarity, then
    bent by a thin-plate spline through the anchors (smoothed: ``smoothing`` is in units of the eye
    distance, so a few imprecise anchors do not fold the shape).

    Parameters
    ----------
    generic : (68, 2) array_like
        iBUG-68 points.
    scheme : capture.LandmarkScheme or str
        Or its name (``capture.get_scheme``). With at least 3 anchors in common with iBUG-68
        (``left_eye`` and ``right_eye`` among them).
    smoothing : float

    Returns
    -------
    shape : (scheme.n_points, 2) ndarray
    """
    from scipy.interpolate import RBFInterpolator

    from facedisk.capture import get_scheme
    from facedisk.model import apply_similarity, similarity_align

    g = np.asarray(generic, dtype=np.float64)
    if g.shape != (68, 2):
        raise ValueError(f"generic: expected (68, 2) iBUG-68 points, got {g.shape}")
    scheme = get_scheme(scheme)
    if _is_ibug68(scheme):
        return g.copy()
    ibug = get_scheme("ibug68")
    names = [a for a in scheme.anchors if a in ibug.anchors]
    if len(names) < 3 or not {"left_eye", "right_eye"} <= set(names):
        raise ValueError(f"scheme: {scheme.name!r} declares {len(names)} anchors shared with iBUG-68 "
                         f"({names}); the fit needs at least 3, the eye centres among them")
    src = scheme.anchor_points(scheme.template_shape, names)
    dst = ibug.anchor_points(g, names)
    A = similarity_align(src, dst)
    t = apply_similarity(A, scheme.template_shape)
    if len(names) < 6:
        return t
    eye = float(np.linalg.norm(dst[names.index("left_eye")] - dst[names.index("right_eye")])) or 1.0
    centre = dst.mean(axis=0)
    warp = RBFInterpolator((apply_similarity(A, src) - centre) / eye, (dst - centre) / eye,
                           kernel="thin_plate_spline", smoothing=smoothing, degree=1)
    return warp((t - centre) / eye) * eye + centre


# ------------------------------------------------------------------------------ one image
@dataclass
class Proposal:
    """A frame's proposal, or why there is none.

    Attributes
    ----------
    points : (P, 2) ndarray or None
        In the scheme's points; None when no face was found.
    box : FaceBox or None
        The face it was made in.
    generic : (68, 2) ndarray or None
        The landmarker's iBUG-68 points.
    refined : bool
        The person-specific AAM moved it.
    reason : str
        ``""``, or why there is no proposal (``"no face found"``).
    """

    points: np.ndarray | None
    box: FaceBox | None = None
    generic: np.ndarray | None = None
    refined: bool = False
    reason: str = ""


def _grey(image) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(img)


def _pick(faces, near):
    """The face to label: the one that overlaps ``near`` (a box) most, else the largest (the actor's,
    nearest the camera)."""
    if near is not None:
        best = max(faces, key=lambda f: (box_iou(f.xywh, near), f.score))
        if box_iou(best.xywh, near) > 0:
            return best
    return max(faces, key=lambda f: f.w * f.h)


def _refine(fitter, grey, points):
    """The AAM fit from ``points``, when it converges close to them (else None)."""
    r = fitter(grey, points)
    if not (np.isfinite(r.residual) and np.all(np.isfinite(r.shape))):
        return None
    scale = np.sqrt(((points - points.mean(axis=0)) ** 2).sum(axis=1).mean())
    moved = np.sqrt(((r.shape - points) ** 2).sum(axis=1).mean())
    return r.shape if moved < 0.25 * scale else None


def propose(image, scheme, *, landmarker="auto", detector="auto", near=None, fitter=None) -> Proposal:
    """Propose landmarks on one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 array_like
        Grey or BGR.
    scheme : capture.LandmarkScheme or str
    landmarker : str or Landmarker
        ``"auto"``, ``"dlib68"`` or ``"box"`` (:data:`LANDMARKERS`).
    detector : str
        See :func:`annotate._detect.detect_faces`.
    near : (4,) array_like, optional
        ``(x, y, w, h)`` of the face expected (the previous frame's): picks among several faces.
    fitter : model.AAMFitter, optional
        The person-specific model that refines the proposal.

    Returns
    -------
    Proposal
    """
    from facedisk.capture import get_scheme

    scheme = get_scheme(scheme)
    grey = _grey(image)
    faces = detect_faces(grey, detector=detector, near=near)
    if not faces:
        return Proposal(None, reason="no face found")
    box = _pick(faces, near)
    generic = get_landmarker(landmarker)(grey, box)
    points = fit_scheme(generic, scheme)
    if fitter is not None and fitter.n_points == scheme.n_points:
        refined = _refine(fitter, grey, points)
        if refined is not None:
            return Proposal(refined, box, generic, refined=True)
    return Proposal(points, box, generic)


# ------------------------------------------------------------------------------ sessions
@dataclass
class PrelabelResult:
    """What :func:`prelabel_session` did.

    Attributes
    ----------
    proposed : (K,) ndarray of int64
        Frames given a proposal.
    no_face : (M,) ndarray of int64
        Frames asked where no face was found (left as they were, but for earlier proposals: cleared).
    skipped : (S,) ndarray of int64
        Frames asked that a person annotated or checked (never proposed over).
    refined : int
        Proposals the person-specific AAM refined.
    landmarker : str
    seconds : float
    """

    proposed: np.ndarray
    no_face: np.ndarray
    skipped: np.ndarray
    refined: int
    landmarker: str
    seconds: float

    @property
    def per_second(self) -> float:
        n = len(self.proposed) + len(self.no_face)
        return n / self.seconds if self.seconds > 0 else float("nan")

    def summary(self) -> str:
        text = f"{len(self.proposed)} frames proposed ({self.landmarker}"
        text += f", {self.refined} refined by the person's AAM)" if self.refined else ")"
        if len(self.no_face):
            text += f"; no face found on {len(self.no_face)} frames: {_short(self.no_face)}"
        if len(self.skipped):
            text += f"; {len(self.skipped)} annotated frames left alone"
        return text + f"; {self.per_second:.1f} frames/s"


def _short(frames, n=10) -> str:
    f = [int(k) for k in frames]
    return ", ".join(map(str, f[:n])) + (f" ... (+{len(f) - n})" if len(f) > n else "")


def _human_frames(session) -> np.ndarray:
    from facedisk.capture import Status

    return session.frames_with(Status.MANUAL, Status.CORRECTED)


def training_fitter(session, frames=None):
    """The person-specific AAM trained on a session's complete manual and corrected frames.

    Parameters
    ----------
    session : capture.Session
    frames : (K,) array_like of int, optional
        The training frames (default: every complete manual or corrected frame).

    Returns
    -------
    model.AAMFitter or None
        None with fewer than 3 such frames.
    """
    from ._track import _fitter_options  # same room: the tracker's defaults for the person's AAM
    from facedisk.model import AAMFitter

    lm = session.landmarks
    keys = _human_frames(session) if frames is None else np.asarray(frames, dtype=np.int64)
    keys = [int(k) for k in keys if np.isfinite(lm[k]).all()]
    if len(keys) < 3:
        return None
    src = session.source()
    try:
        imgs = [_grey(src.read(k)) for k in keys]
    finally:
        src.close()
    L = np.asarray(lm[keys], dtype=np.float64)
    return AAMFitter.from_estimate(imgs, L, options=_fitter_options(None, L))


def _frames_to_label(session, frames):
    f = np.unique(np.asarray(frames, dtype=np.int64).ravel())
    if f.size and (f.min() < 0 or f.max() >= session.n_frames):
        raise ValueError(f"frames: expected frames in [0, {session.n_frames}) of {session.path}, "
                         f"got {int(f.min())}..{int(f.max())}")
    human = np.isin(f, _human_frames(session))
    return f[~human], f[human]


def _propose_frames(frames, one, progress):
    """``one(frame, near)`` over ``frames`` in order, each near the last face found; then the frames
    where none was found again, near the face of the closest frame that has one (a face a detector
    is unsure of is kept where the video's face was).

    Returns ``({frame: Proposal}, [frames with no face])``.
    """
    from tqdm.auto import tqdm

    out, near = {}, None
    for k in tqdm(frames, desc="prelabel", unit="frame", disable=None if progress is None else not progress):
        p = one(k, near)
        if p.points is not None:
            out[int(k)] = p
            near = face_box_of(p.generic)
    none = [int(k) for k in frames if int(k) not in out]
    if out and none:
        done = np.fromiter(out, dtype=np.int64)
        for k in none:
            p = one(k, face_box_of(out[int(done[np.argmin(np.abs(done - k))])].generic))
            if p.points is not None:
                out[k] = p
    return dict(sorted(out.items())), [k for k in none if k not in out]


def prelabel_session(session, frames, *, landmarker="auto", detector="auto", refine=True,
                     source=None, progress=None) -> PrelabelResult:
    """Write proposals (status ``PROPOSED``) on frames of a session.

    Frames a person annotated or checked (``MANUAL``/``CORRECTED``) are left alone. Earlier proposals,
    tracked and rejected frames are replaced; on frames with no face, earlier proposals are cleared and
    tracked or rejected landmarks kept.

    Parameters
    ----------
    session : capture.Session or str or Path
        Open for writing, or its path.
    frames : (K,) array_like of int
    landmarker, detector : str
        See :func:`propose`.
    refine : bool
        Refine with the person-specific AAM when the session has 3 annotated frames.
    source : str, optional
        Recorded as who set the proposals (default ``"prelabel:<landmarker>"``).
    progress : bool or None
        tqdm bar (None: only on a terminal).

    Returns
    -------
    PrelabelResult
    """
    from facedisk.capture import Session, Status, get_scheme

    if not isinstance(session, Session):
        with Session.open(session, mode="r+") as s:
            return prelabel_session(s, frames, landmarker=landmarker, detector=detector, refine=refine,
                                    source=source, progress=progress)
    if session.mode != "r+":
        raise ValueError(f"session: {session.path} is open read-only; open it with mode='r+'")
    lmk = get_landmarker(landmarker)
    scheme = get_scheme(session.scheme)
    todo, skipped = _frames_to_label(session, frames)
    fitter = training_fitter(session) if refine else None
    t0 = time.perf_counter()
    src = session.source()
    try:
        def one(k, near):
            return propose(src.read(int(k)), scheme, landmarker=lmk, detector=detector, near=near, fitter=fitter)

        out, none = _propose_frames(todo, one, progress)
    finally:
        src.close()
    seconds = time.perf_counter() - t0
    source = source or f"prelabel:{lmk.name}"
    stale = np.intersect1d(np.asarray(none, dtype=np.int64), session.frames_with(Status.PROPOSED))
    with session.batch():
        if out:
            f = np.fromiter(out, dtype=np.int64)
            session.set_landmarks(f, np.stack([out[k].points for k in f]), status=Status.PROPOSED, source=source)
        if stale.size:  # an earlier proposal where no face is found now
            session.clear(stale, source=source)
    return PrelabelResult(np.fromiter(out, dtype=np.int64), np.asarray(none, dtype=np.int64), skipped,
                          sum(p.refined for p in out.values()), lmk.name, seconds)


def accept_proposals(session, frames=None, *, source) -> np.ndarray:
    """Make proposals ``MANUAL`` (a person checked them): the frames become training data.

    Parameters
    ----------
    session : capture.Session
        Open for writing.
    frames : (K,) array_like of int, optional
        Which frames (default: every proposal); frames that are not proposals are ignored.
    source : str
        Who accepts (``"user:anna"``).

    Returns
    -------
    accepted : (A,) ndarray of int64

    Raises
    ------
    ValueError
        A frame outside the session's frames (nothing is accepted then).
    """
    from facedisk.capture import Status

    proposed = session.frames_with(Status.PROPOSED)
    if frames is not None:
        frames = np.asarray(frames, dtype=np.int64).ravel()
        off = frames[(frames < 0) | (frames >= session.n_frames)]
        if off.size:
            raise ValueError(f"frames: expected 0 <= frame < {session.n_frames}, got {int(off[0])}")
    f = proposed if frames is None else np.intersect1d(frames, proposed)
    if f.size:
        session.set_status(f, Status.MANUAL, source=source)
    return f

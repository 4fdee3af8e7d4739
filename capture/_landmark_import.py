"""Landmarks from files into a session, under the session's rules.

:func:`read_landmark_files` reads a folder of numbered ``.pts`` / ``.ljson`` files or one
CSV; :func:`import_landmarks` writes such landmarks into a :class:`~facedisk.capture.Session`
as a person's work (status ``MANUAL``), refusing to replace different manual or corrected
landmarks unless ``force`` is given: a person's landmarks are never overwritten silently.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["read_landmark_files", "read_landmark_array", "import_landmarks", "manual_clashes", "face_problems"]

#: File formats :func:`read_landmark_files` reads: a folder of .pts, a folder of .ljson, one CSV.
FORMATS = ("pts", "ljson", "csv")


def read_landmark_files(path, *, n_points, format=None, pts_origin=0.0):
    """Numbered landmark files.

    Parameters
    ----------
    path : str or Path
        A folder of ``.pts`` or ``.ljson`` files whose names end in the frame number
        (``frame_00042.pts``), or a CSV file (``frame,x0,y0,...``).
    n_points : int
        Points per frame (the scheme's).
    format : {"pts", "ljson", "csv"}, optional
        Default: ``"csv"`` for a file, else ``"pts"``.
    pts_origin : float, optional
        Origin of ``.pts`` coordinates (see :func:`read_pts`).

    Returns
    -------
    numbers : (K,) int64 ndarray
        The frame numbers, ascending for folders, in file order for a CSV.
    points : (K, n_points, 2) float64 ndarray
    names : list of str
        Where each frame's landmarks came from, for messages.
    """
    from ._landmark_io import read_csv, read_ljson, read_pts
    from ._sources import numbered_files

    path = Path(path)
    fmt = format or ("csv" if path.is_file() else "pts")
    if fmt not in FORMATS:
        raise ValueError(f"format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    if fmt == "csv":
        numbers, points = read_csv(path, n_points=n_points)
        return (np.asarray(numbers, dtype=np.int64), np.asarray(points, dtype=np.float64),
                [f"{path} (frame {n})" for n in numbers])
    files = numbered_files(path, (f".{fmt}",))
    numbers = np.array(sorted(files), dtype=np.int64)
    if fmt == "pts":
        points = [read_pts(files[n], n_points=n_points, origin=pts_origin) for n in numbers]
    else:
        points = [read_ljson(files[n], n_points=n_points) for n in numbers]
    return numbers, np.asarray(points, dtype=np.float64), [str(files[n]) for n in numbers]


def read_landmark_array(path, *, n_frames, n_points):
    """A ``.npy`` array of every frame's landmarks (what ``landmarks export --npy`` writes).

    Parameters
    ----------
    path : str or Path
        An ``(n_frames, n_points, 2)`` float array, row ``k`` the frame index ``k``, NaN where
        a point (or the whole frame) has no landmark; read without pickles.
    n_frames, n_points : int
        The session's frames and points per frame, which the array must match.

    Returns
    -------
    frames : (K,) int64 ndarray
        The frame indices with at least one point, ascending.
    points : (K, n_points, 2) float64 ndarray

    Raises
    ------
    ValueError
        Not one ``.npy`` array (an ``.npz`` archive, another file), another shape, or infinite
        coordinates. A row with some points missing is taken as it is (the tracker trains on
        complete frames only, and says which it leaves out).
    """
    path = Path(path)
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a .npy array ({exc})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive
        arr.close()
        raise ValueError(f"{path}: an .npz archive, not one .npy array (n_frames, n_points, 2)")
    want = (int(n_frames), int(n_points), 2)
    if arr.shape != want or arr.dtype.kind != "f":
        raise ValueError(f"{path}: expected a float array of shape {want} (frames, points, x/y), got "
                         f"{arr.dtype} {arr.shape}")
    arr = np.asarray(arr, dtype=np.float64)
    if np.isinf(arr).any():
        raise ValueError(f"{path}: frames {np.flatnonzero(np.isinf(arr).any(axis=(1, 2)))[:20].tolist()} have "
                         "infinite coordinates (NaN marks a missing point)")
    frames = np.flatnonzero(~np.isnan(arr).all(axis=(1, 2)))
    return frames.astype(np.int64), arr[frames]


def _session_rows(session, numbers, names) -> np.ndarray:
    """The session's frame index of each frame number, or a ValueError naming the first file off it."""
    rows = {int(v): k for k, v in enumerate(session.frame_numbers)}
    out = np.empty(len(numbers), dtype=np.int64)
    for i, (n, name) in enumerate(zip(np.asarray(numbers).tolist(), names)):
        if n not in rows:
            if session.is_image_folder:
                raise ValueError(f"{name}: no frame numbered {n} in the session's image folder")
            raise ValueError(f"{name}: frame {n} is outside the session's frames (0..{session.n_frames - 1})")
        out[i] = rows[n]
    return out


def manual_clashes(session, frames, points, *, atol=1e-3) -> np.ndarray:
    """The frames among ``frames`` whose manual or corrected landmarks differ from ``points``.

    Parameters
    ----------
    session : Session
    frames : (K,) array_like of int
        Frame indices of the session.
    points : (K, P, 2) array_like
    atol : float, optional
        Pixels within which two landmarks are the same.

    Returns
    -------
    clash : (M,) int64 ndarray
    """
    from ._session import PROTECTED

    frames = np.asarray(frames, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    protected = np.isin(session.status[frames], [int(x) for x in PROTECTED])
    old = session.landmarks[frames].astype(np.float64)
    same = np.all(np.isclose(old, points, atol=atol) | (np.isnan(old) & np.isnan(points)), axis=(1, 2))
    return frames[protected & ~same]


def import_landmarks(session, numbers, points, *, names=None, scheme=None, source, force=False):
    """Write landmarks into ``session`` as a person's (status ``MANUAL``).

    The frames written are no longer "to review" (a person's landmarks answer the mark, as an
    edit in napari does).

    Parameters
    ----------
    session : Session
        Opened for writing.
    numbers : (K,) array_like of int
        Frame numbers (``session.frame_numbers``: the file numbers of an image folder,
        else frame indices).
    points : (K, P, 2) array_like
        Landmarks in the session's (or ``scheme``'s) point order.
    names : sequence of str, optional
        Where each came from, for messages (default: ``frame N``).
    scheme : LandmarkScheme, optional
        Set on the session first when it differs (see :meth:`Session.set_scheme`).
    source : str
        Recorded in the session's history with every edit.
    force : bool, optional
        Replace different manual or corrected landmarks (refused otherwise).

    Returns
    -------
    frames : (K,) int64 ndarray
        The session's frame indices written.

    Raises
    ------
    ValueError
        A frame number the session does not have, a face that cannot be one in the session's
        frames (:func:`face_problems`), or (without ``force``) frames whose manual or corrected
        landmarks differ from the imported ones; nothing is written then.
    """
    from ._session import Status

    numbers = np.asarray(numbers, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    names = list(names) if names is not None else [f"frame {n}" for n in numbers]
    frames = _session_rows(session, numbers, names)
    new_scheme = scheme is not None and scheme != session.scheme
    if new_scheme:
        _refuse_relabel(session, scheme)
    _refuse_unusable(session, points, names, numbers)
    clash = np.zeros(0, np.int64) if new_scheme else manual_clashes(session, frames, points)
    if clash.size and not force:
        raise ValueError(f"{session.path}: frames {clash[:20].tolist()} already hold different "
                         "manual/corrected landmarks (use --force to replace them)")
    with session.batch():
        if new_scheme:
            session.set_scheme(scheme, source=source)
        session.set_landmarks(frames, points, status=Status.MANUAL, source=source, force=force)
        answered = np.intersect1d(frames, session.review_frames)
        if answered.size:  # a person's landmarks answer the frame's "to review", as an edit in napari does
            session.clear_review(answered, source=source)
    return frames


#: Points farther than this many image sizes outside the image are refused at import.
FAR_OUTSIDE = 1.0
#: A face whose points lie within this RMS distance (pixels) of their centre is refused: no face at all.
MIN_FACE_RADIUS = 1.0


def _refuse_relabel(session, scheme) -> None:
    """A session holding landmarks keeps its scheme, whatever ``force`` says (it replaces frames only)."""
    held = np.flatnonzero(np.isfinite(session.landmarks).any(axis=(1, 2)))
    if held.size:
        raise ValueError(
            f"{session.path}: holds landmarks of {held.size} frames in the {session.scheme.name} scheme; "
            f"refusing to change it to {scheme.name} (--force only replaces manual frames, never the scheme): "
            "import these files into a new session, or leave --scheme out")


def face_problems(points, frame_size) -> list:
    """Why each face's landmarks cannot be a face in a frame of ``frame_size`` ("" where they can).

    A face may leave the frame in part: a point is refused only farther than :data:`FAR_OUTSIDE`
    image sizes outside it (a wrong origin, scale or file). A face is refused whole when every point
    lies outside the frame or within :data:`MIN_FACE_RADIUS` (RMS, pixels) of one place. Missing
    (NaN) points are left out of all three.

    Parameters
    ----------
    points : (N, P, 2) array_like
        Faces' landmarks, ``(x, y)`` pixels.
    frame_size : (width, height)

    Returns
    -------
    problems : list of str
        One per face: ``""``, or what is wrong ("point 12 at (40, 5000) lies far outside the 96x64
        frame", "all 68 points lie outside the 96x64 frame", "all 68 points lie within a pixel of one
        place").
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim != 3 or pts.shape[2:] != (2,):
        raise ValueError(f"points: expected (N, P, 2), got shape {pts.shape}")
    try:
        w, h = (int(v) for v in frame_size)
    except (TypeError, ValueError):
        raise ValueError(f"frame_size: expected (width, height), got {frame_size!r}") from None
    if w < 1 or h < 1:
        raise ValueError(f"frame_size: expected a positive (width, height), got {frame_size!r}")
    size = np.array([w, h], float)
    known = np.isfinite(pts).all(axis=2)
    with np.errstate(invalid="ignore"):
        far = ((pts < -FAR_OUTSIDE * size) | (pts > (1 + FAR_OUTSIDE) * size)).any(axis=2)
        inside = ((pts >= -0.5) & (pts <= size - 0.5)).all(axis=2)
    filled = np.where(known[..., None], pts, 0.0)
    count = np.maximum(known.sum(axis=1), 1)
    centre = filled.sum(axis=1, keepdims=True) / count[:, None, None]
    radius = np.sqrt(np.where(known, ((filled - centre) ** 2).sum(axis=2), 0.0).sum(axis=1) / count)
    problems = []
    for i in range(len(pts)):
        n = int(known[i].sum())
        if far[i].any():
            j = int(np.argmax(far[i]))
            problems.append(f"point {j} at ({pts[i, j, 0]:g}, {pts[i, j, 1]:g}) lies far outside the {w}x{h} frame")
        elif n and not inside[i].any():
            problems.append(f"all {n} points lie outside the {w}x{h} frame")
        elif n > 1 and radius[i] < MIN_FACE_RADIUS:
            problems.append(f"all {n} points lie within a pixel of one place")
        else:
            problems.append("")
    return problems


def _refuse_unusable(session, points, names, numbers) -> None:
    """Refuse faces :func:`face_problems` finds wrong, naming the first file and how many there are."""
    problems = face_problems(points, session.frame_size)
    bad = [i for i, p in enumerate(problems) if p]
    if bad:
        i = bad[0]
        where = names[i] if names[i].endswith(")") else f"{names[i]} (frame {numbers[i]})"
        raise ValueError(f"{where}: {problems[i]} ({len(bad)} file(s) have such faces; check the file, its "
                         "scheme or --pts-origin); nothing was imported")

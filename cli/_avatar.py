"""``facedisk avatar add | list``: an avatar's A-database into a bundle (its appearance model and CM1).

``avatar add B.h5 DIR --name NAME`` reads the artist's folder: one image per id of the bundle's key
sheet (``ID.png``, any image suffix), with its landmarks in ``ID.pts`` or, when the folder was
annotated in napari (``facedisk annotate DIR``), in the folder's session ``DIR/session.h5``. Every
problem (missing or extra entries, unreadable images, a wrong point count, points off the image) is
found before any work and reported in one error; nothing is written then. The avatar is fitted
(:meth:`facedisk.model.Avatar.from_estimate`) and added to the bundle in place
(:func:`facedisk.model.add_avatar`: atomic, every other group kept); ``--report DIR`` writes its page.

The face options of ``synth`` and ``animate`` (``--face actor|NAME|both``) are here too
(:func:`add_face_option`, :func:`write_faces`), so that ``cli/_synth.py`` stays small.
"""

from __future__ import annotations

from pathlib import Path

from ._args import checked_by, output_folder

#: The session ``facedisk annotate DIR`` keeps beside an image folder's images.
FOLDER_SESSION = "session.h5"
#: Image suffixes an A-database may use (OpenCV reads them).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def register(subparsers):
    """Add ``avatar`` (``add``, ``list``) to ``subparsers``."""
    from facedisk.model import AvatarOptions

    p = subparsers.add_parser("avatar", help="add an avatar (its A-database) to a bundle, list them",
                              description="Avatars: characters the disk drives through CM1 (paper 3.3.4).")
    sub = p.add_subparsers(dest="avatar_command", required=True, metavar="{add,list,report,sample}")
    a = sub.add_parser("add", help="fit an avatar to the artist's A-database and add it to the bundle",
                       description="Read DIR (ID.png + ID.pts per id of 'facedisk keysheet', or a folder annotated "
                                   "with 'facedisk annotate DIR'), fit the avatar's appearance model and CM1, and "
                                   "store them in the bundle under NAME.")
    a.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    a.add_argument("folder", type=Path, metavar="DIR", help="the artist's images and landmarks")
    a.add_argument("--name", required=True, help="the avatar's name (a letter, then letters, digits, _ . -)")
    a.add_argument("--scheme", default=None, metavar="S",
                   help="the avatar's landmark scheme: a name (e.g. toon43) or a .toml/.json file (default: the "
                        "folder session's, else the actor's)")
    a.add_argument("--size", type=checked_by(AvatarOptions, "size"), default=AvatarOptions.size,
                   help="reference-frame size of the avatar's appearance model (default %(default)s)")
    a.add_argument("--cm1", choices=("transfer", "keys"), default=AvatarOptions.cm1,
                   help="CM1 between the anchors: the actor's placed samples carried into the avatar's space through "
                        "the A-database, or the A-database's own key expressions (default %(default)s)")
    a.add_argument("--smoothing", type=_smoothing, default=AvatarOptions.smoothing,
                   help="CM1's TPS smoothing: a number, or 'cv' (default: CM2's)")
    a.add_argument("--report", type=output_folder, default=None, metavar="DIR", help="write the avatar's report page here")
    a.add_argument("--force", action="store_true", help="replace an avatar of the same name")
    a.set_defaults(func=_add)
    s = sub.add_parser("list", help="list a bundle's avatars", description="Print each avatar's figures.")
    s.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    s.set_defaults(func=_list)
    s = sub.add_parser("report", help="write an avatar's report page",
                       description="Write the page of an avatar already in the bundle (what 'avatar add --report' "
                                   "writes): its A-database, CM1's smoothing, the reconstruction, figure 6.")
    s.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    s.add_argument("--name", required=True, help="the avatar")
    s.add_argument("--out", type=output_folder, required=True, metavar="DIR", help="folder to write (created)")
    s.set_defaults(func=_report)
    s = sub.add_parser("sample", help="draw the demo avatar's A-database from a key sheet (standing in for the artist)",
                       description="Draw the demo cartoon (scheme toon43) making each key sheet entry's expression, "
                                   "read from the sample actor's truth file: ID.png + ID.pts in --out.")
    s.add_argument("keysheet", type=Path, metavar="KEYSHEET_DIR", help="a folder written by 'facedisk keysheet'")
    s.add_argument("--truth", type=Path, required=True, metavar="NPZ",
                   help="the sample actor's truth (activations of every frame)")
    s.add_argument("--out", type=output_folder, required=True, metavar="DIR", help="folder to write (created)")
    s.set_defaults(func=_sample)


def _smoothing(text: str):
    if text == "cv":
        return text
    from ._args import finite_float

    v = finite_float(text)
    if v < 0:
        import argparse

        raise argparse.ArgumentTypeError(f"expected a non-negative number or 'cv', got {text!r}")
    return v


# --------------------------------------------------------------------------- avatar add
def _add(args) -> int:
    from facedisk.model import Avatar, a_database_entries, add_avatar, load_bundle

    bundle = load_bundle(args.bundle)
    name = _check_name(args.name)
    if name in bundle.avatars and not args.force:
        raise FileExistsError(f"{args.bundle}: already has an avatar {name!r} (pass --force to replace it)")
    entries = a_database_entries(bundle.disk, bundle.metadata)
    scheme = _scheme(args.scheme, args.folder, bundle)
    images, landmarks, sources = read_a_database(args.folder, [e["id"] for e in entries], scheme)
    by_key = sorted(range(len(entries)), key=lambda i: entries[i]["key"])
    avatar = Avatar.from_estimate(bundle.disk, [images[i] for i in by_key], landmarks[by_key], name=name,
                                  ids=[entries[i]["id"] for i in by_key], scheme=scheme.to_dict(), size=args.size,
                                  cm1=args.cm1, smoothing=args.smoothing, progress=True,
                                  metadata={"folder": str(args.folder), "landmarks_from": sorted(set(sources))})
    add_avatar(args.bundle, avatar, replace=args.force)
    print(f"added avatar {name!r} to {args.bundle}: {len(entries)} A-database samples, {scheme.name} "
          f"({scheme.n_points} points), {avatar.model.n_params} appearance modes, CM1 smoothing {avatar.smoothing:g}")
    if args.report is not None:
        from facedisk.model import write_avatar_report

        print(f"report: {write_avatar_report(args.report, load_bundle(args.bundle), name)}")
    return 0


def _check_name(name: str) -> str:
    from facedisk.model import Avatar

    try:
        return Avatar.check_name(name)
    except ValueError as exc:
        raise ValueError(f"--name: {str(exc).removeprefix('name: ')}") from None


def _scheme(given, folder: Path, bundle):
    """The avatar's scheme: given, else the folder session's, else the actor's (the build's inputs)."""
    from facedisk.capture import Session, get_scheme

    if given is not None:
        return get_scheme(given)
    session = folder / FOLDER_SESSION
    if session.is_file():
        with Session.open(session, "r") as s:
            return get_scheme(s.scheme)
    inputs = list(bundle.metadata.get("inputs") or [])
    return get_scheme(inputs[0].get("scheme", "ibug68") if inputs else "ibug68")


def read_a_database(folder, ids, scheme):
    """The artist's images and landmarks of ``ids`` in ``folder``, every problem found before one error.

    Parameters
    ----------
    folder : Path
        ``ID.<image suffix>`` per id, and ``ID.pts`` or the folder's session (``facedisk annotate``).
    ids : sequence of str
    scheme : LandmarkScheme
        The avatar's (its number of points is checked).

    Returns
    -------
    images : list of (H, W, 3) uint8 ndarray
        In the order of ``ids``.
    landmarks : (n, P, 2) ndarray
    sources : list of str
        Where each entry's landmarks came from (``"pts"`` or ``"session"``).

    Raises
    ------
    ValueError
        Listing every problem: missing images, extra images, unreadable images, missing landmarks, wrong
        point counts, points off their image.
    """
    import numpy as np

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder (the A-database)")
    files = {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES}
    problems: dict[str, list[str]] = {}
    missing = [i for i in ids if i not in files]
    extra = sorted(set(files) - set(ids))
    if missing:
        problems["missing images"] = missing
    if extra:
        problems["extra images (not in the key sheet)"] = extra
    annotated = _session_landmarks(folder, files)
    images, landmarks, sources = [], [], []
    for i in ids:
        if i not in files:
            continue
        img, pts, src = _entry(files[i], annotated.get(i), scheme.n_points, problems)
        images.append(img)
        landmarks.append(pts)
        sources.append(src)
    if problems:
        listed = "; ".join(f"{what}: {', '.join(v)}" for what, v in problems.items())
        raise ValueError(f"{folder}: the A-database is not usable ({sum(map(len, problems.values()))} problem(s)); "
                         f"{listed}. Nothing was written.")
    return images, np.asarray(landmarks, np.float64), sources


def _session_landmarks(folder: Path, files: dict) -> dict:
    """``{id: (P, 2)}`` of the folder session's annotated frames (``facedisk annotate DIR``), ``{}`` without."""
    import numpy as np

    from facedisk.capture import Session, Status

    session = folder / FOLDER_SESSION
    if not session.is_file():
        return {}
    with Session.open(session, "r") as s:
        L = np.asarray(s.landmarks, np.float64)
        status = np.asarray(s.status)
        numbers = np.asarray(s.frame_numbers)
    usable = np.isin(status, [int(Status.MANUAL), int(Status.CORRECTED)]) & np.isfinite(L).all(axis=(1, 2))
    by_number = {int(n): L[k] for k, n in enumerate(numbers) if usable[k]}
    return {stem: by_number[n] for stem in files if (n := _number(stem)) is not None and n in by_number}


def _number(stem: str):
    import re

    m = re.search(r"(\d+)(?!.*\d)", stem)
    return int(m.group(1)) if m else None


def _entry(image_path: Path, annotated, n_points: int, problems: dict):
    """One entry's image and landmarks; its problems are added to ``problems``."""
    import cv2
    import numpy as np

    from facedisk.capture import read_pts

    img = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
    if img is None:
        problems.setdefault("unreadable images", []).append(image_path.name)
    pts_path = image_path.with_suffix(".pts")
    pts, src = None, "pts"
    if pts_path.is_file():
        try:
            pts = read_pts(pts_path)
        except (OSError, ValueError) as exc:
            problems.setdefault("unreadable landmarks", []).append(f"{pts_path.name} ({exc})")
    elif annotated is not None:
        pts, src = annotated, "session"
    else:
        problems.setdefault("missing landmarks (no .pts, not annotated)", []).append(image_path.stem)
    if pts is not None and len(pts) != n_points:
        problems.setdefault(f"wrong point count (the scheme has {n_points})", []).append(
            f"{image_path.stem} has {len(pts)}")
        pts = None
    if pts is not None and img is not None:
        h, w = img.shape[:2]
        if not (np.isfinite(pts).all() and (pts >= -0.5).all() and (pts[:, 0] <= w - 0.5).all()
                and (pts[:, 1] <= h - 0.5).all()):
            problems.setdefault("points off their image", []).append(image_path.stem)
    return img, pts, src


def _report(args) -> int:
    from facedisk.model import load_bundle, write_avatar_report

    bundle = load_bundle(args.bundle)
    if args.name not in bundle.avatars:
        raise ValueError(f"{args.bundle}: has no avatar {args.name!r} (it has: {', '.join(bundle.avatars) or 'none'})")
    print(f"report: {write_avatar_report(args.out, bundle, args.name)}")
    return 0


# --------------------------------------------------------------------------- avatar list
def _list(args) -> int:
    from facedisk.model import load_bundle

    b = load_bundle(args.bundle)
    if not b.avatars:
        print(f"{args.bundle}: no avatars (add one with 'facedisk avatar add {args.bundle} DIR --name NAME')")
    for name, a in b.avatars.items():
        s = a.summary()
        print(f"{name}: {s['n_samples']} A-database samples, scheme {s['scheme']} ({s['n_points']} points), "
              f"{s['n_params']} appearance modes ({100 * s['variance_explained']:.1f}%), frame "
              f"{s['frame'][0]}x{s['frame'][1]} {s['color']}, CM1 {s['cm1']} ({s['cm1_points']} points, smoothing "
              f"{s['cm1_smoothing']:g})")
    return 0


# --------------------------------------------------------------------------- avatar sample
def _sample(args) -> int:
    import json

    import numpy as np

    from facedisk.capture import write_a_database

    from ._args import truth_arrays

    manifest = args.keysheet / "manifest.json"
    try:
        entries = json.loads(manifest.read_text())["entries"]
        ids, frames = [e["id"] for e in entries], [int(e["frame"]) for e in entries]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{manifest}: not a key sheet's manifest ({exc})") from None
    act = truth_arrays(args.truth, ("activations",), option="--truth")["activations"]
    try:
        act = np.asarray(act, np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{args.truth}: not a truth file with 'activations' ({exc})") from None
    if act.ndim != 2:
        raise ValueError(f"{args.truth}: activations of shape {act.shape}; expected (n_frames, n_expressions)")
    if max(frames) >= len(act):
        raise ValueError(f"{args.truth}: has {len(act)} frames, the key sheet names frame {max(frames)}")
    write_a_database(args.out, ids, act[frames])
    print(f"drew the demo avatar's {len(ids)} A-database entries into {args.out} (scheme toon43)")
    return 0


# --------------------------------------------------------------------------- synth/animate --face
def add_face_option(parser) -> None:
    """``--face actor|NAME|both`` on ``synth`` or ``animate``."""
    parser.add_argument("--face", default="actor", metavar="actor|NAME|both",
                        help="the face to make: the actor's (default), an avatar's by name, or both: the actor and "
                             "every avatar side by side")


def faces_of(bundle, which: str) -> list:
    """The faces ``--face`` names (one line of error when the bundle has no such face)."""
    faces = bundle.faces(which)
    if not faces:
        raise ValueError(f"{bundle.path}: holds neither an appearance model nor an avatar: no face to make")
    return faces


def write_faces(faces, xy, out: Path, *, size: int, pts: Path | None = None) -> list[Path]:
    """Synthesize ``faces`` at ``xy`` into ``out`` (side by side); with ``pts``, their landmarks in its pixels.

    With several faces, ``pts`` names one file per face: ``STEM.NAME.pts``.

    Returns
    -------
    written : list of Path
    """
    import cv2
    import numpy as np

    from facedisk.capture import write_pts
    from facedisk.model import side_by_side

    imgs = [f.synthesize(xy, size=(size, size))[0] for f in faces]
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), imgs[0] if len(imgs) == 1 else side_by_side(imgs)):
        raise OSError(f"{out}: could not write the image (is the disk full?)")
    written = [out]
    if pts is not None:
        pts.parent.mkdir(parents=True, exist_ok=True)
        gap = 4  # side_by_side's
        for k, f in enumerate(faces):
            p = pts if len(faces) == 1 else pts.with_name(f"{pts.stem}.{f.name}{pts.suffix}")
            write_pts(p, f.landmarks(xy, size=(size, size))[0] + np.array([k * (size + gap), 0.0]))
            written.append(p)
    return written

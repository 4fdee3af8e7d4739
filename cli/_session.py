"""Session commands: ``devices``, ``record``, ``import``, ``landmarks import|export|accept``.

Heavy imports (numpy, cv2, h5py) happen inside the handlers.
"""

from __future__ import annotations

import sys

from ._args import default_of, finite_float, output_file, output_folder, positive_float, positive_int
from ._prelabel import frame_spec

_PTS_ORIGIN_HELP = ("coordinate of the top-left pixel centre in the .pts files: 0 (default) takes the numbers as "
                    "they are, 1 converts 1-based iBUG/menpo files")


def register(subparsers):
    """Add ``devices``, ``record``, ``import`` and ``landmarks`` to ``subparsers``."""
    from facedisk.capture import Session

    scheme = default_of(Session.create, "scheme")
    p = subparsers.add_parser("devices", help="list V4L2 capture devices and their formats",
                              description="List the V4L2 capture devices (/dev/video*) and the "
                                          "pixel formats, sizes and rates they offer.")
    p.set_defaults(func=_devices)

    p = subparsers.add_parser(
        "record", help="record a V4L2 device into a new session",
        description="Record a V4L2 device to a lossless FFV1 .mkv (else MJPG .avi) beside the "
                    "session, with per-frame timestamps, the asked and granted settings and the "
                    "dropped-frame count. Ctrl-C or SIGTERM stops cleanly.")
    p.add_argument("--device", default="/dev/video0", help="device (default /dev/video0)")
    p.add_argument("--size", default=None, help="WxH to ask for, e.g. 640x480")
    p.add_argument("--fps", type=positive_float, default=None, help="rate to ask for")
    p.add_argument("--fourcc", default=None, help="pixel format to ask for: MJPG, YUYV, ...")
    p.add_argument("--codec", choices=("auto", "ffv1", "mjpg"), default="auto",
                   help="video file codec (auto: FFV1 .mkv, else MJPG .avi)")
    p.add_argument("--frames", type=positive_int, default=None, help="stop after this many frames")
    p.add_argument("--duration", type=positive_float, default=None, help="stop after this many seconds")
    p.add_argument("--scheme", default=scheme, help="landmark scheme (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace an existing session")
    p.add_argument("--out", required=True, help="the session file to write (SESSION.h5)")
    p.set_defaults(func=_record)

    p = subparsers.add_parser(
        "import", help="make a session from a video file or an image folder",
        description="Make a session (SESSION.h5) referencing a video file or a folder of "
                    "images ordered by the trailing number of their names; the frames are "
                    "counted by decoding and the video is referenced with its sha256.")
    p.add_argument("video", help="video file (mp4, avi, mkv, webm, mov) or image folder")
    p.add_argument("session", help="the session file to write (.h5)")
    p.add_argument("--scheme", default=scheme,
                   help="landmark scheme: ibug68, fgnet68, imm58 or a .toml/.json file (default %(default)s)")
    p.add_argument("--fps", type=positive_float, default=None, help="rate of an image folder (default 25)")
    p.add_argument("--force", action="store_true", help="replace an existing session")
    p.add_argument("--allow-truncated", action="store_true",
                   help="accept a video that decodes to fewer frames than its container claims")
    p.set_defaults(func=_import)

    p = subparsers.add_parser("landmarks", help="import or export a session's landmarks",
                              description="Import landmarks into a session or export them.")
    lsub = p.add_subparsers(dest="landmarks_command", metavar="ACTION")
    p.set_defaults(func=lambda args: p.print_help() or 2)
    pi = lsub.add_parser(
        "import", help="import landmark files (status manual)",
        description="Import one landmark file per frame; the frame is the trailing integer of "
                    "each file name (or one CSV, or one .npy array whose row k is frame k). Imported frames "
                    "get status manual. Frames that already "
                    "hold different manual/corrected landmarks are refused unless --force.")
    pi.add_argument("session", help="the session file (.h5)")
    src = pi.add_mutually_exclusive_group(required=True)
    src.add_argument("--pts", metavar="DIR", help="folder of iBUG .pts files")
    src.add_argument("--ljson", metavar="DIR", help="folder of menpo .ljson files")
    src.add_argument("--csv", metavar="FILE", help="a landmark CSV (frame,x0,y0,...)")
    src.add_argument("--npy", metavar="FILE",
                     help="a float [n_frames, n_points, 2] array, NaN where none (what 'export --npy' writes)")
    pi.add_argument("--scheme", default=None,
                    help="scheme of the files (sets the session's while it has no landmarks)")
    pi.add_argument("--pts-origin", type=finite_float, default=0.0, help=_PTS_ORIGIN_HELP)
    pi.add_argument("--source", default=None, help="who made them (default import:DIR)")
    pi.add_argument("--force", action="store_true", help="overwrite manual/corrected frames")
    pi.set_defaults(func=_landmarks_import)
    pe = lsub.add_parser(
        "export", help="export landmarks to .pts files or a .npy array",
        description="Export landmarks: --pts writes frame_NNNNN.pts for each frame with "
                    "landmarks; --npy writes a float32 [n_frames, n_points, 2] array, NaN where none.")
    pe.add_argument("session", help="the session file (.h5)")
    dst = pe.add_mutually_exclusive_group(required=True)
    dst.add_argument("--pts", type=output_folder, metavar="DIR", help="folder to write .pts files into")
    dst.add_argument("--npy", type=output_file(".npy"), metavar="FILE", help=".npy file to write")
    dst.add_argument("--csv", type=output_file(".csv"), metavar="FILE", help="CSV file to write")
    pe.add_argument("--status", default=None,
                    help="only frames with these statuses, comma separated (e.g. manual,corrected)")
    pe.add_argument("--pts-origin", type=finite_float, default=0.0, help=_PTS_ORIGIN_HELP)
    pe.add_argument("--force", action="store_true",
                    help="replace an existing .npy or .csv file, or the .pts files already in the folder")
    pe.set_defaults(func=_landmarks_export)
    pa = lsub.add_parser(
        "accept", help="accept proposed landmarks (status proposed -> manual)",
        description="Mark the proposals of 'facedisk prelabel' on these frames as checked by a person: they "
                    "become manual (training data). Frames that are not proposals are left alone.")
    pa.add_argument("session", help="the session file (.h5)")
    pa.add_argument("--frames", type=frame_spec, required=True, metavar="SPEC",
                    help="'0-99:10,250,300-310' (inclusive ranges, optional step) or 'all'")
    pa.add_argument("--user", default=None, help="who accepts (default: the login name)")
    pa.set_defaults(func=_landmarks_accept)


# --------------------------------------------------------------------------- handlers


def _devices(args):
    from facedisk.capture import list_devices

    devs = list_devices()
    if not devs:
        print("no V4L2 devices found (no /dev/video*)")
        return 0
    for d in devs:
        head = f"{d['path']}: {d['card'] or '?'} ({d['driver'] or '?'})"
        if d.get("error"):
            print(f"{head}: {d['error']}")
            continue
        if not d["capture"]:
            print(f"{head}: not a capture device")
            continue
        print(head)
        for f in d["formats"]:
            print(f"  {f['fourcc']}  {f['description']}")
            for w, h, rates in f["sizes"]:
                r = ", ".join(f"{x:g}" for x in rates) if rates else "?"
                print(f"    {w}x{h} @ {r} fps")
    return 0


def _parse_size(text):
    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size: expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"--size: expected positive sizes, got {text!r}")
    return w, h


def _exists(exc):
    """The library's "session file exists" refusal, in the command line's words."""
    return FileExistsError(f"{exc.path}: the session file exists (pass --force to replace it)")


def _record(args):
    from facedisk.capture import SessionExistsError, record_device

    try:  # (the output is checked before the camera is opened)
        info = record_device(args.device, args.out, size=_parse_size(args.size), fps=args.fps,
                             fourcc=args.fourcc, codec=args.codec, max_frames=args.frames,
                             duration=args.duration, scheme=args.scheme, overwrite=args.force)
    except SessionExistsError as exc:
        raise _exists(exc) from None
    print(f"recorded {info['n_frames']} frames to {info['video']} "
          f"({info['dropped']} dropped), session {args.out}")
    return 0


def _import(args):
    from facedisk.capture import Session, SessionExistsError

    try:
        s = Session.create(args.session, video=args.video, scheme=args.scheme, fps=args.fps,
                           overwrite=args.force, progress=None, allow_truncated=args.allow_truncated)
    except SessionExistsError as exc:
        raise _exists(exc) from None
    with s:
        print(f"{args.session}: {s.n_frames} frames, {s.frame_size[0]}x{s.frame_size[1]}, "
              f"{s.fps:g} fps, scheme {s.scheme.name}, video sha256 {s.video_sha256[:12]}...")
        claimed = s.video_info.get("metadata_frame_count", s.n_frames)
        if s.video_info.get("kind") == "file" and claimed != s.n_frames:
            print(f"note: the container claims {claimed} frames; {s.n_frames} decode "
                  "(the decoded count is used)")
    return 0


def _landmarks_import(args):
    from facedisk.capture import Session, get_scheme, import_landmarks, read_landmark_files

    fmt, where = ("csv", args.csv) if args.csv else ("pts", args.pts) if args.pts else ("ljson", args.ljson)
    if args.pts_origin != 0 and (args.npy or fmt != "pts"):
        raise ValueError(f"--pts-origin: applies to --pts files only, not to {'--npy' if args.npy else '--' + fmt}")
    # The files are read and checked against a reader's view first: bad input never opens the
    # session for writing (no lock taken, the file left as it was).
    with Session.open(args.session) as r:
        scheme = get_scheme(args.scheme) if args.scheme else r.scheme
        if args.npy:
            where = args.npy
            numbers, points, names = _npy_landmarks(r, where, scheme)
        else:
            numbers, points, names = read_landmark_files(where, n_points=scheme.n_points, format=fmt,
                                                         pts_origin=args.pts_origin)
    with Session.open(args.session, mode="r+") as s:
        frames = import_landmarks(s, numbers, points, names=names, scheme=scheme,
                                  source=args.source or f"import:{where}", force=args.force)
    print(f"{args.session}: imported {len(frames)} frames of landmarks ({scheme.name}) from {where}")
    return 0


def _npy_landmarks(session, path, scheme):
    """The frame numbers, points and names of the frames with landmarks in a ``--npy`` array."""
    import numpy as np

    from facedisk.capture import read_landmark_array

    frames, points = read_landmark_array(path, n_frames=session.n_frames, n_points=scheme.n_points)
    return np.asarray(session.frame_numbers)[frames], points, [f"{path} (row {k})" for k in frames]


def _landmarks_accept(args):
    import getpass

    from facedisk.annotate import accept_proposals
    from facedisk.capture import Session

    with Session.open(args.session, mode="r+") as s:
        asked = args.frames(s.n_frames)
        done = accept_proposals(s, asked, source=f"user:{args.user or getpass.getuser()}")
    print(f"{args.session}: accepted {len(done)} proposals as manual"
          + (f" ({len(asked) - len(done)} of the frames asked were not proposals)" if len(done) < len(asked) else ""))
    return 0


def _landmarks_export(args):
    import numpy as np

    from facedisk.capture import Session, write_csv

    _refuse_replacing(args)
    with Session.open(args.session, mode="r") as s:
        lm = np.array(s.landmarks, dtype=np.float32)
        st = np.array(s.status)
        numbers = np.array(s.frame_numbers)
    keep = _exported(lm, st, args.status)
    if args.npy:
        _export_npy(args.npy, lm, keep)
        return 0
    frames = np.flatnonzero(keep)
    if args.csv:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.csv, lm[frames], frames=numbers[frames])
        print(f"{args.csv}: {len(frames)} frames")
        return 0
    _export_pts(args.pts, lm, frames, numbers, origin=args.pts_origin, session=args.session)
    return 0


def _refuse_replacing(args) -> None:
    """Without ``--force``, refuse an export that would replace files (a person's own landmarks, say)."""
    if args.force:
        return
    if args.pts is not None:
        old = sorted(args.pts.glob("*.pts")) if args.pts.is_dir() else []
        if old:
            raise FileExistsError(f"{args.pts}: already holds {len(old)} .pts file(s), such as {old[0].name} "
                                  "(pass --force to write over the ones exported again)")
        return
    path = args.npy or args.csv
    if path.exists():
        raise FileExistsError(f"{path}: exists (pass --force to replace it)")


def _exported(lm, status, wanted):
    """``(n_frames,)`` bool: the frames with landmarks whose status is one of ``wanted`` (``--status``, comma
    separated names; None: any status but none)."""
    import numpy as np

    from facedisk.capture import Status

    if wanted:
        try:
            chosen = [Status[x.strip().upper()] for x in wanted.split(",") if x.strip()]
        except KeyError as exc:
            raise ValueError(f"--status: unknown status {exc.args[0]!r}; expected some of "
                             f"{', '.join(x.name.lower() for x in Status)}") from None
        keep = np.isin(status, [int(w) for w in chosen])
    else:
        keep = status != Status.NONE
    return keep & ~np.all(np.isnan(lm), axis=(1, 2))


def _export_npy(path, lm, keep):
    """Every frame's landmarks in one ``.npy`` (NaN but the ``keep`` frames), written whole or not at all."""
    from pathlib import Path

    import numpy as np

    from facedisk.capture import remove_stale_temp, temp_path

    out = np.full_like(lm, np.nan)
    out[keep] = lm[keep]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temp(path.parent)
    tmp = temp_path(path, ".npy")
    try:
        np.save(tmp, out, allow_pickle=False)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    print(f"{path}: {out.shape} float32, {int(keep.sum())} frames with landmarks")


def _export_pts(folder, lm, frames, numbers, *, origin, session):
    """One ``.pts`` file per frame of ``frames`` in ``folder``, named by its file number; frames with some
    points missing are refused first (``.pts`` cannot store them)."""
    from pathlib import Path

    import numpy as np

    from facedisk.capture import write_pts

    partial = [int(k) for k in frames if np.isnan(lm[k]).any()]
    if partial:
        raise ValueError(f"{session}: frames {partial[:20]} have some missing points, which "
                         ".pts cannot store (export them with --npy or --csv)")
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    width = max(5, len(str(int(numbers.max()) if len(numbers) else 0)))
    for k in frames:
        write_pts(d / f"frame_{int(numbers[k]):0{width}d}.pts", lm[k], origin=origin)
    print(f"{d}: wrote {len(frames)} .pts files", file=sys.stdout)

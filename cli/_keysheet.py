"""``facedisk keysheet``: what an artist needs to draw an avatar's A-database (paper 3.2.2).

For every key expression of a bundle (neutral, every dominant direction's extreme, the other key
expressions: :func:`facedisk.model.a_database_entries`, in the order to work), the folder gets::

    actor/ID.png   the actor's frame, decoded from the session video the bundle's provenance names,
                   cropped round the face
    actor/ID.pts   its landmarks, in that PNG's pixels
    synth/ID.png   the face the bundle synthesizes for it
    contact_sheet.png, contact_sheet.pdf   a printable A4 page of all of them
    manifest.json  {"bundle", "entries": [{"id", "kind", "session", "frame", "image", "landmarks",
                   "synthesized", "direction", "disk_xy", "angle_deg"}]}

The artist draws ``ID.png`` (and its ``ID.pts``, or annotates the folder with ``facedisk annotate``) for
every id; ``facedisk avatar add`` reads them.
"""

from __future__ import annotations

import json
from pathlib import Path

from ._args import output_folder

#: Margin round the face's landmarks in the actor's crops, as a share of the face's larger side.
CROP_MARGIN = 0.35
#: Side of the synthesized faces (pixels).
SYNTH_SIZE = 256


def register(subparsers):
    """Add ``keysheet`` to ``subparsers``."""
    p = subparsers.add_parser(
        "keysheet", help="write the key expressions an artist redraws for an avatar (the A-database)",
        description="Write, for every key expression of the bundle (neutral, each direction's extreme, the "
                    "others), the actor's frame (PNG), its landmarks (.pts, in the PNG's pixels), the "
                    "synthesized face, a printable contact sheet and manifest.json, in the order to work.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--out", type=output_folder, required=True, metavar="DIR", help="folder to write (created)")
    p.add_argument("--session", type=Path, action="append", default=None, metavar="SESSION.h5",
                   help="the session file(s) the bundle was built from, in build order, when they have moved "
                        "since (default: the paths its provenance records)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from facedisk.model import a_database_entries, load_bundle

    bundle = load_bundle(args.bundle)
    if bundle.model is None:
        raise ValueError(f"{args.bundle}: holds no appearance model, cannot synthesize the key expressions")
    entries = a_database_entries(bundle.disk, bundle.metadata)
    sessions = _sessions(args.bundle, bundle.metadata, args.session, entries)
    manifest = write_key_sheet(args.out, bundle, entries, sessions)
    print(f"wrote {len(manifest['entries'])} key expressions to {args.out} (manifest.json, contact_sheet.png); "
          f"draw ID.png + ID.pts for each id, then: facedisk avatar add {args.bundle} DRAWN_DIR --name NAME")
    return 0


def _sessions(bundle_path: Path, metadata: dict, given, entries) -> list[Path]:
    """The session files of the build, checked before any work: given, or from the provenance."""
    inputs = list(metadata.get("inputs") or [])
    if any(e["session"] is None or e["frame"] is None for e in entries):
        raise ValueError(f"{bundle_path}: its metadata does not say which session frame each key expression is "
                         "(a bundle built outside 'facedisk build'); no key sheet can be decoded")
    paths = [Path(p) for p in given] if given else [Path(i["path"]) for i in inputs]
    need = sorted({int(e["session"]) for e in entries})
    if need and need[-1] >= len(paths):
        raise ValueError(f"{bundle_path}: key expressions come from session {need[-1]}, but "
                         f"{len(paths)} session file(s) are known (--session)")
    out = []
    for i, p in enumerate(paths):
        if i in need and not p.is_file():
            beside = bundle_path.parent / p.name
            if not beside.is_file():
                raise FileNotFoundError(f"{p}: the bundle's session {i} is not there (nor beside the bundle); "
                                        "pass --session PATH")
            p = beside
        out.append(p)
    _warn_changed(out, inputs, need)
    return out


def _warn_changed(paths, inputs, need) -> None:
    """A note when a session's video is not the one the bundle was built from (its frames would differ)."""
    from facedisk.capture import Session

    for i in need:
        want = inputs[i].get("video_sha256") if i < len(inputs) else None
        with Session.open(paths[i], "r") as s:
            got = s.video_sha256
        if want and got != want:
            print(f"facedisk keysheet: note: {paths[i]}'s video is not the one the bundle was built from "
                  f"(sha256 {str(got)[:12]}... vs {want[:12]}...): its frames may not be the key expressions")


def write_key_sheet(directory, bundle, entries, sessions) -> dict:
    """Write the key sheet of ``entries`` (:func:`facedisk.model.a_database_entries`) into ``directory``.

    Returns
    -------
    manifest : dict
        What ``manifest.json`` holds.
    """
    import cv2

    from facedisk.capture import write_pts
    from facedisk.model import contact_sheet

    frames = _actor_frames(entries, sessions)  # a wrong session fails here, before any folder is made
    out = Path(directory)
    (out / "actor").mkdir(parents=True, exist_ok=True)
    (out / "synth").mkdir(exist_ok=True)
    rows, crops = [], []
    actor = bundle.face("actor")
    for e in entries:
        image, pts = _crop(*frames[(int(e["session"]), int(e["frame"]))])
        synth = actor.model.render(bundle.disk.params[e["row"]], size=(SYNTH_SIZE, SYNTH_SIZE))
        names = {"image": f"actor/{e['id']}.png", "landmarks": f"actor/{e['id']}.pts",
                 "synthesized": f"synth/{e['id']}.png"}
        for name, img in (("image", image), ("synthesized", synth)):
            if not cv2.imwrite(str(out / names[name]), img):
                raise OSError(f"{out / names[name]}: could not write the image")
        write_pts(out / names["landmarks"], pts)
        crops.append(image)
        rows.append({"id": e["id"], "kind": e["kind"], "session": int(e["session"]), "frame": int(e["frame"]),
                     **names, "direction": e["direction"] if e["direction"] >= 0 else None, "disk_xy": e["xy"],
                     "angle_deg": e["angle_deg"]})
    manifest = {"bundle": str(bundle.path), "n_points": int(bundle.model.n_points), "entries": rows}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    fig = contact_sheet(crops, [_label(r) for r in rows],
                        title=f"Key sheet of {Path(str(bundle.path)).name}: draw each id as ID.png (+ ID.pts)")
    for suffix in (".png", ".pdf"):
        fig.savefig(out / f"contact_sheet{suffix}")
    return manifest


def _label(row: dict) -> str:
    if row["direction"] is not None:
        return f"{row['id']}\ndirection {row['direction']} (rim, {row['angle_deg']:.0f} deg)"
    if row["angle_deg"] is None:
        return f"{row['id']}\nneutral (centre)"
    r = (row["disk_xy"][0] ** 2 + row["disk_xy"][1] ** 2) ** 0.5
    return f"{row['id']}\nkey (r {r:.2f}, {row['angle_deg']:.0f} deg)"


def _actor_frames(entries, sessions) -> dict:
    """``{(session, frame): (image, landmarks)}`` decoded from each session's video, in frame order."""
    import numpy as np

    from facedisk.capture import Session

    out = {}
    for i, path in enumerate(sessions):
        want = sorted({int(e["frame"]) for e in entries if int(e["session"]) == i})
        if not want:
            continue
        with Session.open(path, "r") as s:
            L = np.asarray(s.landmarks, np.float64)
            if want[-1] >= len(L):
                raise ValueError(f"{path}: has {len(L)} frames, but the bundle's key expressions of session {i} "
                                 f"include frame {want[-1]}: not the session it was built from (--session)")
            src = s.source()
            try:
                for f in want:
                    if not np.isfinite(L[f]).all():
                        raise ValueError(f"{path}: frame {f} (a key expression) has no landmarks any more")
                    out[(i, f)] = (src.read(f), L[f])
            finally:
                src.close()
    return out


def _crop(image, points):
    """The face's part of ``image`` (its landmarks' box, with :data:`CROP_MARGIN`) and the points in it."""
    import numpy as np

    lo, hi = points.min(0), points.max(0)
    m = CROP_MARGIN * float((hi - lo).max())
    h, w = image.shape[:2]
    x0, y0 = (int(max(0, np.floor(v - m))) for v in lo)
    x1, y1 = int(min(w, np.ceil(hi[0] + m) + 1)), int(min(h, np.ceil(hi[1] + m) + 1))
    return np.ascontiguousarray(image[y0:y1, x0:x1]), points - (x0, y0)

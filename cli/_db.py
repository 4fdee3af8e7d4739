"""``facedisk db create | add | refresh | show | include | exclude | report``: the curated expression database.

The database (:class:`facedisk.capture.Database`) holds every frame of its sessions with the
quality gates' values (:func:`facedisk.model.run_gates`) and a person's overrides; ``facedisk
build DB.h5`` builds from its included frames.
"""

from __future__ import annotations

import json
from pathlib import Path

from ._args import nonnegative_int, output_folder, positive_float, positive_int
from ._cluster import add_cluster_options, cluster_map
from ._gui import add_screenshot_option

#: Gate thresholds the command line sets: option, GateOptions field, type, help.
_GATE_OPTIONS = (
    ("--min-confidence", "min_confidence", positive_float, "tracked frames below this confidence are out"),
    ("--outside-margin", "outside_margin", positive_float,
     "points outside the image up to this many inter-ocular distances are clamped; beyond, the frame is out"),
    ("--occlusion", "occlusion", positive_float, "occlusion score above which a frame is out"),
    ("--blur", "blur", positive_float, "blur z-score above which a frame is out"),
    ("--pose", "pose", positive_float, "share of the pose tolerance above which a frame is out"),
    ("--lighting", "lighting", positive_float, "lighting z-score above which a frame is flagged"),
    ("--duplicate-max", "duplicate_max", positive_int, "frames kept per cell of near-identical frames"),
)
#: The work ``--workers`` / ``--scheduler`` spread (create, add, refresh).
_MEASURE = "measure the frames for the gates"


def register(subparsers):
    """Add ``db`` and its subcommands to ``subparsers``."""
    p = subparsers.add_parser("db", help="the curated expression database: quality gates, overrides, report",
                              description="Curate the frames of sessions: every frame measured and passed "
                                          "through the quality gates (status, confidence, outside, occlusion, "
                                          "blur, pose, lighting, duplicate), a person's include/exclude on top; "
                                          "'facedisk build DB.h5' builds from the included frames.")
    sub = p.add_subparsers(dest="db_command", metavar="SUBCOMMAND", required=True)
    c = sub.add_parser("create", help="make a database over sessions and apply the default gates")
    c.add_argument("db", type=Path, metavar="DB.h5")
    c.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.h5")
    c.add_argument("--force", action="store_true", help="replace an existing database")
    _add_report(c)
    _add_gate_options(c)
    add_cluster_options(c, what=_MEASURE)
    c.set_defaults(func=_create)
    a = sub.add_parser("add", help="add a session to a database")
    a.add_argument("db", type=Path, metavar="DB.h5")
    a.add_argument("session", type=Path, metavar="SESSION.h5")
    _add_report(a)
    add_cluster_options(a, what=_MEASURE)
    a.set_defaults(func=_add)
    r = sub.add_parser("refresh", help="re-measure sessions that changed (a person's overrides are kept)")
    r.add_argument("db", type=Path, metavar="DB.h5")
    _add_report(r)
    _add_gate_options(r, defaults=False)
    add_cluster_options(r, what=_MEASURE)
    r.set_defaults(func=_refresh)
    s = sub.add_parser("show", help="counts per gate (or every frame's decision, --json)")
    s.add_argument("db", type=Path, metavar="DB.h5")
    s.add_argument("--json", action="store_true", help="print JSON: frames, gates, sessions")
    s.set_defaults(func=_show)
    for name, include in (("include", True), ("exclude", False), ("reset", None)):
        o = sub.add_parser(name, help={True: "include frames whatever the gates say (kept across refreshes)",
                                       False: "exclude frames whatever the gates say (reason: manual)",
                                       None: "drop a person's include/exclude: the gates decide again"}[include])
        o.add_argument("db", type=Path, metavar="DB.h5")
        o.add_argument("--frames", required=True, metavar="SPEC", help="frames, e.g. 3,10-20 (ranges inclusive)")
        o.add_argument("--session", default=None, metavar="S",
                       help="the session (path, file name or number) when the database has several")
        o.add_argument("--by", default="user", help="who decides (default %(default)s)")
        o.set_defaults(func=_override, include=include)
    v = sub.add_parser("review", help="walk the excluded frames by reason in napari; include/exclude with a key",
                       description="Open the database in napari: the frame with its landmarks, the gate values, a "
                                   "filter (excluded, one reason, included, all); keys b/n walk, i include, "
                                   "x exclude, u back to the gates (saved at once).")
    v.add_argument("db", type=Path, metavar="DB.h5")
    v.add_argument("--filter", default="excluded", help="frames walked first: excluded, a reason, included or "
                                                        "all (default %(default)s)")
    add_screenshot_option(v)
    v.set_defaults(func=_review)
    w = sub.add_parser("report", help="write the database's report (HTML + JSON)")
    w.add_argument("db", type=Path, metavar="DB.h5")
    w.add_argument("--out", type=output_folder, required=True, metavar="DIR")
    w.add_argument("--thumbnails", type=nonnegative_int, default=8, help="thumbnails per gate (default %(default)s)")
    w.set_defaults(func=_report)


def _add_report(p) -> None:
    p.add_argument("--report", type=output_folder, default=None, metavar="DIR", help="also write the report into this folder")


def _add_gate_options(p, *, defaults: bool = True) -> None:
    from facedisk.model import GateOptions

    for flag, field, kind, text in _GATE_OPTIONS:
        if defaults:
            p.add_argument(flag, dest=field, type=kind, default=getattr(GateOptions, field),
                           help=text + " (default %(default)s)")
        else:
            p.add_argument(flag, dest=field, type=kind, default=None, help=text + " (default: the database's)")
    p.add_argument("--lighting-excludes", action="store_true", default=None if not defaults else False,
                   help="exclude lighting outliers too (default: flag them only)")


def _options(args, base=None):
    """GateOptions from the command line over ``base`` (the database's)."""
    from dataclasses import replace

    from facedisk.model import GateOptions

    given = {f: getattr(args, f) for _, f, _, _ in _GATE_OPTIONS if getattr(args, f, None) is not None}
    if getattr(args, "lighting_excludes", None) is not None:
        given["lighting_excludes"] = bool(args.lighting_excludes)
    return replace(base or GateOptions(), **given)


def _create(args) -> int:
    from facedisk.capture import Database

    with cluster_map(args) as map_chunks:
        db = Database.create(args.db, args.sessions, options=_options(args), overwrite=args.force,
                             map_chunks=map_chunks)
    return _done(db, args.report, f"wrote {db.path}")


def _add(args) -> int:
    from facedisk.capture import Database

    db = Database.open(args.db)
    with cluster_map(args) as map_chunks:
        db.add(args.session, map_chunks=map_chunks)
    db.save()
    return _done(db, args.report, f"added {args.session} to {db.path}")


def _refresh(args) -> int:
    from facedisk.capture import Database

    db = Database.open(args.db, check=False)
    with cluster_map(args) as map_chunks:
        changed = db.refresh(map_chunks=map_chunks)
    db.apply_gates(_options(args, db.options))
    db.save()
    what = ", ".join(Path(c["path"]).name for c in changed) or "no session changed"
    return _done(db, args.report, f"refreshed {db.path} ({what}; overrides kept)")


def _done(db, report, line: str) -> int:
    print(summary_text(db.summary()))
    print(line)
    if report is not None:
        print(f"report: {_write_report(db, report)}")
    return 0


def _show(args) -> int:
    from facedisk.capture import Database

    s = Database.open(args.db).summary()
    print(json.dumps(s, indent=1) if args.json else summary_text(s))
    return 0


def _override(args) -> int:
    from facedisk.capture import Database, parse_frames

    db = Database.open(args.db)
    idx = db.session_index(_session_arg(args.session))
    frames = parse_frames(args.frames, db.sessions[idx]["n_frames"])
    db.set_override(db.rows_of(frames, session=idx), args.include, source=args.by)
    db.save()
    verb = {True: "included", False: "excluded", None: "reset"}[args.include]
    print(f"{verb} {len(frames)} frame(s) of {Path(db.sessions[idx]['path']).name} in {db.path}; "
          f"{int(db.arrays['included'].sum())} of {len(db.arrays['included'])} frames included")
    return 0


def _session_arg(text):
    if text is None:
        return None
    return int(text) if text.isdigit() else text


def _review(args) -> int:
    from facedisk.annotate import open_database

    from ._gui import check_screenshot_path, import_napari, show

    check_screenshot_path(args.screenshot)
    napari = import_napari()
    viewer, widget = open_database(args.db, show=True, filter=args.filter)
    return show(napari, viewer, setup=widget.show_row, screenshot=args.screenshot, size=(1300, 760),
                close=widget.review.close)


def _report(args) -> int:
    from facedisk.capture import Database

    print(f"report: {_write_report(Database.open(args.db), args.out, n_thumbs=args.thumbnails)}")
    return 0


def _write_report(db, directory, *, n_thumbs: int = 8):
    from facedisk.capture import write_database_report

    return write_database_report(db, directory, n_thumbs=n_thumbs)


def summary_text(s: dict) -> str:
    """Human-readable lines of :meth:`Database.summary`."""
    lines = [f"database: {s['path']}  (schema {s['schema_version']})",
             f"sessions: {len(s['sessions'])}  frames: {s['n_frames']}  included: {s['n_included']}  "
             f"clamped (a point a little outside, kept): {s['n_clamped']}  overrides: {s['n_overrides']}"]
    for g in s["gates"]:
        th = g["threshold"]
        th = "" if th is None else f"  (threshold {json.dumps(th)})"
        lines.append(f"  {g['name']:<11s} {g['count']:6d}{'' if g['excludes'] else '  flagged only'}{th}")
    return "\n".join(lines)



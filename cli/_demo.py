"""``facedisk demo``: the README's main job, on the shipped sample actor.

It runs the same stable command chain a user runs by hand::

    facedisk import sample_videos/sample_actor.mp4 OUT/session.h5
    facedisk landmarks import OUT/session.h5 --pts sample_videos/bootstrap
    facedisk track OUT/session.h5
    facedisk landmarks export OUT/session.h5 --npy OUT/tracked.npy
    facedisk report-track OUT/session.h5 --out OUT/report/tracking --truth TRUTH.npz
    facedisk build OUT/session.h5 --out OUT/bundle.h5 --report OUT/report
    facedisk keysheet OUT/bundle.h5 --out OUT/keysheet
    facedisk avatar sample OUT/keysheet --truth TRUTH.npz --out OUT/avatar_toon
    facedisk avatar add OUT/bundle.h5 OUT/avatar_toon --name toon --scheme toon43 --report OUT/report/avatar_toon
    facedisk inspect OUT/bundle.h5 --json
    facedisk synth OUT/bundle.h5 --at X,Y --out OUT/face.png
    facedisk synth OUT/bundle.h5 --at X,Y --face both --out OUT/faces.png
    facedisk animate OUT/bundle.h5 --path ... --face both --out OUT/clip.mp4

the tracking report scoring the tracked landmarks against the sample's exact ground truth.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ._args import positive_int


def shipped_sample() -> Path:
    """The sample actor's folder inside the installed package (``facedisk/sample_videos``)."""
    from importlib.resources import files

    return Path(str(files("facedisk") / "sample_videos"))


def register(subparsers):
    """Add ``demo`` to ``subparsers``."""
    p = subparsers.add_parser(
        "demo",
        help="run the whole pipeline on the shipped sample actor",
        description=(
            "Import the sample actor, bootstrap from its 20 annotated frames, track the "
            "video, build the control disk and its report, synthesize a still and an "
            "animation. Everything is written under --out."
        ),
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default: %(default)s)")
    p.add_argument("--sample", type=Path, default=None,
                   help="sample actor folder (default: the one shipped in the package)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="tracking processes, 1 or more: the meaning of 'facedisk track --workers' (default: its default)")
    p.add_argument("--force", action="store_true", help="replace an existing session in --out")
    p.set_defaults(func=_run)


def _step(title: str, argv: list[str]) -> None:
    """Run ``facedisk ARGV``; its failure is re-raised naming the step (one line from ``main``)."""
    from ._main import parse, run

    print(f"\n== {title}\n$ facedisk {' '.join(argv)}", flush=True)
    t0 = time.perf_counter()
    try:
        run(parse(argv))
    except (OSError, ValueError) as exc:  # main prints either as one line; keep which it was
        kind = OSError if isinstance(exc, OSError) else ValueError
        raise kind(f"step '{title}' (facedisk {argv[0]}): {exc}") from None
    print(f"   ({time.perf_counter() - t0:.1f} s)", flush=True)


def _tracking_figures(report_json: Path) -> dict:
    """The tracking report's error figures against the truth (tracked frames)."""
    r = json.loads(report_json.read_text())
    tracked = r["nme"]["per_status"]["TRACKED"]
    return {
        "tracked_frames": tracked["n"],
        "nme_mean_percent": tracked["mean"],
        "nme_median_percent": tracked["median"],
        "nme_max_percent": tracked["max"],
        "normaliser": r["nme"]["normaliser"],
        "confidence_error_spearman": r["nme"]["spearman"]["rho"],
    }


def _avatar_steps(out: Path, bundle: Path, truth: Path) -> None:
    """The avatar side: the key sheet, the demo cartoon's A-database drawn from the truth, the avatar added."""
    keys, art = out / "keysheet", out / "avatar_toon"
    _step("write the key sheet an artist redraws", ["keysheet", str(bundle), "--out", str(keys)])
    _step("draw the demo avatar's A-database from the key frames' truth (standing in for the artist)",
          ["avatar", "sample", str(keys), "--truth", str(truth), "--out", str(art)])
    _step("add the avatar: its appearance model and CM1", ["avatar", "add", str(bundle), str(art), "--name", "toon",
                                                            "--scheme", "toon43", "--report",
                                                            str(out / "report" / "avatar_toon")])


def _run(args) -> int:
    from facedisk.capture import check_replaceable

    sample: Path = args.sample if args.sample is not None else shipped_sample()
    video = sample / "sample_actor.mp4"
    truth = sample / "sample_actor_truth.npz"
    boot = sample / "bootstrap"
    for need in (video, truth, boot):
        if not need.exists():
            raise FileNotFoundError(f"{need}: the sample actor is incomplete (regenerate with 'facedisk sample-actor')")
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    session = out / "session.h5"
    if session.exists():
        if not args.force:
            raise FileExistsError(f"{session} exists: pass --force to replace it, or choose another --out")
        check_replaceable(session, overwrite=True)  # a session, never a bundle or a database of that name
        session.unlink()
    t0 = time.perf_counter()
    _step("import the video", ["import", str(video), str(session)])
    _step("bootstrap annotations", ["landmarks", "import", str(session), "--pts", str(boot), "--scheme", "ibug68"])
    track = ["track", str(session)]
    if args.workers:
        track += ["--workers", str(args.workers)]
    _step("track the video from the annotated frames", track)
    _step("export the tracked landmarks", ["landmarks", "export", str(session), "--npy", str(out / "tracked.npy"),
                                           "--force"])  # (the demo's own file, replaced with the session)
    tracking_report = out / "report" / "tracking"
    _step("report on the tracking, against the exact ground truth",
          ["report-track", str(session), "--out", str(tracking_report), "--truth", str(truth)])
    print("   tracking against the exact ground truth:",
          json.dumps(_tracking_figures(tracking_report / "report.json")))
    bundle = out / "bundle.h5"
    _step("build the control disk", ["build", str(session), "--out", str(bundle), "--report", str(out / "report")])
    _step("name the directions from the sample's truth (figure 8)", ["label", str(bundle), "--from-truth", str(truth)])
    _avatar_steps(out, bundle, truth)
    _step("inspect the bundle", ["inspect", str(bundle), "--json"])
    _step("synthesize a still", ["synth", str(bundle), "--at", "0.6,0.2", "--out", str(out / "face.png")])
    _step("synthesize both faces at one point (figure 6)", ["synth", str(bundle), "--at", "0.6,0.2", "--face", "both",
                                                              "--out", str(out / "faces.png")])
    path = "0,0:0.9,0:0,0.9:-0.9,0:0,-0.9:0,0"
    _step("animate both faces along a path across the disk",
          ["animate", str(bundle), "--path", path, "--face", "both", "--out", str(out / "clip.mp4")])
    print(f"\ndemo finished in {time.perf_counter() - t0:.0f} s; open {out / 'report' / 'index.html'} "
          f"(and {tracking_report / 'index.html'}, {out / 'report' / 'avatar_toon' / 'index.html'})")
    return 0

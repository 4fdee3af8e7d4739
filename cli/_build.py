"""``facedisk build | inspect | synth | animate``: the control disk from sessions, and faces from it.

Heavy imports (numpy, h5py, OpenCV, matplotlib) happen inside the handlers.
"""

from __future__ import annotations

from pathlib import Path


def parse_point(text: str, name: str = "--at"):
    """``"X,Y"`` -> ``(x, y)`` floats; a ValueError naming the option otherwise."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"{name}: expected a disk point X,Y (e.g. 0.6,0.2), got {text!r}") from None
    return x, y


def parse_points(text: str, name: str = "--path", *, min_points: int = 2):
    """``"X1,Y1:X2,Y2:..."`` (``;`` also separates) -> a list of ``(x, y)``."""
    pts = [parse_point(p, name) for p in text.replace(";", ":").split(":") if p.strip()]
    if len(pts) < min_points:
        count = {1: "one point", 2: "two points"}.get(min_points, f"{min_points} points")
        raise ValueError(f"{name}: expected at least {count} X1,Y1:X2,Y2, got {text!r}")
    return pts


def register(subparsers):
    """Add ``build``, ``inspect``, ``synth`` and ``animate`` to ``subparsers``."""
    p = subparsers.add_parser(
        "build",
        help="build the control disk and model bundle from sessions",
        description=(
            "Fit the appearance model to every frame with landmarks (manual, tracked or corrected) of the "
            "sessions, build the control disk (neutral, hull, dominant directions, optimal tour, TPS mapping), "
            "and write one bundle file and, with --report, an HTML report."
        ),
    )
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.h5", help="session files")
    p.add_argument("--out", type=Path, required=True, metavar="BUNDLE.h5",
                   help="bundle to write (an existing bundle is replaced; any other file is never overwritten)")
    p.add_argument("--report", type=Path, default=None, metavar="DIR", help="write the report into this folder")
    p.add_argument("--neutral-frame", type=int, default=None, metavar="N",
                   help="frame of the first session showing the neutral face (default: the densest sample)")
    p.add_argument("--k", type=int, default=8, help="appearance dimensions of the hull (default 8)")
    p.add_argument("--size", type=int, default=96, help="reference frame size of the appearance model (default 96)")
    p.add_argument("--grey", action="store_true", help="grey textures (default: colour)")
    p.add_argument("--n-key", type=int, default=27, help="number of key expressions (default 27)")
    p.add_argument("--bandwidth", type=float, default=None, help="mean-shift bandwidth in radians (default: data rule)")
    p.add_argument("--truth", type=Path, default=None, metavar="NPZ",
                   help="known activations of the first session's frames, for the report (default: "
                        "<video>_truth.npz beside the video when present)")
    p.add_argument("--no-claim", action="store_true",
                   help="skip measuring the key-expression claim on images (two small extra models)")
    p.set_defaults(func=_build)

    p = subparsers.add_parser("inspect", help="print a bundle's figures",
                              description="Print the dimensions, variance shares, hull, directions, tour, its cost "
                                          "and optimality gap, and timings of a bundle.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_inspect)

    p = subparsers.add_parser("synth", help="synthesize the face at a disk point",
                              description="Synthesize the face at a point (x, y) of the unit disk.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--at", required=True, metavar="X,Y", help="disk point, e.g. 0.6,0.2")
    p.add_argument("--out", type=Path, required=True, metavar="FACE.png", help="image to write (.png, .jpg)")
    p.add_argument("--size", type=int, default=256, help="output height and width in pixels (default 256)")
    p.set_defaults(func=_synth)

    p = subparsers.add_parser("animate", help="synthesize frames along a path through the disk",
                              description="Synthesize frames along straight segments between disk points and "
                                          "write an mp4 or a gif.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--path", required=True, metavar="X1,Y1:X2,Y2:...", help="waypoints")
    p.add_argument("--out", type=Path, required=True, metavar="CLIP.mp4", help=".mp4 or .gif")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second (default 25)")
    p.add_argument("--frames-per-segment", type=int, default=25, help="frames per segment (default 25)")
    p.add_argument("--size", type=int, default=256, help="frame height and width in pixels (default 256)")
    p.set_defaults(func=_animate)


def _build(args) -> int:
    from facedisk.capture._build import build_bundle, summary_text

    res = build_bundle(args.sessions, args.out, report=args.report, neutral_frame=args.neutral_frame, k=args.k,
                       size=args.size, color="grey" if args.grey else "rgb", n_key=args.n_key,
                       bandwidth=args.bandwidth, truth=args.truth, claim=not args.no_claim)
    print(summary_text(res["summary"]))
    print(f"wrote {res['bundle']}")
    if res["report"]:
        print(f"report: {res['report']}")
    return 0


def _inspect(args) -> int:
    from facedisk.model import load_bundle

    from facedisk.capture._build import dumps, summary_text

    s = load_bundle(args.bundle).summary()
    print(dumps(s) if args.json else summary_text(s))
    return 0


def _synth(args) -> int:
    import cv2

    from facedisk.model import load_bundle

    x, y = parse_point(args.at)
    if args.size < 16:
        raise ValueError(f"--size: expected at least 16 pixels, got {args.size}")
    b = load_bundle(args.bundle)
    face = b.synthesize([x, y], size=(args.size, args.size))[0]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(args.out), face):
        raise OSError(f"{args.out}: could not write the image (unknown extension?)")
    r = (x * x + y * y) ** 0.5
    print(f"wrote {args.out} (disk point {x:g},{y:g}{', projected on the rim' if r > 1 else ''})")
    return 0


def _animate(args) -> int:
    from facedisk.model import load_bundle

    pts = parse_points(args.path)
    if args.frames_per_segment < 1:
        raise ValueError(f"--frames-per-segment: expected a positive integer, got {args.frames_per_segment}")
    if args.size < 16:
        raise ValueError(f"--size: expected at least 16 pixels, got {args.size}")
    b = load_bundle(args.bundle)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    b.animate(pts, args.out, fps=args.fps, frames_per_segment=args.frames_per_segment, size=(args.size, args.size))
    n = (len(pts) - 1) * args.frames_per_segment + 1
    print(f"wrote {args.out} ({n} frames at {args.fps:g} fps)")
    return 0

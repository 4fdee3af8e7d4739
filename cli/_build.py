"""``facedisk build | inspect``: the control disk and model bundle from sessions, and its figures.

Heavy imports (numpy, h5py, OpenCV, matplotlib) happen inside the handlers.
"""

from __future__ import annotations

from pathlib import Path


def register(subparsers):
    """Add ``build`` and ``inspect`` to ``subparsers``."""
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

"""``facedisk sample-actor``: regenerate the shipped sample actor (``sample_videos/``)."""

from __future__ import annotations


def register(subparsers):
    """Add the ``sample-actor`` subcommand to ``subparsers``."""
    p = subparsers.add_parser(
        "sample-actor",
        help="regenerate the synthetic sample actor (video, ground truth, bootstrap .pts)",
        description=(
            "Render the sample actor: the public-domain NASA 'astronaut' photograph "
            "(scikit-image) animated by a landmark expression rig, with the exact per-frame "
            "ground truth. Deterministic from --seed."
        ),
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the performance (default 0)")
    p.add_argument(
        "--out", default="sample_videos", help="output folder (default sample_videos)"
    )
    p.add_argument(
        "--frames", type=int, default=3000, help="number of frames, >= 24 (default 3000)"
    )
    p.set_defaults(func=_run)


def _run(args):
    from facedisk.capture import render_sample_actor

    summary = render_sample_actor(args.out, seed=args.seed, n_frames=args.frames)
    print(
        f"wrote {summary['n_frames']} frames to {args.out} in {summary['seconds']} s "
        f"(video {summary['video_bytes'] / 1e6:.2f} MB, decoded {summary['decoded_frames']})"
    )
    return 0

"""``facedisk sample-actor``: regenerate the shipped sample actor (``sample_videos/``)."""

from __future__ import annotations

from ._args import default_of, nonnegative_int, positive_int


def register(subparsers):
    """Add the ``sample-actor`` subcommand to ``subparsers``."""
    from facedisk.capture import render_sample_actor

    p = subparsers.add_parser(
        "sample-actor",
        help="regenerate the synthetic sample actor (video, ground truth, bootstrap .pts)",
        description=(
            "Render the sample actor: the public-domain NASA 'astronaut' photograph "
            "(scikit-image) animated by a landmark expression rig, with the exact per-frame "
            "ground truth. Deterministic from --seed."
        ),
    )
    p.add_argument("--seed", type=nonnegative_int, default=default_of(render_sample_actor, "seed"),
                   help="seed of the performance (default %(default)s)")
    p.add_argument(
        "--out", default="sample_videos", help="output folder (default %(default)s)"
    )
    p.add_argument(
        "--frames", type=positive_int, default=default_of(render_sample_actor, "n_frames"),
        help="number of frames, >= 24 (default %(default)s)"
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

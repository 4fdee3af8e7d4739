"""The ``facedisk`` command line: a thin dispatcher over the packages.

Each subcommand lives in a small module that exposes ``register(subparsers)``;
the module's heavy imports (torch, h5py, napari, Qt) happen inside the
command's handler so that ``facedisk --help`` stays fast and Qt-free.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

#: Modules that contribute subcommands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    "capture._cli_session",  # devices, record, import, landmarks
    "capture._cli_track",  # suggest, track
    "capture._cli_build",  # build, inspect, synth, animate
    "capture._cli_sample",  # sample-actor
    "annotate._cli_gui",  # annotate (napari, loaded lazily)
    "annotate._cli_disk",  # disk: the interactive control disk (napari, loaded lazily)
    "annotate._cli_demo",  # demo: the main job on the shipped sample
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="facedisk",
        description=(
            "facedisk: from video of an actor's face to a 2-D control disk "
            "for facial expressions."
        ),
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"facedisk {version('facedisk')}"
    except PackageNotFoundError:  # running from a source tree
        return "facedisk (not installed)"


def _quiet_video_libraries() -> None:
    """Keep FFmpeg's and OpenCV's own log lines off the terminal (our errors name the file and
    the problem); a user who wants them sets the variables first."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``facedisk`` console script."""
    _quiet_video_libraries()
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    try:
        rc = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:  # bad input: a clear message, no traceback
        print(f"facedisk {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""The ``facedisk`` command line: a thin dispatcher over the command modules.

Each subcommand lives in a small module that exposes ``register(subparsers)``;
the module's heavy imports (torch, h5py, napari, Qt) happen inside the
command's handler so that ``facedisk --help`` stays fast and Qt-free.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import (_annotate, _avatar, _build, _db, _demo, _disk, _export, _keysheet, _label, _prelabel, _review,
               _sample, _session, _synth, _track)
from ._args import Parser, normalise_argv, one_line, show_notes

#: Modules that contribute subcommands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    _session,  # devices, record, import, landmarks
    _track,  # suggest, track, report-track
    _review,  # review: the tracked frames to correct first
    _prelabel,  # prelabel: a generic landmarker's proposals (status proposed)
    _db,  # db: the curated expression database (quality gates, overrides, report)
    _build,  # build, inspect
    _synth,  # synth, animate
    _keysheet,  # keysheet: the key expressions an artist redraws (A-database)
    _avatar,  # avatar add/list: an avatar's A-database into the bundle (CM1)
    _label,  # label: emotion names of directions and key expressions (figure 8)
    _export,  # export: a face as an ONNX synthesizer (mesh, web page) for engines
    _sample,  # sample-actor
    _annotate,  # annotate (napari, loaded lazily)
    _disk,  # disk: the interactive control disk (napari, loaded lazily)
    _demo,  # demo: the main job on the shipped sample
)


def build_parser() -> argparse.ArgumentParser:
    """The ``facedisk`` parser with every command module's subcommands."""
    parser = Parser(
        prog="facedisk",
        description=(
            "facedisk: from video of an actor's face to a 2-D control disk "
            "for facial expressions."
        ),
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def _version() -> str:
    from facedisk import __version__

    return f"facedisk {__version__}"


def _quiet_video_libraries() -> None:
    """Keep FFmpeg's and OpenCV's own log lines off the terminal (our errors name the file and
    the problem); a user who wants them sets the variables first."""
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    """The parsed arguments (``sys.argv[1:]`` by default); a bad argument exits with one line."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return build_parser().parse_args(normalise_argv(argv))


def run(args: argparse.Namespace) -> int:
    """Run a parsed command, letting its exceptions through (``main`` turns them into one line)."""
    if getattr(args, "func", None) is None:
        build_parser().print_help()
        return 0
    return int(args.func(args) or 0)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``facedisk`` console script and of ``python -m facedisk``."""
    _quiet_video_libraries()
    try:
        args = parse(argv)
    except SystemExit as exc:  # --help, --version, or a bad argument (already said in one line)
        return exc.code if isinstance(exc.code, int) else 2
    show_notes(args.command)
    try:
        rc = run(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:  # bad input: a clear message, no traceback
        print(f"facedisk {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"facedisk {args.command}: error: out of memory (try smaller sizes or fewer frames)", file=sys.stderr)
        return 1
    return rc


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

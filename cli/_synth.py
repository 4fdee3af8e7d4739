"""``facedisk synth | animate``: faces from points and paths of a bundle's control disk.

Heavy imports (numpy, h5py, OpenCV) happen inside the handlers.
"""

from __future__ import annotations

from pathlib import Path

from ._args import (default_of, disk_path, disk_point, even_video_size, image_size, output_file, positive_float,
                    positive_int)
from ._avatar import add_face_option, faces_of, write_faces
from ._export import add_engine_option, engine_faces
from ._label import EMOTION_HELP, emotion_list, emotion_mix, emotion_note, emotion_waypoints

#: Side of the synthesized images when --size is not given.
SIZE = 256
#: What ``synth --out`` writes (OpenCV's encoders).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def register(subparsers):
    """Add ``synth`` and ``animate`` to ``subparsers``."""
    from facedisk.model import Bundle

    p = subparsers.add_parser("synth", help="synthesize the face at a disk point",
                              description="Synthesize the face at a point (x, y) of the unit disk.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--at", type=disk_point, metavar="X,Y", help="disk point, e.g. 0.6,0.2 or -0.5,0.5")
    where.add_argument("--emotion", type=emotion_mix, metavar="EMOTION:I", help=EMOTION_HELP)
    p.add_argument("--out", type=output_file(*IMAGE_SUFFIXES), required=True, metavar="FACE.png",
                   help=f"image to write ({', '.join(IMAGE_SUFFIXES)})")
    p.add_argument("--size", type=image_size, default=SIZE,
                   help="output height and width in pixels (default %(default)s)")
    add_face_option(p)
    add_engine_option(p)
    p.add_argument("--pts", type=output_file(".pts"), default=None, metavar="FACE.pts",
                   help="also write the synthesized landmarks, in the image's pixels (with several faces: "
                        "FACE.NAME.pts each)")
    p.set_defaults(func=_synth)

    p = subparsers.add_parser("animate", help="synthesize frames along a path through the disk",
                              description="Synthesize frames along straight segments between disk points and "
                                          "write an mp4 or a gif.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--path", type=disk_path, metavar="X1,Y1:X2,Y2:...",
                       help="waypoints, e.g. 0,0:0.9,0:-0.5,0.5")
    where.add_argument("--emotions", type=emotion_list, metavar="E1:I1,E2:I2,...",
                       help="emotions to pass through along arcs of the disk (from neutral when only one), each "
                            + EMOTION_HELP)
    p.add_argument("--out", type=output_file(".mp4", ".avi", ".mov", ".gif"), required=True, metavar="CLIP.mp4",
                   help=".mp4, .avi, .mov or .gif")
    p.add_argument("--fps", type=positive_float, default=default_of(Bundle.animate, "fps"),
                   help="frames per second (default %(default)s)")
    p.add_argument("--frames-per-segment", type=positive_int, default=default_of(Bundle.animate, "frames_per_segment"),
                   help="frames per segment (default %(default)s)")
    p.add_argument("--size", type=image_size, default=SIZE, help="frame height and width in pixels (default %(default)s)")
    add_face_option(p)
    p.set_defaults(func=_animate)


def _synth(args) -> int:
    from facedisk.model import load_bundle

    b = load_bundle(args.bundle)
    x, y = args.at if args.emotion is None else b.point_for_mixture(args.emotion)
    faces = engine_faces(b, faces_of(b, args.face), args.engine, sampling=args.sampling)
    write_faces(faces, [x, y], args.out, size=args.size, pts=args.pts)
    r = (x * x + y * y) ** 0.5
    print(f"wrote {args.out} (disk point {x:g},{y:g}{', projected on the rim' if r > 1 else ''}"
          f"{emotion_note(b, (x, y)) if args.emotion else ''})")
    return 0


def _animate(args) -> int:
    from facedisk.model import animate_faces, load_bundle

    b = load_bundle(args.bundle)
    pts, per = args.path, args.frames_per_segment
    if args.emotions is not None:  # the arcs' frames are the waypoints, one frame per segment
        pts, per = emotion_waypoints(b, args.emotions, frames_per_segment=per), 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    side = even_video_size(args.size, args.out)
    animate_faces(faces_of(b, args.face), pts, args.out, fps=args.fps, frames_per_segment=per, size=(side, side))
    n = (len(pts) - 1) * per + 1
    print(f"wrote {args.out} ({n} frames at {args.fps:g} fps)")
    return 0

"""``facedisk synth | animate``: faces from points and paths of a bundle's control disk.

Heavy imports (numpy, h5py, OpenCV) happen inside the handlers.
"""

from __future__ import annotations

from pathlib import Path

from ._args import default_of, disk_path, disk_point, image_size, output_file, positive_float, positive_int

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
    p.add_argument("--at", required=True, type=disk_point, metavar="X,Y", help="disk point, e.g. 0.6,0.2 or -0.5,0.5")
    p.add_argument("--out", type=output_file(*IMAGE_SUFFIXES), required=True, metavar="FACE.png",
                   help=f"image to write ({', '.join(IMAGE_SUFFIXES)})")
    p.add_argument("--size", type=image_size, default=SIZE,
                   help="output height and width in pixels (default %(default)s)")
    p.set_defaults(func=_synth)

    p = subparsers.add_parser("animate", help="synthesize frames along a path through the disk",
                              description="Synthesize frames along straight segments between disk points and "
                                          "write an mp4 or a gif.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--path", required=True, type=disk_path, metavar="X1,Y1:X2,Y2:...",
                   help="waypoints, e.g. 0,0:0.9,0:-0.5,0.5")
    p.add_argument("--out", type=output_file(".mp4", ".avi", ".mov", ".gif"), required=True, metavar="CLIP.mp4",
                   help=".mp4, .avi, .mov or .gif")
    p.add_argument("--fps", type=positive_float, default=default_of(Bundle.animate, "fps"),
                   help="frames per second (default %(default)s)")
    p.add_argument("--frames-per-segment", type=positive_int, default=default_of(Bundle.animate, "frames_per_segment"),
                   help="frames per segment (default %(default)s)")
    p.add_argument("--size", type=image_size, default=SIZE, help="frame height and width in pixels (default %(default)s)")
    p.set_defaults(func=_animate)


def _synth(args) -> int:
    import cv2

    from facedisk.model import load_bundle

    x, y = args.at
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

    pts = args.path
    b = load_bundle(args.bundle)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    b.animate(pts, args.out, fps=args.fps, frames_per_segment=args.frames_per_segment, size=(args.size, args.size))
    n = (len(pts) - 1) * args.frames_per_segment + 1
    print(f"wrote {args.out} ({n} frames at {args.fps:g} fps)")
    return 0

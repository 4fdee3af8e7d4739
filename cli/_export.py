"""``facedisk export``: a face of a bundle for engines: its ONNX synthesizer, its mesh, a web page.

``export B.h5 --onnx F.onnx [--face actor|NAME] [--size 256] [--mesh F.json|.glb] [--html F.html]``
writes one ONNX graph from disk points to faces (:func:`facedisk.model.export_onnx`), optionally the
reference-frame mesh for hosts that rasterise it themselves, and a page where dragging a point in a
disk shows the face, run in the browser by onnxruntime-web. The page's onnxruntime-web is vendored
beside it (``ort/``) when npm can install it at export time; otherwise the page loads it from
jsDelivr and the command says so. Serve the page's folder over HTTP (``python -m http.server``):
browsers do not let a ``file://`` page fetch the model.

``synth --engine onnx`` is here too (:func:`engine_faces`), so that ``cli/_synth.py`` stays small.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from ._args import default_of, image_size, output_file

#: The onnxruntime-web release the page is written for (npm registry).
ONNXRUNTIME_WEB = "1.30.0"
#: What the page needs from onnxruntime-web's dist/ (the WebAssembly back-end only).
ORT_FILES = ("ort.wasm.min.js", "ort-wasm-simd-threaded.mjs", "ort-wasm-simd-threaded.wasm")
CDN = f"https://cdn.jsdelivr.net/npm/onnxruntime-web@{ONNXRUNTIME_WEB}/dist/"
ENGINES = ("numpy", "onnx")


def register(subparsers):
    """Add ``export`` to ``subparsers``."""
    from facedisk.model import export_onnx

    p = subparsers.add_parser("export", help="export a face for engines: ONNX synthesizer, mesh, web page",
                              description="Export one face of a bundle as an ONNX graph from disk points "
                                          "(disk_xy [N, 2]) to faces (image [N, S, S, 3] uint8 RGB, landmarks, "
                                          "c, texture), run by onnxruntime, onnxruntime-web or a game engine.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--onnx", type=output_file(".onnx"), required=True, metavar="FACE.onnx",
                   help="the graph to write")
    p.add_argument("--face", default="actor", metavar="actor|NAME",
                   help="the actor's face (default) or an avatar's, by name")
    p.add_argument("--size", type=image_size, default=default_of(export_onnx, "size"),
                   help="image height and width in pixels (default %(default)s)")
    p.add_argument("--mesh", type=output_file(".json", ".glb"), default=None, metavar="MESH.json|.glb",
                   help="also the reference-frame mesh (triangles, UVs of the texture output)")
    p.add_argument("--html", type=output_file(".html"), default=None, metavar="PAGE.html",
                   help="also a page where dragging a point in a disk shows the face (onnxruntime-web)")
    p.add_argument("--no-image", dest="image", action="store_false",
                   help="leave the image output (and its warp) out: the light graph for hosts that draw the mesh "
                        "with landmarks and texture")
    _add_sampling(p)
    p.set_defaults(func=_export)


def _add_sampling(parser) -> None:
    from facedisk.model import SAMPLINGS, export_onnx

    parser.add_argument("--sampling", choices=SAMPLINGS, default=default_of(export_onnx, "sampling"),
                        help="how the graph's image reads the texture: the nearest of 4 x 4 bilinear samples per "
                             "texel (about three times faster) or bilinearly, as synth does (default %(default)s)")


def add_engine_option(parser) -> None:
    """``--engine numpy|onnx`` on ``synth``."""
    parser.add_argument("--engine", choices=ENGINES, default="numpy",
                        help="numpy/OpenCV (default) or the exported ONNX graph run by onnxruntime")
    _add_sampling(parser)


def engine_faces(bundle, faces, engine: str, *, sampling: str | None = None) -> list:
    """``faces`` as ``--engine`` makes them: themselves, or their ONNX graphs run by onnxruntime."""
    if engine == "numpy":
        return faces
    from facedisk.model import OnnxFace, bundle_metadata

    meta = bundle_metadata(bundle)
    kw = {} if sampling is None else {"sampling": sampling}
    return [OnnxFace(f, metadata=meta, **kw) for f in faces]


def _export(args) -> int:
    from facedisk.model import export_onnx, load_bundle, write_mesh

    if args.html is not None and not args.image:
        raise ValueError(f"{args.html}: the page shows the image output; export it without --no-image")
    b = load_bundle(args.bundle)
    face = b.face(args.face)
    args.onnx.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(b, args.onnx, face=face.name, size=args.size, image=args.image, sampling=args.sampling)
    what = f"{args.sampling} sampling" if args.image else "no image"
    print(f"wrote {args.onnx} (face {face.name!r}, {args.size}x{args.size}, {what}, "
          f"{args.onnx.stat().st_size / 1e6:.1f} MB)")
    if args.mesh is not None:
        args.mesh.parent.mkdir(parents=True, exist_ok=True)
        write_mesh(face, args.mesh, size=args.size)
        print(f"wrote {args.mesh} ({face.model.frame.n_points} vertices, {face.model.frame.n_triangles} triangles)")
    if args.html is not None:
        note = write_page(args.html, args.onnx, size=args.size, face=face.name)
        print(f"wrote {args.html} ({note}); serve its folder over HTTP, e.g. python -m http.server")
    return 0


def write_page(page: Path, model: Path, *, size: int, face: str) -> str:
    """Write the drag-a-point page for ``model`` and vendor onnxruntime-web beside it; says where ort comes from."""
    from importlib.resources import files

    page.parent.mkdir(parents=True, exist_ok=True)
    ort_dir, note = _vendor_ort(page.parent / "ort")
    model_url = os.path.relpath(model.resolve(), page.parent.resolve()).replace(os.sep, "/")
    text = files("facedisk.cli").joinpath("_onnx_page.html").read_text()
    for key, value in {"MODEL_URL": model_url, "ORT_URL": ort_dir, "SIZE": str(size), "FACE": face,
                       "ORT_VERSION": ONNXRUNTIME_WEB}.items():
        text = text.replace("{{" + key + "}}", value)
    page.write_text(text)
    return note


def _npm_cache() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base / "facedisk" / f"onnxruntime-web-{ONNXRUNTIME_WEB}"


def _vendor_ort(dest: Path) -> tuple[str, str]:
    """Copy onnxruntime-web's WebAssembly files to ``dest`` (npm install into a cache the first time).

    Returns the URL the page loads them from and a note saying which.
    """
    dist = _npm_cache() / "node_modules" / "onnxruntime-web" / "dist"
    if not all((dist / f).is_file() for f in ORT_FILES):
        npm = shutil.which("npm")
        why = "npm is not installed"
        if npm:
            try:
                r = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--ignore-scripts", "--prefix",
                                    str(_npm_cache()), f"onnxruntime-web@{ONNXRUNTIME_WEB}"],
                                   capture_output=True, text=True, timeout=600)
                why = (r.stderr.strip().splitlines() or ["npm failed"])[-1] if r.returncode else ""
            except (OSError, subprocess.TimeoutExpired) as exc:
                why = str(exc)
        if not all((dist / f).is_file() for f in ORT_FILES):
            return CDN, (f"onnxruntime-web {ONNXRUNTIME_WEB} could not be installed ({why}): the page loads it "
                         f"from {CDN}")
    dest.mkdir(parents=True, exist_ok=True)
    for f in ORT_FILES:
        shutil.copy2(dist / f, dest / f)
    return f"{dest.name}/", f"onnxruntime-web {ONNXRUNTIME_WEB} vendored in {dest}"

"""Benchmark of the appearance model (issue 3).

Measures, with baselines from the same run:

- held-out reconstruction on talking-face-dev (train on the first 80% of the 1000 frames, project
  the last 20%): shape RMS (px) and texture RMS (grey levels), against the mean model (c = 0);
- the same on the sample actor (``sample_videos/``) when it is there;
- build time from the sample actor's frames (texture sampling included; decoding excluded, the video
  is decoded once), exact against randomized texture PCA;
- projection frames/s (opencv and kornia back-ends);
- rendering a 256x256 RGB face from ``c`` per second on one core (a child process pinned to one
  CPU with single-threaded BLAS / OpenCV / torch), against one ``cv2.warpAffine`` of the same
  image;
- the kornia and OpenCV warps side by side (speed and agreement).

Usage::

    .venv/bin/python bench/bench_aam.py [--data ../shared/data] [--report /tmp/facedisk-aam-report]

Writes ``bench/results/aam.md`` (and the talking-face model report to ``--report``, outside the
project: it is derived from data that must not be shipped).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

if len(sys.argv) > 1 and sys.argv[1] == "--_render":  # child: one core, single-threaded libraries
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import cv2  # noqa: E402
from _lines import Lines  # noqa: E402
import numpy as np  # noqa: E402


def read_pts(path) -> np.ndarray:
    body = Path(path).read_text().split("{", 1)[1].split("}", 1)[0].split()
    return np.asarray(body, dtype=np.float64).reshape(-1, 2)


def load_talking_face(data: Path):
    root = data / "talking-face-dev"
    files = sorted((root / "images").glob("franck_*.jpg"))
    images = [cv2.imread(str(f), cv2.IMREAD_COLOR) for f in files]
    L = np.stack([read_pts(root / "points" / (f.stem + ".pts")) for f in files])
    return images, L


def load_sample_actor(folder: Path):
    video = folder / "sample_actor.mp4"
    truth = folder / "sample_actor_truth.npz"
    if not (video.is_file() and truth.is_file()):
        return None
    with np.load(truth, allow_pickle=False) as z:
        L = z["landmarks"].astype(np.float64)
    cap = cv2.VideoCapture(str(video))
    images = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        images.append(img)
    cap.release()
    n = min(len(images), len(L))
    return images[:n], L[:n]


def timed(fn, *args, repeat=1, **kw):
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        best = min(best, time.perf_counter() - t0)
    return out, best


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def heldout(model, images, L):
    """Shape / texture RMS of the model and of the mean model (c = 0, same pose and photometry)."""
    from facedisk.model._procrustes import apply_similarity

    e = model.reconstruction_errors(images, L)
    c, det = model.project_batch(images, L, return_details=True)
    zero = np.zeros_like(c)
    s0 = apply_similarity(det["pose"], model.shape_instance(zero))
    t0 = model.texture_instance(zero, offsets=det["offsets"], scales=det["scales"])
    return {
        "shape_rms_px": rms(np.sqrt(np.sum((apply_similarity(det["pose"], model.shape_instance(c)) - L) ** 2, -1))),
        "texture_rms": rms(e["texture_rms"]),
        "texture_rms_texture_model": rms(e["texture_rms_texture_model"]),
        "mean_model_shape_rms_px": rms(np.sqrt(np.sum((s0 - L) ** 2, -1))),
        "mean_model_texture_rms": rms(t0 - det["texture"]),
        "errors": {"shape_rms": e["shape_rms"], "texture_rms": e["texture_rms"]},
    }


def render_child(model_path: str, n: int) -> None:
    """Runs in a child pinned to one CPU: renders per second, printed as JSON."""
    import h5py
    import torch

    from facedisk.model import AppearanceModel

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    with h5py.File(model_path, "r") as f:
        model = AppearanceModel.load(f["aam"])
    def rate(mdl):
        cs = mdl.params[np.linspace(0, mdl.params.shape[0] - 1, 50).astype(int)]
        img = mdl.render(cs[0], size=(256, 256))
        t0, p0 = time.perf_counter(), time.process_time()
        for i in range(n):
            img = mdl.render(cs[i % len(cs)], size=(256, 256))
        return n / (time.perf_counter() - t0), n / (time.process_time() - p0), img

    wall_rate, cpu_rate, img = rate(model)
    k = min(30, model.n_params)  # the paper's dimension (about 30)
    small = AppearanceModel(model.frame, model.shape_model, model.texture_model, shape_weight=model.shape_weight,
                            components=model.components[:k], eigenvalues=model.eigenvalues[:k],
                            total_variance=model.total_variance, b_mean=model.b_mean, params=model.params[:, :k],
                            color=model.color)
    wall30, cpu30, _ = rate(small)
    # baseline: one cv2.warpAffine of a 256x256 RGB image (the cheapest possible 'render')
    A = model.default_pose((256, 256))
    src = np.ascontiguousarray(cv2.resize(img, (model.frame.width, model.frame.height)))
    t1 = time.perf_counter()
    for _ in range(n):
        cv2.warpAffine(src, A, (256, 256))
    base = time.perf_counter() - t1
    print(json.dumps({"renders_per_s_wall": wall_rate, "renders_per_s_cpu": cpu_rate, "n_params": model.n_params,
                      "renders_per_s_wall_30": wall30, "renders_per_s_cpu_30": cpu30, "cpus": len(os.sched_getaffinity(0)),
                      "warpaffine_per_s": n / base, "shape": list(img.shape)}))


class _Report(Lines):
    """The benchmark's markdown lines (:class:`Lines`) and its figures (a JSON block at the end)."""

    def __init__(self):
        super().__init__()
        self.figures: dict = {}

    def table(self, header, rule):
        self(header)
        self(rule)


def _args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--sample", type=Path, default=ROOT / "sample_videos")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "aam.md")
    ap.add_argument("--report", type=Path, default=Path("/tmp/facedisk-aam-report"))
    ap.add_argument("--renders", type=int, default=1000)
    return ap.parse_args()


def main() -> None:
    args = _args()
    import torch

    R = _Report()
    R("# Appearance model benchmark (issue 3)")
    R()
    R(f"Command: `.venv/bin/python bench/bench_aam.py` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs shared with other jobs, "
          f"OpenCV {cv2.__version__}, torch {torch.__version__}, "
          f"load average at start {os.getloadavg()[0]:.1f})")
    R()
    tf = _talking_face(R, args)
    sa = load_sample_actor(args.sample)
    if sa is not None:
        _sample_actor_heldout(R, *sa)
        build_images, build_L, build_name = sa[0], sa[1], f"the sample actor's {len(sa[0])} frames"
    elif tf is not None:
        R("Sample actor not found in sample_videos/: build timings use talking-face-dev instead.")
        R()
        build_images, build_L, build_name = tf[0], tf[1], f"talking-face-dev's {len(tf[0])} frames (no sample actor)"
    else:
        R("No data: nothing more to measure.")
        args.out.write_text("\n".join(R) + "\n")
        return
    built = _build_times(R, build_images, build_L, build_name)
    m = min(1000, len(build_images))
    imgs, Ls = build_images[:m], build_L[:m]
    _projection(R, built, imgs, Ls)
    _warps(R, built[("grey", "auto")].frame, imgs, Ls)
    _render_speed(R, built[("rgb", "auto")], args.renders)
    R("```json")
    R(json.dumps(R.figures, indent=1, default=float))
    R("```")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(R) + "\n")
    print(f"wrote {args.out}")


def _heldout_models(images, L, cut):
    """Grey and RGB models trained on the first ``cut`` samples, each with its :func:`heldout` errors on the
    rest: ``[(colour, model, errors, build seconds)]``."""
    from facedisk.model import AppearanceModel

    out = []
    for color in ("grey", "rgb"):
        model, t_build = timed(AppearanceModel.from_estimate, images[:cut], L[:cut], color=color, progress=False)
        out.append((color, model, heldout(model, images[cut:], L[cut:]), t_build))
    return out


def _figures(h):
    return {k: v for k, v in h.items() if k != "errors"}


def _modes(model):
    return f"{model.shape_model.n_components} / {model.texture_model.n_components} / {model.n_params}"


def _talking_face(R, args):
    """Held-out reconstruction on talking-face-dev (train on the first 80%, project the rest), grey and RGB,
    and the RGB model's report; ``(images, landmarks, cut)`` or None without the data."""
    from facedisk.model._report_aam import write_aam_report

    if not (args.data / "talking-face-dev").is_dir():
        R(f"talking-face-dev not found under {args.data}: skipped.")
        R()
        return None
    (images, L), t_load = timed(load_talking_face, args.data)
    n = len(images)
    cut = int(round(0.8 * n))
    R(f"## Held-out reconstruction, talking-face-dev ({n} frames 720x576: train 0-{cut - 1}, "
          f"project {cut}-{n - 1})")
    R()
    R.table("| model | modes (shape / texture / combined) | build s | shape RMS px | texture RMS grey | "
            "mean model (c=0): shape px / texture grey | texture model alone: grey |", "|---|---|---|---|---|---|---|")
    for color, model, h, t_build in _heldout_models(images, L, cut):
        R.figures[f"talking_face_{color}"] = _figures(h) | {
            "build_s": t_build, "n_params": model.n_params, "shape_modes": model.shape_model.n_components,
            "texture_modes": model.texture_model.n_components}
        R(f"| {color} | {_modes(model)} | {t_build:.1f} | {h['shape_rms_px']:.2f} | {h['texture_rms']:.2f} | "
              f"{h['mean_model_shape_rms_px']:.2f} / {h['mean_model_texture_rms']:.2f} | "
              f"{h['texture_rms_texture_model']:.2f} |")
        if color == "rgb":
            report = write_aam_report(model, args.report, errors=h["errors"],
                                      title="Appearance model, talking-face-dev (RGB, 800 training frames)")
    R()
    R(f"Inter-pupil distance on this sequence: about 112 px. Report (PNG + JSON): `{report}` "
          "(outside the project: derived from data that is not shipped).")
    R()
    return images, L, cut


def _sample_actor_heldout(R, s_images, s_L):
    """Held-out reconstruction on the sample actor (train on the first 80%), grey and RGB."""
    n = len(s_images)
    cut = int(round(0.8 * n))
    h0, w0 = s_images[0].shape[:2]
    R(f"## Sample actor ({n} frames {w0}x{h0}, decoded once)")
    R()
    R.table("| model | modes (shape / texture / combined) | held-out shape RMS px | held-out texture RMS grey | "
            "mean model: shape px / texture grey |", "|---|---|---|---|---|")
    for color, model, h, _ in _heldout_models(s_images, s_L, cut):
        R.figures[f"sample_actor_{color}"] = _figures(h) | {"n_params": model.n_params}
        R(f"| {color} | {_modes(model)} | {h['shape_rms_px']:.2f} | {h['texture_rms']:.2f} | "
              f"{h['mean_model_shape_rms_px']:.2f} / {h['mean_model_texture_rms']:.2f} |")
    R()


def _build_times(R, images, L, name):
    """Build time (texture sampling included) of grey (exact and randomized PCA) and RGB models;
    ``{(colour, svd): model}``."""
    from facedisk.model import AppearanceModel

    R(f"## Build time from {name} (texture sampling included, goal <= 30 s on 2 cores)")
    R()
    R.table("| colour | texture PCA | build s (wall) | CPU s (both cores) | load avg | modes (shape / texture / "
            "combined) | combined variance of the first 8 |", "|---|---|---|---|---|---|---|")
    built = {}
    for color, svd in (("grey", "auto"), ("grey", "randomized"), ("rgb", "auto")):
        p0 = time.process_time()
        model, t = timed(AppearanceModel.from_estimate, images, L, color=color, svd=svd, progress=False)
        cpu = time.process_time() - p0
        built[(color, svd)] = model
        R.figures[f"build_{color}_{svd}_s"] = t
        R.figures[f"build_{color}_{svd}_cpu_s"] = cpu
        R(f"| {color} | {svd} | {t:.1f} | {cpu:.1f} | {os.getloadavg()[0]:.1f} | {_modes(model)} | "
              f"{model.variance_ratio[:8].sum():.1%} |")
    R()
    return built


def _projection(R, built, imgs, Ls):
    """Projection speed (image + landmarks -> c) of the grey and RGB models, both back-ends, beside texture
    sampling alone."""
    from facedisk.model import warp_to_reference

    m = len(imgs)
    R(f"## Projection (image + landmarks -> c), {m} frames {imgs[0].shape[1]}x{imgs[0].shape[0]} BGR, "
          "goal >= 2000 frames/s")
    R()
    R.table("| model | back-end | frames/s (wall) | frames/s (CPU time) | baseline: texture sampling only, frames/s |",
            "|---|---|---|---|---|")
    for key in (("grey", "auto"), ("rgb", "auto")):
        mdl = built[key]
        for backend in ("opencv", "kornia"):
            p0 = time.process_time()
            _, t = timed(mdl.project_batch, imgs, Ls, backend=backend, repeat=3)
            cpu = (time.process_time() - p0) / 3
            _, tw = timed(warp_to_reference, imgs, Ls, mdl.frame, backend=backend, repeat=3)
            R.figures[f"project_{key[0]}_{backend}_fps"] = m / t
            R.figures[f"project_{key[0]}_{backend}_fps_cpu"] = m / cpu
            R(f"| {key[0]} ({mdl.n_params} params) | {backend} | {m / t:.0f} | {m / cpu:.0f} | {m / tw:.0f} |")
    R()


def _warps(R, fr, imgs, Ls):
    """The piecewise-affine warps both ways, OpenCV beside kornia (torch on the CPU)."""
    from facedisk.model import warp_from_reference, warp_to_reference

    m = len(imgs)
    R(f"## Warps side by side ({m} frames, frame {fr.width}x{fr.height}, {fr.n_pixels} pixels, BGR uint8)")
    R()
    a, ta = timed(warp_to_reference, imgs, Ls, fr, backend="opencv", repeat=3)
    b, tb = timed(warp_to_reference, imgs, Ls, fr, backend="kornia", repeat=3)
    diff = np.abs(a - b)
    tex = a[:200]
    canv = np.zeros_like(imgs[0])
    _, tra = timed(lambda: [warp_from_reference(tex[i], Ls[i], fr, canvas=canv) for i in range(200)])
    _, trb = timed(lambda: [warp_from_reference(tex[i], Ls[i], fr, canvas=canv, backend="kornia") for i in range(200)])
    R.table("| warp | opencv frames/s | kornia (torch CPU) frames/s | ratio | max abs difference (grey levels) |",
            "|---|---|---|---|---|")
    R(f"| image -> frame (batch) | {m / ta:.0f} | {m / tb:.0f} | {tb / ta:.2f} | {diff.max():.3f} "
          f"(mean {diff.mean():.4f}) |")
    R(f"| frame -> image (render into the frame) | {200 / tra:.0f} | {200 / trb:.0f} | {trb / tra:.2f} | - |")
    R()
    R.figures.update(warp_opencv_fps=m / ta, warp_kornia_fps=m / tb, warp_max_abs_diff=float(diff.max()))


def _render_speed(R, rgb, renders):
    """Rendering speed of the RGB model on one core (a child process), all modes and the paper's 30."""
    import h5py

    tmp = Path("/tmp") / f"facedisk-bench-aam-{os.getpid()}.h5"
    try:
        with h5py.File(tmp, "w") as f:
            rgb.save(f.create_group("aam"))
        out = subprocess.run([sys.executable, __file__, "--_render", str(tmp), str(renders)], check=True,
                             capture_output=True, text=True).stdout
    finally:
        tmp.unlink(missing_ok=True)
    r = json.loads(out.strip().splitlines()[-1])
    R.figures["render"] = r
    R(f"## Rendering a 256x256 RGB face from c (one core, {rgb.n_params}-parameter RGB model), goal >= 500/s")
    R()
    R.table("| model | renders/s (wall) | renders/s (CPU time) | baseline: cv2.warpAffine of a 256x256 RGB image /s |",
            "|---|---|---|---|")
    R(f"| all {rgb.n_params} modes (98%) | {r['renders_per_s_wall']:.0f} | {r['renders_per_s_cpu']:.0f} | "
          f"{r['warpaffine_per_s']:.0f} |")
    R(f"| first 30 modes (the paper's size) | {r['renders_per_s_wall_30']:.0f} | {r['renders_per_s_cpu_30']:.0f} | "
          f"{r['warpaffine_per_s']:.0f} |")
    R()
    R("The texture synthesis reads an n_params x (pixels x 3) float32 matrix per render "
          f"({rgb.n_params} x {rgb.texture_model.n_features}: "
          f"{rgb.n_params * rgb.texture_model.n_features * 4 / 2**20:.0f} MiB), so the rate falls with the "
          "number of modes; the warp itself is the rest.")
    R()


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--_render":
        render_child(sys.argv[2], int(sys.argv[3]))
    else:
        main()

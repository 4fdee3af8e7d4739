"""Benchmark of the ONNX synthesizer (issue 13): faces per second at 256x256, baselines from the same run.

Paths, each on one face at a time and on a batch of 256 disk points:
- numpy: ``Bundle.synthesize`` (the TPS, the linear synthesis, cv2.fillConvexPoly + cv2.remap per face),
  on one thread (OpenCV and BLAS limited) and as it runs by default;
- onnxruntime: the exported graph (``facedisk export --onnx``), 1 intra-op thread and all cores;
- torch: the graph's algorithm written with torch ops (the same walk and maps, sampled by ``grid_sample``
  as kornia's remap does), batched, 1 thread and all cores: the batched tensor path the issue asks to compare.
Parity of the graph's images with the numpy path (mean abs grey levels) and landmarks (px) is printed too, and
what the onnxruntime ops a per-pixel warp is made of cost (``op_costs``: why the graph reads texels with
``GatherElements`` inside a ``Loop`` over the faces).

Run: ``.venv/bin/python bench/bench_onnx.py [--bundle demo_out/bundle.h5]`` (writes ``bench/results/onnx.md``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time
from functools import partial
from pathlib import Path
from unittest import mock

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from _lines import Lines  # noqa: E402
from facedisk.model import OnnxSynthesizer, _aam, load_bundle, onnx_graph  # noqa: E402
from facedisk.model import _onnx as O  # noqa: E402

SIZE = 256
BATCH = 256


def best_rate(fn, n_faces: int, *, repeats: int = 3) -> tuple[float, float]:
    """Faces per second of ``fn()`` making ``n_faces`` faces, best of ``repeats`` runs after a warm-up:
    (by the wall clock, by this process's CPU time: on a loaded machine the second is the steadier figure
    for one-thread paths; for threaded ones it counts every thread's time)."""
    fn()
    runs = [_timed(fn) for _ in range(repeats)]
    return n_faces / min(w for w, _ in runs), n_faces / max(min(c for _, c in runs), 1e-9)


def _timed(fn) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


# --------------------------------------------------------------------------- what onnxruntime's ops cost
def op_costs(threads: int = 1) -> list[str]:
    """Lines: CPU nanoseconds per element of the ops a per-pixel warp is made of (onnxruntime, ``threads``),
    on 256 faces of 256 x 256 pixels (one plane each), and the same elementwise op run one face at a time
    inside a ``Loop`` (its tensors stay in cache)."""
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    N, P, T, ADDS = 256, 65536, 10000, 20
    f32, i32 = TensorProto.FLOAT, TensorProto.INT32
    vi = helper.make_tensor_value_info

    def cost(nodes, inputs, feed, per, inits=()):
        g = helper.make_graph(nodes, "g", inputs, [vi(nodes[-1].output[0], f32, None)],
                              initializer=list(inits))
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
        m.ir_version = 8
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
        sess = ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
        out = sess.get_outputs()[0].name
        return 1e9 / best_rate(lambda: sess.run([out], feed), per)[1]

    rng = np.random.default_rng(0)
    x = rng.random((N, P)).astype(np.float32)
    tex = rng.random((N, T)).astype(np.float32)
    idx = np.sort(rng.integers(0, T, (N, P)), axis=1).astype(np.int32)
    flat_idx = (idx + (np.arange(N, dtype=np.int32) * T)[:, None])
    grid = rng.uniform(-1, 1, (N, 256, 256, 2)).astype(np.float32)
    rows = [
        ("Add, [256, 65536] float32", [helper.make_node("Add", ["x", "x"], ["y"])],
         [vi("x", f32, [N, P])], {"x": x}),
        ("GridSample bilinear, 1 channel (per sample)",
         [helper.make_node("GridSample", ["t", "g"], ["y"], mode="bilinear", padding_mode="border", align_corners=1)],
         [vi("t", f32, [N, 1, 100, 100]), vi("g", f32, [N, 256, 256, 2])], {"t": tex.reshape(N, 1, 100, 100), "g": grid}),
        ("Gather axis 0, rows of 1 float (per index)", [helper.make_node("Gather", ["t", "i"], ["y"], axis=0)],
         [vi("t", f32, [N * T]), vi("i", i32, [N, P])], {"t": tex.ravel(), "i": flat_idx}),
        ("GatherElements axis 1 (per index)", [helper.make_node("GatherElements", ["t", "i"], ["y"], axis=1)],
         [vi("t", f32, [N, T]), vi("i", i32, [N, P])], {"t": tex, "i": idx}),
    ]
    lines = []
    for name, nodes, inputs, feed in rows:
        lines.append(f"| {name} | {cost(nodes, inputs, feed, N * P):.2f} |")
    adds = [helper.make_node("Add", [f"a{k}", "a0"], [f"a{k + 1}" if k < ADDS - 1 else "y"]) for k in range(ADDS)]
    body = helper.make_graph([helper.make_node("Gather", ["x", "i"], ["a0"], axis=0), *adds,
                              helper.make_node("Identity", ["c"], ["c_out"])],
                             "body", [vi("i", TensorProto.INT64, []), vi("c", TensorProto.BOOL, [])],
                             [vi("c_out", TensorProto.BOOL, []), vi("y", f32, [P])])
    loop = [helper.make_node("Shape", ["x"], ["s"]), helper.make_node("Gather", ["s", "zero"], ["n"], axis=0),
            helper.make_node("Loop", ["n", ""], ["y"], body=body)]
    per = cost(loop, [vi("x", f32, [N, P])], {"x": x}, ADDS * N * P,
               [numpy_helper.from_array(np.array(0, np.int64), "zero")])
    lines.append(f"| Add, [65536] float32 in a Loop, one face an iteration ({ADDS} Adds a face; the row's Gather "
                 f"and the Loop's own cost included) | {per:.2f} |")
    return lines


# --------------------------------------------------------------------------- the torch path
def torch_synthesizer(face, size: int):
    """The graph's algorithm in torch, sampling bilinearly (``grid_sample``, as the numpy path does) where the
    graph reads the nearest upsampled sample: ``run(xy (N, 2) float32 tensor) -> images (N, S, S, 3) uint8``."""
    import torch
    import torch.nn.functional as F

    f = O._face_arrays(face, size)
    fr = f.frame
    raster = O._triangle_raster(fr)
    B = torch.tensor(O._interpolation_matrix(size), dtype=torch.float32)
    t32 = partial_tensor(torch.float32)
    t64 = partial_tensor(torch.float64)
    pts, K, L, c0 = t64(f.tps_points), t64(f.tps_kernel), t64(f.tps_linear), t64(f.tps_constant)
    shape_c, shape0, tex_c, tex0 = t32(f.shape_c), t32(f.shape0), t32(f.tex_c), t32(f.tex0)
    tri = torch.tensor(fr.triangles, dtype=torch.long)
    q = fr.shape[fr.triangles] + O.PAD
    Q = t32(np.stack([q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]], axis=-1))
    q0 = t32(q[:, 0])
    table = torch.tensor(raster.ravel(), dtype=torch.long)
    start = torch.tensor(O._disk_table(face, f, size).astype(np.int64))  # [D * D, G]
    D = O.DISK_CELLS
    g3 = t32(O._grid_nodes(size))  # [G, 3]
    sdf = t32(O._signed_distance(fr, f.frame_scale))[None, None]
    hp, wp = fr.height + 2 * O.PAD, fr.width + 2 * O.PAD
    scale = t32([2.0 / (wp - 1), 2.0 / (hp - 1)])
    n, C = O.grid_nodes(size), f.channels

    def maps(lm):
        v = lm[:, tri]  # [N, T, 3, 2]
        E = torch.stack([v[:, :, 1] - v[:, :, 0], v[:, :, 2] - v[:, :, 0]], dim=-1)  # columns e1, e2
        inv = torch.linalg.inv(E)
        A = Q @ torch.cat([inv, -(inv @ v[:, :, 0, :, None])], dim=-1)  # [N, T, 2, 3]
        A[..., 2] += q0
        return A

    def evaluate(A, idx):
        rows = torch.gather(A, 1, idx[:, :, None, None].expand(-1, -1, 2, 3))  # [N, G, 2, 3]
        return (rows * g3[None, :, None, :]).sum(-1)

    def frame_points(A, x):
        cell = torch.round((x + 1) * 0.5 * (D - 1)).long()
        p = evaluate(A, start[cell[:, 1] * D + cell[:, 0]])
        cell = torch.round(p * O.RASTER_SCALE)
        cx = cell[..., 0].clamp(0, raster.shape[1] - 1)
        cy = cell[..., 1].clamp(0, raster.shape[0] - 1)
        return evaluate(A, table[(cy * raster.shape[1] + cx).long()])

    @torch.no_grad()
    def run(xy):
        N = xy.shape[0]
        r = xy.norm(dim=1, keepdim=True).clamp(min=1.0)
        x = (xy / r).double()
        d2 = ((x[:, None] - pts[None]) ** 2).sum(-1) * f.epsilon**2
        c = (0.5 * d2 * torch.log(d2.clamp(min=1e-300)) @ K + x @ L + c0).float()
        lm = (c @ shape_c + shape0).view(N, -1, 2)
        ref = torch.floor((c @ tex_c + tex0).clamp(0, 255) + 0.5).view(N, C, hp, O._stride(f))[..., :wp]  # no black columns
        coarse = frame_points(maps(lm), x.float()) * scale - 1  # [N, G, 2]
        grid = B @ coarse.view(N, n, n, 2).permute(0, 3, 1, 2) @ B.T  # [N, 2, S, S]
        grid = grid.permute(0, 2, 3, 1)
        dist = F.grid_sample(sdf.expand(N, -1, -1, -1), coarse.view(N, n, n, 2), align_corners=True,
                             padding_mode="border")
        keep = (B @ dist @ B.T) > 0
        rgb = F.grid_sample(ref + 0.5, grid, align_corners=True, padding_mode="border") * keep
        img = rgb.to(torch.uint8).permute(0, 2, 3, 1)
        return img.expand(-1, -1, -1, 3) if C == 1 else img

    return run


def _mean_abs(rgb, bgr) -> np.ndarray:
    """Mean abs (per image) of RGB images against the numpy path's BGR ones."""
    return np.array([np.abs(o[..., ::-1].astype(int) - np.atleast_3d(r).astype(int)).mean() for o, r in zip(rgb, bgr)])


def _parity(face, xy) -> list[str]:
    """Lines: each sampling's image mean abs (mean, worst) vs the numpy path, at 256 and 128, and landmarks."""
    lines = []
    for size in (SIZE, SIZE // 2):
        ref = face.synthesize(xy, size=(size, size))
        for sampling in O.SAMPLINGS:
            res = OnnxSynthesizer(onnx_graph(face, size=size, sampling=sampling), threads=0)(xy)
            err = _mean_abs(res["image"], ref)
            lm = np.abs(res["landmarks"] - face.landmarks(xy, size=(size, size))).max()
            lines.append(f"- {size}x{size}, {sampling}: image mean abs {err.mean():.3f} grey levels (worst "
                         f"{err.max():.3f}), landmarks max {lm:.4f} px")
    return lines


def _goal_rate(face, xy, *, repeats: int = 7) -> str:
    """The issue's check on ``face``: the default graph on one thread, a batch of ``xy`` (256 points), faces per
    CPU second over ``repeats`` runs after a warm-up, best and median (the median is the steadier claim)."""
    s = OnnxSynthesizer(onnx_graph(face, size=SIZE), threads=1)
    s(xy)
    per = sorted(len(xy) / max(_timed(lambda: s(xy))[1], 1e-9) for _ in range(repeats))
    return (f"- onnxruntime, 1 thread, batch of {len(xy)}: {per[-1]:.0f} faces per CPU second at best, median "
            f"{per[len(per) // 2]:.0f} ({repeats} runs; goal >= 1000: {'met' if per[len(per) // 2] >= 1000 else 'MISSED'} "
            f"by the median)")


def _numpy_rates(face, one, batch):
    """(one at a time, batch) rates of the numpy path (``Face.synthesize``) at SIZE x SIZE."""
    size = (SIZE, SIZE)
    return (best_rate(lambda: face.synthesize(one, size=size), 1),
            best_rate(lambda: face.synthesize(batch, size=size), len(batch), repeats=1))


def partial_tensor(dtype):
    import torch

    return lambda a: torch.tensor(np.asarray(a), dtype=dtype)


# --------------------------------------------------------------------------- the run
def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", type=Path, default=ROOT / "demo_out" / "bundle.h5",
                    help="a bundle with an appearance model (default demo_out/bundle.h5, from make demo)")
    ap.add_argument("--parity", type=Path, action="append", default=[], metavar="BUNDLE.h5",
                    help="another bundle (e.g. built from real video) whose parity is printed too (repeatable)")
    args = ap.parse_args()
    if not args.bundle.is_file():
        raise SystemExit(f"bench_onnx: error: {args.bundle}: no such bundle (run make demo, or pass --bundle)")
    import onnxruntime
    import torch

    b = load_bundle(args.bundle)
    face = b.face("actor")
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1, 1, (BATCH, 2)).astype(np.float32)
    xy /= np.maximum(np.linalg.norm(xy, axis=1, keepdims=True), 1.0)
    cores = os.cpu_count()
    out = Lines(["# ONNX synthesizer benchmark (`bench/bench_onnx.py`)", "",
             (f"Command: `.venv/bin/python bench/bench_onnx.py --bundle {args.bundle}"
              f"{''.join(f' --parity {p}' for p in args.parity)}`; {cores} CPU cores "
              f"(shared with other work: best of 3 runs), onnxruntime {onnxruntime.__version__}, "
              f"torch {torch.__version__}."),
             f"Bundle: {b.model}; faces {SIZE}x{SIZE}.", ""])
    t0 = time.perf_counter()
    graph = onnx_graph(face, size=SIZE)
    out(f"export: {time.perf_counter() - t0:.2f} s, {len(graph.SerializeToString()) / 1e6:.1f} MB")
    run = torch_synthesizer(face, SIZE)
    rates = _rates(face, graph, run, xy, cores=cores)
    _rates_table(out, rates)
    out("")
    out("What onnxruntime's CPU ops cost on 1 thread (CPU ns per element; 256 faces of 256 x 256, one plane):")
    out("")
    out("| op | ns |")
    out("|---|---|")
    for line in op_costs():
        out(line)
    out("")
    ref = face.synthesize(xy[:32], size=(SIZE, SIZE))
    timg = run(torch.from_numpy(xy[:32])).numpy()
    out(f"parity on 32 points (image mean abs vs numpy, grey levels): torch (bilinear) {_mean_abs(timg, ref).mean():.3f}")
    for path in [args.bundle, *args.parity]:
        bundle = load_bundle(path)
        out("")
        out(f"parity on 32 points, {path.name if path == args.bundle else path} ({bundle.model}):")
        for line in _parity(bundle.face("actor"), xy[:32]):
            out(line)
        out(_goal_rate(bundle.face("actor"), xy))
    (ROOT / "bench" / "results").mkdir(exist_ok=True)
    (ROOT / "bench" / "results" / "onnx.md").write_text("\n".join(out) + "\n")


def _rates(face, graph, run, xy, *, cores):
    """``{path: ((faces/s, per CPU s) one at a time, (faces/s, per CPU s) in a batch)}``: numpy (1 thread,
    default threads, and without render's one-BLAS-thread limit), onnxruntime (1 and all threads, bilinear
    sampling, no image) and torch (``run``, 1 and all threads), best of 3 runs each."""
    import cv2
    import torch
    from threadpoolctl import threadpool_limits

    one = xy[:1]
    rates = {}
    numpy_rates = partial(_numpy_rates, face, one, xy[:32])
    with threadpool_limits(1):
        cv2.setNumThreads(1)
        rates["numpy, 1 thread"] = numpy_rates()
    cv2.setNumThreads(-1)
    rates["numpy, default threads"] = numpy_rates()
    with mock.patch.object(_aam, "_one_blas_thread", contextlib.nullcontext):
        rates["numpy, default threads, without render's one-BLAS-thread limit (before the fix)"] = numpy_rates()
    for threads, name in ((1, "1 thread"), (0, "all threads")):
        s = OnnxSynthesizer(graph, threads=threads)
        rates[f"onnxruntime, {name}"] = (best_rate(lambda: s(one), 1), best_rate(lambda: s(xy), BATCH))
    s = OnnxSynthesizer(onnx_graph(face, size=SIZE, sampling="bilinear"), threads=1)
    rates["onnxruntime, 1 thread, --sampling bilinear"] = (best_rate(lambda: s(one), 1), best_rate(lambda: s(xy), BATCH))
    s = OnnxSynthesizer(onnx_graph(face, size=SIZE, image=False), threads=1)
    rates["onnxruntime, 1 thread, no image (landmarks + texture for mesh hosts)"] = (best_rate(lambda: s(one), 1),
                                                                                      best_rate(lambda: s(xy), BATCH))
    txy, tone = torch.from_numpy(xy), torch.from_numpy(one)
    for threads, name in ((1, "1 thread"), (cores, "all threads")):
        torch.set_num_threads(threads)
        rates[f"torch batched, {name}"] = (best_rate(lambda: run(tone), 1), best_rate(lambda: run(txy), BATCH))
    return rates


def _rates_table(out, rates):
    """The rates' table and the goal's line (a batch of 256 through onnxruntime on 1 thread)."""
    base = rates["numpy, 1 thread"][1][0]
    out("")
    out("| path | faces/s, one at a time | faces/s, batch of 256 (numpy: 32) | batch, faces per CPU second "
        "| batch vs numpy 1 thread |")
    out("|---|---|---|---|---|")
    for k, (single, (batch, batch_cpu)) in rates.items():
        out(f"| {k} | {single[0]:.1f} | {batch:.1f} | {batch_cpu:.1f} | {batch / base:.1f}x |")
    goal, goal_cpu = rates["onnxruntime, 1 thread"][1]  # the image graph
    out("")
    out(f"goal (256-point batch, onnxruntime, 1 thread): >= 1000 faces/s and not slower than numpy: "
        f"{goal:.0f} faces/s ({goal_cpu:.0f} per CPU second), {'met' if goal >= 1000 else 'MISSED'} / "
        f"{'not slower' if goal >= base else 'SLOWER'} than numpy ({base:.0f} faces/s)")


if __name__ == "__main__":
    main()

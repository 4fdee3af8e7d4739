"""The ONNX synthesizer (issue 13): the graph's faces are synth's, run by onnxruntime and in a browser.

On the drawn-face bundle: images within one grey level (mean abs) of ``Bundle.synthesize`` at several
points, landmarks within 0.05 px, for a batch of 1 and of 256; an avatar-like face (CM1 into the same
appearance space) alike; bad input as onnxruntime reports it; bundles the export cannot express
refused with one line; the metadata, the mesh files, ``synth --engine onnx``; the web page driven by
a real headless Chromium (skipped when Chromium, node or npm is missing).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
import subprocess
import threading
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from facedisk.cli import main

SIZE = 128
POINTS = np.array([[0, 0], [0.6, 0.2], [-0.5, 0.5], [0.1, -0.9], [-0.8, -0.3], [1.4, 0.3]], np.float32)


@pytest.fixture(scope="module")
def bundle(drawn_bundle):
    from facedisk.model import load_bundle

    return load_bundle(drawn_bundle)


@pytest.fixture(scope="module")
def actor(bundle):
    from facedisk.model import OnnxSynthesizer, bundle_metadata, onnx_graph

    return OnnxSynthesizer(onnx_graph(bundle.face("actor"), size=SIZE, metadata=bundle_metadata(bundle)), threads=1)


def _check_faces(face, out, xy, *, size=SIZE):
    """The graph's outputs against the numpy path's at ``xy``: (mean abs of each image, landmark error)."""
    ref = face.synthesize(xy, size=(size, size))
    err = [np.abs(o[..., ::-1].astype(int) - np.atleast_3d(r).astype(int)).mean() for o, r in zip(out["image"], ref)]
    lm = np.abs(out["landmarks"] - face.landmarks(xy, size=(size, size))).max()
    return np.array(err), float(lm)


@pytest.mark.parametrize("sampling, size, bound", [("bilinear", SIZE, 1.0), ("nearest", 256, 1.0)])
def test_faces_are_synths_at_several_points(bundle, sampling, size, bound):
    """Both samplings within their bounds of the numpy path's pixels (nearest at the default size: at half of
    it, on this drawn face's hard edges, one rim point reaches 1.1 grey levels; see docs/onnx.md)."""
    from facedisk.model import OnnxSynthesizer, onnx_graph

    out = OnnxSynthesizer(onnx_graph(bundle.face("actor"), size=size, sampling=sampling), threads=1)(POINTS)
    err, lm = _check_faces(bundle.face("actor"), out, POINTS, size=size)
    assert out["image"].shape == (len(POINTS), size, size, 3) and out["image"].dtype == np.uint8
    assert err.max() <= bound, err
    assert lm <= 0.05
    np.testing.assert_allclose(out["c"], bundle.disk.disk(POINTS), atol=1e-3)
    assert (out["image"][0] > 0).mean() > 0.2  # a face, not a black square


def test_batch_of_256_equals_its_single_points(bundle, actor):
    rng = np.random.default_rng(3)
    xy = rng.uniform(-1, 1, (256, 2)).astype(np.float32)
    out = actor(xy)
    assert out["image"].shape[0] == 256 and out["landmarks"].shape[0] == 256
    pick = rng.choice(256, 6, replace=False)
    err, lm = _check_faces(bundle.face("actor"), {k: v[pick] for k, v in out.items()}, xy[pick])
    assert err.max() <= 1.0 and lm <= 0.05
    one = actor(xy[pick[0]])
    np.testing.assert_array_equal(one["image"][0], out["image"][pick[0]])


def _run_body(build, inputs: dict):
    """Run the graph pieces ``build(g, *names)`` (a ``_Graph``, its input names) makes, fed ``inputs``; their
    outputs are float32."""
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    from facedisk.model import _onnx as O

    g = O._Graph()
    outs = build(g, *inputs)
    outs = [outs] if isinstance(outs, str) else list(outs)
    graph = helper.make_graph(g.nodes, "t", [helper.make_tensor_value_info(k, numpy_helper.from_array(v).data_type,
                                                                           v.shape) for k, v in inputs.items()],
                              [helper.make_tensor_value_info(o, TensorProto.FLOAT, None) for o in outs],
                              initializer=g.initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", O.OPSET)])
    model.ir_version = 8
    return ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"]).run(None, inputs)


@pytest.mark.parametrize("size", [256, 128, 100, 20])
def test_coarse_grid_interpolates_an_affine_map_exactly(size):
    """A map affine over the image, given at the grid's points, comes back at every pixel (at 100 the last
    grid row and column lie past the image and the cells are cut; at 20 the grid's step is one pixel)."""
    from facedisk.model import _onnx as O

    nodes = O._grid_nodes(size)[:, :2]
    n = O.grid_nodes(size)
    assert nodes.max() > size - 1 >= nodes.max() - O.grid_step(size)  # every pixel in a cell, no cell spare
    planted = np.array([[0.3, -1.2, 40.0], [2.1, 0.7, -5.0], [-0.4, 0.25, 3.0]])  # three planes a x + b y + c
    X = (np.c_[nodes, np.ones(len(nodes))] @ planted.T).T.reshape(3, n, n).astype(np.float32)
    u, dist = _run_body(lambda g, x: O._interpolated(g, x, size), {"X": X})
    ys, xs = np.mgrid[0:size, 0:size]
    want = planted @ np.stack([xs.ravel(), ys.ravel(), np.ones(size * size)])
    np.testing.assert_allclose(u, want[:2], atol=2e-3)
    np.testing.assert_allclose(dist, want[2:], atol=2e-3)


def test_read_index_addresses_the_samples_layout(bundle):
    """The read index the table gives a pixel's floored sample point is its place in the samples' [C, L, K]
    layout (texel t_y * Ws + t_x); the table covers every sample point inside the frame; the outside index
    reads the black columns' texel, past every channel-0 index inside, and its phases hold zeros."""
    from facedisk.model import _onnx as O

    f = O._face_arrays(bundle.face("actor"), SIZE)
    (hp, wp), ws, F, K = O._padded_size(f), O._stride(f), O.PHASES, O.PHASES**2
    L = (hp - 1) * ws - 1
    table, black, chan = O._read_index(f)
    assert table.shape[1] > F * (max(hp, wp) - 2) + 1  # the largest sample point the clipped map reaches
    rng = np.random.default_rng(3)
    x, y = rng.integers(0, F * (wp - 1), 500), rng.integers(0, F * (hp - 1), 500)
    for c in range(3):
        want = np.ravel_multi_index((np.full(500, c), (y // F) * ws + x // F, x % F + F * (y % F)), (3, L, K))
        np.testing.assert_array_equal(table[0, x] + table[1, y] + chan[c, 0], want)
    assert black > table[0, F * (wp - 1) - 1] + table[1, F * (hp - 1) - 1]
    planes = np.concatenate([f.tex0[None], f.tex_c]).reshape(-1, f.channels, hp, ws)  # the mean and every mode
    for c in range(3):
        ty, tx = divmod((black + chan[c, 0]) // K - c * L, ws)
        assert tx >= wp and not planes[:, min(c, f.channels - 1), ty:ty + 2, tx:tx + 2].any()


def test_distinct_columns_rebuild_the_frame_images(bundle):
    """The texture product computes each distinct column of the frame images once: laid out again, its columns
    are the frame images of the mean and of every mode (padding, the border outside the mask, black
    columns), and about a third fewer."""
    from facedisk.model import _onnx as O

    f = O._face_arrays(bundle.face("actor"), SIZE)
    first, expand = O._distinct_columns(f)
    planes = np.concatenate([f.tex0[None], f.tex_c])
    np.testing.assert_array_equal(planes[:, first][:, expand], planes)
    n_texels = f.channels * int(f.frame.mask.sum()) + 1  # the model's texture, and black
    assert len(first) == n_texels < 0.7 * planes.shape[1]


def test_texture_folded_into_the_spline_when_it_has_fewer_terms(bundle):
    """With more appearance parameters than spline terms, the texture is the spline's terms times the modes
    folded into its weights: the same frame images as c times the modes (planted: 40 modes more than terms)."""
    from dataclasses import replace

    from facedisk.model import _onnx as O

    f = O._face_arrays(bundle.face("actor"), SIZE)
    K = len(f.tps_points)
    rng = np.random.default_rng(5)
    kernel, linear = rng.normal(0, 50, (K, K + 42)), rng.normal(0, 5, (2, K + 42))
    f = replace(f, tps_kernel=kernel, tps_linear=linear, tps_constant=rng.normal(0, 1, K + 42),
                tex_c=rng.normal(0, 3, (K + 42, f.tex0.size)).astype(np.float32))
    weights, bias = O._texture_weights(f)
    x = rng.uniform(-0.7, 0.7, (8, 2))
    r2 = ((x[:, None] - f.tps_points[None]) ** 2).sum(-1) * f.epsilon**2
    phi = 0.5 * r2 * np.log(np.maximum(r2, 1e-300))
    c = phi @ kernel + x @ linear + f.tps_constant
    assert weights.shape == (K + 2, f.tex0.size)
    np.testing.assert_allclose(np.c_[phi, x] @ weights + bias, c @ f.tex_c + f.tex0, rtol=0, atol=0.05)
    (graph,) = _run_body(lambda g, cc, kk, xx: O._stage_texture(g, cc, (kk, xx), f),
                         {"c": np.zeros_like(c, np.float32), "phi": phi, "x": x})  # c unused: the fold is
    np.testing.assert_allclose(graph, c @ f.tex_c + f.tex0, rtol=0, atol=0.05)
    assert O._texture_weights(replace(f, tex_c=f.tex_c[:K]))[0] is None  # fewer parameters: c's own product


def test_outside_ramp_sends_a_hair_outside_to_black():
    """Pixels a millionth of a pixel outside the outline read black, those inside or on it do not."""
    from facedisk.model import _onnx as O

    dist = np.array([[-50.0, -1e-3, -1e-6, 0.0, 1e-6, 2.0]], np.float32)
    (ramp,) = _run_body(lambda g, d: O._outside_ramp(g, d, 1234.0), {"dist": dist})
    np.testing.assert_array_equal(ramp, [[1234.0, 1234.0, 1234.0, 0.0, 0.0, 0.0]])


def test_graph_without_image_for_mesh_hosts(bundle, actor):
    from facedisk.model import OnnxSynthesizer, onnx_graph

    light = OnnxSynthesizer(onnx_graph(bundle.face("actor"), size=SIZE, image=False), threads=1)
    out, full = light(POINTS), actor(POINTS)
    assert sorted(out) == ["c", "landmarks", "texture"]
    for k in out:
        np.testing.assert_array_equal(out[k], full[k])
    with pytest.raises(ValueError, match="no image output"):
        light.synthesize(POINTS)


def test_numpy_path_renders_on_one_blas_thread(bundle, monkeypatch):
    """The numpy baseline: render's tiny products run on one BLAS thread (threads only waited on each other,
    ~5x slower), and the caller's BLAS setting is back afterwards."""
    from threadpoolctl import threadpool_info, threadpool_limits

    model = bundle.model
    seen, texture_instance = [], type(model).texture_instance

    def spy(self, *args, **kwargs):
        seen.append({i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"})
        return texture_instance(self, *args, **kwargs)

    monkeypatch.setattr(type(model), "texture_instance", spy)
    with threadpool_limits(limits=2, user_api="blas"):
        before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
        model.render(np.zeros(model.n_params), size=(32, 32))
        after = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert seen == [{1}]
    assert after == before and set(before) == {2}


def test_an_avatar_face_through_cm1(bundle):
    """A face whose mapping is CM1 (an AvatarMapping) exports and matches its numpy synthesis too."""
    from facedisk.model import Face, OnnxSynthesizer, onnx_graph

    d = bundle.disk
    key = d.params[d.key_indices]
    mapping = d.avatar_mapping(d.params[d.key_indices[0]] + 0.6 * (key - key[0]))  # a milder character
    face = Face("mild", bundle.model, mapping)
    xy = POINTS[:4]
    out = OnnxSynthesizer(onnx_graph(face, size=SIZE), threads=1)(xy)
    err, lm = _check_faces(face, out, xy)
    assert err.max() <= 1.0 and lm <= 0.05
    np.testing.assert_allclose(out["c"], mapping(xy), atol=1e-3)


def test_bad_input_as_onnxruntime_reports_it(actor):
    from onnxruntime.capi.onnxruntime_pybind11_state import InvalidArgument

    s = actor.session
    with pytest.raises(InvalidArgument, match="disk_xy"):
        s.run(None, {"disk_xy": np.zeros(2, np.float32)})  # rank 1
    with pytest.raises(InvalidArgument, match="disk_xy"):
        s.run(None, {"disk_xy": np.zeros((2, 3), np.float32)})
    with pytest.raises(InvalidArgument):
        s.run(None, {"disk_xy": np.zeros((2, 2), np.float64)})
    xy = np.array([[0.2, 0.1], [np.nan, 0.0], [np.inf, 0.3]], np.float32)
    img, lm, c = s.run(["image", "landmarks", "c"], {"disk_xy": xy})
    assert img[1:].max() == 0 and np.isnan(lm[1:]).all() and np.isnan(c[1:]).all()  # black, NaN: never garbage
    np.testing.assert_array_equal(img[0], actor(xy[:1])["image"][0])
    with pytest.raises(ValueError, match="finite"):
        actor(xy)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        actor(np.zeros((2, 3)))
    empty = actor(np.zeros((0, 2)))  # an empty batch: empty outputs, not an error
    assert empty["image"].shape == (0, SIZE, SIZE, 3) and empty["landmarks"].shape[0] == 0


def test_export_refuses_what_it_cannot_express(bundle, drawn_bundle, tmp_path, capsys):
    from facedisk.model import Bundle, Face, onnx_graph

    with pytest.raises(ValueError, match="not a thin-plate spline"):
        onnx_graph(Face("odd", bundle.model, lambda xy: np.zeros((len(xy), bundle.disk.n_params))))
    bare = Bundle(disk=bundle.disk, model=None, metadata={}).save(tmp_path / "bare.h5")
    assert main(["export", str(bare), "--onnx", str(tmp_path / "a.onnx")]) == 2
    assert "no appearance model" in capsys.readouterr().err
    assert main(["export", str(drawn_bundle), "--onnx", str(tmp_path / "b.onnx"), "--face", "bob"]) == 2
    err = capsys.readouterr().err.strip()
    assert "no face 'bob'" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "a.onnx").exists() and not (tmp_path / "b.onnx").exists()
    with pytest.raises(ValueError, match="sampling: expected one of nearest, bilinear, got 'cubic'"):
        onnx_graph(bundle.face("actor"), sampling="cubic")


def test_metadata_names_the_bundle(bundle, drawn_bundle, actor, monkeypatch):
    from facedisk.model import Bundle, bundle_metadata
    from facedisk.model._onnx import OPSET

    m = actor.metadata
    assert m["bundle"] == drawn_bundle.name and m["face"] == "actor" and m["opset"] == str(OPSET)
    assert m["sampling"] == "nearest"
    assert m["sha256"] == hashlib.sha256(drawn_bundle.read_bytes()).hexdigest()
    table = {"sectors": [{"name": "joy", "from_deg": 10.0, "to_deg": 80.0}]}
    monkeypatch.setattr(Bundle, "sector_table", lambda self: table, raising=False)
    assert json.loads(bundle_metadata(bundle)["sectors"]) == table


def test_export_command_with_mesh_files(drawn_bundle, bundle, tmp_path):
    import onnx

    out = tmp_path / "face.onnx"
    glb = tmp_path / "m.glb"
    assert main(["export", str(drawn_bundle), "--onnx", str(out), "--size", "96", "--mesh", str(glb)]) == 0
    model = onnx.load(str(out))
    assert [o.name for o in model.graph.output] == ["image", "landmarks", "c", "texture"]
    assert {op.domain for op in model.opset_import} == {""}  # standard operators only
    fr = bundle.model.frame
    data = glb.read_bytes()
    magic, version, total = struct.unpack("<4sII", data[:12])
    assert magic == b"glTF" and version == 2 and total == len(data)
    n = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20 : 20 + n])
    counts = [a["count"] for a in doc["accessors"]]
    assert counts == [fr.n_points, fr.n_points, 3 * fr.n_triangles]
    assert main(["export", str(drawn_bundle), "--onnx", str(out), "--mesh", str(tmp_path / "m.json")]) == 0
    mesh = json.loads((tmp_path / "m.json").read_text())
    assert np.array_equal(mesh["triangles"], fr.triangles)
    uv = np.array(mesh["uv"])
    assert uv.shape == (fr.n_points, 2) and (uv > 0).all() and (uv < 1).all()
    # the UVs address the texture output where the landmarks output puts the same points of the face
    from facedisk.model import OnnxSynthesizer

    res = OnnxSynthesizer(out, threads=1)(np.zeros((1, 2), np.float32))
    tex, img, lm = res["texture"][0], res["image"][0], res["landmarks"][0]
    t = tex[np.rint(uv[:, 1] * fr.height - 0.5).astype(int), np.rint(uv[:, 0] * fr.width - 0.5).astype(int)]
    r = np.clip(np.rint(lm).astype(int), 0, len(img) - 1)
    i = img[r[:, 1], r[:, 0]]
    d = np.abs(t.astype(int) - i.astype(int)).max(axis=1)
    assert np.median(d) <= 12, np.sort(d)


def test_synth_engine_onnx(drawn_bundle, tmp_path):
    import cv2

    for engine in ("numpy", "onnx"):
        assert main(["synth", str(drawn_bundle), "--at", "0.4,-0.3", "--out", str(tmp_path / f"{engine}.png"),
                     "--size", "96", "--engine", engine]) == 0
    a, b = (cv2.imread(str(tmp_path / f"{e}.png")).astype(int) for e in ("numpy", "onnx"))
    assert a.shape == b.shape and np.abs(a - b).mean() <= 1.0


# --------------------------------------------------------------------------- the web page
_DRAG = r"""
const { chromium } = require("playwright-core");
(async () => {
  const [url, x, y] = [process.argv[2], +process.argv[3], +process.argv[4]];
  const browser = await chromium.launch({ executablePath: process.env.CHROMIUM,
    args: ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"] });
  const page = await browser.newPage();
  await page.goto(url);
  if (!(await page.evaluate(() => window.facedisk.ready))) {
    console.log(JSON.stringify({ error: await page.evaluate(() => window.facedisk.error) }));
    return browser.close();
  }
  const box = await page.locator("#disk").boundingBox();
  const cx = box.x + 160, cy = box.y + 160;
  await page.mouse.move(cx, cy); await page.mouse.down();
  for (let k = 1; k <= 8; k++) await page.mouse.move(cx + 150 * x * k / 8, cy - 150 * y * k / 8);
  await page.mouse.up();
  await page.waitForFunction(() => !window.facedisk.busy && !window.facedisk.pending);
  console.log(JSON.stringify(await page.evaluate(() => {
    const s = window.facedisk, c = document.getElementById("face");
    const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
    const rgb = []; for (let i = 0; i < d.length; i += 4) rgb.push(d[i], d[i + 1], d[i + 2]);
    return { rendered: s.rendered, runs: s.runs, error: s.error, rgb };
  })));
  await browser.close();
})().catch(e => { console.log(JSON.stringify({ error: String(e) })); process.exit(1); });
"""


def _playwright() -> Path:
    """node_modules holding playwright-core (npm install into a cache once); skips when it cannot be had."""
    for tool in ("node", "npm"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed (apt-get install nodejs npm)")
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "facedisk" / "playwright-core"
    modules = cache / "node_modules"
    if not (modules / "playwright-core").is_dir():
        r = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--prefix", str(cache), "playwright-core"],
                           capture_output=True, text=True, timeout=600)
        if r.returncode:
            pytest.skip(f"npm could not install playwright-core: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
    return modules


@pytest.fixture
def served(tmp_path):
    """An HTTP server over tmp_path: (base URL)."""
    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(_QuietHandler, directory=str(tmp_path)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.mark.slow
def test_web_page_drag_shows_the_face(drawn_bundle, actor, tmp_path, served, capsys):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium)")
    modules = _playwright()
    assert main(["export", str(drawn_bundle), "--onnx", str(tmp_path / "face.onnx"), "--size", str(SIZE),
                 "--html", str(tmp_path / "index.html")]) == 0
    if not (tmp_path / "ort" / "ort.wasm.min.js").is_file():
        pytest.skip(f"onnxruntime-web could not be vendored: {capsys.readouterr().out.strip()}")
    (tmp_path / "drag.js").write_text(_DRAG)
    r = subprocess.run(["node", str(tmp_path / "drag.js"), f"{served}/index.html", "0.5", "0.3"], capture_output=True,
                       text=True, timeout=300, env={**os.environ, "NODE_PATH": str(modules), "CHROMIUM": chromium})
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res.get("error") is None, res.get("error")
    assert res["runs"] >= 2  # the first face, then the dragged ones
    np.testing.assert_allclose(res["rendered"], [0.5, 0.3], atol=0.01)
    web = np.array(res["rgb"], np.uint8).reshape(SIZE, SIZE, 3)
    native = actor(np.array([res["rendered"]], np.float32))["image"][0]
    assert np.abs(web.astype(int) - native.astype(int)).mean() <= 0.05
    assert (web > 0).mean() > 0.2


def test_bad_sizes_threads_paths_and_far_points_are_refused_by_name(bundle, drawn_bundle, tmp_path):
    """A bundle given as the ONNX output is kept (it was replaced); a size of 8.5, 0 or 10**6 and 10**6 threads
    (a hang) are named; a point far outside the disk is projected onto it, not overflowed to float32 inf."""
    from facedisk.model import OnnxFace, OnnxSynthesizer, export_onnx, onnx_graph, write_mesh

    other = tmp_path / "copy.h5"
    shutil.copy(drawn_bundle, other)
    before = other.read_bytes()
    with pytest.raises(FileExistsError, match="is not an ONNX model; refusing to overwrite it"):
        export_onnx(bundle, other, size=16, image=False)
    assert other.read_bytes() == before
    with pytest.raises(FileNotFoundError, match="no such folder"):
        export_onnx(bundle, tmp_path / "missing" / "f.onnx", size=16, image=False)
    out = export_onnx(bundle, tmp_path / "f.onnx", size=16, image=False)
    assert export_onnx(bundle, out, size=16, image=False) == out  # an ONNX model is replaced
    face = bundle.face("actor")
    for bad in (8.5, 0, 10**6, 4096, np.nan, "64"):  # 4096: about 13 minutes
        with pytest.raises(ValueError, match=r"^size: expected a side in pixels in \[8, 2048\], got"):
            onnx_graph(face, size=bad, image=False)
    with pytest.raises(ValueError, match=r"^size: expected a side in pixels in \[8, 2048\], got 0"):
        write_mesh(face, tmp_path / "m.json", size=0)
    with pytest.raises(ValueError, match=r"^size: expected \(height, width\), got 16"):
        OnnxFace(face).synthesize([0, 0], size=16)
    for bad in (10**6, -1, 1.5):
        with pytest.raises(ValueError, match=r"^threads: expected an integer in \[0, 1024\]"):
            OnnxSynthesizer(out, threads=bad)
    run = OnnxSynthesizer(out, threads=1)
    np.testing.assert_array_equal(run([[1e40, 0.0]])["c"], run([[1.0, 0.0]])["c"])

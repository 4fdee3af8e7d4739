"""Scale (issue 15): the streamed appearance model equals the in-memory one; landmarks in bulk (--npy)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from facedisk.capture import Session, Status
from facedisk.cli import main


@pytest.fixture(scope="module")
def actor_frames(sample_dir):
    """400 frames of the sample actor (every 7th of its 2 800 first), and their exact landmarks."""
    import cv2

    rows = np.arange(0, 2800, 7)
    with np.load(sample_dir / "sample_actor_truth.npz") as z:
        L = z["landmarks"][rows].astype(np.float64)
    cap = cv2.VideoCapture(str(sample_dir / "sample_actor.mp4"))
    images = []
    for k in range(rows[-1] + 1):
        ok, img = cap.read()
        assert ok
        if k % 7 == 0:
            images.append(img)
    cap.release()
    return images, L


def _model(images, L, **kw):
    from facedisk.model import AppearanceModel

    return AppearanceModel.from_estimate(images, L, size=48, color="rgb", progress=False, **kw)


def _same_model(a, b, *, modes: int, atol: float):
    """The leading appearance modes (their shares, directions, sample parameters) and the mean texture agree."""
    assert_allclose(a.variance_ratio[:modes], b.variance_ratio[:modes], atol=atol)
    assert_allclose(a.texture_model.mean, b.texture_model.mean, atol=50 * atol)
    for j in range(modes):  # a mode is defined up to its sign
        sa, sb = a.params[:, j], b.params[:, j]
        sb = np.sign(sa @ sb) * sb
        assert_allclose(sa / sa.std(), sb / sa.std(), atol=20 * atol)


def test_streamed_model_equals_in_memory(actor_frames):
    images, L = actor_frames
    in_memory = _model(images, L)  # the textures in memory, exact PCA (today's 3 000-frame build)
    # what a 51 000-frame build does: float16 textures in a temporary HDF5 file, randomized PCA in passes
    streamed = _model(images, L, memory_limit=1, svd="randomized", chunk_size=64)
    assert in_memory.n_params == streamed.n_params
    _same_model(in_memory, streamed, modes=8, atol=1e-3)


def test_mapped_texture_sampling_equals_serial(actor_frames):
    images, L = actor_frames
    seen = []

    def backwards(fn, items):  # any order, as a cluster returns them
        for item in reversed(list(items)):
            seen.append(item[0])
            yield item, fn(item)

    serial = _model(images[:120], L[:120], chunk_size=32)
    mapped = _model(lambda rows: (images[r] for r in rows), L[:120], chunk_size=32, map_chunks=backwards)
    assert seen == [96, 64, 32, 0]
    assert_allclose(mapped.texture_model.components, serial.texture_model.components, atol=1e-9)
    assert_allclose(mapped.params, serial.params, atol=1e-9)


def test_mapped_sampling_needs_a_provider_of_rows(actor_frames):
    images, L = actor_frames
    with pytest.raises(ValueError, match="map_chunks needs a callable images"):
        _model(images[:20], L[:20], map_chunks=lambda fn, items: ((i, fn(i)) for i in items))


# --------------------------------------------------------------------------- landmarks import --npy
def _session(tmp_path, name, n=40):
    from _video_helpers import make_video

    video = tmp_path / f"{name}.mp4"
    make_video(video, n=n, size=(96, 64))
    path = tmp_path / f"{name}.h5"
    assert main(["import", str(video), str(path)]) == 0
    return path


def _planted(n, n_points=68, seed=0):
    rng = np.random.default_rng(seed)
    L = np.full((n, n_points, 2), np.nan, np.float32)
    rows = np.sort(rng.choice(n, n // 2, replace=False))
    L[rows] = rng.uniform(2, 60, (len(rows), n_points, 2)).astype(np.float32)
    L[rows[0], 5] = np.nan  # a frame with a point missing
    return L, rows


def test_npy_round_trip(tmp_path, capsys):
    src = _session(tmp_path, "src")
    L, rows = _planted(40)
    npy = tmp_path / "planted.npy"
    np.save(npy, L)
    assert main(["landmarks", "import", str(src), "--npy", str(npy)]) == 0
    assert f"imported {len(rows)} frames" in capsys.readouterr().out
    out = tmp_path / "export.npy"
    assert main(["landmarks", "export", str(src), "--npy", str(out)]) == 0
    assert_array_equal(np.load(out), L)  # NaN where none, the frame's missing point too
    dst = _session(tmp_path, "dst")
    assert main(["landmarks", "import", str(dst), "--npy", str(out), "--source", "user:anna"]) == 0
    with Session.open(dst) as s:
        assert_array_equal(s.landmarks, L)
        assert_array_equal(np.flatnonzero(s.status == Status.MANUAL), rows)
        assert {s.set_by[int(k)] for k in rows} == {"user:anna"}


def test_npy_import_never_replaces_a_person_silently(tmp_path, capsys):
    path = _session(tmp_path, "s")
    L, rows = _planted(40)
    with Session.open(path, mode="r+") as s:
        s.set_landmarks([rows[3]], L[rows[3]] + 1, status=Status.CORRECTED, source="user:bob")
    npy = tmp_path / "planted.npy"
    np.save(npy, L)
    assert main(["landmarks", "import", str(path), "--npy", str(npy)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"frames [{rows[3]}]" in err and "--force" in err
    with Session.open(path) as s:  # nothing written
        assert int((s.status != Status.NONE).sum()) == 1
        assert_allclose(s.landmarks[rows[3]], L[rows[3]] + 1)
    assert main(["landmarks", "import", str(path), "--npy", str(npy), "--force"]) == 0
    with Session.open(path) as s:
        assert_array_equal(s.landmarks, L)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((39, 68, 2), np.float32), r"expected a float array of shape \(40, 68, 2\).*\(39, 68, 2\)"),
    (np.zeros((40, 68, 2), np.int32), "expected a float array"),
    (np.full((40, 68, 2), np.inf, np.float32), "infinite coordinates"),
])
def test_npy_import_errors(tmp_path, capsys, bad, message):
    path = _session(tmp_path, "s")
    npy = tmp_path / "bad.npy"
    np.save(npy, bad)
    assert main(["landmarks", "import", str(path), "--npy", str(npy)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(npy) in err
    assert re.search(message, err)
    (tmp_path / "text.npy").write_text("not an array")
    assert main(["landmarks", "import", str(path), "--npy", str(tmp_path / "text.npy")]) == 2
    assert "not a .npy array" in capsys.readouterr().err


def test_cluster_commands_name_distributed_when_missing(tmp_path, monkeypatch, capsys):
    import sys

    paths = [_session(tmp_path, name) for name in ("a", "b")]
    L, rows = _planted(40)
    L[rows, 5] = 10.0  # every frame with landmarks complete: anchors enough to start
    np.save(tmp_path / "l.npy", L)
    for p in paths:
        assert main(["landmarks", "import", str(p), "--npy", str(tmp_path / "l.npy")]) == 0
    capsys.readouterr()
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if it were not installed
    assert main(["track", *map(str, paths), "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "needs dask.distributed" in err and "pip install distributed" in err

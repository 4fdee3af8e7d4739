"""The control disk on the sample actor, whose expression activations are known exactly.

Checked (issue 4): every basic expression gets a direction; each direction's
nearest samples are dominated by one expression (purity >= 80%); mixtures of
neighbouring directions sit between them on the disk; the tour is optimal.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

BASIC = ("joy", "surprise", "fear", "anger", "disgust", "sadness")


def _truth(sample_dir):
    with np.load(sample_dir / "sample_actor_truth.npz", allow_pickle=False) as z:
        return z["landmarks"].astype(np.float64), z["activations"].astype(np.float64), [str(e) for e in
                                                                                       z["expressions"]]


def _check(disk, act, names, *, min_sector=0.8):
    from facedisk.model._report_disk import direction_purity, mixture_betweenness, mixture_summary

    rows = direction_purity(disk, act, names=names)
    found = {r["expression"] for r in rows if r["purity"] >= 0.8}
    assert set(BASIC) <= found, rows
    assert min(r["purity"] for r in rows) >= 0.8, rows
    mix = mixture_summary(mixture_betweenness(disk, act, names=names))
    print(json.dumps({"purity": rows, "mixtures": mix}, indent=1))
    assert mix["neighbour_pairs"]["pairs"] >= 3
    # mixtures of neighbouring expressions are placed in sectors bounded by their components' directions
    assert mix["neighbour_pairs"]["in_component_sector"] >= min_sector, mix
    assert disk.tour_proven_optimal and disk.tour_gap <= 1e-9
    return rows, mix


@pytest.mark.slow
def test_shape_space_disk(sample_dir):
    """The disk of the actor's landmark shapes (Procrustes + PCA): no video decoding."""
    from facedisk.model import ControlDisk
    from facedisk.model._procrustes import generalized_procrustes

    L, act, names = _truth(sample_dir)
    L, act = L[::2], act[::2]
    aligned = generalized_procrustes(L)[0]
    X = aligned.reshape(len(L), -1)
    X = X - X.mean(0)
    u, s, _ = np.linalg.svd(X, full_matrices=False)
    params = u[:, :30] * s[:30]
    disk = ControlDisk.from_estimate(params)
    assert act[disk.neutral_index].max() < 0.1  # the densest sample is a neutral face
    _check(disk, act, names)


@pytest.mark.slow
def test_build_from_the_video(sample_dir, tmp_path):
    """facedisk build on the sample video with its true landmarks (as manual): the whole pipeline."""
    from facedisk.capture._session import Session, Status
    from facedisk.cli import main

    L, act, names = _truth(sample_dir)
    session = tmp_path / "s.h5"
    with Session.create(session, video=sample_dir / "sample_actor.mp4", scheme="ibug68") as s:
        s.set_landmarks(np.arange(len(L)), L, status=Status.MANUAL, source="truth")
    bundle = tmp_path / "b.h5"
    report = tmp_path / "report"
    assert main(["build", str(session), "--out", str(bundle), "--report", str(report),
                 "--truth", str(sample_dir / "sample_actor_truth.npz")]) == 0
    from facedisk.model import load_bundle

    b = load_bundle(bundle)
    _check(b.disk, act, names, min_sector=0.75)
    r = json.loads((report / "report.json").read_text())["report"]
    assert r["purity"] and r["mixture_summary"]["neighbour_pairs"]["in_component_sector"] >= 0.75
    face = b.synthesize([0.0, 0.0], size=(128, 128))[0]
    assert face.shape == (128, 128, 3) and face.std() > 10

"""Peer tracker for bench_track.py: menpofit 0.7.1 HolisticAAM, run in its own virtual environment.

Run by ``bench/bench_track.py`` in a subprocess with ``/work/peers-venv/bin/python`` (built by
``bench/setup_peers.sh``); never imported by the product. Same protocol as ours: trained on the
given ground-truth frames only, every other frame fitted from the previous frame's result, the
annotated frames reset to their ground truth, one core.

usage: python _peer_menpofit.py FRAMES.npy LANDMARKS.npy TRAIN_IDX.npy N_FRAMES ALGO OUT.npz
       ALGO: wiberg | projectout
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import sys
import time

import numpy as np
import scipy.integrate

# menpofit 0.7.1 on numpy 2 / scipy 1.17: three one-line shims, in this peer process only
if not hasattr(scipy.integrate, "simps"):
    scipy.integrate.simps = scipy.integrate.simpson
if not hasattr(np, "Inf"):
    np.Inf = np.inf
if not hasattr(np, "alltrue"):
    np.alltrue = np.all


def main(argv):
    frames_path, lm_path, train_path, n_frames, algo, out = argv
    import menpo.image
    from menpo.shape import PointCloud
    from menpofit.aam import (HolisticAAM, LucasKanadeAAMFitter, ProjectOutInverseCompositional,
                              WibergInverseCompositional)

    frames = np.load(frames_path, mmap_mode="r")
    lm = np.load(lm_path).astype(np.float64)
    train = [int(i) for i in np.load(train_path)]
    n = int(n_frames)

    def image(k):
        return menpo.image.Image(np.asarray(frames[k], np.float64) / 255.0)

    def pc(xy):
        return PointCloud(np.ascontiguousarray(xy[:, ::-1]))  # menpo points are (y, x)

    t0 = time.perf_counter()
    imgs = []
    for k in train:
        im = image(k)
        im.landmarks["PTS"] = pc(lm[k])
        imgs.append(im)
    aam = HolisticAAM(imgs, group="PTS", verbose=False)
    cls = {"wiberg": WibergInverseCompositional, "projectout": ProjectOutInverseCompositional}[algo]
    fitter = LucasKanadeAAMFitter(aam, lk_algorithm_cls=cls)
    t_train = time.perf_counter() - t0

    pred = np.full((n, lm.shape[1], 2), np.nan)
    shape = lm[0].copy()
    is_train = set(train)
    t_fit = c_fit = 0.0
    n_fit = 0
    for k in range(n):
        if k in is_train:
            shape = lm[k].copy()
        else:
            im = image(k)
            t1, c1 = time.perf_counter(), time.process_time()
            res = fitter.fit_from_shape(im, pc(shape))
            t_fit += time.perf_counter() - t1
            c_fit += time.process_time() - c1
            n_fit += 1
            shape = res.final_shape.points[:, ::-1].copy()
            if not np.all(np.isfinite(shape)):
                shape = pred[k - 1] if k else lm[0].copy()
        pred[k] = shape
    np.savez(out, pred=pred, t_fit=t_fit, c_fit=c_fit, n_fit=n_fit, t_train=t_train)
    print(f"menpofit {algo}: {n_fit} frames in {t_fit:.1f} s ({n_fit / max(t_fit, 1e-9):.1f} frames/s), "
          f"trained in {t_train:.1f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

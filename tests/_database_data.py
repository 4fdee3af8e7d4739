"""The curation dev case (the sample actor with planted faults) for the gate and database tests."""

from __future__ import annotations

import numpy as np

#: Frames of the dev case in the tests (all the planted stretches fit in them).
DEV_FRAMES = 900


def make_dev_case(out_dir, *, seed: int = 0) -> dict:
    """Render the dev case into ``out_dir``; ``paths`` and the truth arrays."""
    from facedisk.capture import render_occluded_sample

    paths = render_occluded_sample(out_dir, n_frames=DEV_FRAMES, seed=seed, progress=False)
    with np.load(paths["truth"], allow_pickle=False) as z:
        truth = {k: z[k] for k in z.files}
    return {"paths": paths, "truth": truth}


def other_faults(truth, *, but: str) -> np.ndarray:
    """Frames with a planted fault other than ``but`` (precision ignores them: a gate may call them too)."""
    out = truth["occlusion_cover"] > 0 if but != "occlusion" else np.zeros(len(truth["occlusion_cover"]), bool)
    for name in ("occlusion", "blur", "outside", "lighting", "pose", "status", "confidence"):
        if name != but:
            out = out | truth[f"flags_{name}"]
    return out


def precision_recall(called, truth, ignore) -> tuple:
    """Precision (ignoring ``ignore`` frames) and recall of ``called`` against ``truth``."""
    called, truth, ignore = (np.asarray(a, bool) for a in (called, truth, ignore))
    tp = int((called & truth).sum())
    fp = int((called & ~truth & ~ignore).sum())
    return tp / max(tp + fp, 1), tp / max(int(truth.sum()), 1)

"""Build a model bundle from sessions: appearance model, control disk, bundle, report.

Every frame of every session that has landmarks (status MANUAL, TRACKED or
CORRECTED, all points finite) is a sample. The frames are decoded once, in
order, and streamed into :meth:`model.AppearanceModel.from_estimate`; its
training parameters feed :meth:`model.ControlDisk.from_estimate`; everything
goes into one bundle (:func:`model.save_bundle`) and, optionally, a report
(:func:`model._report_disk.write_disk_report`).

The paper's claim on the key expressions (an appearance model trained on the
25-30 key expressions alone is enough) is measured twice: in the appearance
space (:func:`model._disk.key_expression_reconstruction`) and on the images,
with an appearance model trained on the key frames only, a model trained on as
many random frames, and the full model, all three projecting the same held-out
frames (shape error in pixels, texture error in grey levels).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

__all__ = ["build_bundle", "collect_samples", "USABLE_STATUSES"]

#: Session statuses whose landmarks are used.
USABLE_STATUSES = ("MANUAL", "TRACKED", "CORRECTED")


def _tqdm(iterable=None, **kw):
    from tqdm.auto import tqdm

    return tqdm(iterable, disable=None, **kw)


def collect_samples(session_paths) -> dict:
    """The usable frames of the sessions.

    Parameters
    ----------
    session_paths : sequence of str or Path

    Returns
    -------
    samples : dict
        ``session (N,)`` session number, ``frame (N,)`` frame index,
        ``landmarks (N, P, 2)`` float64, ``paths`` (list of Path), ``sha256``
        (list of each session file's hash), ``video_sha256``, ``schemes``.
    """
    from facedisk.model._bundle import sha256_file

    from ._session import Session, Status

    paths = [Path(p) for p in session_paths]
    if not paths:
        raise ValueError("sessions: expected at least one session file")
    usable = [int(getattr(Status, s)) for s in USABLE_STATUSES]
    sess, frames, lms, shas, vshas, schemes = [], [], [], [], [], []
    n_points = None
    for i, p in enumerate(paths):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such session file")
        with Session.open(p, mode="r") as s:
            L = np.asarray(s.landmarks, dtype=np.float64)
            st = np.asarray(s.status)
            ok = np.isin(st, usable) & np.isfinite(L).all(axis=(1, 2))
            if n_points is None:
                n_points = L.shape[1]
            elif L.shape[1] != n_points:
                raise ValueError(f"{p}: has {L.shape[1]} landmarks per frame, {paths[0]} has {n_points}")
            idx = np.flatnonzero(ok)
            sess.append(np.full(len(idx), i))
            frames.append(idx)
            lms.append(L[idx])
            vshas.append(s.video_sha256)
            schemes.append(str(getattr(s.scheme, "name", s.scheme)))
        shas.append(sha256_file(p))
    return {"session": np.concatenate(sess), "frame": np.concatenate(frames), "landmarks": np.concatenate(lms),
            "paths": paths, "sha256": shas, "video_sha256": vshas, "schemes": schemes}


def _frames(paths, session_idx, frame_idx, *, desc="decoding frames"):
    """Yield the images of the selected frames, decoding each session's video in order."""
    from ._session import Session

    order = np.lexsort((frame_idx, session_idx))
    if not np.array_equal(order, np.arange(len(order))):
        raise ValueError("internal: samples must be sorted by session and frame")
    bar = _tqdm(total=len(frame_idx), desc=desc, unit="frame")
    try:
        for i, p in enumerate(paths):
            want = frame_idx[session_idx == i]
            if not len(want):
                continue
            with Session.open(p, mode="r") as s:
                src = s.source()
                try:
                    if len(want) < 0.2 * s.n_frames:  # sparse: seek
                        for f in want:
                            yield src.read(int(f))
                            bar.update(1)
                    else:
                        wanted = set(int(f) for f in want)
                        got = 0
                        for index, _t, image in src:
                            if index in wanted:
                                yield image
                                bar.update(1)
                                got += 1
                                if got == len(wanted):
                                    break
                        if got != len(wanted):
                            raise ValueError(f"{p}: the video ended after {got} of the {len(wanted)} frames "
                                             "with landmarks")
                finally:
                    src.close()
    finally:
        bar.close()


def _read_frames(paths, session_idx, frame_idx):
    from ._session import Session

    out = [None] * len(frame_idx)
    for i, p in enumerate(paths):
        rows = np.flatnonzero(session_idx == i)
        if not len(rows):
            continue
        with Session.open(p, mode="r") as s:
            src = s.source()
            try:
                for r in rows:
                    out[r] = src.read(int(frame_idx[r]))
            finally:
                src.close()
    return out


def _model_errors(model, images, landmarks):
    """RMS shape error (pixels) and texture error (grey levels) of ``model`` projecting ``images``."""
    c, det = model.project_batch(images, landmarks, return_details=True)
    shape = model.shape_instance(c, pose=None)
    # shape in image pixels: frame -> image pose of each sample
    pose = det["pose"]
    img_shape = np.einsum("nij,npj->npi", pose[:, :, :2], shape) + pose[:, None, :, 2]
    shape_rms = float(np.sqrt(((img_shape - landmarks) ** 2).sum(-1).mean()))
    tex = model.texture_instance(c, offsets=det["offsets"], scales=det["scales"])
    tex_rms = float(np.sqrt(((np.asarray(tex, np.float64) - np.asarray(det["texture"], np.float64)) ** 2).mean()))
    return shape_rms, tex_rms


def appearance_claim(paths, samples, key_rows, full_model, *, size, color, n_eval=300, seed=0) -> dict:
    """Key-expression model vs random-frames model vs full model on the same frames (images)."""
    from facedisk.model import AppearanceModel

    rng = np.random.default_rng(seed)
    n = len(samples["frame"])
    key_rows = np.asarray(key_rows)
    rand_rows = np.sort(rng.choice(np.setdiff1d(np.arange(n), key_rows), len(key_rows), replace=False))
    eval_rows = np.sort(rng.choice(n, min(n_eval, n), replace=False))
    S, F, L = samples["session"], samples["frame"], samples["landmarks"]
    out = {"n_key": int(len(key_rows)), "n_eval": int(len(eval_rows))}
    eval_imgs = _read_frames(paths, S[eval_rows], F[eval_rows])
    models = {"full": full_model}
    for name, rows in (("key", key_rows), ("random", rand_rows)):
        rows = np.sort(rows)
        imgs = _read_frames(paths, S[rows], F[rows])
        models[name] = AppearanceModel.from_estimate(imgs, L[rows], size=size, color=color, progress=False)
    for name, m in models.items():
        s_rms, t_rms = _model_errors(m, eval_imgs, L[eval_rows])
        out[name] = {"n_params": int(m.n_params), "shape_rms_px": s_rms, "texture_rms": t_rms}
    return out


def build_bundle(session_paths, out, *, report=None, neutral_frame=None, k: int = 8, size: int = 96,
                 color: str = "rgb", n_key: int = 27, bandwidth=None, truth=None, claim: bool = True,
                 progress: bool = True) -> dict:
    """Build a bundle (and a report) from sessions.

    Parameters
    ----------
    session_paths : sequence of str or Path
        Session files; every frame with landmarks is used.
    out : str or Path
        The bundle file to write.
    report : str or Path, optional
        Folder of the report (not written when omitted).
    neutral_frame : int, optional
        Frame of the *first* session showing the neutral face (it must have
        landmarks); by default the densest sample (see :func:`model._disk.estimate_neutral`).
    k : int, optional
        Hull dimensions.
    size : int, optional
        Reference-frame size of the appearance model.
    color : {"rgb", "grey"}, optional
        Texture channels of the appearance model.
    n_key : int, optional
        Key expressions (A-database).
    bandwidth : float, optional
        Mean-shift bandwidth (radians); default: the data rule.
    truth : str or Path, optional
        A ``.npz`` with ``activations (n_frames, n_expr)`` (and ``expressions``) of
        the first session's frames (the sample actor's truth): adds purity and
        mixture figures to the report. Default: ``<video stem>_truth.npz`` beside
        the first session's video when it exists.
    claim : bool, optional
        Measure the key-expression claim on the images (trains two more small models).
    progress : bool, optional

    Returns
    -------
    result : dict
        ``bundle`` (path), ``report`` (index.html or None), ``summary`` (the bundle's).
    """
    from facedisk.model import AppearanceModel, ControlDisk, save_bundle
    from facedisk.model._bundle import load_bundle
    from facedisk.model._disk import key_expression_reconstruction

    t_all = time.perf_counter()
    timings = {}
    out = Path(out)
    if color not in ("rgb", "grey"):
        raise ValueError(f"color: expected 'rgb' or 'grey', got {color!r}")
    from facedisk.model._bundle import _is_bundle

    if out.exists() and not _is_bundle(out):
        raise FileExistsError(f"{out}: exists and is not a facedisk bundle; refusing to overwrite it")
    out.parent.mkdir(parents=True, exist_ok=True)  # before the work, not after it
    t0 = time.perf_counter()
    samples = collect_samples(session_paths)
    paths = samples["paths"]
    n = len(samples["frame"])
    from facedisk.model._disk import MIN_SAMPLES

    if n < MIN_SAMPLES:
        raise ValueError(f"{', '.join(map(str, paths))}: only {n} frame(s) with landmarks; a control disk needs "
                         f"at least {MIN_SAMPLES} (track the video first: 'facedisk track')")
    neutral_row = None
    if neutral_frame is not None:
        hit = np.flatnonzero((samples["session"] == 0) & (samples["frame"] == int(neutral_frame)))
        if not len(hit):
            raise ValueError(f"{paths[0]}: --neutral-frame {neutral_frame} has no usable landmarks")
        neutral_row = int(hit[0])
    timings["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    images = _frames(paths, samples["session"], samples["frame"])
    model = AppearanceModel.from_estimate(images, samples["landmarks"], size=size, color=color, progress=progress)
    timings["appearance_model_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    disk = ControlDisk.from_estimate(model.params, neutral=neutral_row, k=k, n_key=n_key, bandwidth=bandwidth)
    timings["control_disk_s"] = time.perf_counter() - t0

    unexplained = float(1 - np.sum(model.variance_ratio))
    key_claim = key_expression_reconstruction(model.params, disk.key_indices, neutral_index=disk.key_indices[0],
                                              model_unexplained=unexplained)
    if claim and n >= 3 * len(disk.key_indices):
        t0 = time.perf_counter()
        try:
            key_claim["images"] = appearance_claim(paths, samples, disk.key_indices, model, size=size, color=color)
        except ValueError as exc:  # e.g. too few distinct key frames for a model
            key_claim["images"] = {"error": str(exc)}
        timings["claim_s"] = time.perf_counter() - t0

    def where(row):
        row = int(row)
        return {"session": int(samples["session"][row]), "frame": int(samples["frame"][row])}

    metadata = {
        "inputs": [{"path": str(p), "sha256": h, "video_sha256": v, "scheme": sc,
                    "frames_used": int((samples["session"] == i).sum())}
                   for i, (p, h, v, sc) in enumerate(zip(paths, samples["sha256"], samples["video_sha256"],
                                                         samples["schemes"]))],
        "parameters": {"k": k, "size": size, "color": color, "n_key": n_key, "bandwidth": bandwidth,
                       "neutral_frame": neutral_frame, "statuses": list(USABLE_STATUSES)},
        "neutral": where(disk.key_indices[0]),
        "extremes": [where(r) for r in disk.extreme_indices],
        "key_expressions": [where(r) for r in disk.key_indices],
        "key_expression_claim": key_claim,
    }
    t0 = time.perf_counter()
    metadata["timings"] = dict(timings)
    save_bundle(out, disk, model=model, metadata=metadata)
    timings["save_s"] = time.perf_counter() - t0
    bundle = load_bundle(out)

    index = None
    if report is not None:
        t0 = time.perf_counter()
        report = Path(report)
        _write_appearance_report(report / "appearance", bundle.model, paths, samples)
        act, names, truth_path = _truth(truth, paths[0], samples)
        links = {"The appearance model's report (variance curves, mean face and modes, "
                 "reconstruction errors)": "appearance/index.html"}
        index = _write_report(report, bundle, act, names, truth_path, key_claim, timings, links=links)
        timings["report_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_all
    # the final timings go into the bundle's metadata too
    metadata["timings"] = timings
    save_bundle(out, disk, model=model, metadata=metadata)
    bundle = load_bundle(out)
    return {"bundle": out, "report": index, "summary": bundle.summary()}


def _truth(truth, first_session, samples):
    from ._session import Session

    if truth is None:
        with Session.open(first_session, mode="r") as s:
            vp = Path(s.video_path)
        cand = vp.with_name(vp.stem + "_truth.npz")
        if not cand.is_file():
            return None, None, None
        truth = cand
    truth = Path(truth)
    try:
        with np.load(truth, allow_pickle=False) as z:
            act = np.asarray(z["activations"], dtype=np.float64)
            names = [str(s) for s in z["expressions"]] if "expressions" in z else None
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{truth}: not a truth file with 'activations' ({exc})") from None
    if samples["session"].max() > 0:
        return None, None, truth  # truth describes the first session only
    if act.ndim != 2 or act.shape[0] <= samples["frame"].max():
        raise ValueError(f"{truth}: activations of shape {act.shape} do not cover the session's frames")
    return act[samples["frame"]], names, truth


def _write_appearance_report(directory, model, paths, samples, *, n_eval: int = 200):
    """The appearance model's own report, with reconstruction errors of evenly spread training frames."""
    from facedisk.model._report_aam import write_aam_report

    n = len(samples["frame"])
    rows = np.unique(np.linspace(0, n - 1, min(n, n_eval)).round().astype(int))
    images = list(_frames(paths, samples["session"][rows], samples["frame"][rows], desc="reconstruction errors"))
    errors = model.reconstruction_errors(images, samples["landmarks"][rows])
    errors.pop("c", None)
    return write_aam_report(model, directory, errors=errors,
                            title=f"Appearance model: {model.n_params} modes; errors on {len(rows)} of its {n} frames")


def _write_report(report, bundle, act, names, truth_path, key_claim, timings, *, links=None):
    from facedisk.model._report_disk import write_disk_report

    extra = {"key_expression_claim": key_claim, "build_timings_s": dict(timings),
             "truth": str(truth_path) if truth_path else None}
    return write_disk_report(report, bundle.disk, model=bundle.model, activations=act, expression_names=names,
                             summary=bundle.summary(), extra=extra, links=links,
                             title="facedisk: control disk report")


def summary_text(summary: dict) -> str:
    """Human-readable lines of a bundle summary (``facedisk inspect``)."""
    s = summary
    lines = [f"bundle: {s.get('path')}  (schema {s['schema_version']})",
             f"samples: {s['n_samples']}  appearance dims: {s['n_params']}  neutral: sample {s['neutral_index']}"]
    am = s.get("appearance_model")
    if am and am.get("variance_ratio"):
        vr = np.asarray(am["variance_ratio"])
        head = " ".join(f"{100 * v:.1f}" for v in vr[:10])
        lines.append(f"variance shares (%): {head}{' ...' if len(vr) > 10 else ''}  total "
                     f"{100 * vr.sum():.1f}%, first {s['hull_dims']}: {100 * vr[: s['hull_dims']].sum():.1f}%")
    lines.append(f"hull: {s['hull_size']} samples in {s['hull_dims']} dims;  directions: {s['n_directions']} "
                 f"(support {s['direction_support']})")
    lines.append(f"tour: {' '.join(map(str, s['tour']))}  cost {s['tour_cost_rad']:.4f} rad  lower bound "
                 f"{s['tour_lower_bound_rad']:.4f}  gap {s['tour_gap']:.2e}  ({s['tour_method']}, proven optimal: "
                 f"{s['tour_proven_optimal']})")
    lines.append("angles (deg): " + " ".join(f"{a:.0f}" for a in s["angles_deg"]))
    lines.append(f"key expressions: {s['n_key_expressions']};  TPS smoothing {s['smoothing']:g};  samples placed "
                 f"in the disk {100 * s['placed_fraction']:.0f}%")
    kc = s.get("key_expression_claim")
    if kc:
        lines.append(f"key-expression model loses {100 * kc['key_unexplained']:.2f}% of the modelled variance "
                     f"(best {kc['rank']}-mode PCA {100 * kc['pca_unexplained']:.2f}%, random "
                     f"{100 * (kc.get('random_unexplained') or 0):.2f}%)")
        im = kc.get("images")
        if im and "full" in im:
            lines.append("  on images (shape px / texture grey): " + ", ".join(
                f"{k} {im[k]['n_params']} modes {im[k]['shape_rms_px']:.2f}/{im[k]['texture_rms']:.2f}"
                for k in ("full", "key", "random") if k in im))
    t = dict(s.get("build_timings_s") or {})
    if t:
        lines.append("build timings (s): " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in t.items()))
    lines.append("disk timings (s): " + ", ".join(f"{k[:-2]} {v:.3f}" for k, v in s["timings_s"].items()))
    for note in s.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


def dumps(summary: dict) -> str:
    """JSON of a summary."""
    return json.dumps(summary, indent=2)

"""``facedisk build | inspect``: the control disk and model bundle from sessions, and its figures.

``build`` joins the two rooms: the sessions' usable frames
(:class:`facedisk.capture.TrainingSamples`) go into
:func:`facedisk.model.build_bundle`, whose bundle is reported on
(:func:`facedisk.model.write_build_report`) and saved once.

Heavy imports (h5py, OpenCV, matplotlib) happen inside the handlers.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ._args import checked_by, nonnegative_int, output_folder, positive_float, positive_int
from ._cluster import add_cluster_options, cluster_map


def register(subparsers):
    """Add ``build`` and ``inspect`` to ``subparsers``."""
    from facedisk.model import BuildOptions

    p = subparsers.add_parser(
        "build",
        help="build the control disk and model bundle from sessions",
        description=(
            "Fit the appearance model to every frame with landmarks (manual, tracked or corrected) of the "
            "sessions, build the control disk (neutral, hull, dominant directions, optimal tour, TPS mapping), "
            "and write one bundle file and, with --report, an HTML report."
        ),
    )
    p.add_argument("sessions", nargs="+", type=Path, metavar="SESSION.h5",
                   help="session files, or one curated database (facedisk db create): its included frames")
    p.add_argument("--out", type=Path, required=True, metavar="BUNDLE.h5",
                   help="bundle to write (an existing bundle is replaced; any other file is never overwritten)")
    p.add_argument("--report", type=output_folder, default=None, metavar="DIR", help="write the report into this folder")
    p.add_argument("--neutral-frame", type=nonnegative_int, default=None, metavar="N",
                   help="frame of the first session showing the neutral face (default: the densest sample)")
    p.add_argument("--k", type=positive_int, default=BuildOptions.k,
                   help="appearance dimensions of the hull (default %(default)s)")
    p.add_argument("--size", type=checked_by(BuildOptions, "size"), default=BuildOptions.size,
                   help="reference frame size of the appearance model (default %(default)s)")
    p.add_argument("--grey", dest="color", action="store_const", const="grey", default=BuildOptions.color,
                   help="grey textures (default: %(default)s)")
    p.add_argument("--n-key", type=positive_int, default=BuildOptions.n_key,
                   help="number of key expressions (default %(default)s)")
    p.add_argument("--bandwidth", type=positive_float, default=BuildOptions.bandwidth,
                   help="mean-shift bandwidth in radians (default: the data rule)")
    p.add_argument("--truth", type=Path, default=None, metavar="NPZ",
                   help="known activations of the first session's frames, for the report (default: "
                        "<video>_truth.npz beside the video when present)")
    p.add_argument("--no-claim", dest="claim", action="store_false", default=BuildOptions.claim,
                   help="skip measuring the key-expression claim on images (two small extra models)")
    add_cluster_options(p, what="sample the textures")
    p.set_defaults(func=_build)

    p = subparsers.add_parser("inspect", help="print a bundle's figures",
                              description="Print the dimensions, variance shares, hull, directions, tour, its cost "
                                          "and optimality gap, and timings of a bundle.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_inspect)


def _build(args) -> int:
    from facedisk.capture import remove_stale_temp
    from facedisk.model import build_bundle, prepare_bundle_path

    t_all = time.perf_counter()
    _check_inputs(args.sessions, args.truth)
    out = prepare_bundle_path(args.out)  # before the work, not after it
    remove_stale_temp(out.parent)
    t0 = time.perf_counter()
    samples, neutral = _samples(args.sessions, args.neutral_frame)
    truth = samples.truth(args.truth) if args.report is not None or args.truth is not None else None
    provenance = samples.provenance(neutral_frame=args.neutral_frame)
    provenance["timings"] = {"collect_s": time.perf_counter() - t0}
    with cluster_map(args) as map_chunks:
        bundle = build_bundle(samples.images, samples.landmarks, neutral=neutral, k=args.k, size=args.size,
                              color=args.color, n_key=args.n_key, bandwidth=args.bandwidth, claim=args.claim,
                              provenance=provenance, map_chunks=map_chunks)
    index = None
    if args.report is not None:
        index = _report(args.report, bundle, samples, truth, out)
    bundle.metadata["timings"]["total_s"] = time.perf_counter() - t_all
    bundle.save(out)  # once, after the report, so that its timings are in the file
    print(summary_text(bundle.summary()))
    print(f"wrote {out}")
    if index:
        print(f"report: {index}")
    return 0


def _check_inputs(sessions, truth) -> None:
    """Every input file exists, once (and --truth is an .npz with activations), before anything is read or
    written."""
    from ._args import truth_arrays

    seen = {}
    for path in sessions:
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such session or database file")
        if path.resolve() in seen:
            raise ValueError(f"{path}: given twice (as {seen[path.resolve()]} too): its frames would count twice")
        seen[path.resolve()] = path
    if truth is not None:
        truth_arrays(truth, ("activations",), option="--truth")


def _samples(sessions, neutral_frame):
    """The sessions' usable frames (enough for a disk) and the row of the neutral frame (or None)."""
    from facedisk.model import MIN_SAMPLES

    samples = _collect(sessions)
    if len(samples) < MIN_SAMPLES:
        raise ValueError(f"{', '.join(map(str, samples.paths))}: only {len(samples)} frame(s) with landmarks; a "
                         f"control disk needs at least {MIN_SAMPLES} (track the video first: 'facedisk track')")
    if neutral_frame is None:
        return samples, None
    row = samples.find(neutral_frame)
    if row is None:
        raise ValueError(f"{samples.paths[0]}: --neutral-frame {neutral_frame} has no usable landmarks")
    return samples, row


def _collect(inputs):
    """The training samples of one database (its included frames) or of sessions (the outside rule applied)."""
    from facedisk.capture import Database, TrainingSamples, is_database

    dbs = [p for p in inputs if is_database(p)]  # the files exist (_check_inputs)
    if dbs:
        if len(inputs) > 1:
            raise ValueError(f"{dbs[0]}: a database is built alone (add sessions to it with 'facedisk db add')")
        samples = Database.open(dbs[0]).training_samples()
        print(f"database {dbs[0]}: {len(samples)} included frames")
        return samples
    return _outside_rule(TrainingSamples.from_sessions(inputs))


def _outside_rule(samples):
    """Clamp points a little outside the image, drop the frames whose face leaves it, and say so."""
    from dataclasses import replace

    import numpy as np

    from facedisk.capture import Session
    from facedisk.model import clamp_outside

    keep = np.ones(len(samples), bool)
    L = samples.landmarks.copy()
    for i, path in enumerate(samples.paths):
        rows = np.flatnonzero(samples.session == i)
        with Session.open(path, mode="r") as s:
            size = s.frame_size
        L[rows], _dist, clamped, dropped = clamp_outside(L[rows], size)
        keep[rows[dropped]] = False
        if clamped.any():
            print(f"note: {path}: {int(clamped.sum())} frame(s) with points a little outside the image, clamped")
        if dropped.any():
            f = samples.frame[rows[dropped]]
            print(f"note: {path}: {int(dropped.sum())} frame(s) whose face leaves the image left out "
                  f"(frames {', '.join(map(str, f[:10]))}{' ...' if len(f) > 10 else ''})")
    return replace(samples, session=samples.session[keep], frame=samples.frame[keep], landmarks=L[keep])


def _report(directory, bundle, samples, truth, out):
    """Write the report; its time joins the bundle's timings."""
    from facedisk.model import write_build_report

    t0 = time.perf_counter()
    index = write_build_report(directory, bundle, samples.images, samples.landmarks,
                               activations=truth.activations, expression_names=truth.names, truth=truth.path,
                               bundle_path=out)
    bundle.metadata["timings"]["report_s"] = time.perf_counter() - t0
    return index


def _inspect(args) -> int:
    from facedisk.model import load_bundle, sample_sources

    b = load_bundle(args.bundle)
    s = {**b.summary(), **sample_sources(b)}
    print(json.dumps(s, indent=2) if args.json else summary_text(s))
    return 0


# --------------------------------------------------------------------------- presentation
def summary_text(summary: dict) -> str:
    """Human-readable lines of a bundle summary (:meth:`facedisk.model.Bundle.summary`)."""
    s = summary
    lines = [f"bundle: {s.get('path')}  (schema {s['schema_version']})",
             f"samples: {s['n_samples']}  appearance dims: {s['n_params']}  neutral: sample {s['neutral_index']}"]
    lines += _variance_lines(s)
    lines.append(f"hull: {s['hull_size']} samples in {s['hull_dims']} dims;  directions: {s['n_directions']} "
                 f"(support {s['direction_support']})")
    lines.append(f"tour: {' '.join(map(str, s['tour']))}  cost {s['tour_cost_rad']:.4f} rad  lower bound "
                 f"{s['tour_lower_bound_rad']:.4f}  gap {s['tour_gap']:.2e}  ({s['tour_method']}, proven optimal: "
                 f"{s['tour_proven_optimal']})")
    lines.append("angles (deg): " + " ".join(f"{a:.0f}" for a in s["angles_deg"]))
    lines.append(f"key expressions: {s['n_key_expressions']};  TPS smoothing {s['smoothing']:g};  samples placed "
                 f"in the disk {100 * s['placed_fraction']:.0f}%")
    lines += _claim_lines(s.get("key_expression_claim"))
    t = dict(s.get("build_timings_s") or {})
    if t:
        lines.append("build timings (s): " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in t.items()))
    lines.append("disk timings (s): " + ", ".join(f"{k[:-2]} {v:.3f}" for k, v in s["timings_s"].items()))
    sectors = (s.get("emotion_sectors") or {}).get("sectors") or []
    if sectors:
        lines.append("emotion sectors (deg): " + ", ".join(
            f"{r['emotion']} {r['start_deg']:.0f}-{r['end_deg']:.0f}" for r in sectors))
    for name, a in (s.get("avatars") or {}).items():
        lines.append(f"avatar {name}: scheme {a['scheme']} ({a['n_points']} points), {a['n_samples']} A-database "
                     f"samples, {a['n_params']} appearance dims; CM1 {a['cm1']} on {a['cm1_points']} points, "
                     f"smoothing {a['cm1_smoothing']:g} ({a['cm1_smoothing_from']})")
    lines += [f"note: {note}" for note in s.get("notes", [])]
    return "\n".join(lines)


def _variance_lines(s: dict) -> list[str]:
    vr = list((s.get("appearance_model") or {}).get("variance_ratio") or [])
    if not vr:
        return []
    head = " ".join(f"{100 * v:.1f}" for v in vr[:10])
    return [f"variance shares (%): {head}{' ...' if len(vr) > 10 else ''}  total {100 * sum(vr):.1f}%, first "
            f"{s['hull_dims']}: {100 * sum(vr[: s['hull_dims']]):.1f}%"]


def _claim_lines(kc) -> list[str]:
    if not kc:
        return []
    lines = [f"key-expression model loses {100 * kc['key_unexplained']:.2f}% of the modelled variance "
             f"(best {kc['rank']}-mode PCA {100 * kc['pca_unexplained']:.2f}%, random "
             f"{100 * (kc.get('random_unexplained') or 0):.2f}%)"]
    im = kc.get("images")
    if im and "full" in im:
        lines.append("  on images (shape px / texture grey): " + ", ".join(
            f"{k} {im[k]['n_params']} modes {im[k]['shape_rms_px']:.2f}/{im[k]['texture_rms']:.2f}"
            for k in ("full", "key", "random") if k in im))
    return lines

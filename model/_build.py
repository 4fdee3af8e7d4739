"""Build a model bundle from training images and their landmarks, and write its report.

Every sample is an image with its landmarks. The images come from a *provider*,
so that a long video is decoded as it streams rather than held in memory:

- a callable ``images(rows)`` returning an iterable of the images of ``rows``
  (an ``(M,)`` int array, increasing, or ``None`` for all the samples) in that
  order, as :meth:`facedisk.capture.TrainingSamples.images` does; or
- a sequence of the ``N`` images (a list of arrays, a lazy sequence).

The images stream into :meth:`AppearanceModel.from_estimate`; its training
parameters feed :meth:`ControlDisk.from_estimate`; both go into a
:class:`Bundle` built in memory, which :func:`write_build_report` reports on and
:meth:`Bundle.save` writes.

The paper's claim on the key expressions (an appearance model trained on the
25-30 key expressions alone is enough) is measured twice: in the appearance
space (the share of the variance the span of the key expressions misses) and
on the images, with an appearance model trained on the key frames only, one
trained on as many random frames, and the full model, all three projecting the
same frames (shape error in pixels, texture error in grey levels).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._bundle import Bundle, package_versions
from ._checks import check_number
from ._disk import MIN_SAMPLES

__all__ = ["BuildOptions", "build_bundle", "write_build_report", "sample_sources", "MIN_SAMPLES"]

#: The sides (pixels) a built appearance model's reference frame may have. The texture PCA's memory grows with the
#: frame's pixels: 240 RGB frames take 0.4 GB at the peak at 96, 3 GB at 512 (1200 frames: 8 GB, 10 minutes), and
#: more than 24 GB at 1024 (killed after 6 minutes); a larger side is refused before the images are read.
MIN_SIZE, MAX_SIZE = 16, 512
#: Frames the key-expression claim projects with each of its three models.
CLAIM_N_EVAL = 300
#: Training frames, evenly spread, whose reconstruction errors the appearance report shows.
REPORT_N_EVAL = 200
#: The disk report's link to the appearance model's report beside it.
_APPEARANCE_LINK = {"The appearance model's report (variance curves, mean face and modes, "
                    "reconstruction errors)": "appearance/index.html"}
#: The disk report's link to the emotion map's report (figure 8) beside it.
_EMOTION_LINK = {"The emotion map (figure 8): sectors of the labelled directions, the faces of "
                 "Bundle.point_for": "emotion/index.html"}
_PROVENANCE_KEYS = ("inputs", "parameters", "samples", "timings")


@dataclass(frozen=True)
class BuildOptions:
    """The options of :func:`build_bundle`; the class's fields are their defaults (their one home).

    Attributes
    ----------
    k : int
        Appearance dimensions of the convex hull.
    size : int
        Reference-frame size (pixels, :data:`MIN_SIZE` to :data:`MAX_SIZE`) of the appearance model.
    color : {"rgb", "grey"}
        Texture channels of the appearance model.
    n_key : int
        Number of key expressions (the A-database).
    bandwidth : float or None
        Mean-shift bandwidth (radians); ``None``: the data rule.
    claim : bool
        Measure the key-expression claim on the images (trains two more small models).
    """

    k: int = 8
    size: int = 96
    color: str = "rgb"
    n_key: int = 27
    bandwidth: float | None = None
    claim: bool = True

    def __post_init__(self):
        for name in ("k", "n_key"):
            object.__setattr__(self, name, _positive_int(getattr(self, name), name))
        object.__setattr__(self, "size", check_number("size", self.size, integer=True, low=MIN_SIZE, high=MAX_SIZE,
                                                      kind="a side in pixels"))
        if self.color not in ("rgb", "grey"):
            raise ValueError(f"color: expected 'rgb' or 'grey', got {self.color!r}")
        if self.bandwidth is not None:
            bw = float(self.bandwidth)
            if not (math.isfinite(bw) and bw > 0):
                raise ValueError(f"bandwidth: expected a positive number of radians or None, got {self.bandwidth!r}")
            object.__setattr__(self, "bandwidth", bw)

    def parameters(self) -> dict:
        """The options the bundle's metadata records (all but ``claim``)."""
        return {"k": self.k, "size": self.size, "color": self.color, "n_key": self.n_key,
                "bandwidth": self.bandwidth}


def _positive_int(value, name: str) -> int:
    try:
        v = operator.index(value)
    except TypeError:
        v = None
    if v is None or isinstance(value, bool) or v < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return v


# --------------------------------------------------------------------------- inputs
def _check_landmarks(landmarks) -> np.ndarray:
    L = np.asarray(landmarks, dtype=np.float64)
    if L.ndim != 3 or L.shape[2] != 2:
        raise ValueError(f"landmarks: expected an (N, P, 2) array, got shape {L.shape}")
    if not np.isfinite(L).all():
        raise ValueError("landmarks: expected finite coordinates, got NaN or infinite values")
    return L


def _reader(images, n: int):
    """``rows -> iterable of images`` over a provider (a callable or a sequence of ``n`` images)."""
    if callable(images):
        return images
    try:
        count = len(images)
    except TypeError:
        raise ValueError(f"images: expected a callable images(rows) or a sequence of images, got "
                         f"{type(images).__name__}") from None
    if count != n:
        raise ValueError(f"images: expected {n} images (one per landmarks row), got {count}")
    return lambda rows: (images[int(r)] for r in (range(n) if rows is None else rows))


def _check_neutral(neutral, n: int):
    if neutral is None:
        return None
    try:
        row = operator.index(neutral)
    except TypeError:
        raise ValueError(f"neutral: expected a sample row (int) or None, got {neutral!r}") from None
    if not 0 <= row < n:
        raise ValueError(f"neutral: expected a sample row in [0, {n}), got {row}")
    return row


def _check_provenance(provenance, n: int) -> dict:
    prov = dict(provenance or {})
    unknown = sorted(set(prov) - set(_PROVENANCE_KEYS))
    if unknown:
        raise ValueError(f"provenance: expected keys among {', '.join(_PROVENANCE_KEYS)}, got {', '.join(unknown)}")
    ids = {str(k): np.asarray(v) for k, v in dict(prov.get("samples") or {}).items()}
    for name, v in ids.items():
        if v.shape != (n,):
            raise ValueError(f"provenance: samples[{name!r}] expected shape ({n},) (one per sample), got {v.shape}")
    prov["samples"] = ids
    return prov


# --------------------------------------------------------------------------- build
def build_bundle(images, landmarks, *, neutral=None, k: int = BuildOptions.k, size: int = BuildOptions.size,
                 color: str = BuildOptions.color, n_key: int = BuildOptions.n_key,
                 bandwidth: float | None = BuildOptions.bandwidth, claim: bool = BuildOptions.claim,
                 provenance: dict | None = None, progress: bool = True, map_chunks=None) -> Bundle:
    """Build the appearance model and the control disk of the samples, in one bundle in memory.

    Parameters
    ----------
    images : callable or sequence of (H, W) or (H, W, 3) uint8 ndarray
        The samples' images: ``images(rows)`` (an iterable of the images of the
        increasing ``(M,)`` int array ``rows``, or of all the samples for
        ``None``), or a sequence of ``N`` images. Streamed once in order for the
        model; read again by rows for the claim.
    landmarks : (N, P, 2) array_like
        Landmarks (x, y) of every sample.
    neutral : int, optional
        Row of the sample showing the neutral face; default: the densest sample.
    k, size, color, n_key, bandwidth, claim : optional
        See :class:`BuildOptions` (whose fields are the defaults).
    provenance : dict, optional
        Facts about the samples for the metadata: ``inputs`` (list, stored as
        is), ``parameters`` (dict, added to the build's), ``samples`` (dict of
        name to ``(N,)`` int array: each sample's id, e.g. session and frame,
        naming the neutral, extreme and key samples; default ``{"sample": row}``)
        and ``timings`` (seconds of earlier stages, kept first).
    progress : bool, optional
        Show the appearance model's progress bar.
    map_chunks : callable, optional
        ``map_chunks(fn, items) -> iterable of (item, fn(item))`` (any order), e.g.
        :class:`facedisk.annotate.ClusterMap`: the texture sampling runs over chunks of samples
        through it (on a Dask cluster's workers), ``images`` then a picklable ``images(rows)``; see
        :meth:`AppearanceModel.from_estimate`.

    Returns
    -------
    bundle : Bundle
        In memory (``path`` is ``None``); write it with :meth:`Bundle.save`.
        Its metadata holds the inputs, parameters, the neutral, extreme and key
        samples, the key-expression claim, the timings and the package versions.
    """
    opts = BuildOptions(k=k, size=size, color=color, n_key=n_key, bandwidth=bandwidth, claim=claim)
    L = _check_landmarks(landmarks)
    n = len(L)
    if n < MIN_SAMPLES:
        raise ValueError(f"landmarks: expected at least {MIN_SAMPLES} samples for a control disk, got {n}")
    read = _reader(images, n)
    neutral = _check_neutral(neutral, n)
    prov = _check_provenance(provenance, n)
    timings = {str(key): float(v) for key, v in dict(prov.get("timings") or {}).items()}
    model, disk = _estimate(read, L, neutral, opts, timings, progress=progress, map_chunks=map_chunks)
    key_claim = _key_expression_claim(read, L, model, disk, opts, timings)
    metadata = _metadata(disk, opts, prov, key_claim, timings)
    return Bundle(disk=disk, model=model, metadata=metadata)


def _estimate(read, landmarks, neutral, opts: BuildOptions, timings: dict, *, progress: bool, map_chunks=None):
    """The appearance model of every sample, and the control disk of its parameters."""
    from ._aam import AppearanceModel
    from ._disk import ControlDisk, _timed

    with _timed(timings, "appearance_model_s"):
        model = AppearanceModel.from_estimate(read(None) if map_chunks is None else read, landmarks, size=opts.size,
                                              color=opts.color, progress=progress, map_chunks=map_chunks)
    with _timed(timings, "control_disk_s"):
        disk = ControlDisk.from_estimate(model.params, neutral=neutral, k=opts.k, n_key=opts.n_key,
                                         bandwidth=opts.bandwidth)
    return model, disk


def _key_expression_claim(read, landmarks, model, disk, opts: BuildOptions, timings: dict) -> dict:
    """The claim in the appearance space and, when asked and there are frames enough, on the images."""
    from ._disk import _timed, key_expression_reconstruction

    unexplained = float(1 - np.sum(model.variance_ratio))
    key = disk.key_indices
    out = key_expression_reconstruction(model.params, key, neutral_index=key[0], model_unexplained=unexplained)
    if opts.claim and len(landmarks) >= 3 * len(key):
        with _timed(timings, "claim_s"):
            try:
                out["images"] = _appearance_claim(read, landmarks, key, model, size=opts.size, color=opts.color)
            except ValueError as exc:  # e.g. too few distinct key frames for a model
                out["images"] = {"error": str(exc)}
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


def _appearance_claim(read, landmarks, key_rows, full_model, *, size, color, n_eval=CLAIM_N_EVAL, seed=0) -> dict:
    """Key-expression model vs random-frames model vs full model projecting the same frames."""
    from ._aam import AppearanceModel

    rng = np.random.default_rng(seed)
    n = len(landmarks)
    key_rows = np.asarray(key_rows)
    rand_rows = np.sort(rng.choice(np.setdiff1d(np.arange(n), key_rows), len(key_rows), replace=False))
    eval_rows = np.sort(rng.choice(n, min(n_eval, n), replace=False))
    out = {"n_key": int(len(key_rows)), "n_eval": int(len(eval_rows))}
    eval_imgs = list(read(eval_rows))
    models = {"full": full_model}
    for name, rows in (("key", key_rows), ("random", rand_rows)):
        rows = np.sort(rows)
        models[name] = AppearanceModel.from_estimate(list(read(rows)), landmarks[rows], size=size, color=color,
                                                     progress=False)
    for name, m in models.items():
        s_rms, t_rms = _model_errors(m, eval_imgs, landmarks[eval_rows])
        out[name] = {"n_params": int(m.n_params), "shape_rms_px": s_rms, "texture_rms": t_rms}
    return out


def _metadata(disk, opts: BuildOptions, prov: dict, key_claim: dict, timings: dict) -> dict:
    ids = prov["samples"]

    def where(row):
        row = int(row)
        return {name: int(v[row]) for name, v in ids.items()} if ids else {"sample": row}

    return {
        "inputs": list(prov.get("inputs") or []),
        "parameters": {**opts.parameters(), **dict(prov.get("parameters") or {})},
        "neutral": where(disk.key_indices[0]),
        "extremes": [where(r) for r in disk.extreme_indices],
        "key_expressions": [where(r) for r in disk.key_indices],
        "key_expression_claim": key_claim,
        "timings": timings,
        "versions": package_versions(),
    }


def sample_sources(bundle: Bundle) -> dict:
    """Where each direction's extreme and each key expression came from: ``{"session": path, "frame": int}``.

    Parameters
    ----------
    bundle : Bundle
        A built or loaded bundle (its metadata's ``inputs``, ``extremes`` and ``key_expressions``).

    Returns
    -------
    sources : dict
        ``directions``: one ``{"index", "angle_deg", "sample", "source"}`` per direction, in the
        disk's order; ``key_expressions``: one ``{"index", "sample", "source"}`` per key
        expression (the first is the neutral). ``source`` is ``None`` where the bundle does not
        record the sample's session and frame.
    """
    md, d = bundle.metadata, bundle.disk
    paths = [str(i.get("path")) for i in md.get("inputs") or []]

    def source(where):
        where = dict(where or {})
        if "frame" not in where:
            return None
        s = int(where.get("session", 0))
        return {"session": paths[s] if s < len(paths) else s, "frame": int(where["frame"])}

    extremes, keys = list(md.get("extremes") or []), list(md.get("key_expressions") or [])
    directions = [{"index": j, "angle_deg": float(np.degrees(d.angles[j])), "sample": int(d.extreme_indices[j]),
                   "source": source(extremes[j] if j < len(extremes) else None)} for j in range(d.n_directions)]
    key = [{"index": j, "sample": int(r), "source": source(keys[j] if j < len(keys) else None)}
           for j, r in enumerate(d.key_indices)]
    return {"directions": directions, "key_expressions": key}


# --------------------------------------------------------------------------- report
def write_build_report(directory, bundle: Bundle, images, landmarks, *, activations=None, expression_names=None,
                       truth=None, bundle_path=None) -> Path:
    """Write the build's report: the control disk's, with the appearance model's beside it.

    ``directory/index.html`` is the control disk's report (figures 3-7, tables,
    ``report.json`` with the bundle's summary, the key-expression claim and the
    build timings), linking to ``directory/appearance/index.html``, the
    appearance model's report with the reconstruction errors of up to
    ``REPORT_N_EVAL`` training frames spread evenly, and to ``directory/emotion/index.html``, the
    emotion map (figure 8: :func:`model._report_emotion.write_emotion_report`) of the bundle's
    labels, or of the known ``activations`` while it has none.

    Parameters
    ----------
    directory : str or Path
        Output folder (created).
    bundle : Bundle
        The bundle, as :func:`build_bundle` returns it; it must hold its appearance model.
    images : callable or sequence of ndarray
        The samples' images, as for :func:`build_bundle`.
    landmarks : (N, P, 2) array_like
        The samples' landmarks, as for :func:`build_bundle`.
    activations : (N, n_expr) array_like, optional
        Known expression intensities of the samples: adds purity and mixture figures.
    expression_names : sequence of str, optional
        Names of the ``n_expr`` expressions.
    truth : str or Path, optional
        The file the activations came from, recorded in ``report.json``.
    bundle_path : str or Path, optional
        Where the bundle is to be saved, the path of the report's summary
        (default: ``bundle.path``, ``None`` for a bundle only in memory).

    Returns
    -------
    index : Path
        The report's ``index.html``.
    """
    from ._report_disk import write_disk_report

    if not isinstance(bundle, Bundle) or bundle.model is None:
        raise ValueError("bundle: expected a Bundle holding its appearance model, got "
                         + ("one without" if isinstance(bundle, Bundle) else type(bundle).__name__))
    L = _check_landmarks(landmarks)
    n = bundle.disk.params.shape[0]
    if len(L) != n:
        raise ValueError(f"landmarks: expected the bundle's {n} samples, got {len(L)}")
    if activations is not None and len(activations) != n:
        raise ValueError(f"activations: expected {n} rows (one per sample), got {len(activations)}")
    directory = Path(directory)
    _write_appearance_report(directory / "appearance", bundle.model, _reader(images, n), L)
    md = bundle.metadata
    extra = {"key_expression_claim": md.get("key_expression_claim"), "build_timings_s": dict(md.get("timings") or {}),
             "truth": str(truth) if truth else None}
    summary = bundle.summary()
    if bundle_path is not None:
        summary["path"] = str(bundle_path)
    _write_emotion_report(directory / "emotion", bundle, activations, expression_names)
    return write_disk_report(directory, bundle.disk, model=bundle.model, activations=activations,
                             expression_names=expression_names, summary=summary, extra=extra,
                             links={**_APPEARANCE_LINK, **_EMOTION_LINK}, title="facedisk: control disk report")


def _write_emotion_report(directory, bundle, activations, expression_names):
    """Figure 8: the emotion map of the bundle's labels, or of the known activations before any label."""
    from ._report_emotion import write_emotion_report

    return write_emotion_report(directory, bundle, activations=activations, expression_names=expression_names,
                                links={"Back to the control disk's report": "../index.html"})


def _write_appearance_report(directory, model, read, landmarks, *, n_eval: int = REPORT_N_EVAL):
    """The appearance model's own report, with reconstruction errors of evenly spread training frames."""
    from ._report_aam import write_aam_report

    n = len(landmarks)
    rows = np.unique(np.linspace(0, n - 1, min(n, n_eval)).round().astype(int))
    errors = model.reconstruction_errors(list(read(rows)), landmarks[rows])
    errors.pop("c", None)
    return write_aam_report(model, directory, errors=errors,
                            title=f"Appearance model: {model.n_params} modes; errors on {len(rows)} of its {n} frames")

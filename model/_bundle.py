"""The model bundle: one HDF5 file with everything a control disk needs to synthesize faces.

Layout (``schema_version`` 1)::

    /                      attrs: format="facedisk-bundle", schema_version, created_utc,
                           content_sha256 (the checksum: see below; absent in older bundles)
    /appearance_model      the AppearanceModel (its own ``save``), optional
    /disk                  attrs: schema_version, attributes (JSON: scalars, notes, timings)
        params, neutral, hull_indices, hull_labels, modes, extreme_indices, directions,
        extents, support, angle_matrix, tour, angles, key_indices, radii,
        cm2_points, cm2_values, cm2_smoothing    (the TPS training data: the
        RBFInterpolator is rebuilt on load, nothing is pickled), cv_smoothing, cv_error
    /metadata              attrs: schema_version, json (package versions, sha256 of the
                           inputs, parameters, timings, anything the builder adds)
    /labels                optional, attrs: schema_version; the emotion names of directions
                           and key expressions (model._emotion.EmotionLabels.write)
    /avatars               optional, attrs: schema_version; one group per avatar (its appearance
                           model, CM1, A-database: model._avatar); since schema_version 2

Files are written to a temporary name beside the target and renamed into place,
so an interrupted save never leaves a half-written bundle under the target name.

Every writer (:meth:`Bundle.save`, :func:`save_labels`, :func:`model._avatar.add_avatar`) stamps
``content_sha256``: the SHA-256 of every group's and dataset's name and attributes and every
dataset's dtype, shape and stored bytes (the root's ``schema_version`` and the checksum itself
left out), and :func:`load_bundle` recomputes it: a mismatch means the file was damaged or edited
after it was written. Bundles written before the checksum (none stored) load as they are; the
attribute is optional, so the schema is unchanged and older facedisk versions still read new files.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._avatar import AVATAR_SCHEMA_VERSION, Avatar, Face, load_avatars, save_avatars
from ._checks import check_output_file
from ._disk import ControlDisk
from ._emotion import LABELS_SCHEMA_VERSION, EmotionLabels
from ._report import to_jsonable

__all__ = ["Bundle", "save_bundle", "load_bundle", "prepare_bundle_path", "save_labels", "SCHEMA_VERSION",
           "package_versions"]

SCHEMA_VERSION = 2  # 2: optional /avatars (schema 1 bundles, without them, still load)
FORMAT = "facedisk-bundle"
#: The root attribute holding the content checksum (a SHA-256 hex digest; optional: older bundles lack it).
CHECKSUM_ATTR = "content_sha256"
#: Root attributes the checksum leaves out: itself, and the schema version writers raise (``add_avatar``).
_UNHASHED_ROOT_ATTRS = frozenset({CHECKSUM_ATTR, "schema_version"})
#: Bytes read from the file at a time while hashing.
_HASH_BLOCK = 1 << 20


def package_versions() -> dict:
    """Versions of the packages a bundle depends on (``None`` when absent)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("facedisk", "numpy", "scipy", "h5py", "opencv-contrib-python-headless", "torch", "kornia",
                 "matplotlib"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    import platform

    out["python"] = platform.python_version()
    return out


@dataclass
class Bundle:
    """A model bundle: loaded from a file (:func:`load_bundle`) or built in memory.

    A bundle built in memory (``Bundle(disk, model, metadata)``, as
    :func:`facedisk.model.build_bundle` returns it) is written with :meth:`save`;
    its :meth:`summary` is the one :func:`load_bundle` gives of the saved file.

    Attributes
    ----------
    disk : ControlDisk
        The control disk and its CM2 mapping.
    model : AppearanceModel or None
        The human appearance model (``None`` in a bundle saved without one).
    metadata : dict
        Package versions, input hashes, parameters, timings (JSON-able).
    path : Path or None
        The file it was loaded from or last saved to (``None`` while only in memory).
    labels : EmotionLabels or None
        The emotion names of directions and key expressions (``facedisk label``), ``None`` without.
    avatars : dict of str to Avatar
        The avatars the disk also drives (CM1), by name (``facedisk avatar add``); empty without.
    """

    disk: ControlDisk
    model: object = None
    metadata: dict = field(default_factory=dict)
    path: Path | None = None
    labels: EmotionLabels | None = None
    avatars: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.disk, ControlDisk):
            raise ValueError(f"disk: expected a ControlDisk, got {type(self.disk).__name__}")
        m = self.model
        if m is not None and int(getattr(m, "n_params", self.disk.n_params)) != self.disk.n_params:
            raise ValueError(f"model: has {m.n_params} appearance parameters, the disk {self.disk.n_params}")
        _check_labels(self.labels, optional=True)
        if not (isinstance(self.avatars, dict) and all(isinstance(a, Avatar) for a in self.avatars.values())):
            raise ValueError(f"avatars: expected a dict of names to Avatar, got {type(self.avatars).__name__}")

    def save(self, path) -> Path:
        """Write the bundle to ``path`` (an existing bundle there is replaced atomically).

        Package versions are added to :attr:`metadata` under ``"versions"`` when
        absent, and :attr:`path` becomes ``path``.

        Parameters
        ----------
        path : str or Path
            The ``.h5`` file. An existing file that is not a facedisk bundle is
            never overwritten (``FileExistsError``); a folder, or a missing folder
            to write it in, is named before anything is written.

        Returns
        -------
        path : Path
        """
        path = check_output_file(path)
        _refuse_other_file(path)
        self.metadata.setdefault("versions", package_versions())
        _write(path, self.disk, self.model, to_jsonable(self.metadata), labels=self.labels, avatars=self.avatars)
        self.path = path
        return path

    def synthesize(self, xy, *, size=None) -> list[np.ndarray]:
        """Faces at disk points ``xy`` ((M, 2) or (2,)); needs the appearance model."""
        if self.model is None:
            raise ValueError(f"{self.path or 'bundle'}: holds no appearance model, cannot synthesize faces")
        return self.disk.synthesize(self.model, xy, size=size)

    def animate(self, waypoints, path, *, fps: float = 25.0, frames_per_segment: int = 25, size=None) -> Path:
        """Render a path through ``waypoints`` ((P, 2)) and write it to ``path`` (mp4 or gif)."""
        if self.model is None:
            raise ValueError(f"{self.path or 'bundle'}: holds no appearance model, cannot synthesize faces")
        return self.disk.animate(self.model, waypoints, path, fps=fps, frames_per_segment=frames_per_segment,
                                 size=size)

    def face(self, name: str = "actor") -> Face:
        """The face ``name`` drives: ``"actor"`` (its model and CM2) or an avatar (its model and CM1)."""
        if name == "actor":
            if self.model is None:
                raise ValueError(f"{self.path or 'bundle'}: holds no appearance model, cannot synthesize faces")
            return Face("actor", self.model, self.disk.disk)
        if name not in self.avatars:
            have = ", ".join((["actor"] if self.model is not None else []) + list(self.avatars))
            raise ValueError(f"{self.path or 'bundle'}: has no face {name!r} (it has: {have or 'none'})")
        return self.avatars[name]

    def faces(self, which: str = "both") -> list[Face]:
        """``[face(which)]``, or for ``"both"`` the actor (when its model is kept) and every avatar."""
        if which != "both":
            return [self.face(which)]
        return ([self.face("actor")] if self.model is not None else []) + list(self.avatars.values())

    # ------------------------------------------------------------------ the emotion map (model._emotion)
    def sectors(self) -> list:
        """The emotion sectors of the labelled directions (:func:`model._emotion.emotion_sectors`); ``[]`` without."""
        from ._emotion import emotion_sectors

        names = self.labels.names("direction", self.disk.n_directions) if self.labels else []
        return emotion_sectors(self.disk.angles, names) if names else []

    def sector_table(self) -> dict | None:
        """The sectors as JSON (:func:`model._emotion.sector_table`), ``None`` when no direction is labelled."""
        from ._emotion import sector_table

        return sector_table(self.sectors(), self.labels)

    def point_for(self, emotion: str, intensity: float = 1.0):
        """The disk point of ``emotion`` at ``intensity``: the emotion engine's call (paper figure 8).

        Parameters
        ----------
        emotion : str
            A name the bundle's labelled directions carry (``facedisk label``); ``"neutral"``
            is the centre.
        intensity : float, optional
            In [0, 1]: the radius.

        Returns
        -------
        xy : (2,) ndarray
            At the centre angle of the emotion's sector (:meth:`sector_table`), radius
            ``intensity``; feed it to :meth:`synthesize`.
        """
        from ._emotion import emotion_point

        return emotion_point(self._labelled_sectors(), emotion, intensity)

    def point_for_mixture(self, parts):
        """The disk point ``(2,)`` of ``[(a, wa)]`` or ``[(a, wa), (b, wb)]`` (:func:`model._emotion.mixture_point`)."""
        from ._emotion import mixture_point

        return mixture_point(self._labelled_sectors(), parts)

    def emotion_at(self, xy):
        """``(name, intensity)`` at the disk point ``xy`` (2,): its sector's name, its radius; ``None`` unlabelled."""
        from ._emotion import sector_index

        sectors = self.sectors()
        p = np.asarray(xy, dtype=np.float64)
        if p.shape != (2,) or not np.isfinite(p).all():
            raise ValueError(f"xy: expected one finite disk point (x, y), got {np.array2string(p, threshold=4)} "
                             f"of shape {p.shape}")
        x, y = float(p[0]), float(p[1])
        if not sectors:
            return None
        r = min(float(np.hypot(x, y)), 1.0)
        return (sectors[int(sector_index(sectors, np.arctan2(y, x))[0])].name, r) if r > 0 else ("neutral", 0.0)

    def _labelled_sectors(self) -> list:
        sectors = self.sectors()
        if not sectors:
            where = self.path or "B.h5"
            raise ValueError(f"{self.path or 'bundle'}: no direction has an emotion label; add them with "
                             f"'facedisk label {where} --direction I NAME' (or click a direction's face in "
                             f"'facedisk disk')")
        return sectors

    def summary(self) -> dict:
        """The figures ``facedisk inspect`` prints (JSON-able)."""
        out = {"path": str(self.path) if self.path else None, "schema_version": SCHEMA_VERSION}
        out |= _disk_summary(self.disk)
        if self.model is not None:
            out["appearance_model"] = _model_summary(self.model, k=self.disk.k)
        md = to_jsonable(self.metadata)  # as a saved and loaded bundle has it
        if "timings" in md:
            out["build_timings_s"] = md["timings"]
        out |= {key: md[key] for key in ("inputs", "parameters", "versions", "key_expression_claim") if key in md}
        out["emotion_sectors"] = self.sector_table()
        out["avatars"] = {name: a.summary() for name, a in self.avatars.items()}
        return out


def _disk_summary(d) -> dict:
    """The control disk's figures in :meth:`Bundle.summary`."""
    return {
        "n_samples": int(d.params.shape[0]),
        "n_params": int(d.n_params),
        "neutral_index": int(d.neutral_index),
        "hull_dims": int(d.k),
        "hull_size": int(len(d.hull_indices)),
        "n_directions": int(d.n_directions),
        "direction_support": [int(s) for s in d.support],
        "extreme_indices": [int(e) for e in d.extreme_indices],
        "n_key_expressions": int(len(d.key_indices)),
        "tour": [int(t) for t in d.tour],
        "tour_cost_rad": float(d.tour_cost),
        "tour_lower_bound_rad": float(d.tour_lower_bound),
        "tour_gap": float(d.tour_gap),
        "tour_method": str(d.tour_method),
        "tour_proven_optimal": bool(d.tour_proven_optimal),
        "angles_deg": [float(np.degrees(a)) for a in d.angles],
        "bandwidth": float(d.bandwidth),
        "smoothing": float(d.smoothing),
        "placed_fraction": float(d.placed_fraction),
        "notes": list(d.notes),
        "timings_s": {k: float(v) for k, v in d.timings.items()},
    }


def _model_summary(m, *, k) -> dict:
    """The appearance model's figures in :meth:`Bundle.summary` (``k``: the disk's hull dimensions)."""
    vr = np.asarray(getattr(m, "variance_ratio", []), dtype=float)
    return {
        "n_params": int(getattr(m, "n_params", len(vr))),
        "variance_ratio": [float(v) for v in vr],
        "variance_explained": float(vr.sum()) if vr.size else None,
        "variance_first_k": float(vr[:k].sum()) if vr.size else None,
    }


def save_bundle(path, disk: ControlDisk, *, model=None, metadata: dict | None = None) -> Path:
    """Write a bundle to ``path`` (an existing bundle there is replaced atomically).

    Parameters
    ----------
    path : str or Path
        The ``.h5`` file. An existing file that is not a facedisk bundle is never
        overwritten (``FileExistsError``).
    disk : ControlDisk
        The control disk.
    model : AppearanceModel, optional
        The appearance model the disk maps into (needed to synthesize faces).
    metadata : dict, optional
        JSON-able metadata (input hashes, parameters, timings); package versions
        are added under ``"versions"``.

    Returns
    -------
    path : Path

    See Also
    --------
    Bundle.save : the same for a bundle built in memory.
    """
    return Bundle(disk=disk, model=model, metadata=dict(metadata or {})).save(path)


def prepare_bundle_path(path) -> Path:
    """Check, before any work, that a bundle may be written to ``path``, and create its folder.

    Parameters
    ----------
    path : str or Path
        The ``.h5`` file to be written: absent, or a facedisk bundle (to be
        replaced); any other file raises ``FileExistsError``.

    Returns
    -------
    path : Path
    """
    path = Path(path)
    _refuse_other_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _refuse_other_file(path: Path) -> None:
    if path.exists() and not _is_bundle(path):
        raise FileExistsError(f"{path}: exists and is not a facedisk bundle; refusing to overwrite it")


def _write(path: Path, disk: ControlDisk, model, metadata: dict, *, labels=None, avatars=None) -> None:
    """Write to a temporary name beside ``path``, then rename it into place."""
    import h5py

    arrays, attrs = disk.to_arrays()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["created_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
            g = f.create_group("disk")
            g.attrs["schema_version"] = SCHEMA_VERSION
            g.attrs["attributes"] = json.dumps(to_jsonable(attrs))
            for name, a in arrays.items():
                g.create_dataset(name, data=a)
            mg = f.create_group("metadata")
            mg.attrs["schema_version"] = SCHEMA_VERSION
            mg.attrs["json"] = json.dumps(metadata)
            if model is not None:
                am = f.create_group("appearance_model")
                model.save(am)
                am.attrs.setdefault("schema_version", 1)
            if labels:
                labels.write(f.create_group("labels"))
            save_avatars(f, avatars)
        _stamp_checksum(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        raise OSError(exc.errno, f"{path}: no space left on the device to write the bundle (a bundle already "
                                 "there is untouched)") from None
    finally:
        if tmp.exists():
            tmp.unlink()


def _is_bundle(path: Path) -> bool:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == FORMAT
    except OSError:
        return False


def load_bundle(path) -> Bundle:
    """Read and validate a bundle written by :func:`save_bundle`.

    Every array's presence, dtype, shape and finiteness is checked, and every
    attribute's type and every group's ``schema_version``; problems raise
    ``ValueError`` naming the file and what is wrong. Last, the content checksum
    the writer stored (``content_sha256``) is recomputed, in a thread while the
    rest loads; a bundle written before checksums (none stored) is taken as it is.
    Nothing is unpickled.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    bundle : Bundle
    """
    try:
        return _load_bundle(path)
    except (ValueError, OSError):
        raise
    except Exception as exc:  # noqa: BLE001 - whatever a damaged file makes h5py or numpy raise
        raise ValueError(f"{path}: damaged bundle file ({type(exc).__name__}: {exc})") from None


#: The newest ``schema_version`` this facedisk reads of the bundle's groups (the appearance model checks its
#: own): checked before any of their arrays.
GROUP_VERSIONS = {"disk": SCHEMA_VERSION, "metadata": SCHEMA_VERSION, "labels": LABELS_SCHEMA_VERSION,
                  "avatars": AVATAR_SCHEMA_VERSION}


def _attr_int(obj, name: str, where: str) -> int:
    """A scalar integer attribute, or a ``ValueError`` naming ``where`` and what was found."""
    raw = obj.attrs.get(name)
    value = np.asarray(raw).item() if raw is not None and np.ndim(raw) == 0 else None
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"{where}: attribute {name!r} is {raw!r}; expected an integer")
    return value


def _attr_json(obj, name: str, where: str) -> dict:
    """A JSON object stored as a string attribute."""
    raw = obj.attrs.get(name)
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", "replace")
    if not isinstance(raw, str):
        raise ValueError(f"{where}: attribute {name!r} is {type(raw).__name__} {raw!r:.40}; expected a JSON string")
    try:
        value = json.loads(raw)
    except ValueError as exc:
        raise ValueError(f"{where}: attribute {name!r} is not readable JSON ({exc})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{where}: attribute {name!r} holds a JSON {type(value).__name__}; expected an object")
    return value


def _check_groups(f, path: Path) -> None:
    """Refuse a group of ours whose ``schema_version`` is missing, not an integer or not understood."""
    for name, newest in GROUP_VERSIONS.items():
        if name in f:
            _check_version(f[name], f"{path}: /{name}", newest=newest)


def _check_version(obj, where: str, *, newest: int) -> None:
    """Refuse ``obj`` (a group) unless its ``schema_version`` is an integer in ``1..newest``."""
    version = _attr_int(obj, "schema_version", where)
    if not 1 <= version <= newest:
        raise ValueError(f"{where} schema_version {version} is not supported (this facedisk reads 1..{newest}); "
                         "rebuild the bundle with 'facedisk build'")


def _load_bundle(path) -> Bundle:
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such bundle file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not an HDF5 file ({exc})") from None
    with f, ThreadPoolExecutor(max_workers=1) as pool:
        _check_bundle_header(f, path)
        stored = _stored_checksum(f, path)
        digest = pool.submit(_hash_pieces, path, _content_pieces(f)) if stored else None
        bundle = _read_parts(f, path)
        if digest is not None and digest.result() != stored:
            raise ValueError(f"{path}: checksum does not match: the file was damaged or edited after it was "
                             "written")
    return bundle


def _read_parts(f, path: Path) -> Bundle:
    """The bundle's parts, each checked, from the open file ``f``."""
    disk = _read_disk(f, path)
    metadata = _attr_json(f["metadata"], "json", f"{path}: /metadata") if "metadata" in f else {}
    model = _read_model(f, path, disk)
    labels = _read_labels(f, path, disk)
    _check_avatar_arrays(f, path, disk)
    avatars = load_avatars(f, disk, source=str(path))
    try:  # the TPS is rebuilt here, so that a broken mapping fails at load, not at first use
        disk.cm2
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"{path}: /disk/cm2_* cannot be rebuilt into a thin-plate spline: {exc}") from None
    return Bundle(disk=disk, model=model, metadata=metadata, path=path, labels=labels, avatars=avatars)


def _check_bundle_header(f, path: Path) -> None:
    """That ``f`` is a facedisk bundle of a schema this version reads, with its groups."""
    fmt = f.attrs.get("format")
    if not isinstance(fmt, (str, bytes)) or (fmt.decode("utf-8", "replace") if isinstance(fmt, bytes)
                                             else fmt) != FORMAT:
        raise ValueError(f"{path}: not a facedisk bundle (format attribute {fmt!r:.60})")
    version = _attr_int(f, "schema_version", str(path))
    if not 1 <= version <= SCHEMA_VERSION:
        raise ValueError(f"{path}: bundle schema_version {version} is not supported (this facedisk reads 1.."
                         f"{SCHEMA_VERSION}); rebuild it with 'facedisk build'")
    if "disk" not in f:
        raise ValueError(f"{path}: missing group /disk")
    _check_groups(f, path)


def _read_disk(f, path: Path) -> ControlDisk:
    """The ``/disk`` group: its attributes and numeric arrays, each checked."""
    import h5py

    g = f["disk"]
    attrs = _attr_json(g, "attributes", f"{path}: /disk")
    arrays = {}
    for name in ControlDisk._ARRAYS:
        if name not in g:
            raise ValueError(f"{path}: missing array /disk/{name}")
        ds = g[name]
        if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "iuf":
            raise ValueError(f"{path}: /disk/{name} is not a numeric array (dtype {getattr(ds, 'dtype', None)})")
        arrays[name] = ds[()]
    return ControlDisk.from_arrays(arrays, attrs, source=f"{path}: /disk")


def _read_model(f, path: Path, disk: ControlDisk):
    """The ``/appearance_model`` group (None where the bundle has none), checked against the disk."""
    if "appearance_model" not in f:
        return None
    from ._aam import AppearanceModel

    _check_model_arrays(f, "appearance_model", path, dims={"n": disk.n_params})
    try:
        model = AppearanceModel.load(f["appearance_model"])
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"{path}: /appearance_model is invalid: {exc}") from None
    if int(model.n_params) != disk.n_params:
        raise ValueError(f"{path}: the appearance model has {model.n_params} parameters, the disk "
                         f"{disk.n_params}")
    return model


def _read_labels(f, path: Path, disk: ControlDisk):
    """The ``/labels`` group (absent in older bundles: ``None``), checked against the disk."""
    if "labels" not in f:
        return None
    _check_arrays(f["labels"], _LABEL_ARRAYS, path, dims={})
    labels = EmotionLabels.read(f["labels"], source=f"{path}: /labels")
    return labels.check(n_directions=disk.n_directions, n_keys=len(disk.key_indices), source=f"{path}: /labels")


def save_labels(path, labels: EmotionLabels) -> Path:
    """Replace the ``/labels`` group of the bundle at ``path``, leaving every other group's data as it is.

    The file is copied beside itself, the copy's ``/labels`` rewritten and its content checksum
    stamped anew, and the copy renamed into place: an interruption leaves the old bundle whole.

    Parameters
    ----------
    path : str or Path
        An existing bundle (:func:`load_bundle` must read it).
    labels : EmotionLabels
        Empty: the group is removed.

    Returns
    -------
    path : Path
    """
    _check_labels(labels)
    bundle = load_bundle(path)
    labels.check(n_directions=bundle.disk.n_directions, n_keys=len(bundle.disk.key_indices), source="labels")

    def edit(f):
        if "labels" in f:
            del f["labels"]
        if labels:
            labels.write(f.create_group("labels"))

    return _rewrite_bundle(path, edit)


def _check_labels(labels, *, optional: bool = False) -> None:
    """``labels`` refused (a ``ValueError`` naming it) unless it is an :class:`EmotionLabels` (or None where
    ``optional``)."""
    if not (isinstance(labels, EmotionLabels) or (optional and labels is None)):
        expected = "an EmotionLabels" + (" or None" if optional else "")
        raise ValueError(f"labels: expected {expected}, got {type(labels).__name__}")


def _rewrite_bundle(path, edit) -> Path:
    """Apply ``edit(f)`` to a copy of the bundle at ``path`` (``f``: the copy, open for writing), stamp the
    copy's checksum and rename it into place: an interruption or a failure leaves the old bundle whole.

    Parameters
    ----------
    path : str or Path
        An existing bundle (the caller has loaded it: a damaged one is not rewritten).
    edit : callable
        Takes the open ``h5py.File``; what it returns is ignored.

    Returns
    -------
    path : Path
    """
    import shutil

    import h5py

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        shutil.copy2(path, tmp)
        with h5py.File(tmp, "r+") as f:
            edit(f)
        _stamp_checksum(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


# --------------------------------------------------------------------------- the arrays each part needs
#: The datasets of an appearance model group (``model._aam.AppearanceModel.save``), each
#: ``(path in the group, shape, dtype kinds[, "optional"])``. A shape's entries are numbers, names bound
#: by the first dataset that has them (``P`` landmarks, ``T`` triangles, ``ks``/``kt`` shape/texture modes,
#: ``N`` training samples; ``n`` appearance parameters, ``M``/``C`` texture pixels/channels: known
#: beforehand), or ``a*b`` / ``a+b`` of numbers and bound names. Float arrays must be finite.
_MODEL_ARRAYS = (
    ("frame/shape", ("P", 2), "f"),
    ("frame/triangles", ("T", 3), "iu"),
    ("frame/transform", (2, 3), "f"),
    ("shape/mean", ("P", 2), "f"),
    ("shape/eigenvalues", ("ks",), "f"),
    ("shape/components", ("ks", "2*P"), "f"),
    ("shape/params", ("N", "ks"), "f", "optional"),
    ("texture/eigenvalues", ("kt",), "f"),
    ("texture/mean", ("M*C",), "f"),
    ("texture/components", ("kt", "M*C"), "f"),
    ("texture/params", ("N", "kt"), "f", "optional"),
    ("texture/offsets", ("N", "C"), "f"),  # synthesis needs the training photometry
    ("texture/scales", ("N", "C"), "f"),
    ("eigenvalues", ("n",), "f"),
    ("components", ("n", "ks+kt"), "f"),
    ("b_mean", ("ks+kt",), "f"),
    ("params", ("N", "n"), "f", "optional"),
)
#: The model's scalar attributes that must be positive finite numbers (the others its loader checks).
_MODEL_NUMBERS = ("shape_weight", "total_variance", "shape/total_variance", "texture/total_variance")
#: The datasets of an avatar group (``model._avatar.Avatar.save``) besides its appearance model: ``K`` key
#: expressions, ``P`` and ``n`` its model's, ``G`` cross-validation grid, ``Q`` CM1 training points.
_AVATAR_ARRAYS = (
    ("ids", ("K",), "T"),
    ("key_indices", ("K",), "iu"),
    ("landmarks", ("K", "P", 2), "f"),
    ("cv_smoothing", ("G",), "f"),
    ("cv_error", ("G",), "f"),
    ("cm1_points", ("Q", 2), "f"),
    ("cm1_values", ("Q", "n"), "f"),
    ("cm1_smoothing", ("Q",), "f"),
)
#: The datasets of ``/labels`` (``model._emotion.EmotionLabels.write``): one table per kind, ``L<kind>`` rows.
_LABEL_ARRAYS = tuple((f"{kind}_{column}", (f"L{kind}",), kinds) for kind in ("direction", "key")
                      for column, kinds in (("index", "iu"), ("name", "T"), ("by", "T"), ("when", "T"),
                                            ("free", "iub")))
_KIND_NAMES = {"f": "floating-point numbers", "iu": "integers", "iub": "integers or booleans", "T": "text"}


def _check_model_arrays(parent, name: str, path: Path, *, dims: dict) -> dict:
    """Check the appearance model group ``parent[name]`` (arrays and numbers) before it is loaded.

    Parameters
    ----------
    parent : h5py.Group
    name : str
    path : Path
        The bundle file (for the messages).
    dims : dict
        Dimension names known beforehand (``n``: the disk's parameters); the group's are added.

    Returns
    -------
    dims : dict
        Every dimension name bound (``P``, ``n``, ...).
    """
    import h5py

    g = parent.get(name)
    where = f"{path}: {parent.name.rstrip('/')}/{name}"
    if not isinstance(g, h5py.Group):
        raise ValueError(f"{where}: expected an appearance model group, got {type(g).__name__}")
    for number in _MODEL_NUMBERS:
        sub, _, attr = number.rpartition("/")
        owner = g.get(sub) if sub else g
        if isinstance(owner, h5py.Group):  # a missing group: its arrays are named below
            _attr_positive(owner, attr, f"{path}: {owner.name}")
    if isinstance(g.get("texture"), h5py.Group):
        for key, attr in (("M", "n_pixels"), ("C", "n_channels")):
            dims[key] = _attr_positive(g["texture"], attr, f"{where}/texture", integer=True)
    return _check_arrays(g, _MODEL_ARRAYS, path, dims=dims)


def _check_avatar_arrays(f, path: Path, disk: ControlDisk) -> None:
    """Check each avatar group's arrays (and its appearance model's) before the avatars are loaded."""
    import h5py

    for name, g in (f["avatars"].items() if isinstance(f.get("avatars"), h5py.Group) else ()):
        if not isinstance(g, h5py.Group):
            raise ValueError(f"{path}: /avatars/{name}: expected an avatar group, got a dataset")
        _check_version(g, f"{path}: /avatars/{name}", newest=AVATAR_SCHEMA_VERSION)
        model = _check_model_arrays(g, "appearance_model", path, dims={})
        _check_arrays(g, _AVATAR_ARRAYS, path, dims={"K": len(disk.key_indices), "P": model["P"], "n": model["n"]})


def _check_arrays(group, specs, path: Path, *, dims: dict) -> dict:
    """Check the datasets ``specs`` names in ``group`` (see :data:`_MODEL_ARRAYS`); ``dims`` grows as names bind.

    Raises ``ValueError("{path}: /group/dataset: expected ..., got ...")`` at the first problem.
    """
    import h5py

    for rel, shape, kinds, *flags in specs:
        where = f"{path}: {group.name.rstrip('/')}/{rel}"
        ds = group.get(rel)
        if ds is None and "optional" in flags:
            continue
        if not isinstance(ds, h5py.Dataset):
            raise ValueError(f"{where}: expected an array of shape {_shape_text(shape, dims)}, got "
                             f"{'none (missing)' if ds is None else 'a group'}")
        _check_kind(ds, kinds, where)
        _check_shape(ds.shape, shape, dims, where)
        if kinds == "f":
            _check_finite(ds[()], where)
    return dims


def _check_kind(ds, kinds: str, where: str) -> None:
    import h5py

    text = h5py.check_string_dtype(ds.dtype) is not None
    if text != (kinds == "T") or not (text or ds.dtype.kind in kinds):
        raise ValueError(f"{where}: expected {_KIND_NAMES[kinds]}, got dtype {ds.dtype}")


def _check_shape(got: tuple, want: tuple, dims: dict, where: str) -> None:
    if len(got) == len(want):
        dims.update({w: g for g, w in zip(got, want) if isinstance(w, str) and w.isidentifier() and w not in dims})
    if tuple(got) != tuple(_dim(w, dims) for w in want):
        raise ValueError(f"{where}: expected shape {_shape_text(want, dims)}, got {tuple(got)}")


def _check_finite(a: np.ndarray, where: str) -> None:
    bad = a.size - int(np.count_nonzero(np.isfinite(a)))
    if bad:
        raise ValueError(f"{where}: expected finite numbers, got {bad} NaN or infinite of {a.size}")


def _dim(term, dims: dict):
    """The size ``term`` (a number, a name, ``a*b`` or ``a+b``) stands for; ``None`` while a name is unbound."""
    if isinstance(term, int):
        return term
    for op, fold in (("+", sum), ("*", math.prod)):
        if op in term:
            parts = [_dim(int(t) if t.isdigit() else t, dims) for t in term.split(op)]
            return None if None in parts else fold(parts)
    return dims.get(term)


def _shape_text(want: tuple, dims: dict) -> str:
    """``(n, ks+kt) = (70, 486)``: the shape by its names and, where they are bound, its sizes."""
    def tup(items):
        return "(" + ", ".join(map(str, items)) + ("," if len(items) == 1 else "") + ")"

    if all(isinstance(w, int) for w in want):
        return tup(want)
    sizes = [_dim(w, dims) for w in want]
    return f"{tup(want)} = {tup(['?' if s is None else s for s in sizes])}"


def _attr_positive(obj, name: str, where: str, *, integer: bool = False):
    """A positive finite number attribute (an integer with ``integer``), or a ``ValueError`` naming it."""
    raw = obj.attrs.get(name)
    value = np.asarray(raw).item() if raw is not None and np.ndim(raw) == 0 else None
    number = isinstance(value, int) if integer else isinstance(value, (int, float))
    if not number or isinstance(value, bool) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{where}: attribute {name!r} is {raw!r:.40}; expected a positive "
                         f"{'integer' if integer else 'finite number'}")
    return value


# --------------------------------------------------------------------------- the content checksum
def _stamp_checksum(path: Path) -> None:
    """Store the content checksum of the (closed) bundle file at ``path`` in its root attributes."""
    import h5py

    with h5py.File(path, "r") as f:
        pieces = _content_pieces(f)
    digest = _hash_pieces(path, pieces)
    with h5py.File(path, "r+") as f:
        f.attrs[CHECKSUM_ATTR] = digest


def _stored_checksum(f, path: Path) -> str | None:
    """The checksum the writer stored (``None``: a bundle written before checksums)."""
    raw = f.attrs.get(CHECKSUM_ATTR)
    if raw is None:
        return None
    value = raw.decode("ascii", "replace") if isinstance(raw, bytes) else raw
    if not isinstance(value, str) or len(value) != 64 or value.strip("0123456789abcdef"):
        raise ValueError(f"{path}: attribute {CHECKSUM_ATTR!r} is {raw!r:.40}; expected a SHA-256 hex digest")
    return value


def _content_pieces(f) -> list:
    """What the checksum covers, in order: ``bytes``, or ``(offset, size)`` extents of the file that
    hold a dataset's stored data (read and hashed by :func:`_hash_pieces`, so that the big arrays are
    hashed as they lie in the file, compressed or not, without h5py).

    Every object in name order: its kind and name, its attributes (sorted), and a dataset's dtype,
    shape and data.
    """
    import h5py

    pieces = [_attrs_bytes(f, skip=_UNHASHED_ROOT_ATTRS)]
    names = []
    f.visit(names.append)
    for name in sorted(names):
        obj = f[name]
        dataset = isinstance(obj, h5py.Dataset)
        pieces += [_framed(b"D" if dataset else b"G", name.encode()), _attrs_bytes(obj)]
        if dataset:
            pieces += _dataset_pieces(obj)
    return pieces


def _dataset_pieces(ds) -> list:
    """A dataset's dtype and shape, then its stored bytes: file extents where it has them, else its values."""
    import h5py

    head = _framed(ds.dtype.str.encode(), repr(ds.shape).encode())
    plist = ds.id.get_create_plist()
    layout = plist.get_layout()
    if ds.dtype.kind == "O" or plist.get_external_count() or layout not in (h5py.h5d.CONTIGUOUS,
                                                                                h5py.h5d.CHUNKED):
        return [head, _value_bytes(ds[()])]  # variable-length text (its bytes live in a heap), compact data
    if layout == h5py.h5d.CHUNKED:
        chunks = [ds.id.get_chunk_info(i) for i in range(ds.id.get_num_chunks())]
        return [head] + [p for c in chunks for p in (_framed(repr((c.chunk_offset, c.filter_mask, c.size))
                                                             .encode()), (c.byte_offset, c.size))]
    offset, size = ds.id.get_offset(), ds.id.get_storage_size()
    return [head, _framed(repr(size).encode())] + ([(offset, size)] if offset is not None else [])


def _attrs_bytes(obj, *, skip=frozenset()) -> bytes:
    return b"".join(_framed(k.encode(), _value_bytes(obj.attrs[k])) for k in sorted(obj.attrs) if k not in skip)


def _value_bytes(v) -> bytes:
    """An attribute's or a small dataset's value as bytes, type and shape included."""
    if isinstance(v, str):
        return _framed(b"s", v.encode("utf-8"))
    if isinstance(v, bytes):
        return _framed(b"b", v)
    a = np.asarray(v)
    if a.dtype.kind == "O":
        return _framed(b"o", repr(a.shape).encode(), *(_value_bytes(x) for x in a.ravel()))
    return _framed(a.dtype.str.encode(), repr(a.shape).encode(), np.ascontiguousarray(a).tobytes())


def _framed(*parts: bytes) -> bytes:
    """``parts``, each after its length: no two sequences of parts give the same bytes."""
    return b"".join(len(p).to_bytes(8, "little") + p for p in parts)


def _hash_pieces(path: Path, pieces: list) -> str:
    """The SHA-256 hex digest of ``pieces`` (:func:`_content_pieces`), the extents read from ``path``."""
    h = hashlib.sha256()
    block = memoryview(bytearray(_HASH_BLOCK))  # one buffer, filled again and again: no fresh pages to fault in
    with open(path, "rb", buffering=0) as fh:
        for piece in pieces:
            if isinstance(piece, bytes):
                h.update(piece)
                continue
            offset, size = piece
            fh.seek(offset)
            while size > 0:
                n = fh.readinto(block[:min(size, _HASH_BLOCK)])
                if not n:
                    break  # past the end of a truncated file: the digest differs
                h.update(block[:n])
                size -= n
    return h.hexdigest()

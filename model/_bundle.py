"""The model bundle: one HDF5 file with everything a control disk needs to synthesize faces.

Layout (``schema_version`` 1)::

    /                      attrs: format="facedisk-bundle", schema_version, created_utc
    /appearance_model      the AppearanceModel (its own ``save``), optional
    /disk                  attrs: schema_version, attributes (JSON: scalars, notes, timings)
        params, neutral, hull_indices, hull_labels, modes, extreme_indices, directions,
        extents, support, angle_matrix, tour, angles, key_indices, radii,
        cm2_points, cm2_values, cm2_smoothing    (the TPS training data: the
        RBFInterpolator is rebuilt on load, nothing is pickled), cv_smoothing, cv_error
    /metadata              attrs: schema_version, json (package versions, sha256 of the
                           inputs, parameters, timings, anything the builder adds)

Files are written to a temporary name beside the target and renamed into place,
so an interrupted save never leaves a half-written bundle under the target name.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._disk import ControlDisk

__all__ = ["Bundle", "save_bundle", "load_bundle", "prepare_bundle_path", "SCHEMA_VERSION", "package_versions"]

SCHEMA_VERSION = 1
FORMAT = "facedisk-bundle"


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
    """

    disk: ControlDisk
    model: object = None
    metadata: dict = field(default_factory=dict)
    path: Path | None = None

    def __post_init__(self):
        if not isinstance(self.disk, ControlDisk):
            raise ValueError(f"disk: expected a ControlDisk, got {type(self.disk).__name__}")
        m = self.model
        if m is not None and int(getattr(m, "n_params", self.disk.n_params)) != self.disk.n_params:
            raise ValueError(f"model: has {m.n_params} appearance parameters, the disk {self.disk.n_params}")

    def save(self, path) -> Path:
        """Write the bundle to ``path`` (an existing bundle there is replaced atomically).

        Package versions are added to :attr:`metadata` under ``"versions"`` when
        absent, and :attr:`path` becomes ``path``.

        Parameters
        ----------
        path : str or Path
            The ``.h5`` file. An existing file that is not a facedisk bundle is
            never overwritten (``FileExistsError``).

        Returns
        -------
        path : Path
        """
        path = Path(path)
        _refuse_other_file(path)
        self.metadata.setdefault("versions", package_versions())
        _write(path, self.disk, self.model, _jsonable(self.metadata))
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

    def summary(self) -> dict:
        """The figures ``facedisk inspect`` prints (JSON-able)."""
        d = self.disk
        out = {
            "path": str(self.path) if self.path else None,
            "schema_version": SCHEMA_VERSION,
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
        m = self.model
        if m is not None:
            vr = np.asarray(getattr(m, "variance_ratio", []), dtype=float)
            out["appearance_model"] = {
                "n_params": int(getattr(m, "n_params", len(vr))),
                "variance_ratio": [float(v) for v in vr],
                "variance_explained": float(vr.sum()) if vr.size else None,
                "variance_first_k": float(vr[: d.k].sum()) if vr.size else None,
            }
        md = _jsonable(self.metadata)  # as a saved and loaded bundle has it
        if "timings" in md:
            out["build_timings_s"] = md["timings"]
        for key in ("inputs", "parameters", "versions", "key_expression_claim"):
            if key in md:
                out[key] = md[key]
        return out


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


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


def _write(path: Path, disk: ControlDisk, model, metadata: dict) -> None:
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
            g.attrs["attributes"] = json.dumps(_jsonable(attrs))
            for name, a in arrays.items():
                g.create_dataset(name, data=a)
            mg = f.create_group("metadata")
            mg.attrs["schema_version"] = SCHEMA_VERSION
            mg.attrs["json"] = json.dumps(metadata)
            if model is not None:
                am = f.create_group("appearance_model")
                model.save(am)
                am.attrs.setdefault("schema_version", 1)
        os.replace(tmp, path)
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

    Every array's presence, dtype, shape and finiteness is checked; problems
    raise ``ValueError`` naming the file and the array. Nothing is unpickled.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    bundle : Bundle
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such bundle file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not an HDF5 file ({exc})") from None
    with f:
        if f.attrs.get("format") != FORMAT:
            raise ValueError(f"{path}: not a facedisk bundle (format attribute {f.attrs.get('format')!r})")
        version = int(f.attrs.get("schema_version", -1))
        if not 1 <= version <= SCHEMA_VERSION:
            raise ValueError(f"{path}: bundle schema_version {version} is not supported (this facedisk reads 1.."
                             f"{SCHEMA_VERSION}); rebuild it with 'facedisk build'")
        if "disk" not in f:
            raise ValueError(f"{path}: missing group /disk")
        g = f["disk"]
        try:
            attrs = json.loads(g.attrs["attributes"])
        except (KeyError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: /disk has no readable 'attributes' ({exc})") from None
        arrays = {}
        for name in ControlDisk._ARRAYS:
            if name not in g:
                raise ValueError(f"{path}: missing array /disk/{name}")
            ds = g[name]
            if not isinstance(ds, h5py.Dataset) or ds.dtype.kind not in "iuf":
                raise ValueError(f"{path}: /disk/{name} is not a numeric array (dtype {getattr(ds, 'dtype', None)})")
            arrays[name] = ds[()]
        disk = ControlDisk.from_arrays(arrays, attrs, source=f"{path}: /disk")
        try:
            metadata = json.loads(f["metadata"].attrs["json"]) if "metadata" in f else {}
        except (KeyError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: /metadata has no readable 'json' ({exc})") from None
        model = None
        if "appearance_model" in f:
            from ._aam import AppearanceModel

            try:
                model = AppearanceModel.load(f["appearance_model"])
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"{path}: /appearance_model is invalid: {exc}") from None
            if int(model.n_params) != disk.n_params:
                raise ValueError(f"{path}: the appearance model has {model.n_params} parameters, the disk "
                                 f"{disk.n_params}")
    try:  # the TPS is rebuilt here, so that a broken mapping fails at load, not at first use
        disk.cm2
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"{path}: /disk/cm2_* cannot be rebuilt into a thin-plate spline: {exc}") from None
    return Bundle(disk=disk, model=model, metadata=metadata, path=path)

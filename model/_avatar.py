"""The avatar side of a bundle: an appearance model from the A-database, and CM1 (paper 3.2.2, 3.3.4).

An artist redraws the actor's key expressions (the A-database: neutral, every
dominant direction's extreme, the other key expressions) on a character, with
its landmarks in the character's own scheme. :meth:`Avatar.from_estimate` fits
the character's appearance model to those images (the same AAM as the actor's,
:class:`AppearanceModel`) and CM1, the thin-plate spline from the disk to the
character's appearance space, anchored as CM2 is: the centre on the avatar's
neutral, every direction at every anchor radius on the avatar's neutral plus
that radius times its version of the direction's extreme. Between the anchors it
follows CM2's placed samples of the actor, carried into the avatar's space
through the A-database (the default, ``cm1="transfer"``), or the A-database's
other key expressions placed where the actor's lie (``cm1="keys"``); its
smoothing is CM2's, chosen by CM2's cross-validation (:func:`fit_cm1`).

Both faces of a bundle are :class:`Face` objects (an appearance model and a
mapping from disk points to its parameters) with one synthesis interface:
``face.params(xy)``, ``face.synthesize(xy, size=...)``,
``face.landmarks(xy, size=...)``, ``face.animate(...)``; the actor's mapping is
CM2 (``bundle.face("actor")``), an avatar's is CM1 (``bundle.face(name)``).

Stored in a bundle (``model/_bundle.py``) as ``/avatars/<name>``, the group
``/avatars`` and each avatar carrying ``schema_version`` :data:`AVATAR_SCHEMA_VERSION`::

    /avatars/<name>        attrs: schema_version, name, scheme (JSON), smoothing, metadata (JSON)
        ids, key_indices, landmarks, cv_smoothing, cv_error,
        cm1_points, cm1_values, cm1_smoothing   (the TPS's training data; no pickle)
        images/<id>        the A-database images (uint8, compressed): the avatar report's contact sheet
        appearance_model   the avatar's AppearanceModel (its own ``save``)
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._checks import MAX_SIDE, check_image_size, check_number
from ._disk import (AvatarMapping, ControlDisk, _checked_folds, _checked_smoothing, _cm2_smoothing, animation_output,
                    disk_path, write_animation)
from ._report import to_jsonable

__all__ = ["Face", "Avatar", "AvatarOptions", "AVATAR_SCHEMA_VERSION", "a_database_entries", "add_avatar",
           "animate_faces", "check_avatar_name", "fit_cm1", "key_expression_xy", "side_by_side"]

AVATAR_SCHEMA_VERSION = 1
#: What an avatar's name may be (an HDF5 group name, a file name, a command-line word).
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")
#: Names that ``--face`` gives another meaning.
RESERVED_NAMES = ("actor", "both", "all")


def check_avatar_name(name) -> str:
    """``name`` when it may name an avatar, else a ``ValueError`` saying what a name may be."""
    if not isinstance(name, str) or not _NAME.match(name) or name.lower() in RESERVED_NAMES:
        raise ValueError(f"name: expected a letter then up to 63 letters, digits or _.- (not "
                         f"{', '.join(RESERVED_NAMES)}), got {name!r}")
    return name


#: The largest side (pixels) of an avatar's reference frame. Measured on 27 RGB drawings (an A-database): 0.7 GB at
#: the peak at 512, 1.9 GB at 1024, 6.7 GB at 2048 (27 s); at 4096, a MemoryError past 20 GB after 2 minutes.
MAX_AVATAR_SIZE = 2048


@dataclass(frozen=True)
class AvatarOptions:
    """The options of :meth:`Avatar.from_estimate`; the fields are their defaults (their one home).

    Attributes
    ----------
    size : int
        Reference-frame size (pixels, 16 to :data:`MAX_AVATAR_SIZE`) of the avatar's appearance model (a drawn
        character's sharp edges want more pixels than the actor's photograph).
    color : {"rgb", "grey"}
        Texture channels.
    cm1 : {"transfer", "keys"}
        How CM1 is fitted (:func:`fit_cm1`): on CM2's points, the actor's samples carried into the avatar's
        space through the A-database; or on the A-database's own samples.
    smoothing : float, "cv" or None
        CM1's TPS smoothing; ``None``: CM2's; ``"cv"``: the A-database's cross-validation (see :func:`fit_cm1`).
    cv_folds : int
        Folds of that cross-validation (at least 2).
    """

    size: int = 128
    color: str = "rgb"
    cm1: str = "transfer"
    smoothing: float | str | None = None
    cv_folds: int = 5

    def __post_init__(self):
        check_number("size", self.size, integer=True, low=16, high=MAX_AVATAR_SIZE, kind="a side in pixels")
        if self.color not in ("rgb", "grey"):
            raise ValueError(f"color: expected 'rgb' or 'grey', got {self.color!r}")
        if self.cm1 not in CM1_METHODS:
            raise ValueError(f"cm1: expected one of {CM1_METHODS}, got {self.cm1!r}")
        if not (self.smoothing is None or (isinstance(self.smoothing, str) and self.smoothing == "cv")):
            _checked_smoothing(self.smoothing, kind="'cv', None or a number")
        _checked_folds(self.cv_folds)


# --------------------------------------------------------------------------- one face
class Face:
    """A face the control disk drives: an appearance model and a mapping from disk points to its parameters.

    Parameters
    ----------
    name : str
        ``"actor"`` or the avatar's name.
    model : AppearanceModel
        Renders appearance parameters (``render``, ``shape_instance``, ``default_pose``).
    mapping : callable
        ``mapping(xy)``: disk points ``(M, 2)`` -> parameters ``(M, n_params)`` (CM2 or CM1).
    """

    def __init__(self, name: str, model, mapping):
        self.name = str(name)
        self.model = model
        self.mapping = mapping

    def __repr__(self):
        return f"{type(self).__name__}({self.name!r}, {self.model!r})"

    def params(self, xy) -> np.ndarray:
        """Appearance parameters at disk points.

        Parameters
        ----------
        xy : (M, 2) or (2,) array_like
            Points of the unit disk (outside: projected on the rim).

        Returns
        -------
        c : (M, n_params) ndarray
        """
        return np.atleast_2d(np.asarray(self.mapping(_points(xy)), np.float64))

    def synthesize(self, xy, *, size=None) -> list[np.ndarray]:
        """The faces at disk points ``xy`` ((M, 2) or (2,)), each ``model.render``-ed at ``size`` (h, w)."""
        kw = {} if size is None else {"size": check_image_size(size)}
        return [np.asarray(self.model.render(c, **kw)) for c in self.params(xy)]

    def landmarks(self, xy, *, size) -> np.ndarray:
        """Where the face's points are in the images :meth:`synthesize` makes at ``size``.

        Parameters
        ----------
        xy : (M, 2) or (2,) array_like
        size : (h, w)

        Returns
        -------
        points : (M, P, 2) ndarray
            ``(x, y)`` pixels of each synthesized image.
        """
        pose = self.model.default_pose(check_image_size(size))
        return np.asarray(self.model.shape_instance(self.params(xy), pose=pose)).reshape(-1, self.model.n_points, 2)

    def animate(self, waypoints, path, *, fps: float = 25.0, frames_per_segment: int = 25, size=None) -> Path:
        """Render the path through ``waypoints`` ((P, 2)) and write it to ``path`` (mp4 or gif)."""
        return animate_faces([self], waypoints, path, fps=fps, frames_per_segment=frames_per_segment, size=size)


def animate_faces(faces, waypoints, path, *, fps: float = 25.0, frames_per_segment: int = 25, size=None) -> Path:
    """Render ``faces`` side by side along the path through ``waypoints`` ((P, 2)); write ``path`` (mp4 or gif).

    ``path``, ``fps`` and ``frames_per_segment`` are checked before any face is made."""
    animation_output(path, fps)
    xy = disk_path(waypoints, frames_per_segment=frames_per_segment)
    per_face = [f.synthesize(xy, size=size) for f in faces]
    return write_animation([side_by_side(list(fr)) for fr in zip(*per_face)], path, fps=fps)


def _points(xy) -> np.ndarray:
    p = np.asarray(xy, np.float64)
    if p.shape == (2,):
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 2 or not np.isfinite(p).all():
        raise ValueError(f"xy: expected finite (M, 2) or (2,) disk points, got shape {p.shape}")
    return p


def side_by_side(images, *, gap: int = 4, background: int = 255) -> np.ndarray:
    """Images of one height (BGR or grey) next to each other, ``gap`` pixels apart.

    Parameters
    ----------
    images : sequence of (H, W) or (H, W, 3) uint8 ndarray
    gap : int, optional
    background : int, optional
        Grey level of the gaps (white by default).

    Returns
    -------
    image : (H, sum(W) + gap * (n - 1), 3) uint8 ndarray

    Raises
    ------
    ValueError
        No image, an image that is not (H, W) or (H, W, 3) uint8, a ``gap`` that is not an integer from 0 to
        4096 or a ``background`` not one from 0 to 255.
    """
    gap = check_number("gap", gap, integer=True, low=0, high=MAX_SIDE)
    background = check_number("background", background, integer=True, low=0, high=255)
    ims = [_bgr_tile(im, i) for i, im in enumerate(images)]
    if not ims:
        raise ValueError("images: expected at least one image, got none")
    h = max(im.shape[0] for im in ims)
    out = np.full((h, sum(im.shape[1] for im in ims) + gap * (len(ims) - 1), 3), background, np.uint8)
    x = 0
    for im in ims:
        out[: im.shape[0], x: x + im.shape[1]] = im
        x += im.shape[1] + gap
    return out


def _bgr_tile(image, i: int) -> np.ndarray:
    """``images[i]`` of :func:`side_by_side` as (H, W, 3) uint8 (a grey one repeated), or a ``ValueError``."""
    im = np.asarray(image)
    if im.dtype != np.uint8 or not (im.ndim == 2 or (im.ndim == 3 and im.shape[2] == 3)):
        raise ValueError(f"images[{i}]: expected an (H, W) or (H, W, 3) uint8 image, got {im.dtype} {im.shape}")
    return im if im.ndim == 3 else np.repeat(im[..., None], 3, axis=2)


# --------------------------------------------------------------------------- where the key expressions lie
def key_expression_xy(disk: ControlDisk) -> tuple[np.ndarray, np.ndarray]:
    """The disk point of every key expression, in the order of ``disk.key_indices``.

    Neutral is the centre, a direction's extreme the rim point of its direction, any other key expression
    where :meth:`ControlDisk.locate` places the actor's.

    Returns
    -------
    xy : (n_key, 2) ndarray
    direction : (n_key,) ndarray of int
        The direction whose extreme each key expression is, -1 for the others.
    """
    key = np.asarray(disk.key_indices, np.int64)
    direction = np.full(len(key), -1, np.int64)
    for d, e in enumerate(np.asarray(disk.extreme_indices, np.int64)):
        direction[key == e] = d
    xy, _ = disk.locate(disk.params[key])
    rim = direction >= 0
    xy[rim] = disk.direction_xy[direction[rim]]
    xy[0] = 0.0
    direction[0] = -1
    return xy, direction


def a_database_entries(disk: ControlDisk, metadata: dict | None = None) -> list[dict]:
    """The A-database the artist redraws, in the order to work: neutral, the directions round the disk, the rest.

    Parameters
    ----------
    disk : ControlDisk
    metadata : dict, optional
        The bundle's metadata: its ``key_expressions`` (one ``{"session", "frame"}`` per key expression, as the
        build records them) give each entry's session and frame.

    Returns
    -------
    entries : list of dict
        ``id`` (``key_NN`` or ``direction_NN``, ``NN`` the working order: a numbered file name),
        ``kind`` (``"key"`` or ``"direction"``), ``key`` (its place in ``disk.key_indices``), ``row`` (the
        actor's sample), ``direction`` (-1 unless an extreme), ``xy`` (its disk point), ``angle_deg``,
        ``session`` and ``frame`` (``None`` without metadata).
    """
    xy, direction = key_expression_xy(disk)
    angle = np.mod(np.degrees(np.arctan2(xy[:, 1], xy[:, 0])), 360.0)
    n = len(xy)
    rims = sorted(np.flatnonzero(direction >= 0), key=lambda i: angle[i])
    others = sorted((i for i in range(1, n) if direction[i] < 0), key=lambda i: angle[i])
    where = list((metadata or {}).get("key_expressions") or [])
    out = []
    for order, i in enumerate([0, *rims, *others]):
        kind = "direction" if direction[i] >= 0 else "key"
        src = where[i] if i < len(where) else {}
        out.append({"id": f"{kind}_{order:02d}", "kind": kind, "key": int(i), "row": int(disk.key_indices[i]),
                    "direction": int(direction[i]), "xy": [float(v) for v in xy[i]],
                    "angle_deg": float(angle[i]) if i else None,
                    "session": src.get("session"), "frame": src.get("frame", src.get("sample"))})
    return out


def _cm1_training(disk: ControlDisk, A: np.ndarray):
    """CM1's anchors (as CM2's) and its placed data (the key expressions that are neither neutral nor extreme)."""
    xy, direction = key_expression_xy(disk)
    missing = [d for d in range(disk.n_directions) if d not in set(direction.tolist())]
    if missing:
        raise ValueError(f"disk: the key expressions miss the extremes of directions {missing}; "
                         "CM1 needs every direction's extreme in the A-database")
    a0 = A[0]
    ext = np.stack([A[int(np.flatnonzero(direction == d)[0])] - a0 for d in range(disk.n_directions)])
    anchor_xy, anchor_a = disk._anchors(a0, ext)
    others = np.flatnonzero(direction < 0)[1:]
    return anchor_xy, anchor_a, xy[others], A[others]


#: How CM1 is fitted (:func:`fit_cm1`).
CM1_METHODS = ("transfer", "keys")


def fit_cm1(disk: ControlDisk, avatar_key_params, *, method: str = "transfer", smoothing=None, cv_folds: int = 5):
    """CM1 from the avatar's parameters of the key expressions: a TPS from the disk to the avatar's space.

    Both methods anchor CM1 as CM2 is, on the embedded directions: the centre maps to the avatar's neutral,
    each direction at every anchor radius to the avatar's neutral plus that radius times its version of the
    direction's extreme. They differ in the rest of the disk:

    - ``"transfer"`` (default): CM1 is fitted on CM2's own training points (the anchors and the actor's
      database samples placed in the disk), each actor value carried into the avatar's space through the
      A-database. By the linearity of the appearance model (paper 3.2.2) a face is, to the share of variance
      the key expressions span, a linear combination of the key expressions' offsets from neutral; the
      avatar's version of it is the same combination of the avatar's offsets. So the knowledge of the rich
      human database (where its mixtures lie in the disk) is transferred to the avatar, anchors included
      (an extreme is its own combination), and CM2's points keep CM2's smoothing, chosen by CM2's
      cross-validation. Equivalently ``CM1(xy) = a_0 + T (CM2(xy) - c_0)``.
    - ``"keys"``: CM1 is fitted on the anchors and the A-database's other key expressions, placed where the
      actor's lie (:meth:`ControlDisk.locate`), with CM2's smoothing: between the key expressions the disk
      interpolates the avatar's samples alone.

    The A-database's own cross-validation of the smoothing (CM2's rule over its placed key expressions, a
    dozen: too few to choose it, its curve is flat) is returned for the report; ``smoothing="cv"`` uses it.

    Parameters
    ----------
    disk : ControlDisk
    avatar_key_params : (n_key, n_a) array_like
        In the order of ``disk.key_indices``.
    method : {"transfer", "keys"}, optional
    smoothing : float or "cv", optional
        The smoothing of the placed samples (the anchors': ``disk.anchor_smoothing`` times it); ``"cv"``: the
        A-database's cross-validation; default CM2's.
    cv_folds : int, optional

    Returns
    -------
    mapping : AvatarMapping
    smoothing : float
        The smoothing of the placed samples.
    grid, error : (G,) ndarray
        The smoothing candidates of the A-database's cross-validation and their held-out error (empty with
        fewer than ``2 * cv_folds`` placed key expressions).
    """
    A = np.asarray(avatar_key_params, np.float64)
    if A.ndim != 2 or len(A) != len(disk.key_indices) or not np.isfinite(A).all():
        raise ValueError(f"avatar_key_params: expected finite ({len(disk.key_indices)}, n_a) parameters (one row "
                         f"per key expression), got shape {A.shape}")
    if method not in CM1_METHODS:
        raise ValueError(f"method: expected one of {CM1_METHODS}, got {method!r}")
    anchor_xy, anchor_a, data_xy, data_a = _cm1_training(disk, A)
    grid, err, s_cv = _cm2_smoothing(anchor_xy, anchor_a, data_xy, data_a, smoothing=None, place_samples=False,
                                     anchor_smoothing=disk.anchor_smoothing, cv_folds=cv_folds, seed=0, notes=[])
    if isinstance(smoothing, str):
        if smoothing != "cv":
            raise ValueError(f"smoothing: expected a number, 'cv' or None, got {smoothing!r}")
        s = s_cv if len(grid) else float(disk.smoothing)
    else:
        s = float(disk.smoothing) if smoothing is None else _checked_smoothing(smoothing)
    if method == "transfer":
        n_anchors = int(disk.cm2_n_anchors)
        pts, vals = disk.cm2_points, _transferred(disk, A, disk.cm2_values)
    else:
        n_anchors = len(anchor_xy)
        pts, vals = np.concatenate([anchor_xy, data_xy]), np.concatenate([anchor_a, data_a])
    sm = np.concatenate([np.full(n_anchors, s * disk.anchor_smoothing), np.full(len(pts) - n_anchors, s)])
    return AvatarMapping(pts, vals, sm), s, grid, err


def _transferred(disk: ControlDisk, A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Actor appearance vectors ``C`` (M, n_c) in the avatar's space: the same combination of key offsets.

    The combination is the least-squares one (the key offsets span at most ``n_key - 1`` of the ``n_c``
    dimensions; directions they hardly span are cut at a relative singular value of 1e-6).
    """
    X = disk.params[disk.key_indices]
    W = np.linalg.lstsq((X[1:] - X[0]).T, (np.asarray(C, np.float64) - X[0]).T, rcond=1e-6)[0]  # (n_key-1, M)
    return A[0] + W.T @ (A[1:] - A[0])


# --------------------------------------------------------------------------- the avatar
class Avatar(Face):
    """An avatar: its appearance model fitted to the A-database, and CM1.

    Build with :meth:`from_estimate`; a bundle keeps its avatars in ``bundle.avatars``.

    Attributes
    ----------
    name : str
    model : AppearanceModel
        The avatar's appearance model (``model.params``: the A-database's parameters).
    mapping : AvatarMapping
        CM1.
    ids : tuple of str
        The A-database's entries (the key sheet's ids), in the order of the disk's key expressions.
    key_indices : (n_key,) ndarray of int
        The actor's sample rows they redraw (``disk.key_indices`` when built).
    sample_landmarks : (n_key, P, 2) ndarray
        The A-database's landmarks, in its images' pixels.
    sample_images : list of (H, W, 3) uint8 ndarray
        The A-database's images (BGR).
    scheme : dict
        The avatar's landmark scheme (``LandmarkScheme.to_dict()``; at least ``name``).
    smoothing : float
        CM1's smoothing of the placed key expressions.
    cv_smoothing, cv_error : (G,) ndarray
        Its cross-validation (empty when not cross-validated).
    metadata : dict
        JSON-able facts (sources of the A-database, notes, creation time).
    """

    def __init__(self, name, model, mapping, *, ids, key_indices, landmarks, images, scheme, smoothing,
                 cv_smoothing=(), cv_error=(), metadata=None):
        super().__init__(check_avatar_name(name), model, mapping)
        self.ids = tuple(str(i) for i in ids)
        self.key_indices = np.asarray(key_indices, np.int64)
        self.sample_landmarks = np.asarray(landmarks, np.float64)
        self.sample_images = [np.asarray(im) for im in images]
        self.scheme = dict(scheme)
        self.smoothing = float(smoothing)
        self.cv_smoothing = np.asarray(cv_smoothing, np.float64)
        self.cv_error = np.asarray(cv_error, np.float64)
        self.metadata = dict(metadata or {})
        n = len(self.ids)
        if not (len(self.key_indices) == len(self.sample_landmarks) == len(self.sample_images) == n):
            raise ValueError(f"ids, key_indices, landmarks, images: expected one each per A-database sample, got "
                             f"{n}, {len(self.key_indices)}, {len(self.sample_landmarks)}, {len(self.sample_images)}")

    check_name = staticmethod(check_avatar_name)

    @property
    def n_points(self) -> int:
        return int(self.sample_landmarks.shape[1])

    @classmethod
    def from_estimate(cls, disk: ControlDisk, images, landmarks, *, name: str, ids=None, scheme=None,
                      size: int = AvatarOptions.size, color: str = AvatarOptions.color, cm1: str = AvatarOptions.cm1,
                      smoothing: float | None = AvatarOptions.smoothing, cv_folds: int = AvatarOptions.cv_folds,
                      metadata=None, progress: bool = False) -> "Avatar":
        """Fit the avatar's appearance model to its A-database and CM1 to the disk.

        Parameters
        ----------
        disk : ControlDisk
            The bundle's disk (the actor's).
        images : sequence of (H, W, 3) uint8 ndarray
            The artist's images of the key expressions, in the order of ``disk.key_indices``.
        landmarks : (n_key, P, 2) array_like
            Their landmarks ((x, y) pixels), in the avatar's scheme (any ``P``).
        name : str
            The avatar's name (see :func:`check_avatar_name`).
        ids : sequence of str, optional
            The entries' ids (default ``key_00 ...``).
        scheme : dict, optional
            The landmark scheme (``LandmarkScheme.to_dict()``); default ``{"name": "custom<P>"}``.
        size, color, cm1, smoothing, cv_folds : optional
            See :class:`AvatarOptions`.
        metadata : dict, optional
            JSON-able facts to keep.
        progress : bool, optional
            Progress bar of the appearance model.

        Returns
        -------
        avatar : Avatar
        """
        from ._aam import AppearanceModel

        opts = AvatarOptions(size=size, color=color, cm1=cm1, smoothing=smoothing, cv_folds=cv_folds)
        n = len(disk.key_indices)
        L = np.asarray(landmarks, np.float64)
        if L.ndim != 3 or L.shape[0] != n or L.shape[2] != 2:
            raise ValueError(f"landmarks: expected ({n}, P, 2) (one set per key expression), got shape {L.shape}")
        if len(images) != n:
            raise ValueError(f"images: expected {n} images (one per key expression), got {len(images)}")
        ids = [f"key_{i:02d}" for i in range(n)] if ids is None else list(ids)
        # every sample of a (small, hand-made) A-database is deliberate: the three PCAs keep all the variance
        model = AppearanceModel.from_estimate(list(images), L, size=opts.size, color=opts.color, shape_variance=1.0,
                                              texture_variance=1.0, appearance_variance=1.0, progress=progress)
        mapping, s, grid, err = fit_cm1(disk, model.params, method=opts.cm1, smoothing=opts.smoothing,
                                        cv_folds=opts.cv_folds)
        md = {**dict(metadata or {}), "options": {"size": opts.size, "color": opts.color, "cm1": opts.cm1,
                                                  "smoothing": opts.smoothing}}
        return cls(name, model, mapping, ids=ids, key_indices=disk.key_indices, landmarks=L, images=images,
                   scheme=dict(scheme or {"name": f"custom{L.shape[1]}"}), smoothing=s, cv_smoothing=grid,
                   cv_error=err, metadata=md)

    def summary(self) -> dict:
        """The figures ``facedisk inspect`` prints of the avatar (JSON-able)."""
        m = self.model
        return {"name": self.name, "scheme": self.scheme.get("name"), "n_points": self.n_points,
                "n_samples": len(self.ids), "n_params": int(m.n_params),
                "variance_explained": float(np.sum(m.variance_ratio)), "frame": [m.frame.width, m.frame.height],
                "color": m.color, "cm1": self.metadata.get("options", {}).get("cm1", "keys"),
                "cm1_points": int(len(self.mapping.points)), "cm1_smoothing": self.smoothing,
                "cm1_smoothing_from": _smoothing_source(self.metadata.get("options", {}).get("smoothing"))}

    # ------------------------------------------------------------------ checks
    def reconstruction(self, disk: ControlDisk) -> dict:
        """How CM1 reproduces each A-database sample at its key expression's disk point.

        Returns
        -------
        figures : dict
            ``xy (n_key, 2)``; ``param_error (n_key,)``: ``|CM1(xy_i) - c_i|`` over the mean distance of the
            samples from the avatar's neutral; ``shape_error (n_key,)``: RMS point error of CM1's shape against
            the sample's (both in the model's frame) over the RMS radius of the mean shape; ``direction``.
        """
        xy, direction = key_expression_xy(disk)
        c = np.asarray(self.model.params, np.float64)
        got = self.params(xy)
        scale = max(float(np.linalg.norm(c - c[0], axis=1)[1:].mean()), 1e-12)
        s_got, s_ref = self.model.shape_instance(got), self.model.shape_instance(c)
        mean = self.model.shape_instance(np.zeros(self.model.n_params))
        radius = float(np.sqrt(((mean - mean.mean(0)) ** 2).sum(1).mean()))
        shape_err = np.sqrt(((s_got - s_ref) ** 2).sum(-1).mean(-1)) / radius
        return {"xy": xy, "direction": direction, "param_error": np.linalg.norm(got - c, axis=1) / scale,
                "shape_error": shape_err}

    # ------------------------------------------------------------------ storage
    def save(self, group) -> None:
        """Write the avatar into an h5py group (``schema_version``; no pickle)."""
        group.attrs["schema_version"] = AVATAR_SCHEMA_VERSION
        group.attrs["name"] = self.name
        group.attrs["scheme"] = json.dumps(self.scheme)
        group.attrs["smoothing"] = self.smoothing
        group.attrs["metadata"] = json.dumps(to_jsonable(self.metadata))
        group.create_dataset("ids", data=np.array([i.encode() for i in self.ids], dtype="S"))
        for key, value in (("key_indices", self.key_indices), ("landmarks", self.sample_landmarks),
                           ("cv_smoothing", self.cv_smoothing), ("cv_error", self.cv_error)):
            group.create_dataset(key, data=value)
        for key in ("points", "values", "smoothing"):
            group.create_dataset(f"cm1_{key}", data=getattr(self.mapping, key))
        ims = group.create_group("images")
        for i, im in zip(self.ids, self.sample_images):
            ims.create_dataset(i, data=im, compression="gzip", compression_opts=4)
        self.model.save(group.create_group("appearance_model"))

    @classmethod
    def load(cls, group, disk: ControlDisk) -> "Avatar":
        """Read an avatar written by :meth:`save`, checking it against the bundle's ``disk``."""
        from ._aam import AppearanceModel

        where = group.name
        version = int(group.attrs.get("schema_version", -1))
        if not 1 <= version <= AVATAR_SCHEMA_VERSION:
            raise ValueError(f"{where}: avatar schema_version {version} is not supported (this facedisk reads 1.."
                             f"{AVATAR_SCHEMA_VERSION})")
        try:
            ids = [bytes(b).decode() for b in group["ids"][()]]
            arrays = {k: group[k][()] for k in ("key_indices", "landmarks", "cv_smoothing", "cv_error",
                                                 "cm1_points", "cm1_values", "cm1_smoothing")}
            images = [group["images"][i][()] for i in ids]
            attrs = {k: group.attrs[k] for k in ("name", "scheme", "smoothing", "metadata")}
            model = AppearanceModel.load(group["appearance_model"])
            scheme, metadata = json.loads(attrs["scheme"]), json.loads(attrs["metadata"])
        except (KeyError, ValueError, TypeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{where}: not a readable avatar ({exc})") from None
        _check_loaded(where, disk, arrays, model)
        mapping = AvatarMapping(arrays["cm1_points"], arrays["cm1_values"], arrays["cm1_smoothing"])
        return cls(str(attrs["name"]), model, mapping, ids=ids, key_indices=arrays["key_indices"],
                   landmarks=arrays["landmarks"], images=images, scheme=scheme, smoothing=float(attrs["smoothing"]),
                   cv_smoothing=arrays["cv_smoothing"], cv_error=arrays["cv_error"], metadata=metadata)


def _smoothing_source(option) -> str:
    return "CM2's" if option is None else ("the A-database's cross-validation" if option == "cv" else "given")


def _check_loaded(where: str, disk: ControlDisk, arrays: dict, model) -> None:
    """An avatar read from a file belongs to ``disk`` and its arrays agree with its model."""
    for k, v in arrays.items():
        if np.asarray(v).dtype.kind not in "iuf" or not np.isfinite(v).all():
            raise ValueError(f"{where}/{k}: expected finite numbers")
    if not np.array_equal(arrays["key_indices"], disk.key_indices):
        raise ValueError(f"{where}: made for other key expressions than the bundle's disk (key_indices differ)")
    P, V = arrays["cm1_points"], arrays["cm1_values"]
    if P.ndim != 2 or P.shape[1] != 2 or V.shape != (len(P), model.n_params) or arrays["cm1_smoothing"].shape != (
            len(P),):
        raise ValueError(f"{where}: cm1_points {P.shape}, cm1_values {V.shape} and cm1_smoothing "
                         f"{arrays['cm1_smoothing'].shape} do not fit a {model.n_params}-parameter model")
    if arrays["landmarks"].shape[1:] != (model.n_points, 2):
        raise ValueError(f"{where}: landmarks {arrays['landmarks'].shape} do not fit a {model.n_points}-point model")


def save_avatars(f, avatars: dict) -> None:
    """Write ``avatars`` (name -> Avatar) into the open h5py file ``f`` as ``/avatars`` (nothing when empty)."""
    if not avatars:
        return
    g = f.create_group("avatars")
    g.attrs["schema_version"] = AVATAR_SCHEMA_VERSION
    for name, avatar in avatars.items():
        avatar.save(g.create_group(name))


def load_avatars(f, disk: ControlDisk, *, source: str) -> dict:
    """The avatars of the open h5py file ``f`` (an empty dict for a bundle without ``/avatars``)."""
    if "avatars" not in f:
        return {}
    g = f["avatars"]
    version = int(g.attrs.get("schema_version", -1))
    if not 1 <= version <= AVATAR_SCHEMA_VERSION:
        raise ValueError(f"{source}: /avatars schema_version {version} is not supported (this facedisk reads 1.."
                         f"{AVATAR_SCHEMA_VERSION})")
    out = {}
    for name in g:
        try:
            out[name] = Avatar.load(g[name], disk)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None
    return out


def add_avatar(path, avatar: Avatar, *, replace: bool = False) -> Path:
    """Add ``avatar`` to the bundle file at ``path``, every other group's data left as it is.

    The file is copied beside itself, the avatar written into the copy (its root ``schema_version``
    raised to the current one, its content checksum stamped anew), and the copy renamed into place: an
    interruption leaves the old bundle whole, and a failure writes nothing.

    Parameters
    ----------
    path : str or Path
        An existing bundle (:func:`load_bundle` must read it).
    avatar : Avatar
        Built on that bundle's disk.
    replace : bool, optional
        Replace an avatar of the same name (else ``FileExistsError``).

    Returns
    -------
    path : Path
    """
    from ._bundle import SCHEMA_VERSION, _rewrite_bundle, load_bundle

    path = Path(path)
    bundle = load_bundle(path)
    if not np.array_equal(avatar.key_indices, bundle.disk.key_indices):
        raise ValueError(f"avatar: built on other key expressions than {path}'s disk")
    if avatar.name in bundle.avatars and not replace:
        raise FileExistsError(f"{path}: already has an avatar {avatar.name!r} (pass --force to replace it)")

    def edit(f):
        g = f.require_group("avatars")
        g.attrs["schema_version"] = AVATAR_SCHEMA_VERSION
        if avatar.name in g:
            del g[avatar.name]
        avatar.save(g.create_group(avatar.name))
        f.attrs["schema_version"] = max(int(f.attrs.get("schema_version", 1)), SCHEMA_VERSION)

    return _rewrite_bundle(path, edit)

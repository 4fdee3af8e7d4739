"""Landmark schemes: point names, groups, edges and colours.

Built in: ``ibug68`` (iBUG 300-W 68), ``fgnet68`` (the FGNet/XM2VTS 68 layout of the
talking-face sequence, which is *not* iBUG's), ``imm58`` (IMM face database).
Custom schemes come from a small TOML or JSON file::

    name = "eyes4"
    point_names = ["l_out", "l_in", "r_in", "r_out"]   # or n_points = 4
    edges = [[0, 1], [2, 3]]
    [groups]
    left_eye = [0, 1]
    right_eye = [2, 3]
    [colours]
    left_eye = "#ff0000"
    right_eye = "#00ff00"

Groups may also be given as chains: ``[chains] left_eye = {points = [0, 1], closed = false}``
adds the group and the edges of the chain.

Semantic anchors say where a scheme's points sit on a face, in words every scheme shares
(:data:`ANCHOR_NAMES`: eye corners and centres, nose tip, mouth corners, chin...), each the mean of
some of its points: ``[anchors] left_eye_outer = [0]``. They let a generic landmarker's points
(iBUG 68) place any scheme's template (``annotate``'s prelabel).

A scheme also says how its points look before anyone annotates a face
(:attr:`LandmarkScheme.template_shape`) and how they are coloured
(:meth:`LandmarkScheme.point_colours`, :meth:`LandmarkScheme.point_rgba`).
"""

from __future__ import annotations

import importlib.resources
import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

__all__ = ["LandmarkScheme", "get_scheme", "available_schemes"]


@dataclass(frozen=True)
class LandmarkScheme:
    """A landmark layout.

    Parameters
    ----------
    name : str
        Identifier (``"ibug68"``).
    point_names : tuple of str
        One name per point; its length is the number of points.
    groups : dict of str to tuple of int
        Named subsets of point indices (0-based), in drawing order.
    edges : (E, 2) int array
        Pairs of point indices joined when drawing.
    colours : dict of str to str
        ``"#rrggbb"`` per group.
    description : str
        Free text.
    anchors : dict of str to tuple of int
        Semantic anchors (names from :data:`ANCHOR_NAMES`): each is the mean of these points.
    """

    name: str
    point_names: tuple
    groups: dict = field(default_factory=dict)
    edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    colours: dict = field(default_factory=dict)
    description: str = ""
    anchors: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"name: expected a non-empty string, got {self.name!r}")
        names = tuple(str(s) for s in self.point_names)
        if not names:
            raise ValueError(f"point_names: expected at least one point for scheme {self.name!r}")
        if len(set(names)) != len(names):
            dup = sorted({s for s in names if names.count(s) > 1})
            raise ValueError(f"point_names: duplicate names {dup} in scheme {self.name!r}")
        n = len(names)
        object.__setattr__(self, "point_names", names)
        groups = {}
        for g, idx in dict(self.groups).items():
            idx = tuple(int(i) for i in idx)
            bad = [i for i in idx if not 0 <= i < n]
            if bad:
                raise ValueError(f"groups: group {g!r} of scheme {self.name!r} has indices "
                                 f"{bad} outside 0..{n - 1}")
            groups[str(g)] = idx
        object.__setattr__(self, "groups", groups)
        e = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2) if len(self.edges) else \
            np.zeros((0, 2), np.int64)
        if e.size and (e.min() < 0 or e.max() >= n):
            raise ValueError(f"edges: expected indices in 0..{n - 1} for scheme {self.name!r}, "
                             f"got {e.min()}..{e.max()}")
        e.setflags(write=False)
        object.__setattr__(self, "edges", e)
        colours = {}
        for g, c in dict(self.colours).items():
            c = str(c)
            if len(c) != 7 or c[0] != "#" or any(ch not in "0123456789abcdefABCDEF" for ch in c[1:]):
                raise ValueError(f"colours: expected '#rrggbb' for {g!r} in scheme {self.name!r}, got {c!r}")
            colours[str(g)] = c.lower()
        object.__setattr__(self, "colours", colours)
        object.__setattr__(self, "anchors", _check_anchors(self.anchors, n, self.name))

    @property
    def n_points(self) -> int:
        """Number of points."""
        return len(self.point_names)

    def point_colours(self, *, default="#ffff00") -> list:
        """``"#rrggbb"`` of each point (the colour of its first group)."""
        out = [default] * self.n_points
        for g, idx in reversed(list(self.groups.items())):
            c = self.colours.get(g)
            if c:
                for i in idx:
                    out[i] = c
        return out

    def point_rgba(self, *, default="#ffff00") -> np.ndarray:
        """:meth:`point_colours` as numbers.

        Returns
        -------
        rgba : (n_points, 4) ndarray of float64
            Red, green, blue in [0, 1] and an opacity of 1.
        """
        rgb = [[int(c[i:i + 2], 16) / 255.0 for i in (1, 3, 5)] for c in self.point_colours(default=default)]
        return np.column_stack([np.asarray(rgb, dtype=np.float64), np.ones(self.n_points)])

    @cached_property
    def template_shape(self) -> np.ndarray:
        """The scheme's reference shape: where its points start before a face is annotated.

        ``ibug68`` uses the sample actor's base face (the package data file
        ``facedisk/capture/data/astronaut_ibug68.pts``); any other scheme puts its points on an
        upright ellipse (width 0.8 of its height), in point order clockwise from the top, to be
        dragged into place.

        Returns
        -------
        shape : (n_points, 2) ndarray of float64, read-only
            ``(x, y)`` with y down (image axes), centred on the origin (each column's mean is 0)
            and of unit size (Frobenius norm 1): a similarity away from any placement of it.
        """
        data = _TEMPLATE_FILES.get(self.name)
        if data is not None and self.n_points == data[1]:
            shape = _read_data_pts(data[0], n_points=data[1])
        else:
            t = np.linspace(0.0, 2.0 * np.pi, self.n_points, endpoint=False)
            shape = np.column_stack([0.8 * np.sin(t), -np.cos(t)])
        shape = shape - shape.mean(axis=0)
        norm = np.linalg.norm(shape)
        if norm > 0:
            shape /= norm
        shape.setflags(write=False)
        return shape

    def anchor_points(self, shape, names=None) -> np.ndarray:
        """The semantic anchors of ``shape``: each anchor's points averaged.

        Parameters
        ----------
        shape : (n_points, 2) or (N, n_points, 2) array_like
        names : sequence of str, optional
            Which anchors, in this order (default: the scheme's own, in its order).

        Returns
        -------
        anchors : (A, 2) or (N, A, 2) ndarray
        """
        p = np.asarray(shape, dtype=np.float64)
        if p.shape[-2:] != (self.n_points, 2):
            raise ValueError(f"shape: expected (..., {self.n_points}, 2) for scheme {self.name!r}, got {p.shape}")
        names = list(self.anchors) if names is None else list(names)
        missing = [a for a in names if a not in self.anchors]
        if missing:
            raise ValueError(f"names: scheme {self.name!r} has no anchors {missing}")
        return np.stack([p[..., list(self.anchors[a]), :].mean(axis=-2) for a in names], axis=-2)

    def eye_distance(self, shape) -> float:
        """Distance between the eye centres of ``shape`` (the ``left_eye``/``right_eye`` anchors)."""
        a = self.anchor_points(shape, ["left_eye", "right_eye"])
        return float(np.linalg.norm(a[0] - a[1]))

    def group_of(self) -> list:
        """Name of the first group of each point (``""`` when none)."""
        out = [""] * self.n_points
        for g, idx in reversed(list(self.groups.items())):
            for i in idx:
                out[i] = g
        return out

    def to_dict(self) -> dict:
        """A JSON-able description (what :meth:`from_dict` reads)."""
        return {
            "name": self.name,
            "description": self.description,
            "point_names": list(self.point_names),
            "groups": {g: list(v) for g, v in self.groups.items()},
            "edges": self.edges.tolist(),
            "colours": dict(self.colours),
            "anchors": {a: list(v) for a, v in self.anchors.items()},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=False)

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "scheme") -> "LandmarkScheme":
        """Build from a mapping (the keys of the module docstring)."""
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a table/object, got {type(d).__name__}")
        known = {"name", "description", "point_names", "n_points", "groups", "edges",
                 "colours", "colors", "chains", "anchors"}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown keys {unknown} (expected some of {sorted(known)})")
        try:
            name = d.get("name") or Path(source).stem
            names = d.get("point_names")
            if names is None:
                if "n_points" not in d:
                    raise ValueError("needs 'point_names' or 'n_points'")
                names = [f"p{i}" for i in range(int(d["n_points"]))]
            elif "n_points" in d and int(d["n_points"]) != len(names):
                raise ValueError(f"n_points = {d['n_points']} but {len(names)} point_names")
            groups = dict(d.get("groups", {}))
            edges = [list(e) for e in d.get("edges", [])]
            for g, ch in dict(d.get("chains", {})).items():
                pts = list(ch["points"]) if isinstance(ch, dict) else list(ch)
                closed = bool(ch.get("closed", False)) if isinstance(ch, dict) else False
                groups.setdefault(g, pts)
                edges += _chain(pts, closed=closed)
            for e in edges:
                if len(e) != 2:
                    raise ValueError(f"edges: expected pairs, got {e}")
            return cls(name=str(name), point_names=tuple(names), groups=groups,
                       edges=np.asarray(edges, dtype=np.int64).reshape(-1, 2),
                       colours=dict(d.get("colours", d.get("colors", {}))),
                       description=str(d.get("description", "")),
                       anchors=dict(d.get("anchors") or _builtin_anchors(str(name), names)))
        except (TypeError, KeyError, ValueError) as exc:
            raise ValueError(f"{source}: bad landmark scheme: {exc}") from None

    @classmethod
    def from_file(cls, path) -> "LandmarkScheme":
        """Read a custom scheme from a ``.toml`` or ``.json`` file."""
        path = Path(path)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise OSError(f"{path}: cannot read the scheme file: {exc.strerror}") from None
        try:
            if path.suffix.lower() == ".toml":
                import tomllib

                d = tomllib.loads(raw.decode("utf-8"))
            elif path.suffix.lower() == ".json":
                d = json.loads(raw.decode("utf-8"))
            else:
                raise ValueError(f"expected a .toml or .json file, got {path.suffix!r}")
        except (UnicodeDecodeError, ValueError) as exc:  # tomllib/json errors are ValueErrors
            raise ValueError(f"{path}: cannot parse the scheme file: {exc}") from None
        return cls.from_dict(d, source=str(path))

    def save(self, path) -> None:
        """Write as JSON (``.json``) or TOML (``.toml``)."""
        path = Path(path)
        if path.suffix.lower() == ".json":
            path.write_text(json.dumps(self.to_dict(), indent=1) + "\n", encoding="utf-8")
        elif path.suffix.lower() == ".toml":
            path.write_text(_to_toml(self.to_dict()), encoding="utf-8")
        else:
            raise ValueError(f"path: expected a .json or .toml file name, got {path}")

    def __eq__(self, other):
        if not isinstance(other, LandmarkScheme):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self):
        return hash((self.name, self.point_names))


#: Reference shapes of the built-in schemes: scheme name -> (file in ``capture/data``, points).
#: fgnet68 and imm58: generalized-Procrustes means of the hand-placed shapes of the talking-face
#: sequence (200 frames) and of the IMM face database (240 faces), upright, at a 200-pixel height.
_TEMPLATE_FILES = {"ibug68": ("astronaut_ibug68.pts", 68), "fgnet68": ("fgnet68_mean.pts", 68),
                   "imm58": ("imm58_mean.pts", 58), "toon43": ("sample_avatar_toon43.pts", 43)}

#: The semantic anchors schemes may declare ("left" is the image left, as in the group names;
#: ``jaw_left``/``jaw_right``: the jaw line at the height of the mouth, iBUG-68 points 3 and 13).
ANCHOR_NAMES = ("left_eye", "right_eye", "left_eye_outer", "left_eye_inner", "right_eye_inner",
                "right_eye_outer", "left_eye_top", "left_eye_bottom", "right_eye_top", "right_eye_bottom",
                "nose_tip", "nose_base", "mouth_left", "mouth_right", "upper_lip", "lower_lip",
                "chin", "jaw_left", "jaw_right")


def _check_anchors(anchors, n, scheme) -> dict:
    out = {}
    for a, idx in dict(anchors).items():
        if a not in ANCHOR_NAMES:
            raise ValueError(f"anchors: unknown anchor {a!r} in scheme {scheme!r}; expected names from "
                             f"{list(ANCHOR_NAMES)}")
        idx = tuple(int(i) for i in (idx if isinstance(idx, (list, tuple, range)) else [idx]))
        if not idx or any(not 0 <= i < n for i in idx):
            raise ValueError(f"anchors: anchor {a!r} of scheme {scheme!r} needs indices in 0..{n - 1}, "
                             f"got {list(idx)}")
        out[str(a)] = idx
    return out


def _builtin_anchors(name, point_names) -> dict:
    """The anchors of a built-in scheme of this name and these points (a scheme saved before anchors)."""
    key = _ALIASES.get(name.lower(), name.lower())
    if key not in _BUILTIN:
        return {}
    builtin = get_scheme(key)
    return dict(builtin.anchors) if tuple(point_names) == builtin.point_names else {}


def _read_data_pts(name: str, *, n_points: int) -> np.ndarray:
    """A ``.pts`` file of the package data (``facedisk.capture``'s ``data`` folder), ``(n_points, 2)``."""
    from ._landmark_io import read_pts

    resource = importlib.resources.files("facedisk.capture") / "data" / name
    with importlib.resources.as_file(resource) as path:
        return np.asarray(read_pts(path, n_points=n_points), dtype=np.float64)


def _to_toml(d: dict) -> str:
    q = json.dumps  # TOML basic strings are JSON-compatible for plain text
    lines = [f"name = {q(d['name'])}", f"description = {q(d['description'])}",
             "point_names = [" + ", ".join(q(s) for s in d["point_names"]) + "]",
             "edges = [" + ", ".join(f"[{a}, {b}]" for a, b in d["edges"]) + "]", "", "[groups]"]
    lines += [f"{q(g)} = {v}" for g, v in d["groups"].items()]
    lines += ["", "[colours]"] + [f"{q(g)} = {q(c)}" for g, c in d["colours"].items()]
    return "\n".join(lines) + "\n"


def _chain(idx, *, closed=False):
    idx = list(idx)
    e = [[a, b] for a, b in zip(idx[:-1], idx[1:])]
    if closed and len(idx) > 2:
        e.append([idx[-1], idx[0]])
    return e


def _build(name, description, parts, colours, names=None, anchors=None):
    """parts: list of (group, indices, closed or None for no edges)."""
    n = 1 + max(max(ix) for _, ix, _ in parts)
    groups, edges = {}, []
    for g, ix, closed in parts:
        groups[g] = tuple(ix)
        if closed is not None:
            edges += _chain(ix, closed=closed)
    if names is None:
        names = [""] * n
        for g, ix, _ in parts:
            for k, i in enumerate(ix):
                if not names[i]:
                    names[i] = f"{g}_{k}"
    return LandmarkScheme(name=name, point_names=tuple(names), groups=groups,
                          edges=np.asarray(edges, np.int64), colours=colours,
                          description=description, anchors=anchors or {})


_R = range

_COLOURS = {
    "jaw": "#ffd400", "outline": "#ffd400",
    "left_eyebrow": "#ff7f0e", "right_eyebrow": "#ff7f0e", "eyebrows": "#ff7f0e",
    "nose": "#2ca02c", "nose_bridge": "#2ca02c", "nose_base": "#2ca02c", "nostrils": "#2ca02c",
    "left_eye": "#1f77b4", "right_eye": "#1f77b4", "pupils": "#17becf",
    "outer_lip": "#d62728", "inner_lip": "#e377c2", "mouth": "#d62728",
}


_IBUG68_ANCHORS = {
    "left_eye": _R(36, 42), "right_eye": _R(42, 48), "left_eye_outer": (36,), "left_eye_inner": (39,),
    "right_eye_inner": (42,), "right_eye_outer": (45,), "left_eye_top": (37, 38), "left_eye_bottom": (40, 41),
    "right_eye_top": (43, 44), "right_eye_bottom": (46, 47), "nose_tip": (30,), "nose_base": (33,),
    "mouth_left": (48,), "mouth_right": (54,), "upper_lip": (51,), "lower_lip": (57,), "chin": (8,),
    "jaw_left": (3,), "jaw_right": (13,),
}
_FGNET68_ANCHORS = {
    "left_eye": (31,), "right_eye": (36,), "left_eye_outer": (27,), "left_eye_inner": (29,),
    "right_eye_inner": (34,), "right_eye_outer": (32,), "left_eye_top": (28,), "left_eye_bottom": (30,),
    "right_eye_top": (33,), "right_eye_bottom": (35,), "nose_tip": (67,), "nose_base": (41,),
    "mouth_left": (48,), "mouth_right": (54,), "upper_lip": (51,), "lower_lip": (57,), "chin": (7,),
    "jaw_left": (3,), "jaw_right": (11,),
}
_IMM58_ANCHORS = {
    "left_eye": _R(21, 29), "right_eye": _R(13, 21), "left_eye_outer": (21,), "left_eye_inner": (25,),
    "right_eye_inner": (17,), "right_eye_outer": (13,), "left_eye_top": (23,), "left_eye_bottom": (27,),
    "right_eye_top": (15,), "right_eye_bottom": (19,), "nose_base": (52,), "mouth_left": (39,),
    "mouth_right": (43,), "upper_lip": (41,), "lower_lip": (45,), "chin": (6,), "jaw_left": (0, 1),
    "jaw_right": (11, 12),
}


def _ibug68():
    # Group names follow menpo's labels (image left/right: "left_eye" is 36-41).
    parts = [
        ("jaw", _R(0, 17), False),
        ("left_eyebrow", _R(17, 22), False),
        ("right_eyebrow", _R(22, 27), False),
        ("nose_bridge", _R(27, 31), False),
        ("nose_base", _R(31, 36), False),
        ("left_eye", _R(36, 42), True),
        ("right_eye", _R(42, 48), True),
        ("outer_lip", _R(48, 60), True),
        ("inner_lip", _R(60, 68), True),
    ]
    return _build("ibug68", "iBUG 300-W 68 points (menpo's 'face_ibug_68'); 0-based indices; "
                  "'left' is the image left (the subject's right).", parts,
                  {g: _COLOURS[g] for g, _, _ in parts}, anchors=_IBUG68_ANCHORS)


def _fgnet68():
    parts = [
        ("outline", _R(0, 15), False),
        ("right_eyebrow", _R(15, 21), True),  # image right
        ("left_eyebrow", _R(21, 27), True),  # image left
        ("left_eye", _R(27, 31), True),
        ("right_eye", _R(32, 36), True),
        ("pupils", (31, 36), None),
        ("nose", _R(37, 46), False),
        ("nostrils", (46, 47, 67), None),
        ("outer_lip", _R(48, 60), True),
        ("inner_lip", _R(60, 67), True),
    ]
    names = [""] * 68
    for g, ix, _ in parts:
        for k, i in enumerate(ix):
            names[i] = f"{g}_{k}"
    names[31], names[36] = "left_pupil", "right_pupil"
    names[46], names[47], names[67] = "left_nostril", "right_nostril", "nose_tip"
    return _build("fgnet68", "FGNet/XM2VTS 68 points of the talking-face sequence (NOT iBUG 68); "
                  "0-based indices; 'left' is the image left. Pupils 31 and 36.", parts,
                  {g: _COLOURS[g] for g, _, _ in parts}, names=names, anchors=_FGNET68_ANCHORS)


def _imm58():
    # IMM face database paths (from the .asf connectivity): jaw open, eyes/mouth closed.
    parts = [
        ("jaw", _R(0, 13), False),
        ("right_eye", _R(13, 21), True),  # image right
        ("left_eye", _R(21, 29), True),
        ("right_eyebrow", _R(29, 34), False),
        ("left_eyebrow", _R(34, 39), False),
        ("mouth", _R(39, 47), True),
        ("nose", _R(47, 58), False),
    ]
    return _build("imm58", "IMM face database, 58 points in 7 paths (Stegmann et al. 2003); "
                  "0-based indices; 'left' is the image left.", parts,
                  {g: _COLOURS[g] for g, _, _ in parts}, anchors=_IMM58_ANCHORS)


_TOON43_ANCHORS = {
    "left_eye": _R(22, 26), "right_eye": _R(26, 30), "left_eye_outer": (22,), "left_eye_inner": (24,),
    "right_eye_inner": (26,), "right_eye_outer": (28,), "left_eye_top": (23,), "left_eye_bottom": (25,),
    "right_eye_top": (27,), "right_eye_bottom": (29,), "nose_tip": (30,), "mouth_left": (33,),
    "mouth_right": (37,), "upper_lip": (35,), "lower_lip": (39,), "chin": (8,), "jaw_left": (12,), "jaw_right": (4,),
}


def _toon43():
    # The demo avatar's scheme (capture._sample_avatar): a drawn character, fewer points than a human face.
    parts = [
        ("outline", _R(0, 16), True),  # the head, clockwise from the crown
        ("left_eyebrow", _R(16, 19), False),
        ("right_eyebrow", _R(19, 22), False),
        ("left_eye", _R(22, 26), True),  # outer corner, top, inner corner, bottom
        ("right_eye", _R(26, 30), True),  # inner corner, top, outer corner, bottom
        ("nose", (31, 30, 32), False),  # left wing, tip, right wing
        ("outer_lip", _R(33, 41), True),  # from the left corner, over the top
        ("inner_lip", (41, 42), False),  # middle of the upper and of the lower lip's inside
    ]
    return _build("toon43", "The demo avatar's 43 points (capture._sample_avatar); 0-based indices; 'left' is the "
                  "image left.", parts, {g: _COLOURS[g] for g, _, _ in parts}, anchors=_TOON43_ANCHORS)


_BUILTIN = {"ibug68": _ibug68, "fgnet68": _fgnet68, "imm58": _imm58, "toon43": _toon43}
_ALIASES = {"ibug": "ibug68", "ibug_68": "ibug68", "300w": "ibug68", "face_ibug_68": "ibug68",
            "fgnet": "fgnet68", "xm2vts68": "fgnet68", "imm": "imm58"}
_CACHE: dict = {}


def available_schemes() -> list:
    """Names of the built-in schemes."""
    return sorted(_BUILTIN)


def get_scheme(scheme) -> LandmarkScheme:
    """A built-in scheme by name, a custom one from a ``.toml``/``.json`` path, or pass-through.

    Parameters
    ----------
    scheme : str, Path or LandmarkScheme
        ``"ibug68"``, ``"fgnet68"``, ``"imm58"``, a file path, or a scheme.
    """
    if isinstance(scheme, LandmarkScheme):
        return scheme
    if isinstance(scheme, Path) or (isinstance(scheme, str) and scheme.lower().endswith((".toml", ".json"))):
        return LandmarkScheme.from_file(scheme)
    if not isinstance(scheme, str):
        raise ValueError(f"scheme: expected a name, a .toml/.json path or a LandmarkScheme, "
                         f"got {type(scheme).__name__}")
    key = _ALIASES.get(scheme.lower(), scheme.lower())
    if key not in _BUILTIN:
        raise ValueError(f"scheme: unknown landmark scheme {scheme!r}; expected one of "
                         f"{available_schemes()} or a .toml/.json file")
    if key not in _CACHE:
        _CACHE[key] = _BUILTIN[key]()
    return _CACHE[key]

"""The emotion map of the control disk (paper section 4, figure 8): labels, sectors, the engine's call.

A person names directions (and key expressions) of a disk; the labelled directions split the
circle into **sectors** (the rule: a point's emotion is the label of the labelled direction
nearest to it in angle, so a boundary lies half-way between two neighbouring directions whose
labels differ; consecutive directions with the same label make one sector). That is where CM2's
blend of the two neighbouring directions changes its dominant one: the piecewise-linear mapping
``r ((1 - t) V_a + t V_b)`` is dominated by ``a`` for ``t < 1/2``.

An emotion engine asks for ``(emotion, intensity)``: the point at the **centre** of the emotion's
sector (the middle of its labelled directions, the direction itself for one: a Voronoi cell's
centre is the site that made it) at radius ``intensity``. A mixture ``a:wa+b:wb`` is the inverse
of :meth:`ControlDisk.locate`: radius ``min(wa + wb, 1)`` at the angle ``wb / (wa + wb)`` of the
way from ``a``'s centre to ``b``'s along the shorter arc.

Angles are radians counter-clockwise from +x (y up) in ``[0, 2 pi)``, as ``ControlDisk.angles``.
Everything here is arrays and small records; the bundle stores :class:`EmotionLabels` in its
``/labels`` group (:meth:`EmotionLabels.write`, :meth:`EmotionLabels.read`).
"""

from __future__ import annotations

import getpass
import math
import re
import time
from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "COLOURS",
    "EKMAN",
    "NEUTRAL",
    "VOCABULARY",
    "EmotionLabels",
    "Label",
    "Sector",
    "arc_path",
    "emotion_colour",
    "emotion_name",
    "emotion_point",
    "emotion_sectors",
    "mixture_point",
    "parse_emotions",
    "parse_mixture",
    "sector_index",
    "sector_table",
    "truth_names",
]

#: Ekman's six basic emotions (the paper's figure 3 and 8 categories), joy for happiness.
EKMAN = ("joy", "surprise", "fear", "anger", "disgust", "sadness")
#: The disk's centre; a key expression may be neutral, a direction may not.
NEUTRAL = "neutral"
#: The names a label takes without ``free=True``.
VOCABULARY = EKMAN + (NEUTRAL,)
#: Other spellings people type, read as the vocabulary's word.
ALIASES = {"happiness": "joy", "happy": "joy", "surprised": "surprise", "afraid": "fear", "angry": "anger",
           "disgusted": "disgust", "sad": "sadness", "sorrow": "sadness"}
#: Each name's colour (RGB in [0, 1]), the paper's figure 3: blue sadness, cyan joy, green surprise,
#: yellow fear, red anger, magenta disgust; neutral grey.
COLOURS = {"sadness": (0.22, 0.38, 0.85), "joy": (0.10, 0.78, 0.85), "surprise": (0.30, 0.72, 0.25),
           "fear": (0.92, 0.80, 0.15), "anger": (0.86, 0.20, 0.18), "disgust": (0.80, 0.25, 0.75),
           NEUTRAL: (0.6, 0.6, 0.6)}
_OTHER_COLOURS = ((0.95, 0.55, 0.15), (0.55, 0.40, 0.25), (0.55, 0.85, 0.60), (0.75, 0.65, 0.95), (0.95, 0.60, 0.70))
#: The ``schema_version`` of a bundle's ``/labels`` group.
LABELS_SCHEMA_VERSION = 1
#: Free-text names: letters, digits, ``_``, ``-`` and inner spaces (``:``, ``+`` and ``,`` are syntax).
_FREE = re.compile(r"^[a-z0-9_][a-z0-9_ -]{0,31}$")
_TWO_PI = 2 * np.pi
KINDS = ("direction", "key")


def emotion_colour(name: str) -> tuple:
    """The RGB colour (floats in [0, 1]) of a label: :data:`COLOURS`, or a stable other one for free text."""
    if name in COLOURS:
        return COLOURS[name]
    return _OTHER_COLOURS[sum(map(ord, str(name))) % len(_OTHER_COLOURS)]


def emotion_name(name, *, free: bool = False) -> str:
    """The label ``name`` as stored: lower case, an alias read as its word, checked.

    Parameters
    ----------
    name : str
    free : bool, optional
        Accept any short name (letters, digits, ``_``, ``-``, spaces; at most 32 characters),
        not only :data:`VOCABULARY`.

    Returns
    -------
    name : str
    """
    text = _as_label(name)
    if text in VOCABULARY:
        return text
    if not free:
        raise ValueError(f"name: expected one of {', '.join(VOCABULARY)} (or free text with --free), got {name!r}")
    if not _FREE.match(text):
        raise ValueError(f"name: expected up to 32 letters, digits, '_', '-' or spaces, got {name!r}")
    return text


def _as_label(name) -> str:
    """``name`` as labels spell it: lower case, without the spaces around it, an alias read as its word (unchecked)."""
    text = str(name).strip().lower()
    return ALIASES.get(text, text)


# --------------------------------------------------------------------------- labels
@dataclass(frozen=True)
class Label:
    """One name given to a direction or key expression: what, who, when (UTC, ISO 8601), free text or not."""

    name: str
    by: str
    when: str
    free: bool = False


def _who() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # no user name in the environment or the password database
        return "unknown"


@dataclass(frozen=True)
class EmotionLabels:
    """The names a person gave a disk's directions and key expressions.

    Attributes
    ----------
    directions : dict of int to Label
        Direction index (``0 ... K-1``, the report's numbering) to its label.
    keys : dict of int to Label
        Key-expression index (``0 ... n_key-1``, into ``ControlDisk.key_indices``) to its label.
    """

    directions: dict = field(default_factory=dict)
    keys: dict = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.directions or self.keys)

    def labelled(self, kind: str, index: int, name: str, *, by: str | None = None, when: str | None = None,
                 free: bool = False) -> EmotionLabels:
        """A copy with ``kind`` (``"direction"`` or ``"key"``) number ``index`` named ``name``.

        ``by`` defaults to the login name, ``when`` to now (UTC). A direction cannot be
        :data:`NEUTRAL` (the neutral face is the disk's centre).
        """
        name = emotion_name(name, free=free)
        if kind == "direction" and name == NEUTRAL:
            raise ValueError("name: a direction cannot be 'neutral' (the neutral face is the disk's centre); "
                             "label a key expression neutral instead")
        label = Label(name, str(by) if by else _who(), when or time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                      bool(free and name not in VOCABULARY))
        return self._with(kind, {**self.of(kind), int(index): label})

    def unlabelled(self, kind: str, index: int) -> EmotionLabels:
        """A copy without the label of ``kind`` number ``index`` (absent: unchanged)."""
        table = dict(self.of(kind))
        table.pop(int(index), None)
        return self._with(kind, table)

    def of(self, kind: str) -> dict:
        """The labels of ``kind`` (``"direction"`` or ``"key"``): index to :class:`Label`."""
        if kind not in KINDS:
            raise ValueError(f"kind: expected 'direction' or 'key', got {kind!r}")
        return self.directions if kind == "direction" else self.keys

    def _with(self, kind: str, table: dict) -> EmotionLabels:
        return replace(self, **{"directions" if kind == "direction" else "keys": dict(sorted(table.items()))})

    def names(self, kind: str, n: int) -> list:
        """The ``n`` names of ``kind`` in index order, ``None`` where unlabelled."""
        table = self.of(kind)
        return [table[i].name if i in table else None for i in range(int(n))]

    def check(self, *, n_directions: int, n_keys: int, source: str = "labels") -> EmotionLabels:
        """``self`` when every index fits ``n_directions`` and ``n_keys``; else ``ValueError`` naming one."""
        for kind, n in (("direction", n_directions), ("key", n_keys)):
            bad = [i for i in self.of(kind) if not 0 <= i < n]
            if bad:
                raise ValueError(f"{source}: {kind} {bad[0]} is out of range (the disk has {n}: 0..{n - 1})")
        return self

    def to_json(self) -> dict:
        """``{"directions": [{index, name, by, when, free}], "keys": [...]}`` (JSON-able)."""
        return {f"{kind}s": [{"index": i, **vars(lab)} for i, lab in self.of(kind).items()] for kind in KINDS}

    # ------------------------------------------------------------------ HDF5
    def write(self, group) -> None:
        """Store in an h5py group: per kind ``<kind>_index`` (int), ``_name``, ``_by``, ``_when`` (UTF-8), ``_free``."""
        import h5py

        group.attrs["schema_version"] = LABELS_SCHEMA_VERSION
        text = h5py.string_dtype("utf-8")
        for kind in KINDS:
            table = self.of(kind)
            group.create_dataset(f"{kind}_index", data=np.array(list(table), dtype=np.int64))
            for attr in ("name", "by", "when"):
                group.create_dataset(f"{kind}_{attr}", data=[getattr(v, attr) for v in table.values()], dtype=text)
            group.create_dataset(f"{kind}_free", data=np.array([v.free for v in table.values()], dtype=np.uint8))

    @classmethod
    def read(cls, group, *, source: str = "labels") -> EmotionLabels:
        """Read :meth:`write`'s group; ``ValueError`` naming ``source`` when it is not one."""
        version = int(group.attrs.get("schema_version", -1))
        if not 1 <= version <= LABELS_SCHEMA_VERSION:
            raise ValueError(f"{source}: labels schema_version {version} is not supported (this facedisk reads "
                             f"1..{LABELS_SCHEMA_VERSION})")
        try:
            tables = {kind: cls._read_kind(group, kind) for kind in KINDS}
        except (KeyError, TypeError, ValueError, UnicodeDecodeError) as exc:
            raise ValueError(f"{source}: unreadable labels ({exc})") from None
        return cls(directions=tables["direction"], keys=tables["key"])

    @staticmethod
    def _read_kind(group, kind: str) -> dict:
        index = np.asarray(group[f"{kind}_index"][()])
        if index.ndim != 1 or (index.size and index.dtype.kind not in "iu"):
            raise ValueError(f"{kind}_index is not a list of integers")
        cols = {a: [str(s) for s in group[f"{kind}_{a}"].asstr()[()]] for a in ("name", "by", "when")}
        free = np.asarray(group[f"{kind}_free"][()]).astype(bool)
        if any(len(c) != len(index) for c in cols.values()) or len(free) != len(index):
            raise ValueError(f"{kind} label columns differ in length")
        return {int(i): Label(cols["name"][j], cols["by"][j], cols["when"][j], bool(free[j]))
                for j, i in enumerate(index)}


# --------------------------------------------------------------------------- sectors
@dataclass(frozen=True)
class Sector:
    """An arc of the disk where one emotion is the nearest label.

    Attributes
    ----------
    name : str
    start : float
        Where it starts, radians in ``[0, 2 pi)``; it runs counter-clockwise for ``width``.
    width : float
        Radians, in ``(0, 2 pi]``.
    centre : float
        The middle of its labelled directions (radians in ``[0, 2 pi)``): the engine's angle.
    directions : tuple of int
        Its labelled directions, counter-clockwise.
    """

    name: str
    start: float
    width: float
    centre: float
    directions: tuple


def _wrap(a):
    return np.mod(a, _TWO_PI)


def _finite_angles(values, name: str) -> np.ndarray:
    """``values`` as angles (radians, float64) in ``[0, 2 pi)``, refused naming ``name`` where one is not finite."""
    a = np.asarray(values, dtype=np.float64)
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite angles (radians), got {float(a[~np.isfinite(a)].flat[0])}")
    return _wrap(a)


def _signed(a):
    """Angles to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), _TWO_PI)


def emotion_sectors(angles, names) -> list[Sector]:
    """The sectors of a disk whose directions at ``angles`` carry ``names``.

    Parameters
    ----------
    angles : (K,) array_like
        Directions' angles, radians (finite).
    names : sequence of K str or None
        Each direction's label, ``None`` where it has none (such a direction takes the
        sector of its nearest labelled neighbour).

    Returns
    -------
    sectors : list of Sector
        Counter-clockwise; they tile the circle (widths sum to ``2 pi``). Empty when no
        direction is labelled.
    """
    ang = _finite_angles(np.ravel(angles), "angles")
    names = list(names)
    if len(names) != len(ang):
        raise ValueError(f"names: expected one per direction ({len(ang)} angles), got {len(names)}")
    idx = np.array([i for i, n in enumerate(names) if n is not None], dtype=np.int64)
    if idx.size == 0:
        return []
    idx = idx[np.argsort(ang[idx], kind="stable")]
    a, lab = ang[idx], [names[i] for i in idx]
    runs = _runs(lab)
    gaps = np.diff(np.r_[a, a[0] + _TWO_PI])  # the gap after each labelled direction
    if len(runs) == 1:  # one name all round: centred on its directions, away from their widest gap
        first = (int(np.argmax(gaps)) + 1) % len(a)
        centre = float(_wrap(a[first] + (_TWO_PI - gaps.max()) / 2))
        return [Sector(lab[0], float(_wrap(centre - np.pi)), _TWO_PI, centre,
                       tuple(int(i) for i in np.roll(idx, -first)))]
    bounds = _wrap(a + gaps / 2)  # the boundary after each
    return [_sector(a, idx, bounds, lab[lo], lo, hi) for lo, hi in runs]


def _runs(lab) -> list[tuple[int, int]]:
    """``(first, last)`` positions (circular, ``last`` may wrap past the end) of runs of equal names."""
    n = len(lab)
    change = [i for i in range(n) if lab[i] != lab[i - 1]]
    if not change:
        return [(0, n - 1)]
    return [(s, (change[(j + 1) % len(change)] - 1) % n) for j, s in enumerate(change)]


def _sector(a, idx, bounds, name, lo, hi) -> Sector:
    n = len(a)
    members = [(lo + j) % n for j in range(((hi - lo) % n) + 1)]
    start = float(bounds[(lo - 1) % n])
    width = float(_wrap(bounds[hi] - start))
    span = float(_wrap(a[hi] - a[lo]))
    return Sector(name, start, width, float(_wrap(a[lo] + span / 2)), tuple(int(idx[m]) for m in members))


def sector_index(sectors, phi) -> np.ndarray:
    """Which sector each angle lies in.

    Parameters
    ----------
    sectors : sequence of Sector
        As :func:`emotion_sectors` returns them (a tiling of the circle).
    phi : (M,) array_like
        Angles, radians (finite).

    Returns
    -------
    index : (M,) ndarray of int
    """
    if not sectors:
        raise ValueError("sectors: expected at least one sector (label a direction first)")
    p = _finite_angles(np.atleast_1d(phi), "phi")
    start = np.array([s.start for s in sectors])
    width = np.array([s.width for s in sectors])
    rel = _wrap(p[:, None] - start[None])
    # a tiling: the sector whose start is least far behind
    return np.argmin(np.where(rel < width[None] + 1e-12, rel, np.inf), axis=1)


def _main_sector(sectors, name: str) -> Sector:
    """The sector of ``name`` with the most labelled directions (then the widest)."""
    mine = [s for s in sectors if s.name == name]
    if not mine:
        have = sorted({s.name for s in sectors})
        raise ValueError(f"emotion: {name!r} labels no direction of this disk (it has {', '.join(have) or 'none'})")
    return max(mine, key=lambda s: (len(s.directions), s.width))


def _intensity(value, name: str = "intensity") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name}: expected a number in [0, 1], got {value!r}")
    return v


def emotion_point(sectors, emotion: str, intensity: float) -> np.ndarray:
    """The disk point of ``emotion`` at ``intensity``: its sector's centre angle, radius ``intensity``.

    Parameters
    ----------
    sectors : sequence of Sector
    emotion : str
        A name the sectors carry (:data:`NEUTRAL`: the centre, whatever the intensity).
    intensity : float
        In ``[0, 1]``.

    Returns
    -------
    xy : (2,) ndarray
    """
    r = _intensity(intensity)
    name = _as_label(emotion)
    if name == NEUTRAL:
        return np.zeros(2)
    c = _main_sector(sectors, name).centre
    return np.array([r * math.cos(c), r * math.sin(c)])


def mixture_point(sectors, parts) -> np.ndarray:
    """The disk point of a mixture of one or two emotions.

    Parameters
    ----------
    sectors : sequence of Sector
    parts : sequence of (str, float)
        ``[(a, wa)]`` or ``[(a, wa), (b, wb)]``, each weight in ``[0, 1]``; the names read as
        :func:`emotion_point` reads them (any case, aliases as their words).

    Returns
    -------
    xy : (2,) ndarray
        For two: radius ``min(wa + wb, 1)`` at ``wb / (wa + wb)`` of the way from ``a``'s
        centre to ``b``'s along the shorter arc (the inverse of ``ControlDisk.locate``); the
        centre when both weights are 0.
    """
    parts = [(_as_label(n), _intensity(w, f"intensity of {n}")) for n, w in parts]
    if len(parts) == 1:
        return emotion_point(sectors, *parts[0])
    if len(parts) != 2:
        raise ValueError(f"parts: expected one or two emotions, got {len(parts)}")
    (a, wa), (b, wb) = parts
    if NEUTRAL in (a, b):
        raise ValueError("parts: neutral is the disk's centre, not a mixture component (lower the intensity instead)")
    ca, cb = _main_sector(sectors, a).centre, _main_sector(sectors, b).centre
    total = wa + wb
    if total == 0:
        return np.zeros(2)
    phi = ca + wb / total * float(_signed(cb - ca))
    r = min(total, 1.0)
    return np.array([r * math.cos(phi), r * math.sin(phi)])


def arc_path(waypoints, *, frames_per_segment: int = 25) -> np.ndarray:
    """Points between successive disk points along arcs: the angle along the shorter arc, the radius linear.

    A segment from or to the centre is a straight ray.

    Parameters
    ----------
    waypoints : (P, 2) array_like
        Disk points, ``P >= 2``.
    frames_per_segment : int, optional

    Returns
    -------
    xy : ((P - 1) * frames_per_segment + 1, 2) ndarray
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 2 or not np.isfinite(wp).all():
        raise ValueError(f"waypoints: expected (P, 2) finite points with P >= 2, got shape {wp.shape}")
    from ._checks import check_frames_per_segment

    n = check_frames_per_segment(frames_per_segment)
    r = np.linalg.norm(wp, axis=1)
    phi = np.arctan2(wp[:, 1], wp[:, 0])
    t = np.arange(n) / n
    out = []
    for i in range(len(wp) - 1):
        p0 = phi[i] if r[i] > 0 else phi[i + 1]
        p1 = phi[i + 1] if r[i + 1] > 0 else p0
        ang = p0 + t * float(_signed(p1 - p0))
        rad = r[i] + t * (r[i + 1] - r[i])
        out.append(np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1))
    out.append(wp[-1:])
    return np.concatenate(out)


def sector_table(sectors, labels: EmotionLabels | None = None) -> dict | None:
    """The sectors as a JSON-able dict an engine without Python can use (``None`` without sectors).

    ``sectors``: per arc ``emotion``, ``start_deg``, ``end_deg``, ``width_deg``, ``centre_deg``,
    ``directions``; ``emotions``: each name's centre (degrees, of its main sector); ``rule`` and
    ``point`` say how they were made and how to turn ``(emotion, intensity)`` into ``(x, y)``.
    """
    if not sectors:
        return None
    deg = math.degrees
    rows = [{"emotion": s.name, "start_deg": deg(s.start), "end_deg": deg(_wrap(s.start + s.width)),
             "width_deg": deg(s.width), "centre_deg": deg(s.centre), "directions": list(s.directions)}
            for s in sectors]
    names = sorted({s.name for s in sectors})
    return {
        "schema_version": LABELS_SCHEMA_VERSION,
        "angle_convention": "degrees counter-clockwise from +x, y up; a sector runs counter-clockwise from "
                            "start_deg to end_deg",
        "rule": "nearest labelled direction in angle (boundaries half-way between neighbouring directions "
                "whose labels differ)",
        "point": "emotion e at intensity r in [0, 1]: (r cos c, r sin c), c = emotions[e]; neutral: (0, 0); "
                 "mixture a:wa+b:wb: radius min(wa+wb, 1) at ca + wb/(wa+wb) * (cb - ca wrapped to (-180, 180])",
        "sectors": rows,
        "emotions": {n: deg(_main_sector(sectors, n).centre) for n in names},
        "labels": labels.to_json() if labels is not None else None,
    }


# --------------------------------------------------------------------------- the syntax
def parse_mixture(text: str, *, default: float | None = None) -> list[tuple[str, float]]:
    """``"joy:0.7"`` or ``"joy:0.5+surprise:0.5"`` to ``[(name, intensity), ...]`` (one or two).

    Names are read with :func:`emotion_name` (free text allowed: the bundle decides whether it
    knows it); intensities must lie in ``[0, 1]``; ``neutral`` needs none. ``default`` is the
    intensity of a name given without one (``None``: one is required).
    """
    parts = [p.strip() for p in str(text).split("+")]
    if not 1 <= len(parts) <= 2 or not all(parts):
        raise ValueError(f"expected EMOTION:INTENSITY or A:WA+B:WB (e.g. joy:0.7, joy:0.5+surprise:0.5), got {text!r}")
    out = []
    for p in parts:
        name, sep, value = p.partition(":")
        name = emotion_name(name, free=True)
        if not sep and (default is not None or name == NEUTRAL):
            value = 0.0 if name == NEUTRAL else default
        elif not sep:
            raise ValueError(f"{p!r}: expected EMOTION:INTENSITY (e.g. {name}:0.7)")
        out.append((name, _intensity(value, f"intensity of {name}")))
    return out


def parse_emotions(text: str) -> list[list[tuple[str, float]]]:
    """``"joy:0.8,surprise:0.5,joy:0.4+fear:0.4"`` to a list of mixtures (:func:`parse_mixture`), at least one."""
    items = [s for s in (t.strip() for t in str(text).split(",")) if s]
    if not items:
        raise ValueError(f"expected a comma-separated list of emotions (e.g. joy:0.8,surprise:0.5), got {text!r}")
    return [parse_mixture(s) for s in items]


# --------------------------------------------------------------------------- names from known activations
def truth_names(activations, channels, *, min_activation: float = 0.1) -> list[str]:
    """The name of each row's dominant channel: an Ekman word where it is one, the channel's own name otherwise.

    Parameters
    ----------
    activations : (M, n_expr) array_like
        Known intensities (the sample actor's truth rows of the extremes).
    channels : sequence of n_expr str
        Channel names (``joy``, ``surprise``, ..., ``jaw_open``, ``blink``).
    min_activation : float, optional
        Below it in every channel a row is :data:`NEUTRAL`.

    Returns
    -------
    names : list of M str
    """
    act = np.asarray(activations, dtype=np.float64)
    channels = [str(c) for c in channels]
    if act.ndim != 2 or act.shape[1] != len(channels):
        raise ValueError(f"activations: expected (M, {len(channels)}) (one column per channel), got {act.shape}")
    words = [emotion_name(c, free=True) for c in channels]
    return [words[int(np.argmax(row))] if row.max() >= min_activation else NEUTRAL for row in act]

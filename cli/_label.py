"""``facedisk label``: name a bundle's directions and key expressions with emotions (paper figure 8).

::

    facedisk label B.h5                                  # show the labels and sectors
    facedisk label B.h5 --direction 3 joy --direction 5 surprise --key 0 neutral
    facedisk label B.h5 --direction 7 "lip bite" --free  # a name outside Ekman's six + neutral
    facedisk label B.h5 --from-truth sample_actor_truth.npz   # the sample actor's known expressions
    facedisk label B.h5 --unlabel-direction 3 --report DIR

The labels go into the bundle's ``/labels`` group (``facedisk.model.save_labels``: the file is
rewritten atomically, every other group as it was). Also here: the ``type=`` functions of
``synth --emotion`` and ``animate --emotions`` (the syntax of :func:`facedisk.model.parse_mixture`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ._args import nonnegative_int, output_folder, truth_arrays

EMOTION_HELP = ("EMOTION:INTENSITY with the intensity in [0, 1] (joy:0.7), or a mixture of two at the angle "
                "between them (joy:0.5+surprise:0.3); names as labelled with 'facedisk label'")


def emotion_mix(text: str):
    """``type=`` for ``joy:0.7`` or ``joy:0.5+surprise:0.5``: a list of ``(name, intensity)``."""
    from facedisk.model import parse_mixture

    try:
        return parse_mixture(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def emotion_list(text: str):
    """``type=`` for ``joy:0.8,surprise:0.5,...``: a list of mixtures."""
    from facedisk.model import parse_emotions

    try:
        return parse_emotions(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(subparsers):
    """Add ``label`` to ``subparsers``."""
    from facedisk.model import VOCABULARY

    p = subparsers.add_parser(
        "label", help="name a bundle's directions and key expressions with emotions",
        description="Name directions (numbered as in the build report and 'facedisk disk') and key expressions "
                    f"with emotions: {', '.join(VOCABULARY)} (a direction cannot be neutral), or free text with "
                    "--free. The labelled directions split the disk into emotion sectors (nearest labelled "
                    "direction), which 'synth --emotion' and 'animate --emotions' use. Without changes, prints "
                    "the labels and sectors.")
    p.add_argument("bundle", type=Path, metavar="BUNDLE.h5")
    p.add_argument("--direction", nargs=2, action="append", default=[], metavar=("I", "NAME"),
                   help="name direction I (repeatable)")
    p.add_argument("--key", nargs=2, action="append", default=[], metavar=("K", "NAME"),
                   help="name key expression K (0 is the neutral one; repeatable)")
    p.add_argument("--unlabel-direction", type=nonnegative_int, action="append", default=[], metavar="I",
                   help="remove direction I's label (repeatable)")
    p.add_argument("--unlabel-key", type=nonnegative_int, action="append", default=[], metavar="K",
                   help="remove key expression K's label (repeatable)")
    p.add_argument("--free", action="store_true", help="accept names outside Ekman's six and neutral")
    p.add_argument("--by", default=None, metavar="WHO", help="who gives the labels (default: the login name)")
    p.add_argument("--from-truth", type=Path, default=None, metavar="NPZ",
                   help="name the unlabelled directions and key expressions from known activations (the sample "
                        "actor's truth .npz): the dominant channel of each extreme's frame")
    p.add_argument("--clear", action="store_true", help="remove every label first")
    p.add_argument("--report", type=output_folder, default=None, metavar="DIR",
                   help="write the emotion map's report (figure 8) into this folder")
    p.add_argument("--json", action="store_true", help="print the sector table as JSON")
    p.set_defaults(func=_label)


def _label(args) -> int:
    from facedisk.model import EmotionLabels, load_bundle, save_labels

    bundle = load_bundle(args.bundle)
    old = bundle.labels or EmotionLabels()
    labels = _edited(args, bundle, EmotionLabels() if args.clear else old)
    if labels != old:
        save_labels(args.bundle, labels)
        bundle.labels = labels
    if args.json:
        print(json.dumps(bundle.sector_table(), indent=2))
    else:
        print(labels_text(bundle))
    if args.report is not None:
        from facedisk.model import write_emotion_report

        print(f"report: {write_emotion_report(args.report, bundle)}")
    return 0


def _edited(args, bundle, labels):
    """``labels`` with the command line's changes, every one checked before the file is touched."""
    disk = bundle.disk
    counts = {"direction": disk.n_directions, "key": len(disk.key_indices)}
    for kind, index in [("direction", i) for i in args.unlabel_direction] + [("key", k) for k in args.unlabel_key]:
        _check_index(kind, index, counts[kind], args.bundle)
        labels = labels.unlabelled(kind, index)
    for kind, pairs in (("direction", args.direction), ("key", args.key)):
        named = {}
        for index, name in pairs:
            index = _index(kind, index, counts[kind], args.bundle)
            labels = labels.labelled(kind, index, name, by=args.by, free=args.free)
            got = labels.of(kind)[index].name  # (the vocabulary's spelling)
            if named.setdefault(index, got) != got:
                raise ValueError(f"--{kind} {index}: named twice, {named[index]!r} and {got!r}")
    if args.from_truth is not None:
        labels = _from_truth(labels, bundle, args.from_truth, by=args.by)
    return labels


def _index(kind: str, text: str, n: int, path) -> int:
    try:
        index = int(text)
    except ValueError:
        raise ValueError(f"--{kind}: expected an index, got {text!r}") from None
    return _check_index(kind, index, n, path)


def _check_index(kind: str, index: int, n: int, path) -> int:
    if not 0 <= index < n:
        raise ValueError(f"{path}: has no {kind} {index} (it has {n}: 0..{n - 1})")
    return index


def _from_truth(labels, bundle, npz: Path, *, by):
    """Unlabelled directions and key expressions named by the dominant channel of their samples' known activations."""
    import numpy as np

    from facedisk.model import VOCABULARY, truth_names

    activations, channels = _read_truth(npz)
    md = bundle.metadata
    rows = {"direction": md.get("extremes"), "key": md.get("key_expressions")}
    who = by or f"truth ({npz.name})"
    for kind, where in rows.items():
        frames = _truth_frames(where, len(activations), bundle.path)
        have = [i for i, f in enumerate(frames) if f is not None and i not in labels.of(kind)]
        names = truth_names(activations[np.array([frames[i] for i in have], dtype=int)], channels) if have else []
        for i, name in zip(have, names):
            if kind == "direction" and name == "neutral":
                continue  # a direction is an expression; its extreme's frame is near neutral in every channel
            labels = labels.labelled(kind, i, name, by=who, free=name not in VOCABULARY)
    return labels


def _read_truth(npz: Path):
    import numpy as np

    z = truth_arrays(npz, ("activations", "expressions"), option="--from-truth")
    try:
        act, names = np.asarray(z["activations"], dtype=np.float64), [str(s) for s in z["expressions"]]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{npz}: not a truth file with 'activations' and 'expressions' ({exc})") from None
    if act.ndim != 2 or act.shape[1] != len(names):
        raise ValueError(f"{npz}: activations of shape {act.shape} do not match its {len(names)} expressions")
    return act, names


def _truth_frames(where, n_frames: int, path) -> list:
    """Each sample's frame of the first session (``None`` for another session's) from the bundle's metadata."""
    if not where:
        raise ValueError(f"{path}: its metadata names no extreme or key samples (rebuild it with 'facedisk build')")
    out = []
    for w in where:
        frame = w.get("frame", w.get("sample"))
        ok = int(w.get("session", 0)) == 0 and frame is not None and 0 <= int(frame) < n_frames
        out.append(int(frame) if ok else None)
    return out


# --------------------------------------------------------------------------- presentation
def labels_text(bundle) -> str:
    """The labels and sectors of a bundle as lines (or how to add labels)."""
    import math

    disk, labels = bundle.disk, bundle.labels
    if not labels:
        return (f"{bundle.path}: no emotion labels; add them with 'facedisk label {bundle.path} --direction I NAME' "
                f"(or click a direction's face in 'facedisk disk')")
    lines = ["direction  angle  label"]
    for i in range(disk.n_directions):
        lab = labels.directions.get(i)
        who = f"  ({lab.by}, {lab.when}{', free text' if lab.free else ''})" if lab else ""
        lines.append(f"{i:9d}  {math.degrees(disk.angles[i]) % 360:5.0f}  {lab.name if lab else '-'}{who}")
    if labels.keys:
        lines.append("key expressions: " + ", ".join(f"{k} {lab.name}" for k, lab in labels.keys.items()))
    table = bundle.sector_table()
    for s in (table or {}).get("sectors", []):
        lines.append(f"sector {s['emotion']}: {s['start_deg']:.0f} -> {s['end_deg']:.0f} deg (centre "
                     f"{s['centre_deg']:.0f}, directions {' '.join(map(str, s['directions']))})")
    return "\n".join(lines)


def emotion_waypoints(bundle, mixtures, *, frames_per_segment: int):
    """The frames' disk points through ``mixtures`` (from neutral when only one), along arcs of the disk."""
    import numpy as np

    from facedisk.model import arc_path

    pts = [bundle.point_for_mixture(m) for m in mixtures]
    if len(pts) == 1:
        pts.insert(0, np.zeros(2))
    return arc_path(np.array(pts), frames_per_segment=frames_per_segment)


def emotion_note(bundle, xy) -> str:
    """``", in the joy sector at radius 0.70"``: where a point of ``synth --emotion`` landed."""
    name, r = bundle.emotion_at(xy)
    return ", the neutral centre" if r == 0 else f", in the {name} sector at radius {r:.2f}"

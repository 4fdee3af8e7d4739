"""The emotion map's report: the paper's figure 8 (the disk as an emotion wheel) and the engine's call.

:func:`write_emotion_report` writes one page (``index.html``, PNGs, ``report.json``):

- ``fig8_emotion_map``: the disk split into the sectors of the labelled directions (the paper's
  colours), each direction's ray with its number and label, each sector's centre (the angle
  ``Bundle.point_for`` uses), intensity rings; key expressions placed in the disk
  (``ControlDisk.locate``) coloured by their labels; with known activations, the database's
  samples of one dominant expression, placed the same way: the paper's classification;
- ``fig8_faces``: the faces ``Bundle.point_for(emotion, intensity)`` gives for every labelled
  emotion at four intensities (needs the appearance model);
- tables: the sectors, the labels (who, when), and with known activations the share of each
  expression's samples placed in the sector of that name.

The build report links to it (``model._build.write_build_report``); ``facedisk label --report``
writes it for a bundle labelled later.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from ._emotion import (
    NEUTRAL,
    emotion_colour,
    emotion_sectors,
    sector_index,
    sector_table,
    truth_names,
)

__all__ = ["INTENSITIES", "fig_emotion_map", "sector_agreement", "write_emotion_report"]

#: The intensities of the faces figure.
INTENSITIES = (0.25, 0.5, 0.75, 1.0)


def sector_agreement(disk, sectors, activations, channels, *, min_activation: float = 0.5,
                     max_second: float = 0.5, min_radius: float = 0.3) -> dict:
    """How well the sectors classify the database: the share of each expression's samples placed in its sector.

    A sample counts when its dominant known channel reaches ``min_activation``, the second
    one stays under ``max_second`` times it, and ``ControlDisk.locate`` places it at least
    ``min_radius`` from the centre.

    Parameters
    ----------
    disk : ControlDisk
    sectors : sequence of Sector
    activations : (N, n_expr) array_like
        Known intensities of the disk's samples (``disk.params`` rows).
    channels : sequence of n_expr str

    Returns
    -------
    agreement : dict
        ``overall`` (share), ``n`` (samples counted), ``per_expression`` (name to ``n`` and
        ``in_sector``), ``xy`` ((n, 2) list) and ``names`` of the samples counted.
    """
    act = np.asarray(activations, dtype=np.float64)
    if act.ndim != 2 or len(act) != len(disk.params):
        raise ValueError(f"activations: expected ({len(disk.params)}, n_expr), got shape {act.shape}")
    srt = np.sort(act, axis=1)
    pure = (srt[:, -1] >= min_activation) & (srt[:, -2] < max_second * srt[:, -1])
    xy, _ = disk.locate(disk.params[pure])
    far = np.linalg.norm(xy, axis=1) >= min_radius
    xy, rows = xy[far], np.flatnonzero(pure)[far]
    names = truth_names(act[rows], channels) if len(rows) else []
    got = [sectors[i].name for i in sector_index(sectors, np.arctan2(xy[:, 1], xy[:, 0]))] if len(rows) else []
    per = {}
    for want, have in zip(names, got):
        row = per.setdefault(want, {"n": 0, "in_sector": 0})
        row["n"] += 1
        row["in_sector"] += int(want == have)
    ok = sum(r["in_sector"] for r in per.values())
    return {"overall": ok / len(names) if names else None, "n": len(names),
            "per_expression": {k: {**v, "share": v["in_sector"] / v["n"]} for k, v in sorted(per.items())},
            "xy": xy.tolist(), "names": names}


def _draw_sectors(ax, sectors):
    from matplotlib.patches import Wedge

    for s in sectors:
        a0 = math.degrees(s.start)
        ax.add_patch(Wedge((0, 0), 1.0, a0, a0 + math.degrees(s.width), facecolor=emotion_colour(s.name),
                           alpha=0.28, edgecolor="white", lw=1.0))
        mid = s.start + s.width / 2
        ax.text(0.62 * math.cos(mid), 0.62 * math.sin(mid), s.name, ha="center", va="center", fontsize=11,
                weight="bold", color="0.15")
        ax.plot([0, 1.06 * math.cos(s.centre)], [0, 1.06 * math.sin(s.centre)], color=emotion_colour(s.name),
                lw=2.5, alpha=0.9)


def fig_emotion_map(disk, sectors, direction_names, *, key_xy=None, key_names=None, samples=None):
    """Figure 8: the sectors, the directions with their labels, key expressions and classified samples.

    Parameters
    ----------
    disk : ControlDisk
    sectors : sequence of Sector
    direction_names : sequence of K str or None
    key_xy : (n_key, 2) array_like, optional
        Key expressions' disk points, drawn as squares coloured by ``key_names``.
    key_names : sequence of str or None, optional
    samples : dict, optional
        :func:`sector_agreement`'s ``xy`` and ``names``: dots coloured by the known expression.

    Returns
    -------
    fig : matplotlib.figure.Figure
    """
    from matplotlib.patches import Circle

    from ._report import new_figure

    fig, ax = new_figure(figsize=(7.0, 7.0))
    _draw_sectors(ax, sectors)
    for frac in (0.25, 0.5, 0.75):
        ax.add_patch(Circle((0, 0), frac, fill=False, lw=0.6, ls=":", color="0.45"))
    ax.add_patch(Circle((0, 0), 1.0, fill=False, lw=1.5, color="0.25"))
    if samples and samples.get("names"):
        xy = np.asarray(samples["xy"])
        ax.scatter(xy[:, 0], xy[:, 1], s=7, c=[emotion_colour(n) for n in samples["names"]], alpha=0.7,
                   edgecolors="none", zorder=2)
    for j, a in enumerate(disk.angles):
        name = direction_names[j]
        ax.plot([0, math.cos(a)], [0, math.sin(a)], color="0.3", lw=0.8, zorder=3)
        ax.text(1.13 * math.cos(a), 1.13 * math.sin(a), f"{j}" + (f"\n{name}" if name else ""), ha="center",
                va="center", fontsize=8, zorder=4)
    if key_xy is not None:
        kxy = np.asarray(key_xy)
        cols = [emotion_colour(n) if n else (1, 1, 1) for n in (key_names or [None] * len(kxy))]
        ax.scatter(kxy[:, 0], kxy[:, 1], marker="s", s=28, c=cols, edgecolors="black", linewidths=0.6, zorder=5)
    ax.plot([0], [0], marker="*", ms=14, color=emotion_colour(NEUTRAL), mec="black", zorder=6)
    ax.set_xlim(-1.3, 1.3)
    ax.set_ylim(-1.3, 1.3)
    ax.set_aspect("equal")
    ax.axis("off")
    return fig


def fig_emotion_faces(bundle, names, *, intensities=INTENSITIES, size=(96, 96)):
    """The faces of ``Bundle.point_for(name, r)``: a row per emotion, a column per intensity."""
    from ._report import new_figure
    from ._report_disk import _rgb

    pts = np.array([bundle.point_for(n, r) for n in names for r in intensities])
    faces = bundle.synthesize(pts, size=size)
    fig, axes = new_figure(len(names), len(intensities), figsize=(1.5 * len(intensities) + 0.6, 1.5 * len(names)),
                           squeeze=False)
    for i, n in enumerate(names):
        for j, r in enumerate(intensities):
            ax = axes[i, j]
            ax.imshow(_rgb(faces[i * len(intensities) + j]))
            ax.set_xticks([])
            ax.set_yticks([])
            if j == 0:
                ax.set_ylabel(n, fontsize=10, color=tuple(0.7 * c for c in emotion_colour(n)), weight="bold")
            if i == 0:
                ax.set_title(f"intensity {r:g}", fontsize=9)
    return fig, pts


def _labels_of(bundle, activations, channels):
    """Direction and key names and where they come from: the bundle's labels, else the known activations."""
    disk, labels = bundle.disk, bundle.labels
    if labels and labels.directions:
        return (labels.names("direction", disk.n_directions), labels.names("key", len(disk.key_indices)),
                "the bundle's labels")
    if activations is None:
        return None, None, None
    act = np.asarray(activations, dtype=np.float64)
    d = [n if n != NEUTRAL else None for n in truth_names(act[disk.extreme_indices], channels)]
    return d, truth_names(act[disk.key_indices], channels), "the known activations (the bundle has no labels yet)"


def write_emotion_report(directory, bundle, *, activations=None, expression_names=None,
                         title: str = "facedisk: the emotion map (figure 8)", links=None) -> Path:
    """Write the emotion map's page (figure 8, the faces of the engine's call, the sector table).

    Parameters
    ----------
    directory : str or Path
        Output folder (created).
    bundle : Bundle
        Its labels name the directions; without labels, ``activations`` do (the dominant
        channel of each direction's extreme), and the page says so.
    activations : (N, n_expr) array_like, optional
        Known intensities of the samples: adds the classification of the samples.
    expression_names : sequence of str, optional
        The channels' names (required with ``activations``).
    title : str, optional
    links : dict of str to str, optional
        ``{text: href}`` links under the title.

    Returns
    -------
    index : Path
    """
    from ._report import Report

    if activations is not None and expression_names is None:
        raise ValueError("expression_names: required with activations (one name per column)")
    rep = Report(directory, title)
    for text, href in (links or {}).items():
        rep.add_link(text, href)
    d_names, k_names, source = _labels_of(bundle, activations, expression_names)
    if d_names is None:
        rep.add_text(f"No direction has an emotion label: add them with 'facedisk label {bundle.path or 'B.h5'} "
                     "--direction I NAME' (or click a direction's face in 'facedisk disk'), then "
                     "'facedisk label ... --report DIR'.")
        rep.add_json("emotion", None)
        return rep.write()
    sectors = emotion_sectors(bundle.disk.angles, d_names)
    agreement = (sector_agreement(bundle.disk, sectors, activations, expression_names)
                 if activations is not None else None)
    _add_map(rep, bundle, sectors, d_names, k_names, source, agreement)
    if bundle.model is not None:
        _add_faces(rep, bundle, sectors, d_names)
    _add_tables(rep, bundle, sectors, agreement)
    table = sector_table(sectors, bundle.labels)
    rep.add_json("emotion", {"source": source, "sector_table": table,
                             "agreement": {k: v for k, v in (agreement or {}).items() if k not in ("xy", "names")}})
    return rep.write()


def _add_map(rep, bundle, sectors, d_names, k_names, source, agreement):
    disk = bundle.disk
    key_xy, _ = disk.locate(disk.params[disk.key_indices])
    fig = fig_emotion_map(disk, sectors, d_names, key_xy=key_xy, key_names=k_names, samples=agreement)
    text = (f"Figure 8. The control disk as an emotion map; directions named by {source}. Each sector holds the "
            "points whose nearest labelled direction (in angle) has its name; the coloured ray is the sector's "
            "centre, the angle of Bundle.point_for(emotion, intensity), whose radius is the intensity (dotted "
            "rings at 0.25, 0.5, 0.75). Squares: the key expressions placed in the disk, coloured by their labels.")
    if agreement:
        text += (f" Dots: the {agreement['n']} database samples of one dominant known expression, placed in the "
                 f"disk and coloured by it; {100 * (agreement['overall'] or 0):.0f}% lie in the sector of that name.")
    rep.add_figure("fig8_emotion_map", fig, text, data={"sectors": sector_table(sectors)["sectors"]})


def _add_faces(rep, bundle, sectors, d_names):
    names = sorted({s.name for s in sectors})
    saved = bundle.labels
    if not (saved and saved.directions):  # the report's names, not yet in the bundle
        from ._emotion import EmotionLabels

        lab = EmotionLabels()
        for j, n in enumerate(d_names):
            if n is not None:
                lab = lab.labelled("direction", j, n, by="report", free=True)
        bundle = replace(bundle, labels=lab)
    fig, pts = fig_emotion_faces(bundle, names)
    rep.add_figure("fig8_faces", fig, "The emotion engine's call: the face of Bundle.point_for(emotion, intensity) "
                   "for every labelled emotion (rows) at intensities " + ", ".join(f"{r:g}" for r in INTENSITIES)
                   + " (columns).", data={"emotions": names, "intensities": list(INTENSITIES), "points": pts})


def _add_tables(rep, bundle, sectors, agreement):
    rep.add_table("sectors", [[s["emotion"], round(s["start_deg"], 1), round(s["end_deg"], 1),
                               round(s["width_deg"], 1), round(s["centre_deg"], 1), " ".join(map(str, s["directions"]))]
                              for s in sector_table(sectors)["sectors"]],
                  header=["emotion", "start (deg)", "end (deg)", "width (deg)", "centre (deg)", "directions"],
                  caption="Sectors (counter-clockwise from start to end; angles from +x, y up)")
    labels = bundle.labels
    if labels:
        rows = [[kind, i, lab.name, lab.by, lab.when, "yes" if lab.free else ""]
                for kind in ("direction", "key") for i, lab in labels.of(kind).items()]
        rep.add_table("labels", rows, header=["kind", "index", "name", "by", "when", "free text"],
                      caption="Labels stored in the bundle")
    if agreement and agreement["per_expression"]:
        rep.add_table("agreement", [[k, v["n"], v["in_sector"], round(v["share"], 3)]
                                    for k, v in agreement["per_expression"].items()],
                      header=["known expression", "samples", "in its sector", "share"],
                      caption="Classification of the database by the sectors (samples of one dominant expression)")

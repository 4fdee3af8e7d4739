"""The curated database's report: counts per gate, what each gate dropped, the closest calls, coverage.

``write_database_report(db, DIR)`` writes ``DIR/index.html`` and ``DIR/report.json``:

- a table of the gates: threshold, frames it calls out, frames out *only* because of it;
- a timeline of every session (each gate's calls over the frames, the included frames);
- each gate's value distribution with its threshold (log counts);
- for each gate, a contact sheet: the frames it dropped with the highest values, then the
  closest calls on both sides of the threshold (frame number and value under each face);
- the coverage of the appearance space: all measured frames and the included ones on the first
  two principal axes of the duplicate gate's appearance vector, and the share of occupied cells
  the curated set keeps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_database_report"]

#: Thumbnail side (pixels) in the contact sheets.
_THUMB = 96
#: Gates whose values are thresholded (the others have no "closest call").
_VALUED = ("confidence", "outside", "occlusion", "blur", "pose", "lighting")


def write_database_report(db, directory, *, n_thumbs: int = 8) -> Path:
    """Write the report of ``db`` (a :class:`Database`) into ``directory``; returns its ``index.html``."""
    from facedisk.model import GATES, Report

    rep = Report(directory, f"facedisk: curated database {Path(db.path).name}")
    s = db.summary()
    rep.add_text(f"{s['n_included']} of {s['n_frames']} frames included, from {len(db.sessions)} session(s); "
                 f"{s['n_clamped']} included frames had points a little outside the image (clamped); "
                 f"{s['n_overrides']} frames decided by a person.")
    rep.add_table("gates", _gate_rows(db), header=["gate", "threshold", "called", "out only for it", "excludes"],
                  caption="Frames each gate calls out (a frame can fail several).")
    rep.add_json("summary", {k: v for k, v in s.items() if k != "frames"})
    rep.add_json("value_quantiles", _quantiles(db))
    rep.add_heading("Timeline")
    rep.add_figure("timeline", _timeline(db), "Each gate's calls over the frames of each session; the top row "
                   "is the included frames.")
    rep.add_heading("Gate values")
    rep.add_figure("distributions", _distributions(db), "Distribution of each gate's value over the measured "
                   "frames (log counts); the dashed line is the threshold.")
    rep.add_heading("What each gate dropped, and the closest calls")
    for g in GATES:
        sheet, data = _gate_sheet(db, g, n_thumbs)
        if sheet is not None:
            close = " bottom row, the closest calls among the others (nearest the threshold, either side)." \
                if g in _VALUED else ""
            rep.add_image(f"sheet_{g}", sheet, f"{g}: top row, the frames it dropped with the highest values "
                          f"(frame, value).{close}", data=data)
    rep.add_heading("Coverage of the appearance space")
    fig, cov = _coverage(db)
    if fig is not None:
        rep.add_figure("coverage", fig, f"All measured frames (grey) and the included ones (blue) on the first two "
                       f"appearance axes; the included frames occupy {100 * cov['cell_share']:.0f}% of the cells "
                       f"the measured clear frames occupy.", data=cov)
        rep.add_json("coverage", cov)
    return rep.write()


def _gate_rows(db) -> list:
    from facedisk.model import GATES

    th = db.options.thresholds()
    stack = np.stack([db.failed[g] for g in GATES], axis=1)
    only = stack & (stack.sum(1, keepdims=True) == 1)
    rows = []
    for j, g in enumerate(GATES):
        ex = g != "lighting" or db.options.lighting_excludes
        rows.append([g, str(th[g]), int(stack[:, j].sum()), int(only[:, j].sum()), "yes" if ex else "flag only"])
    rows.append(["manual", "a person", int((db.arrays["override"] < 0).sum()),
                 int((db.arrays["override"] < 0).sum()), "yes"])
    return rows


def _quantiles(db) -> dict:
    out = {}
    for g in _VALUED:
        v = db.values[g][np.isfinite(db.values[g])]
        if v.size:
            out[g] = dict(zip(("p1", "p10", "p50", "p90", "p99"), np.percentile(v, [1, 10, 50, 90, 99]).tolist()))
    return out


def _timeline(db):
    from facedisk.model import GATES, new_figure

    n_s = len(db.sessions)
    fig, axes = new_figure(n_s, 1, figsize=(10, 1.2 + 2.2 * n_s), squeeze=False)
    a = db.arrays
    for i, ax in enumerate(axes[:, 0]):
        rows = a["session"] == i
        f = a["frame"][rows]
        names = ["included", *GATES]
        for k, name in enumerate(names):
            hit = a["included"][rows] if name == "included" else db.failed[name][rows]
            ax.scatter(f[hit], np.full(hit.sum(), -k), s=3, marker="|", color="C0" if k == 0 else f"C{k % 10}")
        ax.set_yticks(-np.arange(len(names)), names)
        ax.set_title(Path(db.sessions[i]["path"]).name, fontsize=9)
        ax.set_xlabel("frame")
    return fig


def _distributions(db):
    from facedisk.model import new_figure

    th = db.options.thresholds()
    fig, axes = new_figure(2, 3, figsize=(11, 6))
    for ax, g in zip(axes.ravel(), _VALUED):
        v = db.values[g][np.isfinite(db.values[g])]
        if v.size:
            ax.hist(v, bins=60, color="C0")
            ax.set_yscale("log")
        ax.axvline(float(th[g]), color="k", ls="--")
        ax.set_title(g)
    return fig


def _gate_sheet(db, gate: str, n: int):
    """Contact sheet of a gate: dropped frames (highest values) and closest calls; or (None, None)."""
    v, failed = db.values[gate], db.failed[gate]
    hit = np.flatnonzero(failed)
    if not hit.size or n == 0:
        return None, None
    score = np.nan_to_num(v, nan=0.0)
    if gate == "confidence":
        score = -score
    top = hit[np.argsort(-score[hit], kind="stable")][:n]
    close = np.zeros(0, int)
    if gate in _VALUED:
        th = float(db.options.thresholds()[gate])
        measured = np.setdiff1d(np.flatnonzero(np.isfinite(v)), top)
        close = measured[np.argsort(np.abs(v[measured] - th), kind="stable")][:n]
    rows = np.concatenate([top, close])
    thumbs = _thumbnails(db, rows)
    labels = [f"{db.arrays['frame'][r]}  {v[r]:.2f}" if np.isfinite(v[r]) else f"{db.arrays['frame'][r]}"
              for r in rows]
    groups = [(thumbs[:len(top)], labels[:len(top)])] + ([(thumbs[len(top):], labels[len(top):])] if len(close) else [])
    sheet = _sheet([g[0] for g in groups], [g[1] for g in groups], n)
    return sheet, {"dropped": _where(db, top), "closest": _where(db, close)}


def _where(db, rows) -> list:
    return [{"session": db.sessions[int(db.arrays["session"][r])]["path"], "frame": int(db.arrays["frame"][r])}
            for r in rows]


def _thumbnails(db, rows) -> list:
    """Face crops of ``rows`` (decoded from their sessions' videos), ``_THUMB`` pixels square."""
    import cv2

    from ._session import Session

    a = db.arrays
    out = [None] * len(rows)
    for i, s in enumerate(db.sessions):
        mine = [k for k, r in enumerate(rows) if a["session"][r] == i]
        if not mine:
            continue
        with Session.open(s["path"], mode="r") as sess:
            src = sess.source()
            try:
                for k in sorted(mine, key=lambda k: a["frame"][rows[k]]):
                    r = rows[k]
                    out[k] = _crop(src.read(int(a["frame"][r])), a["landmarks"][r], cv2)
            finally:
                src.close()
    return out


def _crop(image, landmarks, cv2) -> np.ndarray:
    h, w = image.shape[:2]
    L = np.asarray(landmarks, np.float64)
    if np.isfinite(L).all():
        c, half = (L.min(0) + L.max(0)) / 2, 0.65 * float((L.max(0) - L.min(0)).max()) + 4
    else:
        c, half = np.array([w / 2, h / 2]), min(w, h) / 2
    x0, y0 = (c - half).astype(int)
    size = max(int(2 * half), 8)
    pad = cv2.copyMakeBorder(image, size, size, size, size, cv2.BORDER_CONSTANT, value=(40, 40, 40))
    crop = pad[y0 + size:y0 + 2 * size, x0 + size:x0 + 2 * size]
    return cv2.resize(crop, (_THUMB, _THUMB), interpolation=cv2.INTER_AREA)


def _sheet(groups, labels, n: int) -> np.ndarray:
    import cv2

    row_h = _THUMB + 16
    sheet = np.full((row_h * len(groups), n * _THUMB, 3), 255, np.uint8)
    for g, (thumbs, labs) in enumerate(zip(groups, labels)):
        for k, (t, lab) in enumerate(zip(thumbs, labs)):
            y, x = g * row_h, k * _THUMB
            sheet[y:y + _THUMB, x:x + _THUMB] = t
            cv2.putText(sheet, lab, (x + 2, y + _THUMB + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1,
                        cv2.LINE_AA)
    return sheet


def _coverage(db):
    """Included vs measured frames on the first two appearance axes, and the share of cells kept."""
    from facedisk.model import appearance_cells, appearance_vectors, new_figure

    a = db.arrays
    measured = np.isfinite(a["features"]).all(1) & np.isfinite(a["landmarks"]).all(axis=(1, 2))
    if measured.sum() < 10:
        return None, None
    rows = np.flatnonzero(measured)
    A = appearance_vectors(a["features"][rows], a["landmarks"][rows], dims=db.options.duplicate_dims)
    inc = a["included"][rows]
    clear = np.ones(len(rows), bool)
    for g in ("status", "confidence", "outside", "occlusion", "blur", "pose"):
        clear &= ~db.failed[g][rows]
    cells = appearance_cells(A, db.options.duplicate_cell)
    occupied, kept = set(cells[clear].tolist()), set(cells[inc & clear].tolist())
    cov = {"cells_clear": len(occupied), "cells_included": len(kept),
           "cell_share": len(kept) / max(len(occupied), 1), "n_measured": int(len(rows)), "n_included": int(inc.sum())}
    fig, ax = new_figure(figsize=(6, 5))
    ax.scatter(A[:, 0], A[:, 1], s=4, color="0.75", label="measured")
    ax.scatter(A[inc, 0], A[inc, 1], s=5, color="C0", label="included")
    ax.set_xlabel("appearance axis 1")
    ax.set_ylabel("appearance axis 2")
    ax.legend(loc="best", fontsize=8)
    return fig, cov

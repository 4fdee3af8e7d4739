"""The control disk's quality report: the paper's figures 3-7, the tour, residuals and continuity.

:func:`write_disk_report` writes ``index.html`` with PNG figures and a
``report.json`` of every figure through :class:`model._report.Report`.
Figures (matplotlib :class:`~matplotlib.figure.Figure`, never pyplot):

- ``fig3_space``: the samples in the first three appearance dimensions, neutral marked;
- ``fig4_hull``: hull samples and the dominant directions (neutral -> extreme);
- ``fig5_tour``: the optimal tour through the directions and the disk, with a
  synthesized thumbnail of each extreme;
- ``fig6_grid``: faces synthesized on a grid over the disk;
- ``fig7_strip``: frames along a path through the disk;
- ``continuity``: frame-to-frame change along circles, CM2 (TPS) against the
  piecewise-linear mapping, and the smoothing's cross-validation curve.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ._disk import ControlDisk, disk_path

__all__ = ["write_disk_report", "direction_purity", "mixture_betweenness", "mixture_summary", "default_path"]


def _rgb(img):
    img = np.asarray(img)
    return img[..., ::-1] if img.ndim == 3 else np.repeat(img[..., None], 3, axis=2)


def _colors(n):
    """Distinct colours, grey left out (grey marks neutral samples)."""
    from matplotlib import colormaps

    base = [c for i, c in enumerate(colormaps["tab10"].colors) if i != 7]
    base += [c for i, c in enumerate(colormaps["tab20"].colors) if i % 2 and i not in (15,)]
    return [tuple(base[i % len(base)]) + (1.0,) for i in range(n)]


# --------------------------------------------------------------------------- evaluation with known labels
def direction_purity(disk: ControlDisk, activations, *, n_nearest: int = 30, min_intensity: float = 0.3,
                     names=None) -> list[dict]:
    """How pure each direction is: the dominant known expression among its nearest samples.

    Parameters
    ----------
    disk : ControlDisk
    activations : (N, n_expr) array_like
        Known expression intensities of the disk's samples (``disk.params`` rows).
    n_nearest : int, optional
        Samples per direction: the ``n_nearest`` with the smallest angle to the
        direction among those farther than ``min_intensity`` times the mean
        extent from neutral.
    min_intensity : float, optional
    names : sequence of str, optional
        Expression names.

    Returns
    -------
    rows : list of dict
        Per direction: ``direction``, ``expression`` (dominant), ``purity``
        (its share), ``mean_activation`` of it.
    """
    act = np.asarray(activations, dtype=np.float64)
    if act.ndim != 2 or len(act) != len(disk.params):
        raise ValueError(f"activations: expected ({len(disk.params)}, n_expr), got shape {act.shape}")
    names = list(names) if names is not None else [str(i) for i in range(act.shape[1])]
    V = disk.params - disk.neutral
    n = np.linalg.norm(V, axis=1)
    cos = (V / np.maximum(n, 1e-300)[:, None]) @ disk.directions.T
    moving = n > min_intensity * float(disk.extents.mean())
    label = np.where(act.max(1) > 0, act.argmax(1), -1)
    rows = []
    for j in range(disk.n_directions):
        near = np.argsort(-np.where(moving, cos[:, j], -np.inf))[: min(n_nearest, int(moving.sum()))]
        lab = label[near]
        lab = lab[lab >= 0]
        if len(lab) == 0:
            rows.append({"direction": j, "expression": None, "purity": 0.0, "mean_activation": 0.0})
            continue
        counts = np.bincount(lab, minlength=act.shape[1])
        e = int(counts.argmax())
        rows.append({"direction": j, "expression": names[e], "purity": float(counts[e] / len(near)),
                     "mean_activation": float(act[near, e].mean())})
    return rows


def mixture_betweenness(disk: ControlDisk, activations, *, names=None, min_share: float = 0.25,
                        min_total: float = 0.3, tol_deg: float = 3.0) -> list[dict]:
    """Do samples mixing two expressions sit between those expressions' directions on the disk?

    For each pair of known expressions that both have a direction (the
    direction where the expression is dominant), the samples in which both are
    active (each at least ``min_share`` of the sample's total activation, the
    total at least ``min_total``, no other expression above ``min_share``) are
    placed in the disk (:meth:`ControlDisk.locate`), and counted *between* when
    their angle lies on the shorter arc between the two directions (closed, with
    ``tol_deg`` degrees of slack). An expression's direction is, among those it
    dominates (:func:`direction_purity`), the one whose extreme is purest in it.

    Returns
    -------
    rows : list of dict
        Per pair: ``a``, ``b``, ``n`` samples, ``between`` share, ``in_component_sector`` (share placed in
        a sector both of whose directions are made of ``a`` and ``b``), ``between_any`` (share between
        any direction of ``a`` and any of ``b``), ``arc_deg`` and ``adjacent`` (no direction inside the arc).
    """
    act = np.asarray(activations, dtype=np.float64)
    names = list(names) if names is not None else [str(i) for i in range(act.shape[1])]
    pur = direction_purity(disk, act, names=names)
    angle_of = _expression_angles(disk, act, names, pur)
    tot = act.sum(1)
    share = act / np.maximum(tot, 1e-300)[:, None]
    tol = np.radians(tol_deg)
    rows = []
    for ia in range(act.shape[1]):
        for ib in range(ia + 1, act.shape[1]):
            a, b = names[ia], names[ib]
            if a not in angle_of or b not in angle_of:
                continue
            sel = _two_expression_samples(share, tot, ia, ib, min_share=min_share, min_total=min_total)
            if sel.sum() < 3:
                continue
            xy, _ = disk.locate(disk.params[sel])
            phi = np.mod(np.arctan2(xy[:, 1], xy[:, 0]), 2 * np.pi)
            lo, width = _shorter_arc(angle_of[a], angle_of[b])
            # expressions may own several directions
            angs_a = [float(disk.angles[r["direction"]]) for r in pur if r["expression"] == a]
            angs_b = [float(disk.angles[r["direction"]]) for r in pur if r["expression"] == b]
            rows.append({"a": a, "b": b, "n": int(sel.sum()), "between": float(_on_arc(phi, lo, width, tol).mean()),
                         "in_component_sector": float(_in_component_sector(disk, act, phi, ia, ib, tol).mean()),
                         "between_any": float(_between_any(phi, angs_a, angs_b, tol).mean()),
                         "arc_deg": float(np.degrees(width)), "adjacent": _arc_is_free(disk.angles, lo, width)})
    return rows


def _expression_angles(disk, act, names, purity) -> dict:
    """``{expression: disk angle}``: among the directions it dominates, the one whose extreme is purest in it."""
    angle_of, best = {}, {}
    for r in purity:
        e = r["expression"]
        if e is None:
            continue
        a = act[disk.extreme_indices[r["direction"]]]
        score = (a[names.index(e)] / max(a.sum(), 1e-12), a[names.index(e)])
        if e not in best or score > best[e]:
            best[e] = score
            angle_of[e] = float(disk.angles[r["direction"]])
    return angle_of


def _two_expression_samples(share, tot, ia, ib, *, min_share, min_total) -> np.ndarray:
    """(N,) bool: samples mixing expressions ``ia`` and ``ib`` (each >= ``min_share``), no other >= ``min_share``."""
    others = np.delete(share, [ia, ib], axis=1).max(1) if share.shape[1] > 2 else np.zeros(len(share))
    return (share[:, ia] >= min_share) & (share[:, ib] >= min_share) & (tot >= min_total) & (others < min_share)


def _shorter_arc(pa, pb) -> tuple[float, float]:
    """``(start, width)`` of the shorter arc between the angles ``pa`` and ``pb`` (radians)."""
    d = np.mod(pb - pa, 2 * np.pi)
    return (pa, d) if d <= np.pi else (pb, 2 * np.pi - d)


def _on_arc(phi, lo, width, tol) -> np.ndarray:
    """(M,) bool: angles ``phi`` on the arc ``[lo, lo + width]``, widened by ``tol`` at both ends."""
    return np.mod(phi - lo + tol, 2 * np.pi) <= width + 2 * tol


def _between_any(phi, angles_a, angles_b, tol) -> np.ndarray:
    """(M,) bool: ``phi`` on the shorter arc between any angle of ``angles_a`` and any of ``angles_b``."""
    out = np.zeros(len(phi), dtype=bool)
    for qa in angles_a:
        for qb in angles_b:
            out |= _on_arc(phi, *_shorter_arc(qa, qb), tol)
    return out


def _in_component_sector(disk, act, phi, ia, ib, tol) -> np.ndarray:
    """(M,) bool: the sector ``phi`` is placed in has both bounding directions made of expressions ``ia``, ``ib``.

    A direction is made of them when they hold at least half its extreme's activation; within ``tol`` of a
    direction, that direction alone decides.
    """
    ext_act = act[disk.extreme_indices]
    ext_share = ext_act / np.maximum(ext_act.sum(1, keepdims=True), 1e-12)
    comp = (ext_share[:, ia] + ext_share[:, ib]) >= 0.5
    order, starts, widths = disk._sectors()
    rel = np.mod(phi[:, None] - starts[None], 2 * np.pi)
    sec = np.argmin(np.where(rel < widths[None] + 1e-12, rel, np.inf), axis=1)
    lo_dir, hi_dir = order[sec], order[(sec + 1) % len(order)]
    near_end = np.where(np.mod(phi - starts[sec], 2 * np.pi) <= widths[sec] / 2, lo_dir, hi_dir)
    return (comp[lo_dir] & comp[hi_dir]) | (comp[near_end] & (np.minimum(
        np.mod(phi - starts[sec], 2 * np.pi), np.mod(starts[sec] + widths[sec] - phi, 2 * np.pi)) <= tol))


def _arc_is_free(angles, lo, width) -> bool:
    """No direction of ``angles`` strictly inside the arc ``[lo, lo + width]``: its ends are neighbours."""
    on_arc = np.mod(np.mod(angles, 2 * np.pi) - lo, 2 * np.pi)
    return bool(not ((on_arc > 1e-9) & (on_arc < width - 1e-9)).any())


def mixture_summary(rows) -> dict:
    """Sample-weighted share of mixtures placed between their components: all pairs, and neighbouring pairs."""
    out = {}
    for key, sel in (("all_pairs", lambda r: True), ("neighbour_pairs", lambda r: r["adjacent"])):
        rr = [r for r in rows if sel(r)]
        n = sum(r["n"] for r in rr)
        out[key] = {"pairs": len(rr), "samples": n,
                    "between": (sum(r["n"] * r["between"] for r in rr) / n) if n else None,
                    "in_component_sector": (sum(r["n"] * r["in_component_sector"] for r in rr) / n) if n else None,
                    "between_any": (sum(r["n"] * r["between_any"] for r in rr) / n) if n else None}
    return out


def default_path(disk: ControlDisk) -> np.ndarray:
    """A demo path: neutral -> the first direction's extreme -> along the rim through the next two -> neutral."""
    order = np.argsort(np.mod(disk.angles, 2 * np.pi))
    a = disk.angles[order[: min(3, len(order))]]
    rim = [[0.95 * math.cos(t), 0.95 * math.sin(t)] for t in np.linspace(a[0], a[-1], 4)]
    return np.array([[0.0, 0.0], *rim, [0.0, 0.0]])


# --------------------------------------------------------------------------- figures
#: Points a scatter plot draws at most (more do not show on a figure; a large database is subsampled evenly).
PLOT_MAX_POINTS = 6000


def _shown(n: int, limit: int = PLOT_MAX_POINTS) -> np.ndarray:
    """Rows ``(M,)`` of ``n`` samples a scatter plot draws: all of them, or ``limit`` spread evenly."""
    return np.arange(n) if n <= limit else np.unique(np.linspace(0, n - 1, limit).round().astype(np.int64))


def _drawn(n: int, shown: int, what: str) -> str:
    """``"N what"``, or ``"N what, M drawn evenly"`` when a plot subsamples them."""
    return f"{n} {what}" + (f", {shown} drawn evenly" if shown < n else "")


def _sample_colors(disk, labels, label_names):
    if labels is not None:
        labels = np.asarray(labels)
        cols = _colors(max(len(label_names or []), int(labels.max()) + 2))
        c = np.array([cols[int(l)] if l >= 0 else (0.75, 0.75, 0.75, 0.5) for l in labels])
        return c, None
    inten = np.linalg.norm(disk.params - disk.neutral, axis=1)
    return inten, "intensity (distance from neutral)"


def fig_space(disk: ControlDisk, *, labels=None, label_names=None):
    """Figure 3: the samples in (d1, d2, d3), two views, neutral marked."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5), layout="constrained")
    P = disk.params[:, :3] if disk.n_params >= 3 else np.pad(disk.params, ((0, 0), (0, 3 - disk.n_params)))
    c, clabel = _sample_colors(disk, labels, label_names)
    rows, n = _shown(len(P)), len(P)
    P, c = P[rows], c[rows]
    n0 = disk.neutral[:3]
    for i, (elev, azim) in enumerate(((25, -60), (10, 30))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        sc = ax.scatter(P[:, 0], P[:, 1], P[:, 2], c=c, s=4, alpha=0.6, cmap="viridis" if clabel else None,
                        depthshade=False)
        ax.scatter(*n0, c="k", marker="*", s=320, label="neutral", depthshade=False, zorder=10)
        ax.text(*n0, "  neutral", color="k", weight="bold", zorder=11)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("d1"), ax.set_ylabel("d2"), ax.set_zlabel("d3")
        if i == 0:
            ax.legend(loc="upper left")
    if clabel:
        fig.colorbar(sc, ax=fig.axes, shrink=0.6, label=clabel)
    elif label_names:
        from matplotlib.lines import Line2D

        cols = _colors(len(label_names) + 1)
        fig.legend([Line2D([], [], ls="", marker="o", color=cols[i]) for i in range(len(label_names))],
                   label_names, loc="lower center", ncol=min(len(label_names), 8))
    fig.suptitle(f"Figure 3: database samples in the first three appearance dimensions "
                 f"({_drawn(n, len(rows), 'samples')})")
    return fig


def fig_hull(disk: ControlDisk):
    """Figure 4: hull samples (black) and the dominant directions (neutral -> extreme)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5), layout="constrained")
    P = disk.params[:, :3]
    H = P[disk.hull_indices[_shown(len(disk.hull_indices))]]
    P = P[_shown(len(P))]
    E = disk.extremes[:, :3]
    n0 = disk.neutral[:3]
    cols = _colors(disk.n_directions)
    for i, title in enumerate(("hull samples (first k dims)", "dominant directions")):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.scatter(P[:, 0], P[:, 1], P[:, 2], c="0.8", s=2, alpha=0.4, depthshade=False)
        if i == 0:
            ax.scatter(H[:, 0], H[:, 1], H[:, 2], c="k", s=8, depthshade=False, label=_drawn(len(disk.hull_indices), len(H), "hull samples"))
            ax.legend(loc="upper left")
        else:
            for j, e in enumerate(E):
                ax.plot([n0[0], e[0]], [n0[1], e[1]], [n0[2], e[2]], color=cols[j], lw=2.5)
                ax.text(e[0], e[1], e[2], str(j), color=cols[j], fontsize=11, weight="bold")
        ax.scatter(*n0, c="k", marker="*", s=200, depthshade=False)
        ax.set_title(title)
        ax.set_xlabel("d1"), ax.set_ylabel("d2"), ax.set_zlabel("d3")
    fig.suptitle(f"Figure 4: convex hull in {disk.k} dims ({len(disk.hull_indices)} samples) and "
                 f"{disk.n_directions} dominant directions")
    return fig


def fig_tour(disk: ControlDisk, thumbnails=None, *, direction_names=None):
    """Figure 5: the tour over the directions (3-D) and the directions embedded on the disk."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 6.2), layout="constrained")
    cols = _colors(disk.n_directions)
    _tour_axes(fig.add_subplot(1, 2, 1, projection="3d"), disk, cols)
    _embedding_axes(fig.add_subplot(1, 2, 2), disk, cols, thumbnails, direction_names)
    fig.suptitle("Figure 5: travelling-salesman tour and disk embedding")
    return fig


def _tour_axes(ax, disk: ControlDisk, cols) -> None:
    """Figure 5's left panel: the directions' first 3 dimensions, normalised, and the tour's loop over them."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    D = disk.directions[:, :3]
    D = D / np.maximum(np.linalg.norm(D, axis=1, keepdims=True), 1e-12)
    loop = np.concatenate([disk.tour, disk.tour[:1]])
    for j, d in enumerate(D):
        ax.plot([0, d[0]], [0, d[1]], [0, d[2]], color=cols[j], lw=2)
        ax.text(*(1.08 * d), str(j), color=cols[j], weight="bold")
    ax.plot(D[loop, 0], D[loop, 1], D[loop, 2], color="0.3", lw=1.5, ls="--")
    ax.add_collection3d(Poly3DCollection([[(0, 0, 0), tuple(D[a]), tuple(D[b])] for a, b in zip(loop[:-1], loop[1:])],
                                         facecolor="0.6", alpha=0.25, edgecolor="none"))
    ax.set_title(f"optimal tour (cost {disk.tour_cost:.3f} rad, gap {disk.tour_gap:.1e}, {disk.tour_method})\n"
                 "directions' first 3 dims, normalised")
    ax.set_xlabel("d1"), ax.set_ylabel("d2"), ax.set_zlabel("d3")


def _embedding_axes(ax, disk: ControlDisk, cols, thumbnails, direction_names) -> None:
    """Figure 5's right panel: the directions on the disk, named, with their faces (``thumbnails``) outside
    it (in two rings where more than 8 would crowd one)."""
    from matplotlib.patches import Circle

    ax.add_patch(Circle((0, 0), 1, fill=False, lw=1.5, color="0.3"))
    rank = np.empty(disk.n_directions, dtype=int)
    rank[np.argsort(np.mod(disk.angles, 2 * np.pi))] = np.arange(disk.n_directions)
    crowded = disk.n_directions > 8
    for j, (x, y) in enumerate(disk.direction_xy):
        ax.plot([0, x], [0, y], color=cols[j], lw=2)
        name = f"{j}" + (f" {direction_names[j]}" if direction_names is not None and direction_names[j] else "")
        ax.text(0.62 * x, 0.62 * y, name, color=cols[j], ha="center", va="center", fontsize=9, weight="bold",
                bbox={"fc": "white", "ec": "none", "alpha": 0.8, "pad": 1}, zorder=5)
        if thumbnails is not None:
            rr = (1.25 if rank[j] % 2 == 0 else 1.62) if crowded else 1.3
            _thumbnail_at(ax, thumbnails[j], (x, y), rr, cols[j], box=44 if crowded else 56)
    ax.plot(0, 0, "k*", ms=14)
    lim = (1.9 if crowded else 1.65) if thumbnails is not None else 1.2
    ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_aspect("equal"), ax.axis("off")
    ax.set_title("embedding on the disk (gaps proportional to the tour's angles, eq. 4)")


def _thumbnail_at(ax, image, xy, rr, color, *, box) -> None:
    """``image`` drawn at ``rr`` times the disk point ``xy`` (at most ``box`` points on a side), framed in
    ``color`` and joined to the point by a dotted line."""
    from matplotlib.offsetbox import AnnotationBbox, OffsetImage

    x, y = xy
    im = OffsetImage(_rgb(image), zoom=min(1.0, box / max(image.shape[:2])))
    ax.plot([x, rr * x], [y, rr * y], color=color, lw=0.8, ls=":")
    ax.add_artist(AnnotationBbox(im, (rr * x, rr * y), frameon=True, pad=0.1, bboxprops={"edgecolor": color, "lw": 2}))


def _mosaic(disk, model, n, size):
    h, w = size
    ys = np.linspace(1, -1, n)
    xs = np.linspace(-1, 1, n)
    pts = np.array([(x, y) for y in ys for x in xs])
    inside = np.linalg.norm(pts, axis=1) <= 1.0 + 1e-9
    faces = disk.synthesize(model, pts[inside], size=size)
    canvas = np.full((n * h, n * w, 3), 255, np.uint8)
    it = iter(faces)
    for k, ok in enumerate(inside):
        if ok:
            r, c = divmod(k, n)
            canvas[r * h:(r + 1) * h, c * w:(c + 1) * w] = _rgb(next(it))
    return canvas


def fig_grid(disk: ControlDisk, model, *, n: int = 9, size=(96, 96)):
    """Figure 6: faces synthesized on an n x n grid over the disk (cells outside the disk blank)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    canvas = _mosaic(disk, model, n, size)
    fig = Figure(figsize=(10, 10.4), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    H, W = canvas.shape[:2]
    ax.imshow(canvas, extent=(-1 - 1 / (n - 1), 1 + 1 / (n - 1), -1 - 1 / (n - 1), 1 + 1 / (n - 1)))
    ax.add_patch(Circle((0, 0), 1, fill=False, lw=1, color="tab:red", alpha=0.6))
    cols = _colors(disk.n_directions)
    for j, (x, y) in enumerate(disk.direction_xy):
        ax.annotate(str(j), (x, y), color=cols[j], weight="bold", fontsize=12, ha="center", va="center",
                    bbox={"boxstyle": "circle", "fc": "white", "ec": cols[j], "alpha": 0.8})
    ax.set_xlabel("x"), ax.set_ylabel("y")
    ax.set_title(f"Figure 6: faces synthesized over the disk ({n} x {n} grid, CM2 + appearance model); "
                 "numbers: directions")
    return fig


def fig_strip(disk: ControlDisk, model, waypoints, *, n_frames: int = 10, size=(112, 112)):
    """Figure 7: frames along a path, with the path drawn on the disk."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    wp = np.asarray(waypoints, dtype=float)
    path = disk_path(wp, frames_per_segment=40)
    idx = np.linspace(0, len(path) - 1, n_frames).round().astype(int)
    faces = disk.synthesize(model, path[idx], size=size)
    fig = Figure(figsize=(2 + 1.3 * n_frames, 2.6), layout="constrained")
    gs = fig.add_gridspec(1, n_frames + 1, width_ratios=[1.4] + [1] * n_frames)
    ax = fig.add_subplot(gs[0, 0])
    ax.add_patch(Circle((0, 0), 1, fill=False, color="0.3"))
    ax.plot(path[:, 0], path[:, 1], "-", color="tab:blue")
    ax.plot(path[idx, 0], path[idx, 1], "o", color="tab:orange", ms=4)
    for j, (x, y) in enumerate(disk.direction_xy):
        ax.plot([0, x], [0, y], color="0.8", lw=0.8)
    ax.set_xlim(-1.1, 1.1), ax.set_ylim(-1.1, 1.1), ax.set_aspect("equal"), ax.axis("off")
    for i, f in enumerate(faces):
        a = fig.add_subplot(gs[0, i + 1])
        a.imshow(_rgb(f))
        a.set_title(f"({path[idx[i], 0]:.2f},{path[idx[i], 1]:.2f})", fontsize=7)
        a.axis("off")
    fig.suptitle("Figure 7: synthesized frames along a path through the disk")
    return fig, faces


def fig_continuity(disk: ControlDisk):
    """Step sizes along circles (TPS vs piecewise linear) and the smoothing's cross-validation."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4), layout="constrained")
    theta = np.linspace(0, 2 * np.pi, 721)
    ext = float(disk.extents.mean())
    for i, r in enumerate((0.5, 1.0)):
        ax = fig.add_subplot(1, 3, i + 1)
        pts = np.stack([r * np.cos(theta), r * np.sin(theta)], 1)
        for name, f, col in (("TPS (CM2)", disk.disk, "tab:blue"), ("piecewise linear", disk.piecewise_linear,
                                                                        "tab:orange")):
            c = f(pts)
            step = np.linalg.norm(np.diff(c, axis=0), axis=1) / (theta[1] * r) / ext
            ax.plot(np.degrees(theta[:-1]), step, color=col, label=name, lw=1)
        for a in np.degrees(np.mod(disk.angles, 2 * np.pi)):
            ax.axvline(a, color="0.8", lw=0.8, zorder=0)
        ax.set_xlabel("angle on the disk (deg); grey: directions")
        ax.set_ylabel("|dc/ds| / mean extent")
        ax.set_title(f"rate of change along the circle r = {r}")
        ax.legend(fontsize=8)
    ax = fig.add_subplot(1, 3, 3)
    if len(disk.cv_smoothing):
        ax.loglog(disk.cv_smoothing, disk.cv_error, "o-")
        ax.axvline(disk.smoothing, color="tab:red", ls="--", label=f"chosen {disk.smoothing:g}")
        ax.legend()
    ax.set_xlabel("TPS smoothing"), ax.set_ylabel("held-out squared error")
    ax.set_title("smoothing by cross-validation")
    return fig


# --------------------------------------------------------------------------- the report
def _table(rep, name, caption, rows):
    header = []
    for r in rows:
        for k in r:
            if k not in header:
                header.append(k)
    flat = []
    for r in rows:
        flat.append([_cell(r.get(h)) for h in header])
    rep.add_table(name, flat, header=header, caption=caption)


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, (dict, list)):
        import json

        return json.dumps(v)
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, np.bool_)):
        return v.item()
    return v


def write_disk_report(directory, disk: ControlDisk, *, model=None, activations=None, expression_names=None,
                      summary=None, extra=None, title: str = "facedisk: control disk", path_waypoints=None,
                      grid: int = 9, face_size=(96, 96), links=None) -> Path:
    """Write the control disk's report (HTML, PNG, JSON) to ``directory``.

    Parameters
    ----------
    directory : str or Path
        Output folder (created).
    disk : ControlDisk
    model : AppearanceModel, optional
        Needed for the face figures (5's thumbnails, 6, 7).
    activations : (N, n_expr) array_like, optional
        Known expression intensities of the samples (the sample actor): colours
        figure 3 and adds the purity and mixture tables.
    expression_names : sequence of str, optional
    summary : dict, optional
        The bundle's summary (``Bundle.summary()``), added to the JSON.
    extra : dict, optional
        More JSON-able figures (the key-expression claim, build timings).
    title : str, optional
    path_waypoints : (P, 2) array_like, optional
        The path of figure 7 (default: :func:`default_path`).
    grid : int, optional
        Grid size of figure 6.
    face_size : (h, w), optional
        Size of the synthesized faces.
    links : dict of str to str, optional
        ``{text: href}`` links shown under the title (the reports of earlier stages).

    Returns
    -------
    index : Path
        The report's ``index.html``.
    """
    from ._report import Report

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rep = Report(directory, title)
    for text, href in (links or {}).items():
        rep.add_link(text, href)
    labels, names, purity, mixtures = _known_expressions(disk, activations, expression_names)
    _add_space(rep, disk, labels=labels, names=names)
    if model is not None:
        _add_neutral(rep, disk, model)
    _add_hull(rep, disk)
    _add_tour(rep, disk, model, face_size=face_size,
              direction_names=[r["expression"] for r in purity] if purity else None)
    if model is not None:
        _add_faces(rep, disk, model, grid=grid, face_size=face_size, path_waypoints=path_waypoints)
    _add_continuity(rep, disk)
    res = disk.residuals()
    cont = disk.continuity()
    _add_disk_tables(rep, disk, res, cont, purity)
    if mixtures:
        _add_mixture_tables(rep, mixtures)
    if extra and "key_expression_claim" in extra:
        _add_key_expression_tables(rep, extra["key_expression_claim"])
    _table(rep, "notes", "Notes", [{"note": n} for n in disk.notes] or [{"note": "none"}])
    rep.add_json("report", _report_json(disk, res, cont, purity, mixtures, summary=summary, extra=extra))
    out = rep.write()
    return Path(out) if out is not None else directory / "index.html"


def _known_expressions(disk, activations, expression_names):
    """The sample actor's labels and the purity and mixture rows (all None without ``activations``).

    Returns
    -------
    labels : (N,) ndarray of int or None
        Each sample's dominant expression, -1 below 0.15 (neutral).
    names : list of str or None
    purity : list of dict or None
        :func:`direction_purity`.
    mixtures : list of dict or None
        :func:`mixture_betweenness`.
    """
    names = list(expression_names) if expression_names is not None else None
    if activations is None:
        return None, names, None, None
    act = np.asarray(activations, dtype=float)
    labels = np.where(act.max(1) > 0.15, act.argmax(1), -1)
    names = names or [str(i) for i in range(act.shape[1])]
    return labels, names, direction_purity(disk, act, names=names), mixture_betweenness(disk, act, names=names)


def _add_space(rep, disk, *, labels, names):
    """Figure 3, coloured by the known expressions when ``labels`` are given."""
    neutral_txt = (f"sample {disk.neutral_index}" if disk.neutral_index >= 0 else "a given vector")
    rep.add_figure("fig3_space", fig_space(disk, labels=labels, label_names=names),
                   f"Figure 3. Samples in the first three appearance dimensions; neutral ({neutral_txt}; "
                   f"{disk.notes[0] if disk.notes else ''}) marked by the star."
                   + (" Colours: dominant known expression (grey: neutral)." if labels is not None else
                      " Colour: distance from neutral."))


def _add_neutral(rep, disk, model):
    """The neutral face, rendered by ``model``."""
    rule = disk.notes[0] if disk.notes and disk.notes[0].startswith("neutral") else "neutral"
    rep.add_image("neutral", np.asarray(model.render(disk.neutral, size=(192, 192))),
                  f"The neutral face (the disk's centre): {rule}.")


def _add_hull(rep, disk):
    """Figure 4."""
    rep.add_figure("fig4_hull", fig_hull(disk),
                   f"Figure 4. Left: the {len(disk.hull_indices)} samples on the convex hull of the first {disk.k} "
                   f"dimensions. Right: the {disk.n_directions} dominant directions (mean-shift modes over the hull "
                   f"samples' directions, bandwidth {disk.bandwidth:.3f} rad), neutral -> extreme.")


def _add_tour(rep, disk, model, *, face_size, direction_names):
    """Figure 5, with a face at each extreme when ``model`` is given."""
    thumbs = disk.synthesize(model, disk.direction_xy, size=face_size) if model is not None else None
    rep.add_figure("fig5_tour", fig_tour(disk, thumbs, direction_names=direction_names),
                   f"Figure 5. Left: the optimal travelling-salesman tour over the directions' angles (cost "
                   f"{disk.tour_cost:.4f} rad, lower bound {disk.tour_lower_bound:.4f}, gap {disk.tour_gap:.2e}, "
                   f"{disk.tour_method}, proven optimal: {disk.tour_proven_optimal}). Right: the directions on the "
                   "disk in tour order" + (", each with the face synthesized at its extreme (radius 1)."
                                           if thumbs is not None else "."))


def _add_faces(rep, disk, model, *, grid, face_size, path_waypoints):
    """Figures 6 (faces over the disk) and 7 (frames along a path)."""
    rep.add_figure("fig6_grid", fig_grid(disk, model, n=grid, size=face_size),
                   "Figure 6. Faces synthesized over the disk: every grid point inside the unit disk through CM2 "
                   "and the appearance model. Centre: neutral; rim: full intensity.")
    wp = default_path(disk) if path_waypoints is None else np.asarray(path_waypoints, float)
    fig7, _ = fig_strip(disk, model, wp, size=(face_size[0] + 16, face_size[1] + 16))
    rep.add_figure("fig7_strip", fig7, "Figure 7. Frames along a path through the disk (left: the path).")


def _add_continuity(rep, disk):
    """The continuity figure: TPS against piecewise linear, and the smoothing's cross-validation."""
    rep.add_figure("continuity", fig_continuity(disk),
                   "Continuity: the rate of change of the appearance along circles of the disk for the TPS (CM2) "
                   "and a piecewise-linear mapping (linear in polar coordinates between neighbouring directions, "
                   "exact at the anchors); the piecewise-linear one jumps at every direction (a kink in the "
                   "expression's motion), the TPS varies smoothly. Right: the smoothing's cross-validation.")


def _add_disk_tables(rep, disk, res, cont, purity):
    """The tour, directions, residuals and continuity tables, and purity when known."""
    _table(rep, "tour", "Tour", [
        {"directions": disk.n_directions, "tour": " ".join(map(str, disk.tour)), "cost_rad": round(disk.tour_cost, 5),
         "lower_bound_rad": round(disk.tour_lower_bound, 5), "gap": f"{disk.tour_gap:.2e}",
         "method": disk.tour_method, "proven_optimal": disk.tour_proven_optimal}])
    _table(rep, "directions", "Directions", [
        {"direction": j, "angle_deg": round(float(np.degrees(disk.angles[j])), 1),
         "extreme_sample": int(disk.extreme_indices[j]), "extent": round(float(disk.extents[j]), 4),
         "support": int(disk.support[j]),
         **({"expression": purity[j]["expression"], "purity": round(purity[j]["purity"], 3)} if purity else {})}
        for j in range(disk.n_directions)])
    _table(rep, "residuals", "Mapping residuals (CM2 at its training points, over the mean extent)", [res])
    _table(rep, "continuity_table", "Continuity (largest step over the mean extent per unit length; kink: largest "
           "second difference over the median step)", [{"mapping": k, **{a: round(b, 4) for a, b in v.items()}}
                                                       for k, v in cont.items()])
    if purity:
        _table(rep, "purity", "Purity: dominant known expression among each direction's 30 nearest samples", purity)


def _add_mixture_tables(rep, mixtures):
    """The mixture summary and the per-pair mixture table."""
    ms = mixture_summary(mixtures)
    _table(rep, "mixture_summary", "Mixtures placed between their two components (sample-weighted); a circle "
           "makes each direction the neighbour of two others only, so pairs with other directions between them "
           "cannot all be between", [{"pairs": k, **v} for k, v in ms.items()])
    _table(rep, "mixtures", "Mixtures: share of two-expression samples placed between the two directions", mixtures)


def _add_key_expression_tables(rep, claim):
    """The key-expression claim (:func:`model._disk.key_expression_reconstruction`), and on images when measured."""
    kc = dict(claim)
    images = kc.pop("images", None)
    _table(rep, "key_expressions", "Key expressions (A-database): share of the database's modelled variance "
           "that the span of the key expressions misses (key), against the best linear model of the same rank "
           "(pca) and as many random samples (random)", [kc])
    if images and "full" in images:
        _table(rep, "key_expressions_images",
               f"The claim on images: appearance models trained on the {images['n_key']} key frames, on as many "
               f"random frames, and on all frames, projecting the same {images['n_eval']} frames (RMS shape "
               "error in pixels, RMS texture error in grey levels)",
               [{"model": k, **images[k]} for k in ("full", "key", "random") if k in images])


def _report_json(disk, res, cont, purity, mixtures, *, summary, extra) -> dict:
    """The ``report`` entry of report.json: the summary, every figure's numbers, then ``extra``."""
    return {"summary": summary, "residuals": res, "continuity": cont, "purity": purity, "mixtures": mixtures,
            "mixture_summary": mixture_summary(mixtures) if mixtures else None,
            "smoothing": {"chosen": disk.smoothing, "grid": list(map(float, disk.cv_smoothing)),
                          "cv_error": list(map(float, disk.cv_error))},
            "placed_fraction": disk.placed_fraction, "notes": disk.notes, **(extra or {})}

"""The avatar side in reports: contact sheets, the paper's figure 6 (both faces over the disk) and a page per avatar.

- :func:`contact_sheet`: a printable page of labelled images (the key sheet an artist works from, an
  avatar's A-database);
- :func:`fig_faces_over_disk`: figure 6, the disk in the middle and, at points around it, the actor's
  face and every avatar's, side by side;
- :func:`write_avatar_report`: an avatar's page (its A-database, CM1's smoothing, the reconstruction of
  every A-database sample through CM1 beside the actor's through CM2, the faces at the directions' rims).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._avatar import Avatar, side_by_side
from ._disk import ControlDisk

__all__ = ["contact_sheet", "fig_faces_over_disk", "write_avatar_report", "figure6_points"]

#: A4 portrait in inches (the contact sheet is printable).
_A4 = (8.27, 11.69)


def _rgb(img):
    img = np.asarray(img)
    return img[..., ::-1] if img.ndim == 3 else img


def contact_sheet(images, labels, *, title: str = "", columns: int = 5, dpi: int = 150):
    """A printable A4 page of images with a label under each.

    Parameters
    ----------
    images : sequence of (H, W, 3) uint8 ndarray
        BGR images (OpenCV's order), any sizes.
    labels : sequence of str
        One per image (``\\n`` for a second line).
    title : str, optional
    columns : int, optional
    dpi : int, optional
        Of the saved PNG (150: an A4 page of 1240 x 1754 pixels).

    Returns
    -------
    figure : matplotlib.figure.Figure
    """
    from ._report import new_figure

    n = len(images)
    if len(labels) != n:
        raise ValueError(f"labels: expected {n} (one per image), got {len(labels)}")
    rows = max(1, -(-n // columns))
    fig, axes = new_figure(rows, columns, figsize=_A4, dpi=dpi, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, img, label in zip(axes.ravel(), images, labels):
        ax.imshow(_rgb(img))
        ax.set_title(label, fontsize=7, pad=2)
    if title:
        fig.suptitle(title, fontsize=11)
    return fig


def figure6_points(*, radius: float = 0.85) -> np.ndarray:
    """The 8 points of figure 6: every 45 degrees from +x (counter-clockwise), at ``radius``, ``(8, 2)``."""
    t = np.radians(np.arange(0, 360, 45))
    return radius * np.column_stack([np.cos(t), np.sin(t)])


def fig_faces_over_disk(disk: ControlDisk, faces, *, radius: float = 0.85, size: int = 128):
    """Figure 6 of the paper: the disk in the middle, around it every face made at eight points of it.

    The point at angle ``t`` has its faces in the grid cell in that direction from the middle one (east,
    north-east, north...), so each picture sits where its point is.

    Parameters
    ----------
    disk : ControlDisk
    faces : sequence of Face
        The actor's and the avatars' (``bundle.faces("both")``), left to right in each cell.
    radius : float, optional
        Radius of the eight points.
    size : int, optional
        Side of each face (pixels).

    Returns
    -------
    figure : matplotlib.figure.Figure
    data : dict
        The points and the faces' names.
    """
    from ._report import new_figure

    pts = figure6_points(radius=radius)
    n = len(faces)
    fig, axes = new_figure(3, 3, figsize=(3 * 1.7 * max(n, 1), 3 * 2.0 + 0.4), dpi=110, squeeze=False)
    for ax in axes.ravel():
        ax.set_axis_off()
    for k, p in enumerate(pts):
        t = np.arctan2(p[1], p[0])
        ax = axes[1 - int(round(np.sin(t))), 1 + int(round(np.cos(t)))]
        ax.imshow(_rgb(side_by_side([f.synthesize(p, size=(size, size))[0] for f in faces])))
        ax.set_title(f"{k + 1}: ({p[0]:+.2f}, {p[1]:+.2f})", fontsize=9)
    _disk_diagram(axes[1, 1], disk, pts)
    fig.suptitle("Figure 6: one point of the disk drives " + (" and ".join(f.name for f in faces)) +
                 " (left to right)", fontsize=11)
    return fig, {"points": pts, "faces": [f.name for f in faces]}


def _disk_diagram(ax, disk: ControlDisk, pts) -> None:
    """The unit disk, its directions' rays and the numbered points."""
    theta = np.linspace(0, 2 * np.pi, 361)
    ax.plot(np.cos(theta), np.sin(theta), color="0.3", lw=1.2)
    for a in disk.angles:
        ax.plot([0, np.cos(a)], [0, np.sin(a)], color="0.7", lw=0.8)
    ax.plot(pts[:, 0], pts[:, 1], "o", color="tab:red", ms=6)
    for k, p in enumerate(pts):
        ax.annotate(str(k + 1), p, xytext=(4, 4), textcoords="offset points", fontsize=9, color="tab:red")
    ax.set_xlim(-1.15, 1.15)
    ax.set_ylim(-1.15, 1.15)
    ax.set_aspect("equal")


# --------------------------------------------------------------------------- an avatar's page
def reconstruction_rows(disk: ControlDisk, avatar: Avatar, entries=None) -> list[dict]:
    """Per A-database sample (in the key sheet's order): CM1's error at its disk point, beside CM2's for the
    actor's version there.

    Errors are relative: a parameter error over the mean distance of the samples from their neutral, a
    shape error (RMS over the points) over the RMS radius of the mean shape (:meth:`Avatar.reconstruction`).
    """
    from ._avatar import a_database_entries

    rec = avatar.reconstruction(disk)
    entries = entries or a_database_entries(disk)
    ids = {e["key"]: e for e in entries}
    X = disk.params[disk.key_indices]
    actor = np.linalg.norm(disk.disk(rec["xy"]) - X, axis=1) / max(
        float(np.linalg.norm(X - X[0], axis=1)[1:].mean()), 1e-12)
    return [{"id": avatar.ids[i], "kind": ids[i]["kind"], "x": round(float(rec["xy"][i, 0]), 3),
             "y": round(float(rec["xy"][i, 1]), 3), "cm1_param_error": round(float(rec["param_error"][i]), 4),
             "cm1_shape_error": round(float(rec["shape_error"][i]), 4),
             "cm2_param_error_actor": round(float(actor[i]), 4)} for i in (e["key"] for e in entries)]


def _fig_smoothing(disk: ControlDisk, avatar: Avatar):
    """CM2's cross-validation over the actor's samples, the A-database's over its placed key expressions."""
    from ._report import new_figure

    fig, ax = new_figure(figsize=(6.4, 3.6))
    data = {"chosen": avatar.smoothing}
    for name, grid, err in (("CM2 (the actor's placed samples)", disk.cv_smoothing, disk.cv_error),
                            (f"CM1 (the {avatar.name} A-database's placed key expressions)", avatar.cv_smoothing,
                             avatar.cv_error)):
        if len(grid):
            ax.semilogx(grid, np.asarray(err) / np.min(err), "o-", label=name)
            data[name] = {"grid": grid, "error": err}
    ax.axvline(avatar.smoothing, color="k", ls="--", lw=1, label=f"CM1's smoothing {avatar.smoothing:g}")
    ax.set_xlabel("TPS smoothing")
    ax.set_ylabel("held-out error / its minimum")
    ax.legend(fontsize=8)
    return fig, data


def _reconstruction_sheet(disk: ControlDisk, avatar: Avatar, order, size: int = 112):
    """Per sample (in ``order``): the artist's image (cropped round its landmarks), the avatar model's own
    reconstruction, CM1 at its disk point."""
    import cv2

    rec = avatar.reconstruction(disk)
    m = avatar.model
    tiles, labels = [], []
    for i in order:
        lo, hi = avatar.sample_landmarks[i].min(0), avatar.sample_landmarks[i].max(0)
        c, half = (lo + hi) / 2, 0.5 * float((hi - lo).max()) * 1.04
        im = avatar.sample_images[i]
        y0, x0 = (max(0, int(v - half)) for v in c[::-1])
        crop = im[y0: int(c[1] + half) + 1, x0: int(c[0] + half) + 1]
        drawn = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)
        own = m.render(m.params[i], size=(size, size))
        cm1 = avatar.synthesize(rec["xy"][i], size=(size, size))[0]
        tiles.append(side_by_side([drawn, own, cm1], gap=2))
        labels.append(f"{avatar.ids[i]}  shape err {rec['shape_error'][i]:.3f}")
    return contact_sheet(tiles, labels, columns=3,
                         title=f"{avatar.name}: drawn | its model | CM1 at the key's disk point")


def write_avatar_report(directory, bundle, name: str) -> Path:
    """Write the page of the avatar ``name`` of ``bundle`` into ``directory`` (``index.html``).

    The page: the avatar's figures, its A-database (contact sheet), CM1's smoothing, the reconstruction
    of every A-database sample through CM1 (with CM2's of the actor's for comparison), the faces at the
    directions' rims and figure 6 with the actor.

    Returns
    -------
    index : Path
    """
    from ._avatar import a_database_entries
    from ._report import Report
    from ._report_disk import _table

    avatar = bundle.face(name)
    disk = bundle.disk
    rep = Report(directory, f"facedisk: avatar {name!r}")
    entries = a_database_entries(disk, bundle.metadata)
    _table(rep, "summary", "The avatar", [{"figure": k, "value": v} for k, v in avatar.summary().items()])
    order = [e["key"] for e in entries]
    rep.add_figure("a_database", contact_sheet([avatar.sample_images[k] for k in order], [avatar.ids[k] for k in order],
                                               title=f"{name}: the A-database, in the key sheet's order"),
                   "The A-database: the artist's drawing of every key expression", dpi=100)
    fig, data = _fig_smoothing(disk, avatar)
    rep.add_figure("cm1_smoothing", fig, "CM1's smoothing: CM2's, chosen by its cross-validation over the "
                   "actor's samples; the A-database's own cross-validation (a dozen placed key expressions) for "
                   "comparison", data=data)
    rows = reconstruction_rows(disk, avatar, entries)
    _table(rep, "reconstruction", "Every A-database sample through CM1 at its key expression's disk point "
           "(relative errors; cm2_param_error_actor: the actor's sample through CM2 at the same point)", rows)
    rep.add_figure("reconstruction_faces", _reconstruction_sheet(disk, avatar, order), "The reconstruction, as faces",
                   dpi=100)
    if bundle.model is not None:
        faces = [bundle.face("actor"), avatar]
        rims = [side_by_side([f.synthesize(p, size=(128, 128))[0] for f in faces]) for p in disk.direction_xy]
        rep.add_figure("rims", contact_sheet(rims, [f"direction {j}" for j in range(len(rims))], columns=4,
                                             title="Each direction's rim: actor | " + name), "The directions' "
                       "extremes on both faces", dpi=100)
        fig, data = fig_faces_over_disk(disk, faces)
        rep.add_figure("figure6", fig, "Figure 6: both faces driven by one point of the disk", data=data)
    rep.add_json("avatar", avatar.summary())
    rep.add_json("reconstruction", rows)
    return rep.write()

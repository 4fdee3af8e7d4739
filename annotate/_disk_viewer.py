"""Open a model bundle's control disk in napari: the disk, the current point, the face beside it.

Layout (one canvas, side by side): the disk image (directions numbered as in the report, each
extreme's thumbnail outside the rim) at the origin, the synthesized faces to its right at the
same height: the actor's, then every avatar's (the bundle's avatars, driven by CM1: paper figure 6). The dock panel (:class:`annotate._disk_widget.DiskWidget`) shows the point's
``(x, y)``, radius, angle and nearest direction, and plays and exports paths.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _disk_logic as dl

__all__ = ["open_disk"]

DISK_SIZE = 640
THUMB = 64
FACE_SIZE = (256, 256)


def disk_layers(bundle, *, size: int = DISK_SIZE, thumb: int = THUMB):
    """``(geometry, image)``: the disk background of a bundle, with thumbnails when it has a model."""
    geometry = dl.DiskGeometry(size, margin=thumb + 40)
    disk = bundle.disk
    thumbs = None
    if bundle.model is not None:
        faces = bundle.synthesize(disk.direction_xy, size=(2 * thumb, 2 * thumb))
        thumbs = [f[..., ::-1] if f.ndim == 3 else f for f in faces]  # BGR -> RGB
    texts, sectors = dl.emotion_overlay(bundle)  # the emotion sectors under the rays, when labelled
    return geometry, dl.disk_image(disk.angles, geometry=geometry, thumbnails=thumbs, thumb=thumb, labels=texts,
                                   sectors=sectors)


def open_disk(bundle_path, *, viewer=None, show: bool = True):
    """Open a bundle's interactive control disk in napari.

    Parameters
    ----------
    bundle_path : str or Path
        A model bundle ``.h5`` (``facedisk build``) holding an appearance model.
    viewer : napari.Viewer, optional
        Add to this viewer instead of making one.
    show : bool
        Show the window (a new viewer only).

    Returns
    -------
    viewer : napari.Viewer
        With layers ``disk``, ``path``, ``waypoints``, ``point`` and ``face``.
    widget : DiskWidget
        The panel docked on the right (:class:`annotate._disk_widget.DiskWidget`).

    Raises
    ------
    OSError
        No such file.
    ValueError
        Not a bundle, or one without an appearance model (no window is opened).
    """
    import napari

    from . import _disk_widget as dw

    path = Path(bundle_path)
    bundle = _load_model_bundle(path)  # bad files fail here, before any window opens
    geometry, image = disk_layers(bundle)
    own = viewer is None
    if own:
        viewer = napari.Viewer(title=f"facedisk disk - {path.name}", show=show)
    try:
        _add_disk_layers(viewer, geometry, image, path)
        _add_face_layer(viewer, geometry, len(bundle.faces("both")))
        widget = dw.DiskWidget(viewer, bundle, geometry, face_size=FACE_SIZE)
    except BaseException:
        if own:
            viewer.close()
        raise
    _dock_and_bind(viewer, widget)
    return viewer, widget


def _load_model_bundle(path: Path):
    """The bundle at ``path``; ``OSError`` when there is no such file, ``ValueError`` when it has no model."""
    from facedisk.model import load_bundle

    if not path.is_file():
        raise OSError(f"{path}: no such bundle file")
    bundle = load_bundle(path)
    if bundle.model is None:
        raise ValueError(f"{path}: holds no appearance model, cannot synthesize faces")
    return bundle


def _add_disk_layers(viewer, geometry, image, path: Path) -> None:
    """The disk image and, over it, the path, the waypoints and the current point (at the centre)."""
    from . import _disk_widget as dw

    viewer.add_image(image, name=dw.DISK_LAYER, rgb=True, metadata={"facedisk_bundle": str(path)})
    viewer.add_shapes(name=dw.PATH_LAYER, ndim=2, edge_color="#ffcc66", face_color="transparent")
    viewer.add_points(np.zeros((0, 2)), name=dw.WAYPOINTS_LAYER, size=10, face_color="#ffcc66",
                      border_color="black", border_width=0.1)
    viewer.add_points(geometry.to_canvas(np.zeros(2))[None], name=dw.POINT_LAYER, size=18,
                      face_color="#ff4060", border_color="white", border_width=0.15)


def _add_face_layer(viewer, geometry, n: int) -> None:
    """The (blank) face layer right of the disk, as tall as it: ``n`` faces side by side (figure 6)."""
    from . import _disk_widget as dw

    scale = 2 * geometry.radius / FACE_SIZE[0]
    blank = np.zeros((FACE_SIZE[0], n * FACE_SIZE[1] + 4 * (n - 1), 3), np.uint8)
    viewer.add_image(blank, name=dw.FACE_LAYER, rgb=True, scale=(scale, scale),
                     translate=(geometry.margin, geometry.size))


def _dock_and_bind(viewer, widget) -> None:
    """Dock the panel and hand the viewer's drag and the ``w`` and ``p`` keys to it."""
    from . import _disk_widget as dw

    viewer.window.add_dock_widget(widget, name="control disk", area="right")
    for name in (dw.POINT_LAYER, dw.WAYPOINTS_LAYER, dw.PATH_LAYER):
        viewer.layers[name].mode = "pan_zoom"  # the viewer's drag callback moves the point
    viewer.layers.selection.active = viewer.layers[dw.DISK_LAYER]
    viewer.scene.camera.mouse_pan = False  # a drag moves the point (the wheel still zooms)
    viewer.mouse_drag_callbacks.append(widget.on_mouse_drag)
    viewer.bind_key("w", lambda v: widget.add_waypoint(), overwrite=True)
    viewer.bind_key("p", lambda v: widget.toggle_play(), overwrite=True)
    viewer.reset_view()


def open_disk_in_viewer(bundle: "pathlib.Path", viewer: "napari.viewer.Viewer") -> None:  # noqa: F821
    """napari plugin entry (``Plugins > facedisk > control disk``): add a bundle's disk control
    to the running viewer (the form is generated by magicgui from this signature)."""
    open_disk(bundle, viewer=viewer)

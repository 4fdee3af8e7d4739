"""The disk control's logic without a viewer: coordinates, rim clamping, paths, the face cache,
the disk image."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from facedisk.annotate import _disk_logic as dl


def test_planted_coordinates_round_trip():
    g = dl.DiskGeometry(400, margin=50)
    assert g.radius == 150 and g.centre == 199.5
    # planted: the centre, the rim's four compass points (y up: +y is a smaller row)
    xy = np.array([[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1], [0.3, -0.4]])
    rc = g.to_canvas(xy)
    assert_allclose(rc[0], [199.5, 199.5])
    assert_allclose(rc[1], [199.5, 349.5])
    assert_allclose(rc[2], [49.5, 199.5])
    assert_allclose(rc[3], [199.5, 49.5])
    assert_allclose(rc[4], [349.5, 199.5])
    assert_allclose(g.from_canvas(rc), xy, atol=1e-12)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.7, 0.7, (100, 2))
    assert_allclose(g.from_canvas(g.to_canvas(pts)), pts, atol=1e-12)
    assert g.to_canvas([0.5, 0.5]).shape == (2,)


def test_click_outside_is_clamped_onto_the_rim():
    g = dl.DiskGeometry(400, margin=50)
    rc = g.to_canvas(np.array([[3.0, 4.0], [-0.2, 0.1]]))
    xy = g.from_canvas(rc, clamp=True)
    assert_allclose(xy[0], [0.6, 0.8])  # radially onto the rim
    assert_allclose(xy[1], [-0.2, 0.1])  # inside: unchanged
    assert_allclose(dl.clamp_to_disk([0.0, -2.0]), [0.0, -1.0])
    assert_allclose(np.linalg.norm(dl.clamp_to_disk(np.random.default_rng(1).normal(0, 5, (50, 2))), axis=1)
                    <= 1 + 1e-12, True)
    with pytest.raises(ValueError, match="xy"):
        dl.clamp_to_disk([np.nan, 0])
    with pytest.raises(ValueError, match="margin"):
        dl.DiskGeometry(100, margin=60)


def test_polar_and_nearest_direction():
    r, phi = dl.polar([0.0, -0.5])
    assert_allclose([r, phi], [0.5, 1.5 * np.pi])
    angles = np.radians([0, 90, 200, 350])
    assert dl.nearest_direction(angles, [1, -0.05]) == 0
    assert dl.nearest_direction(angles, [0.5, -0.3]) == 3  # -31 deg: nearer 350 than 0 across the cut
    assert dl.nearest_direction(angles, [-1, -0.2]) == 2


def test_path_resampled_at_constant_speed():
    wp = [[0, 0], [0.5, 0], [0.5, 0.5], [0.5, 0.5], [-0.3, 0.5]]  # a repeated waypoint too
    xy = dl.resample_path(wp, step=0.02)
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    total = 0.5 + 0.5 + 0.8
    assert len(xy) == round(total / 0.02) + 1
    assert_allclose(steps, total / (len(xy) - 1), rtol=0, atol=1e-9)
    assert_allclose(xy[0], [0, 0])
    assert_allclose(xy[-1], [-0.3, 0.5])
    # the corners are on the path, the path stays on the segments
    assert np.min(np.linalg.norm(xy - [0.5, 0.0], axis=1)) < 1e-9
    # waypoints outside come onto the rim; closed paths come back
    out = dl.resample_path([[0, 0], [2, 0]], step=0.1)
    assert_allclose(out[-1], [1, 0])
    loop = dl.resample_path([[0, 0], [0.5, 0], [0, 0.5]], step=0.05, closed=True)
    assert_allclose(loop[-1], [0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="waypoints"):
        dl.resample_path([[0, 0]])
    with pytest.raises(ValueError, match="step"):
        dl.resample_path([[0, 0], [1, 0]], step=0)


def test_face_cache_hits_and_lru():
    rendered = []

    def render(xy):
        rendered.append(tuple(xy))
        return np.full((4, 4, 3), int(100 * (xy[0] + 1)), np.uint8)

    c = dl.FaceCache(render, maxsize=3, decimals=2)
    a = c.get([0.101, 0.2])
    b = c.get([0.1004, 0.1996])  # rounds to the same key: a hit, the same image
    assert b is a and c.hits == 1 and c.misses == 1
    assert rendered == [(0.1, 0.2)]  # rendered at the rounded point
    c.get([0.5, 0.5])
    c.get([-0.5, 0.5])
    c.get([0.1, 0.2])  # refresh: now the most recent
    c.get([0.0, -0.0])  # evicts (0.5, 0.5), the least recently used
    assert len(c) == 3 and [0.1, 0.2] in c and [0.5, 0.5] not in c and [-0.5, 0.5] in c
    assert c.key([0.0, -0.001]) == (0.0, 0.0) and str(c.key([0.0, -0.001])[1]) == "0.0"
    assert c.key([3.0, 4.0]) == (0.6, 0.8)  # outside points share the rim's faces
    c.clear()
    assert len(c) == 0


def test_disk_image_rays_numbers_and_thumbnails():
    g = dl.DiskGeometry(320, margin=60)
    angles = np.radians([0, 100, 220])
    plain = dl.disk_image(angles, geometry=g, thumb=32)
    assert plain.shape == (320, 320, 3) and plain.dtype == np.uint8
    # along each ray (half way out) the ray colour, between the rays the disk colour
    for a in angles:
        r, c = np.round(g.to_canvas([0.5 * np.cos(a), 0.5 * np.sin(a)])).astype(int)
        assert plain[r, c, 2] > 150  # the ray is light blue
    r, c = np.round(g.to_canvas([0.6 * np.cos(np.radians(50)), 0.6 * np.sin(np.radians(50))])).astype(int)
    assert plain[r, c, 2] < 90
    # the rim is drawn, the corner is the background
    assert plain[int(round(g.centre)), int(round(g.centre + g.radius))].mean() > 120
    assert plain[0, 0].mean() < 40
    thumbs = [np.full((50, 40, 3), v, np.uint8) for v in (250, 10, 128)]
    img = dl.disk_image(angles, geometry=g, thumbnails=thumbs, thumb=32)
    for (r, c), t in zip(dl.thumbnail_centres(g, angles, thumb=32), thumbs):
        assert_allclose(img[int(round(r)), int(round(c))], t[0, 0], atol=1)
    with pytest.raises(ValueError, match="thumbnails"):
        dl.disk_image(angles, geometry=g, thumbnails=thumbs[:2])
    with pytest.raises(ValueError, match="labels"):
        dl.disk_image(angles, geometry=g, labels=["a"])


def test_disk_logic_imports_no_qt():
    import subprocess
    import sys

    code = ("import sys, annotate._disk_logic; "
            "print([m for m in ('qtpy', 'PyQt6', 'PyQt5', 'PySide6', 'napari') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"

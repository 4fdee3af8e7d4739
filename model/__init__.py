"""facedisk.model: the mathematics of the product, on plain arrays.

Active Appearance Model (shape, texture and combined PCA, piecewise-affine
warps), AAM fitting, exact convex-hull extreme points, spherical mean-shift,
an exactly solved travelling-salesman ordering, and the control disk with its
thin-plate-spline mappings. No video, no Qt.

Public names load lazily, so ``import model`` is cheap (no torch, no h5py).
"""

from __future__ import annotations

import importlib

# name -> private module that defines it
_EXPORTS = {
    "generalized_procrustes": "._procrustes",
    "similarity_align": "._procrustes",
    "ReferenceFrame": "._warp",
    "warp_to_reference": "._warp",
    "warp_from_reference": "._warp",
    "ShapeModel": "._aam",
    "TextureModel": "._aam",
    "AppearanceModel": "._aam",
    "ProcrustesResult": "._procrustes",
    "Report": "._report",
    "write_aam_report": "._report_aam",
    "AAMFitter": "._fit",
    "FitResult": "._fit",
    "extreme_points": "._hull",
    "HullInfo": "._hull",
    "spherical_mean_shift": "._meanshift",
    "MeanShiftResult": "._meanshift",
    "solve_tsp": "._tsp",
    "TSPResult": "._tsp",
    "angle_matrix": "._tsp",
    "embed_tour": "._tsp",
    "ControlDisk": "._disk",
    "AvatarMapping": "._disk",
    "Bundle": "._bundle",
    "save_bundle": "._bundle",
    "load_bundle": "._bundle",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'model' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

"""facedisk.model: the mathematics of the product, on plain arrays.

Active Appearance Model (shape, texture and combined PCA, piecewise-affine
warps), AAM fitting, exact convex-hull extreme points, spherical mean-shift,
an exactly solved travelling-salesman ordering, and the control disk with its
thin-plate-spline mappings. No video, no Qt.

Public names load lazily, so ``import model`` is cheap (no torch, no h5py).
"""

import lazy_loader as _lazy

# private module -> the public names it defines (loaded on first use, as scikit-image does)
_SUBMODULE_ATTRS = {
    "_procrustes": [
        "generalized_procrustes",
        "similarity_align",
        "ProcrustesResult",
    ],
    "_warp": [
        "ReferenceFrame",
        "warp_to_reference",
        "warp_from_reference",
    ],
    "_aam": [
        "ShapeModel",
        "TextureModel",
        "AppearanceModel",
    ],
    "_report": [
        "Report",
    ],
    "_report_aam": [
        "write_aam_report",
    ],
    "_fit": [
        "AAMFitter",
        "FitResult",
    ],
    "_hull": [
        "extreme_points",
        "HullInfo",
    ],
    "_meanshift": [
        "spherical_mean_shift",
        "MeanShiftResult",
    ],
    "_tsp": [
        "solve_tsp",
        "TSPResult",
        "angle_matrix",
        "embed_tour",
    ],
    "_disk": [
        "ControlDisk",
        "AvatarMapping",
    ],
    "_bundle": [
        "Bundle",
        "save_bundle",
        "load_bundle",
    ],
}

__getattr__, __dir__, __all__ = _lazy.attach(__name__, submod_attrs=_SUBMODULE_ATTRS)

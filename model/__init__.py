"""facedisk.model: the mathematics of the product, on plain arrays.

Active Appearance Model (shape, texture and combined PCA, piecewise-affine
warps), AAM fitting, exact convex-hull extreme points, spherical mean-shift,
an exactly solved travelling-salesman ordering, the control disk with its
thin-plate-spline mappings, the build of a model bundle from images and
landmarks, the bundle, and the quality reports of them. No video, no Qt.

Public names load lazily, so ``import facedisk.model`` is cheap (no torch, no h5py).
"""

import lazy_loader as _lazy

# The public names and the private module defining each are listed once, in __init__.pyi
# (scikit-image's mechanism): they load on first use, and IDEs see them.
__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

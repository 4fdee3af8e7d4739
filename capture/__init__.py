"""facedisk.capture: frames in, sessions kept.

Video-file, image-folder and V4L2 sources; recording; the crash-safe HDF5
session store; landmark file formats, schemes and import into a session; the
training samples (usable frames of sessions, their landmarks and images) a
build learns from; the synthetic sample actor. Depends on :mod:`facedisk.model`,
never on napari or Qt.

Public names load lazily, so ``import facedisk.capture`` is cheap.
"""

import lazy_loader as _lazy

# The public names and the private module defining each are listed once, in __init__.pyi
# (scikit-image's mechanism): they load on first use, and IDEs see them.
__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

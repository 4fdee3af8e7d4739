"""facedisk.annotate: landmarks on every frame, and the napari windows.

Frames to annotate first (suggestion), the person-specific tracker over a
session and its quality report, the edit rules of the workstation; and the
napari windows over them: the annotation workstation and the interactive
control disk. Depends on :mod:`facedisk.capture` and :mod:`facedisk.model`.

napari and Qt are imported only by the functions that open a window
(:func:`open_session`, the dock widgets); the rest is Qt-free.

Public names load lazily, so ``import facedisk.annotate`` is cheap.
"""

import lazy_loader as _lazy

# The public names and the private module defining each are listed once, in __init__.pyi
# (scikit-image's mechanism): they load on first use, and IDEs see them.
__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

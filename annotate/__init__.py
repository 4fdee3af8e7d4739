"""facedisk.annotate: the napari annotation workstation and the ``facedisk`` CLI.

napari and Qt are imported only by the functions that open a window
(:func:`open_session`, the dock widget); the rest is Qt-free.

Public names load lazily, so ``import annotate`` is cheap.
"""

import lazy_loader as _lazy

# private module -> the public names it defines (loaded on first use, as scikit-image does)
_SUBMODULE_ATTRS = {
    "_viewer": [
        "open_session",
        "VideoFrames",
        "session_layer_data",
    ],
    "_logic": [
        "EditController",
        "ConfirmationRequired",
        "landmarks_to_points",
        "points_to_landmarks",
        "navigation_mask",
        "next_frame",
    ],
    "_reader": [
        "get_reader",
        "is_session_file",
    ],
}

__getattr__, __dir__, __all__ = _lazy.attach(__name__, submod_attrs=_SUBMODULE_ATTRS)

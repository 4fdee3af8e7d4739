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

# private module -> the public names it defines (loaded on first use, as scikit-image does)
_SUBMODULE_ATTRS = {
    "_suggest": [
        "suggest_frames",
    ],
    "_track": [
        "track_session",
        "track_frames",
        "Tracker",
        "TrackResult",
    ],
    "_report_track": [
        "write_track_report",
    ],
    "_viewer": [
        "open_session",
        "VideoFrames",
        "session_layer_data",
    ],
    "_edit": [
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

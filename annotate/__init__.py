"""facedisk.annotate: the napari annotation workstation and the ``facedisk`` CLI.

napari and Qt are imported only by the functions that open a window
(:func:`open_session`, the dock widget); the rest is Qt-free.

Public names load lazily, so ``import annotate`` is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "open_session": "._viewer",
    "VideoFrames": "._viewer",
    "session_layer_data": "._viewer",
    "EditController": "._logic",
    "ConfirmationRequired": "._logic",
    "landmarks_to_points": "._logic",
    "points_to_landmarks": "._logic",
    "navigation_mask": "._logic",
    "next_frame": "._logic",
    "get_reader": "._reader",
    "is_session_file": "._reader",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'annotate' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

"""facedisk.capture: frames in, sessions kept.

Video-file, image-folder and V4L2 sources; the crash-safe HDF5 session store;
landmark file formats and schemes; the tracker over a session; the synthetic
sample actor. Depends on :mod:`model`, never on napari or Qt.

Public names load lazily, so ``import capture`` is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "open_source": "._sources",
    "FrameSource": "._sources",
    "VideoFileSource": "._sources",
    "ImageFolderSource": "._sources",
    "V4L2Source": "._sources",
    "list_devices": "._sources",
    "count_dropped": "._sources",
    "estimate_period": "._sources",
    "record_session": "._record",
    "record_device": "._record",
    "Session": "._session",
    "Status": "._session",
    "read_pts": "._landmark_io",
    "write_pts": "._landmark_io",
    "read_ljson": "._landmark_io",
    "write_ljson": "._landmark_io",
    "read_asf": "._landmark_io",
    "write_asf": "._landmark_io",
    "read_csv": "._landmark_io",
    "write_csv": "._landmark_io",
    "LandmarkScheme": "._schemes",
    "get_scheme": "._schemes",
    "available_schemes": "._schemes",
    "read_landmarks": "._landmark_io",
    "write_landmarks": "._landmark_io",
    "track_session": "._track",
    "track_frames": "._track",
    "Tracker": "._track",
    "TrackResult": "._track",
    "suggest_frames": "._suggest",
    "ExpressionRig": "._sample_actor",
    "SampleActor": "._sample_actor",
    "sample_performance": "._sample_actor",
    "render_sample_actor": "._sample_actor",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    try:
        module = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'capture' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

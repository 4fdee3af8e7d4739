"""facedisk.capture: frames in, sessions kept.

Video-file, image-folder and V4L2 sources; recording; the crash-safe HDF5
session store; landmark file formats, schemes and import into a session; the
synthetic sample actor. Depends on :mod:`facedisk.model`, never on napari or Qt.

Public names load lazily, so ``import facedisk.capture`` is cheap.
"""

import lazy_loader as _lazy

# private module -> the public names it defines (loaded on first use, as scikit-image does)
_SUBMODULE_ATTRS = {
    "_sources": [
        "open_source",
        "FrameSource",
        "VideoFileSource",
        "ImageFolderSource",
        "V4L2Source",
        "list_devices",
        "count_dropped",
        "estimate_period",
    ],
    "_record": [
        "record_session",
        "record_device",
    ],
    "_session": [
        "Session",
        "Status",
    ],
    "_landmark_io": [
        "read_pts",
        "write_pts",
        "read_ljson",
        "write_ljson",
        "read_asf",
        "write_asf",
        "read_csv",
        "write_csv",
        "read_landmarks",
        "write_landmarks",
    ],
    "_landmark_import": [
        "read_landmark_files",
        "import_landmarks",
        "manual_clashes",
    ],
    "_schemes": [
        "LandmarkScheme",
        "get_scheme",
        "available_schemes",
    ],
    "_sample_actor": [
        "ExpressionRig",
        "SampleActor",
        "sample_performance",
        "render_sample_actor",
    ],
}

__getattr__, __dir__, __all__ = _lazy.attach(__name__, submod_attrs=_SUBMODULE_ATTRS)

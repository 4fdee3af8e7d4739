"""Public names of facedisk.annotate (read by lazy_loader.attach_stub, and by IDEs and type checkers)."""

from ._suggest import suggest_frames
from ._track import (
    track_session,
    track_frames,
    Tracker,
    TrackResult,
)
from ._report_track import write_track_report
from ._layers import (
    VideoFrames,
    session_layer_data,
    landmarks_to_points,
    points_to_landmarks,
)
from ._viewer import (
    open_session,
    open_workstation,
)
from ._disk_viewer import open_disk
from ._edit import (
    EditController,
    ConfirmationRequired,
    navigation_mask,
    next_frame,
)
from ._reader import (
    get_reader,
    is_session_file,
)

__all__ = [
    "suggest_frames",
    "track_session",
    "track_frames",
    "Tracker",
    "TrackResult",
    "write_track_report",
    "VideoFrames",
    "session_layer_data",
    "landmarks_to_points",
    "points_to_landmarks",
    "open_session",
    "open_workstation",
    "open_disk",
    "EditController",
    "ConfirmationRequired",
    "navigation_mask",
    "next_frame",
    "get_reader",
    "is_session_file",
]

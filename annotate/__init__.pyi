"""Public names of facedisk.annotate (read by lazy_loader.attach_stub, and by IDEs and type checkers)."""

from ._suggest import (
    suggest_frames,
    frame_features,
)
from ._review import (
    review_frames,
    review_session,
)
from ._annotation_check import (
    AnnotationCheck,
    check_annotations,
    check_iteration,
)
from ._track import (
    track_session,
    track_frames,
    Tracker,
    TrackResult,
    process_pool,
)
from ._dask import ClusterMap, open_cluster, track_sessions
from ._report_track import TRACK_REPORT_MAX_THUMBNAILS, write_track_report
from ._detect import (
    FaceBox,
    detect_faces,
)
from ._prelabel import (
    Proposal,
    PrelabelResult,
    propose,
    fit_scheme,
    prelabel_session,
    accept_proposals,
    available_landmarkers,
)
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
from ._db_viewer import open_database
from ._db_logic import DatabaseReview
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
    "frame_features",
    "review_frames",
    "review_session",
    "AnnotationCheck",
    "check_annotations",
    "check_iteration",
    "track_session",
    "track_frames",
    "Tracker",
    "TrackResult",
    "process_pool",
    "ClusterMap",
    "open_cluster",
    "track_sessions",
    "write_track_report",
    "TRACK_REPORT_MAX_THUMBNAILS",
    "FaceBox",
    "detect_faces",
    "Proposal",
    "PrelabelResult",
    "propose",
    "fit_scheme",
    "prelabel_session",
    "accept_proposals",
    "available_landmarkers",
    "VideoFrames",
    "session_layer_data",
    "landmarks_to_points",
    "points_to_landmarks",
    "open_session",
    "open_workstation",
    "open_disk",
    "open_database",
    "DatabaseReview",
    "EditController",
    "ConfirmationRequired",
    "navigation_mask",
    "next_frame",
    "get_reader",
    "is_session_file",
]

"""Public names of facedisk.capture (read by lazy_loader.attach_stub, and by IDEs and type checkers)."""

from ._sources import (
    open_source,
    FrameSource,
    VideoFileSource,
    ImageFolderSource,
    V4L2Source,
    list_devices,
    count_dropped,
    estimate_period,
)
from ._record import (
    record_session,
    record_device,
)
from ._session import (
    Session,
    SessionExistsError,
    Status,
    check_replaceable,
    remove_stale_temp,
    temp_path,
)
from ._samples import (
    TrainingSamples,
    Truth,
    USABLE_STATUSES,
)
from ._landmark_io import (
    read_pts,
    write_pts,
    read_ljson,
    write_ljson,
    read_asf,
    write_asf,
    read_csv,
    write_csv,
    read_landmarks,
    write_landmarks,
)
from ._landmark_import import (
    read_landmark_files,
    read_landmark_array,
    import_landmarks,
    manual_clashes,
    face_problems,
)
from ._schemes import (
    LandmarkScheme,
    get_scheme,
    available_schemes,
)
from ._database import (
    Database,
    DatabaseChanged,
    is_database,
    parse_frames,
)
from ._report_database import write_database_report
from ._sample_occluded import (
    render_occluded_sample,
    plant_faults,
)
from ._sample_actor import (
    ExpressionRig,
    SampleActor,
    sample_performance,
    render_sample_actor,
)
from ._sample_avatar import (
    AvatarRig,
    SampleAvatar,
    write_a_database,
)

__all__ = [
    "open_source",
    "FrameSource",
    "VideoFileSource",
    "ImageFolderSource",
    "V4L2Source",
    "list_devices",
    "count_dropped",
    "estimate_period",
    "record_session",
    "record_device",
    "Session",
    "SessionExistsError",
    "check_replaceable",
    "Status",
    "remove_stale_temp",
    "temp_path",
    "TrainingSamples",
    "Truth",
    "USABLE_STATUSES",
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
    "read_landmark_files",
    "read_landmark_array",
    "import_landmarks",
    "manual_clashes",
    "face_problems",
    "LandmarkScheme",
    "get_scheme",
    "available_schemes",
    "Database",
    "DatabaseChanged",
    "is_database",
    "parse_frames",
    "write_database_report",
    "render_occluded_sample",
    "plant_faults",
    "ExpressionRig",
    "SampleActor",
    "sample_performance",
    "render_sample_actor",
    "AvatarRig",
    "SampleAvatar",
    "write_a_database",
]

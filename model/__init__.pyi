"""Public names of facedisk.model (read by lazy_loader.attach_stub, and by IDEs and type checkers)."""

from ._procrustes import (
    generalized_procrustes,
    similarity_align,
    apply_similarity,
    ProcrustesResult,
)
from ._warp import (
    ReferenceFrame,
    warp_to_reference,
    warp_from_reference,
)
from ._aam import (
    ShapeModel,
    TextureModel,
    AppearanceModel,
)
from ._report import (
    Report,
    new_figure,
    to_jsonable,
)
from ._report_aam import write_aam_report
from ._fit import (
    AAMFitter,
    FitResult,
    FitterOptions,
)
from ._hull import (
    extreme_points,
    HullInfo,
)
from ._meanshift import (
    spherical_mean_shift,
    MeanShiftResult,
)
from ._tsp import (
    solve_tsp,
    TSPResult,
    angle_matrix,
    embed_tour,
)
from ._disk import (
    ControlDisk,
    AvatarMapping,
)
from ._bundle import (
    Bundle,
    save_bundle,
    load_bundle,
    prepare_bundle_path,
)
from ._build import (
    BuildOptions,
    build_bundle,
    write_build_report,
    MIN_SAMPLES,
)

__all__ = [
    "generalized_procrustes",
    "similarity_align",
    "apply_similarity",
    "ProcrustesResult",
    "ReferenceFrame",
    "warp_to_reference",
    "warp_from_reference",
    "ShapeModel",
    "TextureModel",
    "AppearanceModel",
    "Report",
    "new_figure",
    "to_jsonable",
    "write_aam_report",
    "AAMFitter",
    "FitResult",
    "FitterOptions",
    "extreme_points",
    "HullInfo",
    "spherical_mean_shift",
    "MeanShiftResult",
    "solve_tsp",
    "TSPResult",
    "angle_matrix",
    "embed_tour",
    "ControlDisk",
    "AvatarMapping",
    "Bundle",
    "save_bundle",
    "load_bundle",
    "prepare_bundle_path",
    "BuildOptions",
    "build_bundle",
    "write_build_report",
    "MIN_SAMPLES",
]

"""Public names of facedisk.cli (read by lazy_loader.attach_stub, and by IDEs and type checkers)."""

from ._main import (
    main,
    build_parser,
)

__all__ = [
    "main",
    "build_parser",
]

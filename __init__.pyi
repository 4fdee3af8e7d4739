"""The rooms of facedisk and its version (read by lazy_loader.attach_stub, and by IDEs)."""

from . import annotate, capture, cli, model
from ._version import __version__

__all__ = ["__version__", "annotate", "capture", "cli", "model"]

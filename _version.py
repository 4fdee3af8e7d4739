"""The installed distribution's version (package metadata, one home)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facedisk")
except PackageNotFoundError:  # pragma: no cover - imported from a tree that was never installed
    __version__ = "0+unknown"

"""facedisk.annotate: the napari annotation workstation and the ``facedisk`` CLI.

napari and Qt are imported only by the functions that open a window.
"""

__all__: list[str] = []

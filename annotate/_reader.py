"""npe2 reader: a facedisk session ``.h5`` opens as the video, its edges and its landmarks.

Returns None (napari then tries other readers) for anything that is not a session, e.g. an
HDF5 file written by another program.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["get_reader", "is_session_file"]

_SUFFIXES = (".h5", ".hdf5")


def is_session_file(path) -> bool:
    """Whether ``path`` is a facedisk session that :class:`capture.Session` can open."""
    p = Path(path)
    if p.suffix.lower() not in _SUFFIXES or not p.is_file():
        return False
    try:
        import h5py

        if not h5py.is_hdf5(p):
            return False
        from facedisk.capture import Session

        s = Session.open(p, "r")
    except Exception:  # noqa: BLE001 - any failure means "not ours": napari tries another reader
        return False
    close = getattr(s, "close", None)
    if close is not None:
        close()
    return True


def get_reader(path):
    """npe2 ``reader`` hook: a reader function for a session file, else None.

    Parameters
    ----------
    path : str or list of str
        One path (a list of exactly one path is accepted too).
    """
    if isinstance(path, (list, tuple)):
        if len(path) != 1:
            return None
        path = path[0]
    if not isinstance(path, (str, Path)) or not is_session_file(path):
        return None
    return read_session


def read_session(path):
    """Layer-data tuples of a session file (see :func:`annotate._layers.session_layer_data`)."""
    from ._layers import session_layer_data

    if isinstance(path, (list, tuple)):
        path = path[0]
    return session_layer_data(path)

"""facedisk.cli: the ``facedisk`` command line, over the three packages.

One module per group of commands, each exposing ``register(subparsers)``; the
heavy imports (torch, h5py, napari, Qt) happen inside the handlers, so
``facedisk --help`` stays fast and Qt-free. The command line sits above
:mod:`facedisk.annotate`, :mod:`facedisk.capture` and :mod:`facedisk.model`,
and nothing imports it.
"""

import lazy_loader as _lazy

# The public names and the private module defining each are listed once, in __init__.pyi
# (scikit-image's mechanism): they load on first use, and IDEs see them.
__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

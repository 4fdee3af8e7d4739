"""facedisk: from video of an actor's face to a 2-D control disk for facial expressions.

The distribution installs one package, ``facedisk``, with four rooms:

- :mod:`facedisk.model`: the mathematics on arrays (appearance model, fitting, hull,
  mean shift, TSP, control disk, bundle, their reports); no video, no Qt;
- :mod:`facedisk.capture`: frames in, sessions kept (sources, recording, the session
  store, landmark files and schemes, the sample actor);
- :mod:`facedisk.annotate`: landmarks on every frame (frames to annotate first, the
  tracker, its report) and the napari windows;
- :mod:`facedisk.cli`: the ``facedisk`` command line over the three.

Dependencies point one way: ``model <- capture <- annotate <- cli``. Subpackages load
lazily, so ``import facedisk`` costs nothing.
"""

import lazy_loader as _lazy

# The rooms and the version, listed in __init__.pyi; each loads on first use.
__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

"""The Dask options the commands share: ``--workers N`` (a local cluster) or ``--scheduler tcp://HOST:PORT``.

A command adds them with :func:`add_cluster_options` and gets its ``map_chunks`` callable
(:class:`facedisk.annotate.ClusterMap`, or None for this process) from :func:`cluster_map`.
"""

from __future__ import annotations

import contextlib

from ._args import positive_int

#: ``--workers``' default: the work in this process, no cluster.
SERIAL_WORKERS = 1


def add_cluster_options(p, *, what: str) -> None:
    """Add ``--workers`` and ``--scheduler`` to parser ``p``; ``what`` names the work (``"measure the frames"``)."""
    p.add_argument("--workers", type=positive_int, default=SERIAL_WORKERS,
                   help=f"{what} on a local Dask cluster of this many processes (default %(default)s: in this "
                        f"process)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help=f"{what} on a running Dask cluster (its workers open the videos by path)")


@contextlib.contextmanager
def cluster_map(args):
    """A context manager yielding the ``map_chunks`` of ``--scheduler`` or ``--workers`` > 1, or None.

    The cluster starts (or is connected to) at the first map, so that a bad input refused before
    the work, or nothing to do (a refresh with no session changed), starts none; it is closed
    at the end of the block.
    """
    if args.scheduler is None and args.workers == SERIAL_WORKERS:
        yield None
        return
    with contextlib.ExitStack() as stack:
        opened = []

        def map_chunks(fn, items):
            if not opened:
                from facedisk.annotate import open_cluster

                opened.append(stack.enter_context(open_cluster(args.scheduler, workers=args.workers)))
            return opened[0](fn, items)

        yield map_chunks

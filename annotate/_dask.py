"""Dask (``dask.distributed``) as the engine for many sessions and long videos.

- :func:`open_cluster`: a client of an existing cluster (``scheduler="tcp://HOST:PORT"``) or of a
  local one (``workers`` single-threaded processes), as a context manager yielding a
  :class:`ClusterMap`;
- :class:`ClusterMap`: ``cluster_map(fn, items)`` over the workers, ``(item, fn(item))`` back as
  the tasks finish, a bounded number in flight. It is the plain ``map_chunks`` protocol of
  :func:`facedisk.model.build_bundle` (the build's texture sampling) and of anything mapping a
  function over chunks of frames (the database's gates);
- :func:`track_sessions`: the tracker on a cluster. This process opens every session for writing
  (one writer per session file, as :func:`track_session` does) and checks them all before any work;
  the workers train each session's tracker and track its gaps between annotated frames, opening
  the videos by path; the results come back here and each session is written in one batch (its
  journal, crash-safe) when its last gap is in. The scheduler re-runs the tasks of a worker lost
  mid-job on the others; a session whose work cannot finish is left as it was.

The workers must see the session files and videos at the paths given (a shared file system).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections import OrderedDict
from pathlib import Path

__all__ = ["ClusterMap", "open_cluster", "track_sessions", "INSTALL_HINT"]

#: How to get ``dask.distributed`` when it is missing (named by the commands that need it).
INSTALL_HINT = "pip install distributed (a dependency of facedisk: reinstall facedisk)"
#: Seconds to wait for an existing scheduler to answer.
CONNECT_TIMEOUT_S = 10
#: Open frame sources kept per worker process (one per session it tracks).
_MAX_SOURCES = 4
#: The local cluster's workers: glibc's own trimming (Dask's MALLOC_TRIM_THRESHOLD_ turns off its dynamic
#: mmap threshold: every large temporary array is then mapped and unmapped) and no statistical profiler.
_LOCAL_CONFIG = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                 "distributed.worker.profile.enabled": False}


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ValueError(f"Dask work needs dask.distributed, which is not installed: {INSTALL_HINT}") from None
    return distributed


# --------------------------------------------------------------------------- the cluster
class ClusterMap:
    """``fn`` over ``items`` on the workers of a Dask client, as a plain callable.

    Parameters
    ----------
    client : distributed.Client
    in_flight : int, optional
        Tasks submitted and not yet collected (default: two per worker), so that results wait
        on the workers only briefly and the memory they hold stays bounded.
    """

    def __init__(self, client, *, in_flight: int | None = None):
        self.client = client
        self.in_flight = in_flight

    @property
    def n_workers(self) -> int:
        """Workers the scheduler knows now (at least 1)."""
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    @property
    def address(self) -> str:
        return str(self.client.scheduler.address)

    def __call__(self, fn, items):
        """Yield ``(item, fn(item))`` for every item, in the order the tasks finish.

        ``fn`` (any picklable callable) is sent to the cluster once. A task that raises raises
        here; the tasks still queued are cancelled.
        """
        dist = _distributed()
        items = list(items)
        limit = self.in_flight or 2 * self.n_workers
        fn_future = self.client.scatter(fn, hash=False)
        pending: dict = {}
        queue = iter(items)
        done = dist.as_completed(loop=self.client.loop)

        def top_up():
            for item in queue:
                f = self.client.submit(_apply, fn_future, item, pure=False)
                pending[f] = item
                done.add(f)
                if len(pending) >= limit:
                    return

        try:
            top_up()
            for f in done:
                item = pending.pop(f)
                yield item, f.result()
                top_up()
        finally:
            if pending:
                self.client.cancel(list(pending))
            self.client.cancel([fn_future])


def _apply(fn, item):
    return fn(item)


@contextlib.contextmanager
def open_cluster(scheduler=None, *, workers: int = 1):
    """A :class:`ClusterMap` over an existing Dask cluster or a local one made for the block.

    Parameters
    ----------
    scheduler : str or distributed.Client, optional
        ``"tcp://HOST:PORT"`` of a running scheduler (``dask scheduler``; its workers from
        ``dask worker tcp://HOST:PORT``), or a connected client (left open). Default: a local
        cluster of ``workers`` processes of one thread each, closed after the block.
    workers : int
        Processes of the local cluster.

    Yields
    ------
    cluster_map : ClusterMap
    """
    dist = _distributed()
    if scheduler is not None and not isinstance(scheduler, str):
        yield ClusterMap(scheduler)
        return
    from ._checks import check_count

    check_count("workers", workers, 1)
    with contextlib.ExitStack() as stack:
        if scheduler:
            client = _connect(dist, scheduler)
        else:
            import dask

            stack.enter_context(dask.config.set(_LOCAL_CONFIG))
            cluster = stack.enter_context(dist.LocalCluster(
                n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=":0",  # any free port
                silence_logs=logging.CRITICAL))  # a task's error is reported here, in one line
            client = dist.Client(cluster, set_as_default=False)
        stack.callback(client.close)
        yield ClusterMap(client)


def _connect(dist, address: str):
    if "://" not in address or not address.rsplit(":", 1)[-1].isdigit():
        raise ValueError(f"scheduler: expected an address such as tcp://HOST:PORT, got {address!r}")
    try:
        return dist.Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise OSError(f"{address}: no Dask scheduler answered ({exc})") from None


# --------------------------------------------------------------------------- worker side
_SOURCES: OrderedDict = OrderedDict()  # (session path, mtime) -> _Frames of its video, in each worker process


def _session_frames(path: str):
    """The video of the session at ``path`` (opened once per worker process, a few kept)."""
    from facedisk.capture import Session

    from ._track import _Frames

    key = (path, os.stat(path).st_mtime_ns)  # a session rewritten since is opened again
    frames = _SOURCES.pop(key, None)
    if frames is None:
        with Session.open(path, mode="r") as s:
            frames = _Frames(s.source())
    _SOURCES[key] = frames
    while len(_SOURCES) > _MAX_SOURCES:
        _SOURCES.popitem(last=False)[1].frames.close()
    return frames


def _train_task(path: str, anchors: dict, fitter_options):
    from ._track import _train_on_anchors

    return _train_on_anchors(_session_frames(path), anchors, fitter_options)


def _unit_task(tracker, path: str, anchors: dict, unit):
    from ._track import _run_unit

    return _run_unit(tracker, _session_frames(path), anchors, unit)


# --------------------------------------------------------------------------- client side
class _Job:
    """One session's tracking on the cluster: its anchors, futures and outputs (client side)."""

    def __init__(self, session, *, from_proposals=False, grow_rounds=None):
        from ._track import GROW_ROUNDS, _Outputs, _session_anchors, _units

        self.session = session
        self.path = str(session.path)
        self.anchors, self.protected = _session_anchors(session, from_proposals=from_proposals)
        self.units = sorted(_units(session.n_frames, self.anchors), key=lambda u: -(u[2] - u[1]))
        self.outputs = _Outputs(session.n_frames, self.anchors)
        self.remaining = len(self.units)
        self.futures: list = []
        self.grow_rounds = GROW_ROUNDS if grow_rounds is None else int(grow_rounds)
        self.t0 = self.t_trained = time.perf_counter()

    @property
    def n_to_track(self) -> int:
        return self.session.n_frames - len(self.anchors)

    def submit(self, client, fitter_options) -> None:
        """The training task, then the units (longest first), which wait for it."""
        self.t0 = time.perf_counter()
        tracker = client.submit(_train_task, self.path, self.anchors, fitter_options, pure=False)
        tracker.add_done_callback(lambda _f: setattr(self, "t_trained", time.perf_counter()))
        self.futures = [tracker] + [client.submit(_unit_task, tracker, self.path, self.anchors, u, pure=False)
                                    for u in self.units]

    def finish(self, *, n_workers, address, **save):
        """The :class:`TrackResult`, written into the session: the cluster's pass, then coverage growth
        where it lost runs, as :func:`track_frames` does (here, in this process: only those gaps)."""
        from ._track import _Frames, _grow, _pass_info, _save_tracking

        tracker = self.futures[0].result()
        now = time.perf_counter()
        info = _pass_info(tracker, self.units, on_anchors=True, workers=n_workers, engine="dask", scheduler=address)
        result = self.outputs.result(tracker, seconds=now - self.t_trained, train_seconds=self.t_trained - self.t0,
                                     info=info)
        src = _Frames(self.session.source())
        try:
            result = _grow(result, src, self.anchors, self.units, tracker, rounds=self.grow_rounds, workers=1,
                           open_frames=None)
        finally:
            src.frames.close()
        _save_tracking(self.session, result, self.anchors, self.protected, workers=n_workers, **save)
        return result


def track_sessions(sessions, *, scheduler=None, workers: int = 1, n_review: int = 20, fitter_options=None,
                   progress=None, progress_callback=None, source: str = "tracker:aam",
                   from_proposals: bool = False, grow_rounds=None) -> dict:
    """Track sessions on a Dask cluster; each is written here as soon as its last gap is tracked.

    Parameters
    ----------
    sessions : sequence of str or Path
        Session files (each opened for writing here, for the whole job: one writer per file).
    scheduler : str or distributed.Client, optional
        ``"tcp://HOST:PORT"`` of a running cluster, or a client (see :func:`open_cluster`);
        default: a local cluster of ``workers`` processes.
    workers : int
        Processes of the local cluster (not used with ``scheduler``).
    n_review, fitter_options, source, from_proposals
        As :func:`track_session`.
    grow_rounds : int, optional
        As :func:`track_session` (default: its default), in this process after the cluster's pass.
    progress : bool or None
        tqdm bar over the frames of all the sessions (None: only on a terminal).
    progress_callback : callable, optional
        ``progress_callback(frames_done, frames_total)``, as :func:`track_frames`.

    Returns
    -------
    results : dict {Path: TrackResult or Exception}
        Each session's result, or the error that stopped its work (that session is unchanged).

    Raises
    ------
    ValueError, OSError
        Before any work: a session that cannot be opened for writing or has fewer than 3
        annotated frames, or a scheduler that does not answer.
    """
    from facedisk.capture import Session

    from ._track import _Progress

    paths = list(dict.fromkeys(Path(p) for p in sessions))
    if not paths:
        raise ValueError("sessions: expected at least one session file, got none")
    with contextlib.ExitStack() as stack:
        jobs = [_Job(stack.enter_context(Session.open(p, mode="r+")), from_proposals=from_proposals,
                     grow_rounds=grow_rounds) for p in paths]
        cluster = stack.enter_context(open_cluster(scheduler, workers=workers))
        prog = _Progress(sum(j.n_to_track for j in jobs), progress, progress_callback)
        stack.callback(prog.close)
        out = _collect(cluster, jobs, prog, fitter_options=fitter_options, n_review=n_review, source=source)
        prog.finish()
    return {Path(j.path): out[j.path] for j in jobs}


def _collect(cluster: ClusterMap, jobs, prog, **save) -> dict:
    """Submit every job, store the units as they come back, write each session when complete."""
    dist = _distributed()
    for job in jobs:
        job.submit(cluster.client, save["fitter_options"])
    owner = {f: job for job in jobs for f in job.futures[1:]}
    results = {}
    n_workers, address = cluster.n_workers, cluster.address
    for job in jobs:
        if not job.units:
            results[job.path] = _finish(job, n_workers, address, save)
    for f in dist.as_completed(list(owner), loop=cluster.client.loop):
        job = owner[f]
        if job.path in results:  # failed earlier: its other tasks were cancelled
            continue
        try:
            out = f.result()
        except Exception as exc:  # noqa: BLE001 - a task's error (or a lost worker) fails its session only
            results[job.path] = exc
            cluster.client.cancel(job.futures)
            continue
        prog.update(job.outputs.add(out))
        job.remaining -= 1
        if job.remaining == 0:
            results[job.path] = _finish(job, n_workers, address, save)
    return results


def _finish(job: _Job, n_workers, address, save):
    try:
        return job.finish(n_workers=n_workers, address=address, **save)
    except Exception as exc:  # noqa: BLE001 - e.g. the training task's error
        return exc


"""Recording a live source into a video file beside a new session.

The video is FFV1 in ``.mkv`` (lossless) when OpenCV can write it, else MJPG in
``.avi``. Per-frame timestamps (buffer clock, else monotonic), the monotonic
clock, the asked and granted settings and the dropped-frame count (from the
gaps between timestamps, see :func:`count_dropped`) go into the session.
Ctrl-C (SIGINT) and SIGTERM stop the recording cleanly: the frames already
captured are flushed to the video and the session is written.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from pathlib import Path

import numpy as np

from ._checks import check_rate

__all__ = ["record_session", "record_device", "open_writer"]

_CODECS = {"ffv1": ("FFV1", ".mkv"), "mjpg": ("MJPG", ".avi")}


def open_writer(base, size, fps, *, codec="auto", overwrite=False):
    """Open a ``cv2.VideoWriter`` beside ``base`` (its suffix replaced).

    Parameters
    ----------
    base : str or Path
        The session path; the video is ``base`` with ``.mkv`` or ``.avi``.
    size : (int, int)
        ``(width, height)``.
    fps : float
    codec : {"auto", "ffv1", "mjpg"}
        ``"auto"``: FFV1 .mkv, else MJPG .avi.
    overwrite : bool, optional
        Replace an existing video file (by default that is an error: a recording is
        never written over another file).

    Returns
    -------
    writer : cv2.VideoWriter
    path : Path
    codec : str
        The codec used (``"ffv1"`` or ``"mjpg"``).
    """
    import cv2

    if codec not in ("auto", "ffv1", "mjpg"):
        raise ValueError(f"codec: expected 'auto', 'ffv1' or 'mjpg', got {codec!r}")
    w, h = (int(v) for v in size)
    if w <= 0 or h <= 0:
        raise ValueError(f"size: expected a positive (width, height), got {size}")
    fps = check_rate(fps)
    tried = []
    for name in (("ffv1", "mjpg") if codec == "auto" else (codec,)):
        fourcc, suffix = _CODECS[name]
        path = Path(base).with_suffix(suffix)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path}: a file of that name exists beside the session "
                                  "(use --force to replace it)")
        writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc),
                                 fps, (w, h))
        if writer.isOpened():
            return writer, path, name
        writer.release()
        with contextlib.suppress(OSError):
            path.unlink()
        tried.append(f"{fourcc} {suffix}")
    raise OSError(f"{base}: cannot open a video writer ({', '.join(tried)}) for {w}x{h} @ {fps:g}")


class _Stopper:
    """SIGTERM and a first SIGINT set a flag (main thread only), read after each frame.

    No exception is raised into the loop or its clean-up, so a stop can never leave a lock held
    or the writer half-released; a second SIGINT (the previous handler, back in place) interrupts
    a source whose read has stalled.
    """

    _SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self):
        self.stopped = False
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = {sig: signal.signal(sig, self._handle) for sig in self._SIGNALS}
        return self

    def _handle(self, signum, frame):
        self.stopped = True
        if signum == signal.SIGINT:
            signal.signal(signal.SIGINT, self._old[signal.SIGINT])

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def record_session(source, out, *, codec="auto", max_frames=None, duration=None,
                   scheme="ibug68", overwrite=False, progress=None, stop=None) -> dict:
    """Record ``source`` into a video beside ``out`` and make the session ``out``.

    Parameters
    ----------
    source : object
        A live source: :class:`V4L2Source` or anything with ``read_next() ->
        (timestamp_s, monotonic_s, image) | None``, ``fps``, ``size`` and
        optionally ``asked`` / ``granted`` dicts and ``name``.
    out : str or Path
        The session file (``.h5``) to write; the video goes beside it.
    codec : {"auto", "ffv1", "mjpg"}
    max_frames : int, optional
        Stop after this many frames.
    duration : float, optional
        Stop after this many seconds (monotonic clock).
    scheme : str, optional
        Landmark scheme of the new session.
    overwrite : bool, optional
        Replace an existing session and video.
    progress : bool or None, optional
        tqdm counter (``None``: only on a terminal).
    stop : callable, optional
        Polled after each frame; recording stops when it returns true.

    Returns
    -------
    dict
        ``session``, ``video``, ``codec``, ``n_frames``, ``dropped``, ``period``,
        ``stopped_by`` (``"end"``, ``"frames"``, ``"duration"``, ``"signal"``, ``"stop"``).
    """
    from ._session import Session

    out = _checked_out(out, overwrite=overwrite, max_frames=max_frames)
    fps = float(getattr(source, "fps", 0) or 0) or 30.0
    writer, video, used = open_writer(out, source.size, fps, codec=codec, overwrite=overwrite)
    ts, mono, stopped_by = _record_frames(source, writer, max_frames=max_frames,
                                          duration=duration, progress=progress, stop=stop)
    if not ts:
        with contextlib.suppress(OSError):
            video.unlink()
        raise OSError(f"{_name(source)}: no frames captured")
    t = np.asarray(ts)
    rec = _recording_metadata(source, t, fps, codec=used, video=video, stopped_by=stopped_by)
    session = Session.create(out, video=video, scheme=scheme, fps=1.0 / rec["period_s"],
                             timestamps=t - t[0], monotonic=np.asarray(mono),
                             metadata={"recording": rec}, overwrite=overwrite)
    session.close()
    return {"session": out, "video": video, "codec": used, "n_frames": len(t),
            "dropped": rec["dropped"], "period": rec["period_s"], "stopped_by": stopped_by}


def _name(source) -> str:
    return getattr(source, "name", "source")


def _checked_out(out, *, overwrite, max_frames) -> Path:
    """The session path ``out``, refused before anything is written when it cannot be used."""
    from ._session import check_replaceable

    out = Path(out)
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise ValueError(f"out: expected a session file name ending in .h5, got {out}")
    check_replaceable(out, overwrite=overwrite)  # a bundle or a database is never recorded over
    if max_frames is not None and int(max_frames) <= 0:
        raise ValueError(f"max_frames: expected a positive count, got {max_frames}")
    return out


def _record_frames(source, writer, *, max_frames, duration, progress, stop):
    """Write frames of ``source`` until it ends or a stop; ``(timestamps, monotonic, stopped_by)``.

    SIGTERM and Ctrl-C end the loop like any other stop; the writer is released (the video
    flushed) however the loop ends.
    """
    from tqdm import tqdm

    ts, mono = [], []
    stopped_by = "end"
    t_start = time.monotonic()
    bar = tqdm(desc=f"recording {getattr(source, 'name', '')}", unit="frame",
               disable=None if progress is None else not progress)
    try:
        with _Stopper() as stopper:
            try:
                while True:
                    r = source.read_next()
                    if r is None:
                        break
                    t, m, img = r
                    _check_frame(source, img, len(ts))
                    writer.write(img)
                    ts.append(float(t))
                    mono.append(float(m))
                    bar.update(1)
                    reason = _stop_reason(stopper, len(ts), t_start, max_frames=max_frames,
                                          duration=duration, stop=stop)
                    if reason is not None:
                        stopped_by = reason
                        break
            except KeyboardInterrupt:
                stopped_by = "signal"
    finally:
        bar.close()
        writer.release()
    return ts, mono, stopped_by


def _check_frame(source, img, k) -> None:
    """Refuse frame ``k`` when its size is not the source's."""
    if img.shape[:2] != (source.size[1], source.size[0]):
        raise OSError(f"{_name(source)}: frame {k} is {img.shape[1]}x{img.shape[0]}, expected "
                      f"{source.size[0]}x{source.size[1]}")


def _stop_reason(stopper, n_frames, t_start, *, max_frames, duration, stop):
    """Why the recording stops after this frame (``"signal"``, ``"frames"``, ...), else None."""
    if stopper.stopped:
        return "signal"
    if max_frames is not None and n_frames >= max_frames:
        return "frames"
    if duration is not None and time.monotonic() - t_start >= duration:
        return "duration"
    if stop is not None and stop():
        return "stop"
    return None


def _recording_period(t, fps):
    """``(period, note)``: the granted period, or the measured one (with a note) when they disagree."""
    from ._sources import estimate_period

    claimed = 1.0 / fps
    if len(t) >= 3:
        est = estimate_period(t)
        if not 0.67 < est / claimed < 1.5:
            return est, (f"granted rate {fps:g} fps disagrees with the timestamps "
                         f"({1 / est:.3g} fps): drops counted against the measured period")
    return claimed, ""


def _recording_metadata(source, t, fps, *, codec, video, stopped_by) -> dict:
    """The session's ``recording`` metadata: source, settings, period and the dropped frames."""
    from ._sources import count_dropped

    period, note = _recording_period(t, fps)
    dropped, drops = count_dropped(t, period)
    return {
        "source": str(getattr(source, "name", "")),
        "asked": dict(getattr(source, "asked", {}) or {}),
        "granted": dict(getattr(source, "granted", {}) or {}),
        "codec": codec,
        "video_file": video.name,
        "n_frames": len(t),
        "t0": float(t[0]),
        "period_s": period,
        "dropped": dropped,
        "drops_after_frames": np.flatnonzero(drops).tolist(),
        "drops_count": drops[drops > 0].tolist(),
        "stopped_by": stopped_by,
        "note": note,
    }


def record_device(device, out, *, size=None, fps=None, fourcc=None, codec="auto",
                  max_frames=None, duration=None, scheme="ibug68", overwrite=False,
                  progress=None) -> dict:
    """Record a V4L2 device into a new session (see :func:`record_session`)."""
    from ._sources import V4L2Source

    out = _checked_out(out, overwrite=overwrite, max_frames=max_frames)  # before the device is opened
    if isinstance(device, str) and device.isdigit():
        device = int(device)
    with V4L2Source(device, fourcc=fourcc, size=size, fps=fps) as src:
        return record_session(src, out, codec=codec, max_frames=max_frames, duration=duration,
                              scheme=scheme, overwrite=overwrite, progress=progress)

"""Frame sources: video files, image folders and V4L2 devices.

Every source iterates as ``(index, timestamp_s, image)`` with ``image`` a
``(H, W, 3)`` uint8 BGR array, knows its length, rate and size, and offers
frame-exact random access with :meth:`FrameSource.read`.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np

from ._checks import check_rate

__all__ = [
    "FrameSource",
    "VideoFileSource",
    "ImageFolderSource",
    "V4L2Source",
    "open_source",
    "list_devices",
    "count_dropped",
    "estimate_period",
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "trailing_number",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".mkv", ".webm", ".mov", ".m4v", ".mpg", ".mpeg", ".ogv")

_TRAILING = re.compile(r"(\d+)\D*$")


def trailing_number(name: str | os.PathLike) -> int | None:
    """The last run of digits in a file name's stem, or None.

    ``frame_00012.pts`` -> 12, ``franck_00999.jpg`` -> 999, ``img3b.png`` -> 3.
    """
    stem = Path(name).stem
    m = _TRAILING.search(stem)
    return int(m.group(1)) if m else None


def _cv2():
    import cv2

    return cv2


class FrameSource:
    """Base class of the frame sources.

    Iterating yields ``(index, timestamp_s, image)``: the 0-based frame index,
    its time in seconds (from the container, the file order or the capture
    clock) and a ``(H, W, 3)`` uint8 BGR image.
    """

    #: A human-readable name of what is read (a path or a device).
    name: str = ""

    def __len__(self) -> int:
        raise NotImplementedError

    @property
    def fps(self) -> float:
        """Frames per second (nominal)."""
        raise NotImplementedError

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` of the frames in pixels."""
        raise NotImplementedError

    @property
    def timestamps(self) -> np.ndarray:
        """``(n_frames,)`` float64 time of each frame in seconds."""
        return np.arange(len(self), dtype=np.float64) / self.fps

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` as a ``(H, W, 3)`` uint8 BGR image (frame-exact)."""
        raise NotImplementedError

    def __iter__(self):
        ts = self.timestamps
        for k in range(len(self)):
            yield k, float(ts[k]), self.read(k)

    def close(self) -> None:
        """Release the underlying file or device."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    def _check_index(self, index) -> int:
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool):
            raise TypeError(f"index: expected an int, got {type(index).__name__}")
        n = len(self)
        k = int(index)
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError(f"index: expected 0 <= index < {n} for {self.name}, got {index}")
        return k


# --------------------------------------------------------------------------- video files


def _check_video_file(path: Path) -> None:
    """Raise unless ``path`` is a file with something in it."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such video file")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a video file (use ImageFolderSource)")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: the file is empty (0 bytes), not a video")


def _frame_rate(fps: float, timestamps, n: int) -> float:
    """The rate of ``n`` frames: the container's ``fps``, unless the frames' own ``timestamps`` (increasing) give
    one more than 5 % away; 25 when neither gives one."""
    est = None
    if timestamps is not None and n > 2:
        d = np.diff(timestamps)
        if np.all(d > 0):
            est = 1.0 / float(np.median(d))
    if est is not None and (not fps > 0 or abs(est - fps) > 0.05 * est):
        return est  # the container's rate disagrees with the frames' own times
    if not fps > 0 or not np.isfinite(fps):
        return 25.0
    return fps


class VideoFileSource(FrameSource):
    """A video file read through OpenCV's FFMPEG backend.

    Parameters
    ----------
    path : str or Path
        The video file (mp4, avi, mkv, webm, mov, ...).
    n_frames : int, optional
        The frame count when already known (e.g. cached in a session); without it
        the frames are counted by decoding the whole file once, because container
        metadata is often wrong (webm, variable rate, truncated files).
    timestamps : (n_frames,) array_like, optional
        The per-frame presentation times in seconds, when known (with ``n_frames``).
    progress : bool or None, optional
        tqdm progress bar while counting (``None``: only on a terminal).
    allow_truncated : bool, optional
        Accept a file that decodes to far fewer frames than its container
        announces (by default that is reported as a truncated file).

    Notes
    -----
    :meth:`read` is frame-exact: it seeks, then checks the presentation time of
    the decoded frame against the one seen while counting, and falls back to
    decoding forward from an earlier position (ultimately from the start) until
    the right frame arrives, so that ``read(k)`` returns exactly the pixels of
    decoding the file sequentially up to ``k``.
    """

    #: Frames decoded forward instead of seeking when the target is this close ahead.
    FORWARD_WINDOW = 48
    #: After a seek, this many frames before the target are decoded fully and cached,
    #: so that stepping backwards frame by frame costs one seek per this many frames.
    CACHE_BEHIND = 32
    #: Bytes of decoded frames kept (least recently used dropped first).
    cache_bytes = 64 * 1024 * 1024

    def __init__(self, path, *, n_frames=None, timestamps=None, progress=None,
                 allow_truncated=False):
        cv2 = _cv2()
        self.path = Path(path)
        self.name = str(self.path)
        _check_video_file(self.path)
        self._cap = None
        self._cap = cap = self._open()
        self._fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._meta_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._pos = 0  # index of the next frame a plain read() returns
        self._cache = {}  # frame -> image, in least-recently-used order
        self._cached = 0
        try:
            n = self._init_count(n_frames, timestamps, progress, allow_truncated)
        except BaseException:
            self.close()
            raise
        self._n = n
        self._fps = _frame_rate(self._fps, self._timestamps, n)
        if w <= 0 or h <= 0:
            img = self.read(0)
            h, w = img.shape[:2]
        self._size = (w, h)

    def _open(self):
        """The file opened by OpenCV's FFMPEG backend."""
        cv2 = _cv2()
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            cap.release()
            raise ValueError(
                f"{self.path}: cannot be opened as a video (not a video file, an unsupported "
                "format, or a truncated/corrupt container)"
            )
        return cap

    def _init_count(self, n_frames, timestamps, progress, allow_truncated) -> int:
        if n_frames is None:
            ts = self._count(progress)
            n = len(ts)
            if n == 0:
                raise ValueError(f"{self.path}: the video has no decodable frames")
            # mp4/mov index every sample: a shortfall there means a cut file, once the edit
            # list is applied as players apply it (a phone's file shows fewer frames than it
            # holds); other containers estimate the count from the duration, so allow slack.
            exact = self.path.suffix.lower() in (".mp4", ".mov", ".m4v", ".3gp")
            if exact:
                from ._mp4 import presented_frame_count

                presented = presented_frame_count(self.path)
                if presented is not None:
                    self._meta_count = presented
            slack = max(2, 0.01 * self._meta_count) if exact else 0.1 * self._meta_count + 2
            if not allow_truncated and self._meta_count > 0 and n < self._meta_count - slack:
                raise ValueError(
                    f"{self.path}: truncated or damaged video: the container announces "
                    f"{self._meta_count} frames but only {n} decode"
                )
            self._timestamps = ts
            self._reopen()
        else:
            n = int(n_frames)
            if n <= 0:
                raise ValueError(f"n_frames: expected a positive frame count, got {n_frames}")
            if timestamps is None:
                ts = None
            else:
                ts = np.asarray(timestamps, dtype=np.float64)
                if ts.shape != (n,):
                    raise ValueError(
                        f"timestamps: expected shape ({n},), got {ts.shape}")
            self._timestamps = ts
        return n

    # -- helpers
    def _reopen(self):
        cv2 = _cv2()
        if self._cap is not None:
            self._cap.release()
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise OSError(f"{self.path}: cannot be reopened")
        self._pos = 0

    def _pts(self) -> float:
        """Presentation time (s) of the frame last grabbed."""
        return float(self._cap.get(_cv2().CAP_PROP_POS_MSEC)) / 1000.0

    def _count(self, progress) -> np.ndarray:
        from tqdm import tqdm

        ts = []
        total = self._meta_count if self._meta_count > 0 else None
        with tqdm(total=total, desc=f"counting frames of {self.path.name}", unit="frame",
                  disable=None if progress is None else not progress, leave=False) as bar:
            while self._cap.grab():
                ts.append(self._pts())
                bar.update(1)
        return np.asarray(ts, dtype=np.float64)

    # -- public
    def __len__(self) -> int:
        return self._n

    @property
    def fps(self) -> float:
        return self._fps

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    @property
    def timestamps(self) -> np.ndarray:
        """``(n_frames,)`` float64 presentation times in seconds, from decoding."""
        if self._timestamps is None:
            return np.arange(self._n, dtype=np.float64) / self._fps
        return self._timestamps

    @property
    def metadata_frame_count(self) -> int:
        """The frame count the container announces (often wrong; 0 when absent); for mp4/mov, the
        frames its edit list presents (as players count them), not the samples it holds."""
        return self._meta_count

    def _grab_to(self, k: int, *, keep_from=None) -> None:
        """Decode forward from ``self._pos`` until the next frame is ``k``; the frames
        from ``keep_from`` on are decoded fully and cached."""
        while self._pos < k:
            if keep_from is not None and self._pos >= keep_from and self.cache_bytes > 0:
                j = self._pos
                self._remember(j, self._read_next())
                continue
            if not self._cap.grab():
                raise OSError(f"{self.path}: decoding stopped at frame {self._pos} "
                              f"(of {self._n}); the file may have changed")
            self._pos += 1

    def _remember(self, k: int, img: np.ndarray) -> None:
        if self.cache_bytes <= 0 or img.nbytes > self.cache_bytes:
            return
        old = self._cache.pop(k, None)
        if old is not None:
            self._cached -= old.nbytes
        self._cache[k] = img
        self._cached += img.nbytes
        while self._cached > self.cache_bytes:
            drop = self._cache.pop(next(iter(self._cache)))
            self._cached -= drop.nbytes

    def _read_next(self) -> np.ndarray:
        ok, img = self._cap.read()
        if not ok or img is None:
            raise OSError(f"{self.path}: cannot decode frame {self._pos} (of {self._n})")
        self._pos += 1
        return _as_bgr(img)

    def _seek(self, k: int, *, lead: int = 0) -> bool:
        """Seek so that the next frame read is ``k``; verify by presentation time.

        Seeks to frame ``k - 1 - lead`` (then further back when the container lands
        late or somewhere unknown), grabs it, finds which frame it really is from
        its presentation time, and decodes forward to ``k``. Returns False when
        nothing could be verified (the caller then decodes from the start).
        """
        cv2 = _cv2()
        ts = self._timestamps
        if k == 0:
            self._reopen()
            return True
        if ts is None or not np.all(np.diff(ts) > 0):
            return False  # nothing to verify against
        tol = 0.25 * float(np.min(np.diff(ts))) if len(ts) > 1 else 1e-3
        for back in (0, self.FORWARD_WINDOW, 8 * self.FORWARD_WINDOW):
            target = k - 1 - lead - back
            if target < 0:
                self._reopen()
                return True
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, target)
            if not self._cap.grab():
                continue
            got = self._pts()
            j = int(np.searchsorted(ts, got - tol))
            if j >= len(ts) or abs(ts[j] - got) > tol or j > k - 1:
                continue  # landed on an unknown time, or after k - 1
            self._pos = j + 1
            if k - self._pos > 16 * self.FORWARD_WINDOW:
                continue  # landed far too early: try the next back-off (or the start)
            return True
        return False

    def read(self, index: int) -> np.ndarray:
        k = self._check_index(index)
        hit = self._cache.pop(k, None)
        if hit is not None:
            self._cache[k] = hit  # most recently used
            return hit.copy()
        keep_from = None
        if not (self._pos <= k <= self._pos + self.FORWARD_WINDOW):
            if not self._seek(k, lead=self.CACHE_BEHIND if self.cache_bytes > 0 else 0):
                self._reopen()
            keep_from = k - self.CACHE_BEHIND
        self._grab_to(k, keep_from=keep_from)
        img = self._read_next()
        self._remember(k, img.copy())
        return img

    def __iter__(self):
        ts = self.timestamps
        self._reopen()
        for k in range(self._n):
            img = self._read_next()
            yield k, float(ts[k]), img

    def close(self) -> None:
        if getattr(self, "_cap", None) is not None:
            self._cap.release()
            self._cap = None


def _as_bgr(img: np.ndarray) -> np.ndarray:
    cv2 = _cv2()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.dtype != np.uint8:
        raise ValueError(f"expected 8-bit images, got {img.dtype}")
    return np.ascontiguousarray(img)


# --------------------------------------------------------------------------- image folders


def numbered_files(folder, suffixes, *, what: str = "") -> dict[int, Path]:
    """Files of ``folder`` whose suffix is in ``suffixes``, keyed by the trailing number of their names.

    Parameters
    ----------
    folder : str or Path
    suffixes : sequence of str
        Lower-case suffixes with the dot (``(".pts",)``).
    what : str, optional
        What the files are, for the error messages (default: the suffixes).

    Raises
    ------
    FileNotFoundError
        When ``folder`` is not a folder.
    ValueError
        When it holds no such file, a name has no trailing number, or two names share a number.
    """
    folder = Path(folder)
    what = what or " / ".join(suffixes) + " files"
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)
    if not files:
        raise ValueError(f"{folder}: no {what} in the folder")
    out: dict[int, Path] = {}
    for p in files:
        n = trailing_number(p.name)
        if n is None:
            raise ValueError(f"{p}: the file name has no trailing frame number")
        if n >= 2**63:
            raise ValueError(f"{p}: the file name's frame number is too large ({len(str(n))} digits)")
        if n in out:
            raise ValueError(f"{p}: frame number {n} also used by {out[n].name}")
        out[n] = p
    return out


def list_image_files(folder) -> list[Path]:
    """Image files of ``folder`` ordered by the trailing number of their names.

    Raises
    ------
    ValueError
        When the folder holds no images, a name has no trailing number, or two
        names share a number.
    """
    numbered = numbered_files(folder, IMAGE_EXTENSIONS, what=f"image files ({', '.join(IMAGE_EXTENSIONS)})")
    return [numbered[n] for n in sorted(numbered)]


class ImageFolderSource(FrameSource):
    """The images of a folder, one frame each, ordered by trailing number.

    Parameters
    ----------
    path : str or Path
        The folder.
    fps : float, optional
        The nominal rate (timestamps are ``index / fps``); default 25.

    Attributes
    ----------
    files : list of Path
        The image files in frame order.
    numbers : (n_frames,) int64 array
        The trailing number of each file name (frame ``k`` is ``files[k]``).
    """

    def __init__(self, path, *, fps=25.0):
        self.path = Path(path)
        self.name = str(self.path)
        self._fps = check_rate(fps)
        self.files = list_image_files(self.path)
        self.numbers = np.array([trailing_number(p.name) for p in self.files], dtype=np.int64)
        first = self.read(0)
        self._size = (first.shape[1], first.shape[0])

    def __len__(self) -> int:
        return len(self.files)

    @property
    def fps(self) -> float:
        return self._fps

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    def check_all(self, *, progress=None) -> None:
        """Decode every image once: a corrupt one, or one of another size, is a ``ValueError``
        naming its file (so that it is found at import, not when a later command reaches it).

        Parameters
        ----------
        progress : bool or None, optional
            tqdm bar (``None``: only on a terminal).
        """
        from tqdm import tqdm

        for k in tqdm(range(len(self.files)), desc=f"checking the images of {self.path.name}", unit="image",
                      disable=None if progress is None else not progress, leave=False):
            self.read(k)

    def read(self, index: int) -> np.ndarray:
        cv2 = _cv2()
        k = self._check_index(index)
        p = self.files[k]
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{p}: cannot be read as an image (corrupt or unsupported)")
        if hasattr(self, "_size") and (img.shape[1], img.shape[0]) != self._size:
            raise ValueError(f"{p}: image is {img.shape[1]}x{img.shape[0]}, the folder's "
                             f"first image is {self._size[0]}x{self._size[1]}")
        return _as_bgr(img)


# --------------------------------------------------------------------------- V4L2


def estimate_period(timestamps) -> float:
    """Robust frame period (s) of a capture: the median of positive gaps.

    Parameters
    ----------
    timestamps : (N,) array_like
        Capture times in seconds, N >= 2.
    """
    t = np.asarray(timestamps, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"timestamps: expected a 1-D array of at least 2 times, got shape {t.shape}")
    d = np.diff(t)
    d = d[d > 0]
    if d.size == 0:
        raise ValueError("timestamps: no increasing pair of times")
    return float(np.median(d))


def count_dropped(timestamps, period, *, tolerance=0.5):
    """Frames dropped in a capture, from the gaps between buffer timestamps.

    A gap of ``g`` seconds between consecutive frames stands for
    ``round(g / period) - 1`` dropped frames when it exceeds
    ``(1 + tolerance) * period``; shorter gaps are jitter.

    Parameters
    ----------
    timestamps : (N,) array_like
        Capture times in seconds, in capture order.
    period : float
        The granted frame period in seconds (``1 / fps``); see :func:`estimate_period`
        when the driver's claim is doubtful.
    tolerance : float, optional
        Fraction of a period of lateness taken as jitter, in (0, 1]; default 0.5.

    Returns
    -------
    n_dropped : int
        Total dropped frames.
    drops : (N - 1,) int64 array
        Frames dropped before each frame ``1 .. N-1`` (``drops[i]`` is the gap
        between frame ``i`` and ``i + 1``).
    """
    t = np.asarray(timestamps, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"timestamps: expected a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("timestamps: expected finite times, got NaN or inf")
    period = float(period)
    if not period > 0:
        raise ValueError(f"period: expected a positive period in seconds, got {period}")
    if not 0 < tolerance <= 1:
        raise ValueError(f"tolerance: expected a value in (0, 1], got {tolerance}")
    if t.size < 2:
        return 0, np.zeros(0, dtype=np.int64)
    gaps = np.diff(t)
    if np.any(gaps < 0):
        i = int(np.flatnonzero(gaps < 0)[0])
        raise ValueError(f"timestamps: expected non-decreasing times, time goes back after frame {i}")
    drops = np.where(gaps > (1.0 + tolerance) * period,
                     np.maximum(np.rint(gaps / period).astype(np.int64) - 1, 1), 0)
    return int(drops.sum()), drops.astype(np.int64)


def _fourcc_str(code: float) -> str:
    c = int(code) & 0xFFFFFFFF
    s = "".join(chr((c >> (8 * i)) & 0xFF) for i in range(4))
    return s if s.isprintable() and c else ""


def _device_path(device):
    """``(index, path)`` of a V4L2 ``device`` given as ``N`` or a path; the index is None for a path not
    ``/dev/videoN``."""
    if isinstance(device, (int, np.integer)):
        index = int(device)
        return index, f"/dev/video{index}"
    path = str(device)
    m = re.fullmatch(r"/dev/video(\d+)", path)
    return (int(m.group(1)) if m else None), path


def _open_v4l2(device):
    """The V4L2 ``device`` opened by OpenCV (by its number where it has one)."""
    cv2 = _cv2()
    index, path = _device_path(device)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such V4L2 device (see `facedisk devices`)")
    cap = cv2.VideoCapture(path if index is None else index, cv2.CAP_V4L2)
    if not cap.isOpened():
        cap.release()
        raise OSError(f"{path}: cannot open the V4L2 device (busy, no permission, "
                      "or not a capture device)")
    return cap


class V4L2Source(FrameSource):
    """A live V4L2 capture device through ``cv2.CAP_V4L2``.

    Parameters
    ----------
    device : str or int
        ``/dev/videoN`` or ``N``.
    fourcc : str, optional
        Pixel format to ask for (``"MJPG"``, ``"YUYV"``, ...).
    size : (int, int), optional
        ``(width, height)`` to ask for.
    fps : float, optional
        Rate to ask for.

    Attributes
    ----------
    asked : dict
        What was asked (``fourcc``, ``width``, ``height``, ``fps``).
    granted : dict
        What the driver reports after the request.

    Notes
    -----
    A live source has no length and no random access: iterate it. Each frame's
    timestamp is the driver's buffer timestamp (``CAP_PROP_POS_MSEC``) when it
    is positive and increasing, else the monotonic clock at the read;
    :attr:`monotonic` keeps the monotonic clock of every frame read and
    :attr:`buffer_times` the buffer timestamps.
    """

    def __init__(self, device, *, fourcc=None, size=None, fps=None):
        self.device = device
        self.name = str(device)
        self._cap = None
        if fourcc is not None and len(fourcc) != 4:  # before the device is opened
            raise ValueError(f"fourcc: expected 4 characters such as 'MJPG', got {fourcc!r}")
        fps = None if fps is None else check_rate(fps)
        self._cap = _open_v4l2(device)
        self._ask(fourcc, size, fps)
        self.granted = self._granted()
        self.monotonic: list[float] = []
        self.buffer_times: list[float] = []
        self.n_read = 0

    def _ask(self, fourcc, size, fps) -> None:
        """Ask the driver for the pixel format, size and rate given, and note them in :attr:`asked`."""
        cv2 = _cv2()
        cap = self._cap
        self.asked = {"fourcc": fourcc, "width": None, "height": None, "fps": fps}
        if fourcc is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
        if size is not None:
            w, h = (int(v) for v in size)
            self.asked["width"], self.asked["height"] = w, h
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        if fps is not None:
            cap.set(cv2.CAP_PROP_FPS, float(fps))

    def _granted(self) -> dict:
        """What the driver reports (``fourcc``, ``width``, ``height``, ``fps``)."""
        cv2 = _cv2()
        cap = self._cap
        return {
            "fourcc": _fourcc_str(cap.get(cv2.CAP_PROP_FOURCC)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
        }

    def __len__(self) -> int:
        raise TypeError(f"{self.name}: a live device has no length")

    @property
    def fps(self) -> float:
        return self.granted["fps"] or 30.0

    @property
    def size(self) -> tuple[int, int]:
        return (self.granted["width"], self.granted["height"])

    def read(self, index: int) -> np.ndarray:
        raise TypeError(f"{self.name}: a live device has no random access; iterate it")

    def read_next(self):
        """The next frame as ``(timestamp_s, monotonic_s, image)`` or None at the end."""
        cv2 = _cv2()
        ok, img = self._cap.read()
        mono = time.monotonic()
        if not ok or img is None:
            return None
        buf = float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
        self.monotonic.append(mono)
        self.buffer_times.append(buf)
        prev = self.buffer_times[-2] if len(self.buffer_times) > 1 else -np.inf
        t = buf if (buf > 0 and buf > prev) else mono
        self.n_read += 1
        return t, mono, _as_bgr(img)

    def __iter__(self):
        k = 0
        while True:
            r = self.read_next()
            if r is None:
                return
            yield k, r[0], r[2]
            k += 1

    def close(self) -> None:
        if getattr(self, "_cap", None) is not None:
            self._cap.release()
            self._cap = None


def list_devices() -> list[dict]:
    """The V4L2 capture devices present, with their formats.

    Returns
    -------
    list of dict
        One per ``/dev/video*``: ``path``, ``card``, ``driver``, ``capture`` (bool)
        and ``formats``: a list of ``{"fourcc", "description", "sizes": [(w, h, [fps, ...])]}``.
        Empty when no device exists.
    """
    from . import _v4l2

    out = []
    for path in sorted(Path("/dev").glob("video*"),
                       key=lambda p: (trailing_number(p.name) or 0, p.name)):
        out.append(_v4l2.describe(str(path)))
    return out


# --------------------------------------------------------------------------- factory


def open_source(path, *, fps=None, n_frames=None, timestamps=None, progress=None,
                fourcc=None, size=None, allow_truncated=False) -> FrameSource:
    """Open a video file, an image folder or a V4L2 device as a :class:`FrameSource`.

    Parameters
    ----------
    path : str, Path or int
        A video file, a folder of numbered images, ``/dev/videoN`` or a device number.
    fps : float, optional
        Image folders: the nominal rate (default 25). Devices: the rate to ask for. Video files:
        checked, but the file's own rate stands (:meth:`Session.create` re-times a session at it).
    n_frames : int, optional
        Video files: the known frame count (skips counting by decoding).
    timestamps : (n_frames,) array_like, optional
        Video files: the known presentation times (with ``n_frames``).
    progress : bool or None, optional
        Progress bar while counting frames.
    fourcc, size : optional
        Devices: the pixel format and ``(width, height)`` to ask for.
    allow_truncated : bool, optional
        Video files: accept files that decode to far fewer frames than announced.

    Raises
    ------
    FileNotFoundError
        When nothing exists at ``path``.
    ValueError
        When the file cannot be read as video or images (the message names it).
    """
    if fps is not None:
        fps = check_rate(fps)
    if isinstance(path, (int, np.integer)) and not isinstance(path, bool):
        return V4L2Source(int(path), fourcc=fourcc, size=size, fps=fps)
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path: expected a file, folder or device, got {type(path).__name__}")
    p = Path(path)
    if str(p).startswith("/dev/video"):
        return V4L2Source(str(p), fourcc=fourcc, size=size, fps=fps)
    if p.is_dir():
        return ImageFolderSource(p, fps=25.0 if fps is None else fps)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or folder")
    if p.suffix.lower() in IMAGE_EXTENSIONS:
        raise ValueError(f"{p}: a single image is not a video; put the frames in a folder")
    return VideoFileSource(p, n_frames=n_frames, timestamps=timestamps, progress=progress,
                           allow_truncated=allow_truncated)

"""Minimal V4L2 queries through ioctl (no v4l2-ctl needed): capabilities and formats.

Only used to list devices; capture itself goes through ``cv2.CAP_V4L2``.
"""

from __future__ import annotations

import fcntl
import os
import struct

_IOC_WRITE, _IOC_READ = 1, 2


def _ioc(direction, nr, size):
    return (direction << 30) | (size << 16) | (ord("V") << 8) | nr


_CAP_FMT = "16s32s32sIII3I"  # v4l2_capability, 104 bytes
_FMTDESC_FMT = "III32sII3I"  # v4l2_fmtdesc, 64 bytes
_FRMSIZE_FMT = "III6I2I"  # v4l2_frmsizeenum, 44 bytes
_FRMIVAL_FMT = "IIIII6I2I"  # v4l2_frmivalenum, 52 bytes

VIDIOC_QUERYCAP = _ioc(_IOC_READ, 0, struct.calcsize(_CAP_FMT))
VIDIOC_ENUM_FMT = _ioc(_IOC_READ | _IOC_WRITE, 2, struct.calcsize(_FMTDESC_FMT))
VIDIOC_ENUM_FRAMESIZES = _ioc(_IOC_READ | _IOC_WRITE, 74, struct.calcsize(_FRMSIZE_FMT))
VIDIOC_ENUM_FRAMEINTERVALS = _ioc(_IOC_READ | _IOC_WRITE, 75, struct.calcsize(_FRMIVAL_FMT))

_BUF_TYPE_VIDEO_CAPTURE = 1
_CAP_VIDEO_CAPTURE = 0x1
_CAP_DEVICE_CAPS = 0x80000000
_DISCRETE, _CONTINUOUS, _STEPWISE = 1, 2, 3


def fourcc_to_str(code: int) -> str:
    """``0x47504a4d`` -> ``'MJPG'``."""
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))


def _cstr(b: bytes) -> str:
    return b.split(b"\0", 1)[0].decode("utf-8", "replace")


def _ioctl(fd, request, fmt, *values):
    buf = bytearray(struct.pack(fmt, *values))
    fcntl.ioctl(fd, request, buf, True)
    return struct.unpack(fmt, bytes(buf))


def _intervals(fd, pixfmt, w, h, limit=32):
    rates = []
    for i in range(limit):
        try:
            r = _ioctl(fd, VIDIOC_ENUM_FRAMEINTERVALS, _FRMIVAL_FMT, i, pixfmt, w, h,
                       0, *([0] * 6), 0, 0)
        except OSError:
            break
        kind = r[4]
        num, den = r[5], r[6]
        if num:
            rates.append(round(den / num, 3))
        if kind != _DISCRETE:
            break
    return rates


def _sizes(fd, pixfmt, limit=64):
    sizes = []
    for i in range(limit):
        try:
            r = _ioctl(fd, VIDIOC_ENUM_FRAMESIZES, _FRMSIZE_FMT, i, pixfmt, 0,
                       *([0] * 6), 0, 0)
        except OSError:
            break
        kind = r[2]
        if kind == _DISCRETE:
            w, h = r[3], r[4]
            sizes.append((w, h, _intervals(fd, pixfmt, w, h)))
        else:  # continuous / stepwise: report the range bounds
            min_w, max_w, _, min_h, max_h, _ = r[3:9]
            sizes.append((min_w, min_h, _intervals(fd, pixfmt, min_w, min_h)))
            sizes.append((max_w, max_h, _intervals(fd, pixfmt, max_w, max_h)))
            break
    return sizes


def describe(path: str) -> dict:
    """Capabilities and capture formats of one V4L2 device node.

    Returns
    -------
    dict
        ``path``, ``driver``, ``card``, ``capture`` (bool), ``formats`` (list of
        ``{"fourcc", "description", "sizes": [(w, h, [fps, ...]), ...]}``) and
        ``error`` (a message, or None).
    """
    info = {"path": path, "driver": "", "card": "", "capture": False, "formats": [], "error": None}
    try:
        fd = os.open(path, os.O_RDWR | os.O_NONBLOCK)
    except OSError as exc:
        info["error"] = f"cannot open: {exc.strerror}"
        return info
    try:
        try:
            r = _ioctl(fd, VIDIOC_QUERYCAP, _CAP_FMT, b"", b"", b"", 0, 0, 0, 0, 0, 0)
        except OSError as exc:
            info["error"] = f"not a V4L2 device: {exc.strerror}"
            return info
        info["driver"], info["card"] = _cstr(r[0]), _cstr(r[1])
        caps = r[5] if r[4] & _CAP_DEVICE_CAPS else r[4]
        info["capture"] = bool(caps & _CAP_VIDEO_CAPTURE)
        if not info["capture"]:
            return info
        for i in range(64):
            try:
                f = _ioctl(fd, VIDIOC_ENUM_FMT, _FMTDESC_FMT, i, _BUF_TYPE_VIDEO_CAPTURE, 0,
                           b"", 0, 0, 0, 0, 0)
            except OSError:
                break
            pix = f[4]
            info["formats"].append({"fourcc": fourcc_to_str(pix), "description": _cstr(f[3]),
                                    "sizes": _sizes(fd, pix)})
    finally:
        os.close(fd)
    return info

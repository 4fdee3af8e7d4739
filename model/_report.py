"""Small report writer: PNG figures (matplotlib ``Figure``, no pyplot), images, tables, JSON, one HTML page.

Usage::

    from facedisk.model import Report, new_figure

    rep = Report("out/report", "Appearance model")
    fig, ax = new_figure()
    ax.plot(x, y)
    rep.add_figure("variance", fig, "Cumulative variance", data={"x": x, "y": y})
    rep.add_image("mean_face", image_bgr, "Mean face")
    rep.add_table("dims", [["shape", 3], ["texture", 40]], header=["model", "dims"])
    rep.add_json("n_params", 31)
    rep.write()   # -> out/report/index.html, out/report/report.json, *.png

``report.json`` holds every value given to :meth:`Report.add_json`, the ``data`` of every figure
(under ``figures``), the tables and the file names, so the figures can be re-plotted or checked.
"""

from __future__ import annotations

import html
import json
import math
import re
from pathlib import Path

import numpy as np

__all__ = ["Report", "new_figure", "to_jsonable"]

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def new_figure(nrows: int = 1, ncols: int = 1, *, figsize=(6.4, 4.0), dpi: int = 100, **kwargs):
    """A headless matplotlib ``Figure`` and its axes (``Figure.subplots``); no pyplot, no GUI."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    axes = fig.subplots(nrows, ncols, **kwargs)
    return fig, axes


def to_jsonable(value):
    """Numpy arrays / scalars / paths -> plain JSON values (NaN and infinities -> None)."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (str, int, bool)):
        return value
    raise TypeError(f"value: cannot write {type(value).__name__} to JSON")


def _image_bgr(image, bgr: bool) -> np.ndarray:
    """:meth:`Report.add_image`'s ``image`` as a non-empty uint8 BGR[A] array, or a ``ValueError`` naming it."""
    img = np.asarray(image)
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)) or not img.size:
        raise ValueError(f"image: expected a non-empty (H, W), (H, W, 3) or (H, W, 4), got shape {img.shape}")
    if img.dtype.kind not in "biuf" or (img.dtype.kind == "f" and not np.isfinite(img).all()):
        raise ValueError(f"image: expected finite grey levels, got dtype {img.dtype}"
                         + (" with NaN or infinite values" if img.dtype.kind == "f" else ""))
    if img.dtype != np.uint8:
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if img.ndim == 3 and not bgr:
        img = img[..., [2, 1, 0, 3][:img.shape[2]]]  # the colours swap, alpha stays last
    return img


class Report:
    """A folder with PNG figures, ``report.json`` and an ``index.html`` page.

    Parameters
    ----------
    directory : str or Path
        Created if needed; files of the same names are overwritten.
    title : str
        Page title.
    """

    def __init__(self, directory, title: str):
        self.directory = Path(directory)
        self.title = str(title)
        self._items: list[tuple[str, dict]] = []
        self._json: dict = {}
        self._figures: dict = {}
        self._tables: dict = {}
        self._names: set[str] = set()
        self.directory.mkdir(parents=True, exist_ok=True)

    def _claim(self, name: str) -> None:
        if not isinstance(name, str) or not _NAME.match(name):
            raise ValueError(f"name: expected letters, digits, '_', '-' or '.', got {name!r}")
        if name in self._names:
            raise ValueError(f"name: {name!r} is already in this report")
        self._names.add(name)

    def add_heading(self, text: str) -> None:
        """A section heading."""
        self._items.append(("heading", {"text": str(text)}))

    def add_text(self, text: str) -> None:
        """A paragraph (plain text)."""
        self._items.append(("text", {"text": str(text)}))

    def add_link(self, text: str, href: str) -> None:
        """A paragraph linking to another page (e.g. the report of an earlier stage)."""
        self._items.append(("link", {"text": str(text), "href": str(href)}))

    def add_figure(self, name: str, fig, caption: str = "", *, data=None, dpi: int | None = None) -> Path:
        """Save a matplotlib ``Figure`` as ``<name>.png``; ``data`` (JSON-able) goes to report.json."""
        self._claim(name)
        path = self.directory / f"{name}.png"
        fig.savefig(path, dpi=dpi)
        self._items.append(("figure", {"file": path.name, "caption": str(caption)}))
        self._figures[name] = {"file": path.name, "caption": str(caption),
                               "data": None if data is None else to_jsonable(data)}
        return path

    def add_image(self, name: str, image, caption: str = "", *, bgr: bool = True, data=None) -> Path:
        """Save an image array ``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)`` (grey levels; BGR[A] by default, RGB[A]
        with ``bgr=False``) as ``<name>.png``; an empty image or one with NaN is refused (``ValueError``)."""
        import cv2

        img = _image_bgr(image, bgr)
        self._claim(name)
        path = self.directory / f"{name}.png"
        if not cv2.imwrite(str(path), img):
            raise OSError(f"{path}: could not write the image")
        self._items.append(("figure", {"file": path.name, "caption": str(caption)}))
        self._figures[name] = {"file": path.name, "caption": str(caption),
                               "data": None if data is None else to_jsonable(data)}
        return path

    def add_table(self, name: str, rows, *, header=None, caption: str = "") -> None:
        """A table (rows of values); also written to report.json under ``tables``."""
        self._claim(name)
        rows = [list(r) for r in rows]
        hdr = None if header is None else [str(h) for h in header]
        if hdr is not None and any(len(r) != len(hdr) for r in rows):
            raise ValueError(f"rows: every row needs {len(hdr)} values like the header")
        self._items.append(("table", {"rows": rows, "header": hdr, "caption": str(caption)}))
        self._tables[name] = {"header": hdr, "rows": to_jsonable(rows), "caption": str(caption)}

    def add_json(self, key: str, value) -> None:
        """A value for report.json (top level)."""
        if key in ("figures", "tables", "title"):
            raise ValueError(f"key: {key!r} is reserved")
        self._json[str(key)] = to_jsonable(value)

    @staticmethod
    def _fmt(v) -> str:
        if isinstance(v, (float, np.floating)):
            return f"{float(v):.4g}"
        return html.escape(str(v))

    def write(self) -> Path:
        """Write ``report.json`` and ``index.html``; returns the HTML path."""
        payload = {"title": self.title, **self._json, "figures": self._figures, "tables": self._tables}
        (self.directory / "report.json").write_text(json.dumps(payload, indent=1))
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}</title>",
                 "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}img{max-width:100%}"
                 "table{border-collapse:collapse}td,th{border:1px solid #aaa;padding:2px 8px}"
                 ".table,pre{overflow-x:auto}"  # a wide table or value scrolls on its own, not the page
                 "figure{margin:1em 0}</style></head><body>", f"<h1>{html.escape(self.title)}</h1>"]
        for kind, item in self._items:
            if kind == "heading":
                parts.append(f"<h2>{html.escape(item['text'])}</h2>")
            elif kind == "text":
                parts.append(f"<p>{html.escape(item['text'])}</p>")
            elif kind == "link":
                parts.append(f"<p><a href='{html.escape(item['href'])}'>{html.escape(item['text'])}</a></p>")
            elif kind == "figure":
                parts.append(f"<figure><img src='{html.escape(item['file'])}'>"
                             f"<figcaption>{html.escape(item['caption'])}</figcaption></figure>")
            elif kind == "table":
                t = ["<div class='table'><table>"]
                if item["caption"]:
                    t.append(f"<caption>{html.escape(item['caption'])}</caption>")
                if item["header"]:
                    t.append("<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in item["header"]) + "</tr>")
                for r in item["rows"]:
                    t.append("<tr>" + "".join(f"<td>{self._fmt(v)}</td>" for v in r) + "</tr>")
                t.append("</table></div>")
                parts.append("".join(t))
        if self._json:
            parts.append("<h2>Values</h2><pre>" + html.escape(json.dumps(self._json, indent=1)) + "</pre>")
        parts.append("</body></html>")
        path = self.directory / "index.html"
        path.write_text("\n".join(parts))
        return path

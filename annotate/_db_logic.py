"""Reviewing a curated database, Qt-free: walk frames by reason, include/exclude, see the gate values.

:class:`DatabaseReview` is what the napari panel (``annotate/_db_widget.py``) drives: a
filter (the excluded frames, those of one reason, the included ones, every frame), the current
position in it, the frame's image and landmarks (decoded from its session's video), its gate
values against their thresholds, and a person's include/exclude/reset, saved at once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["DatabaseReview", "FILTERS"]

#: Filters besides the reasons: every excluded frame, the included ones, all.
FILTERS = ("excluded", "included", "all")


class DatabaseReview:
    """The state of a database review.

    Parameters
    ----------
    db : Database
        An open database (``facedisk.capture.Database``); changes are saved to its file.
    autosave : bool, optional
        Save after every include/exclude/reset.
    """

    def __init__(self, db, *, autosave: bool = True):
        self.db = db
        self.autosave = autosave
        self._reasons = db.reasons()
        self._filter = "excluded"
        self._rows = self._select("excluded")
        self.position = 0
        self._sources: dict = {}

    # ------------------------------------------------------------------ filtering and walking
    def filters(self) -> list:
        """``(name, count)`` of every filter: excluded, each reason present, included, all."""
        from facedisk.model import REASONS

        counts = {r: sum(r in rs for rs in self._reasons) for r in REASONS}
        inc = int(self.db.arrays["included"].sum())
        n = len(self._reasons)
        return ([("excluded", n - inc)] + [(r, c) for r, c in counts.items() if c]
                + [("included", inc), ("all", n)])

    @property
    def filter(self) -> str:
        return self._filter

    def set_filter(self, name: str) -> int:
        """Walk the frames of filter ``name``; returns how many there are."""
        from facedisk.model import REASONS

        if name not in FILTERS and name not in REASONS:
            raise ValueError(f"filter: expected one of {', '.join(FILTERS + tuple(REASONS))}, got {name!r}")
        self._filter = name
        self._rows = self._select(name)
        self.position = 0
        return len(self._rows)

    def _select(self, name: str) -> np.ndarray:
        inc = self.db.arrays["included"]
        if name == "all":
            return np.arange(len(inc))
        if name == "included":
            return np.flatnonzero(inc)
        if name == "excluded":
            return np.flatnonzero(~inc)
        return np.array([i for i, rs in enumerate(self._reasons) if name in rs], np.int64)

    def __len__(self) -> int:
        return len(self._rows)

    @property
    def row(self):
        """The database row shown (None when the filter is empty)."""
        return int(self._rows[self.position]) if len(self._rows) else None

    def step(self, delta: int) -> int | None:
        """Move ``delta`` frames along the filter (clamped); returns the new row."""
        if len(self._rows):
            self.position = int(np.clip(self.position + delta, 0, len(self._rows) - 1))
        return self.row

    def go(self, position: int) -> int | None:
        return self.step(int(position) - self.position)

    # ------------------------------------------------------------------ the frame shown
    def info(self, row=None) -> dict:
        """Session, frame, included, reasons and ``gates`` (name -> value, threshold, failed) of a row."""
        from facedisk.model import GATES

        r = self.row if row is None else int(row)
        if r is None:
            return {}
        a, th = self.db.arrays, self.db.options.thresholds()
        gates = {g: {"value": float(self.db.values[g][r]), "threshold": th[g], "failed": bool(self.db.failed[g][r])}
                 for g in GATES}
        return {"session": self.db.sessions[int(a["session"][r])]["path"], "frame": int(a["frame"][r]),
                "included": bool(a["included"][r]), "reasons": list(self._reasons[r]), "gates": gates,
                "override": int(a["override"][r]), "set_by": a["set_by"][r], "status": int(a["status"][r]),
                "position": self.position, "count": len(self._rows)}

    def text(self, row=None) -> str:
        """The panel's lines for a row."""
        i = self.info(row)
        if not i:
            return f"no frames in '{self._filter}'"
        head = [f"{Path(i['session']).name}  frame {i['frame']}  ({i['position'] + 1} of {i['count']} "
                f"{self._filter})",
                ("INCLUDED" if i["included"] else "EXCLUDED: " + ", ".join(i["reasons"]))
                + ("  (a person's decision)" if i["override"] else ""), f"landmarks by {i['set_by'] or '-'}"]
        rows = []
        for g, v in i["gates"].items():
            val = "-" if not np.isfinite(v["value"]) else f"{v['value']:.2f}"
            th = v["threshold"] if isinstance(v["threshold"], (int, float)) else ""
            rows.append(f"{'x' if v['failed'] else ' '} {g:<10s} {val:>7s}  {th}")
        return "\n".join(head + rows)

    def image(self, row=None) -> np.ndarray:
        """The row's frame, RGB (decoded from its session's video; sources kept open)."""
        from facedisk.capture import Session

        r = self.row if row is None else int(row)
        s = int(self.db.arrays["session"][r])
        if s not in self._sources:
            with Session.open(self.db.sessions[s]["path"], mode="r") as sess:
                self._sources[s] = sess.source()
        img = self._sources[s].read(int(self.db.arrays["frame"][r]))
        return img[..., ::-1] if img.ndim == 3 else img

    def landmarks(self, row=None) -> np.ndarray:
        """(P, 2) landmarks (x, y) of the row (NaN where none)."""
        r = self.row if row is None else int(row)
        return np.asarray(self.db.arrays["landmarks"][r], np.float64)

    # ------------------------------------------------------------------ decisions
    def decide(self, include, *, source: str = "user") -> None:
        """A person's decision on the row shown: ``True`` include, ``False`` exclude, ``None`` reset."""
        r = self.row
        if r is None:
            return
        self.db.set_override([r], include, source=source)
        self._reasons = self.db.reasons()
        if self.autosave:
            self.db.save()

    def close(self) -> None:
        for src in self._sources.values():
            src.close()
        self._sources.clear()

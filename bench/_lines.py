"""A benchmark's markdown lines, each printed as it comes (the benchmarks' one home for it)."""

from __future__ import annotations


class Lines(list):
    """``lines(s)`` prints ``s`` and keeps it; ``"\\n".join(lines)`` is the results file."""

    def __call__(self, s=""):
        print(s, flush=True)
        self.append(s)

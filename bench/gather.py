"""Gather bench/results/*.md into BENCHMARKS.md (run after the benchmarks).

usage: python bench/gather.py
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = ["aam", "track", "hull", "tsp", "disk", "capture"]

HEADER = """# Benchmarks

Each section below is written by one benchmark script (`bench/bench_<area>.py`) into
`bench/results/<area>.md`, with the command that produced it; `python bench/gather.py` assembles this
file. The machine is a shared 2-core box (load from parallel work was high while these ran), so the
figures that matter are the ratios against a baseline measured in the same run, and CPU-time speeds.

"""


def main() -> None:
    results = ROOT / "bench" / "results"
    names = sorted(p.stem for p in results.glob("*.md"))
    names = [n for n in ORDER if n in names] + [n for n in names if n not in ORDER]
    parts = [HEADER]
    for name in names:
        text = (results / f"{name}.md").read_text().strip()
        # demote the section's own headings by one level
        lines = [("#" + line) if line.startswith("#") else line for line in text.splitlines()]
        parts.append("\n".join(lines) + "\n")
    (ROOT / "BENCHMARKS.md").write_text("\n".join(parts))
    print(f"wrote BENCHMARKS.md from {', '.join(names)}")


if __name__ == "__main__":
    main()

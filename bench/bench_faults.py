"""Fault injection, tallied (issue 16): what every writer does when killed, starved of disk or fed damaged files.

    .venv/bin/python bench/bench_faults.py [--scale 3] [--seed 0]

Runs the scenarios of ``tests/_faults.py`` (real ``facedisk`` processes on the sample actor's first
200 frames and a small drawn-face bundle), more cases than the tests do, and prints the tally:
cases run, writes acknowledged (a command that exited 0, an annotation edit that returned), acknowledged
writes lost, tracebacks or crashes shown, refusals in one line, journal records in damaged bytes.
The scenarios: SIGKILL at random moments of ``import``, ``landmarks import``, ``track --workers 2``, the
workstation's edits, ``build`` and ``db create``; ``landmarks import`` on a full disk (a small tmpfs,
when this runs as root); one flipped byte at a random offset of a session file, a journal and a
bundle; two ``landmarks import`` at once through a symbolic link and the real name.
Writes bench/results/faults.md.
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import _faults as F  # noqa: E402


def _bundle(root: Path) -> Path:
    """The drawn-face session of the build tests and a small bundle of it."""
    from test_cli_build import make_session

    root.mkdir(parents=True, exist_ok=True)
    session, _ = make_session(root, n=160)
    out = root / "bundle.h5"
    rc, _, err = F.facedisk("build", session, "--out", out, "--size", "48", "--no-claim", "--neutral-frame", "3")
    if rc != 0:
        raise SystemExit(f"cannot build the bundle the faults need: {err.strip()}")
    return out


def _scenarios(world, bundle, scale):
    return [
        ("SIGKILL import", lambda t, r: F.kill_import(world, t, r, 3 * scale)),
        ("SIGKILL landmarks import", lambda t, r: F.kill_landmarks_import(world, t, r, 4 * scale)),
        ("SIGKILL track --workers 2", lambda t, r: F.kill_track(world, t, r, 2 * scale)),
        ("SIGKILL annotate edits", lambda t, r: F.kill_annotate(world, t, r, 2 * scale)),
        ("SIGKILL build", lambda t, r: F.kill_build(world, t, r, 2 * scale, bundle=bundle)),
        ("SIGKILL db create", lambda t, r: F.kill_db(world, t, r, 2 * scale)),
        ("disk full", lambda t, r: F.disk_full(world, t, r, 4 * scale)),
        ("corrupted byte", lambda t, r: F.corrupt_bytes(world, t, r, 30 * scale, bundle=bundle)),
        ("two writers, two names", lambda t, r: F.two_writers(world, t, r, 2 * scale)),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=int, default=3, help="cases per scenario, in multiples of the tests' (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    total, rows = F.Tally(), []
    with tempfile.TemporaryDirectory(prefix="facedisk-faults-") as d:
        d = Path(d)
        world = F.make_world(d / "world")
        bundle = _bundle(d / "drawn")
        for name, run in _scenarios(world, bundle, args.scale):
            t, t0 = F.Tally(), time.perf_counter()
            run(t, random.Random(f"{args.seed}:{name}"))
            rows.append((name, t, time.perf_counter() - t0))
            for key in ("cases", "acknowledged", "lost", "tracebacks", "refused", "damaged_records"):
                setattr(total, key, getattr(total, key) + getattr(t, key))
            total.failures += [f"{name}: {f}" for f in t.failures]
            print(f"{name}: {t.line()} ({rows[-1][2]:.0f} s)", flush=True)
    head = ("| scenario | cases | acknowledged | lost | tracebacks/crashes | refused in one line | "
            "damaged journal records | seconds |\n|---|---|---|---|---|---|---|---|\n")
    body = "".join(f"| {n} | {t.cases} | {t.acknowledged} | {t.lost} | {t.tracebacks} | {t.refused} | "
                   f"{t.damaged_records} | {s:.0f} |\n" for n, t, s in rows)
    table = head + body + (f"| **all** | **{total.cases}** | **{total.acknowledged}** | **{total.lost}** | "
                           f"**{total.tracebacks}** | **{total.refused}** | **{total.damaged_records}** | |\n")
    print("\n" + table)
    print("tally: " + total.line())
    for f in total.failures:
        print("FAILURE: " + f)
    out = ROOT / "bench" / "results" / "faults.md"
    out.write_text("# fault injection\n\nCommand: `.venv/bin/python bench/bench_faults.py "
                   f"--scale {args.scale} --seed {args.seed}` (2 shared CPU cores, local disk; the disk-full cases "
                   "need root for their tmpfs).\n\n" + table + "\n" + "tally: " + total.line() + "\n"
                   + "".join(f"\n- failure: {f}" for f in total.failures))
    print(f"wrote {out}")
    return 1 if total.lost or total.tracebacks or total.failures else 0


if __name__ == "__main__":
    sys.exit(main())

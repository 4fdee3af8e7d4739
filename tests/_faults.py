"""Fault injection (issue 16): SIGKILL at random points of every writer, a full disk, a corrupted byte
at random offsets of sessions, journals and bundles, two writers through different names.

Each scenario runs real ``facedisk`` commands (fresh processes, as a user runs them), checks that no
acknowledged write is lost and that the next command either works or refuses in one line, and adds
to a :class:`Tally`. ``tests/test_faults.py`` asserts on small runs; ``bench/bench_faults.py`` prints
the tally of larger ones.

An *acknowledged write* is a command that exited 0 (or an annotation edit whose call returned): its
effect must be in the files afterwards. A write killed in flight may land whole or not at all,
never in part.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from _video_helpers import write_sample_clip

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_videos"
#: Frames of the sample actor the scenarios work on (its bootstrap frames 0, 91 and 188 among them).
N_FRAMES = 200


# --------------------------------------------------------------------------- the tally
@dataclass
class Tally:
    """What the fault cases did: runs, acknowledged writes, writes lost, tracebacks (or crashes) shown."""

    cases: int = 0
    acknowledged: int = 0
    lost: int = 0
    tracebacks: int = 0
    refused: int = 0
    damaged_records: int = 0
    failures: list = field(default_factory=list)
    by_kind: dict = field(default_factory=dict)

    def case(self, kind: str) -> None:
        self.cases += 1
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1

    def fail(self, what: str) -> None:
        self.failures.append(what)

    def line(self) -> str:
        return (f"cases run {self.cases}, writes acknowledged {self.acknowledged}, acknowledged writes lost "
                f"{self.lost}, tracebacks/crashes shown {self.tracebacks}, refused in one line {self.refused}, "
                f"journal records in damaged bytes {self.damaged_records}, other failures {len(self.failures)}")


def facedisk(*args, timeout=600):
    """``python -m facedisk ARGS``: ``(returncode, stdout, stderr)``."""
    r = subprocess.run([sys.executable, "-m", "facedisk", *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, cwd=ROOT)
    return r.returncode, r.stdout, r.stderr


def start(*args):
    return subprocess.Popen([sys.executable, "-m", "facedisk", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def verdict(tally: Tally, what: str, rc: int, err: str) -> str:
    """``"ok"``, ``"refused"`` (one line, exit 1 or 2) or ``"bad"`` (a traceback, a crash, several lines)."""
    lines = [ln for ln in err.splitlines() if ln.strip() and ": note: " not in ln and not ln.startswith("note:")]
    if rc == 0 and "Traceback" not in err:
        return "ok"
    if rc in (1, 2) and len(lines) == 1 and "Traceback" not in err:
        tally.refused += 1
        return "refused"
    tally.tracebacks += 1
    tally.fail(f"{what}: exit {rc}, {len(lines)} lines: {err.strip()[-400:]}")
    return "bad"


# --------------------------------------------------------------------------- the world the faults hit
@dataclass
class World:
    root: Path
    video: Path
    boot: Path
    session: Path


def make_world(root: Path) -> World:
    """The sample actor's first frames as a video, its bootstrap points among them, and a session of it."""
    root.mkdir(parents=True, exist_ok=True)
    video, boot = root / "actor.avi", root / "boot"
    write_sample_clip(SAMPLE, video, boot, N_FRAMES)
    session = root / "S.h5"
    for argv in (["import", video, session], ["landmarks", "import", session, "--pts", boot]):
        rc, _, err = facedisk(*argv)
        assert rc == 0, err
    return World(root, video, boot, session)


def read_session(path):
    from facedisk.capture import Session

    with Session.open(path) as s:
        return np.array(s.landmarks), np.array(s.status), len(s.iterations)


def random_batch(folder: Path, rng: random.Random, k: int, among=range(N_FRAMES)) -> dict:
    """``k`` frames ``among`` these, each the bootstrap shape shifted by a random offset, written as .pts
    files into ``folder``: ``{frame: (68, 2) points}``."""
    base = _bootstrap_shape()
    batch = {f: base + rng.uniform(-3, 3) for f in sorted(rng.sample(among, k))}
    folder.mkdir(parents=True, exist_ok=True)
    for f, pts in batch.items():
        body = "".join(f"{x:.4f} {y:.4f}\n" for x, y in pts)
        (folder / f"frame_{f:05d}.pts").write_text(f"version: 1\nn_points: 68\n{{\n{body}}}\n")
    return batch


def _bootstrap_shape():
    from facedisk.capture import read_pts

    return read_pts(SAMPLE / "bootstrap" / "frame_00000.pts")


def children(pid: int) -> list:
    """The live (not zombie) child processes of ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _kill_after(p, delay: float) -> int:
    """Kill ``p`` after ``delay`` s (unless it ended): its exit status (``-9`` when killed)."""
    try:
        return p.wait(delay)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGKILL)
        return p.wait()
    finally:
        for stream in (p.stdout, p.stderr):
            if stream is not None:
                stream.close()


class _Moments:
    """Random moments of a command's life: its first run goes to the end (and is timed), each later
    one is killed at a uniform random moment of 0.1 to 1.1 times that lifetime."""

    def __init__(self, rng: random.Random):
        self.rng, self.life = rng, None

    def run(self, p) -> int:
        t0 = time.monotonic()
        if self.life is None:
            rc = _kill_after(p, None)
            self.life = time.monotonic() - t0
            return rc
        return _kill_after(p, self.rng.uniform(0.1, 1.1) * self.life)


# --------------------------------------------------------------------------- SIGKILL of the writers
def kill_import(world: World, tally: Tally, rng: random.Random, n: int) -> None:
    """``import VIDEO S.h5 --force`` over a session holding landmarks, killed at a random moment: the
    file is the old session whole, or a new one whole; never a mix, never unreadable."""
    from facedisk.capture import Session

    target = world.root / "I.h5"
    moments = _Moments(rng)
    for i in range(n):
        tally.case("SIGKILL import")
        shutil.copy(world.session, target)
        for extra in target.parent.glob("I.h5.journal"):
            extra.unlink()
        old_lm, _, _ = read_session(target)
        rc = moments.run(start("import", world.video, target, "--force"))
        with Session.open(target) as s:
            lm, n_frames = np.array(s.landmarks), s.n_frames
        fresh = np.isnan(lm).all()
        if rc == 0:
            tally.acknowledged += 1
            if not fresh:
                tally.lost += 1
                tally.fail(f"import {i}: acknowledged, yet the old session is still there")
        if n_frames != N_FRAMES or not (fresh or np.array_equal(lm, old_lm, equal_nan=True)):
            tally.fail(f"import {i}: the session is neither the old one nor a whole new one")
        verdict(tally, f"a writer after import {i}", *facedisk("landmarks", "import", target, "--pts",
                                                               world.boot, "--force")[::2])


def kill_landmarks_import(world: World, tally: Tally, rng: random.Random, n: int) -> None:
    """``landmarks import --force`` of 12 random frames, killed at a random moment, n times."""
    lm, _, _ = read_session(world.session)
    expected = {f: lm[f].copy() for f in range(N_FRAMES) if np.isfinite(lm[f]).all()}
    moments = _Moments(rng)
    for i in range(n):
        tally.case("SIGKILL landmarks import")
        folder = world.root / f"imp{i}"
        new = random_batch(folder, rng, 12)
        rc = moments.run(start("landmarks", "import", world.session, "--pts", folder, "--force"))
        lm, _, _ = read_session(world.session)
        landed = [np.allclose(lm[f], v, atol=1e-3) for f, v in new.items()]
        if rc == 0:
            tally.acknowledged += 1
            if not all(landed):
                tally.lost += 1
                tally.fail(f"import {i}: acknowledged, but {landed.count(False)} frames are not there")
        elif any(landed) and not all(landed):
            tally.fail(f"import {i}: killed, and {landed.count(True)} of 12 frames landed (a batch lands whole)")
        if all(landed):
            expected.update(new)
        for f, v in expected.items():
            if f not in new and not np.allclose(lm[f], v, atol=1e-3):
                tally.lost += 1
                tally.fail(f"import {i}: frame {f} lost its acknowledged landmarks")
    verdict(tally, "landmarks export after the kills",
            *facedisk("landmarks", "export", world.session, "--npy", world.root / "after.npy")[::2])


def kill_track(world: World, tally: Tally, rng: random.Random, n: int) -> None:
    """``track --workers 2`` killed at a random moment: workers gone within 2 s, manual frames intact."""
    from facedisk.capture import Status

    life = None
    for i in range(n):
        tally.case("SIGKILL track --workers 2")
        lm0, st0, it0 = read_session(world.session)
        manual = np.isin(st0, [int(Status.MANUAL), int(Status.CORRECTED)])
        t0 = time.monotonic()
        p = start("track", world.session, "--workers", "2")
        end = t0 + (600 if life is None else rng.uniform(0.1, 1.1) * life)  # the first run goes to the end
        workers = set()
        while time.monotonic() < end and p.poll() is None:
            workers |= set(children(p.pid))
            time.sleep(0.02)
        life = time.monotonic() - t0 if life is None else life
        rc = _kill_after(p, 0)
        t0 = time.monotonic()
        while any(alive(w) for w in workers) and time.monotonic() - t0 < 2.0:
            time.sleep(0.05)
        if any(alive(w) for w in workers):
            tally.fail(f"track {i}: workers {sorted(w for w in workers if alive(w))} outlived their parent")
            for w in workers:
                if alive(w):
                    os.kill(w, signal.SIGKILL)
        lm, st, it = read_session(world.session)
        if not np.array_equal(lm[manual], lm0[manual], equal_nan=True):
            tally.lost += 1
            tally.fail(f"track {i}: manual landmarks changed")
        if rc == 0:
            tally.acknowledged += 1
        landed = it == it0 + 1
        if rc == 0 and not landed:
            tally.lost += 1
            tally.fail(f"track {i}: acknowledged, but its iteration is not in the session")
        tracked = np.isin(st[~manual], [int(Status.TRACKED), int(Status.REJECTED)])
        if landed and not tracked.all():
            tally.fail(f"track {i}: the iteration landed with {int((~tracked).sum())} frames untracked")
        if not landed and not np.array_equal(st, st0):
            tally.fail(f"track {i}: killed before it landed, yet statuses changed")
    verdict(tally, "a writer after the killed tracking",
            *facedisk("landmarks", "import", world.session, "--pts", world.boot, "--force")[::2])


_EDIT_DRIVER = textwrap.dedent("""
    import json, random, sys
    import numpy as np
    from facedisk.annotate import EditController

    from facedisk.capture import read_pts

    path, seed, n_frames = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    rng = random.Random(seed)
    ctl = EditController.open(path, user="fault")
    base = read_pts(sys.argv[4])
    print(json.dumps({"opened": True}), flush=True)
    while True:
        f, v = rng.randrange(n_frames), round(rng.uniform(-4, 4), 3)
        print(json.dumps({"intent": [f, v]}), flush=True)
        ctl.commit_frame(f, base + v, confirm=lambda message: True)
        print(json.dumps({"ack": [f, v]}), flush=True)
""")


def kill_annotate(world: World, tally: Tally, rng: random.Random, n: int) -> None:
    """The workstation's edits (``EditController.commit_frame``), the process killed at random moments."""
    base = _bootstrap_shape()
    lm, _, _ = read_session(world.session)
    expected = {f: lm[f].copy() for f in range(N_FRAMES) if np.isfinite(lm[f]).all()}
    for i in range(n):
        tally.case("SIGKILL annotate edits")
        said = world.root / f"edits{i}.jsonl"
        with open(said, "w") as out:
            p = subprocess.Popen([sys.executable, "-c", _EDIT_DRIVER, str(world.session),
                                  str(rng.randrange(10 ** 6)), str(N_FRAMES),
                                  str(SAMPLE / "bootstrap" / "frame_00000.pts")], stdout=out,
                                 stderr=subprocess.DEVNULL, cwd=ROOT)
            _kill_after(p, rng.uniform(2.0, 4.0))
        inflight = None
        for line in said.read_text().splitlines():
            try:
                msg = json.loads(line)
            except ValueError:
                continue  # a line cut by the kill
            if "intent" in msg:
                inflight = msg["intent"]
            elif "ack" in msg:
                f, v = msg["ack"]
                expected[f] = base + v
                tally.acknowledged += 1
                inflight = None
        lm, _, _ = read_session(world.session)
        if inflight is not None and np.allclose(lm[inflight[0]], base + inflight[1], atol=1e-3):
            expected[inflight[0]] = base + inflight[1]  # it landed just before the kill
        for f, v in expected.items():
            if not np.allclose(lm[f], v, atol=1e-3):
                tally.lost += 1
                tally.fail(f"annotate {i}: frame {f} lost an acknowledged edit")


def kill_build(world: World, tally: Tally, rng: random.Random, n: int, *, bundle: Path) -> None:
    """``build --out B.h5`` over an existing bundle (``bundle``, built from the session beside it), killed
    at random: B.h5 is the old bundle or a new whole one, and the next writer removes the leftovers."""
    session = bundle.parent / "session.h5"
    bundle = Path(shutil.copy(bundle, world.root / "B.h5"))
    argv = ["build", session, "--out", bundle, "--size", "48", "--no-claim", "--neutral-frame", "3"]
    moments = _Moments(rng)
    for i in range(n):
        tally.case("SIGKILL build")
        before = bundle.read_bytes()
        rc = moments.run(start(*argv))
        if rc == 0:
            tally.acknowledged += 1
        v = verdict(tally, f"inspect after build {i}", *facedisk("inspect", bundle)[::2])
        if v != "ok":
            tally.lost += 1
            tally.fail(f"build {i}: the bundle no longer loads")
        elif rc != 0 and bundle.read_bytes() != before:
            pass  # the new bundle was renamed into place just before the kill: whole, and it loads
    leftovers = list(world.root.glob(".B.h5.tmp-*"))
    # the next writer in the folder removes what the killed builds left
    verdict(tally, "a writer after the kills", *facedisk("landmarks", "export", world.session, "--npy",
                                                         world.root / "after-build.npy")[::2])
    if [p for p in leftovers if p.exists()]:
        tally.fail(f"temporary files of killed builds survive the next writer: {leftovers}")


def kill_db(world: World, tally: Tally, rng: random.Random, n: int) -> None:
    """``db create --force`` killed at random: the next ``db show`` works or refuses in one line."""
    from facedisk.cli._main import build_parser

    if "db" not in build_parser()._subparsers._group_actions[0].choices:
        return
    db = world.root / "D.h5"
    moments = _Moments(rng)
    for i in range(n):
        tally.case("SIGKILL db create")
        rc = moments.run(start("db", "create", db, world.session, "--force"))
        if rc == 0:
            tally.acknowledged += 1
        v = verdict(tally, f"db show after db create {i}", *facedisk("db", "show", db)[::2]) if db.exists() else "ok"
        if rc == 0 and v != "ok":
            tally.lost += 1
            tally.fail(f"db create {i}: acknowledged, but db show fails")


# --------------------------------------------------------------------------- a full disk
def _mount_tmpfs(where: Path, size: str) -> bool:
    where.mkdir(parents=True, exist_ok=True)
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True)
    except OSError:
        return False
    return r.returncode == 0


def disk_full(world: World, tally: Tally, rng: random.Random, n: int) -> bool:
    """``landmarks import`` on a small tmpfs filled to a random level: one line, nothing acknowledged lost.

    Returns False (nothing run) where a tmpfs cannot be mounted (not root).
    """
    disk = world.root / "small"
    if not _mount_tmpfs(disk, "4m"):
        return False
    try:
        session = disk / "S.h5"
        shutil.copy(world.session, session)
        acknowledged = {}
        for i in range(n):
            tally.case("disk full: landmarks import")
            folder = world.root / f"full{i}"
            new = random_batch(folder, rng, 10)
            filler = disk / "filler"
            st = os.statvfs(disk)
            leave = int(rng.uniform(0.0, 1.5) * session.stat().st_size)
            with open(filler, "wb") as f:
                f.write(b"\0" * max(0, st.f_bavail * st.f_frsize - leave))
            rc, out, err = facedisk("landmarks", "import", session, "--pts", folder, "--force")
            v = verdict(tally, f"landmarks import on a full disk {i}", rc, err)
            saved = rc == 0 or "nothing was lost" in err
            filler.unlink()
            lm, _, _ = read_session(session)
            if saved:
                tally.acknowledged += 1
                acknowledged.update(new)
            elif v == "refused" and any(np.allclose(lm[f], val, atol=1e-3) for f, val in new.items()):
                acknowledged.update(new)  # journalled, though the command said otherwise: not lost either
            for f, val in acknowledged.items():
                if not np.allclose(lm[f], val, atol=1e-3):
                    tally.lost += 1
                    tally.fail(f"disk full {i}: frame {f} lost acknowledged landmarks")
                    break
        return True
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)


# --------------------------------------------------------------------------- corrupted bytes
_SEP = "@@facedisk-fault-case@@"
_READ_DRIVER = textwrap.dedent(f"""
    import json, sys
    from facedisk.cli import main

    for line in sys.stdin:
        rc = main(json.loads(line))
        print(json.dumps({{"rc": rc}}), flush=True)
        print("{_SEP}", file=sys.stderr, flush=True)
""")


def _run_reads(commands: list) -> list:
    """``(rc, stderr)`` of each command, run by ``main(argv)`` in a driver process (so that a crash
    cannot take the caller down with it; after a crash the rest run in a new driver)."""
    results, todo = [], list(commands)
    while todo:
        p = subprocess.run([sys.executable, "-c", _READ_DRIVER], input="".join(json.dumps(c) + "\n" for c in todo),
                           capture_output=True, text=True, cwd=ROOT, timeout=600)
        rcs = [json.loads(ln)["rc"] for ln in p.stdout.splitlines() if ln.startswith('{"rc"')]
        errs = p.stderr.split(_SEP)
        results += [(rc, errs[k]) for k, rc in enumerate(rcs)]
        if len(rcs) == len(todo):
            break
        results.append((p.returncode if p.returncode < 0 else 139, errs[len(rcs)] if len(errs) > len(rcs) else ""))
        todo = todo[len(rcs) + 1:]
    return results


def corrupt_bytes(world: World, tally: Tally, rng: random.Random, n: int, *, bundle: Path | None) -> None:
    """One flipped byte at a random offset of a session file, its journal, or a bundle; then a reader.

    Journal: 40 single-frame edits left in it by a 'crash'; after the flip, every edit but the one
    in the damaged bytes must be there. Session and bundle: the command works or refuses in one line.
    """
    from facedisk.capture import Session, Status

    src = world.root / "J.h5"
    shutil.copy(world.session, src)
    with Session.open(src, mode="r+") as s:  # a clean file, then 40 edits left in the journal
        pass
    s = Session.open(src, mode="r+")
    base = _bootstrap_shape()
    for k in range(40):
        s.set_landmarks(100 + k, base + k / 10, status=Status.MANUAL, source=f"e{k}")
    for name in ("_journal_fd", "_lock_fd"):
        os.close(getattr(s, name))
        setattr(s, name, None)
    s._closed = True
    tally.acknowledged += 40
    cases = []
    for i in range(n):
        kind = ("session", "journal", "bundle")[i % 3] if bundle is not None else ("session", "journal")[i % 2]
        d = world.root / f"c{i}"
        d.mkdir()
        if kind == "bundle":
            target = d / "B.h5"
            shutil.copy(bundle, target)
            argv = ["inspect", str(target)]
        else:
            shutil.copy(src, d / "S.h5")
            shutil.copy(src.with_name("J.h5.journal"), d / "S.h5.journal")
            target = d / ("S.h5" if kind == "session" else "S.h5.journal")
            argv = ["landmarks", "export", str(d / "S.h5"), "--npy", str(d / "x.npy")]
        data = bytearray(target.read_bytes())
        at = rng.randrange(len(data))
        data[at] ^= 1 << rng.randrange(8)
        target.write_bytes(bytes(data))
        cases.append((kind, d, at, argv))
        tally.case(f"corrupted byte: {kind}")
    results = _run_reads([c[3] for c in cases])
    for (kind, d, at, argv), (rc, err) in zip(cases, results):
        v = verdict(tally, f"{' '.join(argv[:2])} with byte {at} of the {kind} flipped", rc, err)
        if kind != "journal" or v != "ok":
            continue
        got = np.load(d / "x.npy")
        bad = [k for k in range(40) if not np.allclose(got[100 + k], base + k / 10, atol=1e-3)]
        if len(bad) > 1:
            tally.lost += len(bad) - 1
            tally.fail(f"journal byte {at}: edits {bad} lost (one damaged record may be)")
        tally.damaged_records += min(len(bad), 1)


# --------------------------------------------------------------------------- two writers, two names
def two_writers(world: World, tally: Tally, rng: random.Random, n: int) -> None:
    """``landmarks import`` through a symbolic link and through the real name at once: one lock, one file."""
    real = world.root / "W.h5"
    shutil.copy(world.session, real)
    link = world.root / "W-link.h5"
    link.symlink_to(real.name)
    acknowledged = {}
    for i in range(n):
        tally.case("two writers: link and real name")
        a = random_batch(world.root / f"wa{i}", rng, 6, range(N_FRAMES // 2))
        b = random_batch(world.root / f"wb{i}", rng, 6, range(N_FRAMES // 2, N_FRAMES))
        pa = start("landmarks", "import", link, "--pts", world.root / f"wa{i}", "--force")
        time.sleep(rng.uniform(0, 0.3))
        pb = start("landmarks", "import", real, "--pts", world.root / f"wb{i}", "--force")
        for p, batch in ((pa, a), (pb, b)):
            out, err = p.communicate(timeout=300)
            if verdict(tally, f"writer {i} through {'the link' if p is pa else 'the real name'}", p.returncode,
                       err) == "ok":
                tally.acknowledged += 1
                acknowledged.update(batch)
        if not link.is_symlink() or real.is_symlink():
            tally.fail(f"two writers {i}: the link was replaced by a file")
        lm, _, _ = read_session(real)
        for f, v in acknowledged.items():
            if not np.allclose(lm[f], v, atol=1e-3):
                tally.lost += 1
                tally.fail(f"two writers {i}: frame {f} lost acknowledged landmarks")
                break

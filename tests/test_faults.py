"""Fault injection (issue 16): no acknowledged write is lost, and the next command works or refuses in one line.

The scenarios live in ``_faults.py`` (``bench/bench_faults.py`` runs larger ones and prints the tally);
here each runs a few cases against one small world: the sample actor's first 200 frames and a session.
"""

from __future__ import annotations

import random
import sys
from pathlib import Path

import pytest

import _faults as F

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists() or sys.platform != "linux",
                                reason="the fault cases watch processes through Linux /proc")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    if not (F.SAMPLE / "sample_actor.mp4").is_file():
        pytest.skip(f"sample actor not found in {F.SAMPLE}")
    return F.make_world(tmp_path_factory.mktemp("faults"))


def _clean(tally: F.Tally):
    print(tally.line())
    assert tally.failures == [], "\n".join(tally.failures)
    assert tally.lost == 0 and tally.tracebacks == 0


def test_sigkill_import(world):
    t = F.Tally()
    F.kill_import(world, t, random.Random(9), 3)
    assert t.acknowledged >= 1  # the first run goes to the end
    _clean(t)


def test_sigkill_landmarks_import(world):
    t = F.Tally()
    F.kill_landmarks_import(world, t, random.Random(1), 4)
    assert t.cases == 4
    _clean(t)


def test_sigkill_annotate_edits(world):
    t = F.Tally()
    F.kill_annotate(world, t, random.Random(2), 2)
    assert t.acknowledged > 0  # the workstation did acknowledge edits between the kills
    _clean(t)


@pytest.mark.slow
def test_sigkill_track_with_workers(world):
    t = F.Tally()
    F.kill_track(world, t, random.Random(3), 2)
    _clean(t)


@pytest.mark.slow
def test_sigkill_build(world, drawn_bundle):
    t = F.Tally()
    F.kill_build(world, t, random.Random(4), 3, bundle=drawn_bundle)
    _clean(t)


def test_sigkill_db(world):
    t = F.Tally()
    F.kill_db(world, t, random.Random(5), 2)
    if t.cases == 0:
        pytest.skip("no 'facedisk db' command")
    _clean(t)


def test_disk_full(world):
    t = F.Tally()
    if not F.disk_full(world, t, random.Random(6), 4):
        pytest.skip("cannot mount a small tmpfs here (needs root); the injected ENOSPC tests cover the rest")
    _clean(t)


def test_corrupted_bytes(world, drawn_bundle):
    t = F.Tally()
    F.corrupt_bytes(world, t, random.Random(7), 30, bundle=drawn_bundle)
    assert t.cases == 30
    _clean(t)


def test_two_writers_through_a_link_and_the_real_name(world):
    t = F.Tally()
    F.two_writers(world, t, random.Random(8), 3)
    assert t.acknowledged >= 3
    _clean(t)

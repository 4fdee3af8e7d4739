"""Arguments as people type them: negative disk coordinates, validated numbers, one-line errors."""

from __future__ import annotations

import argparse

import pytest

from facedisk.cli import build_parser, main
from facedisk.cli._args import default_of, disk_path, disk_point, normalise_argv, positive_int


@pytest.mark.parametrize("argv, expected", [
    (["synth", "B.h5", "--at", "-0.5,0.5"], ["synth", "B.h5", "--at=-0.5,0.5"]),
    (["synth", "B.h5", "--at", "-.5,-1e-3"], ["synth", "B.h5", "--at=-.5,-1e-3"]),
    (["animate", "B.h5", "--path", "-0.9,0:0,-0.9;-1,1"], ["animate", "B.h5", "--path=-0.9,0:0,-0.9;-1,1"]),
    (["synth", "B.h5", "--at", "0.5,-0.5"], ["synth", "B.h5", "--at", "0.5,-0.5"]),  # argparse handles it
    (["synth", "B.h5", "--at=-0.5,0.5"], ["synth", "B.h5", "--at=-0.5,0.5"]),
    (["track", "S.h5", "--workers", "-h"], ["track", "S.h5", "--workers", "-h"]),  # an option stays one
    (["x", "--", "--at", "-1,1"], ["x", "--", "--at", "-1,1"]),
])
def test_normalise_argv_joins_negative_values(argv, expected):
    assert normalise_argv(argv) == expected


def test_negative_coordinates_parse_for_synth_animate_and_disk():
    p = build_parser()
    from facedisk.cli._main import parse

    assert parse(["synth", "B.h5", "--at", "-0.5,0.5", "--out", "f.png"]).at == (-0.5, 0.5)
    assert parse(["synth", "B.h5", "--at", "-0.5,-0.25", "--out", "f.png"]).at == (-0.5, -0.25)
    assert parse(["animate", "B.h5", "--path", "-0.9,0:0,-0.9:0.3,0.3", "--out", "c.gif"]).path == [
        (-0.9, 0.0), (0.0, -0.9), (0.3, 0.3)]
    assert parse(["disk", "B.h5", "--at", "-0.1,-0.2", "--path", "-0.5,0.5"]).path == [(-0.5, 0.5)]
    assert p.prog == "facedisk"


@pytest.mark.parametrize("argv, option", [
    (["synth", "B.h5", "--at", "0.1,0.2", "--out", "f.png", "--size", "0"], "--size"),
    (["synth", "B.h5", "--at", "0.1,0.2", "--out", "f.png", "--size", "-5"], "--size"),
    (["synth", "B.h5", "--at", "nan,0.2", "--out", "f.png"], "--at"),
    (["synth", "B.h5", "--at", "0.1", "--out", "f.png"], "--at"),
    (["animate", "B.h5", "--path", "0,0:1,0", "--out", "c.gif", "--fps", "nan"], "--fps"),
    (["animate", "B.h5", "--path", "0,0:1,0", "--out", "c.gif", "--fps", "0"], "--fps"),
    (["animate", "B.h5", "--path", "0,0:1,0", "--out", "c.gif", "--frames-per-segment", "0"],
     "--frames-per-segment"),
    (["animate", "B.h5", "--path", "0,0", "--out", "c.gif"], "--path"),
    (["synth", "B.h5", "--at", "0.1,0.2", "--out", "face.txt"], "--out"),
    (["animate", "B.h5", "--path", "0,0:1,0", "--out", "clip"], "--out"),
    (["track", "S.h5", "--workers", "0"], "--workers"),
    (["track", "S.h5", "--review", "-1"], "--review"),
    (["track", "S.h5", "--grow-rounds", "-1"], "--grow-rounds"),
    (["suggest", "S.h5", "--n", "0"], "--n"),
    (["report-track", "S.h5", "--out", "d", "--thumbnails", "-2"], "--thumbnails"),
    (["record", "--out", "s.h5", "--fps", "-30"], "--fps"),
    (["record", "--out", "s.h5", "--duration", "inf"], "--duration"),
    (["import", "v.mp4", "s.h5", "--fps", "0"], "--fps"),
    (["landmarks", "import", "s.h5", "--pts", "d", "--pts-origin", "nan"], "--pts-origin"),
    (["demo", "--workers", "0"], "--workers"),
    (["annotate", "s.h5", "--frame", "-1"], "--frame"),
    (["sample-actor", "--frames", "0"], "--frames"),
])
def test_bad_numbers_are_one_line_errors(argv, option, capsys):
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith(f"facedisk {argv[0]}") and f"argument {option}" in err[0] and "expected" in err[0]


def test_value_types():
    assert positive_int("3") == 3
    assert disk_point("-0.5,0.5") == (-0.5, 0.5)
    assert disk_path("0,0;-1,1") == [(0.0, 0.0), (-1.0, 1.0)]
    for bad in ("0", "-1", "1.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            positive_int(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="finite"):
        disk_point("inf,0")


def test_defaults_come_from_the_library_and_show_in_help(capsys):
    from facedisk.annotate import suggest_frames, track_session

    assert default_of(track_session, "n_review") == build_parser().parse_args(["track", "s.h5"]).review
    assert default_of(suggest_frames, "n") == build_parser().parse_args(["suggest", "s.h5"]).n
    assert default_of(track_session, "grow_rounds") == build_parser().parse_args(["track", "s.h5"]).grow_rounds == 2
    assert main(["track", "--help"]) == 0
    out = capsys.readouterr().out
    assert f"(default {default_of(track_session, 'n_review')})" in out and "%(default)" not in out
    with pytest.raises(TypeError):
        default_of(track_session, "session")


def test_synth_with_negative_coordinates_end_to_end(drawn_bundle, tmp_path, capsys):
    """The disk's left half is reachable the way a person types it, and gives another face."""
    import cv2

    faces = {}
    for at in ("-0.7,0.0", "0.7,0.0", "-0.5,-0.5"):
        out = tmp_path / f"f{at}.png"
        assert main(["synth", str(drawn_bundle), "--at", at, "--out", str(out), "--size", "64"]) == 0
        faces[at] = cv2.imread(str(out)).astype(float)
    assert "disk point -0.5,-0.5" in capsys.readouterr().out
    assert abs(faces["-0.7,0.0"] - faces["0.7,0.0"]).mean() > 1.0
    assert main(["animate", str(drawn_bundle), "--path", "-0.9,0:0,-0.9", "--frames-per-segment", "3",
                 "--size", "32", "--out", str(tmp_path / "c.gif")]) == 0
    assert (tmp_path / "c.gif").stat().st_size > 0

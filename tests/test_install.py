"""Install smoke tests: the packages import, and the CLI runs without Qt or napari."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import facedisk.cli as cli

ROOT = Path(__file__).resolve().parents[1]

# Modules that must never load for a command that shows no window.
GUI_MODULES = ("napari", "PyQt6", "PyQt5", "PySide6", "PySide2", "qtpy", "vispy", "magicgui")


@pytest.mark.parametrize("name", ["model", "capture", "annotate"])
def test_packages_import(name):
    module = importlib.import_module(name)
    assert module.__doc__


def test_public_names_resolve_without_heavy_imports():
    """Every name in ``__all__`` exists; none of them pulls in torch or Qt by being imported."""
    code = textwrap.dedent(
        """
        import sys, model, capture, annotate
        for pkg in (model, capture, annotate):
            assert pkg.__all__, pkg.__name__
            for name in pkg.__all__:
                getattr(pkg, name)
        heavy = sorted(m for m in ("torch", "kornia", "napari", "PyQt6", "qtpy", "vispy") if m in sys.modules)
        assert not heavy, heavy
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ))
    assert run.returncode == 0, run.stderr


def _blocked_env(tmp_path: Path) -> dict:
    """An environment whose ``sitecustomize`` makes any Qt/napari import fail loudly."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        textwrap.dedent(
            f"""
            import sys
            BLOCKED = {GUI_MODULES!r}
            class _Block:
                def find_spec(self, name, path=None, target=None):
                    if name.split('.')[0] in BLOCKED:
                        raise ImportError('blocked in test: ' + name)
                    return None
            sys.meta_path.insert(0, _Block())
            """
        )
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = str(site)
    env.pop("DISPLAY", None)
    return env


def _subcommands() -> list[str]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(sub.choices)


def test_cli_help_without_qt(tmp_path):
    env = _blocked_env(tmp_path)
    # The blocker itself works: importing napari fails in that environment.
    probe = subprocess.run([sys.executable, "-c", "import napari"], env=env, capture_output=True, text=True)
    assert probe.returncode != 0 and "blocked in test" in probe.stderr
    commands = _subcommands()
    assert {"import", "landmarks", "track", "build", "demo"} <= set(commands), commands
    for argv in [[]] + [[c] for c in commands]:
        run = subprocess.run(
            [sys.executable, "-m", "facedisk", *argv, "--help"],
            env=env, capture_output=True, text=True, timeout=120,
        )
        assert run.returncode == 0, (argv, run.stderr)
        assert "usage: facedisk" in run.stdout


def test_console_script_installed():
    exe = Path(sys.executable).with_name("facedisk")
    if not exe.exists():
        pytest.skip("facedisk console script not installed in this environment")
    run = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stdout.startswith("facedisk")


def test_cli_error_is_one_clear_line(tmp_path):
    """A bad video gives our one-line error naming the file, without FFmpeg/OpenCV log noise."""
    bad = tmp_path / "notes.mp4"
    bad.write_text("this is not a video\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENCV_")}
    run = subprocess.run([sys.executable, "-m", "facedisk", "import", str(bad), str(tmp_path / "s.h5")],
                         env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("facedisk import: error: ") and str(bad) in lines[0]
    assert not (tmp_path / "s.h5").exists()

"""Install tests: one ``facedisk`` namespace, a regular (wheel) install that runs the demo from any
folder, and a command line that runs without Qt or napari."""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import facedisk.cli as cli

ROOT = Path(__file__).resolve().parents[1]

# Modules that must never load for a command that shows no window.
GUI_MODULES = ("napari", "PyQt6", "PyQt5", "PySide6", "PySide2", "qtpy", "vispy", "magicgui")


@pytest.mark.parametrize("name", ["facedisk", "facedisk.model", "facedisk.capture", "facedisk.annotate",
                                  "facedisk.cli"])
def test_packages_import(name):
    module = importlib.import_module(name)
    assert module.__doc__
    assert module.__file__ is not None


def test_public_names_resolve_without_heavy_imports():
    """Every name in ``__all__`` exists; none of them pulls in torch or Qt by being imported."""
    code = textwrap.dedent(
        """
        import sys
        import facedisk
        from facedisk import annotate, capture, cli, model
        assert set(facedisk.__all__) >= {"model", "capture", "annotate", "cli", "__version__"}
        for pkg in (model, capture, annotate, cli):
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


def test_python_m_facedisk_and_version():
    """``python -m facedisk`` is the console script; ``--version`` comes from the package metadata."""
    from importlib.metadata import version

    run = subprocess.run([sys.executable, "-m", "facedisk", "--version"], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == f"facedisk {version('facedisk')}"


# --------------------------------------------------------------------------- a regular install

def _tracked_tree(dest: Path) -> Path:
    """A copy of the files git tracks or would track (what a clone has), to build the wheel from."""
    listing = ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"]
    files = subprocess.run(listing, cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def _fresh_venv(path: Path) -> Path:
    """A new virtual environment that sees this one's third-party packages but not its facedisk.

    The dependencies (torch, OpenCV, napari...) are made importable through a ``.pth`` line
    naming this environment's site-packages; ``.pth`` files inside that folder (the editable
    install's finder) are not processed from there, so only the wheel's facedisk is importable.
    """
    import sysconfig

    subprocess.run([sys.executable, "-m", "venv", str(path)], check=True, timeout=300)
    py = path / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (Path(site) / "_facedisk_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return py


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(wheel, python) of facedisk built as a wheel and installed non-editably into a fresh venv."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the wheel is built from the tracked files")
    base = tmp_path_factory.mktemp("install")
    tree = _tracked_tree(base / "tree")
    wheels = base / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(tree)],
                           capture_output=True, text=True, timeout=900)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = wheels.glob("facedisk-*.whl")
    py = _fresh_venv(base / "venv")
    inst = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", str(wheel)],
                          capture_output=True, text=True, timeout=600)
    assert inst.returncode == 0, inst.stderr[-3000:]
    return wheel, py


def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.pop("DISPLAY", None)
    return env


@pytest.mark.slow
def test_wheel_installs_one_package_with_its_data(installed):
    import zipfile

    wheel, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    name, version = wheel.name.split("-")[:2]
    assert top == {"facedisk", f"{name}-{version}.dist-info"}, top
    for need in ("facedisk/__init__.py", "facedisk/__main__.py", "facedisk/model/__init__.py",
                 "facedisk/model/__init__.pyi", "facedisk/cli/__init__.pyi",
                 "facedisk/capture/data/astronaut_ibug68.pts", "facedisk/annotate/napari.yaml",
                 "facedisk/sample_videos/sample_actor.mp4", "facedisk/sample_videos/sample_actor_truth.npz",
                 "facedisk/sample_videos/bootstrap/frame_00000.pts"):
        assert need in names, need
    assert not any(n.startswith(("facedisk/tests/", "facedisk/bench/", "facedisk/.venv")) for n in names)


@pytest.mark.slow
def test_installed_package_imports_and_old_names_do_not(installed, tmp_path):
    _, py = installed
    code = textwrap.dedent(
        """
        import importlib.metadata as md, pathlib, sys
        import facedisk, facedisk.model, facedisk.capture, facedisk.annotate
        assert "site-packages" in facedisk.__file__, facedisk.__file__
        from facedisk.cli._demo import shipped_sample
        assert (shipped_sample() / "sample_actor.mp4").is_file(), shipped_sample()
        (ep,) = [e for e in md.entry_points(group="napari.manifest") if e.name == "facedisk"]
        from importlib.resources import files
        pkg, _, name = ep.value.partition(":")
        assert (files(pkg) / name).is_file(), ep.value
        from facedisk.capture import get_scheme
        assert get_scheme("ibug68").n_points == 68
        for old in ("model", "capture", "annotate"):
            try:
                __import__(old)
            except ModuleNotFoundError:
                continue
            sys.exit(f"import {old} should fail outside a checkout")
        print("ok", facedisk.__version__)
        """
    )
    run = subprocess.run([str(py), "-c", code], cwd=tmp_path, env=_clean_env(), capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.startswith("ok ")


@pytest.mark.slow
def test_installed_demo_runs_from_another_folder(installed, short_sample, tmp_path):
    """``facedisk demo`` from a regular install, in a folder that is not the checkout, then a synth at a
    point with a negative coordinate, the way a person types it."""
    _, py = installed
    exe = py.with_name("facedisk")
    env = _clean_env()
    run = subprocess.run([str(exe), "demo", "--out", "out", "--sample", str(short_sample)], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    for name in ("session.h5", "bundle.h5", "face.png", "clip.mp4", "report/index.html"):
        assert (tmp_path / "out" / name).is_file(), name
    run = subprocess.run([str(py), "-m", "facedisk", "synth", "out/bundle.h5", "--at", "-0.5,0.5", "--out", "neg.png"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    import cv2

    face = cv2.imread(str(tmp_path / "neg.png"))
    assert face is not None and face.shape == (256, 256, 3) and face.std() > 5

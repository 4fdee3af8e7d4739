"""The house rules, checked on the source: dependencies point one way (model <- capture <- annotate
<- cli), no module reaches into another package's private names, and each room's ``__init__``
exports only names its modules define."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The rooms, lowest first: each may import only the rooms before it.
ROOMS = ("model", "capture", "annotate", "cli")


def _imports(path: Path):
    """(line, imported module) for every import in ``path``, relative imports made absolute."""
    room = path.parent.name
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ["facedisk", room][: 3 - node.level] if node.level <= 2 else []
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            yield node.lineno, mod
            for alias in node.names:  # from facedisk.model import _bundle
                yield node.lineno, f"{mod}.{alias.name}"


def _modules():
    for room in ROOMS:
        for path in sorted((ROOT / room).glob("*.py")):
            yield room, path


def test_the_rooms_exist():
    assert all((ROOT / room / "__init__.py").is_file() for room in ROOMS)
    assert len(list(_modules())) > 30


@pytest.mark.parametrize("room, path", list(_modules()), ids=lambda v: getattr(v, "name", v))
def test_dependencies_point_one_way_and_private_names_stay_home(room, path):
    allowed = set(ROOMS[: ROOMS.index(room) + 1])
    bad = []
    for line, mod in _imports(path):
        parts = mod.split(".")
        if parts[0] in ROOMS:
            bad.append(f"{path.name}:{line}: imports {mod} (write facedisk.{mod})")
            continue
        if parts[0] != "facedisk" or len(parts) < 2:
            continue
        other = parts[1]
        if other in ROOMS and other not in allowed:
            bad.append(f"{path.name}:{line}: {room} imports {mod} ({other} sits above {room})")
        if other in ROOMS and other != room and any(p.startswith("_") for p in parts[2:]):
            bad.append(f"{path.name}:{line}: {room} reaches into {mod}, a private name of facedisk.{other}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("room", ROOMS)
def test_exports_resolve_to_their_own_room(room):
    pkg = importlib.import_module(f"facedisk.{room}")
    for name in pkg.__all__:
        obj = getattr(pkg, name)
        home = getattr(obj, "__module__", None) or pkg.__name__
        assert home.startswith(f"facedisk.{room}"), f"facedisk.{room}.{name} is defined in {home}"

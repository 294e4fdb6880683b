"""The house rules of the package tree (README "Map of the house"), checked on every import.

Every ``import``/``from ... import`` in every module is read with :mod:`ast` (function-level
imports included: a lazy import is still a dependency), and each package may only reach the
packages its rule allows. The rule that matters most: the method (``core``) is pure and
knows nothing of how frames arrive or setpoints leave, and nothing that flies imports the
simulator.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[2] / "streetnavd"

#: Top-level names of streetnavd: sub-packages by role and the shared modules beside them.
SHARED = {"errors", "log", "progress", "schema", "mission", "config"}

#: For each package, the streetnavd parts it must never import.
FORBIDDEN: dict[str, set[str]] = {
    # The method: pure computation on arrays and the mission's types.
    "core": {"onboard", "sim", "mavlink", "logs", "analysis", "planning", "commands", "cli", *SHARED},
    # What flies: never the simulator, the analysis, the planning tools or the commands.
    "onboard": {"sim", "analysis", "planning", "commands", "cli"},
    "mavlink": {"onboard", "sim", "analysis", "planning", "commands", "cli", "logs"},
    "logs": {"onboard", "sim", "analysis", "planning", "commands", "cli"},
    "analysis": {"onboard", "sim", "mavlink", "logs", "planning", "commands", "cli"},
    "planning": {"onboard", "sim", "mavlink", "logs", "analysis", "commands", "cli"},
    "sim": {"commands", "cli", "planning"},
    # Loading files is not allowed to reach into the daemon or the simulator either.
    "mission": {"onboard", "sim", "mavlink", "logs", "analysis", "planning", "commands", "cli"},
    "config": {"sim", "analysis", "planning", "commands", "cli", "logs"},
}


def _streetnavd_imports(path: Path) -> list[tuple[int, str]]:
    """(line, second-level name) of every streetnavd import in ``path``: 'core' for streetnavd.core.x."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] if node.module != "streetnavd" else [f"streetnavd.{a.name}" for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            raise AssertionError(f"{path}:{node.lineno}: relative import; the house uses absolute ones")
        for name in names:
            parts = name.split(".")
            if parts[0] == "streetnavd" and len(parts) > 1:
                found.append((node.lineno, parts[1]))
    return found


def _role(path: Path, package_dir: Path) -> str:
    rel = path.relative_to(package_dir)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def violations(package_dir: Path = PACKAGE_DIR) -> list[str]:
    out = []
    for path in sorted(package_dir.rglob("*.py")):
        role = _role(path, package_dir)
        forbidden = FORBIDDEN.get(role, set())
        for line, target in _streetnavd_imports(path):
            if target in forbidden and target != role:
                out.append(f"{path.relative_to(package_dir.parent)}:{line}: {role} imports streetnavd.{target}")
    return out


def test_the_house_rules_hold():
    assert violations() == []


def test_every_role_is_a_package_that_exists():
    for role in FORBIDDEN:
        assert (PACKAGE_DIR / role).is_dir() or (PACKAGE_DIR / f"{role}.py").is_file(), role


@pytest.mark.parametrize(("role", "bad_import"), [
    ("core", "from streetnavd.mission import load_mission"),
    ("core", "import streetnavd.onboard.daemon"),
    ("onboard", "from streetnavd.sim.render import Renderer"),
    ("logs", "    from streetnavd.onboard.daemon import DaemonCore  # lazy, still a dependency"),
])
def test_a_wrong_import_is_caught(tmp_path, role, bad_import):
    """The checker itself can fail: a copy of the tree with one wrong import breaks the rule."""
    pkg = tmp_path / "streetnavd"
    (pkg / role).mkdir(parents=True)
    body = f"def f():\n{bad_import}\n" if bad_import.startswith(" ") else f"{bad_import}\n"
    (pkg / role / "bad.py").write_text(body)
    found = violations(pkg)
    assert len(found) == 1
    assert found[0].startswith(f"streetnavd/{role}/bad.py:")

"""Import rules of the architecture (issue 14), read from the source by its AST:

- ``controllers/`` (pure math) imports nothing from ``rig/``;
- the loop core (``CORE_MODULES``) imports no bus, clock, socket, subprocess or file code,
  neither itself nor through the project modules it imports.

Every import counts, in functions too (they run when called), except those under
``if TYPE_CHECKING:`` (never run).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("rig", "controllers")

# The pure loop core: inputs and the time in, frames to send / events out. Update this list
# when the core moves (the test fails on a listed module that does not exist).
CORE_MODULES = ("rig.loop.core", "rig.loop.safety", "rig.loop.sample")

# name -> what it is; a module is forbidden if it is one of these or inside one
FORBIDDEN = {
    "can": "bus", "rig.bus": "bus", "rig.bus.faults": "bus", "rig.plant.process": "bus",
    "time": "clock", "datetime": "clock", "rig.loop.rt": "clock",
    "socket": "socket", "select": "socket", "selectors": "socket",
    "subprocess": "subprocess", "multiprocessing": "subprocess",
    "os": "file", "io": "file", "pathlib": "file", "shutil": "file", "tempfile": "file", "mmap": "file",
    "mcap": "file", "rig.logs": "file",
}
FORBIDDEN_CALLS = {"open": "file", "__import__": "dynamic import"}

# A package's __init__ runs for any of its submodules, so it is not followed as an import:
# rig/__init__.py builds DBC_PATH with pathlib (no file is read) beside CORNERS.
NOT_FOLLOWED = {"rig", "controllers"}


def _module_path(root: Path, name: str) -> Path | None:
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_nodes(tree: ast.AST):
    """Every node except the bodies of ``if TYPE_CHECKING:`` blocks."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _imports(path: Path, name: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import the module ``name`` at ``path`` runs;
    for ``from X import a`` both X and X.a (a may be a submodule); import_module("X") too."""
    package = _package_of(name, path)
    out: list[tuple[int, str]] = []
    for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{alias.name}") for alias in node.names if alias.name != "*"]
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "import_module" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.append((node.lineno, node.args[0].value))
    return out


def _calls(path: Path) -> list[tuple[int, str]]:
    """(line, name) of the calls of FORBIDDEN_CALLS builtins."""
    return [(node.lineno, node.func.id) for node in _runtime_nodes(ast.parse(path.read_text(), str(path)))
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in FORBIDDEN_CALLS]


def _within(name: str, top: str) -> bool:
    return name == top or name.startswith(top + ".")


def controllers_violations(root: Path) -> list[str]:
    """Imports of rig by any module under root/controllers."""
    bad = []
    for path in sorted((root / "controllers").rglob("*.py")):
        rel = path.relative_to(root)
        name = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
        bad += [f"{rel}:{line} imports {mod}" for line, mod in _imports(path, name) if _within(mod, "rig")]
    return bad


def core_violations(root: Path, start: str) -> list[str]:
    """Forbidden imports and calls of the module ``start`` and of the project modules it
    imports, followed to the end."""
    bad: list[str] = []
    seen: set[str] = set()
    todo = [(start, start)]
    while todo:
        name, via = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = _module_path(root, name)
        if path is None:
            continue  # X.a of "from X import a" where a is a name, not a module
        rel = path.relative_to(root).as_posix()
        chain = "" if name == start else f" (through {via})"
        for line, mod in _imports(path, name):
            kinds = [kind for top, kind in FORBIDDEN.items() if _within(mod, top)]
            if kinds:
                bad.append(f"{rel}:{line} imports {mod} ({kinds[0]} code){chain}")
            elif mod.split(".")[0] in PROJECT and mod not in NOT_FOLLOWED:
                todo.append((mod, name))
        bad += [f"{rel}:{line} calls {fn}() ({FORBIDDEN_CALLS[fn]}){chain}" for line, fn in _calls(path)]
    return sorted(bad)


def test_controllers_import_nothing_from_rig():
    assert len(list((ROOT / "controllers").rglob("*.py"))) > 10, "controllers/ not found"
    bad = controllers_violations(ROOT)
    assert not bad, "controllers/ must not import rig/:\n" + "\n".join(bad)


@pytest.mark.parametrize("module", CORE_MODULES)
def test_loop_core_imports_no_bus_clock_or_file_code(module):
    assert _module_path(ROOT, module) is not None, f"{module} is gone: update CORE_MODULES to the loop core's modules"
    bad = core_violations(ROOT, module)
    assert not bad, f"the loop core ({module}) must not use bus, clock or file code:\n" + "\n".join(bad)


def test_the_rules_catch_violations(tmp_path):
    """On a small tree: a core module reaching time (in a function) and open() through a
    helper, an import under TYPE_CHECKING (allowed), a relative import of rig.bus, and a
    controllers module importing rig in a function."""
    (tmp_path / "rig" / "loop").mkdir(parents=True)
    (tmp_path / "controllers").mkdir()
    files = {
        "rig/__init__.py": "from pathlib import Path\n",
        "rig/loop/core.py": "from rig import helper\nfrom . import typed\n",
        "rig/loop/sample.py": "import can\nfrom rig.logs.history import RunHistory\n",
        "rig/helper.py": "def f():\n    import time\n    return open('x')\n",
        "rig/typed.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import socket\n",
        "rig/relative.py": "from .bus import vbus\n",
        "controllers/__init__.py": "",
        "controllers/law.py": "import math\n\ndef f():\n    from rig.wire.codec import Codec\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert core_violations(tmp_path, "rig.loop.core") == [
        "rig/helper.py:2 imports time (clock code) (through rig.loop.core)",
        "rig/helper.py:3 calls open() (file) (through rig.loop.core)",
    ]
    assert core_violations(tmp_path, "rig.loop.sample") == [
        "rig/loop/sample.py:1 imports can (bus code)",
        "rig/loop/sample.py:2 imports rig.logs.history (file code)",
        "rig/loop/sample.py:2 imports rig.logs.history.RunHistory (file code)",
    ]
    assert core_violations(tmp_path, "rig.typed") == []
    assert core_violations(tmp_path, "rig.relative") == ["rig/relative.py:1 imports rig.bus (bus code)",
                                                         "rig/relative.py:1 imports rig.bus.vbus (bus code)"]
    assert controllers_violations(tmp_path) == ["controllers/law.py:4 imports rig.wire.codec",
                                                "controllers/law.py:4 imports rig.wire.codec.Codec"]

"""Architecture of ductopus_ros/core/ (fast, no ROS): what the core modules may import.

Imports are read with ``ast`` (every import statement, also those inside functions), relative
imports resolved against the importing module's package. Two rules:

* nothing under ``core/`` imports ``rclpy`` or a ROS-side module of the package;
* between the core subpackages, the import direction of ``ALLOWED`` - the same table each
  subpackage's ``__init__`` docstring states on its "May import:" line (checked too).

The checker functions are also run on small sources that break each rule, so every rule is seen
to fail.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "ductopus_ros" / "core"

#: ROS-side code that core/ must not import (module prefixes)
FORBIDDEN = ("rclpy", "ductopus_ros.nodes", "ductopus_ros.tools", "ductopus_ros.bench",
             "ductopus_ros.names", "ductopus_ros.node_util", "ductopus_ros.lean_executor")

#: core subpackage -> the other core subpackages it may import
ALLOWED: dict[str, frozenset[str]] = {
    "util": frozenset(),
    "allocation": frozenset({"util"}),
    "mocap": frozenset({"util"}),
    "mavlink": frozenset({"util"}),
    "payload": frozenset({"util"}),
    "recording": frozenset({"util"}),
    "control": frozenset({"util", "allocation"}),
    "sim": frozenset({"util", "control", "allocation", "payload", "mocap", "mavlink", "recording",
                      "offline"}),
    "offline": frozenset({"util", "control", "allocation", "payload", "mocap", "mavlink",
                          "recording", "sim"}),
}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in source; ``from a import b`` gives a.b too."""
    package = module if is_package else module.rpartition(".")[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                if not base or node.level - 1 >= len(package.split(".")):
                    raise ValueError(f"{module}:{node.lineno}: relative import beyond the top package")
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((node.lineno, target))
            out += [(node.lineno, f"{target}.{a.name}") for a in node.names if a.name != "*"]
    return out


def subpackage_of(module: str) -> str | None:
    """The core subpackage a module name is in (None: not under ductopus_ros.core.<sub>)."""
    parts = module.split(".")
    if parts[:2] == ["ductopus_ros", "core"] and len(parts) >= 3:
        return parts[2]
    return None


def forbidden_imports(source: str, module: str, is_package: bool = False) -> list[str]:
    return [f"{module}:{line} imports {name}"
            for line, name in imported_modules(source, module, is_package)
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN)]


def direction_violations(source: str, module: str, is_package: bool = False) -> list[str]:
    mine = subpackage_of(module)
    allowed = ALLOWED.get(mine, frozenset()) if mine else frozenset()
    bad = []
    for line, name in imported_modules(source, module, is_package):
        theirs = subpackage_of(name)
        if theirs is not None and theirs != mine and theirs not in allowed:
            bad.append(f"{module}:{line} ({mine or 'core'}) imports {name} ({theirs})")
    return bad


def core_files() -> list[Path]:
    return sorted(CORE.rglob("*.py"))


def _check_all(check) -> list[str]:
    problems: list[str] = []
    for path in core_files():
        problems += check(path.read_text(), module_name(path), path.name == "__init__.py")
    return problems


def test_core_has_modules_to_check():
    assert len(core_files()) > 30 and (CORE / "util" / "params.py").is_file()


def test_core_imports_no_ros_side_code():
    problems = _check_all(forbidden_imports)
    assert not problems, "core/ must not import ROS-side code:\n" + "\n".join(problems)


def test_core_subpackages_import_only_what_they_may():
    problems = _check_all(direction_violations)
    assert not problems, "import direction between core subpackages broken:\n" + "\n".join(problems)


def test_every_core_module_is_in_a_listed_subpackage():
    loose = [p.name for p in CORE.glob("*.py") if p.name != "__init__.py"]
    assert not loose, f"modules directly in core/ (put them in a subpackage): {loose}"
    subs = sorted(p.name for p in CORE.iterdir() if p.is_dir() and p.name != "__pycache__")
    assert subs == sorted(ALLOWED), f"core subpackages {subs} vs the table {sorted(ALLOWED)}"
    for sub in subs:
        assert (CORE / sub / "__init__.py").is_file(), f"core/{sub}/ has no __init__.py"
        nested = [p for p in (CORE / sub).iterdir() if p.is_dir() and p.name != "__pycache__"]
        assert not nested, f"core/{sub}/ has subfolders {nested}: give them a row in ALLOWED"


def docstring_allows(sub: str, doc: str) -> frozenset[str]:
    """The subpackages an ``__init__`` docstring's "May import:" paragraph names."""
    m = re.search(r"May import:(.*?)(?:\n\s*\n|\Z)", doc, re.S)
    assert m, f"core/{sub}/__init__.py: the docstring has no 'May import:' paragraph"
    text = m.group(1)
    if "every other" in text:
        return frozenset(ALLOWED) - {sub} - set(re.findall(r"except ``(\w+)``", text))
    return frozenset(re.findall(r"``core\.(\w+)``", text))


@pytest.mark.parametrize("sub", sorted(ALLOWED))
def test_init_docstring_states_the_same_allowed_imports(sub):
    init = CORE / sub / "__init__.py"
    tree = ast.parse(init.read_text())
    doc = ast.get_docstring(tree)
    assert doc, f"core/{sub}/__init__.py has no docstring saying what it owns and may import"
    assert docstring_allows(sub, doc) == ALLOWED[sub], (
        f"core/{sub}/__init__.py allows {sorted(docstring_allows(sub, doc))}, "
        f"test/test_layout.py ALLOWED[{sub!r}] = {sorted(ALLOWED[sub])}")
    # no re-export magic: an __init__ is its docstring (and at most a __future__ import)
    body = [n for n in tree.body[1:]
            if not (isinstance(n, ast.ImportFrom) and n.module == "__future__")]
    assert not body, f"core/{sub}/__init__.py has code besides its docstring"


# --- the checkers fail where they should ---------------------------------------------------------

@pytest.mark.parametrize("source", [
    "import rclpy\n",
    "from rclpy.node import Node\n",
    "def f():\n    import rclpy.time\n",
    "from ductopus_ros import names\n",
    "from ductopus_ros.node_util import run\n",
    "from ... import lean_executor\n",
    "from ...nodes import sim\n",
    "from ...tools.identify import main\n",
    "import ductopus_ros.bench.control\n",
])
def test_forbidden_import_checker_flags_ros_side_imports(source):
    assert forbidden_imports(source, "ductopus_ros.core.util.params")


def test_forbidden_import_checker_passes_core_and_libraries():
    src = "import numpy as np\nfrom ..util import frames\nfrom ductopus_ros.core.util.params import spec\n"
    assert not forbidden_imports(src, "ductopus_ros.core.control.eso")


@pytest.mark.parametrize("module,source", [
    ("ductopus_ros.core.util.frames", "from ..control.eso import wrap\n"),
    ("ductopus_ros.core.mocap.natnet", "from ductopus_ros.core.sim import dynamics\n"),
    ("ductopus_ros.core.allocation.actuator_model", "def f():\n    from ..control import pid\n"),
    ("ductopus_ros.core.payload.attachment", "from .. import allocation\n"),
    ("ductopus_ros.core.control.eso", "import ductopus_ros.core.payload.slot_manager\n"),
    ("ductopus_ros.core.util", "from ..recording import rosbag2\n"),
])
def test_direction_checker_flags_upward_imports(module, source):
    assert direction_violations(source, module, is_package=module.endswith(".util"))


def test_direction_checker_passes_allowed_and_same_package_imports():
    assert not direction_violations("from .ladrc import LadrcAxis\nfrom ..util import frames\n"
                                    "from ..allocation.actuator_allocator import Allocator\n",
                                    "ductopus_ros.core.control.attitude_controller")
    assert not direction_violations("from ..control import attitude_controller\n",
                                    "ductopus_ros.core.sim.sim")


def test_docstring_parser_reads_lists_and_every_other():
    assert docstring_allows("control", "X.\n\nMay import: ``core.util``, ``core.allocation``.\n") \
        == {"util", "allocation"}
    assert docstring_allows("sim", "May import: every other ``core`` subpackage.") \
        == frozenset(ALLOWED) - {"sim"}
    assert docstring_allows("util", "May import: no other ``core`` subpackage.") == frozenset()

"""The architecture rules of docs/architecture.md, checked on the source."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PURE = ["rover_hil/physics", "rover_hil/control", "rover_hil/estimation"]
# Modules whose import means I/O, concurrency or a clock.
IMPURE_MODULES = {
    "asyncio",
    "time",
    "socket",
    "serial",
    "can",
    "canopen",
    "threading",
    "os",
    "subprocess",
    "datetime",
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_pure_core_has_no_io_or_clock_imports() -> None:
    offenders = []
    for folder in PURE:
        for f in (ROOT / folder).rglob("*.py"):
            for name in _imports(f):
                if name.split(".")[0] in IMPURE_MODULES:
                    offenders.append(f"{f.relative_to(ROOT)} imports {name}")
    assert offenders == []


def test_core_and_drivers_never_import_the_simulator() -> None:
    offenders = []
    for folder in ["rover_hil", "drivers"]:
        for f in (ROOT / folder).rglob("*.py"):
            for name in _imports(f):
                if name.split(".")[0] == "firmware_sim":
                    offenders.append(f"{f.relative_to(ROOT)} imports {name}")
    assert offenders == []

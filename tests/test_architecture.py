"""The architecture rules of docs/architecture.md, checked on the source."""

from __future__ import annotations

import ast
import dataclasses
import functools
import gc
import inspect
import re
import typing
from pathlib import Path

import pytest

from rover_hil import config, sections, sim_sections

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


@functools.cache  # each check walks the closure of every file: parse each file once
def _imports(path: Path) -> frozenset[str]:
    """The modules a file imports when it runs (imports under `if TYPE_CHECKING:` excluded);
    `from pkg import name` yields `pkg.name` too, which _project_module drops if no module."""
    tree = ast.parse(path.read_text())
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    names: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return frozenset(names)


PROJECT = ("rover_hil", "drivers", "firmware_sim")


def _project_file(name: str) -> Path | None:
    """The file of project module `name` (None for a third-party one or a non-module name)."""
    if name.split(".")[0] not in PROJECT:
        return None
    base = ROOT.joinpath(*name.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _closure(path: Path) -> dict[str, set[str]]:
    """Every project module importing `path` runs (itself, what it imports, what those import,
    and the packages on the way), each with its direct imports."""
    out: dict[str, set[str]] = {}
    todo = [_module_name(path)]
    while todo:
        name = todo.pop()
        f = _project_file(name)
        if name in out or f is None:
            continue
        out[name] = {n for n in _imports(f) if _project_file(n) or n.split(".")[0] not in PROJECT}
        parts = name.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # the packages
        todo.extend(n for n in out[name] if _project_file(n))
    return out


def _reaches(path: Path) -> set[str]:
    """Every module (project or not) that importing `path` imports, directly or through
    project modules."""
    closure = _closure(path)
    reached = set(closure)
    for imports in closure.values():
        reached |= imports
    return reached


def _py_files(*folders: str) -> list[Path]:
    return sorted(f for folder in folders for f in (ROOT / folder).rglob("*.py"))


# What the pure core may reach besides itself: the config sections it is given (dataclasses,
# no file reading) and their generic field validator.
CORE_MAY_REACH = {"rover_hil", "rover_hil.sections", "rover_hil.validate"}


def test_pure_core_has_no_io_or_clock_imports() -> None:
    """Through every project module it imports, too: the core reaches no I/O, clock or
    concurrency module, and of the project only itself and the config sections."""
    offenders = []
    for f in _py_files(*PURE):
        for name in sorted(_reaches(f)):
            top = name.split(".")[0]
            if top in IMPURE_MODULES:
                offenders.append(f"{f.relative_to(ROOT)} reaches {name}")
            elif top in PROJECT and name not in CORE_MAY_REACH:
                if not any(name.startswith(p.replace("/", ".")) for p in PURE):
                    offenders.append(f"{f.relative_to(ROOT)} reaches {name}")
    assert offenders == []


def test_the_transitive_import_check_can_fail() -> None:
    """What a module reaches includes what its project imports import: the loader reaches yaml
    through yaml_files and the simulator's sections, the bridge asyncio and the controllers."""
    reached = _reaches(ROOT / "rover_hil/config.py")
    assert {"yaml", "rover_hil.yaml_files", "rover_hil.sim_sections"} <= reached
    reached = _reaches(ROOT / "rover_hil/runtime/bridge.py")
    assert {"asyncio", "rover_hil.config", "rover_hil.control.controllers"} <= reached
    assert "yaml" not in _reaches(ROOT / "rover_hil/sections.py")


def test_core_and_drivers_never_import_the_simulator() -> None:
    offenders = []
    for f in _py_files("rover_hil", "drivers"):
        for name in _reaches(f):
            if name.split(".")[0] == "firmware_sim":
                offenders.append(f"{f.relative_to(ROOT)} reaches {name}")
    assert offenders == []


# Words that name the simulator (or its config) in code, comments and docstrings alike:
# "simulated" (simulated time) is about the clock, not the simulator, and passes.
SIMULATOR_WORDS = re.compile(r"firmware.?sim|simulators?\b|\bsim\b|\bsim_\w+|\w+_sim\b", re.I)


# The summary's map from simulated (lockstep) time to the wall clock: about the clock.
CLOCK_WORDS = {"sim_to_wall", "sim-to-wall"}


def _simulator_words(line: str) -> list[str]:
    line = re.sub("|".join(CLOCK_WORDS), "", line)
    return [m.group(0) for m in SIMULATOR_WORDS.finditer(line)]


def test_runtime_never_names_the_simulator() -> None:
    """rover_hil/runtime talks to a RoverIO and never knows what is at its far end: it
    names neither the simulator nor its config (the builders of rover_hil/backends.py do)."""
    offenders = []
    for f in sorted((ROOT / "rover_hil/runtime").rglob("*.py")):
        for n, line in enumerate(f.read_text().splitlines(), start=1):
            for word in _simulator_words(line):
                offenders.append(f"{f.relative_to(ROOT)}:{n}: {word!r} in {line.strip()}")
    assert offenders == []


def test_the_simulator_word_check_can_fail() -> None:
    for text in ("cfg.sim.plant", "builtin_sim = True", "sim_link_dir", "the simulator", "sim"):
        assert _simulator_words(text), text
    for text in ("simulated time", "lockstep", "similar", "simple", 'm.get("sim_to_wall")'):
        assert not _simulator_words(text), text


# --------------------------------------------------------------------------- one deadline mechanism
DEADLINES_HOME = {"rover_hil/runtime/loops.py", "rover_hil/runtime/timerfd.py"}
# What a wall-clock deadline loop of its own would need: the timerfd, or skip counting.
DEADLINE_CODE = re.compile(r"\bopen_timer\(|\.sleep_until\(|\boverruns\s*\+=")


def _deadline_code(text: str) -> list[str]:
    return [m.group(0) for m in DEADLINE_CODE.finditer(text)]


def test_one_real_time_deadline_mechanism() -> None:
    """Periodic loops on the wall clock wait on rover_hil.runtime.loops.Deadlines (the
    real-time scheduler's loops and the bench's SYNC): no module keeps deadlines of its own."""
    offenders = []
    for folder in ("rover_hil", "drivers", "firmware_sim"):
        for f in _py_files(folder):
            rel = str(f.relative_to(ROOT))
            if rel not in DEADLINES_HOME and _deadline_code(f.read_text()):
                offenders.append(f"{rel}: {_deadline_code(f.read_text())}")
    assert offenders == []
    assert "Deadlines" in (ROOT / "rover_hil/bench/procedure.py").read_text()


def test_the_deadline_check_can_fail() -> None:
    # the bench's former ticker counted its own skips
    assert _deadline_code("                self.overruns += missed")
    assert _deadline_code("timer = open_timer()") and _deadline_code("await t.sleep_until(d)")
    assert not _deadline_code("stats.overrun_bytes += 3")


def test_runtime_never_imports_the_commands() -> None:
    """The CLI wires the runtime, never the other way round (no import cycle)."""
    offenders = []
    for f in _py_files("rover_hil/runtime"):
        for name in _reaches(f):
            if name.startswith("rover_hil.commands") or name == "rover_hil.cli":
                offenders.append(f"{f.relative_to(ROOT)} reaches {name}")
    assert offenders == []


# --------------------------------------------------------------------------- config reach
def _sim_types() -> set[type]:
    """The config dataclasses only the simulator's sections use (Config.sim and below)."""
    hints = typing.get_type_hints(config.Config)
    return _reachable({hints["sim"]}) | {config.Config}


def _reachable(types: set[type]) -> set[type]:
    out: set[type] = set()
    todo = list(types)
    while todo:
        t = todo.pop()
        for arg in typing.get_args(t) or (t,):
            if dataclasses.is_dataclass(arg) and arg not in out:
                out.add(arg)
                todo.extend(typing.get_type_hints(arg).values())
            elif typing.get_args(arg):
                todo.append(arg)
    return out


def _config_types_of(module: object) -> set[type]:
    """Every config dataclass the public functions and classes of `module` take, and what
    those reach."""
    found: set[type] = set()
    for _, obj in inspect.getmembers(module):
        if getattr(obj, "__module__", None) != module.__name__:  # type: ignore[attr-defined]
            continue
        fns = [obj.__init__] if inspect.isclass(obj) else [obj] if inspect.isfunction(obj) else []
        for fn in fns:
            try:
                hints = typing.get_type_hints(fn)
            except (NameError, TypeError):
                continue
            found |= _reachable({h for k, h in hints.items() if k != "return"})
    return found & set(_all_config_types())


def _all_config_types() -> list[type]:
    return [
        t
        for module in (config, sections, sim_sections)
        for _, t in inspect.getmembers(module, inspect.isclass)
        if dataclasses.is_dataclass(t)
    ]


CORE_MODULES = [
    "rover_hil.control.controllers",
    "rover_hil.control.feedback",
    "rover_hil.control.feedforward",
    "rover_hil.estimation.estimator",
    "rover_hil.estimation.visual_odometry",
]


@pytest.mark.parametrize("name", CORE_MODULES)
def test_control_and_estimation_cannot_reach_the_simulators_config(name: str) -> None:
    """What a controller or the estimator is given (by type) leads to no section of the
    simulator's and not to the whole Config."""
    import importlib

    module = importlib.import_module(name)
    assert _config_types_of(module) & _sim_types() == set()


def test_the_reach_check_can_fail() -> None:
    # A function taking the whole Config reaches sim.plant (the simulated slope).
    import types

    fake = types.ModuleType("fake_core")

    def make(cfg: config.Config) -> None: ...

    make.__module__ = "fake_core"
    fake.make = make  # type: ignore[attr-defined]
    assert sim_sections.Plant in _config_types_of(fake) & _sim_types()


def _referents(root: object) -> list[object]:
    """Every object reachable from `root` (instances, containers, bound methods)."""
    seen: dict[int, object] = {}
    todo = [root]
    while todo:
        o = todo.pop()
        if id(o) in seen or isinstance(o, type | type(inspect) | type(len)):
            continue
        seen[id(o)] = o
        todo.extend(gc.get_referents(o))
    return list(seen.values())


@pytest.mark.parametrize("mode", ["feedback", "feedforward", "merged", "none"])
def test_a_controller_holds_no_simulator_section(mode: str) -> None:
    """Built as the runtime builds it, no controller can reach cfg.sim, cfg.sim_soil or the
    Config itself, even when the simulated sand is another soil than the believed one."""
    from rover_hil.control.controllers import make_controller

    cfg = config.load(soil="toyoura", sim_soil="toyoura-dense")
    ctl = make_controller(mode, cfg.controller())
    held = {id(o) for o in _referents(ctl)}
    forbidden = {"Config": cfg, "sim": cfg.sim, "sim_soil": cfg.sim_soil, "plant": cfg.sim.plant}
    assert [k for k, o in forbidden.items() if id(o) in held] == []
    assert id(cfg.soil) in held  # the walk does see what the controller holds


def test_the_estimator_holds_no_simulator_section() -> None:
    from rover_hil.estimation.estimator import Estimator

    cfg = config.load(sim_soil="toyoura-dense")
    est = Estimator(cfg.rover, params=cfg.control.estimator)
    held = {id(o) for o in _referents(est)}
    assert not {id(cfg), id(cfg.sim), id(cfg.sim_soil), id(cfg.sim.plant)} & held
    assert id(cfg.rover) in held


# --------------------------------------------------------------------------- the whiteboard
BOARD = ROOT / "docs/architecture.md"
ON_THE_BOARD = ["rover_hil/runtime", "drivers", "firmware_sim"]


def _board_names() -> set[str]:
    """Module paths the board names, `rover_hil/config.py, sections.py` lists expanded."""
    names: set[str] = set()
    for row in re.findall(r"^\| (`[^|]*`) \|", BOARD.read_text(), flags=re.M):
        cells = re.findall(r"`([^`]+\.py)`", row)
        folder = cells[0].rsplit("/", 1)[0] if cells and "/" in cells[0] else ""
        names.update(c if "/" in c else f"{folder}/{c}" for c in cells)
    return names


def test_the_whiteboard_names_every_module_of_the_wiring_layer_and_the_far_end() -> None:
    on_board = _board_names()
    modules = {
        str(f.relative_to(ROOT))
        for folder in ON_THE_BOARD
        for f in (ROOT / folder).glob("*.py")
        if f.name != "__init__.py"
    }
    modules |= {
        str(f.relative_to(ROOT))
        for f in (ROOT / "rover_hil").glob("*.py")
        if f.name != "__init__.py"
    }
    assert sorted(modules - on_board) == []  # a module the board does not show
    assert sorted(n for n in on_board if not (ROOT / n).is_file()) == []  # gone from the code

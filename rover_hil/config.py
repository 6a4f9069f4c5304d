"""Configuration: the folder config/ loaded into one validated Config.

Every constant the code uses lives in one file of config/. This module knows which file
fills which section (rover_hil/sections.py for the bridge's, rover_hil/sim_sections.py for
the simulator's), applies --set overrides, picks the soils and the bus profile and checks
what spans files. Reading is rover_hil/yaml_files.py, checking rover_hil/validate.py: every
fault is a ConfigError with one line naming the file and key, which the CLI turns into exit
code 2.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rover_hil.jsonable import jsonable
from rover_hil.sections import (
    BusConfig,
    ControlConfig,
    ControllerConfig,
    DrivesConfig,
    Loops,
    RoverConfig,
    SensorsConfig,
    SoilConfig,
)
from rover_hil.sim_sections import SimConfig
from rover_hil.validate import ConfigError, build, describe
from rover_hil.yaml_files import display_path, parse_value, read_yaml

DEFAULT_CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
log = logging.getLogger(__name__)

# Keys an earlier version wrote into a run directory's config.yaml that this one no longer
# has, and why; from_dict drops them so that older runs still open (replay, report).
RETIRED_KEYS: dict[tuple[str, ...], str] = {
    ("control", "safety", key): "lockstep waits end on events now (lockstep_stall_limit_s)"
    for key in (
        "lockstep_feedback_timeout_s",
        "lockstep_serial_timeout_s",
        "lockstep_vo_timeout_s",
    )
}


# --------------------------------------------------------------------------- all of it
@dataclass(frozen=True)
class Config:
    rover: RoverConfig
    control: ControlConfig
    sensors: SensorsConfig
    drives: DrivesConfig
    sim: SimConfig
    bus: BusConfig
    soil: SoilConfig  # what the controller believes
    sim_soil: SoilConfig  # what the simulated sand is
    config_dir: Path = field(compare=False)

    def controller(self) -> ControllerConfig:
        """The controller's own sections (make_controller takes these, never the Config),
        named field by field (a keyword construction: the `duplicates` report pairs it by
        shape with others, e.g. terramechanics' soil parameters)."""
        c = self.control
        return ControllerConfig(
            rover=self.rover,
            soil=self.soil,
            gains=c.gains,
            reference=c.reference,
            baseline=c.baseline,
            feedforward=c.feedforward,
            merged=c.merged,
        )

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved configuration, for a run directory's config.yaml."""
        out = {}
        for f in dataclasses.fields(self):
            if f.name == "config_dir":
                continue
            out[f.name] = jsonable(dataclasses.asdict(getattr(self, f.name)))
        out["config_dir"] = str(self.config_dir)
        return out


# Files of the config folder and the dataclass each one fills.
FILES: dict[str, tuple[str, type]] = {
    "rover": ("rover.yaml", RoverConfig),
    "control": ("control.yaml", ControlConfig),
    "sensors": ("sensors.yaml", SensorsConfig),
    "drives": ("drives.yaml", DrivesConfig),
    "sim": ("sim.yaml", SimConfig),
}


# --------------------------------------------------------------------------- overrides
def parse_override(text: str) -> tuple[list[str], Any]:
    """`rover.wheel.radius_m=0.06` -> (["rover", "wheel", "radius_m"], 0.06)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected KEY.PATH=VALUE")
    key, raw = text.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(f"--set {text}: key must be FILE.KEY[.KEY...], e.g. rover.wheel.radius_m")
    try:
        value = parse_value(raw) if raw.strip() else ""
    except yaml.YAMLError:
        raise ConfigError(f"--set {text}: value is not valid YAML") from None
    return parts, value


SECTIONS = (*FILES, "bus", "soil", "sim_soil")


def _apply(raw: dict[str, Any], parts: list[str], value: Any, text: str) -> None:
    """Set one key; an unknown leaf key is left for build() to report with its file name."""
    node: Any = raw
    for p in parts[:-1]:
        if not isinstance(node, dict) or p not in node:
            raise ConfigError(f"--set {text}: no such key {text.split('=', 1)[0].strip()}")
        node = node[p]
    if not isinstance(node, dict):
        raise ConfigError(f"--set {text}: no such key {text.split('=', 1)[0].strip()}")
    node[parts[-1]] = value


def _parse_overrides(overrides: Sequence[str]) -> list[tuple[str, list[str], Any]]:
    parsed = [(t, *parse_override(t)) for t in overrides]
    for text, parts, _ in parsed:
        if parts[0] not in SECTIONS:
            raise ConfigError(
                f"--set {text}: unknown section {parts[0]!r} (one of {', '.join(SECTIONS)})"
            )
    return parsed


def _with_sets(shown: str, section: str, parsed: list[tuple[str, list[str], Any]]) -> str:
    """The name an error gives a section's source: the file, and the --set options that
    changed it (the value an error names may be the option's, not the file's)."""
    sets = " ".join(f"--set {text}" for text, parts, _ in parsed if parts[0] == section)
    return f"{shown} (with {sets})" if sets else shown


def _resolve_named(kind: str, name_or_path: str, config_dir: Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or "/" in name_or_path:
        return p
    return config_dir / kind / f"{name_or_path}.yaml"


def load_soil(name_or_path: str, config_dir: Path = DEFAULT_CONFIG_DIR) -> SoilConfig:
    """A soil by name (config/soil/NAME.yaml) or by path."""
    path = _resolve_named("soil", name_or_path, config_dir)
    raw = read_yaml(path)
    if isinstance(raw, dict) and "name" not in raw:
        raw = {"name": path.stem, **raw}
    return build(SoilConfig, raw, display_path(path))


def load(
    config_dir: Path | str | None = None,
    *,
    bus: str = "sim",
    soil: str | None = None,
    sim_soil: str | None = None,
    overrides: list[str] = (),  # type: ignore[assignment]
) -> Config:
    """Load and validate the whole configuration folder."""
    cdir = Path(config_dir) if config_dir is not None else DEFAULT_CONFIG_DIR
    if not cdir.is_dir():
        raise ConfigError(f"{display_path(cdir)}: config folder not found")
    parsed = _parse_overrides(overrides)

    raws: dict[str, Any] = {}
    shown: dict[str, str] = {}
    for section, (fname, _cls) in FILES.items():
        path = cdir / fname
        raws[section] = read_yaml(path)
        shown[section] = display_path(path)
    bus_path = _resolve_named("bus", bus, cdir)
    raws["bus"] = read_yaml(bus_path)
    shown["bus"] = display_path(bus_path)
    if isinstance(raws["bus"], dict) and "name" not in raws["bus"]:
        raws["bus"] = {"name": bus_path.stem, **raws["bus"]}

    # Overrides of the fixed files first, so that --set control.model.soil=... picks the soil.
    for text, parts, value in parsed:
        if parts[0] in raws:
            if not isinstance(raws[parts[0]], dict):
                continue  # build() reports the file itself
            _apply(raws[parts[0]], parts[1:], value, text)
    shown = {section: _with_sets(name, section, parsed) for section, name in shown.items()}

    built: dict[str, Any] = {}
    for section, (_fname, cls) in FILES.items():
        built[section] = build(cls, raws[section], shown[section])
    built["bus"] = build(BusConfig, raws["bus"], shown["bus"])

    for section, chosen, default in (
        ("soil", soil, built["control"].model.soil),
        ("sim_soil", sim_soil, built["sim"].nominal_soil),
    ):
        path = _resolve_named("soil", chosen or default, cdir)
        raw = read_yaml(path)
        if isinstance(raw, dict) and "name" not in raw:
            raw = {"name": path.stem, **raw}
        for text, parts, value in parsed:
            if parts[0] == section and isinstance(raw, dict):
                _apply(raw, parts[1:], value, text)
        built[section] = build(SoilConfig, raw, _with_sets(display_path(path), section, parsed))

    if built["bus"].heartbeat_timeout_ms is not None:
        built["drives"] = dataclasses.replace(
            built["drives"], heartbeat_timeout_ms=built["bus"].heartbeat_timeout_ms
        )
    _cross_check(built, shown)
    return Config(config_dir=cdir, **built)


def from_dict(data: Any, source: str, overrides: Sequence[str] = ()) -> Config:
    """A Config from `Config.to_dict()` output (a run directory's config.yaml, named `source`
    in errors), validated exactly as load() validates the config folder; `overrides` as there
    (applied to the recorded sections, soils included)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: must be a mapping (got {describe(data)})")
    for key in data:
        if key not in (*SECTIONS, "config_dir"):
            raise ConfigError(f"{source}: {key}: unknown section")
    raws = {}
    for section in SECTIONS:
        if section not in data:
            raise ConfigError(f"{source}: {section}: missing section")
        raws[section] = copy.deepcopy(data[section])
    for note in _upgrade(raws):
        log.warning("%s: %s", source, note)
    parsed = _parse_overrides(overrides)
    for text, parts, value in parsed:
        if isinstance(raws[parts[0]], dict):
            _apply(raws[parts[0]], parts[1:], value, text)
    classes = {**{k: cls for k, (_f, cls) in FILES.items()}, "bus": BusConfig}
    shown = {section: _with_sets(source, section, parsed) for section in SECTIONS}
    built = {
        section: build(classes.get(section, SoilConfig), raws[section], shown[section], section)
        for section in SECTIONS
    }
    _cross_check(built, shown)
    cdir = data.get("config_dir")
    return Config(config_dir=Path(cdir) if isinstance(cdir, str) else DEFAULT_CONFIG_DIR, **built)


def _upgrade(raws: dict[str, Any]) -> list[str]:
    """A config.yaml written by an earlier version, brought to this one's schema: retired
    keys dropped, keys added since taken from this project's config folder. Returns one note
    per change (the run is then read with today's value of a key it never had)."""
    notes = []
    for path, why in RETIRED_KEYS.items():
        node = raws.get(path[0])
        for part in path[1:-1]:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and path[-1] in node:
            del node[path[-1]]
            notes.append(f"{'.'.join(path)}: retired key ignored ({why})")
    for section, (name, _cls) in FILES.items():
        if isinstance(raws.get(section), dict):
            current = read_yaml(DEFAULT_CONFIG_DIR / name)
            _fill_missing(raws[section], current, section, f"config/{name}", notes)
    return notes


def _fill_missing(
    recorded: dict[str, Any], current: Any, where: str, name: str, notes: list[str]
) -> None:
    if not isinstance(current, dict):
        return
    for key, value in current.items():
        if key not in recorded:
            recorded[key] = copy.deepcopy(value)
            notes.append(f"{where}.{key}: not recorded (added since), taken from {name}")
        elif isinstance(recorded[key], dict):
            _fill_missing(recorded[key], value, f"{where}.{key}", name, notes)


def _cross_check(built: dict[str, Any], shown: dict[str, str]) -> None:
    d: DrivesConfig = built["drives"]
    ids = list(d.drive_node_ids) + list(d.steer_node_ids)
    for i, nid in enumerate(ids):
        key = f"drive_node_ids[{i}]" if i < 4 else f"steer_node_ids[{i - 4}]"
        if not 1 <= nid <= 127:
            raise ConfigError(
                f"{shown['drives']}: {key}: must be a CANopen node ID 1..127 (got {nid})"
            )
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{shown['drives']}: node ids: must be distinct (got {ids})")
    if d.heartbeat_timeout_ms <= d.master_heartbeat_ms:
        raise ConfigError(
            f"{shown['drives']}: heartbeat_timeout_ms: must be > master_heartbeat_ms "
            f"({d.master_heartbeat_ms}) (got {d.heartbeat_timeout_ms})"
        )
    sim: SimConfig = built["sim"]
    if sim.profile == "field" and sim.field is None:
        raise ConfigError(f"{shown['sim']}: field: missing key (profile is field)")
    loops: Loops = built["control"].loops
    ratio = loops.sensor_hz / loops.control_hz
    # not finite: a control_hz so small (1e-311, found by Hypothesis) that the ratio overflows
    if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ConfigError(
            f"{shown['control']}: loops.control_hz: sensor_hz must be a whole multiple of it "
            f"(got {loops.control_hz:g})"
        )

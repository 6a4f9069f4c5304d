"""Configuration loading: every bad input is one line naming file, key, rule and value."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rover_hil import config
from rover_hil.validate import ConfigError

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def cdir(tmp_path: Path) -> Path:
    d = tmp_path / "config"
    shutil.copytree(ROOT / "config", d)
    return d


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"fixture drifted: {old!r} not in {path.name}"
    path.write_text(text.replace(old, new, 1))


def test_shipped_config_loads_and_has_the_papers_numbers() -> None:
    c = config.load()
    assert c.rover.wheel.radius_m == 0.055 and c.rover.wheel.width_m == 0.064
    assert c.rover.geometry.mass_kg == 13.5
    g = c.control.gains
    assert (g.k1, g.k2, g.k3, g.k4, g.k5, g.k6) == (100.0, 2.0, 0.2, 0.05, 2.0, 0.2)
    assert c.control.loops.sensor_hz == 50.0 and c.control.loops.control_hz == 5.0
    assert c.bus.interface == "inprocess"
    t1 = config.load_soil("toyoura-table1")
    assert (t1.kphi, t1.n, t1.kx_m, t1.ky_m, t1.friction_angle_deg) == (
        1203.54,
        1.703,
        0.07,
        0.03,
        38.0,
    )
    for profile, iface, chan in (("vcan", "socketcan", "vcan0"), ("can0", "socketcan", "can0")):
        b = config.load(bus=profile).bus
        assert (b.interface, b.channel, b.bitrate) == (iface, chan, 1_000_000)


# (file, old text, new text, expected message with {f} for the file's shown path)
BAD = [
    (
        "rover.yaml",
        "radius_m: 0.055",
        "radius_m: -0.05",
        "{f}: wheel.radius_m: must be > 0 (got -0.05)",
    ),
    (
        "rover.yaml",
        "radius_m: 0.055",
        "radius_m: .nan",
        "{f}: wheel.radius_m: must be finite (got nan)",
    ),
    (
        "rover.yaml",
        "radius_m: 0.055",
        "radius_m: big",
        "{f}: wheel.radius_m: must be a number (got 'big')",
    ),
    (
        "rover.yaml",
        "radius_m: 0.055",
        "radius_m: [1, 2]",
        "{f}: wheel.radius_m: must be a number (got a list)",
    ),
    ("rover.yaml", "  width_m: 0.064\n", "", "{f}: wheel.width_m: missing key"),
    (
        "rover.yaml",
        "  width_m: 0.064\n",
        "  width_m: 0.064\n  colour: red\n",
        "{f}: wheel.colour: unknown key",
    ),
    (
        "rover.yaml",
        "wheel:\n  radius_m: 0.055\n  width_m: 0.064\n  lug_height_m: 0.005   # recorded; the rigid-wheel model does not use it\n",
        "wheel:\n  - 0.055\n",
        "{f}: wheel: must be a mapping (got a list)",
    ),
    ("control.yaml", "k1: 100.0", "k1: -1", "{f}: gains.k1: must be >= 0 (got -1)"),
    (
        "control.yaml",
        "sensor_hz: 50.0",
        "sensor_hz: 47.0",
        "{f}: loops.control_hz: sensor_hz must be a whole multiple of it (got 5)",
    ),
    (
        "sensors.yaml",
        "baud: 19200",
        "baud: 19200.5",
        "{f}: inclinometer.baud: must be an integer (got 19200.5)",
    ),
    (
        "bus/sim.yaml",
        "interface: inprocess",
        "interface: carrier-pigeon",
        "{f}: interface: must be one of virtual, socketcan, pcan, kvaser, ixxat, vector, slcan, serial, inprocess, localbus (got 'carrier-pigeon')",
    ),
    (
        "drives.yaml",
        "steer_node_ids: [5, 6, 7, 8]",
        "steer_node_ids: [5, 6, 7, 4]",
        "{f}: node ids: must be distinct (got [1, 2, 3, 4, 5, 6, 7, 4])",
    ),
    (
        "drives.yaml",
        "steer_node_ids: [5, 6, 7, 8]",
        "steer_node_ids: [5, 6, 7]",
        "{f}: steer_node_ids: must be a list of 4 (got a list)",
    ),
    (
        "drives.yaml",
        "drive_node_ids: [1, 2, 3, 4]",
        "drive_node_ids: [1, 2, 3, 400]",
        "{f}: drive_node_ids[3]: must be a CANopen node ID 1..127 (got 400)",
    ),
    ("sim.yaml", "step_s: 0.005", "step_s: 0.01", "{f}: plant.step_s: must be <= 0.005 (got 0.01)"),
    ("rover.yaml", "geometry:", "geometry: {unclosed", "{f}: invalid YAML: "),
    (
        "rover.yaml",
        "geometry:\n",
        "anchor: &a [1, 2]\nbomb: [*a, *a]\ngeometry:\n",
        "{f}: invalid YAML: aliases are not allowed (line ",
    ),
]


@pytest.mark.parametrize(("fname", "old", "new", "message"), BAD)
def test_bad_config_gives_one_line(
    cdir: Path, fname: str, old: str, new: str, message: str
) -> None:
    _edit(cdir / fname, old, new)
    with pytest.raises(ConfigError) as e:
        config.load(cdir)
    expected = message.format(f=str(cdir / fname))
    text = str(e.value)
    assert "\n" not in text
    assert (
        text.startswith(expected) if expected.endswith(("YAML: ", "(line ")) else text == expected
    )


def test_yaml_bomb_is_refused_quickly(cdir: Path) -> None:
    lol = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):
        prev = f"*a{i - 1}"
        lol.append(f"a{i}: &a{i} [{', '.join([prev] * 9)}]")
    (cdir / "rover.yaml").write_text("\n".join(lol) + "\n")
    with pytest.raises(ConfigError, match="aliases are not allowed"):
        config.load(cdir)


def test_a_duplicated_key_is_refused(cdir: Path) -> None:
    """PyYAML keeps the last of two equal keys silently; a config must not (exit 2)."""
    _edit(cdir / "rover.yaml", "  lr_m: 0.22", "  lr_m: 0.22\n  lf_m: 0.3")
    with pytest.raises(ConfigError) as e:
        config.load(cdir)
    assert str(e.value) == (
        f"{cdir / 'rover.yaml'}: invalid YAML: geometry.lf_m: duplicate key (first on line 5) "
        "(line 7, column 3)"
    )
    _edit(cdir / "rover.yaml", "  lf_m: 0.3", "")
    (cdir / "soil" / "toyoura.yaml").write_text(
        (cdir / "soil" / "toyoura.yaml").read_text() + "kx_m: 0.5\n"
    )
    with pytest.raises(ConfigError, match="kx_m: duplicate key"):
        config.load(cdir)
    with pytest.raises(ConfigError, match="not valid YAML"):
        config.parse_override("rover.geometry={a: 1, a: 2}")


def test_top_level_list_and_empty_file(cdir: Path) -> None:
    (cdir / "control.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"control.yaml: must be a mapping \(got a list\)$"):
        config.load(cdir)
    (cdir / "control.yaml").write_text("")
    with pytest.raises(ConfigError, match=r"control.yaml: must be a mapping \(got None\)$"):
        config.load(cdir)


def test_missing_files_and_folders(cdir: Path, tmp_path: Path) -> None:
    (cdir / "sensors.yaml").unlink()
    with pytest.raises(ConfigError, match=r"sensors.yaml: file not found$"):
        config.load(cdir)
    with pytest.raises(ConfigError, match=r"nowhere: config folder not found$"):
        config.load(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"bus/moon.yaml: file not found$"):
        config.load(bus="moon")
    with pytest.raises(ConfigError, match=r"soil/clay.yaml: file not found$"):
        config.load(soil="clay")


def test_overrides() -> None:
    c = config.load(overrides=["rover.wheel.radius_m=0.06", "soil.kx_m=0.02", "bus.channel=x"])
    assert c.rover.wheel.radius_m == 0.06 and c.soil.kx_m == 0.02 and c.bus.channel == "x"
    assert c.sim_soil.kx_m != 0.02 or c.sim_soil.name != c.soil.name  # only the controller's soil
    # A value that came from --set: the error names the option beside the file it changed.
    with pytest.raises(
        ConfigError,
        match=r"rover.yaml \(with --set rover.wheel.radius_m=-1\): wheel.radius_m: must be > 0 "
        r"\(got -1\)$",
    ):
        config.load(overrides=["rover.wheel.radius_m=-1"])
    with pytest.raises(
        ConfigError,
        match=r"soil/toyoura.yaml \(with --set soil.kx_m=-1 --set soil.n=2\): kx_m: must be > 0",
    ):
        config.load(overrides=["soil.kx_m=-1", "rover.wheel.radius_m=0.1", "soil.n=2"])
    with pytest.raises(ConfigError, match=r"^--set rover.wheel: expected KEY.PATH=VALUE$"):
        config.load(overrides=["rover.wheel"])
    with pytest.raises(ConfigError, match=r"^--set moon.x=1: unknown section 'moon'"):
        config.load(overrides=["moon.x=1"])
    with pytest.raises(ConfigError, match=r"rover.yaml \(with --set rover.wheel.spokes=12\): "):
        config.load(overrides=["rover.wheel.spokes=12"])
    with pytest.raises(ConfigError, match=r"^--set rover.nope.x=1: no such key rover.nope.x$"):
        config.load(overrides=["rover.nope.x=1"])


def test_override_errors_name_only_the_options_of_the_failing_file(tmp_path: Path) -> None:
    cdir = tmp_path / "config"
    shutil.copytree(config.DEFAULT_CONFIG_DIR, cdir)
    rover = cdir / "rover.yaml"
    rover.write_text(rover.read_text().replace("radius_m:", "radius_m: -1 #", 1))
    # The bad value is the file's: its name stands alone, the other file's --set is not named.
    with pytest.raises(ConfigError, match=r"/rover.yaml: wheel.radius_m: must be > 0 \(got -1\)$"):
        config.load(cdir, overrides=["control.gains.k1=0.25"])


def test_resolved_config_round_trips_through_yaml() -> None:
    import yaml

    c = config.load()
    text = yaml.safe_dump(c.to_dict())
    back = yaml.safe_load(text)
    assert back["rover"]["wheel"]["radius_m"] == c.rover.wheel.radius_m
    assert back["soil"]["name"] == c.soil.name


def test_cli_usage_errors_exit_2_without_traceback() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "rover_hil.cli", "--log-level", "loud"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "invalid choice: 'loud'" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "rover_hil.cli", "--version"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert r.returncode == 0 and r.stdout.startswith("rover-hil ")


def test_simulator_profiles_choose_the_sand_and_need_their_section(cdir: Path) -> None:
    field = config.load()
    assert field.sim.profile == "field" and field.sim.field is not None  # the shipped default
    assert field.sim_soil.name == field.sim.field.soil  # the field's own nominal sand
    ideal = config.load(overrides=["sim.profile=ideal"])
    assert ideal.sim_soil.name == ideal.sim.plant.soil == "toyoura"
    assert (
        config.load(sim_soil="toyoura", overrides=["sim.profile=field"]).sim_soil.name == "toyoura"
    )
    with pytest.raises(
        ConfigError,
        match=r"sim.yaml \(with --set sim.profile=real\): profile: must be one of ideal, field "
        r"\(got 'real'\)$",
    ):
        config.load(overrides=["sim.profile=real"])
    text = (cdir / "sim.yaml").read_text()
    head, _, _ = text.partition("\nfield:")
    (cdir / "sim.yaml").write_text(head + "\n")
    with pytest.raises(ConfigError, match=r"sim.yaml: field: missing key \(profile is field\)$"):
        config.load(cdir)
    assert config.load(cdir, overrides=["sim.profile=ideal"]).sim.field is None


def test_the_fast_yaml_path_reads_every_config_file_as_the_checking_loader_does() -> None:
    """read_yaml parses with libyaml when PyYAML has it; the values are the pure-Python
    loader's for every file of config/ (its errors are checked above: aliases, duplicates)."""
    from rover_hil import yaml_files

    files = sorted((Path(__file__).resolve().parent.parent / "config").rglob("*.yaml"))
    assert len(files) > 8
    for f in files:
        text = f.read_text()
        assert yaml_files._load(text) == yaml.load(text, Loader=yaml_files._NoAliasLoader), f

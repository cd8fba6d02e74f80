"""Robot config files: every robot loads; a bad file names the file and the field."""

import shutil
from pathlib import Path

import pytest
import yaml

from qp_cobot.config import ConfigError, available_robots, load_robot_config

ROBOTS_DIR = Path(__file__).resolve().parents[1] / "robots"


def test_seed_robots_present():
    assert {"ur5", "lwa4p", "vs087"} <= set(available_robots())


@pytest.mark.parametrize("name", ["ur5", "lwa4p", "vs087"])
def test_seed_robot_configs(name):
    cfg = load_robot_config(name)
    expected = {"ur5": ("velocity", 0.008), "lwa4p": ("velocity", 0.010),
                "vs087": ("position", 0.002)}[name]
    assert (cfg.command_interface, cfg.period) == expected
    assert cfg.nq == 6 and (cfg.v_max > 0).all() and (cfg.a_max > 0).all()


def _broken(tmp_path, name, edit):
    """Copy robots/<name> into tmp_path, apply edit(dict) to its config."""
    src = ROBOTS_DIR / name
    dst = tmp_path / name
    shutil.copytree(src, dst)
    path = dst / "config.yaml"
    data = yaml.safe_load(path.read_text())
    if not data["urdf"].startswith("package://"):
        data["urdf"] = str((src / data["urdf"]).resolve())
    edit(data)
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["frames"].pop("flange"), "frames.flange"),
    (lambda d: d["frames"].__setitem__("flange", "no_such_link"), "frames.flange"),
    (lambda d: d["limits"]["velocity"].__setitem__(2, -1.0), "limits.velocity[2]"),
    (lambda d: d["limits"]["acceleration"].__setitem__(0, 0.0), "limits.acceleration[0]"),
    (lambda d: d.__setitem__("command_interface", "torque"), "command_interface"),
    (lambda d: d.__setitem__("control_period_s", -0.008), "control_period_s"),
    (lambda d: d["tool"].__setitem__("mass", -0.5), "tool.mass"),
    (lambda d: d["limits"].pop("position_upper"), "limits.position_upper"),
    (lambda d: d.__setitem__("home", [0.0] * 5), "home"),
    (lambda d: d["joints"].__setitem__(0, "nope_joint"), "joints[0]"),
])
@pytest.mark.parametrize("robot", ["ur5", "vs087"])
def test_bad_config_names_file_and_field(tmp_path, robot, edit, field):
    path = _broken(tmp_path, robot, edit)
    with pytest.raises(ConfigError) as err:
        load_robot_config(path)
    assert err.value.field == field
    assert str(path) in str(err.value) and field in str(err.value)


def test_not_yaml(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_robot_config(path)


def test_unknown_robot_lists_known():
    with pytest.raises(ConfigError, match="ur5"):
        load_robot_config("no_such_robot")

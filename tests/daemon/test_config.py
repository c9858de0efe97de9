"""The daemon's configuration: defaults that run out of the box, mistakes named by file and setting."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from piezod.daemon.config import load_config, parse_config
from piezod.daemon.daemon import Daemon
from piezod.errors import ConfigError


def test_no_file_means_one_emulated_robot(tmp_path: Path) -> None:
    config = load_config(None)
    assert [(r.name, r.emulated, r.link) for r in config.robots] == [("emulated", True, "loopback")]
    daemon = Daemon(config, state_dir=tmp_path)
    assert list(daemon.robots) == ["emulated"] and list(daemon.emulators) == ["emulated"]


def test_a_file_with_two_boards_on_one_bus(tmp_path: Path) -> None:
    path = tmp_path / "piezod.toml"
    path.write_text(
        """
[daemon]
state_dir = "state"

[[robot]]
name = "a"
link = "virtual:lab"
node_id = 1
emulated = true
[robot.calibration]
speed_um_s = [100, 110, 120]
alpha_deg = 30

[[robot]]
name = "b"
link = "virtual:lab"
node_id = 2
emulated = true
""",
        encoding="utf-8",
    )
    config = load_config(path)
    assert config.state_dir() == tmp_path / "state"  # relative to the file
    daemon = Daemon(config, state_dir=tmp_path)
    assert daemon.robots["a"].port is daemon.robots["b"].port  # one link, two boards
    assert daemon.robots["a"].calibration.speeds == (100.0, 110.0, 120.0)
    assert daemon.robots["a"].port.link.node_ids == [1, 2]  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[[robot]]\nname = 'a'\nnode_id = 40\nemulated = true", r"robot\['a'\]\.node_id: Input should be less than"),
        ("[[robot]]\nname = 'a'\nlink = 'can0'", r"robot\['a'\]: link 'can0' needs a channel"),
        ("[[robot]]\nname = 'a'\nlink = 'socketcan:can0'\n[[robot]]\nname = 'a'\nlink = 'socketcan:can0'\nnode_id = 2",
         "robot names must be unique: a"),
        ("[[robot]]\nname = 'a'\nlink = 'socketcan:can0'\n[[robot]]\nname = 'b'\nlink = 'socketcan:can0'",
         "robots 'a' and 'b' are both node 1 on socketcan:can0"),
        ("[[robot]]\nname = 'a'\nlink = 'loopback'", "needs emulated = true"),
        ("[[robot]]\nname = 'a'\nemulated = true\nlink = 'socketcan:can0'", "emulated robot's link must be"),
        ("[[robot]]\nname = 'a'\nemulated = true\ncolour = 'red'", r"robot\['a'\]\.colour: Extra inputs"),
        ("[[robot]]\nname = 'a'\nemulated = true\n[robot.calibration]\nspeed_um_s = 'fast'", "speed_um_s"),
        ("[robot\nname = 'a'", "not valid TOML"),
    ],
)  # fmt: skip
def test_mistakes_are_named(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=message) as caught:
        load_config(path)
    assert str(path) in str(caught.value)


def test_a_calibration_the_robot_cannot_use_is_a_config_error(tmp_path: Path) -> None:
    config = parse_config({"robot": [{"name": "a", "emulated": True, "calibration": {"amplitude_v": 40.05}}]})
    with pytest.raises(ConfigError, match="robot 'a': calibration: amplitude_v must be a multiple of 0.1 V"):
        Daemon(config, state_dir=tmp_path)


def test_the_daemon_command_refuses_a_bad_config_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[[robot]]\nname = 'a'\nnode_id = -1\nemulated = true\n", encoding="utf-8")
    result = subprocess.run([sys.executable, "-m", "piezod.cli", "daemon", "--config", str(path)],
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert "node_id" in result.stderr and "Traceback" not in result.stderr
    missing = subprocess.run([sys.executable, "-m", "piezod.cli", "daemon", "--config", str(tmp_path / "nope.toml")],
                             capture_output=True, text=True, timeout=60)  # fmt: skip
    assert missing.returncode == 2 and "cannot read the configuration" in missing.stderr

"""The daemon's configuration: robots by name, each with its link, node id and calibration.

A TOML file, validated with pydantic so that a mistake names its file and setting:

    [daemon]
    state_dir = "/var/lib/piezod"      # jobs.sqlite3 lives here

    [[robot]]
    name = "stage-a"
    link = "socketcan:can0"             # any link name piezod.links understands
    node_id = 1
    [robot.calibration]
    alpha_deg = 0
    speed_um_s = [210, 195, 205]        # per sector at 40 V, 25 kHz

    [[robot]]
    name = "demo"
    emulated = true                     # an in-process emulator answers instead of a board

Robots whose links have the same name share one link: several boards on one CAN bus.
Without a file, the default is one emulated robot, so the daemon runs out of the box.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from piezod.errors import ConfigError, InputError
from piezod.links import LinkSpec
from piezod.segments import Calibration

DEFAULT_STATE_DIR = Path("~/.local/state/piezod")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CalibrationConfig(_Strict):
    """How the robot moves; see piezod.segments.Calibration."""

    sectors: int = Field(default=3, ge=2, le=12)
    alpha_deg: float = 0.0
    speed_um_s: float | list[float] = 200.0
    reference_amplitude_v: float = Field(default=40.0, gt=0)
    reference_frequency_hz: float = Field(default=25_000.0, gt=0)
    amplitude_v: float = Field(default=40.0, gt=0)
    frequency_hz: int = Field(default=25_000, gt=0)
    resonance_hz: float = Field(default=25_000.0, gt=0)
    quality_factor: float = Field(default=8.0, gt=0)
    min_duration_us: int = Field(default=1, ge=1)
    max_duration_us: int | None = Field(default=None, ge=1)
    dead_time_us: int = Field(default=0, ge=0)

    def build(self) -> Calibration:
        options: dict[str, Any] = self.model_dump(exclude={"speed_um_s", "max_duration_us"})
        speeds = self.speed_um_s if isinstance(self.speed_um_s, list) else [self.speed_um_s]
        if self.max_duration_us is not None:
            options["max_duration_us"] = self.max_duration_us
        return Calibration(speed_um_s=tuple(speeds), **options)


class EmulatorSettings(_Strict):
    """The in-process emulator of an ``emulated`` robot: its board and how real its robot is."""

    execution_speed: float = Field(default=1.0, gt=0, description="segments run this many times faster")
    queue_capacity: int = Field(default=64, ge=1, le=255)
    watchdog_ms: int = Field(default=500, ge=1, le=4095)
    speed_scatter: float = Field(default=0.0, ge=0)
    direction_scatter_deg: float = Field(default=0.0, ge=0)
    slip_um: float = Field(default=0.0, ge=0)
    seed: int = 0
    log: Path | None = Field(default=None, description="CSV of every segment executed")


class RobotConfig(_Strict):
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    link: str = "loopback"
    node_id: int = Field(default=1, ge=0, le=30)
    bitrate: int | None = Field(default=None, gt=0, description="CAN bit rate, where the interface takes one")
    baudrate: int = Field(default=921_600, gt=0, description="serial links")
    interface_options: dict[str, Any] = Field(default_factory=dict, description="passed to python-can's Bus")
    emulated: bool = False
    emulator: EmulatorSettings = Field(default_factory=EmulatorSettings)
    calibration: CalibrationConfig = Field(default_factory=CalibrationConfig)

    @model_validator(mode="after")
    def _check_link(self) -> RobotConfig:
        try:
            spec = LinkSpec.parse(self.link)
        except InputError as err:
            raise ValueError(str(err)) from err
        if spec.kind == "loopback" and not self.emulated:
            raise ValueError("link 'loopback' needs emulated = true (nothing else is on an in-memory link)")
        if self.emulated and spec.kind == "can" and spec.interface != "virtual":
            raise ValueError("an emulated robot's link must be 'loopback' or 'virtual:CHANNEL'")
        if self.emulated and spec.kind == "serial":
            raise ValueError("an emulated robot's link must be 'loopback' or 'virtual:CHANNEL'")
        return self

    @property
    def link_spec(self) -> LinkSpec:
        return LinkSpec.parse(self.link)


class DaemonSettings(_Strict):
    state_dir: Path | None = None
    listen_host: str = "127.0.0.1"
    listen_port: int = Field(default=8470, ge=0, le=65535)


class PiezodConfig(_Strict):
    daemon: DaemonSettings = Field(default_factory=DaemonSettings)
    robot: list[RobotConfig] = Field(default_factory=list)

    @model_validator(mode="after")
    def _check_robots(self) -> PiezodConfig:
        names = [r.name for r in self.robot]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"robot names must be unique: {', '.join(duplicates)}")
        seen: dict[tuple[str, int], str] = {}
        for robot in self.robot:
            if robot.link == "loopback":
                continue  # each emulated robot gets its own in-memory link
            key = (str(robot.link_spec), robot.node_id)
            if key in seen:
                raise ValueError(f"robots {seen[key]!r} and {robot.name!r} are both node {key[1]} on {key[0]}")
            seen[key] = robot.name
        return self

    @property
    def robots(self) -> list[RobotConfig]:
        return list(self.robot) if self.robot else [RobotConfig(name="emulated", emulated=True)]

    def state_dir(self) -> Path:
        """Where jobs are kept: the config's, else systemd's $STATE_DIRECTORY, else ~/.local/state/piezod."""
        if self.daemon.state_dir is not None:
            return self.daemon.state_dir.expanduser()
        if os.environ.get("STATE_DIRECTORY"):
            return Path(os.environ["STATE_DIRECTORY"].split(":")[0])
        return DEFAULT_STATE_DIR.expanduser()


def load_config(path: str | Path | None) -> PiezodConfig:
    """The configuration in ``path`` (TOML), or the defaults when ``path`` is None.

    Raises:
        ConfigError: naming the file, and the setting and what is wrong with it.
    """
    if path is None:
        return PiezodConfig()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read the configuration {path}: {err.strerror or err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    config = parse_config(data, str(path))
    state_dir = config.daemon.state_dir
    if state_dir is not None and not state_dir.expanduser().is_absolute():  # relative to the file, not the cwd
        daemon = config.daemon.model_copy(update={"state_dir": path.parent / state_dir})
        config = config.model_copy(update={"daemon": daemon})
    return config


def parse_config(data: dict[str, Any], source: str = "configuration") -> PiezodConfig:
    try:
        return PiezodConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{source}: {describe_validation_error(err, data)}") from err


def describe_validation_error(err: ValidationError, data: Any = None) -> str:
    """pydantic's errors as 'where: what' lines, with robot indices named by the robot's name."""
    lines = []
    for problem in err.errors():
        where = []
        for index, part in enumerate(problem["loc"]):
            if isinstance(part, int) and index > 0 and problem["loc"][index - 1] == "robot" and isinstance(data, dict):
                robots = data.get("robot") or []
                name = robots[part].get("name") if part < len(robots) and isinstance(robots[part], dict) else None
                where.append(f"[{name!r}]" if name else f"[{part}]")
            elif isinstance(part, int):
                where.append(f"[{part}]")
            else:
                where.append(("." if where else "") + str(part))
        message = problem["msg"].removeprefix("Value error, ")
        lines.append(f"{''.join(where) or 'top level'}: {message}")
    return "; ".join(lines)

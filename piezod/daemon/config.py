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

import dataclasses
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from firmware_protocol import PROTOCOL_VERSION
from piezod.errors import ConfigError, InputError
from piezod.jobs.closed_loop import ClosedLoopOptions
from piezod.links import LinkSpec
from piezod.planning.sectors import MAX_SECTORS, MIN_SECTORS
from piezod.segments import Calibration
from piezod.tracking.frame import TrackerFrame
from piezod.tracking.sources import SourceSpec
from piezod.tracking.tracker import TrackerSettings

DEFAULT_STATE_DIR = Path("~/.local/state/piezod")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class CalibrationConfig(_Strict):
    """How the robot moves; see piezod.segments.Calibration."""

    sectors: int = Field(default=3, ge=MIN_SECTORS, le=MAX_SECTORS)
    alpha_deg: float = 0.0
    direction_deg: list[float] | None = Field(
        default=None, description="where each sector points, degrees, one per sector, as measured (none: from α)"
    )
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
    threshold_v: float = Field(default=5.0, ge=0, description="below this amplitude the robot does not move")
    pair_gain: list[float] | None = Field(
        default=None, description="per pair (j, j+1): measured speed over superposition (piezod calibrate finds it)"
    )
    pair_bias_deg: list[float] | None = Field(
        default=None, description="per pair: measured direction minus superposition's"
    )
    pair_ratio_range: tuple[float, float] = Field(
        default=(0.25, 4.0), description="the ratios of a pair's two amplitudes that steered drives may use"
    )

    def build(self) -> Calibration:
        options: dict[str, Any] = self.model_dump(
            exclude={"speed_um_s", "max_duration_us", "pair_gain", "pair_bias_deg", "pair_ratio_range"}
        )
        speeds = self.speed_um_s if isinstance(self.speed_um_s, list) else [self.speed_um_s]
        if self.max_duration_us is not None:
            options["max_duration_us"] = self.max_duration_us
        for name in ("pair_gain", "pair_bias_deg"):
            value = getattr(self, name)
            options[name] = tuple(value) if value is not None else None
        options["pair_ratio_range"] = tuple(self.pair_ratio_range)
        return Calibration(speed_um_s=tuple(speeds), **options)


class EmulatorSettings(_Strict):
    """The in-process emulator of an ``emulated`` robot: its board, how real its robot is, its camera."""

    execution_speed: float = Field(default=1.0, gt=0, description="segments run this many times faster")
    queue_capacity: int = Field(default=64, ge=1, le=255)
    watchdog_ms: int = Field(default=500, ge=1, le=4095)
    protocol_minor: int = Field(
        default=PROTOCOL_VERSION[1], ge=0, le=PROTOCOL_VERSION[1],
        description="the board's protocol minor version: 0 plays a board without TRUNCATE, 1 one without "
        "two-sector segments",
    )  # fmt: skip
    pair_interaction: float | list[float] = Field(
        default=1.0, description="two sectors together move by their velocities' sum times this (one, or per pair)"
    )
    pair_bias_deg: float | list[float] = Field(
        default=0.0, description="... turned by this many degrees counter-clockwise (one, or per pair)"
    )
    speed_scatter: float = Field(default=0.0, ge=0)
    direction_scatter_deg: float = Field(default=0.0, ge=0)
    slip_um: float = Field(default=0.0, ge=0)
    direction_offset_deg: list[float] = Field(
        default_factory=list, description="each sector's true direction minus its calibrated one (none: 0)"
    )
    speed_um_s: float | list[float] | None = Field(
        default=None, description="the true speeds at the reference excitation (default: the calibration's)"
    )
    place_at_start: bool = Field(
        default=True, description="put the robot down at each job's start, as a person would (no start check)"
    )
    tracker: bool = Field(default=True, description="a camera over the emulated robot: its measured position")
    tracker_rate_hz: float = Field(default=100.0, gt=0, le=10_000)
    tracker_noise_um: float = Field(default=0.02, ge=0)
    tracker_latency_ms: float = Field(default=10.0, ge=0)
    tracker_dropout: float = Field(default=0.0, ge=0, lt=1)
    seed: int = 0
    log: Path | None = Field(default=None, description="CSV of every segment executed")
    record: Path | None = Field(default=None, description="the board's traffic, for CAN tools (.log, .asc, .blf)")
    wire: str | None = Field(
        default=None,
        pattern=r"^(can|serial):[1-9][0-9]*$",
        description="frames take their real time: 'can:BITRATE' or 'serial:BAUD' (the wire-time model)",
    )


class TrackerConfig(_Strict):
    """A robot's position source and how its frame maps to the robot's job frame (see piezod.tracking)."""

    source: str = Field(description="tcp:HOST:PORT, udp:HOST:PORT, serial:URL, board or emulator")
    rotation_deg: float = 0.0
    scale: float = Field(default=1.0, gt=0)
    offset_um: tuple[float, float] = (0.0, 0.0)
    noise_um: float = Field(default=0.05, ge=0, description="the tracker's own 1-σ noise")
    latency_ms: float = Field(default=10.0, ge=0, description="from the exposure to the line arriving")
    timeout_ms: float = Field(default=500.0, gt=0, description="no measurement for this long: stale")
    rate_hz: float = Field(default=100.0, gt=0, le=10_000, description="measurements per second")
    id: str | None = Field(default=None, min_length=1, description="this robot's id on a stream shared by several")

    @model_validator(mode="after")
    def _check_source(self) -> TrackerConfig:
        try:
            SourceSpec.parse(self.source)
        except InputError as err:
            raise ValueError(str(err)) from err
        return self

    @property
    def source_spec(self) -> SourceSpec:
        return SourceSpec.parse(self.source)

    def settings(self) -> TrackerSettings:
        frame = TrackerFrame(self.rotation_deg, self.scale, self.offset_um)
        return TrackerSettings(
            self.source,
            frame,
            self.noise_um,
            self.latency_ms / 1000,
            self.timeout_ms / 1000,
            self.rate_hz,
            robot_id=self.id,
        )


class ClosedLoopConfig(_Strict):
    """How a robot's closed-loop jobs correct its motion (see piezod.control.rule for the rule)."""

    hard_limit_epsilons: float = Field(
        default=2.0, gt=1, le=100, description="a deviation beyond this many ε holds the job"
    )
    segment_ms: float = Field(
        default=5.0, ge=0.1, le=1000, description="the longest segment: the grain of a correction"
    )
    lead_ms: float = Field(
        default=12.0, ge=0, le=1000, description="a re-plan keeps the segments that begin within this"
    )
    queue_ms: float = Field(
        default=100.0, gt=0, le=10_000, description="excitation queued ahead (boards with TRUNCATE)"
    )
    robot_error_deg: float = Field(
        default=14.0, ge=0, lt=60, description="direction and speed error the margin allows for"
    )
    legs_ahead: int = Field(default=3, ge=1, le=50, description="legs planned ahead at each re-plan")

    def options(self) -> ClosedLoopOptions:
        return ClosedLoopOptions(**self.model_dump())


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
    tracker: TrackerConfig | None = Field(
        default=None, description="where the robot's measured position comes from (emulated robots: their camera)"
    )
    start_tolerance_um: float | None = Field(
        default=None, gt=0, description="a job whose start is further from the measured robot is refused (default ε/2)"
    )
    closed_loop: ClosedLoopConfig = Field(default_factory=lambda: ClosedLoopConfig())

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
        if self.tracker is not None and self.tracker.source == "emulator" and not self.emulated:
            raise ValueError("tracker source 'emulator' needs emulated = true (it is the emulated robot's camera)")
        return self

    def tracker_settings(self) -> TrackerSettings | None:
        """The robot's tracker: as configured, else an emulated robot's camera (unless it has none)."""
        if self.tracker is not None:
            settings = self.tracker.settings()
            if self.tracker.source == "emulator" and "noise_um" not in self.tracker.model_fields_set:
                settings = dataclasses.replace(settings, noise_um=self.emulator.tracker_noise_um)
            return settings
        if self.emulated and self.emulator.tracker:
            e = self.emulator
            return TrackerSettings(
                "emulator",
                noise_um=e.tracker_noise_um,
                latency_s=e.tracker_latency_ms / 1000,
                rate_hz=e.tracker_rate_hz,
            )
        return None

    @property
    def link_spec(self) -> LinkSpec:
        return LinkSpec.parse(self.link)


class DaemonSettings(_Strict):
    """The service itself; each setting can be overridden by PIEZOD_<NAME> in the environment."""

    state_dir: Path | None = Field(default=None, description="where jobs.sqlite3 lives")
    listen_host: str = Field(default="127.0.0.1", description="the REST API's address")
    listen_port: int = Field(default=8780, ge=0, le=65535)
    api_key_file: Path | None = Field(
        default=None, description="file holding the API key (default: $CREDENTIALS_DIRECTORY/api-key if present)"
    )
    api_key: str | None = Field(default=None, min_length=16, description="the key itself (prefer api_key_file)")
    estop_needs_key: bool = Field(
        default=True,
        description="false: anyone who can reach the API may stop the robots (POST /v1/estop); every other change "
        "still needs the key",
    )
    max_body_bytes: int = Field(default=2_000_000, ge=1024, description="largest request body accepted")
    max_plan_legs: int = Field(default=200_000, ge=1, description="a plan needing more legs is refused")
    stall_warning_ms: float = Field(
        default=250.0, ge=0, description="log the event loop's stack when it is blocked this long (0: never)"
    )
    planner_processes: int | None = Field(
        default=None, ge=1, le=64, description="plans computed at once, each in a process (default: one per CPU)"
    )
    request_timeout_s: float = Field(
        default=10.0, gt=0, le=3600, description="the longest a submission's checks or a dry run may compute"
    )
    max_concurrent_checks: int = Field(
        default=16, ge=1, le=256, description="submissions checked and dry runs planned at once, at most"
    )
    max_checks_per_client: int = Field(
        default=8, ge=1, le=256, description="of those, at most this many from one client address"
    )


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

    def api_key(self, environ: Mapping[str, str] | None = None) -> str | None:
        """The API key: ``api_key``, else the file ``api_key_file``, else $CREDENTIALS_DIRECTORY/api-key (systemd).

        Raises:
            ConfigError: a key file that is named but cannot be read, or is empty.
        """
        environ = os.environ if environ is None else environ
        if self.daemon.api_key:
            return self.daemon.api_key
        path = self.daemon.api_key_file
        if path is None and environ.get("CREDENTIALS_DIRECTORY"):
            candidate = Path(environ["CREDENTIALS_DIRECTORY"]) / "api-key"
            path = candidate if candidate.exists() else None
        if path is None:
            return None
        try:
            key = path.expanduser().read_text(encoding="utf-8").strip()
        except OSError as err:
            raise ConfigError(f"cannot read the API key file {path}: {err.strerror or err}") from err
        if len(key) < 16:
            raise ConfigError(f"the API key in {path} is shorter than 16 characters")
        return key

    def state_dir(self) -> Path:
        """Where jobs are kept: the config's, else systemd's $STATE_DIRECTORY, else ~/.local/state/piezod."""
        if self.daemon.state_dir is not None:
            return self.daemon.state_dir.expanduser()
        if os.environ.get("STATE_DIRECTORY"):
            return Path(os.environ["STATE_DIRECTORY"].split(":")[0])
        return DEFAULT_STATE_DIR.expanduser()


SYSTEM_CONFIG = Path("/etc/piezod/piezod.toml")
ENV_PREFIX = "PIEZOD_"


def find_config(given: str | Path | None, environ: Mapping[str, str] | None = None) -> Path | None:
    """The file to read: ``--config``, else $PIEZOD_CONFIG, else /etc/piezod/piezod.toml if it exists, else none."""
    environ = os.environ if environ is None else environ
    if given is not None:
        return Path(given)
    if environ.get("PIEZOD_CONFIG"):
        return Path(environ["PIEZOD_CONFIG"])
    return SYSTEM_CONFIG if SYSTEM_CONFIG.exists() else None


def load_config(path: str | Path | None, environ: Mapping[str, str] | None = None) -> PiezodConfig:
    """The configuration in ``path`` (TOML), or the defaults when ``path`` is None; then PIEZOD_* overrides.

    Every setting of ``[daemon]`` can be overridden by ``PIEZOD_<NAME>`` (PIEZOD_LISTEN_PORT=9000,
    PIEZOD_API_KEY_FILE=...), which is how a service unit or a container adjusts one setting.

    Raises:
        ConfigError: naming the file (or variable), and the setting and what is wrong with it.
    """
    config = _load_file(path)
    environ = os.environ if environ is None else environ
    overrides = {
        name: environ[ENV_PREFIX + name.upper()]
        for name in DaemonSettings.model_fields
        if environ.get(ENV_PREFIX + name.upper())
    }
    if overrides:
        try:
            daemon = DaemonSettings.model_validate(
                {**config.daemon.model_dump(exclude_none=True), **overrides}, strict=False
            )
        except ValidationError as err:
            names = ", ".join(ENV_PREFIX + n.upper() for n in overrides)
            raise ConfigError(f"environment ({names}): {describe_validation_error(err)}") from err
        config = config.model_copy(update={"daemon": daemon})
    return config


def _load_file(path: str | Path | None) -> PiezodConfig:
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

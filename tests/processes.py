"""Helpers for tests that run piezod as processes: the command, an emulated board behind its slcan pty,
and the configuration of a robot on that pty."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path


def piezod(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "piezod.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


@contextlib.contextmanager
def board(log: Path, start_um: tuple[float, float], *, node: int, speed_um_s: float) -> Iterator[str]:
    """``piezod emulate`` as a CANable-style adapter (sector 1 at 45°); yields its pty."""
    process = piezod(
        "emulate", "--node", str(node), "--alpha", "45", "--speed", str(speed_um_s), "--log", str(log), "--quiet",
        "--start", str(start_um[0]), str(start_um[1]),
    )  # fmt: skip
    try:
        assert process.stdout is not None
        banner = process.stdout.readline()
        assert "slcan adapter on" in banner, banner
        yield next(w for w in banner.replace(",", " ").split() if w.startswith("/dev/pts/"))
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=20)


def slcan_robot(pty: str, *, node: int, speed_um_s: float) -> str:
    """The TOML of robot "stage" on the board of ``board``."""
    return f"""
[[robot]]
name = "stage"
link = "slcan:{pty}"
node_id = {node}
bitrate = 1000000
interface_options = {{ sleep_after_open = 0 }}
[robot.calibration]
alpha_deg = 45
speed_um_s = {speed_um_s}
"""

"""Helpers for tests that run piezod as processes: the command, the daemon on an ephemeral port, an
emulated board behind its slcan pty, and the configuration of a robot on that pty."""

from __future__ import annotations

import contextlib
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx


def piezod(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "piezod.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


class Server:
    """`piezod serve` on an ephemeral port; its log is drained in a thread (and kept for messages)."""

    def __init__(self, config: Path | None, state: Path, api_key: str | None = None, *extra: str) -> None:
        args = ["serve", "--state-dir", str(state), "--port", "0", *extra]
        if config is not None:
            args += ["--config", str(config)]
        self.process = piezod(*args)
        self.log: list[str] = []
        found = threading.Event()
        self.url = ""

        def drain() -> None:
            assert self.process.stderr is not None
            for line in self.process.stderr:
                self.log.append(line)
                match = re.search(r"API on (http://127\.0\.0\.1:\d+)", line)
                if match:
                    self.url = match.group(1)
                    found.set()

        threading.Thread(target=drain, daemon=True).start()
        assert found.wait(30), "".join(self.log)
        headers = {"X-API-Key": api_key} if api_key else {}
        self.http = httpx.Client(base_url=self.url, headers=headers, timeout=10)

    @property
    def text(self) -> str:
        return "".join(self.log)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 30) -> int:
        self.http.close()
        self.process.send_signal(sig)
        return self.process.wait(timeout=timeout_s)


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

"""deploy/vcan.sh on a kernel with SocketCAN (natively, or in the UML guest): it makes a working vcan."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import can
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "deploy" / "vcan.sh"


@pytest.mark.vcan
@pytest.mark.skipif(os.geteuid() != 0, reason="deploy/vcan.sh needs root")
def test_vcan_script_creates_an_interface_frames_cross_and_removes_it() -> None:
    name = "vcanpiezod"
    created = subprocess.run([str(SCRIPT), name], capture_output=True, text=True, timeout=60)
    assert created.returncode == 0, created.stderr
    try:
        assert "UP" in created.stdout
        again = subprocess.run([str(SCRIPT), name], capture_output=True, text=True, timeout=60)
        assert again.returncode == 0, again.stderr  # running it twice is harmless
        with can.Bus(interface="socketcan", channel=name) as a, can.Bus(interface="socketcan", channel=name) as b:
            a.send(can.Message(arbitration_id=0x2A1, data=b"\x01\x02", is_extended_id=False))
            got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x2A1 and bytes(got.data) == b"\x01\x02"
    finally:
        removed = subprocess.run([str(SCRIPT), "--remove", name], capture_output=True, text=True, timeout=60)
    assert removed.returncode == 0, removed.stderr
    assert not Path(f"/sys/class/net/{name}").exists()


def test_vcan_script_refuses_a_bad_name() -> None:
    result = subprocess.run([str(SCRIPT), "no such name"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "not an interface name" in result.stderr

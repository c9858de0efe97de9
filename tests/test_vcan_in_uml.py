"""The ``vcan`` tests on real SocketCAN, in a User-Mode Linux guest, when this kernel has no CAN.

Where vcan0 exists (a lab machine after deploy/vcan.sh) those tests run natively and this
one steps aside. Where it does not, this boots deploy/uml-vcan/run's guest (same files,
same venv, a kernel with can, can-raw and vcan) and runs them there. CI sets
PIEZOD_REQUIRE_UML=1, so a missing linux.uml fails the run instead of skipping it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.links.pairs import vcan_available

ROOT = Path(__file__).resolve().parents[1]
RUNNER = ROOT / "deploy" / "uml-vcan" / "run"


def linux_uml() -> str | None:
    return os.environ.get("LINUX_UML") or shutil.which("linux.uml")


def vcan_test_ids() -> list[str]:
    listed = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "vcan", "-p", "no:cacheprovider", "tests"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    return [line for line in listed.stdout.splitlines() if "::" in line]


@pytest.mark.skipif(vcan_available(), reason="vcan0 exists here: the vcan tests run natively")
@pytest.mark.timeout(900)
def test_the_vcan_tests_pass_on_socketcan_in_a_uml_guest(tmp_path: Path) -> None:
    if linux_uml() is None:
        message = "no linux.uml (apt install user-mode-linux) to run the vcan tests on SocketCAN"
        if os.environ.get("PIEZOD_REQUIRE_UML") == "1":
            pytest.fail(message)
        pytest.skip(message)
    expected = vcan_test_ids()
    assert len(expected) >= 5, expected
    report = tmp_path / "vcan.xml"
    result = subprocess.run(
        [str(RUNNER), sys.executable, "-m", "pytest", "-m", "vcan", "-q", "-p", "no:cacheprovider",
         f"--junitxml={report}", "tests"],
        capture_output=True, text=True, cwd=ROOT, timeout=840,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-3000:]
    suite = ET.parse(report).getroot().find("testsuite")
    assert suite is not None
    ran = int(suite.get("tests", 0)) - int(suite.get("skipped", 0))
    assert (ran, suite.get("failures"), suite.get("errors")) == (len(expected), "0", "0"), result.stdout[-3000:]


def test_the_uml_runner_returns_the_guests_exit_status() -> None:
    if linux_uml() is None:
        pytest.skip("no linux.uml here")
    result = subprocess.run(
        [str(RUNNER), "sh", "-c", "ip -brief link show vcan0; echo to stderr >&2; exit 7"],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert result.returncode == 7, result.stderr
    assert "vcan0" in result.stdout and "UP" in result.stdout
    assert "to stderr" in result.stdout  # the guest's command writes both streams to one log

"""deploy/piezod.service: systemd accepts it without a word, its sandbox scores ≤ 2.0, and piezod runs inside it.

The unit names /opt/piezod/venv/bin/piezod, which exists only on an installed machine, and
``systemd-analyze verify`` fails on a missing ExecStart binary. So the checks run on a copy in
which exactly two lines differ: ExecStart names this venv's piezod entry point and
LoadCredential= a file the test creates. Everything else is byte for byte the unit that ships.
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

UNIT = Path(__file__).resolve().parents[1] / "deploy" / "piezod.service"
INSTALLED_PIEZOD = "/opt/piezod/venv/bin/piezod"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")

pytestmark = pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed")


def analyze(*args: str | Path) -> subprocess.CompletedProcess[str]:
    assert SYSTEMD_ANALYZE is not None
    return subprocess.run(
        [SYSTEMD_ANALYZE, "--no-pager", *map(str, args)], capture_output=True, text=True, timeout=120, check=False
    )


def settings(text: str) -> dict[str, list[str]]:
    """Every ``Key=value`` of a unit, in order, repeated keys kept (configparser would merge them)."""
    found: dict[str, list[str]] = {}
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")):
            key, _, value = line.partition("=")
            found.setdefault(key, []).append(value)
    return found


@pytest.fixture
def unit_copy(tmp_path: Path) -> Path:
    """The unit with ExecStart and LoadCredential pointing at things that exist here; named piezod.service."""
    piezod = Path(sys.executable).with_name("piezod")
    assert piezod.is_file(), f"{piezod} is missing: install the repository into this venv (pip install -e .)"
    key = tmp_path / "api-key"
    key.write_text("a-test-key-of-more-than-sixteen-characters\n", encoding="utf-8")
    text = UNIT.read_text(encoding="utf-8")
    text = text.replace(f"\nExecStart={INSTALLED_PIEZOD} ", f"\nExecStart={piezod} ", 1)
    text = text.replace("\nLoadCredential=api-key:/etc/piezod/api-key\n", f"\nLoadCredential=api-key:{key}\n", 1)
    copy = tmp_path / "piezod.service"
    copy.write_text(text, encoding="utf-8")
    return copy


def test_the_copy_differs_only_in_the_two_rewritten_lines(unit_copy: Path) -> None:
    original = UNIT.read_bytes().split(b"\n")
    copy = unit_copy.read_bytes().split(b"\n")
    assert len(original) == len(copy)
    changed = [(a, b) for a, b in zip(original, copy, strict=True) if a != b]
    assert [a for a, _ in changed] == [
        f"ExecStart={INSTALLED_PIEZOD} serve --config /etc/piezod/piezod.toml".encode(),
        b"LoadCredential=api-key:/etc/piezod/api-key",
    ]
    assert changed[0][1].startswith(f"ExecStart={Path(sys.executable).with_name('piezod')} serve ".encode())


def test_systemd_verify_says_nothing(unit_copy: Path) -> None:
    # verify exits 0 even on "Unknown key ..., ignoring", so any output at all is a failure.
    result = analyze("verify", unit_copy)
    assert (result.returncode, result.stdout, result.stderr) == (0, "", "")


def test_the_shipped_unit_fails_verify_only_for_want_of_the_installed_binary() -> None:
    """Why the copy: on a machine without /opt/piezod, the one complaint is the missing binary."""
    if Path(INSTALLED_PIEZOD).exists():
        pytest.skip(f"{INSTALLED_PIEZOD} exists here: piezod is installed")
    result = analyze("verify", UNIT)
    assert result.returncode != 0
    complaints = (result.stdout + result.stderr).strip().splitlines()
    # systemd 252: "piezod.service: Command /opt/piezod/venv/bin/piezod is not executable: No such file or directory"
    assert len(complaints) == 1 and INSTALLED_PIEZOD in complaints[0] and "not executable" in complaints[0], complaints


def test_the_sandbox_exposure_is_at_most_2(unit_copy: Path) -> None:
    result = analyze("security", "--offline=yes", unit_copy)
    assert result.returncode == 0, result.stderr
    level = re.search(r"Overall exposure level for piezod\.service: (\d+\.\d+)", result.stdout)
    assert level is not None, result.stdout
    assert float(level.group(1)) <= 2.0, result.stdout
    passed = {m.group(1) for m in re.finditer(r"^✓ (\S+)", result.stdout, re.MULTILINE)}
    for setting in (
        "NoNewPrivileges=",
        "ProtectSystem=",
        "ProtectHome=",
        "PrivateTmp=",
        "MemoryDenyWriteExecute=",
        "SystemCallArchitectures=",
        "SystemCallFilter=~@privileged",
        "SystemCallFilter=~@resources",
        "CapabilityBoundingSet=~CAP_SYS_ADMIN",
        "RestrictNamespaces=~user",
        "ProtectKernelTunables=",
        "ProtectProc=",
        "NotifyAccess=",
    ):
        assert setting in passed, f"{setting} no longer passes:\n{result.stdout}"


def test_the_unit_is_the_one_the_lab_machine_needs() -> None:
    unit = settings(UNIT.read_text(encoding="utf-8"))
    single = {key: values[-1] for key, values in unit.items()}
    assert single["Type"] == "notify" and single["NotifyAccess"] == "main" and single["WatchdogSec"] == "10s"
    assert single["Restart"] == "on-failure" and single["RestartSec"] == "2s" and single["TimeoutStopSec"] == "20s"
    assert single["ExecStart"] == f"{INSTALLED_PIEZOD} serve --config /etc/piezod/piezod.toml"
    assert (single["User"], single["Group"], single["SupplementaryGroups"]) == ("piezod", "piezod", "dialout")
    assert single["StateDirectory"] == single["ConfigurationDirectory"] == "piezod"
    assert single["LoadCredential"] == "api-key:/etc/piezod/api-key"
    assert single["DevicePolicy"] == "closed"
    assert unit["DeviceAllow"] == ["char-ttyUSB rw", "char-ttyACM rw"]
    assert set(single["RestrictAddressFamilies"].split()) == {"AF_UNIX", "AF_INET", "AF_INET6", "AF_CAN", "AF_NETLINK"}
    assert (single["IPAddressDeny"], single["IPAddressAllow"]) == ("any", "localhost")
    assert single["CapabilityBoundingSet"] == single["AmbientCapabilities"] == ""
    assert "PrivateUsers" not in unit and "PrivateDevices" not in unit  # both would cut off the serial adapters
    assert single["WantedBy"] == "multi-user.target" and "network.target" in unit["After"]


# --- piezod inside the unit's seccomp rules ---------------------------------------------------------

#: Runs in a child: loads the unit's system call filter and MemoryDenyWriteExecute= as systemd does
#: (through libseccomp, a denied call failing with EPERM), checks that they bite, then exercises the
#: daemon's stack: numpy/OpenBLAS, the planner, python-can, pyserial, the API, a job on an emulated board.
SANDBOXED = textwrap.dedent(
    """
    import asyncio, ctypes, ctypes.util, errno, json, mmap, os, sys

    allowed, families, deny_write_execute = json.loads(sys.argv[1])
    lib = ctypes.CDLL(ctypes.util.find_library("seccomp") or "libseccomp.so.2", use_errno=True)

    class ArgCmp(ctypes.Structure):
        _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int), ("a", ctypes.c_uint64), ("b", ctypes.c_uint64)]

    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    lib.seccomp_rule_add_array.argtypes = [
        ctypes.c_void_p, ctypes.c_uint32, ctypes.c_int, ctypes.c_uint, ctypes.POINTER(ArgCmp)
    ]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    ALLOW, EPERM = 0x7FFF0000, 0x00050000 | errno.EPERM
    MASKED_EQ = 7

    def load(default, rules):
        ctx = lib.seccomp_init(default)
        for action, name, cmps in rules:
            nr = lib.seccomp_syscall_resolve_name(name.encode())
            if nr < 0:
                continue  # not a system call of this architecture
            array = (ArgCmp * max(1, len(cmps)))(*[ArgCmp(*c) for c in cmps])
            assert lib.seccomp_rule_add_array(ctx, action, nr, len(cmps), array) == 0, name
        assert lib.seccomp_load(ctx) == 0

    W, X, SHM_EXEC = mmap.PROT_WRITE, mmap.PROT_EXEC, 0o100000
    EQ, GT, AF_MAX = 4, 6, 64
    # RestrictAddressFamilies=: socket() of another family fails with EAFNOSUPPORT, as systemd has it.
    other_families = [f for f in range(AF_MAX) if f not in families]
    rules = [(0x00050000 | errno.EAFNOSUPPORT, "socket", [(0, EQ, f, 0)]) for f in other_families]
    rules.append((0x00050000 | errno.EAFNOSUPPORT, "socket", [(0, GT, AF_MAX, 0)]))
    if deny_write_execute:
        rules += [
            (EPERM, "mmap", [(2, MASKED_EQ, W | X, W | X)]),
            (EPERM, "mprotect", [(2, MASKED_EQ, X, X)]),
            (EPERM, "pkey_mprotect", [(2, MASKED_EQ, X, X)]),
            (EPERM, "shmat", [(2, MASKED_EQ, SHM_EXEC, SHM_EXEC)]),
        ]
    load(ALLOW, rules)  # first: the allow list below refuses seccomp() itself
    load(EPERM, [(ALLOW, name, []) for name in allowed])
    if deny_write_execute:
        try:
            mmap.mmap(-1, 4096, prot=mmap.PROT_READ | W | X)
            sys.exit("writable executable memory was not refused")
        except PermissionError:
            pass
    try:
        os.nice(0)  # @resources
        sys.exit("nice() was not refused")
    except PermissionError:
        pass
    import socket
    try:
        socket.socket(socket.AF_PACKET, socket.SOCK_RAW)
        sys.exit("an AF_PACKET socket was not refused")
    except OSError as err:
        assert err.errno == errno.EAFNOSUPPORT, err

    # What the daemon does with sockets: sd_notify, the API's listening socket, SocketCAN, netlink.
    from piezod.daemon.systemd import SystemdNotifier
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as supervisor:
        supervisor.bind(os.path.join(sys.argv[2], "notify"))
        with SystemdNotifier(os.path.join(sys.argv[2], "notify")) as notifier:
            assert notifier.ready() and supervisor.recv(64) == b"READY=1\\n"
    with socket.create_server(("127.0.0.1", 0)) as server:
        socket.create_connection(server.getsockname()).close()
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as err:
        # A kernel without SocketCAN (containers); the unit's list itself is checked by the test above.
        assert err.errno == errno.EAFNOSUPPORT, err
    socket.if_nameindex()  # netlink

    import numpy
    numpy.linalg.solve(numpy.eye(300) * 3 + 1, numpy.ones(300))  # OpenBLAS: its mbind() now fails quietly
    import scipy.interpolate, serial, can.interfaces.socketcan, can.interfaces.slcan
    import piezod.daemon.serve  # uvicorn, FastAPI, the API
    from piezod.daemon.config import parse_config
    from piezod.daemon.daemon import Daemon
    from piezod.jobs.model import JobRequest

    async def job(state_dir):
        robot = {"name": "a", "link": "virtual:sandbox", "emulated": True, "emulator": {"execution_speed": 50.0}}
        daemon = Daemon(parse_config({"daemon": {"state_dir": state_dir}, "robot": [robot]}))
        await daemon.start()
        try:
            curve = {"kind": "function", "expr": "sin(x)", "x_start": -3.14, "x_end": 3.14}
            submitted = await daemon.manager.submit(JobRequest.model_validate({"robot": "a", "curve": curve}))
            for _ in range(2000):
                done = daemon.manager.get(submitted.id)
                if done.state.is_finished:
                    return f"{done.state.value}: {done.reason}"
                await asyncio.sleep(0.01)
            return "still running"
        finally:
            await daemon.close()

    print(asyncio.run(job(sys.argv[2])))
    """
)


def system_call_allowlist(filters: list[str]) -> list[str]:
    """The system calls the unit's SystemCallFilter= lines allow, with systemd's rules: the first line
    without ``~`` starts an allow list, ``~`` lines take from it, later plain lines add to it."""
    listing = analyze("syscall-filter")
    assert listing.returncode == 0, listing.stderr
    groups: dict[str, list[str]] = {}
    current = None
    for line in listing.stdout.splitlines():
        if line.startswith("@"):
            current = groups.setdefault(line.strip(), [])
        elif current is not None and line.strip() and not line.strip().startswith("#"):
            current.append(line.strip())

    def expand(name: str) -> set[str]:
        return set().union(*(expand(n) for n in groups[name])) if name.startswith("@") else {name}

    assert filters and not filters[0].startswith("~"), "the unit's filter should be an allow list"
    allowed: set[str] = set()
    for entry in filters:
        names = set().union(*(expand(n) for n in entry.removeprefix("~").split()))
        allowed = allowed - names if entry.startswith("~") else allowed | names
    return sorted(allowed)


@pytest.mark.skipif(platform.machine() != "x86_64", reason="the check resolves system calls for x86_64")
def test_piezod_runs_under_the_units_system_call_filter(tmp_path: Path) -> None:
    unit = settings(UNIT.read_text(encoding="utf-8"))
    assert unit["SystemCallErrorNumber"] == ["EPERM"]  # the child mirrors this; the default would kill instead
    allowed = system_call_allowlist(unit["SystemCallFilter"])
    families = [getattr(socket, name) for name in unit["RestrictAddressFamilies"][-1].split()]
    deny_write_execute = unit.get("MemoryDenyWriteExecute") == ["yes"]
    result = subprocess.run(
        [sys.executable, "-c", SANDBOXED, json.dumps([allowed, families, deny_write_execute]), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
        cwd=Path(__file__).resolve().parents[1],
    )
    if result.returncode != 0 and "libseccomp" in result.stderr and "OSError" in result.stderr:
        pytest.skip(f"libseccomp cannot be loaded: {result.stderr.strip().splitlines()[-1]}")
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().startswith("completed"), result.stdout + result.stderr

"""piezod.daemon.systemd against a real unix datagram socket standing in for systemd's."""

from __future__ import annotations

import logging
import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from piezod.daemon.systemd import SystemdNotifier, watchdog_interval_s


@pytest.fixture
def supervisor(tmp_path: Path) -> Iterator[tuple[socket.socket, dict[str, str]]]:
    """A bound datagram socket and the environment that points a daemon at it."""
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(5.0)
        yield sock, {"NOTIFY_SOCKET": str(path)}


def test_each_message_is_one_datagram_of_key_value_lines(supervisor: tuple[socket.socket, dict[str, str]]) -> None:
    sock, environ = supervisor
    notifier = SystemdNotifier.from_environment(environ)
    assert notifier is not None
    with notifier:
        assert notifier.ready()
        assert sock.recv(4096) == b"READY=1\n"
        assert notifier.ready(status="2 robots connected")
        assert sock.recv(4096) == b"READY=1\nSTATUS=2 robots connected\n"
        assert notifier.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1\n"
        assert notifier.status("running job 7 on stage-a")
        assert sock.recv(4096) == b"STATUS=running job 7 on stage-a\n"
        assert notifier.stopping()
        assert sock.recv(4096) == b"STOPPING=1\n"
        assert notifier.stopping(status="closing links")
        assert sock.recv(4096) == b"STOPPING=1\nSTATUS=closing links\n"
        assert notifier.notify(STATUS="a\nb", ERRNO=5)  # a newline must not smuggle in another assignment
        assert sock.recv(4096) == b"STATUS=a b\nERRNO=5\n"
    assert not notifier.watchdog()  # closed


def test_an_abstract_socket_is_named_with_an_at_sign() -> None:
    name = f"piezod-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(5.0)
        notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": "@" + name})
        assert notifier is not None
        with notifier:
            assert notifier.ready()
            assert sock.recv(4096) == b"READY=1\n"


@pytest.mark.parametrize("environ", [{}, {"NOTIFY_SOCKET": ""}, {"WATCHDOG_USEC": "2000000"}])
def test_no_socket_means_no_notifier(environ: dict[str, str]) -> None:
    assert SystemdNotifier.from_environment(environ) is None


def test_a_missing_socket_fails_quietly_and_warns_once(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    notifier = SystemdNotifier.from_environment({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert notifier is not None
    with caplog.at_level(logging.DEBUG, logger="piezod.daemon.systemd"), notifier:
        assert notifier.ready() is False
        assert notifier.watchdog() is False
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "gone" in warnings[0].getMessage()


def test_a_socket_nobody_reads_any_more_fails_quietly(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    with SystemdNotifier(str(path)) as notifier:
        assert notifier.watchdog()
        sock.close()  # the path stays, nobody listens: ECONNREFUSED
        assert notifier.watchdog() is False


def test_no_fields_is_a_programming_error() -> None:
    with SystemdNotifier("/nonexistent/notify") as notifier, pytest.raises(ValueError):
        notifier.notify()


@pytest.mark.parametrize(
    ("environ", "expected_s"),
    [
        ({}, None),
        ({"WATCHDOG_USEC": "2000000"}, 1.0),
        ({"WATCHDOG_USEC": "10000000", "WATCHDOG_PID": str(os.getpid())}, 5.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "me"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({"WATCHDOG_USEC": ""}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
    ],
)
def test_the_watchdog_interval_is_half_the_period(environ: dict[str, str], expected_s: float | None) -> None:
    assert watchdog_interval_s(environ) == expected_s

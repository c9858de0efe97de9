"""sd_notify(3) spoken directly, so that ``Type=notify`` and ``WatchdogSec=`` need no extra dependency.

The protocol is one datagram of ``KEY=value`` lines sent to the unix socket named by
$NOTIFY_SOCKET. Stdlib only (socket, os, logging): this module must not import the rest of piezod.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping
from types import TracebackType

log = logging.getLogger(__name__)


class SystemdNotifier:
    """Speaks sd_notify(3) on $NOTIFY_SOCKET (a unix datagram socket; a leading '@' means the abstract namespace).

    Sending never raises: a daemon must not die because its supervisor's socket went away.
    The first failure is logged as a warning, later ones only at debug level, so a lost
    socket does not flood the journal at every watchdog ping.
    """

    def __init__(self, address: str) -> None:
        """A notifier for one socket; nothing is opened until the first notification.

        Args:
            address: the socket's path, or ``@name`` for the abstract namespace (as $NOTIFY_SOCKET names it).
        """
        if not address:
            raise ValueError("a notification socket address must not be empty")
        self.address = address
        # Linux spells an abstract address with a leading NUL; systemd spells it with '@'.
        self._target = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        self._is_closed = False
        self._has_warned = False

    @classmethod
    def from_environment(cls, environ: Mapping[str, str] | None = None) -> SystemdNotifier | None:
        """The notifier for $NOTIFY_SOCKET, or None when the service manager did not ask for notifications."""
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        return cls(address) if address else None

    def notify(self, **fields: str | int) -> bool:
        """Send ``fields`` as one datagram of ``KEY=value`` lines.

        Returns:
            True if the datagram was sent, False if it could not be (the socket is gone, refuses,
            or this notifier is closed).

        Raises:
            ValueError: no fields (a programming error, not a sending failure).
        """
        if not fields:
            raise ValueError("sd_notify needs at least one KEY=value field")
        if self._is_closed:
            return False
        # A newline inside a value would start a new assignment, so it becomes a space.
        message = "".join(f"{key}={str(value).replace(chr(10), ' ')}\n" for key, value in fields.items())
        try:
            if self._socket is None:
                self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._socket.sendto(message.encode("utf-8"), self._target)
        except OSError as err:
            level = logging.DEBUG if self._has_warned else logging.WARNING
            self._has_warned = True
            log.log(level, "cannot notify systemd on %s: %s", self.address, err.strerror or err)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """Startup is finished: systemd starts the units ordered after this one only now."""
        return self.notify(READY=1) if status is None else self.notify(READY=1, STATUS=status)

    def stopping(self, status: str | None = None) -> bool:
        """Shutdown has begun, so systemd does not mistake a slow stop for a hang of a running service."""
        return self.notify(STOPPING=1) if status is None else self.notify(STOPPING=1, STATUS=status)

    def watchdog(self) -> bool:
        """Still alive: resets the ``WatchdogSec=`` timer."""
        return self.notify(WATCHDOG=1)

    def status(self, text: str) -> bool:
        """A one-line status, shown by ``systemctl status``."""
        return self.notify(STATUS=text)

    def close(self) -> None:
        """Close the socket; later notifications return False."""
        self._is_closed = True
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()


def watchdog_interval_s(environ: Mapping[str, str] | None = None) -> float | None:
    """How often to send WATCHDOG=1: half of $WATCHDOG_USEC, as sd_watchdog_enabled(3) advises.

    Returns:
        The interval in seconds, or None when no watchdog is configured, the values are not
        valid, or $WATCHDOG_PID names another process (the watchdog is a parent's or a child's).
    """
    env = os.environ if environ is None else environ
    try:
        period_us = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    if period_us <= 0:
        return None
    pid_text = env.get("WATCHDOG_PID", "")
    if pid_text:
        try:
            pid = int(pid_text)
        except ValueError:
            return None
        if pid != os.getpid():
            return None
    return period_us / 2 / 1_000_000

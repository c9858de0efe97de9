"""piezod's error tree; every error piezod raises on purpose is one of these.

    PiezodError
    ├── InputError                 the caller gave something unusable (the API maps it to 4xx)
    │   ├── ExpressionError        an expression string that cannot be parsed or is not allowed
    │   ├── CurveError             a curve that violates the method's requirements
    │   └── ParameterError         a planning parameter out of range (ε, α, m, s, start, ...)
    ├── PlanningError              the planner could not do its work (for example, too large)
    └── LinkError                  a link to a driver board failed or was misused
        ├── LinkClosedError        the link is closed (or was closed while waiting)
        └── LinkLostError          the device went away: unplugged, port closed, bus error

Errors of the libraries underneath are translated where piezod calls them,
with ``raise ... from err``; HTTP status codes are chosen only in ``piezod.api``.
"""

from __future__ import annotations


class PiezodError(Exception):
    """Base of every error piezod raises on purpose."""


class InputError(PiezodError, ValueError):
    """The input is unusable; the message says what is wrong and where."""

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class ExpressionError(InputError):
    """An expression string that cannot be parsed or uses something not allowed."""


class CurveError(InputError):
    """A curve that is undefined, discontinuous or not smooth enough inside its range."""


class ParameterError(InputError):
    """A planning parameter outside its allowed range."""


class PlanningError(PiezodError):
    """The planner could not complete its work for a reason other than bad input."""


class LinkError(PiezodError):
    """A link to a driver board failed; the message says which link and why."""


class LinkClosedError(LinkError):
    """The link is not open, or was closed while an operation waited on it."""


class LinkLostError(LinkError):
    """The device behind the link went away; ``open()`` may be called again to reconnect."""


class TransmitBusyError(LinkError):
    """The transport's transmit buffer is full for now (SocketCAN's ENOBUFS): try again shortly.

    Raised by a link's transport and handled by the link itself, which retries until the
    buffer drains or, after ``Link.busy_timeout_s``, declares the link lost.
    """

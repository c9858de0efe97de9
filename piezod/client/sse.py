"""A sans-I/O decoder of Server-Sent Events (text/event-stream), as the WHATWG HTML standard parses them.

Standard library only: bytes in, events out; the client feeds it what httpx reads.
"""

from __future__ import annotations

import codecs
import json
import re
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SseEvent:
    """One dispatched event: its type (``message`` unless named), its data lines joined by newlines, the last id."""

    event: str
    data: str
    id: str | None = None

    def json(self) -> Any:
        return json.loads(self.data)


_LINE_END = re.compile(r"\r\n|\r|\n")


class SseDecoder:
    """text/event-stream as the WHATWG HTML standard parses it: bytes in, complete events out.

    Chunks may split anything (a line, a CR LF pair, a UTF-8 character); an event is dispatched
    only at its blank line, and an unfinished one at the end of the stream is dropped, as a
    browser's EventSource does. Comment lines (``:``, the server's keep-alives) are counted.
    """

    def __init__(self) -> None:
        self._decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
        self._buffer = ""
        self._at_start = True
        self._skip_lf = False  # the last chunk ended in CR: a LF right after it belongs to the same line end
        self._event_type = ""
        self._data: list[str] = []
        self.last_id: str | None = None
        self.retry_ms: int | None = None
        self.comments = 0

    def feed(self, data: bytes) -> list[SseEvent]:
        text = self._decoder.decode(data)
        if not text:
            return []
        if self._at_start:
            self._at_start = False
            text = text.removeprefix("\ufeff")
        if self._skip_lf:
            self._skip_lf = False
            text = text.removeprefix("\n")
        text = self._buffer + text
        lines = _LINE_END.split(text)
        self._buffer = lines.pop()
        self._skip_lf = text.endswith("\r")
        events = []
        for line in lines:
            event = self._line(line)
            if event is not None:
                events.append(event)
        return events

    def _line(self, line: str) -> SseEvent | None:
        if not line:
            return self._dispatch()
        if line.startswith(":"):
            self.comments += 1
            return None
        name, colon, value = line.partition(":")
        if colon and value.startswith(" "):
            value = value[1:]
        if name == "event":
            self._event_type = value
        elif name == "data":
            self._data.append(value)
        elif name == "id":
            if "\0" not in value:
                self.last_id = value
        elif name == "retry" and value.isascii() and value.isdigit():
            self.retry_ms = int(value)
        return None  # other fields are ignored, as the standard says

    def _dispatch(self) -> SseEvent | None:
        data, event_type = self._data, self._event_type
        self._data, self._event_type = [], ""
        if not data:
            return None
        return SseEvent(event=event_type or "message", data="\n".join(data), id=self.last_id)

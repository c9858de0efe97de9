"""Traffic recording any link can switch on: every frame, timestamped, in a file standard CAN tools read."""

from __future__ import annotations

import time
from pathlib import Path

from firmware_protocol import Message, can_id
from firmware_protocol.can_codec import encode_payload
from piezod.errors import LinkError


class TrafficRecorder:
    """Every frame of a link, in a log file standard CAN tools read (by suffix: .asc, .blf, .log, .csv).

    Serial and in-memory links are recorded as the CAN frames their messages would be,
    so one viewer, ``cantools decode`` or ``can.player`` serves every link. Text formats are
    flushed every ``flush_interval_s``, so that ``tail -f`` shows the traffic as it happens.
    """

    flush_interval_s = 0.1

    def __init__(self, path: str | Path, channel: str) -> None:
        import can

        self.path = Path(path)
        self.channel = channel
        self._can = can
        try:
            self._writer = can.Logger(str(self.path))
        except (ValueError, OSError) as err:
            raise LinkError(f"cannot record traffic to {self.path}: {err}") from err
        writer = self._writer
        self._text_file = writer.file if isinstance(writer, can.io.generic.TextIOMessageWriter) else None
        self._next_flush = 0.0

    def record(self, message: Message, node_id: int, *, received: bool) -> None:
        frame = self._can.Message(
            timestamp=time.time(),
            arbitration_id=can_id(message.TYPE, node_id),
            data=encode_payload(message),
            is_extended_id=False,
            is_rx=received,
            channel=self.channel,
        )
        self._writer.on_message_received(frame)
        if self._text_file is not None and frame.timestamp >= self._next_flush:
            self._next_flush = frame.timestamp + self.flush_interval_s
            self._text_file.flush()

    def close(self) -> None:
        self._writer.stop()

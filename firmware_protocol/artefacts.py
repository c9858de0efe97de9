"""Generate the protocol's machine-readable artefacts from the message layouts.

``python -m firmware_protocol.artefacts`` rewrites ``vectors.json`` (golden vectors),
``piezod.dbc`` (the CAN database) and the generated tables inside ``PROTOCOL.md``;
a test checks the committed files are exactly what this produces, so the spec and
the artefacts never drift from the code.
"""

from __future__ import annotations

import argparse
import enum
import json
import random
from pathlib import Path
from typing import Any

from firmware_protocol.can_codec import BROADCAST_NODE, MAX_BOARD_NODE, can_id, encode_can
from firmware_protocol.messages import (
    MESSAGE_CLASSES,
    PROTOCOL_VERSION,
    BoardState,
    Direction,
    FaultCode,
    Faults,
    Field,
    Message,
    NackReason,
    Segment,
)
from firmware_protocol.serial_framing import encode_serial

HERE = Path(__file__).parent
VECTORS_PATH = HERE / "vectors.json"
DBC_PATH = HERE / "piezod.dbc"
SPEC_PATH = HERE / "PROTOCOL.md"


def _value(spec: Field, raw: int) -> Any:
    return spec.from_raw(raw)


def _valid_raws(spec: Field) -> list[int]:
    if spec.kind is None:
        return [spec.raw_minimum, spec.raw_maximum]
    values = sorted(int(v) for v in spec.kind)  # type: ignore[attr-defined]
    if spec.kind is Faults:
        return [0, int(Faults(sum(int(v) for v in Faults)))]
    return [values[0], values[-1]]


TYPICAL: dict[type[Message], dict[str, Any]] = {
    Segment: {"seq": 1, "sector": 3, "amplitude_v": 40.0, "frequency_hz": 25_000, "duration_us": 2_500},
}


def vectors() -> list[dict[str, Any]]:
    """Several vectors per message: all fields at their minimum, at their maximum, and mixed values."""
    rng = random.Random(20261212)
    out = []
    for cls in MESSAGE_CLASSES:
        nodes = [0, MAX_BOARD_NODE, 7]
        if cls.DIRECTION is Direction.HOST_TO_BOARD:
            nodes.append(BROADCAST_NODE)
        cases: list[tuple[str, Message]] = []
        cases.append(("minimum", cls(**{f.name: _value(f, _valid_raws(f)[0]) for f in cls.LAYOUT})))
        cases.append(("maximum", cls(**{f.name: _value(f, _valid_raws(f)[-1]) for f in cls.LAYOUT})))
        if cls in TYPICAL:
            cases.append(("typical", cls(**TYPICAL[cls])))
        for index in range(3):
            fields = {}
            for spec in cls.LAYOUT:
                if spec.kind is not None:
                    choices = [int(v) for v in spec.kind]  # type: ignore[attr-defined]
                    raw = rng.choice(choices) if spec.kind is not Faults else rng.randrange(0, 64)
                else:
                    raw = rng.randint(spec.raw_minimum, spec.raw_maximum)
                fields[spec.name] = _value(spec, raw)
            cases.append((f"random {index + 1}", cls(**fields)))
        for position, (label, message) in enumerate(cases):
            node = nodes[position % len(nodes)]
            arbitration_id, data = encode_can(message, node)
            out.append(
                {
                    "message": cls.TYPE.name,
                    "case": label,
                    "node_id": node,
                    "fields": message.values(),
                    "can_id": arbitration_id,
                    "can_data": data.hex(),
                    "serial": encode_serial(message, node).hex(),
                }
            )
    return out


def vectors_json() -> str:
    document = {
        "protocol_version": f"{PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}",
        "about": (
            "Golden vectors: every message built from 'fields' for 'node_id' encodes to exactly "
            "'can_id' and 'can_data' (hex) on CAN and to 'serial' (hex, END included) on a serial link, "
            "and decodes back. Enum fields are given by name, flag fields as integers, "
            "physical values in the units of PROTOCOL.md."
        ),
        "vectors": vectors(),
    }
    return json.dumps(document, indent=1, ensure_ascii=False) + "\n"


# --- DBC -------------------------------------------------------------------------------------------

_ENUMS: dict[type[enum.IntEnum], str] = {BoardState: "state", FaultCode: "fault code", NackReason: "reason"}


def _dbc_number(value: float) -> str:
    return f"{value:.10g}"


def dbc() -> str:
    """The CAN database: every message at node 0 (match frames with the mask 0x7E0)."""
    lines = [
        f'VERSION "piezod firmware protocol {PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}"',
        "",
        "NS_ :",
        "\tCM_",
        "\tBA_DEF_",
        "\tBA_",
        "\tVAL_",
        "",
        "BS_:",
        "",
        "BU_: HOST BOARD",
        "",
    ]
    comments = []
    values = []
    for cls in MESSAGE_CLASSES:
        frame_id = can_id(cls.TYPE, 0)
        sender, receiver = ("HOST", "BOARD") if cls.DIRECTION is Direction.HOST_TO_BOARD else ("BOARD", "HOST")
        lines.append(f"BO_ {frame_id} {cls.TYPE.name}: {cls.size()} {sender}")
        for spec in cls.LAYOUT:
            sign = "-" if spec.signed else "+"
            factor = 1 / spec.divisor
            lo = spec.raw_minimum / spec.divisor
            hi = spec.raw_maximum / spec.divisor
            if spec.kind is not None and spec.kind is not Faults:
                members = [int(v) for v in spec.kind]  # type: ignore[attr-defined]
                lo, hi = min(members), max(members)
            lines.append(
                f" SG_ {spec.name} : {spec.start}|{spec.bits}@1{sign} ({_dbc_number(factor)},0) "
                f'[{_dbc_number(lo)}|{_dbc_number(hi)}] "{spec.unit}" {receiver}'
            )
            if spec.doc:
                comments.append(f'CM_ SG_ {frame_id} {spec.name} "{spec.doc}";')
            if spec.kind is not None and spec.kind is not Faults:
                choices = " ".join(f'{int(v)} "{v.name}"' for v in spec.kind)  # type: ignore[attr-defined]
                values.append(f"VAL_ {frame_id} {spec.name} {choices} ;")
        lines.append("")
        comments.insert(len(comments), f'CM_ BO_ {frame_id} "{cls.DOC}";')
    header_comment = (
        'CM_ "piezod host <-> driver board protocol. Identifier = message type << 5 | node id '
        "(boards 0-30, 31 = broadcast from the host); messages are listed at node 0: match frames with "
        'the frame id mask 0x7E0 (cantools decode -m 0x7E0). Specification: PROTOCOL.md.";'
    )
    return "\n".join([*lines, header_comment, *comments, *values, ""]) + "\n"


# --- the generated sections of PROTOCOL.md ----------------------------------------------------------------


def _since(cls: type[Message]) -> str:
    return f"{cls.SINCE[0]}.{cls.SINCE[1]}"


def _message_table() -> str:
    lines = [
        "| type | message | direction | CAN id (node n) | DLC | since | what it does |",
        "|---|---|---|---|---|---|---|",
    ]
    for cls in MESSAGE_CLASSES:
        lines.append(
            f"| 0x{cls.TYPE:02X} | {cls.TYPE.name} | {cls.DIRECTION.value} | 0x{can_id(cls.TYPE, 0):03X} + n "
            f"| {cls.size()} | {_since(cls)} | {cls.DOC} |"
        )
    return "\n".join(lines)


def _layout_tables() -> str:
    out = []
    for cls in MESSAGE_CLASSES:
        since = f", since {_since(cls)}" if cls.SINCE != (1, 0) else ""
        out.append(f"#### {cls.TYPE.name} (type 0x{cls.TYPE:02X}, {cls.size()} data bytes{since})")
        out.append("")
        out.append("| bits | field | range | unit, resolution | meaning |")
        out.append("|---|---|---|---|---|")
        for spec in cls.LAYOUT:
            bits = f"{spec.start}" if spec.bits == 1 else f"{spec.start}–{spec.start + spec.bits - 1}"
            if spec.kind is Faults:
                value_range = "flags, see Faults"
            elif spec.kind is not None:
                value_range = f"{spec.kind.__name__}, see below"
            else:
                value_range = f"{spec.raw_minimum}–{spec.raw_maximum}" + (" (signed)" if spec.signed else "")
            unit = f"{1 / spec.divisor:g} {spec.unit}" if spec.divisor != 1 else (f"1 {spec.unit}" if spec.unit else "")
            out.append(f"| {bits} | `{spec.name}` | {value_range} | {unit} | {spec.doc} |")
        out.append("")
    return "\n".join(out).rstrip()


def _enum_tables() -> str:
    out = []
    for kind, title in (
        (BoardState, "Board states (STATUS.state)"),
        (FaultCode, "Fault codes (FAULT.code); STATUS.faults and FAULT.active set bit code − 1"),
        (NackReason, "NACK reasons (NACK.reason)"),
    ):
        out.append(f"**{title}**")
        out.append("")
        out.append("| value | name |")
        out.append("|---|---|")
        for member in kind:  # type: ignore[attr-defined]
            out.append(f"| {int(member)} | {member.name} |")
        out.append("")
    return "\n".join(out).rstrip()


def _capacity() -> str:
    from firmware_protocol.capacity import format_capacity_table

    return format_capacity_table()


def _replacement() -> str:
    from firmware_protocol.capacity import format_replacement_table

    return format_replacement_table()


GENERATED_SECTIONS = {
    "messages": _message_table,
    "layouts": _layout_tables,
    "enums": _enum_tables,
    "capacity": _capacity,
    "replacement": _replacement,
}


def spec_with_generated_sections(text: str) -> str:
    """``text`` with every ``<!-- BEGIN GENERATED name -->`` … ``<!-- END GENERATED -->`` block refreshed."""
    for name, make in GENERATED_SECTIONS.items():
        begin, end = f"<!-- BEGIN GENERATED {name} -->", "<!-- END GENERATED -->"
        start = text.index(begin) + len(begin)
        stop = text.index(end, start)
        text = text[:start] + "\n" + make() + "\n" + text[stop:]
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description="Regenerate vectors.json and piezod.dbc from the message layouts.")
    parser.add_argument("--check", action="store_true", help="only check that the files are up to date")
    args = parser.parse_args()
    stale = []
    spec = spec_with_generated_sections(SPEC_PATH.read_text(encoding="utf-8"))
    for path, text in ((VECTORS_PATH, vectors_json()), (DBC_PATH, dbc()), (SPEC_PATH, spec)):
        if path.exists() and path.read_text(encoding="utf-8") == text:
            continue
        stale.append(path.name)
        if not args.check:
            path.write_text(text, encoding="utf-8")
    if args.check and stale:
        raise SystemExit(f"out of date: {', '.join(stale)} (run python -m firmware_protocol.artefacts)")
    print("up to date" if not stale else f"wrote {', '.join(stale)}")


if __name__ == "__main__":
    main()

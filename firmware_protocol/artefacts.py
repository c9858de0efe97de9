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
    MessageType,
    NackReason,
    PairFrequency,
    PairSegment,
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
    PairSegment: {"seq": 2, "sector": 3, "amplitude_v": 40.0, "next_amplitude_v": 20.0, "duration_us": 2_500},
    PairFrequency: {"command": 5, "frequency_hz": 25_000},
}


def in_version_order() -> list[type[Message]]:
    """The messages of 1.0 in type order, then each minor version's additions.

    The vectors are drawn in this order from one seeded generator, so a new version appends its
    vectors and leaves those of the older messages exactly as they were.
    """
    return sorted(MESSAGE_CLASSES, key=lambda cls: cls.SINCE)


def vectors() -> list[dict[str, Any]]:
    """Several vectors per message: all fields at their minimum, at their maximum, and mixed values."""
    rng = random.Random(20261212)
    out = []
    for cls in in_version_order():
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
                    "message": cls.NAME,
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


#: a DBC message has one set of uniquely named signals, so a type with variants is one multiplexed
#: message: its multiplexer signal, and the multiplexer values of each variant (PROTOCOL.md section 8)
DBC_MULTIPLEXERS: dict[MessageType, tuple[str, dict[type[Message], tuple[int, int]]]] = {
    MessageType.SEGMENT: ("sector", {Segment: (1, 15), PairSegment: (0, 0)}),
}
#: the DBC signal of each field of a variant, where the names would clash with its type's others
DBC_SIGNALS: dict[type[Message], dict[str, str]] = {
    PairSegment: {
        "variant": "sector",  # the multiplexer
        "sector": "pair_sector",
        "amplitude_v": "pair_amplitude_v",
        "duration_us": "pair_duration_us",
    },
}


def dbc_signal_name(cls: type[Message], field_name: str) -> str:
    """The signal of ``piezod.dbc`` that carries field ``field_name`` of ``cls``."""
    return DBC_SIGNALS.get(cls, {}).get(field_name, field_name)


def _signal_range(spec: Field) -> tuple[float, float]:
    if spec.kind is not None and spec.kind is not Faults:
        members = [int(v) for v in spec.kind]  # type: ignore[attr-defined]
        return min(members), max(members)
    return spec.raw_minimum / spec.divisor, spec.raw_maximum / spec.divisor


def dbc() -> str:
    """The CAN database: every message type at node 0 (match frames with the mask 0x7E0).

    A type with variants is one message multiplexed by the field that tells them apart
    (DBC_MULTIPLEXERS): SEGMENT's signals for sector 1-15, PAIR_SEGMENT's for sector 0.
    """
    lines = [
        f'VERSION "piezod firmware protocol {PROTOCOL_VERSION[0]}.{PROTOCOL_VERSION[1]}"',
        "",
        "NS_ :",
        "\tCM_",
        "\tBA_DEF_",
        "\tBA_",
        "\tVAL_",
        "\tSG_MUL_VAL_",
        "",
        "BS_:",
        "",
        "BU_: HOST BOARD",
        "",
    ]
    comments = []
    values = []
    multiplexed = []
    for message_type in dict.fromkeys(cls.TYPE for cls in MESSAGE_CLASSES):
        variants = [cls for cls in MESSAGE_CLASSES if message_type == cls.TYPE]
        first = variants[0]
        frame_id = can_id(message_type, 0)
        sender, receiver = ("HOST", "BOARD") if first.DIRECTION is Direction.HOST_TO_BOARD else ("BOARD", "HOST")
        lines.append(f"BO_ {frame_id} {message_type.name}: {first.size()} {sender}")
        multiplexer, mux_values = DBC_MULTIPLEXERS.get(message_type, ("", {}))
        shared = set.intersection(*({dbc_signal_name(c, f.name) for f in c.LAYOUT} for c in variants))
        emitted: set[str] = set()
        for cls in variants:
            for spec in cls.LAYOUT:
                name = dbc_signal_name(cls, spec.name)
                if name in emitted:
                    continue  # a field every variant has (seq), or the multiplexer
                emitted.add(name)
                sign = "-" if spec.signed else "+"
                lo, hi = _signal_range(spec)
                marker = ""
                if name == multiplexer:
                    marker = " M"
                    lo = min(low for low, _ in mux_values.values())
                    hi = max(high for _, high in mux_values.values())
                elif name not in shared:
                    low, high = mux_values[cls]
                    marker = f" m{low}"
                    multiplexed.append(f"SG_MUL_VAL_ {frame_id} {name} {multiplexer} {low}-{high};")
                lines.append(
                    f" SG_ {name}{marker} : {spec.start}|{spec.bits}@1{sign} ({_dbc_number(1 / spec.divisor)},0) "
                    f'[{_dbc_number(lo)}|{_dbc_number(hi)}] "{spec.unit}" {receiver}'
                )
                if spec.doc:
                    comments.append(f'CM_ SG_ {frame_id} {name} "{spec.doc}";')
                if spec.kind is not None and spec.kind is not Faults:
                    choices = " ".join(f'{int(v)} "{v.name}"' for v in spec.kind)  # type: ignore[attr-defined]
                    values.append(f"VAL_ {frame_id} {name} {choices} ;")
        lines.append("")
        doc = first.DOC
        for cls in variants[1:]:
            low, high = mux_values[cls]
            value = str(low) if low == high else f"{low}-{high}"
            doc += f" With {multiplexer} {value} ({cls.NAME}, since {_since(cls)}): {cls.DOC[0].lower()}{cls.DOC[1:]}"
        comments.append(f'CM_ BO_ {frame_id} "{doc}";')
    header_comment = (
        'CM_ "piezod host <-> driver board protocol. Identifier = message type << 5 | node id '
        "(boards 0-30, 31 = broadcast from the host); messages are listed at node 0: match frames with "
        'the frame id mask 0x7E0 (cantools decode -m 0x7E0). Specification: PROTOCOL.md.";'
    )
    return "\n".join([*lines, header_comment, *comments, *values, *multiplexed, ""]) + "\n"


# --- the generated sections of PROTOCOL.md ----------------------------------------------------------------


def _since(cls: type[Message]) -> str:
    return f"{cls.SINCE[0]}.{cls.SINCE[1]}"


def _type_of(cls: type[Message]) -> str:
    """The type number, and for a variant the field value that marks it: ``0x06, sector 0``."""
    if cls.TYPE.name == cls.NAME:
        return f"0x{cls.TYPE:02X}"
    multiplexer, mux_values = DBC_MULTIPLEXERS[cls.TYPE]
    low, high = mux_values[cls]
    return f"0x{cls.TYPE:02X}, {multiplexer} {low if low == high else f'{low}-{high}'}"


def _message_table() -> str:
    lines = [
        "| type | message | direction | CAN id (node n) | DLC | since | what it does |",
        "|---|---|---|---|---|---|---|",
    ]
    for cls in MESSAGE_CLASSES:
        lines.append(
            f"| {_type_of(cls)} | {cls.NAME} | {cls.DIRECTION.value} | 0x{can_id(cls.TYPE, 0):03X} + n "
            f"| {cls.size()} | {_since(cls)} | {cls.DOC} |"
        )
    return "\n".join(lines)


def _layout_tables() -> str:
    out = []
    for cls in MESSAGE_CLASSES:
        since = f", since {_since(cls)}" if cls.SINCE != (1, 0) else ""
        out.append(f"#### {cls.NAME} (type {_type_of(cls)}, {cls.size()} data bytes{since})")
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


def _pair_frequency() -> str:
    from firmware_protocol.capacity import format_pair_frequency_table

    return format_pair_frequency_table()


GENERATED_SECTIONS = {
    "messages": _message_table,
    "layouts": _layout_tables,
    "enums": _enum_tables,
    "capacity": _capacity,
    "replacement": _replacement,
    "pair frequency": _pair_frequency,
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

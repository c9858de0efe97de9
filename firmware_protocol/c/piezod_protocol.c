/*
 * piezod_protocol.c - C99 reference codec for the board side of the piezod frame protocol.
 *
 * The layouts below transcribe firmware_protocol/messages.py field by field; the
 * checks transcribe can_codec.py and serial_framing.py, in the same order, so both
 * codecs accept and reject the same frames (test_c_codec.py holds them to that).
 */
#include "piezod_protocol.h"

#include <string.h>

/* --- layouts --------------------------------------------------------------------------------------- */

/* One field: bits start .. start + bits - 1 of the payload read as one little-endian integer,
 * stored in the pz_message member at `offset` of `size` bytes; valid raw values min .. max
 * (a negative min marks a two's complement field). A flag set (`flags`) is masked with max
 * on decode instead: its undefined bits are reserved, written 0 and ignored on receipt. */
typedef struct {
    uint8_t start;
    uint8_t bits;
    uint8_t offset;
    uint8_t size;
    int32_t min;
    int32_t max;
    uint8_t flags;
} pz_field;

/* The member's place and width come from the struct itself, so a layout entry can only
 * disagree with the struct about the wire, never about memory. */
#define PZ_FIELD(member, start, bits, min, max)                                                    \
    {                                                                                                \
        (start), (bits), (uint8_t)offsetof(pz_message, u.member),                                   \
            (uint8_t)sizeof(((pz_message *)0)->u.member), (min), (max), 0u                          \
    }

/* A fault flag set: bits 0-5 defined (PZ_FAULTS_*), bits 6-7 reserved. */
#define PZ_FLAGS(member, start)                                                                    \
    {                                                                                                \
        (start), 8u, (uint8_t)offsetof(pz_message, u.member), (uint8_t)sizeof(((pz_message *)0)->u.member), \
            0, PZ_DEFINED_FAULTS, 1u                                                                 \
    }

/* All ones in `bits`: the default maximum of an unsigned field. */
#define PZ_ONES(bits) ((int32_t)((UINT32_C(1) << (bits)) - 1u))

/* Enumerated fields are plain ranges here because every enumeration of the protocol is
 * contiguous: BoardState 0..4, FaultCode 1..6, NackReason 1..5. */

static const pz_field ESTOP_FIELDS[] = {
    PZ_FIELD(estop.counter, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field FAULT_FIELDS[] = {
    PZ_FIELD(fault.code, 0, 8, PZ_FAULT_WATCHDOG, PZ_FAULT_INTERNAL),
    PZ_FLAGS(fault.active, 8),
    PZ_FIELD(fault.seq, 16, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
    PZ_FIELD(fault.boot_id, 32, 16, 0, PZ_ONES(16)),
    PZ_FIELD(fault.counter, 48, 8, 0, PZ_ONES(8)),
};
static const pz_field STOP_FIELDS[] = {
    PZ_FIELD(stop.command, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field HOLD_FIELDS[] = {
    PZ_FIELD(hold.command, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field NACK_FIELDS[] = {
    PZ_FIELD(nack.ref, 0, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
    PZ_FIELD(nack.command, 13, 1, 0, 1),
    PZ_FIELD(nack.reason, 16, 8, PZ_NACK_GAP, PZ_NACK_VERSION),
    PZ_FIELD(nack.boot_lo, 24, 8, 0, PZ_ONES(8)),
};
static const pz_field ACK_FIELDS[] = {
    PZ_FIELD(ack.seq, 0, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
    PZ_FIELD(ack.credit, 16, 8, 0, PZ_ONES(8)),
    PZ_FIELD(ack.command, 24, 8, 0, PZ_ONES(8)),
    PZ_FIELD(ack.boot_lo, 32, 8, 0, PZ_ONES(8)),
};
static const pz_field SEGMENT_FIELDS[] = {
    PZ_FIELD(segment.seq, 0, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
    PZ_FIELD(segment.sector, 13, 4, 1, PZ_ONES(4)),
    PZ_FIELD(segment.amplitude_dv, 17, 10, 0, PZ_ONES(10)),
    PZ_FIELD(segment.frequency_hz, 27, 17, 0, PZ_ONES(17)),
    PZ_FIELD(segment.duration_us, 44, 20, 1, PZ_ONES(20)),
};
static const pz_field RESUME_FIELDS[] = {
    PZ_FIELD(resume.command, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field START_FIELDS[] = {
    PZ_FIELD(start.command, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field CLEAR_FAULT_FIELDS[] = {
    PZ_FIELD(clear_fault.command, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field HEARTBEAT_FIELDS[] = {
    PZ_FIELD(heartbeat.counter, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field STATUS_FIELDS[] = {
    PZ_FIELD(status.state, 0, 4, PZ_STATE_IDLE, PZ_STATE_FAULT),
    PZ_FLAGS(status.faults, 8),
    PZ_FIELD(status.queue_depth, 16, 8, 0, PZ_ONES(8)),
    PZ_FIELD(status.done_seq, 24, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
    PZ_FIELD(status.boot_id, 40, 16, 0, PZ_ONES(16)),
    PZ_FIELD(status.counter, 56, 8, 0, PZ_ONES(8)),
};
static const pz_field POSITION_FIELDS[] = {
    PZ_FIELD(position.x_cum, 0, 28, -PZ_ONES(27) - 1, PZ_ONES(27)),
    PZ_FIELD(position.y_cum, 28, 28, -PZ_ONES(27) - 1, PZ_ONES(27)),
    PZ_FIELD(position.counter, 56, 8, 0, PZ_ONES(8)),
};
static const pz_field GET_STATUS_FIELDS[] = {
    PZ_FIELD(get_status.counter, 0, 8, 0, PZ_ONES(8)),
};
static const pz_field GET_INFO_FIELDS[] = {
    PZ_FIELD(get_info.counter, 0, 8, 0, PZ_ONES(8)),
    PZ_FIELD(get_info.host_major, 8, 8, 0, PZ_ONES(8)),
    PZ_FIELD(get_info.host_minor, 16, 8, 0, PZ_ONES(8)),
};
static const pz_field INFO_FIELDS[] = {
    PZ_FIELD(info.protocol_major, 0, 8, 0, PZ_ONES(8)),
    PZ_FIELD(info.protocol_minor, 8, 8, 0, PZ_ONES(8)),
    PZ_FIELD(info.firmware_major, 16, 8, 0, PZ_ONES(8)),
    PZ_FIELD(info.firmware_minor, 24, 8, 0, PZ_ONES(8)),
    PZ_FIELD(info.firmware_patch, 32, 8, 0, PZ_ONES(8)),
    PZ_FIELD(info.sectors, 40, 8, 1, 15),
    PZ_FIELD(info.boot_id, 48, 16, 0, PZ_ONES(16)),
};
static const pz_field LIMITS_FIELDS[] = {
    PZ_FIELD(limits.max_amplitude_dv, 0, 10, 0, PZ_ONES(10)),
    PZ_FIELD(limits.min_frequency_hz, 10, 17, 0, PZ_ONES(17)),
    PZ_FIELD(limits.max_frequency_hz, 27, 17, 0, PZ_ONES(17)),
    PZ_FIELD(limits.queue_capacity, 44, 8, 1, PZ_ONES(8)),
    PZ_FIELD(limits.watchdog_ms, 52, 12, 1, PZ_ONES(12)),
};
static const pz_field TRUNCATE_FIELDS[] = {
    PZ_FIELD(truncate.command, 0, 8, 0, PZ_ONES(8)),
    PZ_FIELD(truncate.from_seq, 8, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
};
/* SEGMENT's variant: its sector field (bits 13-16) is the variant marker, here always 0 */
static const pz_field PAIR_SEGMENT_FIELDS[] = {
    PZ_FIELD(pair_segment.seq, 0, PZ_SEQ_BITS, 0, PZ_ONES(PZ_SEQ_BITS)),
    PZ_FIELD(pair_segment.variant, 13, 4, 0, 0),
    PZ_FIELD(pair_segment.sector, 17, 4, 1, PZ_ONES(4)),
    PZ_FIELD(pair_segment.amplitude_dv, 21, 10, 0, PZ_ONES(10)),
    PZ_FIELD(pair_segment.next_amplitude_dv, 31, 10, 0, PZ_ONES(10)),
    PZ_FIELD(pair_segment.duration_us, 41, 20, 1, PZ_ONES(20)),
};
static const pz_field PAIR_FREQUENCY_FIELDS[] = {
    PZ_FIELD(pair_frequency.command, 0, 8, 0, PZ_ONES(8)),
    PZ_FIELD(pair_frequency.frequency_hz, 8, 17, 1, PZ_ONES(17)),
};

/* Bit t set: type t is sent by the host, so node 31 (broadcast) is allowed for it. */
#define PZ_HOST_TO_BOARD_TYPES                                                                       \
    ((1ul << PZ_TYPE_ESTOP) | (1ul << PZ_TYPE_STOP) | (1ul << PZ_TYPE_HOLD) |                      \
     (1ul << PZ_TYPE_SEGMENT) | (1ul << PZ_TYPE_RESUME) | (1ul << PZ_TYPE_START) |                \
     (1ul << PZ_TYPE_CLEAR_FAULT) | (1ul << PZ_TYPE_HEARTBEAT) | (1ul << PZ_TYPE_GET_STATUS) |     \
     (1ul << PZ_TYPE_GET_INFO) | (1ul << PZ_TYPE_TRUNCATE) | (1ul << PZ_TYPE_PAIR_FREQUENCY))

/* The layout of `type` (a wire type or PZ_TYPE_PAIR_SEGMENT) and its field count, or NULL for an
 * unknown type. A switch rather than a table of pointers keeps every constant in read-only memory,
 * relocations or not. */
static const pz_field *layout_of(uint8_t type, size_t *count)
{
#define PZ_LAYOUT(code, fields)                                                                    \
    case code:                                                                                     \
        *count = sizeof(fields) / sizeof((fields)[0]);                                             \
        return fields
    switch (type) {
        PZ_LAYOUT(PZ_TYPE_ESTOP, ESTOP_FIELDS);
        PZ_LAYOUT(PZ_TYPE_FAULT, FAULT_FIELDS);
        PZ_LAYOUT(PZ_TYPE_STOP, STOP_FIELDS);
        PZ_LAYOUT(PZ_TYPE_HOLD, HOLD_FIELDS);
        PZ_LAYOUT(PZ_TYPE_NACK, NACK_FIELDS);
        PZ_LAYOUT(PZ_TYPE_ACK, ACK_FIELDS);
        PZ_LAYOUT(PZ_TYPE_SEGMENT, SEGMENT_FIELDS);
        PZ_LAYOUT(PZ_TYPE_RESUME, RESUME_FIELDS);
        PZ_LAYOUT(PZ_TYPE_START, START_FIELDS);
        PZ_LAYOUT(PZ_TYPE_CLEAR_FAULT, CLEAR_FAULT_FIELDS);
        PZ_LAYOUT(PZ_TYPE_HEARTBEAT, HEARTBEAT_FIELDS);
        PZ_LAYOUT(PZ_TYPE_STATUS, STATUS_FIELDS);
        PZ_LAYOUT(PZ_TYPE_POSITION, POSITION_FIELDS);
        PZ_LAYOUT(PZ_TYPE_GET_STATUS, GET_STATUS_FIELDS);
        PZ_LAYOUT(PZ_TYPE_GET_INFO, GET_INFO_FIELDS);
        PZ_LAYOUT(PZ_TYPE_INFO, INFO_FIELDS);
        PZ_LAYOUT(PZ_TYPE_LIMITS, LIMITS_FIELDS);
        PZ_LAYOUT(PZ_TYPE_TRUNCATE, TRUNCATE_FIELDS);
        PZ_LAYOUT(PZ_TYPE_PAIR_FREQUENCY, PAIR_FREQUENCY_FIELDS);
        PZ_LAYOUT(PZ_TYPE_PAIR_SEGMENT, PAIR_SEGMENT_FIELDS);
    default:
        *count = 0;
        return NULL;
    }
#undef PZ_LAYOUT
}

/* The payload length of a layout: up to the byte holding its highest field bit, as
 * Message.size() computes it, so reserved bytes at the end are never counted. */
static size_t layout_dlc(const pz_field *fields, size_t count)
{
    size_t i, dlc = 0;
    for (i = 0; i < count; i++) {
        size_t end = ((size_t)fields[i].start + fields[i].bits + 7u) / 8u;
        if (end > dlc)
            dlc = end;
    }
    return dlc;
}

int pz_message_dlc(uint8_t type)
{
    size_t count;
    const pz_field *fields = layout_of(type, &count);
    return fields == NULL ? PZ_ERR_UNKNOWN_TYPE : (int)layout_dlc(fields, count);
}

int pz_is_host_to_board(uint8_t type)
{
    if (type >= PZ_TYPE_COUNT && type != PZ_TYPE_PAIR_SEGMENT)
        return PZ_ERR_UNKNOWN_TYPE;
    return (int)((PZ_HOST_TO_BOARD_TYPES >> PZ_WIRE_TYPE(type)) & 1u);
}

/* The message code of a received frame of wire type `type`: SEGMENT's sector field (bits 13-16)
 * tells its variants apart, 0 being a PAIR_SEGMENT. Missing bytes read as 0, as in Python; a
 * payload that short fails the length check of either variant alike. */
static uint8_t message_code(uint8_t type, const uint8_t *data, size_t len)
{
    unsigned marker;
    if (type != PZ_TYPE_SEGMENT)
        return type;
    marker = (len > 1u ? (unsigned)data[1] >> 5 : 0u) | (len > 2u ? ((unsigned)data[2] & 1u) << 3 : 0u);
    return marker == 0u ? PZ_TYPE_PAIR_SEGMENT : PZ_TYPE_SEGMENT;
}

/* --- members and payloads -------------------------------------------------------------------------- */

/* The member a field lives in, widened to int64 so that any uint32 value, even one far
 * outside the field, still compares as too large rather than wrapping negative. */
static int64_t load_member(const pz_message *msg, const pz_field *f)
{
    const unsigned char *p = (const unsigned char *)msg + f->offset;
    if (f->size == 1) {
        uint8_t v;
        memcpy(&v, p, sizeof v);
        return v;
    }
    if (f->size == 2) {
        uint16_t v;
        memcpy(&v, p, sizeof v);
        return v;
    }
    if (f->min < 0) {
        int32_t v;
        memcpy(&v, p, sizeof v);
        return v;
    }
    {
        uint32_t v;
        memcpy(&v, p, sizeof v);
        return v;
    }
}

/* Store a raw value already checked against the field's range, so it fits the member. */
static void store_member(pz_message *msg, const pz_field *f, int64_t raw)
{
    unsigned char *p = (unsigned char *)msg + f->offset;
    if (f->size == 1) {
        uint8_t v = (uint8_t)raw;
        memcpy(p, &v, sizeof v);
    } else if (f->size == 2) {
        uint16_t v = (uint16_t)raw;
        memcpy(p, &v, sizeof v);
    } else if (f->min < 0) {
        int32_t v = (int32_t)raw;
        memcpy(p, &v, sizeof v);
    } else {
        uint32_t v = (uint32_t)raw;
        memcpy(p, &v, sizeof v);
    }
}

/* Check every field of msg and pack it; data[0..7] is fully written (zeros past the DLC and
 * in reserved bits, which a receiver of this version ignores and a later one may use). */
static int encode_payload(const pz_message *msg, uint8_t data[PZ_CAN_MAX_DLC], uint8_t *dlc)
{
    size_t count, i;
    const pz_field *fields = layout_of(msg->type, &count);
    uint64_t word = 0;
    if (fields == NULL)
        return PZ_ERR_UNKNOWN_TYPE;
    for (i = 0; i < count; i++) {
        const pz_field *f = &fields[i];
        int64_t raw = load_member(msg, f);
        uint64_t mask = (UINT64_C(1) << f->bits) - 1u;
        if (raw < f->min || raw > f->max)
            return PZ_ERR_BAD_FIELD;
        /* a negative raw converts modulo 2^64: its low bits are the two's complement */
        word |= ((uint64_t)raw & mask) << f->start;
    }
    for (i = 0; i < PZ_CAN_MAX_DLC; i++)
        data[i] = (uint8_t)(word >> (8u * i));
    *dlc = (uint8_t)layout_dlc(fields, count);
    return PZ_OK;
}

/* Unpack and check the payload of a known message code; *out is written only if all of it is
 * valid, so a rejected frame never leaves a half-decoded message behind. */
static int decode_payload(uint8_t type, const uint8_t *data, size_t len, pz_message *out)
{
    size_t count, i;
    const pz_field *fields = layout_of(type, &count);
    uint64_t word = 0;
    pz_message msg;
    if (fields == NULL)
        return PZ_ERR_UNKNOWN_TYPE;
    if (len != layout_dlc(fields, count))
        return PZ_ERR_BAD_LENGTH;
    for (i = 0; i < len; i++)
        word |= (uint64_t)data[i] << (8u * i);
    memset(&msg, 0, sizeof msg);
    msg.type = type;
    for (i = 0; i < count; i++) {
        const pz_field *f = &fields[i];
        uint64_t bits = (word >> f->start) & ((UINT64_C(1) << f->bits) - 1u);
        int64_t raw = (int64_t)bits;
        if (f->min < 0 && (bits >> (f->bits - 1u)) != 0)
            raw -= (int64_t)(UINT64_C(1) << f->bits);
        if (f->flags)
            raw &= f->max; /* reserved flag bits: ignored on receipt */
        if (raw < f->min || raw > f->max)
            return PZ_ERR_BAD_FIELD;
        store_member(&msg, f, raw);
    }
    *out = msg;
    return PZ_OK;
}

/* Node 31 addresses every board, so only the host may send to it; a board always has an
 * identity of its own (0-30). */
static int check_node(uint8_t type, uint8_t node)
{
    if (node > PZ_BROADCAST_NODE)
        return PZ_ERR_BAD_NODE;
    if (node == PZ_BROADCAST_NODE && pz_is_host_to_board(type) != 1)
        return PZ_ERR_BAD_NODE;
    return PZ_OK;
}

/* --- CAN ----------------------------------------------------------------------------------------------- */

uint16_t pz_can_id(uint8_t type, uint8_t node)
{
    return (uint16_t)(((unsigned)PZ_WIRE_TYPE(type) << PZ_NODE_BITS) | node);
}

int pz_can_encode(const pz_message *msg, uint8_t node, uint16_t *id, uint8_t data[PZ_CAN_MAX_DLC],
                  uint8_t *dlc)
{
    uint8_t payload[PZ_CAN_MAX_DLC];
    uint8_t len;
    /* fields before node: Python cannot even build a message with a bad field */
    int rc = encode_payload(msg, payload, &len);
    if (rc != PZ_OK)
        return rc;
    rc = check_node(msg->type, node);
    if (rc != PZ_OK)
        return rc;
    *id = pz_can_id(msg->type, node);
    memcpy(data, payload, sizeof payload);
    *dlc = len;
    return PZ_OK;
}

int pz_can_decode(uint32_t id, const uint8_t *data, size_t dlc, uint8_t *node, pz_message *msg)
{
    uint8_t type, from;
    int rc;
    if (id > PZ_CAN_MAX_ID)
        return PZ_ERR_BAD_ID;
    type = (uint8_t)(id >> PZ_NODE_BITS);
    from = (uint8_t)(id & PZ_NODE_MASK);
    if (type >= PZ_TYPE_COUNT)
        return PZ_ERR_UNKNOWN_TYPE;
    type = message_code(type, data, dlc);
    rc = check_node(type, from);
    if (rc != PZ_OK)
        return rc;
    rc = decode_payload(type, data, dlc, msg);
    if (rc != PZ_OK)
        return rc;
    *node = from;
    return PZ_OK;
}

/* --- serial -------------------------------------------------------------------------------------------- */

uint16_t pz_crc16_update(uint16_t crc, const uint8_t *data, size_t len)
{
    size_t i;
    for (i = 0; i < len; i++) {
        /* byte-wise division by x^16 + x^12 + x^5 + 1: the feedback byte x is folded in at
         * the polynomial's taps, so no 512-byte table is needed */
        unsigned x = ((unsigned)(crc >> 8) ^ data[i]) & 0xFFu;
        x ^= x >> 4;
        crc = (uint16_t)(((unsigned)crc << 8) ^ (x << 12) ^ (x << 5) ^ x);
    }
    return crc;
}

uint16_t pz_crc16(const uint8_t *data, size_t len)
{
    return pz_crc16_update(0xFFFFu, data, len);
}

int pz_serial_encode(const pz_message *msg, uint8_t node, uint8_t *buf, size_t cap)
{
    uint8_t frame[PZ_SERIAL_MAX_FRAME];
    uint8_t payload[PZ_CAN_MAX_DLC];
    uint8_t dlc;
    uint16_t crc;
    size_t len, need, i, out = 0;
    int rc = encode_payload(msg, payload, &dlc);
    if (rc != PZ_OK)
        return rc;
    rc = check_node(msg->type, node);
    if (rc != PZ_OK)
        return rc;
    frame[0] = PZ_WIRE_TYPE(msg->type);
    frame[1] = node;
    memcpy(frame + 2, payload, dlc);
    len = 2u + dlc;
    crc = pz_crc16(frame, len);
    frame[len++] = (uint8_t)(crc >> 8); /* big-endian: the CRC reads as sent */
    frame[len++] = (uint8_t)crc;
    /* size it first, so a too-small buffer gets 0 and no partial frame to send by mistake */
    need = len + 2u;
    for (i = 0; i < len; i++)
        if (frame[i] == PZ_SLIP_END || frame[i] == PZ_SLIP_ESC)
            need++;
    if (need > cap)
        return 0;
    for (i = 0; i < len; i++) {
        if (frame[i] == PZ_SLIP_END) {
            buf[out++] = PZ_SLIP_ESC;
            buf[out++] = PZ_SLIP_ESC_END;
        } else if (frame[i] == PZ_SLIP_ESC) {
            buf[out++] = PZ_SLIP_ESC;
            buf[out++] = PZ_SLIP_ESC_ESC;
        } else {
            buf[out++] = frame[i];
        }
    }
    /* END END: with a one-byte delimiter, a bit flipped into END could split a frame into a
     * tail that passes as a frame of its own */
    buf[out++] = PZ_SLIP_END;
    buf[out++] = PZ_SLIP_END;
    return (int)out;
}

int pz_serial_decode_frame(const uint8_t *stuffed, size_t len, uint8_t *node, pz_message *msg)
{
    uint8_t frame[PZ_SERIAL_MAX_FRAME];
    size_t i, n = 0;
    uint8_t type, from;
    int rc;
    /* unstuff, counting past the buffer: an over-long frame is a framing error like a bad
     * escape, and both are reported before anything else, as Python does */
    for (i = 0; i < len; i++) {
        uint8_t byte = stuffed[i];
        if (byte == PZ_SLIP_ESC) {
            if (i + 1u == len)
                return PZ_ERR_FRAMING; /* ends inside an escape */
            byte = stuffed[++i];
            if (byte == PZ_SLIP_ESC_END)
                byte = PZ_SLIP_END;
            else if (byte == PZ_SLIP_ESC_ESC)
                byte = PZ_SLIP_ESC;
            else
                return PZ_ERR_FRAMING;
        }
        if (n < sizeof frame)
            frame[n] = byte;
        n++;
    }
    if (n < 4u || n > sizeof frame)
        return PZ_ERR_FRAMING;
    n -= 2u;
    if (pz_crc16(frame, n) != (uint16_t)(((unsigned)frame[n] << 8) | frame[n + 1u]))
        return PZ_ERR_CRC;
    type = frame[0];
    from = frame[1];
    if (type >= PZ_TYPE_COUNT) /* PZ_TYPE_PAIR_SEGMENT included: it is not a wire type */
        return PZ_ERR_UNKNOWN_TYPE;
    type = message_code(type, frame + 2, n - 2u);
    rc = check_node(type, from);
    if (rc != PZ_OK)
        return rc;
    rc = decode_payload(type, frame + 2, n - 2u, msg);
    if (rc != PZ_OK)
        return rc;
    *node = from;
    return PZ_OK;
}

void pz_stream_init(pz_stream *s)
{
    memset(s, 0, sizeof *s);
    s->last_error = PZ_OK;
}

/* END END ended a frame: deliver or drop it (a frame already dropped, or empty, is silent). */
static pz_feed_result finish_frame(pz_stream *s, uint8_t *node, pz_message *msg)
{
    size_t len = s->len;
    int rc;
    uint8_t bad = s->bad;
    s->len = 0;
    s->bad = 0;
    if (bad || len == 0 || (len == 1 && s->buf[0] == 0x00u))
        return PZ_FEED_NONE; /* an empty frame, or the 0x00 of 0x00 END END: a sender's resync */
    rc = pz_serial_decode_frame(s->buf, len, node, msg);
    if (rc == PZ_OK) {
        s->frames++;
        return PZ_FEED_MESSAGE;
    }
    s->last_error = rc;
    if (rc == PZ_ERR_CRC) {
        s->drops_crc++;
        return PZ_FEED_DROP_CRC;
    }
    if (rc == PZ_ERR_FRAMING) {
        s->drops_framing++;
        return PZ_FEED_DROP_FRAMING;
    }
    s->drops_decode++;
    return PZ_FEED_DROP_DECODE;
}

pz_feed_result pz_stream_feed(pz_stream *s, uint8_t byte, uint8_t *node, pz_message *msg)
{
    if (s->pending_end) {
        s->pending_end = 0;
        if (byte == PZ_SLIP_END)
            return finish_frame(s, node, msg);
        /* an END alone: no valid frame holds one, so this frame is dropped, and the rest of
         * it is skipped up to the next END END */
        if (!s->bad) {
            s->bad = 1;
            s->len = 0;
            s->last_error = PZ_ERR_FRAMING;
            s->drops_framing++;
            return PZ_FEED_DROP_FRAMING;
        }
        return PZ_FEED_NONE;
    }
    if (byte == PZ_SLIP_END) {
        s->pending_end = 1;
        return PZ_FEED_NONE;
    }
    if (s->bad)
        return PZ_FEED_NONE;
    if (s->len == PZ_SERIAL_MAX_STUFFED) {
        /* no frame is this long, even fully stuffed: a delimiter was lost */
        s->len = 0;
        s->bad = 1;
        s->last_error = PZ_ERR_FRAMING;
        s->drops_too_long++;
        return PZ_FEED_DROP_TOO_LONG;
    }
    s->buf[s->len++] = byte;
    return PZ_FEED_NONE;
}

uint32_t pz_stream_dropped(const pz_stream *s)
{
    return s->drops_crc + s->drops_framing + s->drops_decode + s->drops_too_long;
}

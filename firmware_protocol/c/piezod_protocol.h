/*
 * piezod_protocol.h - C99 reference codec for the board side of the piezod
 * host <-> driver-board frame protocol, version 1.2.
 *
 * The Python package firmware_protocol (messages.py, can_codec.py,
 * serial_framing.py) is the specification; this codec accepts and rejects
 * exactly the frames it does, and tests/firmware_protocol/test_c_codec.py
 * checks that against the golden vectors and the Python codec.
 *
 * Every struct member is the RAW wire integer, never a physical value, and its
 * name carries the unit of one step (amplitude_dv = 0.1 V, x_cum = 0.01 um), so
 * firmware can compute in integers and no float ever touches the link.
 *
 * Only <stdint.h>, <stddef.h> and <string.h>; no allocation, no global mutable
 * state: the codec is reentrant and every stream decoder carries its own state.
 */
#ifndef PIEZOD_PROTOCOL_H
#define PIEZOD_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* --- protocol constants ------------------------------------------------------------------------ */

#define PZ_PROTOCOL_MAJOR 1
#define PZ_PROTOCOL_MINOR 2

#define PZ_NODE_BITS 5
#define PZ_NODE_MASK 0x1Fu
#define PZ_BROADCAST_NODE 31 /* host-to-board messages only */
#define PZ_MAX_BOARD_NODE 30
#define PZ_TYPE_MASK 0x7E0u  /* the identifier bits that name the message */
#define PZ_CAN_MAX_ID 0x7FFu /* classic CAN: 11-bit identifiers */
#define PZ_CAN_MAX_DLC 8

#define PZ_SEQ_BITS 13
#define PZ_SEQ_MODULO 8192u    /* segment sequence numbers wrap here */
#define PZ_COUNTER_MODULO 256u /* command and frame counters wrap here */

/* serial framing (SLIP, RFC 1055) */
#define PZ_SLIP_END 0xC0u
#define PZ_SLIP_ESC 0xDBu
#define PZ_SLIP_ESC_END 0xDCu
#define PZ_SLIP_ESC_ESC 0xDDu
#define PZ_SERIAL_MAX_FRAME 12   /* type, node, 8 data bytes, 2 CRC bytes, before stuffing */
#define PZ_SERIAL_MAX_STUFFED 24 /* worst case between two delimiters; more means a lost one */
#define PZ_SERIAL_MAX_ENCODED 26 /* a buffer this large holds any encoded frame, END END included */

/* --- message types: CAN identifier = type << 5 | node, so lower types win arbitration ------------ */

#define PZ_TYPE_ESTOP 0x00
#define PZ_TYPE_FAULT 0x01
#define PZ_TYPE_STOP 0x02
#define PZ_TYPE_HOLD 0x03
#define PZ_TYPE_NACK 0x04
#define PZ_TYPE_ACK 0x05
#define PZ_TYPE_SEGMENT 0x06
#define PZ_TYPE_RESUME 0x07
#define PZ_TYPE_START 0x08
#define PZ_TYPE_CLEAR_FAULT 0x09
#define PZ_TYPE_HEARTBEAT 0x0A
#define PZ_TYPE_STATUS 0x0B
#define PZ_TYPE_POSITION 0x0C
#define PZ_TYPE_GET_STATUS 0x0D
#define PZ_TYPE_GET_INFO 0x0E
#define PZ_TYPE_INFO 0x0F
#define PZ_TYPE_LIMITS 0x10
#define PZ_TYPE_TRUNCATE 0x11 /* since 1.1: a 1.0 board drops it as unknown */
#define PZ_TYPE_PAIR_FREQUENCY 0x12 /* since 1.2: a 1.0 or 1.1 board drops it as unknown */
#define PZ_TYPE_COUNT 19 /* types are 0 .. PZ_TYPE_COUNT - 1; anything else is unknown */

/* Since 1.2 SEGMENT has a variant: with its sector field (bits 13-16) 0 it is a PAIR_SEGMENT, which a
 * 1.0 or 1.1 board drops as a SEGMENT out of range. pz_message.type names the variant with a code that
 * is not a wire type: PZ_TYPE_PAIR_SEGMENT, sent and received as type PZ_WIRE_TYPE(code) = 0x06. The
 * decoders pick the variant from the payload; the encoders put the wire type in the frame. */
#define PZ_TYPE_PAIR_SEGMENT 0x46
#define PZ_WIRE_TYPE(code) ((uint8_t)((code) & 0x3Fu))

/* --- enumerations (messages.py: BoardState, FaultCode, Faults, NackReason) ---------------------- */

/* STATUS.state */
#define PZ_STATE_IDLE 0
#define PZ_STATE_RUNNING 1
#define PZ_STATE_HOLD 2
#define PZ_STATE_ESTOP 3
#define PZ_STATE_FAULT 4

/* FAULT.code: what just went wrong */
#define PZ_FAULT_WATCHDOG 1
#define PZ_FAULT_OVERCURRENT 2
#define PZ_FAULT_OPEN_SECTOR 3
#define PZ_FAULT_OVERTEMPERATURE 4
#define PZ_FAULT_SUPPLY 5
#define PZ_FAULT_INTERNAL 6

/* STATUS.faults and FAULT.active: flag bit (code - 1) for every active fault */
#define PZ_FAULTS_NONE 0x00u
#define PZ_FAULTS_WATCHDOG 0x01u
#define PZ_FAULTS_OVERCURRENT 0x02u
#define PZ_FAULTS_OPEN_SECTOR 0x04u
#define PZ_FAULTS_OVERTEMPERATURE 0x08u
#define PZ_FAULTS_SUPPLY 0x10u
#define PZ_FAULTS_INTERNAL 0x20u
#define PZ_FAULTS_OF(code) (1u << ((code) - 1))
#define PZ_DEFINED_FAULTS 0x3F /* bits 6-7 are reserved: write 0, ignore on receipt */

/* NACK.reason */
#define PZ_NACK_GAP 1
#define PZ_NACK_QUEUE_FULL 2
#define PZ_NACK_BAD_VALUE 3
#define PZ_NACK_STATE 4
#define PZ_NACK_VERSION 5

/* --- error codes: every function that can fail returns one of these (0 = success) ----------------- */

#define PZ_OK 0
#define PZ_ERR_UNKNOWN_TYPE (-1) /* no message has this type */
#define PZ_ERR_BAD_LENGTH (-2)   /* the data length differs from the type's fixed DLC */
#define PZ_ERR_BAD_FIELD (-3)    /* a field outside its range or enumeration */
#define PZ_ERR_BAD_NODE (-4)     /* node above 31, or 31 (broadcast) on a board-to-host message */
#define PZ_ERR_BAD_ID (-5)       /* a CAN identifier outside 11 bits */
#define PZ_ERR_FRAMING (-6)      /* serial: invalid escape, or frame too short or too long */
#define PZ_ERR_CRC (-7)          /* serial: CRC-16 mismatch */

/* --- messages: raw wire integers, one struct per message ----------------------------------------- */

/* host to board */

typedef struct {
    uint16_t seq;          /* 13 bits, wraps at 8192 */
    uint8_t sector;        /* 1 .. 15, 1-based electrode sector */
    uint16_t amplitude_dv; /* 0 .. 1023, 0.1 V steps */
    uint32_t frequency_hz; /* 0 .. 131071, 1 Hz steps */
    uint32_t duration_us;  /* 1 .. 1048575, 1 us steps */
} pz_segment;

/* since 1.2: two neighbouring sectors at once, at the pair frequency the board had when it received it */
typedef struct {
    uint16_t seq;               /* 13 bits, shared with single segments */
    uint8_t variant;            /* always 0: SEGMENT's sector field, which marks this variant */
    uint8_t sector;             /* 1 .. 15, the first sector j; the second is j + 1, or 1 after INFO.sectors */
    uint16_t amplitude_dv;      /* 0 .. 1023, sector j's amplitude, 0.1 V steps */
    uint16_t next_amplitude_dv; /* 0 .. 1023, the second sector's amplitude, 0.1 V steps */
    uint32_t duration_us;       /* 1 .. 1048575, 1 us steps */
} pz_pair_segment;

typedef struct { uint8_t counter; } pz_estop;
typedef struct { uint8_t command; } pz_stop;
typedef struct { uint8_t command; } pz_hold;
typedef struct { uint8_t command; } pz_resume;
typedef struct { uint8_t command; } pz_start;
typedef struct { uint8_t command; } pz_clear_fault;
typedef struct { uint8_t counter; } pz_heartbeat;
typedef struct { uint8_t counter; } pz_get_status;

typedef struct {
    uint8_t counter;
    uint8_t host_major; /* the host's protocol version */
    uint8_t host_minor;
} pz_get_info;

/* since 1.1: a state command (applied once per counter) that discards the queued segments from
 * from_seq on that have not begun; answered with STATUS and the ACK of the new sequence */
typedef struct {
    uint8_t command;
    uint16_t from_seq; /* 13 bits */
} pz_truncate;

/* since 1.2: a state command that sets the frequency of every PAIR_SEGMENT received from now on;
 * none is set after reset, and a PAIR_SEGMENT received without one is refused (NACK BAD_VALUE) */
typedef struct {
    uint8_t command;
    uint32_t frequency_hz; /* 1 .. 131071, 1 Hz steps */
} pz_pair_frequency;

/* board to host */

typedef struct {
    uint8_t code;     /* PZ_FAULT_* */
    uint8_t active;   /* PZ_FAULTS_* bits */
    uint16_t seq;     /* 13 bits: segment in progress (or last done) */
    uint16_t boot_id;
    uint8_t counter;
} pz_fault;

typedef struct {
    uint16_t ref;     /* 13 bits: segment seq, or command counter if command == 1 */
    uint8_t command;  /* 0 or 1 */
    uint8_t reason;   /* PZ_NACK_* */
    uint8_t boot_lo;  /* low byte of the boot id */
} pz_nack;

typedef struct {
    uint16_t seq;     /* 13 bits: every segment up to this one received in order */
    uint8_t credit;   /* free queue slots */
    uint8_t command;  /* counter of the last state command applied */
    uint8_t boot_lo;
} pz_ack;

typedef struct {
    uint8_t state;        /* PZ_STATE_* (4 bits on the wire) */
    uint8_t faults;       /* PZ_FAULTS_* bits */
    uint8_t queue_depth;
    uint16_t done_seq;    /* 13 bits; 8191 before the first segment */
    uint16_t boot_id;
    uint8_t counter;
} pz_status;

typedef struct {
    int32_t x_cum;        /* -134217728 .. 134217727 (28-bit two's complement), 0.01 um steps */
    int32_t y_cum;
    uint8_t counter;      /* counter of the STATUS this position belongs to */
} pz_position;

typedef struct {
    uint8_t protocol_major;
    uint8_t protocol_minor;
    uint8_t firmware_major;
    uint8_t firmware_minor;
    uint8_t firmware_patch;
    uint8_t sectors;      /* 1 .. 15 */
    uint16_t boot_id;
} pz_info;

typedef struct {
    uint16_t max_amplitude_dv; /* 0 .. 1023, 0.1 V steps */
    uint32_t min_frequency_hz; /* 0 .. 131071 */
    uint32_t max_frequency_hz; /* 0 .. 131071 */
    uint8_t queue_capacity;    /* 1 .. 255 */
    uint16_t watchdog_ms;      /* 1 .. 4095 */
} pz_limits;

/* The tagged union: `type` (PZ_TYPE_*, PZ_TYPE_PAIR_SEGMENT included) says which member of `u` is valid. */
typedef struct {
    uint8_t type;
    union {
        pz_estop estop;
        pz_fault fault;
        pz_stop stop;
        pz_hold hold;
        pz_nack nack;
        pz_ack ack;
        pz_segment segment;
        pz_resume resume;
        pz_start start;
        pz_clear_fault clear_fault;
        pz_heartbeat heartbeat;
        pz_status status;
        pz_position position;
        pz_get_status get_status;
        pz_get_info get_info;
        pz_info info;
        pz_limits limits;
        pz_truncate truncate;
        pz_pair_segment pair_segment;
        pz_pair_frequency pair_frequency;
    } u;
} pz_message;

/* --- message metadata ---------------------------------------------------------------------------- */

/* The fixed data length (CAN DLC) of `type` (a wire type or PZ_TYPE_PAIR_SEGMENT), or PZ_ERR_UNKNOWN_TYPE. */
int pz_message_dlc(uint8_t type);

/* 1 if `type` (a wire type or PZ_TYPE_PAIR_SEGMENT) is sent by the host (and so may be broadcast to
 * node 31), 0 if by a board, PZ_ERR_UNKNOWN_TYPE if no such type. */
int pz_is_host_to_board(uint8_t type);

/* --- CAN ------------------------------------------------------------------------------------------ */

/* The 11-bit identifier PZ_WIRE_TYPE(type) << 5 | node; no checks, the encoder does those. */
uint16_t pz_can_id(uint8_t type, uint8_t node);

/* Encode `msg` for `node` into *id, data[0 .. *dlc - 1] (unused bytes of data[8] are zeroed).
 * Returns PZ_OK, or PZ_ERR_UNKNOWN_TYPE / PZ_ERR_BAD_FIELD / PZ_ERR_BAD_NODE, leaving the
 * outputs untouched, so nothing invalid is ever put on the bus. */
int pz_can_encode(const pz_message *msg, uint8_t node, uint16_t *id, uint8_t data[PZ_CAN_MAX_DLC],
                  uint8_t *dlc);

/* Decode a received frame: identifier `id`, `dlc` data bytes at `data`.
 * Returns PZ_OK with *node and *msg filled, or (checked in this order) PZ_ERR_BAD_ID,
 * PZ_ERR_UNKNOWN_TYPE, PZ_ERR_BAD_NODE, PZ_ERR_BAD_LENGTH, PZ_ERR_BAD_FIELD.
 * Reserved bits are ignored: a later minor version may use them. */
int pz_can_decode(uint32_t id, const uint8_t *data, size_t dlc, uint8_t *node, pz_message *msg);

/* --- serial --------------------------------------------------------------------------------------- */

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) of data[0 .. len-1]. */
uint16_t pz_crc16(const uint8_t *data, size_t len);

/* Continue a CRC-16/CCITT-FALSE over more bytes: pz_crc16(a+b) == pz_crc16_update(pz_crc16(a), b). */
uint16_t pz_crc16_update(uint16_t crc, const uint8_t *data, size_t len);

/* Encode `msg` for `node` as one stuffed serial frame, its END END included, into buf[0 .. cap-1].
 * Returns the length written (at most PZ_SERIAL_MAX_ENCODED), 0 if it does not fit in `cap`
 * (nothing useful is written then), or a negative PZ_ERR_* if the message or node is invalid. */
int pz_serial_encode(const pz_message *msg, uint8_t node, uint8_t *buf, size_t cap);

/* Decode one stuffed frame without its delimiter: stuffed[0 .. len-1].
 * Returns PZ_OK with *node and *msg filled, PZ_ERR_FRAMING, PZ_ERR_CRC, or a decode error
 * (PZ_ERR_UNKNOWN_TYPE, PZ_ERR_BAD_NODE, PZ_ERR_BAD_LENGTH, PZ_ERR_BAD_FIELD). */
int pz_serial_decode_frame(const uint8_t *stuffed, size_t len, uint8_t *node, pz_message *msg);

/* What pz_stream_feed saw with the byte it was given. */
typedef enum {
    PZ_FEED_NONE = 0,         /* nothing complete yet */
    PZ_FEED_MESSAGE = 1,      /* a valid frame ended: *node and *msg are filled */
    PZ_FEED_DROP_CRC = 2,     /* a frame ended and was dropped: CRC mismatch */
    PZ_FEED_DROP_FRAMING = 3, /* ... invalid escape, too short or too long once unstuffed */
    PZ_FEED_DROP_DECODE = 4,  /* ... unknown type, bad node, wrong length or field value */
    PZ_FEED_DROP_TOO_LONG = 5 /* more than PZ_SERIAL_MAX_STUFFED bytes without END END */
} pz_feed_result;

/* A serial stream decoder: all of its state, including the frame buffer. Treat the
 * buffer fields as private; the counters and last_error are for diagnostics. */
typedef struct {
    uint8_t buf[PZ_SERIAL_MAX_STUFFED]; /* the stuffed bytes since the last END END */
    uint8_t len;
    uint8_t pending_end;    /* an END arrived: the delimiter if the next byte is END too */
    uint8_t bad;            /* this frame is already dropped: skip up to the next END END */
    int last_error;         /* the PZ_ERR_* of the last drop (PZ_OK until one happens) */
    uint32_t frames;        /* valid messages delivered */
    uint32_t drops_crc;
    uint32_t drops_framing;
    uint32_t drops_decode;
    uint32_t drops_too_long;
} pz_stream;

/* Reset `s` to the state of a decoder that has seen nothing (counters zeroed). */
void pz_stream_init(pz_stream *s);

/* Feed one received byte. Never fails: a bad frame is dropped and counted once, as soon as it
 * is known to be bad (an END alone in it, too long, or at its END END: CRC, escape, length,
 * fields), and the decoder resynchronises at the next END END. *node and *msg are written
 * only on PZ_FEED_MESSAGE. */
pz_feed_result pz_stream_feed(pz_stream *s, uint8_t byte, uint8_t *node, pz_message *msg);

/* Every drop so far, whatever the reason. */
uint32_t pz_stream_dropped(const pz_stream *s);

#ifdef __cplusplus
}
#endif

#endif /* PIEZOD_PROTOCOL_H */

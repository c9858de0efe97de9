/*
 * fp_check.c - line-oriented test driver for piezod_protocol.c, used by
 * tests/firmware_protocol/test_c_codec.py. Not part of the firmware.
 *
 * Reads one command per line on stdin and writes exactly one line per command on stdout.
 * Numbers are decimal, byte strings lowercase or uppercase hex without separators; field
 * values are always RAW wire integers (amplitude_v=400 is 40.0 V), named as in messages.py,
 * in layout order; enum and flag fields are their integers, signed fields signed decimals.
 *
 *   can <id> [<hex>]
 *       Decode a CAN frame (identifier, data bytes; no hex or "-" means no data bytes).
 *       -> OK <TYPE_NAME> node=<n> <field>=<raw> ...
 *       -> ERR <code>                        (a PZ_ERR_* value, e.g. ERR -3)
 *
 *   serial <hex>
 *       Feed the bytes one at a time to a fresh stream decoder.
 *       -> every message and every drop in the order they happened, joined by " | ":
 *          OK <TYPE_NAME> node=<n> <field>=<raw> ... | DROP <reason> | ...
 *          where <reason> is crc, framing, decode or too_long
 *       -> NONE                              (nothing completed and nothing dropped)
 *
 *   encode <TYPE_NAME> <node> <field>=<raw> ...
 *       Encode on CAN and serial (every field must be given, in any order).
 *       -> <can_id> <can_hex> <serial_hex>   (can_id decimal, serial_hex ends with c0)
 *       -> ERR <code>                        (a value that does not even fit its struct member
 *                                             is out of range too: ERR -3; a node above 255: ERR -4)
 *
 *   anything else, or a malformed command
 *       -> BAD <what is wrong>
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "piezod_protocol.h"

#define MAX_FIELDS 7
/* every wire type, then the variant PZ_TYPE_PAIR_SEGMENT */
#define SLOTS (PZ_TYPE_COUNT + 1)

static int slot_of(uint8_t code)
{
    return code == PZ_TYPE_PAIR_SEGMENT ? PZ_TYPE_COUNT : code;
}

static uint8_t code_of(int slot)
{
    return slot == PZ_TYPE_COUNT ? PZ_TYPE_PAIR_SEGMENT : (uint8_t)slot;
}

/* the names of messages.py (Message.NAME), by slot */
static const char *const TYPE_NAMES[SLOTS] = {
    "ESTOP", "FAULT", "STOP", "HOLD", "NACK", "ACK", "SEGMENT", "RESUME", "START",
    "CLEAR_FAULT", "HEARTBEAT", "STATUS", "POSITION", "GET_STATUS", "GET_INFO", "INFO", "LIMITS",
    "TRUNCATE", "PAIR_FREQUENCY", "PAIR_SEGMENT",
};

/* field names of messages.py, in layout order, by slot */
static const char *const FIELD_NAMES[SLOTS][MAX_FIELDS] = {
    {"counter"},
    {"code", "active", "seq", "boot_id", "counter"},
    {"command"},
    {"command"},
    {"ref", "command", "reason", "boot_lo"},
    {"seq", "credit", "command", "boot_lo"},
    {"seq", "sector", "amplitude_v", "frequency_hz", "duration_us"},
    {"command"},
    {"command"},
    {"command"},
    {"counter"},
    {"state", "faults", "queue_depth", "done_seq", "boot_id", "counter"},
    {"x_um", "y_um", "counter"},
    {"counter"},
    {"counter", "host_major", "host_minor"},
    {"protocol_major", "protocol_minor", "firmware_major", "firmware_minor", "firmware_patch", "sectors",
     "boot_id"},
    {"max_amplitude_v", "min_frequency_hz", "max_frequency_hz", "queue_capacity", "watchdog_ms"},
    {"command", "from_seq"},
    {"command", "frequency_hz"},
    {"seq", "variant", "sector", "amplitude_v", "next_amplitude_v", "duration_us"},
};

static int field_count(uint8_t code)
{
    int n = 0;
    while (n < MAX_FIELDS && FIELD_NAMES[slot_of(code)][n] != NULL)
        n++;
    return n;
}

/* The struct members in layout order, through the typed API, as firmware would read them. */
static void get_raw(const pz_message *m, long long v[MAX_FIELDS])
{
    switch (m->type) {
    case PZ_TYPE_ESTOP: v[0] = m->u.estop.counter; break;
    case PZ_TYPE_FAULT:
        v[0] = m->u.fault.code; v[1] = m->u.fault.active; v[2] = m->u.fault.seq;
        v[3] = m->u.fault.boot_id; v[4] = m->u.fault.counter;
        break;
    case PZ_TYPE_STOP: v[0] = m->u.stop.command; break;
    case PZ_TYPE_HOLD: v[0] = m->u.hold.command; break;
    case PZ_TYPE_NACK:
        v[0] = m->u.nack.ref; v[1] = m->u.nack.command; v[2] = m->u.nack.reason; v[3] = m->u.nack.boot_lo;
        break;
    case PZ_TYPE_ACK:
        v[0] = m->u.ack.seq; v[1] = m->u.ack.credit; v[2] = m->u.ack.command; v[3] = m->u.ack.boot_lo;
        break;
    case PZ_TYPE_SEGMENT:
        v[0] = m->u.segment.seq; v[1] = m->u.segment.sector; v[2] = m->u.segment.amplitude_dv;
        v[3] = m->u.segment.frequency_hz; v[4] = m->u.segment.duration_us;
        break;
    case PZ_TYPE_RESUME: v[0] = m->u.resume.command; break;
    case PZ_TYPE_START: v[0] = m->u.start.command; break;
    case PZ_TYPE_CLEAR_FAULT: v[0] = m->u.clear_fault.command; break;
    case PZ_TYPE_HEARTBEAT: v[0] = m->u.heartbeat.counter; break;
    case PZ_TYPE_STATUS:
        v[0] = m->u.status.state; v[1] = m->u.status.faults; v[2] = m->u.status.queue_depth;
        v[3] = m->u.status.done_seq; v[4] = m->u.status.boot_id; v[5] = m->u.status.counter;
        break;
    case PZ_TYPE_POSITION:
        v[0] = m->u.position.x_cum; v[1] = m->u.position.y_cum; v[2] = m->u.position.counter;
        break;
    case PZ_TYPE_GET_STATUS: v[0] = m->u.get_status.counter; break;
    case PZ_TYPE_GET_INFO:
        v[0] = m->u.get_info.counter; v[1] = m->u.get_info.host_major; v[2] = m->u.get_info.host_minor;
        break;
    case PZ_TYPE_INFO:
        v[0] = m->u.info.protocol_major; v[1] = m->u.info.protocol_minor; v[2] = m->u.info.firmware_major;
        v[3] = m->u.info.firmware_minor; v[4] = m->u.info.firmware_patch; v[5] = m->u.info.sectors;
        v[6] = m->u.info.boot_id;
        break;
    case PZ_TYPE_LIMITS:
        v[0] = m->u.limits.max_amplitude_dv; v[1] = m->u.limits.min_frequency_hz;
        v[2] = m->u.limits.max_frequency_hz; v[3] = m->u.limits.queue_capacity; v[4] = m->u.limits.watchdog_ms;
        break;
    case PZ_TYPE_TRUNCATE: v[0] = m->u.truncate.command; v[1] = m->u.truncate.from_seq; break;
    case PZ_TYPE_PAIR_FREQUENCY: v[0] = m->u.pair_frequency.command; v[1] = m->u.pair_frequency.frequency_hz; break;
    case PZ_TYPE_PAIR_SEGMENT:
        v[0] = m->u.pair_segment.seq; v[1] = m->u.pair_segment.variant; v[2] = m->u.pair_segment.sector;
        v[3] = m->u.pair_segment.amplitude_dv; v[4] = m->u.pair_segment.next_amplitude_dv;
        v[5] = m->u.pair_segment.duration_us;
        break;
    default: break;
    }
}

/* The inverse of get_raw; C conversion truncates, which the caller detects by reading back. */
static void set_raw(pz_message *m, const long long v[MAX_FIELDS])
{
    switch (m->type) {
    case PZ_TYPE_ESTOP: m->u.estop.counter = (uint8_t)v[0]; break;
    case PZ_TYPE_FAULT:
        m->u.fault.code = (uint8_t)v[0]; m->u.fault.active = (uint8_t)v[1]; m->u.fault.seq = (uint16_t)v[2];
        m->u.fault.boot_id = (uint16_t)v[3]; m->u.fault.counter = (uint8_t)v[4];
        break;
    case PZ_TYPE_STOP: m->u.stop.command = (uint8_t)v[0]; break;
    case PZ_TYPE_HOLD: m->u.hold.command = (uint8_t)v[0]; break;
    case PZ_TYPE_NACK:
        m->u.nack.ref = (uint16_t)v[0]; m->u.nack.command = (uint8_t)v[1]; m->u.nack.reason = (uint8_t)v[2];
        m->u.nack.boot_lo = (uint8_t)v[3];
        break;
    case PZ_TYPE_ACK:
        m->u.ack.seq = (uint16_t)v[0]; m->u.ack.credit = (uint8_t)v[1]; m->u.ack.command = (uint8_t)v[2];
        m->u.ack.boot_lo = (uint8_t)v[3];
        break;
    case PZ_TYPE_SEGMENT:
        m->u.segment.seq = (uint16_t)v[0]; m->u.segment.sector = (uint8_t)v[1];
        m->u.segment.amplitude_dv = (uint16_t)v[2]; m->u.segment.frequency_hz = (uint32_t)v[3];
        m->u.segment.duration_us = (uint32_t)v[4];
        break;
    case PZ_TYPE_RESUME: m->u.resume.command = (uint8_t)v[0]; break;
    case PZ_TYPE_START: m->u.start.command = (uint8_t)v[0]; break;
    case PZ_TYPE_CLEAR_FAULT: m->u.clear_fault.command = (uint8_t)v[0]; break;
    case PZ_TYPE_HEARTBEAT: m->u.heartbeat.counter = (uint8_t)v[0]; break;
    case PZ_TYPE_STATUS:
        m->u.status.state = (uint8_t)v[0]; m->u.status.faults = (uint8_t)v[1];
        m->u.status.queue_depth = (uint8_t)v[2]; m->u.status.done_seq = (uint16_t)v[3];
        m->u.status.boot_id = (uint16_t)v[4]; m->u.status.counter = (uint8_t)v[5];
        break;
    case PZ_TYPE_POSITION:
        /* a value above INT32_MAX converts implementation-defined; read-back catches it */
        m->u.position.x_cum = (int32_t)v[0]; m->u.position.y_cum = (int32_t)v[1];
        m->u.position.counter = (uint8_t)v[2];
        break;
    case PZ_TYPE_GET_STATUS: m->u.get_status.counter = (uint8_t)v[0]; break;
    case PZ_TYPE_GET_INFO:
        m->u.get_info.counter = (uint8_t)v[0]; m->u.get_info.host_major = (uint8_t)v[1];
        m->u.get_info.host_minor = (uint8_t)v[2];
        break;
    case PZ_TYPE_INFO:
        m->u.info.protocol_major = (uint8_t)v[0]; m->u.info.protocol_minor = (uint8_t)v[1];
        m->u.info.firmware_major = (uint8_t)v[2]; m->u.info.firmware_minor = (uint8_t)v[3];
        m->u.info.firmware_patch = (uint8_t)v[4]; m->u.info.sectors = (uint8_t)v[5];
        m->u.info.boot_id = (uint16_t)v[6];
        break;
    case PZ_TYPE_LIMITS:
        m->u.limits.max_amplitude_dv = (uint16_t)v[0]; m->u.limits.min_frequency_hz = (uint32_t)v[1];
        m->u.limits.max_frequency_hz = (uint32_t)v[2]; m->u.limits.queue_capacity = (uint8_t)v[3];
        m->u.limits.watchdog_ms = (uint16_t)v[4];
        break;
    case PZ_TYPE_TRUNCATE: m->u.truncate.command = (uint8_t)v[0]; m->u.truncate.from_seq = (uint16_t)v[1]; break;
    case PZ_TYPE_PAIR_FREQUENCY:
        m->u.pair_frequency.command = (uint8_t)v[0]; m->u.pair_frequency.frequency_hz = (uint32_t)v[1];
        break;
    case PZ_TYPE_PAIR_SEGMENT:
        m->u.pair_segment.seq = (uint16_t)v[0]; m->u.pair_segment.variant = (uint8_t)v[1];
        m->u.pair_segment.sector = (uint8_t)v[2]; m->u.pair_segment.amplitude_dv = (uint16_t)v[3];
        m->u.pair_segment.next_amplitude_dv = (uint16_t)v[4]; m->u.pair_segment.duration_us = (uint32_t)v[5];
        break;
    default: break;
    }
}

/* --- output: one growing line ------------------------------------------------------------------- */

typedef struct {
    char *text;
    size_t len, cap;
} line_buf;

static void put(line_buf *b, const char *s)
{
    size_t n = strlen(s);
    if (b->len + n + 1 > b->cap) {
        size_t cap = b->cap ? b->cap : 256;
        while (b->len + n + 1 > cap)
            cap *= 2;
        b->text = realloc(b->text, cap);
        if (b->text == NULL) {
            fputs("BAD out of memory\n", stdout);
            exit(1);
        }
        b->cap = cap;
    }
    memcpy(b->text + b->len, s, n + 1);
    b->len += n;
}

static void put_message(line_buf *b, uint8_t node, const pz_message *m)
{
    char tmp[64];
    long long v[MAX_FIELDS];
    int i, n = field_count(m->type);
    get_raw(m, v);
    sprintf(tmp, "OK %s node=%u", TYPE_NAMES[slot_of(m->type)], (unsigned)node);
    put(b, tmp);
    for (i = 0; i < n; i++) {
        sprintf(tmp, " %s=%lld", FIELD_NAMES[slot_of(m->type)][i], v[i]);
        put(b, tmp);
    }
}

static void put_hex(line_buf *b, const uint8_t *data, size_t len)
{
    char tmp[3];
    size_t i;
    for (i = 0; i < len; i++) {
        sprintf(tmp, "%02x", (unsigned)data[i]);
        put(b, tmp);
    }
}

/* --- input ---------------------------------------------------------------------------------------- */

/* A whole line of any length (without its newline), or NULL at end of input. */
static char *read_line(void)
{
    size_t len = 0, cap = 256;
    char *s = malloc(cap);
    int c;
    if (s == NULL)
        return NULL;
    while ((c = getchar()) != EOF && c != '\n') {
        if (len + 2 > cap) {
            cap *= 2;
            s = realloc(s, cap);
            if (s == NULL)
                return NULL;
        }
        s[len++] = (char)c;
    }
    if (c == EOF && len == 0) {
        free(s);
        return NULL;
    }
    if (len > 0 && s[len - 1] == '\r')
        len--;
    s[len] = '\0';
    return s;
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* Parse hex into a new buffer; *len bytes. NULL if malformed. "-" or NULL text is empty. */
static uint8_t *parse_hex(const char *text, size_t *len)
{
    size_t n = (text == NULL || strcmp(text, "-") == 0) ? 0 : strlen(text), i;
    uint8_t *out = malloc(n / 2 + 1);
    if (out == NULL || n % 2 != 0) {
        free(out);
        return NULL;
    }
    for (i = 0; i < n / 2; i++) {
        int hi = hex_digit(text[2 * i]), lo = hex_digit(text[2 * i + 1]);
        if (hi < 0 || lo < 0) {
            free(out);
            return NULL;
        }
        out[i] = (uint8_t)(hi << 4 | lo);
    }
    *len = n / 2;
    return out;
}

static int parse_ll(const char *text, long long *value)
{
    char *end;
    if (text == NULL || *text == '\0')
        return 0;
    *value = strtoll(text, &end, 10);
    return *end == '\0';
}

/* --- commands ------------------------------------------------------------------------------------- */

static void cmd_can(line_buf *b, char *id_text, char *hex)
{
    long long id;
    size_t len;
    uint8_t *data, node;
    pz_message m;
    int rc;
    char tmp[32];
    if (!parse_ll(id_text, &id) || id < 0 || id > 0xFFFFFFFFLL || (data = parse_hex(hex, &len)) == NULL) {
        put(b, "BAD usage: can <id> [<hex>]");
        return;
    }
    rc = pz_can_decode((uint32_t)id, data, len, &node, &m);
    free(data);
    if (rc != PZ_OK) {
        sprintf(tmp, "ERR %d", rc);
        put(b, tmp);
        return;
    }
    put_message(b, node, &m);
}

static void cmd_serial(line_buf *b, char *hex)
{
    static const char *const REASONS[] = {"", "", "crc", "framing", "decode", "too_long"};
    size_t len, i;
    uint8_t *data = parse_hex(hex, &len), node;
    pz_stream s;
    pz_message m;
    unsigned long events = 0, drops = 0;
    if (data == NULL || len == 0) {
        free(data);
        put(b, "BAD usage: serial <hex>");
        return;
    }
    pz_stream_init(&s);
    for (i = 0; i < len; i++) {
        pz_feed_result r = pz_stream_feed(&s, data[i], &node, &m);
        if (r == PZ_FEED_NONE)
            continue;
        if (events++)
            put(b, " | ");
        if (r == PZ_FEED_MESSAGE) {
            put_message(b, node, &m);
        } else {
            put(b, "DROP ");
            put(b, REASONS[r]);
            drops++;
        }
    }
    free(data);
    if (drops != pz_stream_dropped(&s) || events - drops != s.frames) {
        b->len = 0;
        put(b, "BAD counters disagree with the events");
    } else if (events == 0) {
        put(b, "NONE");
    }
}

static void cmd_encode(line_buf *b, char **tok, int ntok)
{
    long long v[MAX_FIELDS], back[MAX_FIELDS], node;
    int given[MAX_FIELDS] = {0};
    int slot, n, i, k, rc, slen, ok;
    uint8_t type;
    pz_message m;
    uint16_t id;
    uint8_t data[PZ_CAN_MAX_DLC], dlc, frame[PZ_SERIAL_MAX_ENCODED];
    char tmp[32];
    if (ntok < 3 || !parse_ll(tok[2], &node)) {
        put(b, "BAD usage: encode <TYPE_NAME> <node> <field>=<raw> ...");
        return;
    }
    for (slot = 0; slot < SLOTS && strcmp(tok[1], TYPE_NAMES[slot]) != 0; slot++)
        ;
    if (slot == SLOTS) {
        put(b, "BAD unknown message name");
        return;
    }
    type = code_of(slot);
    n = field_count(type);
    for (k = 3; k < ntok; k++) {
        char *eq = strchr(tok[k], '=');
        if (eq == NULL) {
            put(b, "BAD expected <field>=<raw>");
            return;
        }
        *eq = '\0';
        for (i = 0; i < n && strcmp(tok[k], FIELD_NAMES[slot][i]) != 0; i++)
            ;
        if (i == n || given[i] || !parse_ll(eq + 1, &v[i])) {
            put(b, "BAD unknown, repeated or non-integer field");
            return;
        }
        given[i] = 1;
    }
    for (i = 0; i < n; i++)
        if (!given[i]) {
            put(b, "BAD missing field");
            return;
        }
    if (node < 0 || node > 255) {
        sprintf(tmp, "ERR %d", PZ_ERR_BAD_NODE);
        put(b, tmp);
        return;
    }
    memset(&m, 0, sizeof m);
    m.type = type;
    /* every member is at most 32 bits: a value no member holds is out of every field's range */
    ok = 1;
    for (i = 0; i < n; i++)
        if (v[i] < -2147483647LL - 1 || v[i] > 4294967295LL)
            ok = 0;
    if (ok) {
        set_raw(&m, v);
        get_raw(&m, back);
        for (i = 0; i < n; i++)
            if (back[i] != v[i])
                ok = 0;
    }
    if (!ok) {
        sprintf(tmp, "ERR %d", PZ_ERR_BAD_FIELD);
        put(b, tmp);
        return;
    }
    rc = pz_can_encode(&m, (uint8_t)node, &id, data, &dlc);
    slen = pz_serial_encode(&m, (uint8_t)node, frame, sizeof frame);
    if (rc != PZ_OK) {
        if (slen != rc)
            put(b, "BAD CAN and serial encoders disagree");
        else {
            sprintf(tmp, "ERR %d", rc);
            put(b, tmp);
        }
        return;
    }
    if (slen <= 0) {
        put(b, "BAD serial encoder failed where the CAN encoder succeeded");
        return;
    }
    if (pz_serial_encode(&m, (uint8_t)node, frame, (size_t)slen - 1u) != 0) {
        put(b, "BAD serial encoder wrote into a buffer too small");
        return;
    }
    pz_serial_encode(&m, (uint8_t)node, frame, (size_t)slen);
    sprintf(tmp, "%u ", (unsigned)id);
    put(b, tmp);
    put_hex(b, data, dlc);
    put(b, " ");
    put_hex(b, frame, (size_t)slen);
}

int main(void)
{
    line_buf out = {NULL, 0, 0};
    char *line;
    while ((line = read_line()) != NULL) {
        char *tok[64];
        int ntok = 0;
        char *p = strtok(line, " \t");
        while (p != NULL && ntok < 64) {
            tok[ntok++] = p;
            p = strtok(NULL, " \t");
        }
        out.len = 0;
        put(&out, "");
        if (ntok >= 2 && ntok <= 3 && strcmp(tok[0], "can") == 0)
            cmd_can(&out, tok[1], ntok == 3 ? tok[2] : NULL);
        else if (ntok == 2 && strcmp(tok[0], "serial") == 0)
            cmd_serial(&out, tok[1]);
        else if (ntok >= 1 && strcmp(tok[0], "encode") == 0)
            cmd_encode(&out, tok, ntok);
        else
            put(&out, "BAD unknown command");
        fputs(out.text, stdout);
        fputc('\n', stdout);
        free(line);
    }
    free(out.text);
    return 0;
}

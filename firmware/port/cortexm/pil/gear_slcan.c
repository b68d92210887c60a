/* SLCAN over the board's UART behind the bxCAN driver interface; see gear_slcan.h. */
#include "gear_slcan.h"

#include "gear_pil_uart.h"

/* Each entry: the byte, and RING_GAP when a byte was lost just before it (an overrun or a full ring),
 * so the main loop knows which line was cut. */
#define RING_GAP 0x100u
static uint16_t ring[GEAR_SLCAN_RX_RING];
static volatile uint32_t ring_head; /* written by the ISR only */
static uint32_t ring_tail;          /* written by the main loop only */
static volatile uint32_t isr_overruns;
static volatile uint32_t isr_drops;
static volatile uint32_t isr_bytes;
static bool gap_pending; /* ISR only: the next byte stored follows a lost one */

static char line[GEAR_SLCAN_LINE_MAX];
static uint32_t line_len;
static bool line_too_long;
static bool line_cut;
static bool closed;
static bool overrun_flag; /* for the F command: a byte was lost since the last F */

static uint16_t filter_ids[GEAR_BXCAN_RX_IDS_MAX];
static uint8_t filter_count;
static gear_slcan_counters_t cnt;
static uint32_t tx_frames;
static uint32_t tx_busy;
static uint32_t rx_frames;

static const char hex_digits[] = "0123456789ABCDEF";

static int hex_value(char c)
{
    if ((c >= '0') && (c <= '9')) {
        return c - '0';
    }
    if ((c >= 'A') && (c <= 'F')) {
        return c - 'A' + 10;
    }
    if ((c >= 'a') && (c <= 'f')) {
        return c - 'a' + 10;
    }
    return -1;
}

bool gear_slcan_parse_frame(const char *s, uint32_t len, gear_bxcan_frame_t *out)
{
    if ((s == 0) || (out == 0) || (len < 5u) || (s[0] != 't')) {
        return false;
    }
    uint32_t id = 0u;
    for (uint32_t i = 1u; i < 4u; i++) {
        int v = hex_value(s[i]);
        if (v < 0) {
            return false;
        }
        id = (id << 4) | (uint32_t)v;
    }
    if ((s[4] < '0') || (s[4] > '8')) {
        return false;
    }
    uint8_t dlc = (uint8_t)(s[4] - '0');
    if (len != 5u + 2u * dlc) {
        return false;
    }
    uint8_t data[8] = {0};
    for (uint32_t i = 0u; i < dlc; i++) {
        int hi = hex_value(s[5u + 2u * i]);
        int lo = hex_value(s[6u + 2u * i]);
        if ((hi < 0) || (lo < 0)) {
            return false;
        }
        data[i] = (uint8_t)((hi << 4) | lo);
    }
    out->id = id; /* 3 hex digits: at most 0xFFF; the contract's IDs are 11 bits */
    out->dlc = dlc;
    for (uint32_t i = 0u; i < 8u; i++) {
        out->data[i] = data[i];
    }
    return id <= 0x7FFu;
}

uint32_t gear_slcan_format_frame(const gear_bxcan_frame_t *f, char *buf)
{
    if ((f == 0) || (buf == 0) || (f->id > 0x7FFu) || (f->dlc > 8u)) {
        return 0u;
    }
    uint32_t n = 0u;
    buf[n++] = 't';
    buf[n++] = hex_digits[(f->id >> 8) & 0xFu];
    buf[n++] = hex_digits[(f->id >> 4) & 0xFu];
    buf[n++] = hex_digits[f->id & 0xFu];
    buf[n++] = (char)('0' + f->dlc);
    for (uint32_t i = 0u; i < f->dlc; i++) {
        buf[n++] = hex_digits[f->data[i] >> 4];
        buf[n++] = hex_digits[f->data[i] & 0xFu];
    }
    buf[n++] = '\r';
    return n;
}

/* Writes n bytes; false when the UART did not take one within GEAR_SLCAN_TX_WAIT_LOOPS polls. */
static bool uart_write(const char *s, uint32_t n)
{
    for (uint32_t i = 0u; i < n; i++) {
        if (!gear_pil_uart_write((uint8_t)s[i], GEAR_SLCAN_TX_WAIT_LOOPS)) {
            return false;
        }
        cnt.tx_bytes++;
    }
    return true;
}

static void reply(const char *s, uint32_t n) { (void)uart_write(s, n); }

int gear_bxcan_init(const gear_bxcan_cfg_t *cfg)
{
    if ((cfg == 0) || (cfg->rx_id_count == 0u) || (cfg->rx_id_count > GEAR_BXCAN_RX_IDS_MAX)) {
        return -GEAR_BXCAN_EINVAL;
    }
    for (uint32_t i = 0u; i < cfg->rx_id_count; i++) {
        if (cfg->rx_ids[i] > 0x7FFu) {
            return -GEAR_BXCAN_EINVAL;
        }
        filter_ids[i] = cfg->rx_ids[i];
    }
    filter_count = cfg->rx_id_count;
    return gear_pil_uart_init(cfg->pclk_hz, GEAR_SLCAN_UART_BAUD) ? 0 : -GEAR_BXCAN_EINVAL;
}

void gear_bxcan_isr(void)
{
    if (gear_pil_uart_take_overrun()) {
        isr_overruns++;
        gap_pending = true;
    }
    /* The UART buffers a few bytes at most; the loop is bounded by the ring anyway. */
    uint8_t b;
    for (uint32_t i = 0u; (i < GEAR_SLCAN_RX_RING) && gear_pil_uart_read(&b); i++) {
        isr_bytes++;
        uint32_t head = ring_head;
        if (head - ring_tail >= GEAR_SLCAN_RX_RING) {
            isr_drops++;
            gap_pending = true;
            continue;
        }
        ring[head & (GEAR_SLCAN_RX_RING - 1u)] = (uint16_t)(b | (gap_pending ? RING_GAP : 0u));
        gap_pending = false;
        ring_head = head + 1u;
    }
}

static bool filter_pass(uint32_t id)
{
    for (uint32_t i = 0u; i < filter_count; i++) {
        if (filter_ids[i] == id) {
            return true;
        }
    }
    return false;
}

/* A command line (not 't'); true when it was well formed. */
static bool command(const char *s, uint32_t len)
{
    static const char ok[] = "\r";
    switch (s[0]) {
    case 'O':
    case 'L':
    case 'C':
        if (len != 1u) {
            return false;
        }
        closed = closed || (s[0] == 'C');
        reply(ok, 1u);
        return true;
    case 'S':
        if ((len != 2u) || (s[1] < '0') || (s[1] > '8')) {
            return false;
        }
        reply(ok, 1u);
        return true;
    case 's':
    case 'Z':
    case 'X':
    case 'M':
    case 'm':
        for (uint32_t i = 1u; i < len; i++) {
            if (hex_value(s[i]) < 0) {
                return false;
            }
        }
        if (len != ((s[0] == 's') ? 5u : (((s[0] == 'M') || (s[0] == 'm')) ? 9u : 2u))) {
            return false;
        }
        reply(ok, 1u);
        return true;
    case 'V':
    case 'v':
    case 'N':
        if (len != 1u) {
            return false;
        }
        reply((s[0] == 'V') ? "V1013\r" : ((s[0] == 'v') ? "vGEAR\r" : "NGEAR\r"), 6u);
        return true;
    case 'F': {
        if (len != 1u) {
            return false;
        }
        const char flags[4] = {'F', '0', overrun_flag ? '8' : '0', '\r'};
        overrun_flag = false;
        reply(flags, 4u);
        return true;
    }
    default:
        return false;
    }
}

/* One complete line (its CR seen); true with *out when it is a frame for the application. */
static bool line_done(gear_bxcan_frame_t *out)
{
    static const char bel[] = "\a";
    static const char ack[] = "z\r";
    cnt.lines++;
    bool cut = line_cut;
    bool too_long = line_too_long;
    uint32_t len = line_len;
    line_len = 0u;
    line_cut = false;
    line_too_long = false;
    if (cut) {
        cnt.lost_lines++; /* not parsed: what is left of it could look well formed */
        return false;
    }
    if (too_long) {
        cnt.malformed++;
        cnt.too_long++;
        reply(bel, 1u);
        return false;
    }
    if (len == 0u) {
        return false; /* an empty line (CR alone): ignored, as by the Lawicel adapters */
    }
    if (line[0] == 't') {
        gear_bxcan_frame_t f;
        if (!gear_slcan_parse_frame(line, len, &f)) {
            cnt.malformed++;
            reply(bel, 1u);
            return false;
        }
        cnt.frames++;
        reply(ack, 2u);
        if (!filter_pass(f.id)) {
            cnt.filtered++;
            return false;
        }
        *out = f;
        rx_frames++;
        return true;
    }
    if (command(line, len)) {
        cnt.commands++;
        return false;
    }
    cnt.malformed++;
    reply(bel, 1u);
    return false;
}

bool gear_bxcan_receive(gear_bxcan_frame_t *frame)
{
    if (frame == 0) {
        return false;
    }
    for (uint32_t n = 0u; n < GEAR_SLCAN_RX_RING; n++) {
        if (ring_tail == ring_head) {
            return false;
        }
        const uint16_t v = ring[ring_tail & (GEAR_SLCAN_RX_RING - 1u)];
        ring_tail++;
        const uint8_t b = (uint8_t)v;
        if ((v & RING_GAP) != 0u) { /* a byte just before this one was lost: this line is cut */
            line_cut = true;
            overrun_flag = true;
        }
        if (b == (uint8_t)'\r') {
            if (line_done(frame)) {
                return true;
            }
        } else if (b == (uint8_t)'\n') {
            /* ignored: some hosts end lines with CR LF */
        } else if (line_len < GEAR_SLCAN_LINE_MAX) {
            line[line_len++] = (char)b;
        } else {
            line_too_long = true;
        }
    }
    return false;
}

int gear_bxcan_send(const gear_bxcan_frame_t *frame)
{
    char buf[GEAR_SLCAN_LINE_MAX];
    uint32_t n = gear_slcan_format_frame(frame, buf);
    if (n == 0u) {
        return -GEAR_BXCAN_EINVAL;
    }
    if (!uart_write(buf, n)) {
        tx_busy++;
        return -GEAR_BXCAN_EBUSY;
    }
    tx_frames++;
    return 0;
}

bool gear_slcan_rx_pending(void) { return ring_tail != ring_head; }

bool gear_slcan_closed(void) { return closed; }

uint32_t gear_slcan_rx_bytes(void) { return isr_bytes; }

void gear_slcan_counters(gear_slcan_counters_t *out)
{
    *out = cnt;
    out->uart_overruns = isr_overruns;
    out->ring_drops = isr_drops;
    out->rx_bytes = isr_bytes;
}

void gear_bxcan_counters(gear_bxcan_counters_t *out)
{
    const gear_bxcan_counters_t c = {
        .rx_frames = rx_frames,
        .rx_dropped = cnt.malformed + cnt.lost_lines, /* lines lost before the application */
        .tx_frames = tx_frames,
        .tx_busy = tx_busy,
        .error_warning = 0u,
        .error_passive = 0u,
        .bus_off = 0u,
        .lec_events = 0u,
        .last_error_code = 0u,
    };
    *out = c;
}

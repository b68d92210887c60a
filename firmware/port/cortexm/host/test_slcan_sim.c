/* The PIL's SLCAN driver (pil/gear_slcan.c) on the host, on a simulated CMSDK APB UART
 * (GEAR_HOST_SIM, GEAR_BOARD_MPS2_AN386): line parsing and formatting, the software filter, the
 * Lawicel commands, malformed and overlong lines, and what QEMU's UART model cannot provoke: a
 * receive overrun (RXOR) and a full RX ring, each cutting the line being received (a lost line),
 * all counted, and the link working again after each. */
#include <stdint.h>
#include <string.h>

#include "gear_check.h"
#include "gear_pil_uart.h"
#include "gear_sim_regs.h"
#include "gear_slcan.h"

/* An access to DATA takes the received byte (RXFULL clears), as a read of the UART does. */
volatile uint32_t *gear_sim_reg(uintptr_t addr)
{
    if (addr == GEAR_PIL_UART_BASE + 0x000u) {
        (*gear_sim_regs_cell(GEAR_PIL_UART_BASE + 0x004u)) &= ~GEAR_PIL_UART_STATE_RXFULL;
    }
    return gear_sim_regs_access(addr);
}

/* The transmitter takes every byte at once (TXFULL stays clear). */
void gear_sim_poll(volatile uint32_t *reg)
{
    (void)reg;
}

static void rx_byte(uint8_t b, bool overrun)
{
    (*gear_sim_regs_cell(GEAR_PIL_UART_BASE + 0x000u)) = b;
    (*gear_sim_regs_cell(GEAR_PIL_UART_BASE + 0x004u)) |=
        GEAR_PIL_UART_STATE_RXFULL | (overrun ? GEAR_PIL_UART_STATE_RXOR : 0u);
    gear_bxcan_isr();
    (*gear_sim_regs_cell(GEAR_PIL_UART_BASE + 0x004u)) &= ~GEAR_PIL_UART_STATE_RXOR; /* write-1-to-clear */
}

static void rx_str(const char *s)
{
    for (; *s != '\0'; s++) {
        rx_byte((uint8_t)*s, false);
    }
}

/* Frames the driver delivers now (at most max). */
static unsigned drain(gear_bxcan_frame_t *out, unsigned max)
{
    unsigned n = 0u;
    gear_bxcan_frame_t f;
    while (gear_bxcan_receive(&f)) {
        if (n < max) {
            out[n] = f;
        }
        n++;
    }
    return n;
}

static void init(void)
{
    gear_sim_regs_reset();
    const gear_bxcan_cfg_t cfg = {.pclk_hz = 25000000u,
                                  .core_hz = 25000000u,
                                  .bitrate = 500000u,
                                  .sample_permille = 875u,
                                  .min_tolerance_ppm = 0u,
                                  .rx_ids = {0x020u, 0x030u, 0x7F0u, 0u},
                                  .rx_id_count = 3u,
                                  .loopback = false};
    CHECK_EQ_INT(gear_bxcan_init(&cfg), 0);
    (*gear_sim_regs_cell(GEAR_PIL_UART_BASE + 0x004u)) = 0u; /* the init's write-1-to-clear of RXOR, TXOR */
    CHECK_EQ_INT((*gear_sim_regs_cell(GEAR_PIL_UART_BASE + 0x010u)), 25000000u / GEAR_SLCAN_UART_BAUD);
}

static void test_format_and_parse(void)
{
    const gear_bxcan_frame_t f = {0x7F0u, 8u, {0x01u, 0x23u, 0x45u, 0x67u, 0x89u, 0xABu, 0xCDu, 0xEFu}};
    char buf[GEAR_SLCAN_LINE_MAX];
    const uint32_t n = gear_slcan_format_frame(&f, buf);
    CHECK_EQ_INT(n, 22);
    CHECK(memcmp(buf, "t7F080123456789ABCDEF\r", 22u) == 0);
    gear_bxcan_frame_t g;
    CHECK(gear_slcan_parse_frame(buf, n - 1u, &g));
    CHECK(g.id == f.id && g.dlc == f.dlc && memcmp(g.data, f.data, 8u) == 0);
    CHECK(gear_slcan_parse_frame("t0200", 5u, &g) && g.dlc == 0u);
    CHECK(gear_slcan_parse_frame("t03020aBc", 9u, &g) && g.data[0] == 0x0Au && g.data[1] == 0xBCu);
    CHECK(!gear_slcan_parse_frame("t8000", 5u, &g));            /* ID over 11 bits */
    CHECK(!gear_slcan_parse_frame("t0209", 5u, &g));            /* DLC 9 */
    CHECK(!gear_slcan_parse_frame("t02010", 6u, &g));           /* odd digits */
    CHECK(!gear_slcan_parse_frame("t0201x0", 7u, &g));          /* not hex */
    CHECK(!gear_slcan_parse_frame("T000002000", 10u, &g));      /* extended */
    const gear_bxcan_frame_t bad = {0x800u, 1u, {0}};
    CHECK_EQ_INT(gear_slcan_format_frame(&bad, buf), 0);
}

static void test_frames_filter_and_commands(void)
{
    gear_bxcan_frame_t got[4];
    rx_str("O\rS6\rV\rt0208112233445566778A\rt12380000000000000000\rt7F00\r");
    CHECK_EQ_INT(drain(got, 4u), 2u);
    CHECK(got[0].id == 0x020u && got[0].dlc == 8u && got[0].data[7] == 0x8Au);
    CHECK(got[1].id == 0x7F0u && got[1].dlc == 0u);
    gear_slcan_counters_t c;
    gear_slcan_counters(&c);
    CHECK_EQ_INT(c.frames, 3);
    CHECK_EQ_INT(c.filtered, 1);
    CHECK_EQ_INT(c.commands, 3);
    CHECK_EQ_INT(c.malformed, 0);
    /* answers: CR, CR, "V1013\r", then "z\r" for each of the three frames */
    CHECK_EQ_INT(c.tx_bytes, 1 + 1 + 6 + 3 * 2);
    CHECK(!gear_slcan_closed());
    gear_bxcan_frame_t tx = {0x010u, 8u, {1, 2, 3, 4, 5, 6, 7, 8}};
    CHECK_EQ_INT(gear_bxcan_send(&tx), 0);
    tx.dlc = 9u;
    CHECK_EQ_INT(gear_bxcan_send(&tx), -GEAR_BXCAN_EINVAL);
    rx_str("C\r");
    CHECK_EQ_INT(drain(got, 4u), 0u);
    CHECK(gear_slcan_closed());
}

static void test_malformed_and_overlong_lines(void)
{
    gear_bxcan_frame_t got[4];
    gear_slcan_counters_t before;
    gear_slcan_counters(&before);
    rx_str("t02G8\rt0208001122\rQ\rV1\rT0000002080000000000000000\r");
    rx_str("t0201111111111111111111111111111111111111111111\r");
    rx_str("\rt0301AA\r"); /* an empty line is ignored; then a good frame */
    CHECK_EQ_INT(drain(got, 4u), 1u);
    CHECK(got[0].id == 0x030u && got[0].data[0] == 0xAAu);
    gear_slcan_counters_t c;
    gear_slcan_counters(&c);
    CHECK_EQ_INT(c.malformed - before.malformed, 6);
    CHECK_EQ_INT(c.too_long - before.too_long, 1);
    gear_bxcan_counters_t b;
    gear_bxcan_counters(&b);
    CHECK_EQ_INT(b.rx_dropped, c.malformed + c.lost_lines);
}

static void test_overrun_and_full_ring_cut_the_line(void)
{
    gear_bxcan_frame_t got[4];
    gear_slcan_counters_t before;
    gear_slcan_counters(&before);
    /* a byte lost before the '1': the line is incomplete and must not be parsed */
    rx_str("t0208");
    rx_byte((uint8_t)'1', true);
    rx_str("122334455667788\r");
    CHECK_EQ_INT(drain(got, 4u), 0u);
    gear_slcan_counters_t c;
    gear_slcan_counters(&c);
    CHECK_EQ_INT(c.uart_overruns - before.uart_overruns, 1);
    CHECK_EQ_INT(c.lost_lines - before.lost_lines, 1);
    CHECK_EQ_INT(c.malformed, before.malformed);
    rx_str("t03000\r"); /* DLC 0 would be "t0300": this one is 1 digit long, malformed */
    rx_str("t0300\r");
    CHECK_EQ_INT(drain(got, 4u), 1u);
    /* the F command reports the overrun once */
    const uint32_t tx0 = c.tx_bytes;
    rx_str("F\r");
    (void)drain(got, 4u);
    gear_slcan_counters(&c);
    CHECK(c.tx_bytes > tx0);

    /* more bytes than the ring holds before the main loop reads: the newest are dropped */
    gear_slcan_counters(&before);
    for (unsigned i = 0; i < GEAR_SLCAN_RX_RING + 20u; i++) {
        rx_byte((uint8_t)'\r', false);
    }
    rx_str("t0201");
    (void)drain(got, 4u); /* frees the ring; the 20 dropped CRs cut the next line */
    rx_str("55\rt0201AA\r");
    CHECK_EQ_INT(drain(got, 4u), 1u);
    CHECK(got[0].data[0] == 0xAAu);
    gear_slcan_counters(&c);
    CHECK_EQ_INT(c.ring_drops - before.ring_drops, 25);
    CHECK_EQ_INT(c.lost_lines - before.lost_lines, 1);
}

int main(void)
{
    init();
    test_format_and_parse();
    test_frames_filter_and_commands();
    test_malformed_and_overlong_lines();
    test_overrun_and_full_ring_cut_the_line();
    return gear_check_report("test_slcan_sim");
}

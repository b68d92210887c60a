/* C unit tests of the CRC, the E2E counter and the frame codec (golden vectors hand-derived from the
 * DBC layout; the CRC bytes of the golden frames checked against the Python reference too). */
#include <string.h>

#include "gear_can.h"
#include "gear_check.h"

static void test_crc_check_values(void)
{
    /* The published check value of CRC-8 SAE J1850, and the AUTOSAR CRC library's example table. */
    static const uint8_t check[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    static const uint8_t a1[] = {0x00, 0x00, 0x00, 0x00};
    static const uint8_t a2[] = {0xF2, 0x01, 0x83};
    static const uint8_t a3[] = {0x0F, 0xAA, 0x00, 0x55};
    static const uint8_t a4[] = {0x00, 0xFF, 0x55, 0x11};
    static const uint8_t a5[] = {0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF};
    static const uint8_t a6[] = {0x92, 0x6B, 0x55};
    static const uint8_t a7[] = {0xFF, 0xFF, 0xFF, 0xFF};
    CHECK_EQ_INT(gear_crc8_j1850(check, sizeof check), 0x4B);
    CHECK_EQ_INT(gear_crc8_j1850(a1, sizeof a1), 0x59);
    CHECK_EQ_INT(gear_crc8_j1850(a2, sizeof a2), 0x37);
    CHECK_EQ_INT(gear_crc8_j1850(a3, sizeof a3), 0x79);
    CHECK_EQ_INT(gear_crc8_j1850(a4, sizeof a4), 0xB8);
    CHECK_EQ_INT(gear_crc8_j1850(a5, sizeof a5), 0xCB);
    CHECK_EQ_INT(gear_crc8_j1850(a6, sizeof a6), 0x8C);
    CHECK_EQ_INT(gear_crc8_j1850(a7, sizeof a7), 0x74);
    CHECK_EQ_INT(gear_crc8_j1850(NULL, 0u), 0x00); /* init 0xFF xor 0xFF */
}

static void test_e2e_crc_examples(void)
{
    /* The E2E CRC equals the plain CRC over [id lo, id hi, bytes 1..7]. */
    uint8_t frame[8] = {0x00, 0x81, 0x3E, 0x00, 0x18, 0xFC, 0x5F, 0x00};
    const uint8_t flat[9] = {0x20, 0x10, 0x81, 0x3E, 0x00, 0x18, 0xFC, 0x5F, 0x00};
    CHECK_EQ_INT(gear_e2e_crc(0x1020u, frame), gear_crc8_j1850(flat, sizeof flat));
    CHECK_EQ_INT(gear_e2e_crc(0x1020u, frame), 0x5C);
    frame[0] = 0xAB; /* byte 0 does not take part */
    CHECK_EQ_INT(gear_e2e_crc(0x1020u, frame), 0x5C);
    /* The data ID takes part: the same payload under another frame's ID gives another CRC (masquerade). */
    CHECK(gear_e2e_crc(0x1030u, frame) != 0x5C);
    CHECK_EQ_INT(gear_e2e_crc(0x1020u, (const uint8_t[8]){0}), 0xD9);
    /* Every single-bit error in bytes 1..7 is detected (CRC-8 detects all 1-bit errors). */
    for (unsigned byte = 1u; byte < 8u; ++byte) {
        for (unsigned bit = 0u; bit < 8u; ++bit) {
            uint8_t f[8];
            memcpy(f, frame, sizeof f);
            f[byte] = (uint8_t)(f[byte] ^ (1u << bit));
            CHECK(gear_e2e_crc(0x1020u, f) != 0x5C);
        }
    }
}

static void test_counter(void)
{
    gear_e2e_rx_t rx;
    gear_e2e_rx_reset(&rx);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 7u), GEAR_E2E_CNT_SYNC);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 8u), GEAR_E2E_CNT_OK);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 8u), GEAR_E2E_CNT_REPEAT);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 8u), GEAR_E2E_CNT_REPEAT);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 9u), GEAR_E2E_CNT_OK); /* the reference stayed at 8 */
    /* wrap 15 -> 0 is a step of one */
    for (uint8_t c = 10u; c <= 15u; ++c) {
        CHECK_EQ_INT(gear_e2e_rx_check(&rx, c), GEAR_E2E_CNT_OK);
    }
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 0u), GEAR_E2E_CNT_OK);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 1u), GEAR_E2E_CNT_OK);
    /* jump: 1 -> 3 skips one frame; the reference moves to 3 */
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 3u), GEAR_E2E_CNT_JUMP);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 4u), GEAR_E2E_CNT_OK);
    /* a step back (reordering) is a jump of 15 */
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 3u), GEAR_E2E_CNT_JUMP);
    /* jump across the wrap: 3 -> 2 handled above; 14 -> 1 */
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 14u), GEAR_E2E_CNT_JUMP);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 1u), GEAR_E2E_CNT_JUMP);
    /* only the low nibble counts */
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 0x12u), GEAR_E2E_CNT_OK);
    gear_e2e_rx_reset(&rx);
    CHECK_EQ_INT(gear_e2e_rx_check(&rx, 2u), GEAR_E2E_CNT_SYNC);
}

/* Golden frames, payload bytes derived by hand from the DBC bit positions (little endian):
 * PlantState: AliveCounter 1 -> byte1 bits 0..3; X = 0.01 -> raw 1000 = 0x003E8 at bits 12..31
 *   -> byte1 high nibble 0x8, byte2 0x3E, byte3 0x00; Y = -0.01 -> raw -1000 = 0xFFC18 (20 bit) at
 *   bits 32..51 -> byte4 0x18, byte5 0xFC, byte6 low nibble 0xF; SampleCounter 5 at bits 52..63 ->
 *   byte6 high nibble 0x5, byte7 0x00.  CRC over 20 10 81 3E 00 18 FC 5F 00 = 0x5C. */
static const uint8_t golden_state[8] = {0x5C, 0x81, 0x3E, 0x00, 0x18, 0xFC, 0x5F, 0x00};
/* TorqueCmd: counter 3; u = -0.5 -> raw -50000 = 0xF3CB0 at bits 12..31 -> byte1 0x03, byte2 0xCB,
 *   byte3 0xF3; ActiveController SMC = 2 at bits 32..33, Saturated 1 at bit 34 -> byte4 0x06;
 *   AnsweredSample 0xABC at bits 40..51 -> byte5 0xBC, byte6 0x0A.  CRC = 0x48. */
static const uint8_t golden_torque[8] = {0x48, 0x03, 0xCB, 0xF3, 0x06, 0xBC, 0x0A, 0x00};
/* Command: counter 15, Controller GPC = 1 at bits 12..13, Enable 1 at bit 14 -> byte1 0x5F;
 *   Reference 0.25 -> raw 25000 = 0x061A8 at bits 16..35 -> byte2 0xA8, byte3 0x61, byte4 0x00.  CRC 0x4A. */
static const uint8_t golden_command[8] = {0x4A, 0x5F, 0xA8, 0x61, 0x00, 0x00, 0x00, 0x00};
/* Status page 0: counter 0, Page 0; CycleTime 10000 = 0x2710, WorstStepTime 1234 = 0x04D2,
 *   DeadlineMisses 7, 16 bits each from bit 16.  CRC 0x1F. */
static const uint8_t golden_status0[8] = {0x1F, 0x00, 0x10, 0x27, 0xD2, 0x04, 0x07, 0x00};
/* Status page 1: counter 1, Page 1 -> byte1 0x11; Uptime 123456 ms = 0x0001E240 at bits 16..47;
 *   StateSupervision LOST = 2 at bits 48..49, CommandSupervision OK = 0 at 50..51, StateLastReject
 *   TIMEOUT = 6 at 52..54 -> byte6 0x62; CommandLastReject CRC = 2 at bits 55..57 -> bit 56 -> byte7 0x01.
 *   CRC 0x07. */
static const uint8_t golden_status1[8] = {0x07, 0x11, 0x40, 0xE2, 0x01, 0x00, 0x62, 0x01};
/* Status page 5: counter 2, Page 5 -> byte1 0x52; CanErrorWarning 3, CanErrorPassive 2, CanBusOff 1
 *   in bytes 2..4; CanLastErrorCode CRC = 6 at bits 40..42, ClockSource HSI = 3 at 43..44,
 *   ClockFallback 1 at bit 45 -> byte5 0x3E; CanLastErrorEvents 200 = 0xC8, RxDropped 17 = 0x11.
 *   CRC 0x4B (cantools' encoding of the same signals gives the same 8 bytes). */
static const uint8_t golden_status5[8] = {0x4B, 0x52, 0x03, 0x02, 0x01, 0x3E, 0xC8, 0x11};

static void test_golden_plant_state(void)
{
    gear_can_plant_state_t m = {.alive_counter = 1u, .x = 1000, .y = -1000, .sample_counter = 5u};
    gear_can_plant_state_t d;
    uint8_t out[8];
    CHECK_EQ_INT(gear_can_pack_plant_state(&m, out), 0);
    CHECK_BYTES(out, golden_state, 8);
    memset(&d, 0xA5, sizeof d);
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, golden_state, 8u), 0);
    CHECK_EQ_INT(d.alive_counter, 1);
    CHECK_EQ_INT(d.x, 1000);
    CHECK_EQ_INT(d.y, -1000);
    CHECK_EQ_INT(d.sample_counter, 5);
    CHECK_EQ_INT(d.crc, 0x5C);
}

static void test_golden_torque(void)
{
    gear_can_torque_cmd_t m = {.alive_counter = 3u,
                               .torque = -50000,
                               .active_controller = GEAR_DBC_GEAR_TORQUE_CMD_ACTIVE_CONTROLLER_SMC_CHOICE,
                               .saturated = 1u,
                               .answered_sample = 0xABCu};
    gear_can_torque_cmd_t d;
    uint8_t out[8];
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&m, out), 0);
    CHECK_BYTES(out, golden_torque, 8);
    CHECK_EQ_INT(gear_can_unpack_torque_cmd(&d, golden_torque, 8u), 0);
    CHECK_EQ_INT(d.torque, -50000);
    CHECK_EQ_INT(d.active_controller, 2);
    CHECK_EQ_INT(d.saturated, 1);
    CHECK_EQ_INT(d.fault, 0);
    CHECK_EQ_INT(d.stale_input, 0);
    CHECK_EQ_INT(d.command_stale, 0);
    CHECK_EQ_INT(d.answered_sample, 0xABC);
}

static void test_golden_command(void)
{
    gear_can_command_t m = {.alive_counter = 15u, .controller = 1u, .enable = 1u, .reference = 25000};
    gear_can_command_t d;
    uint8_t out[8];
    CHECK_EQ_INT(gear_can_pack_command(&m, out), 0);
    CHECK_BYTES(out, golden_command, 8);
    CHECK_EQ_INT(gear_can_unpack_command(&d, golden_command, 8u), 0);
    CHECK_EQ_INT(d.controller, 1);
    CHECK_EQ_INT(d.enable, 1);
    CHECK_EQ_INT(d.reference, 25000);
    CHECK_EQ_INT(d.alive_counter, 15);
}

static void test_golden_status(void)
{
    gear_can_status_t m;
    gear_can_status_t d;
    uint8_t out[8];
    memset(&m, 0, sizeof m);
    m.page = 0u;
    m.cycle_time = 10000u;
    m.worst_step_time = 1234u;
    m.deadline_misses = 7u;
    m.uptime = 123456u;
    m.state_supervision = 2u;
    m.state_last_reject = 6u;
    m.command_last_reject = 2u;
    CHECK_EQ_INT(gear_can_pack_status(&m, out), 0);
    CHECK_BYTES(out, golden_status0, 8);
    m.alive_counter = 1u;
    m.page = 1u;
    CHECK_EQ_INT(gear_can_pack_status(&m, out), 0);
    CHECK_BYTES(out, golden_status1, 8);
    CHECK_EQ_INT(gear_can_unpack_status(&d, golden_status1, 8u), 0);
    CHECK_EQ_INT(d.page, 1);
    CHECK_EQ_INT(d.uptime, 123456);
    CHECK_EQ_INT(d.state_supervision, 2);
    CHECK_EQ_INT(d.state_last_reject, 6);
    CHECK_EQ_INT(d.command_last_reject, 2);
    CHECK_EQ_INT(d.cycle_time, 0); /* not on this page */
    m.alive_counter = 2u;
    m.page = 5u;
    m.can_error_warning = 3u;
    m.can_error_passive = 2u;
    m.can_bus_off = 1u;
    m.can_last_error_code = 6u;
    m.clock_source = 3u;
    m.clock_fallback = 1u;
    m.can_last_error_events = 200u;
    m.rx_dropped = 17u;
    CHECK_EQ_INT(gear_can_pack_status(&m, out), 0);
    CHECK_BYTES(out, golden_status5, 8);
    CHECK_EQ_INT(gear_can_unpack_status(&d, golden_status5, 8u), 0);
    CHECK_EQ_INT(d.page, 5);
    CHECK_EQ_INT(d.can_last_error_events, 200);
    CHECK_EQ_INT(d.clock_source, 3);
    CHECK_EQ_INT(d.clock_fallback, 1);
    CHECK_EQ_INT(d.uptime, 0); /* not on this page */
    m.page = GEAR_CAN_STATUS_PAGES; /* the first page that does not exist */
    CHECK_EQ_INT(gear_can_pack_status(&m, out), -GEAR_CAN_ERANGE);
}

static void test_range_and_errors(void)
{
    uint8_t out[8] = {1, 2, 3, 4, 5, 6, 7, 8};
    const uint8_t before[8] = {1, 2, 3, 4, 5, 6, 7, 8};
    gear_can_plant_state_t s = {.alive_counter = 0u, .x = 500000, .y = -500000, .sample_counter = 4095u};
    gear_can_torque_cmd_t t = {.torque = 400000};
    gear_can_command_t c = {.controller = 2u, .enable = 1u, .reference = -500000};
    gear_can_plant_state_t d;
    uint8_t frame[8];

    /* the limits themselves are in range */
    CHECK_EQ_INT(gear_can_pack_plant_state(&s, frame), 0);
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, frame, 8u), 0);
    CHECK_EQ_INT(d.x, 500000);
    CHECK_EQ_INT(d.y, -500000);
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&t, out), 0);
    t.torque = -400000;
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&t, out), 0);
    CHECK_EQ_INT(gear_can_pack_command(&c, out), 0);

    /* one count beyond is refused, and out is untouched */
    memcpy(out, before, 8);
    s.x = 500001;
    CHECK_EQ_INT(gear_can_pack_plant_state(&s, out), -GEAR_CAN_ERANGE);
    s.x = 0;
    s.y = -500001;
    CHECK_EQ_INT(gear_can_pack_plant_state(&s, out), -GEAR_CAN_ERANGE);
    s.y = 0;
    s.alive_counter = 16u;
    CHECK_EQ_INT(gear_can_pack_plant_state(&s, out), -GEAR_CAN_ERANGE);
    s.alive_counter = 0u;
    s.sample_counter = 4096u;
    CHECK_EQ_INT(gear_can_pack_plant_state(&s, out), -GEAR_CAN_ERANGE);
    t.torque = 400001;
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&t, out), -GEAR_CAN_ERANGE);
    t.torque = -400001;
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&t, out), -GEAR_CAN_ERANGE);
    t.torque = 0;
    t.active_controller = 3u;
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&t, out), -GEAR_CAN_ERANGE);
    t.active_controller = 0u;
    t.fault = 2u;
    CHECK_EQ_INT(gear_can_pack_torque_cmd(&t, out), -GEAR_CAN_ERANGE);
    c.controller = 3u;
    CHECK_EQ_INT(gear_can_pack_command(&c, out), -GEAR_CAN_ERANGE);
    c.controller = 0u;
    c.reference = 600000;
    CHECK_EQ_INT(gear_can_pack_command(&c, out), -GEAR_CAN_ERANGE);
    CHECK_BYTES(out, before, 8);
    CHECK_EQ_INT(gear_can_pack_command(NULL, out), -GEAR_CAN_EINVAL);

    /* unpack: length, CRC, range, in that order; d untouched on error */
    memset(&d, 0x5A, sizeof d);
    const gear_can_plant_state_t d_before = d;
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, golden_state, 7u), -GEAR_CAN_ELENGTH);
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, golden_state, 9u), -GEAR_CAN_ELENGTH);
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, golden_state, 0u), -GEAR_CAN_ELENGTH);
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, NULL, 8u), -GEAR_CAN_EINVAL);
    memcpy(frame, golden_state, 8);
    frame[3] ^= 0x10u;
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, frame, 8u), -GEAR_CAN_ECRC);
    /* the state frame under the command frame's data ID fails its CRC (masquerade) */
    gear_can_command_t dc;
    CHECK_EQ_INT(gear_can_unpack_command(&dc, golden_state, 8u), -GEAR_CAN_ECRC);
    /* x = 0x7FFFF = 524287 counts (5.24287) fits the field but not the declared range [-5, 5] */
    memcpy(frame, golden_state, 8);
    frame[1] = (uint8_t)((frame[1] & 0x0Fu) | 0xF0u);
    frame[2] = 0xFFu;
    frame[3] = 0x7Fu;
    frame[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_PLANT_STATE, frame);
    CHECK_EQ_INT(gear_can_unpack_plant_state(&d, frame, 8u), -GEAR_CAN_ERANGE);
    CHECK(memcmp(&d, &d_before, sizeof d) == 0);
    /* Controller = 3 in a well-formed command frame */
    memcpy(frame, golden_command, 8);
    frame[1] = (uint8_t)(frame[1] | 0x30u);
    frame[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_COMMAND, frame);
    CHECK_EQ_INT(gear_can_unpack_command(&dc, frame, 8u), -GEAR_CAN_ERANGE);

    CHECK_EQ_INT(gear_can_data_id(0x20u), 0x1020);
    CHECK_EQ_INT(gear_can_data_id(0x7FFu), 0);
}

int main(void)
{
    test_crc_check_values();
    test_e2e_crc_examples();
    test_counter();
    test_golden_plant_state();
    test_golden_torque();
    test_golden_command();
    test_golden_status();
    test_range_and_errors();
    return gear_check_report("test_gear_can");
}

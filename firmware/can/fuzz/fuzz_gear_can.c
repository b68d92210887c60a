/*
 * libFuzzer target for the CAN decoders and the application's supervision.
 *
 * Build (tests/test_can_fuzz.py does this):
 *   clang -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
 *     -Ifirmware/can -Ifirmware/can/generated -Ifirmware/app -Ifirmware/core -DGEAR_FIXED_POINT=0 \
 *     firmware/can/fuzz/fuzz_gear_can.c firmware/can/gear_can.c firmware/can/gear_e2e.c \
 *     firmware/can/generated/gear_dbc.c \
 *     firmware/app/gear_app.c BUILD/firmware/core/libgear_core_float.a -o fuzz_gear_can
 *
 * The input is a sequence of 11-byte records [op, id, dlc, data[8]]:
 *   op & 3 == 0: gear_app_on_frame(id chosen by the id byte, data, dlc % 10)
 *   op & 3 == 1: gear_app_tick(now += 1 + (id byte) * 100 us)
 *   op & 3 == 2: gear_app_note_timing(data[0..3], op & 4); with op & 0x10 instead
 *                gear_app_note_port(counts from data[0..7], last error code op >> 5, clock sel & 7)
 *   op & 3 == 3: all four unpackers on the bytes, and pack(unpack(x)) round trips
 * op & 4 on a frame record: recompute the E2E CRC first, so that the fuzzer gets past the CRC.
 * op & 8 on a frame record: set the alive counter to the next expected one.
 * Invariants (abort() when broken, which libFuzzer reports): no count ever decreases (the
 * supervision's and the port's); gear_app_note_port refuses exactly the out-of-range code and clock
 * and changes nothing then; the torque frame always decodes and is 0 unless both channels are OK;
 * every status page decodes; a successful unpack re-packs to a frame that unpacks to the same
 * message.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "gear_app.h"

static gear_app_t g_pristine;
static gear_app_t g_app;
static int g_ready;

static void require(int cond)
{
    if (!cond) {
        abort();
    }
}

static uint32_t id_of(uint8_t sel)
{
    switch (sel & 7u) {
    case 0:
    case 1:
    case 2:
        return GEAR_CAN_ID_PLANT_STATE;
    case 3:
    case 4:
        return GEAR_CAN_ID_COMMAND;
    case 5:
        return GEAR_CAN_ID_TORQUE_CMD;
    case 6:
        return GEAR_CAN_ID_STATUS;
    default:
        return (uint32_t)sel << 3u; /* anything else in the 11-bit space */
    }
}

static void roundtrips(const uint8_t *d, size_t n)
{
    uint8_t out[8];
    {
        gear_can_plant_state_t a, b;
        if (gear_can_unpack_plant_state(&a, d, n) == 0) {
            require(gear_can_pack_plant_state(&a, out) == 0);
            require(gear_can_unpack_plant_state(&b, out, 8u) == 0);
            require(a.x == b.x && a.y == b.y && a.sample_counter == b.sample_counter &&
                    a.alive_counter == b.alive_counter);
        }
    }
    {
        gear_can_command_t a, b;
        if (gear_can_unpack_command(&a, d, n) == 0) {
            require(gear_can_pack_command(&a, out) == 0);
            require(gear_can_unpack_command(&b, out, 8u) == 0);
            require(a.reference == b.reference && a.controller == b.controller && a.enable == b.enable);
        }
    }
    {
        gear_can_torque_cmd_t a, b;
        if (gear_can_unpack_torque_cmd(&a, d, n) == 0) {
            require(gear_can_pack_torque_cmd(&a, out) == 0);
            require(gear_can_unpack_torque_cmd(&b, out, 8u) == 0);
            require(a.torque == b.torque && a.answered_sample == b.answered_sample);
        }
    }
    {
        gear_can_status_t a, b;
        if (gear_can_unpack_status(&a, d, n) == 0) {
            require(gear_can_pack_status(&a, out) == 0);
            require(gear_can_unpack_status(&b, out, 8u) == 0);
            require(a.page == b.page && a.uptime == b.uptime && a.cycle_time == b.cycle_time &&
                    a.clock_source == b.clock_source && a.rx_dropped == b.rx_dropped &&
                    a.can_last_error_code == b.can_last_error_code);
        }
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (!g_ready) {
        gear_app_cfg_t cfg;
        gear_app_default_cfg(&cfg);
        require(gear_app_init(&g_pristine, &cfg) == 0);
        g_ready = 1;
    }
    memcpy(&g_app, &g_pristine, sizeof g_app);
    gear_app_t *app = &g_app;
    uint64_t now_us = 0u;
    uint32_t prev_s[GEAR_REJ_COUNT] = {0};
    uint32_t prev_c[GEAR_REJ_COUNT] = {0};

    for (size_t pos = 0u; pos + 11u <= size; pos += 11u) {
        const uint8_t op = data[pos];
        const uint8_t sel = data[pos + 1u];
        const size_t dlc = (size_t)(data[pos + 2u] % 10u);
        uint8_t frame[8];
        memcpy(frame, &data[pos + 3u], sizeof frame);
        const uint32_t id = id_of(sel);

        switch (op & 3u) {
        case 0: {
            if ((op & 8u) != 0u) {
                const gear_sup_t *s = (id == GEAR_CAN_ID_COMMAND) ? &app->cmd_sup : &app->state_sup;
                frame[1] = (uint8_t)((frame[1] & 0xF0u) | ((s->rx.last_counter + 1u) & 0x0Fu));
            }
            if ((op & 4u) != 0u) {
                frame[0] = gear_e2e_crc(gear_can_data_id(id), frame);
            }
            /* exactly dlc bytes on the heap, so that ASan sees any read beyond them */
            uint8_t *buf = (dlc > 0u) ? (uint8_t *)malloc(dlc) : NULL;
            if (buf != NULL) {
                memcpy(buf, frame, (dlc < 8u) ? dlc : 8u);
                if (dlc > 8u) {
                    memset(&buf[8], 0, dlc - 8u);
                }
            }
            const int rc = gear_app_on_frame(app, id, buf, dlc, now_us);
            require((rc == 0) || (rc == GEAR_APP_RX_IGNORED) || ((rc < 0) && (rc > -GEAR_REJ_COUNT)));
            free(buf);
            break;
        }
        case 1: {
            gear_app_out_t out;
            gear_can_torque_cmd_t t;
            now_us += 1u + (uint64_t)sel * 100u;
            const int n = gear_app_tick(app, now_us, &out);
            require(n == 1 || n == 2);
            require(gear_can_unpack_torque_cmd(&t, out.torque.data, out.torque.dlc) == 0);
            if ((app->state_sup.state != GEAR_SUP_OK) || (app->cmd_sup.state != GEAR_SUP_OK)) {
                require(t.torque == 0);
            }
            if (n == 2) {
                gear_can_status_t st;
                require(gear_can_unpack_status(&st, out.status.data, out.status.dlc) == 0);
            }
            break;
        }
        case 2: {
            if ((op & 0x10u) != 0u) {
                const gear_app_port_status_t before = app->port;
                gear_app_port_status_t st;
                st.error_warning = frame[0];
                st.error_passive = frame[1];
                st.bus_off = frame[2];
                st.lec_events = (uint32_t)frame[3] | ((uint32_t)frame[4] << 8);
                st.rx_dropped = (uint32_t)frame[5] | ((uint32_t)frame[6] << 8);
                st.last_error_code = (uint8_t)((op >> 5) | ((frame[7] & 1u) << 3)); /* 0..15 */
                st.clock = (gear_clock_src_t)(sel & 7u);                          /* 0..7 */
                st.clock_fallback = (frame[7] & 2u) != 0u;
                const int rc = gear_app_note_port(app, &st);
                const int valid = (st.last_error_code <= 7u) && ((sel & 7u) <= 3u);
                require(valid ? (rc == 0) : (rc == -GEAR_APP_EINVAL));
                if (!valid) {
                    require(memcmp(&before, &app->port, sizeof before) == 0);
                }
                require(app->port.error_warning >= before.error_warning && app->port.bus_off >= before.bus_off &&
                        app->port.error_passive >= before.error_passive &&
                        app->port.lec_events >= before.lec_events && app->port.rx_dropped >= before.rx_dropped);
            } else {
                uint32_t t_us;
                memcpy(&t_us, frame, sizeof t_us);
                gear_app_note_timing(app, t_us, (op & 4u) != 0u);
            }
            break;
        }
        default:
            if ((op & 4u) != 0u) {
                frame[0] = gear_e2e_crc(gear_can_data_id(id), frame);
            }
            roundtrips(frame, dlc);
            break;
        }
        for (unsigned c = 0u; c < GEAR_REJ_COUNT; ++c) {
            require(app->state_sup.count[c] >= prev_s[c]);
            require(app->cmd_sup.count[c] >= prev_c[c]);
            prev_s[c] = app->state_sup.count[c];
            prev_c[c] = app->cmd_sup.count[c];
        }
    }
    return 0;
}

#include "gear_e2e.h"

static uint8_t crc8_update(uint8_t crc, uint8_t byte)
{
    crc = (uint8_t)(crc ^ byte);
    for (unsigned bit = 0u; bit < 8u; ++bit) {
        if ((crc & 0x80u) != 0u) {
            crc = (uint8_t)((uint8_t)(crc << 1u) ^ GEAR_CRC8_POLY);
        } else {
            crc = (uint8_t)(crc << 1u);
        }
    }
    return crc;
}

uint8_t gear_crc8_j1850(const uint8_t *data, size_t len)
{
    uint8_t crc = GEAR_CRC8_INIT;
    for (size_t i = 0u; i < len; ++i) {
        crc = crc8_update(crc, data[i]);
    }
    return (uint8_t)(crc ^ GEAR_CRC8_XOROUT);
}

uint8_t gear_e2e_crc(uint16_t data_id, const uint8_t payload[GEAR_E2E_PAYLOAD_BYTES])
{
    uint8_t crc = GEAR_CRC8_INIT;
    crc = crc8_update(crc, (uint8_t)(data_id & 0xFFu));
    crc = crc8_update(crc, (uint8_t)(data_id >> 8u));
    for (size_t i = 1u; i < GEAR_E2E_PAYLOAD_BYTES; ++i) {
        crc = crc8_update(crc, payload[i]);
    }
    return (uint8_t)(crc ^ GEAR_CRC8_XOROUT);
}

uint8_t gear_e2e_counter(const uint8_t payload[GEAR_E2E_PAYLOAD_BYTES])
{
    return (uint8_t)(payload[1] & 0x0Fu);
}

void gear_e2e_rx_reset(gear_e2e_rx_t *rx)
{
    rx->last_counter = 0u;
    rx->synced = false;
    rx->last_seq = 0u;
}

gear_e2e_cnt_result_t gear_e2e_rx_check(gear_e2e_rx_t *rx, uint8_t counter)
{
    const uint8_t c = (uint8_t)(counter & 0x0Fu);
    gear_e2e_cnt_result_t result;
    if (!rx->synced) {
        result = GEAR_E2E_CNT_SYNC;
    } else {
        const uint8_t delta = (uint8_t)((uint8_t)(c - rx->last_counter) & 0x0Fu);
        if (delta == 0u) {
            return GEAR_E2E_CNT_REPEAT; /* keep the reference: the original frame was the good one */
        }
        result = (delta == 1u) ? GEAR_E2E_CNT_OK : GEAR_E2E_CNT_JUMP;
    }
    rx->last_counter = c;
    rx->synced = true;
    return result;
}

gear_e2e_cnt_result_t gear_e2e_rx_check_seq(gear_e2e_rx_t *rx, uint8_t counter, uint16_t seq)
{
    const bool synced = rx->synced;
    const uint16_t want = (uint16_t)((rx->last_seq + 1u) % GEAR_E2E_SEQ_MOD);
    gear_e2e_cnt_result_t result = gear_e2e_rx_check(rx, counter);
    if (result == GEAR_E2E_CNT_REPEAT) {
        return result; /* both references kept */
    }
    if ((result == GEAR_E2E_CNT_OK) && synced && ((seq % GEAR_E2E_SEQ_MOD) != want)) {
        result = GEAR_E2E_CNT_JUMP; /* the counter fits, the longer sequence does not: forged or reordered */
    }
    rx->last_seq = (uint16_t)(seq % GEAR_E2E_SEQ_MOD);
    return result;
}

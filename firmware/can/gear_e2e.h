/*
 * gear_e2e: end-to-end protection of the gear CAN frames, AUTOSAR E2E profile 1/11 style.
 *
 * Layout (can_dbc/gear.dbc, database comment): byte 0 = CRC, bits 8..11 (low nibble of byte 1) =
 * 4-bit alive counter. CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, no reflection, final
 * XOR 0xFF; check value of ASCII "123456789" = 0x4B. The E2E CRC runs over the 16-bit data ID (low
 * byte, then high byte) and then payload bytes 1..7; byte 0 (the CRC itself) is excluded.
 *
 * Pure functions plus one small receiver state; no clock, no I/O, no allocation.
 */
#ifndef GEAR_E2E_H
#define GEAR_E2E_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define GEAR_CRC8_POLY 0x1Du
#define GEAR_CRC8_INIT 0xFFu
#define GEAR_CRC8_XOROUT 0xFFu
#define GEAR_E2E_PAYLOAD_BYTES 8u
#define GEAR_E2E_COUNTER_MOD 16u

/* Data IDs, one per frame; the DBC attribute E2E_DataID holds the same values (a test compares them). */
#define GEAR_E2E_DATA_ID_TORQUE_CMD 0x1010u
#define GEAR_E2E_DATA_ID_PLANT_STATE 0x1020u
#define GEAR_E2E_DATA_ID_COMMAND 0x1030u
#define GEAR_E2E_DATA_ID_STATUS 0x1040u
#define GEAR_E2E_DATA_ID_SIL_TICK 0x17F0u

/* CRC-8 SAE J1850 of len bytes (init 0xFF, final XOR 0xFF). data may be NULL only when len is 0.
 * Time: O(len), table-free (8 shifts per byte) to keep the Cortex-M0 image small. */
uint8_t gear_crc8_j1850(const uint8_t *data, size_t len);

/* The E2E CRC of an 8-byte payload: CRC-8 SAE J1850 over data_id low byte, data_id high byte,
 * payload[1..7]. payload[0] is ignored. O(1). */
uint8_t gear_e2e_crc(uint16_t data_id, const uint8_t payload[GEAR_E2E_PAYLOAD_BYTES]);

/* The 4-bit alive counter stored in payload[1] bits 0..3. */
uint8_t gear_e2e_counter(const uint8_t payload[GEAR_E2E_PAYLOAD_BYTES]);

/* Result of the alive-counter check of a received frame whose CRC was good. */
typedef enum {
    GEAR_E2E_CNT_OK = 0,      /* counter = last + 1 (mod 16) */
    GEAR_E2E_CNT_SYNC = 1,    /* first frame after gear_e2e_rx_reset: accepted as the reference */
    GEAR_E2E_CNT_REPEAT = 2,  /* counter = last: a duplicate; the reference is kept */
    GEAR_E2E_CNT_JUMP = 3,    /* counter skipped (frames lost or reordered): the reference moves to it */
} gear_e2e_cnt_result_t;

/* Receiver side state of one frame ID: the alive counter's reference and, for frames with a
 * sequence signal (GearPlantState.SampleCounter, GearCommand.CommandSequence), the sequence's. */
typedef struct {
    uint8_t last_counter; /* 0..15 */
    bool synced;
    uint16_t last_seq; /* 0..GEAR_E2E_SEQ_MOD-1 */
} gear_e2e_rx_t;

/* Sequence signals count modulo 4096 (12 bits, the DBC's SampleCounter and CommandSequence). */
#define GEAR_E2E_SEQ_MOD 4096u

/* Forget the reference: the next counter is accepted as GEAR_E2E_CNT_SYNC. */
void gear_e2e_rx_reset(gear_e2e_rx_t *rx);

/* Check counter (only its low 4 bits are used) against the reference and update it as the result
 * says. The caller decides what a result means: the gear application rejects REPEAT and JUMP.
 * O(1). */
gear_e2e_cnt_result_t gear_e2e_rx_check(gear_e2e_rx_t *rx, uint8_t counter);

/* The alive counter and the frame's sequence signal together (the DBC's rule): REPEAT when the
 * counter repeats (both references kept); JUMP when the counter skips or the sequence is not the
 * last + 1 (mod GEAR_E2E_SEQ_MOD) (both references move to this frame); SYNC after a reset (both
 * set); else OK. O(1). */
gear_e2e_cnt_result_t gear_e2e_rx_check_seq(gear_e2e_rx_t *rx, uint8_t counter, uint16_t seq);

#endif /* GEAR_E2E_H */

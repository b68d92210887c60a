/*
 * gear_can: the frame codec of the gear CAN contract (can_dbc/gear.dbc).
 *
 * The bit packing is generated from the DBC by cantools (generated/gear_dbc.[ch], committed; the
 * test tests/test_can_generated.py regenerates it and diffs). This module adds what the generated
 * code does not do: the exact DLC, the E2E CRC and alive counter (gear_e2e.h) and the physical range
 * checks of the DBC, so that an out-of-range value is refused instead of wrapping silently.
 *
 * Messages are the generated structs, holding raw counts (integers): x, y, w and u in counts of
 * 1e-5 (int32), flags 0/1, enums as their DBC values. No floating point anywhere in this module.
 * Byte order: little endian (Intel) for every signal, packed byte by byte; no struct casts.
 *
 * Every function is O(1), never blocks, never allocates, and leaves its output untouched on error.
 */
#ifndef GEAR_CAN_H
#define GEAR_CAN_H

#include <stddef.h>
#include <stdint.h>

#include "gear_dbc.h"
#include "gear_e2e.h"

#define GEAR_CAN_DLC 8u

#define GEAR_CAN_ID_TORQUE_CMD GEAR_DBC_GEAR_TORQUE_CMD_FRAME_ID
#define GEAR_CAN_ID_PLANT_STATE GEAR_DBC_GEAR_PLANT_STATE_FRAME_ID
#define GEAR_CAN_ID_COMMAND GEAR_DBC_GEAR_COMMAND_FRAME_ID
#define GEAR_CAN_ID_STATUS GEAR_DBC_GEAR_STATUS_FRAME_ID
/* SIL lock-step only (DBC attribute SIL_Only): the tick the firmware steps on in a lock-step run. */
#define GEAR_CAN_ID_SIL_TICK GEAR_DBC_SIL_TICK_FRAME_ID

/* Number of pages of the multiplexed status frame (Page 0..GEAR_CAN_STATUS_PAGES-1). */
#define GEAR_CAN_STATUS_PAGES 6u

/* Negative return codes (returned as -GEAR_CAN_E...). */
#define GEAR_CAN_EINVAL 1  /* NULL pointer */
#define GEAR_CAN_ELENGTH 2 /* DLC other than 8 */
#define GEAR_CAN_ECRC 3    /* E2E CRC mismatch */
#define GEAR_CAN_ERANGE 4  /* a signal outside its DBC range [min, max] (e.g. |x| > 5.0, Controller 3) */

/* The Torque signal's declared range [-4.0, 4.0] in counts (the DBC's minimum and maximum over its
 * scale 1e-5; tests/test_can_dbc.py checks it and every mirror of it against the DBC). */
#define GEAR_CAN_TORQUE_RAW_MAX 400000

typedef struct gear_dbc_gear_torque_cmd_t gear_can_torque_cmd_t;
typedef struct gear_dbc_gear_plant_state_t gear_can_plant_state_t;
typedef struct gear_dbc_gear_command_t gear_can_command_t;
typedef struct gear_dbc_gear_status_t gear_can_status_t;
typedef struct gear_dbc_sil_tick_t gear_can_sil_tick_t;

/*
 * Pack: checks every signal against its DBC range (-GEAR_CAN_ERANGE, out untouched), packs, and
 * writes the E2E CRC into out[0] (msg->crc is ignored). msg->alive_counter (0..15) is the sender's
 * counter: the caller increments it per frame. out must hold GEAR_CAN_DLC bytes. Returns 0.
 *
 * Unpack: dlc must be 8 (-GEAR_CAN_ELENGTH), the CRC must match (-GEAR_CAN_ECRC), every signal
 * must be in its DBC range (-GEAR_CAN_ERANGE). The checks run in this order and the first failing
 * one is returned; msg is written only on success. The alive counter is returned in
 * msg->alive_counter and is NOT checked here (that needs receiver state: gear_e2e_rx_check).
 */
int gear_can_pack_torque_cmd(const gear_can_torque_cmd_t *msg, uint8_t out[GEAR_CAN_DLC]);
int gear_can_unpack_torque_cmd(gear_can_torque_cmd_t *msg, const uint8_t *data, size_t dlc);
int gear_can_pack_plant_state(const gear_can_plant_state_t *msg, uint8_t out[GEAR_CAN_DLC]);
int gear_can_unpack_plant_state(gear_can_plant_state_t *msg, const uint8_t *data, size_t dlc);
int gear_can_pack_command(const gear_can_command_t *msg, uint8_t out[GEAR_CAN_DLC]);
int gear_can_unpack_command(gear_can_command_t *msg, const uint8_t *data, size_t dlc);
/* The status frame: every field is range-checked, also those of the pages not sent (so a value
 * must be saturated to its field before packing); only msg->page's fields go on the bus. */
int gear_can_pack_status(const gear_can_status_t *msg, uint8_t out[GEAR_CAN_DLC]);
int gear_can_unpack_status(gear_can_status_t *msg, const uint8_t *data, size_t dlc);
int gear_can_pack_sil_tick(const gear_can_sil_tick_t *msg, uint8_t out[GEAR_CAN_DLC]);
int gear_can_unpack_sil_tick(gear_can_sil_tick_t *msg, const uint8_t *data, size_t dlc);

/* The E2E data ID of a frame ID, or 0 for an ID outside the contract. */
uint16_t gear_can_data_id(uint32_t frame_id);

#endif /* GEAR_CAN_H */

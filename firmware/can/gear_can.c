#include "gear_can.h"

#include <string.h>

/* Common head of every unpack: length, then CRC. */
static int check_frame(uint16_t data_id, const uint8_t *data, size_t dlc)
{
    if (data == NULL) {
        return -GEAR_CAN_EINVAL;
    }
    if (dlc != GEAR_CAN_DLC) {
        return -GEAR_CAN_ELENGTH;
    }
    if (gear_e2e_crc(data_id, data) != data[0]) {
        return -GEAR_CAN_ECRC;
    }
    return 0;
}

static bool torque_cmd_in_range(const gear_can_torque_cmd_t *m)
{
    return gear_dbc_gear_torque_cmd_alive_counter_is_in_range(m->alive_counter) &&
           gear_dbc_gear_torque_cmd_torque_is_in_range(m->torque) &&
           gear_dbc_gear_torque_cmd_active_controller_is_in_range(m->active_controller) &&
           gear_dbc_gear_torque_cmd_saturated_is_in_range(m->saturated) &&
           gear_dbc_gear_torque_cmd_fault_is_in_range(m->fault) &&
           gear_dbc_gear_torque_cmd_stale_input_is_in_range(m->stale_input) &&
           gear_dbc_gear_torque_cmd_command_stale_is_in_range(m->command_stale) &&
           gear_dbc_gear_torque_cmd_answered_sample_is_in_range(m->answered_sample);
}

static bool plant_state_in_range(const gear_can_plant_state_t *m)
{
    return gear_dbc_gear_plant_state_alive_counter_is_in_range(m->alive_counter) &&
           gear_dbc_gear_plant_state_x_is_in_range(m->x) && gear_dbc_gear_plant_state_y_is_in_range(m->y) &&
           gear_dbc_gear_plant_state_sample_counter_is_in_range(m->sample_counter);
}

static bool command_in_range(const gear_can_command_t *m)
{
    return gear_dbc_gear_command_alive_counter_is_in_range(m->alive_counter) &&
           gear_dbc_gear_command_controller_is_in_range(m->controller) &&
           gear_dbc_gear_command_enable_is_in_range(m->enable) &&
           gear_dbc_gear_command_reference_is_in_range(m->reference) &&
           gear_dbc_gear_command_command_sequence_is_in_range(m->command_sequence);
}

static bool sil_tick_in_range(const gear_can_sil_tick_t *m)
{
    return gear_dbc_sil_tick_alive_counter_is_in_range(m->alive_counter) &&
           gear_dbc_sil_tick_tick_is_in_range(m->tick);
}

static bool status_in_range(const gear_can_status_t *m)
{
    /* The 8- and 16-bit counts span their whole field; only the narrower fields can be out of range. */
    return gear_dbc_gear_status_alive_counter_is_in_range(m->alive_counter) &&
           gear_dbc_gear_status_page_is_in_range(m->page) &&
           gear_dbc_gear_status_state_supervision_is_in_range(m->state_supervision) &&
           gear_dbc_gear_status_command_supervision_is_in_range(m->command_supervision) &&
           gear_dbc_gear_status_state_last_reject_is_in_range(m->state_last_reject) &&
           gear_dbc_gear_status_command_last_reject_is_in_range(m->command_last_reject);
}

int gear_can_pack_torque_cmd(const gear_can_torque_cmd_t *msg, uint8_t out[GEAR_CAN_DLC])
{
    if ((msg == NULL) || (out == NULL)) {
        return -GEAR_CAN_EINVAL;
    }
    if (!torque_cmd_in_range(msg)) {
        return -GEAR_CAN_ERANGE;
    }
    (void)gear_dbc_gear_torque_cmd_pack(out, msg, GEAR_CAN_DLC);
    out[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_TORQUE_CMD, out);
    return 0;
}

int gear_can_unpack_torque_cmd(gear_can_torque_cmd_t *msg, const uint8_t *data, size_t dlc)
{
    gear_can_torque_cmd_t m;
    int rc = check_frame(GEAR_E2E_DATA_ID_TORQUE_CMD, data, dlc);
    if ((rc == 0) && (msg == NULL)) {
        rc = -GEAR_CAN_EINVAL;
    }
    if (rc == 0) {
        (void)gear_dbc_gear_torque_cmd_unpack(&m, data, dlc);
        if (torque_cmd_in_range(&m)) {
            *msg = m;
        } else {
            rc = -GEAR_CAN_ERANGE;
        }
    }
    return rc;
}

int gear_can_pack_plant_state(const gear_can_plant_state_t *msg, uint8_t out[GEAR_CAN_DLC])
{
    if ((msg == NULL) || (out == NULL)) {
        return -GEAR_CAN_EINVAL;
    }
    if (!plant_state_in_range(msg)) {
        return -GEAR_CAN_ERANGE;
    }
    (void)gear_dbc_gear_plant_state_pack(out, msg, GEAR_CAN_DLC);
    out[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_PLANT_STATE, out);
    return 0;
}

int gear_can_unpack_plant_state(gear_can_plant_state_t *msg, const uint8_t *data, size_t dlc)
{
    gear_can_plant_state_t m;
    int rc = check_frame(GEAR_E2E_DATA_ID_PLANT_STATE, data, dlc);
    if ((rc == 0) && (msg == NULL)) {
        rc = -GEAR_CAN_EINVAL;
    }
    if (rc == 0) {
        (void)gear_dbc_gear_plant_state_unpack(&m, data, dlc);
        if (plant_state_in_range(&m)) {
            *msg = m;
        } else {
            rc = -GEAR_CAN_ERANGE;
        }
    }
    return rc;
}

int gear_can_pack_command(const gear_can_command_t *msg, uint8_t out[GEAR_CAN_DLC])
{
    if ((msg == NULL) || (out == NULL)) {
        return -GEAR_CAN_EINVAL;
    }
    if (!command_in_range(msg)) {
        return -GEAR_CAN_ERANGE;
    }
    (void)gear_dbc_gear_command_pack(out, msg, GEAR_CAN_DLC);
    out[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_COMMAND, out);
    return 0;
}

int gear_can_unpack_command(gear_can_command_t *msg, const uint8_t *data, size_t dlc)
{
    gear_can_command_t m;
    int rc = check_frame(GEAR_E2E_DATA_ID_COMMAND, data, dlc);
    if ((rc == 0) && (msg == NULL)) {
        rc = -GEAR_CAN_EINVAL;
    }
    if (rc == 0) {
        (void)gear_dbc_gear_command_unpack(&m, data, dlc);
        if (command_in_range(&m)) {
            *msg = m;
        } else {
            rc = -GEAR_CAN_ERANGE;
        }
    }
    return rc;
}

int gear_can_pack_status(const gear_can_status_t *msg, uint8_t out[GEAR_CAN_DLC])
{
    if ((msg == NULL) || (out == NULL)) {
        return -GEAR_CAN_EINVAL;
    }
    if (!status_in_range(msg)) {
        return -GEAR_CAN_ERANGE;
    }
    (void)gear_dbc_gear_status_pack(out, msg, GEAR_CAN_DLC);
    out[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_STATUS, out);
    return 0;
}

int gear_can_unpack_status(gear_can_status_t *msg, const uint8_t *data, size_t dlc)
{
    gear_can_status_t m;
    int rc = check_frame(GEAR_E2E_DATA_ID_STATUS, data, dlc);
    if ((rc == 0) && (msg == NULL)) {
        rc = -GEAR_CAN_EINVAL;
    }
    if (rc == 0) {
        /* The generated unpacker fills only the fields of the received page. */
        memset(&m, 0, sizeof m);
        (void)gear_dbc_gear_status_unpack(&m, data, dlc);
        if (status_in_range(&m)) {
            *msg = m;
        } else {
            rc = -GEAR_CAN_ERANGE;
        }
    }
    return rc;
}

int gear_can_pack_sil_tick(const gear_can_sil_tick_t *msg, uint8_t out[GEAR_CAN_DLC])
{
    if ((msg == NULL) || (out == NULL)) {
        return -GEAR_CAN_EINVAL;
    }
    if (!sil_tick_in_range(msg)) {
        return -GEAR_CAN_ERANGE;
    }
    (void)gear_dbc_sil_tick_pack(out, msg, GEAR_CAN_DLC);
    out[0] = gear_e2e_crc(GEAR_E2E_DATA_ID_SIL_TICK, out);
    return 0;
}

int gear_can_unpack_sil_tick(gear_can_sil_tick_t *msg, const uint8_t *data, size_t dlc)
{
    gear_can_sil_tick_t m;
    int rc = check_frame(GEAR_E2E_DATA_ID_SIL_TICK, data, dlc);
    if ((rc == 0) && (msg == NULL)) {
        rc = -GEAR_CAN_EINVAL;
    }
    if (rc == 0) {
        (void)gear_dbc_sil_tick_unpack(&m, data, dlc);
        if (sil_tick_in_range(&m)) {
            *msg = m;
        } else {
            rc = -GEAR_CAN_ERANGE;
        }
    }
    return rc;
}

uint16_t gear_can_data_id(uint32_t frame_id)
{
    switch (frame_id) {
    case GEAR_CAN_ID_TORQUE_CMD:
        return GEAR_E2E_DATA_ID_TORQUE_CMD;
    case GEAR_CAN_ID_PLANT_STATE:
        return GEAR_E2E_DATA_ID_PLANT_STATE;
    case GEAR_CAN_ID_COMMAND:
        return GEAR_E2E_DATA_ID_COMMAND;
    case GEAR_CAN_ID_STATUS:
        return GEAR_E2E_DATA_ID_STATUS;
    case GEAR_CAN_ID_SIL_TICK:
        return GEAR_E2E_DATA_ID_SIL_TICK;
    default:
        return 0u;
    }
}

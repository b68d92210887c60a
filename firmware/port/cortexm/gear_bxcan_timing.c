/* bxCAN bit-timing search and its clock tolerance (RM0090 32.7.7 "Bit timing", Figure 346;
 * CAN_BTR in 32.9.2; the tolerance conditions of the Bosch CAN 2.0 specification / ISO 11898-1).
 * Separate from gear_bxcan.c so the host can test it (tests/test_arm_images.py). */
#include "gear_bxcan.h"

#define SJW_MAX_TQ 4u

uint32_t gear_bxcan_tolerance_ppm(const gear_bxcan_timing_t *t)
{
    if (t == 0) {
        return 0u;
    }
    const uint32_t ts1 = (uint32_t)t->ts1 + 1u;
    const uint32_t ts2 = (uint32_t)t->ts2 + 1u;
    const uint32_t sjw = (uint32_t)t->sjw + 1u;
    const uint32_t nbt = 1u + ts1 + ts2;
    const uint32_t by_sjw = (sjw * 1000000u) / (20u * nbt);
    const uint32_t ps = (ts1 < ts2) ? ts1 : ts2;
    const uint32_t by_phase = (ps * 1000000u) / (2u * (13u * nbt - ts2));
    return (by_sjw < by_phase) ? by_sjw : by_phase;
}

int gear_bxcan_compute_timing(uint32_t pclk_hz, uint32_t bitrate, uint32_t sample_permille,
                              uint32_t min_tolerance_ppm, gear_bxcan_timing_t *out)
{
    if ((out == 0) || (bitrate == 0u) || (bitrate > 1000000u) || (sample_permille == 0u) ||
        (sample_permille >= 1000u)) {
        return -GEAR_BXCAN_EINVAL;
    }
    bool found = false;
    gear_bxcan_timing_t best = {0u, 0u, 0u, 0u};
    uint32_t best_err = UINT32_MAX;
    for (uint32_t ntq = 25u; ntq >= 8u; ntq--) {
        uint32_t per_bit = bitrate * ntq; /* <= 1 Mbit/s * 25: no overflow */
        if ((pclk_hz % per_bit) != 0u) {
            continue;
        }
        uint32_t prescaler = pclk_hz / per_bit;
        if ((prescaler < 1u) || (prescaler > 1024u)) {
            continue;
        }
        /* Sample point after sync (1 tq) + segment 1; segment 2 = rest, 2..8 tq. */
        for (uint32_t ts2 = 2u; ts2 <= 8u; ts2++) {
            uint32_t ts1 = ntq - 1u - ts2;
            if ((ts1 < 1u) || (ts1 > 16u)) {
                continue;
            }
            const uint32_t sjw = (ts2 < SJW_MAX_TQ) ? ts2 : SJW_MAX_TQ;
            const gear_bxcan_timing_t t = {(uint16_t)(prescaler - 1u), (uint8_t)(ts1 - 1u), (uint8_t)(ts2 - 1u),
                                           (uint8_t)(sjw - 1u)};
            if (gear_bxcan_tolerance_ppm(&t) < min_tolerance_ppm) {
                continue;
            }
            uint32_t sp = (1000u * (1u + ts1)) / ntq;
            uint32_t err = (sp > sample_permille) ? (sp - sample_permille) : (sample_permille - sp);
            if (err < best_err) { /* strict: on a tie the larger ntq, found first, stays */
                best_err = err;
                best = t;
                found = true;
            }
        }
    }
    if (!found) {
        return -GEAR_BXCAN_EINVAL;
    }
    *out = best;
    return 0;
}

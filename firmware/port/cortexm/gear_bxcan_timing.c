/* bxCAN bit-timing search (RM0090 32.7.7 "Bit timing", Figure 346; CAN_BTR in 32.9.2).
 * Separate from gear_bxcan.c so the host can test it (tests/test_arm_bxcan_timing.py). */
#include "gear_bxcan.h"

int gear_bxcan_compute_timing(uint32_t pclk_hz, uint32_t bitrate, uint32_t sample_permille,
                              gear_bxcan_timing_t *out)
{
    if ((out == 0) || (bitrate == 0u) || (sample_permille == 0u) || (sample_permille >= 1000u)) {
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
            uint32_t sp = (1000u * (1u + ts1)) / ntq;
            uint32_t err = (sp > sample_permille) ? (sp - sample_permille) : (sample_permille - sp);
            if (err < best_err) { /* strict: on a tie the larger ntq, found first, stays */
                best_err = err;
                best.brp = (uint16_t)(prescaler - 1u);
                best.ts1 = (uint8_t)(ts1 - 1u);
                best.ts2 = (uint8_t)(ts2 - 1u);
                best.sjw = 0u;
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

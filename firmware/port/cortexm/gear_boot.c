/* Start-up of the STM32 application images, see gear_boot.h. */
#include "gear_boot.h"

#include "gear_board.h"
#include "gear_iwdg.h"
#include "gear_stm32_regs.h"

#define CAN_RX_PIN 8u /* PB8 */
#define CAN_TX_PIN 9u /* PB9 */
#define CAN_PINS_2BIT_MASK (GPIO_2BIT_MASK(CAN_RX_PIN) | GPIO_2BIT_MASK(CAN_TX_PIN))

/* PB8/PB9 to the bxCAN alternate function (RM0090 8.3.2 / RM0091 9.3.2; MODER, OSPEEDR, PUPDR
 * and AFRH in RM0090 8.4.1, 8.4.3, 8.4.4, 8.4.10): the alternate function is selected in AFRH
 * first, then the pins are switched to alternate-function mode in MODER, so they never drive the
 * line with another function (AF0 at reset). */
static void can_pins_and_clock(void)
{
#if defined(GEAR_BOARD_STM32F405)
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOBEN;
#else
    RCC_AHBENR |= RCC_AHBENR_GPIOBEN;
#endif
    RCC_APB1ENR |= RCC_APB1ENR_CAN1EN;
    GPIO_AFRH(GPIOB_BASE) = (GPIO_AFRH(GPIOB_BASE) & ~(GPIO_AFRH_MASK(CAN_RX_PIN) | GPIO_AFRH_MASK(CAN_TX_PIN))) |
                            GPIO_AFRH_AF(CAN_RX_PIN, GEAR_BOARD_CAN_PIN_AF) | GPIO_AFRH_AF(CAN_TX_PIN, GEAR_BOARD_CAN_PIN_AF);
    GPIO_OSPEEDR(GPIOB_BASE) |= GPIO_2BIT(CAN_RX_PIN, GPIO_SPEED_HIGH) | GPIO_2BIT(CAN_TX_PIN, GPIO_SPEED_HIGH);
    GPIO_PUPDR(GPIOB_BASE) = (GPIO_PUPDR(GPIOB_BASE) & ~GPIO_2BIT_MASK(CAN_RX_PIN)) |
                             GPIO_2BIT(CAN_RX_PIN, GPIO_PULL_UP); /* RX recessive without a transceiver */
    GPIO_MODER(GPIOB_BASE) = (GPIO_MODER(GPIOB_BASE) & ~CAN_PINS_2BIT_MASK) | GPIO_2BIT(CAN_RX_PIN, GPIO_MODE_AF) |
                             GPIO_2BIT(CAN_TX_PIN, GPIO_MODE_AF);
}

int gear_boot(gear_boot_t *b, const uint16_t *rx_ids, uint8_t rx_id_count)
{
    if ((b == 0) || (rx_ids == 0) || (rx_id_count == 0u) || (rx_id_count > GEAR_BXCAN_RX_IDS_MAX)) {
        return -GEAR_BXCAN_EINVAL;
    }
    b->clock_rc = 0;
    b->can_rc = 0;
    b->can_tries = 0u;
    if (gear_iwdg_start(GEAR_IWDG_TIMEOUT_MS, GEAR_BOARD_LSI_HZ) != 0) {
        return -GEAR_IWDG_EINVAL; /* cannot happen with the checked constants */
    }
    b->clock_rc = gear_clock_init(GEAR_BOARD_CLOCK, &b->clock);
    gear_iwdg_refresh();
    if (b->clock_rc != 0) {
        return b->clock_rc;
    }
    can_pins_and_clock();
    gear_bxcan_cfg_t cfg = {
        .pclk_hz = b->clock.can_pclk_hz,
        .core_hz = b->clock.core_hz,
        .bitrate = GEAR_BOOT_BITRATE,
        .sample_permille = GEAR_BOOT_SAMPLE_PERMILLE,
        .min_tolerance_ppm =
            (b->clock.source == GEAR_CLOCK_HSI) ? GEAR_BOOT_HSI_TOLERANCE_PPM : GEAR_BOOT_HSE_TOLERANCE_PPM,
        .rx_ids = {0u, 0u, 0u, 0u},
        .rx_id_count = rx_id_count,
        .loopback = false,
    };
    for (uint32_t i = 0u; i < rx_id_count; i++) {
        cfg.rx_ids[i] = rx_ids[i];
    }
    (void)gear_bxcan_compute_timing(cfg.pclk_hz, cfg.bitrate, cfg.sample_permille, cfg.min_tolerance_ppm,
                                    &b->can_timing); /* for the record; gear_bxcan_init checks it */
    do {
        b->can_tries++;
        b->can_rc = gear_bxcan_init(&cfg);
        gear_iwdg_refresh();
    } while ((b->can_rc == -GEAR_BXCAN_ETIMEOUT) && (b->can_tries < GEAR_BOOT_CAN_TRIES));
    return b->can_rc;
}

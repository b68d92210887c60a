/* STM32 peripheral registers used by the port, written from the reference manuals (no vendor
 * HAL): RM0090 Rev 19 (STM32F405/407/415/417/42x/43x) and RM0091 Rev 10 (STM32F0x1/x2/x8).
 * Sections followed are named at each block. Only what the port touches is defined, and every
 * base, offset and bit field the port uses is a name here (no bare numbers in the .c files):
 * tests/test_cortexm_svd.py checks each one against ST's SVD files (STM32F40x.svd, STM32F072x.svd
 * of the PyPI package cmsis-svd 0.4). */
#ifndef GEAR_STM32_REGS_H
#define GEAR_STM32_REGS_H

#include "gear_cm_regs.h"

/* ---- bxCAN: identical register map on both families (RM0090 32.9, RM0091 29.9) ---- */
#define CAN1_BASE 0x40006400u /* RM0090 2.3 Table 1 / RM0091 2.2.2 Table 1 */
#define CAN_MCR(b) GEAR_REG32((b) + 0x000u)
#define CAN_MSR(b) GEAR_REG32((b) + 0x004u)
#define CAN_TSR(b) GEAR_REG32((b) + 0x008u)
#define CAN_RF0R(b) GEAR_REG32((b) + 0x00Cu)
#define CAN_IER(b) GEAR_REG32((b) + 0x014u)
#define CAN_ESR(b) GEAR_REG32((b) + 0x018u)
#define CAN_BTR(b) GEAR_REG32((b) + 0x01Cu)
#define CAN_TIR(b, m) GEAR_REG32((b) + 0x180u + 0x10u * (m))
#define CAN_TDTR(b, m) GEAR_REG32((b) + 0x184u + 0x10u * (m))
#define CAN_TDLR(b, m) GEAR_REG32((b) + 0x188u + 0x10u * (m))
#define CAN_TDHR(b, m) GEAR_REG32((b) + 0x18Cu + 0x10u * (m))
#define CAN_RI0R(b) GEAR_REG32((b) + 0x1B0u)
#define CAN_RDT0R(b) GEAR_REG32((b) + 0x1B4u)
#define CAN_RDL0R(b) GEAR_REG32((b) + 0x1B8u)
#define CAN_RDH0R(b) GEAR_REG32((b) + 0x1BCu)
#define CAN_FMR(b) GEAR_REG32((b) + 0x200u)
#define CAN_FM1R(b) GEAR_REG32((b) + 0x204u)
#define CAN_FS1R(b) GEAR_REG32((b) + 0x20Cu)
#define CAN_FFA1R(b) GEAR_REG32((b) + 0x214u)
#define CAN_FA1R(b) GEAR_REG32((b) + 0x21Cu)
#define CAN_FR1(b, n) GEAR_REG32((b) + 0x240u + 8u * (n))
#define CAN_FR2(b, n) GEAR_REG32((b) + 0x244u + 8u * (n))

#define CAN_MCR_INRQ (1u << 0)
#define CAN_MCR_SLEEP (1u << 1)
#define CAN_MCR_TXFP (1u << 2) /* transmit in request order, not by identifier */
#define CAN_MCR_RFLM (1u << 3) /* left 0: on a FIFO overrun the newest frame replaces the last stored */
#define CAN_MCR_ABOM (1u << 6) /* automatic bus-off recovery */
#define CAN_MCR_RESET (1u << 15) /* master reset: back to sleep mode, every register at its reset value */
#define CAN_MSR_INAK (1u << 0)
#define CAN_MSR_SLAK (1u << 1)
#define CAN_MSR_ERRI (1u << 2) /* rc_w1: an error status change (with the IER error enables) */
#define CAN_TSR_CODE_SHIFT 24u
#define CAN_TSR_CODE_MASK (3u << 24)
#define CAN_TSR_TME_MASK (7u << 26) /* TME0..TME2 */
#define CAN_RF0R_FMP0_MASK 3u
#define CAN_RF0R_FOVR0 (1u << 4)
#define CAN_RF0R_RFOM0 (1u << 5)
#define CAN_IER_FMPIE0 (1u << 1)
#define CAN_IER_FOVIE0 (1u << 3)
#define CAN_IER_EWGIE (1u << 8)
#define CAN_IER_EPVIE (1u << 9)
#define CAN_IER_BOFIE (1u << 10)
#define CAN_IER_LECIE (1u << 11)
#define CAN_IER_ERRIE (1u << 15)
#define CAN_ESR_EWGF (1u << 0)
#define CAN_ESR_EPVF (1u << 1)
#define CAN_ESR_BOFF (1u << 2)
#define CAN_ESR_LEC_SHIFT 4u
#define CAN_ESR_LEC_MASK (7u << 4)
#define CAN_ESR_LEC_SOFTWARE 7u /* the code software writes to see the next hardware update */
#define CAN_BTR_BRP_SHIFT 0u
#define CAN_BTR_TS1_SHIFT 16u
#define CAN_BTR_TS2_SHIFT 20u
#define CAN_BTR_SJW_SHIFT 24u
#define CAN_BTR_LBKM (1u << 30)
#define CAN_BTR_SILM (1u << 31)
#define CAN_TIR_TXRQ (1u << 0)
#define CAN_TIR_STID_SHIFT 21u
#define CAN_TDTR_DLC_MASK 0xFu
#define CAN_RIR_RTR (1u << 1)
#define CAN_RIR_IDE (1u << 2)
#define CAN_RIR_STID_SHIFT 21u
#define CAN_RDTR_DLC_MASK 0xFu
#define CAN_FMR_FINIT (1u << 0)
#define CAN_FILTER_BANK0 (1u << 0) /* FM1R, FS1R, FFA1R, FA1R: bit n = filter bank n */
/* 16-bit filter format (RM0090 32.7.4 Figure 342): STID[10:0] in bits 15..5, RTR bit 4, IDE bit 3 */
#define CAN_FILTER16_STID_SHIFT 5u

/* ---- IWDG: same on both families (RM0090 21.4, RM0091 chapter "Independent watchdog (IWDG)") ---- */
#define IWDG_BASE 0x40003000u
#define IWDG_KR GEAR_REG32(IWDG_BASE + 0x00u)
#define IWDG_PR GEAR_REG32(IWDG_BASE + 0x04u)
#define IWDG_RLR GEAR_REG32(IWDG_BASE + 0x08u)
#define IWDG_SR GEAR_REG32(IWDG_BASE + 0x0Cu)
#define IWDG_KEY_RELOAD 0xAAAAu
#define IWDG_KEY_UNLOCK 0x5555u
#define IWDG_KEY_START 0xCCCCu
#define IWDG_PR_MAX 6u         /* PR[2:0]: /4 << PR, 6 and 7 both /256 */
#define IWDG_RLR_MAX 0xFFFu    /* RL[11:0] */
#define IWDG_SR_PVU_RVU 3u     /* PVU | RVU: an update still crossing into the LSI domain */

/* ---- RCC bits with the same position on both families ---- */
#define RCC_CR_HSION (1u << 0)
#define RCC_CR_HSIRDY (1u << 1)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_HSEBYP (1u << 18) /* HSE from an external clock on OSC_IN; written while HSEON = 0 */
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_CFGR_SW_MASK 3u
#define RCC_CFGR_SW_HSI 0u
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_APB1ENR_CAN1EN (1u << 25) /* CAN1EN on STM32F4, CANEN on STM32F0 */
#define RCC_APB1ENR_PWREN (1u << 28)

#if defined(GEAR_BOARD_STM32F405)
/* ---- RCC, RM0090 7.3 (RCC registers for STM32F405xx/07xx) ---- */
#define RCC_BASE 0x40023800u
#define RCC_CR GEAR_REG32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR GEAR_REG32(RCC_BASE + 0x04u)
#define RCC_CFGR GEAR_REG32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR GEAR_REG32(RCC_BASE + 0x30u)
#define RCC_APB1ENR GEAR_REG32(RCC_BASE + 0x40u)
/* PLLM[5:0], PLLN[14:6], PLLP[17:16], PLLSRC[22], PLLQ[27:24]; the other bits are reserved, kept */
#define RCC_PLLCFGR_PLLM_SHIFT 0u
#define RCC_PLLCFGR_PLLN_SHIFT 6u
#define RCC_PLLCFGR_PLLP_SHIFT 16u
#define RCC_PLLCFGR_PLLQ_SHIFT 24u
#define RCC_PLLCFGR_FIELDS_MASK 0x0F437FFFu /* PLLM | PLLN | PLLP | PLLSRC | PLLQ */
#define RCC_PLLCFGR_PLLSRC_HSE (1u << 22)   /* 0: HSI */
#define RCC_CFGR_HPRE_MASK (0xFu << 4)
#define RCC_CFGR_PPRE1_MASK (7u << 10)
#define RCC_CFGR_PPRE2_MASK (7u << 13)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_AHB1ENR_GPIOBEN (1u << 1)

/* ---- PWR, RM0090 5.4.1 PWR_CR: VOS = scale 1 for 168 MHz ---- */
#define PWR_BASE 0x40007000u
#define PWR_CR GEAR_REG32(PWR_BASE + 0x00u)
#define PWR_CR_VOS (1u << 14) /* STM32F40x.svd does not describe VOS (a test notes it) */

/* ---- Flash interface, RM0090 3.9.1 FLASH_ACR; 3.5.1 Table 10: 5 wait states at 168 MHz, 2.7-3.6 V ---- */
#define FLASH_BASE_R 0x40023C00u
#define FLASH_ACR GEAR_REG32(FLASH_BASE_R + 0x00u)
#define FLASH_ACR_LATENCY_MASK 7u /* LATENCY[2:0] on STM32F405/407 (4 bits only on F42x/43x) */
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)

/* ---- GPIO, RM0090 8.4 ---- */
#define GPIOB_BASE 0x40020400u

#elif defined(GEAR_BOARD_STM32F072)
/* ---- RCC, RM0091 7.4 ---- */
#define RCC_BASE 0x40021000u
#define RCC_CR GEAR_REG32(RCC_BASE + 0x00u)
#define RCC_CFGR GEAR_REG32(RCC_BASE + 0x04u)
#define RCC_AHBENR GEAR_REG32(RCC_BASE + 0x14u)
#define RCC_APB1ENR GEAR_REG32(RCC_BASE + 0x1Cu)
#define RCC_CFGR2 GEAR_REG32(RCC_BASE + 0x2Cu)
#define RCC_CFGR_HPRE_MASK (0xFu << 4)
#define RCC_CFGR_PPRE_MASK (7u << 8)
#define RCC_CFGR_PLLSRC_MASK (3u << 15)
#define RCC_CFGR_PLLSRC_HSI_DIV2 (0u << 15)
#define RCC_CFGR_PLLSRC_HSE_PREDIV (2u << 15)
#define RCC_CFGR_PLLMUL_SHIFT 18u
#define RCC_CFGR_PLLMUL_MASK (0xFu << 18)
#define RCC_CFGR2_PREDIV_MASK 0xFu /* PREDIV[3:0]: /1 .. /16 */
#define RCC_AHBENR_GPIOBEN (1u << 18) /* IOPBEN */

/* ---- Flash, RM0091 3.5.1 FLASH_ACR: 1 wait state above 24 MHz ---- */
#define FLASH_BASE_R 0x40022000u
#define FLASH_ACR GEAR_REG32(FLASH_BASE_R + 0x00u)
#define FLASH_ACR_LATENCY_MASK 7u
#define FLASH_ACR_PRFTBE (1u << 4)

/* ---- GPIO, RM0091 9.4 ---- */
#define GPIOB_BASE 0x48000400u
#endif

#if defined(GPIOB_BASE)
#define GPIO_MODER(b) GEAR_REG32((b) + 0x00u)
#define GPIO_OSPEEDR(b) GEAR_REG32((b) + 0x08u)
#define GPIO_PUPDR(b) GEAR_REG32((b) + 0x0Cu)
#define GPIO_AFRH(b) GEAR_REG32((b) + 0x24u)
/* Two bits per pin in MODER, OSPEEDR, PUPDR; four per pin of 8..15 in AFRH. */
#define GPIO_2BIT_MASK(pin) (3u << (2u * (pin)))
#define GPIO_2BIT(pin, v) ((uint32_t)(v) << (2u * (pin)))
#define GPIO_AFRH_MASK(pin) (0xFu << (4u * ((pin) - 8u)))
#define GPIO_AFRH_AF(pin, af) ((uint32_t)(af) << (4u * ((pin) - 8u)))
#define GPIO_MODE_AF 2u
#define GPIO_SPEED_HIGH 3u
#define GPIO_PULL_UP 1u
#endif

#endif /* GEAR_STM32_REGS_H */

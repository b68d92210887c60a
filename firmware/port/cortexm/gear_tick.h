/* The 100 Hz time base of the application images: SysTick (ARMv7-M ARM B3.3, PM0214 4.5;
 * ARMv6-M B3.3 on Cortex-M0) clocked from the core clock, with deadline monitoring.
 *
 * The SysTick interrupt only counts periods. The main loop waits for the next period, then runs
 * the application step between gear_tick_begin() and gear_tick_end(); gear_tick_end() measures
 * the step in microseconds from the SysTick counter, flags a deadline miss when it took longer
 * than deadline_us, and counts periods that passed without a step (overruns). Counters only
 * increase. Resolution: one core clock; the clock read is O(1). */
#ifndef GEAR_TICK_H
#define GEAR_TICK_H

#include <stdbool.h>
#include <stdint.h>

#define GEAR_TICK_EINVAL 1

typedef struct {
    uint32_t core_hz;     /* SysTick input = core clock */
    uint32_t period_us;   /* 10000 for 100 Hz */
    uint32_t deadline_us; /* a step longer than this is a deadline miss (<= period_us) */
} gear_tick_cfg_t;

typedef struct {
    uint32_t periods;         /* SysTick periods since start */
    uint32_t steps;           /* steps completed */
    uint32_t deadline_misses; /* steps longer than deadline_us */
    uint32_t overruns;        /* periods skipped because a step was still running */
    uint32_t last_us;         /* duration of the last step */
    uint32_t max_us;          /* longest step */
} gear_tick_stats_t;

/* Validates cfg (core_hz / 1e6 * period_us must fit the 24-bit SysTick reload), starts SysTick
 * with its interrupt at the lowest priority. Returns 0 or -GEAR_TICK_EINVAL. */
int gear_tick_start(const gear_tick_cfg_t *cfg);
/* Sleeps (WFI) until a period began that has not been served; returns the number of periods
 * that began since the last call (1 normally; more means overruns, already counted). */
uint32_t gear_tick_wait(void);
void gear_tick_begin(void);
/* Ends the step; returns true when it met the deadline. */
bool gear_tick_end(void);
void gear_tick_stats(gear_tick_stats_t *out);
/* Core cycles since gear_tick_start, modulo 2^32 (differences are valid for up to 25 s at 168 MHz);
 * O(1), callable from any priority. */
uint32_t gear_tick_now_cycles(void);

#endif /* GEAR_TICK_H */

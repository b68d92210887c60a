/* Processor-in-the-loop (PIL) image for QEMU mps2-an386 (Cortex-M4F) and microbit (nRF51, Cortex-M0,
 * fixed point): the application main of the
 * STM32 images (gear_app_main.c) in lock-step, with the CAN driver replaced by SLCAN over the
 * board's UART (gear_slcan.h implements gear_bxcan.h). Start-up, vector table, SysTick with deadline
 * monitoring, gear_app with codec, supervision and core are the same sources as on the chip.
 *
 * Lock-step (as gear_fw --mode lockstep, firmware/port/linux/gear_fw.c): every received frame is
 * handed to gear_app_on_frame as it comes and never steps; a SilTick frame (the DBC's SIL-only tick,
 * sent by the plant runner after each sample's frames) steps the application once when its CRC
 * holds and both its alive counter and its Tick are the last accepted tick's + 1 (the first one
 * sets them); a refused tick is counted (tick_rejected) and moves nothing. The application's clock
 * advances one period per step (virtual time), so a run is the same every time. At start one step
 * runs by itself: its torque frame (the safe 0) tells the host that the image listens.
 * SysTick keeps running at 100 Hz of the emulated clock: gear_tick measures each step against the
 * deadline (a miss is counted and reported in the status frame, as on the chip), and its periods
 * bound the silence of the host (GEAR_PIL_IDLE_PERIODS without a byte: the image reports and ends
 * with status 5). QEMU runs with -icount shift=0 (one instruction = 1 ns of emulated time).
 *
 * Instructions per application period: from the first byte after the previous step's last frame
 * to the last byte of this step's frames (the RX interrupts, SLCAN decoding and answers, the codec,
 * supervision, the controller, encoding and the UART writes), without the time spent asleep in WFI
 * waiting for the host's next byte. The sleep is entered with interrupts masked (PRIMASK) so that the
 * interrupt that ends it runs after the wake-up is timed and counts as work. Each sleep is timed by
 * SysTick (one count = 1e9 / GEAR_BOARD_CORE_HZ instructions), so a period's figure is exact within
 * one count per sleep (a sleep per received byte; the mean over many periods is unbiased). A period
 * in which a SysTick period began is left out of the figures (counted: periods_excluded): QEMU adds
 * the emulated time of a sleep (-icount sleep=on: the host's time) up to a timer's deadline at
 * once, and on some wake-ups after the guest has read the clock, which would count a whole
 * SysTick period of sleep as work; a period of ~10^4 instructions meets a SysTick boundary by its own
 * work with a probability of ~10^-3. For the same reason the SysTick clock read (gear_tick_now_cycles)
 * is seen a whole period off about once in 10^4..10^5 periods (a jump in emulated time between the
 * counter and the period count); a period or step measured at a whole SysTick period or more (or
 * below zero) cannot be work of this image (10 ms = 10^7 instructions), so it is left out too, and
 * such a step is counted as a clock glitch rather than reported as a deadline miss to the application
 * (gear_tick's own count, deadline_misses, still has it).
 * The application's part of a period (app_counts) is what a period costs on the chip with its CAN
 * peripheral, where a frame arrives whole: gear_app_on_frame for each received frame (E2E check,
 * supervision, decoding) and the step (gear_app_note_port, gear_app_tick: supervision, controller,
 * encoding of the torque and status frames), without the SLCAN line transport; it is timed in those
 * few segments (exact within one count per segment).
 *
 * The tuning: gear_fw's --gpc-* / --smc-* options (firmware/app/gear_app_opts.h, the same table, the
 * same exact conversion and range checks) from the semihosting command line (sil/bus/pil.py passes
 * them as QEMU's -semihosting-config arg=...; the first word is the program's name). The image writes
 * them as it got them ("PIL TUNING ..."); a bad one ends it before the first step with one line
 * "PIL CONFIG <what, as gear_fw says it>" and status 2 (GEAR_PIL_EXIT_CONFIG).
 *
 * The run ends when the host closes the channel (SLCAN "C"): the image writes one line of figures on
 * the semihosting console ("PIL key=value ...", read by sil/bus/pil.py) and exits with status 0. A
 * fault (HardFault, NMI, an unexpected interrupt) writes "PIL FAULT" and exits with status 3. */
#include <stdint.h>

#include "gear_app.h"
#include "gear_app_can.h"
#include "gear_app_opts.h"
#include "gear_board.h"
#include "gear_bxcan.h"
#include "gear_cm_regs.h"
#include "gear_semihost.h"
#include "gear_slcan.h"
#include "gear_startup.h"
#include "gear_tick.h"

#ifndef GEAR_PERIOD_US
#define GEAR_PERIOD_US 10000u /* 100 Hz */
#endif
#ifndef GEAR_DEADLINE_US
#define GEAR_DEADLINE_US 5000u
#endif
#ifndef GEAR_PIL_IDLE_PERIODS
#define GEAR_PIL_IDLE_PERIODS 3000u /* 30 s of emulated time without a byte from the host */
#endif
#if !defined(GEAR_BOARD_MPS2_AN386) && !defined(GEAR_BOARD_MICROBIT)
#error "the PIL image runs on QEMU mps2-an386 and microbit only"
#endif
#ifndef GEAR_PIL_CMDLINE_BYTES
#define GEAR_PIL_CMDLINE_BYTES 512u /* the semihosting command line, with its NUL */
#endif
#define GEAR_PIL_ARGS_MAX 48u /* words on it */
#define GEAR_PIL_EXIT_CONFIG 2u
#define GEAR_PIL_EXIT_FAULT 3u
#define GEAR_PIL_EXIT_SILENT 5u

static gear_app_t app;

/* The plant runner's SilTick sequence: the last accepted tick's alive counter and Tick. */
typedef struct {
    bool synced;
    uint8_t counter;
    uint16_t tick;
} tick_seq_t;

typedef struct {
    uint32_t ticks;         /* steps (the first one is the hello) */
    uint32_t stale_ticks;   /* steps without an accepted state frame since the previous one */
    uint32_t tick_rejected; /* SilTick frames that stepped nothing */
    uint32_t state_rx;
    uint32_t command_rx;
    uint32_t rejected_rx; /* frames gear_app_on_frame rejected */
    uint32_t tx_errors;
    uint32_t torque_tx; /* frames handed to the SLCAN driver */
    uint32_t status_tx;
    uint64_t period_counts_sum; /* SysTick counts of work per application period, summed */
    uint32_t period_counts_max;
    uint32_t step_counts_max; /* the step alone: tick accepted to its frames written */
    uint32_t periods_measured;
    uint32_t periods_excluded; /* a SysTick period began inside: the emulated clock jumped (see above) */
    uint64_t app_counts_sum;   /* the application's part of each measured period (see above), summed */
    uint32_t app_counts_max;
    uint32_t app_counts;       /* the current period's so far */
    uint32_t clock_glitches;   /* steps timed at a whole SysTick period or more, or below zero (see above) */
} pil_run_t;

static pil_run_t run;

/* " <prefix><key>=<v>" */
static void put_kv2(const char *prefix, const char *key, uint32_t v)
{
    gear_semihost_puts(" ");
    gear_semihost_puts(prefix);
    gear_semihost_puts(key);
    gear_semihost_puts("=");
    gear_semihost_put_u32(v);
}

static void put_kv(const char *key, uint32_t v) { put_kv2("", key, v); }

/* A supervisor's rejections by cause, as gear_fw's stats name them: " <prefix><cause>=<count>". */
static void put_causes(const char *prefix, const gear_sup_t *sup)
{
    static const char *const names[GEAR_REJ_COUNT] = {
        [GEAR_REJ_LENGTH] = "length", [GEAR_REJ_CRC] = "crc",     [GEAR_REJ_REPEAT] = "repeat",
        [GEAR_REJ_JUMP] = "jump",     [GEAR_REJ_RANGE] = "range", [GEAR_REJ_TIMEOUT] = "timeout",
    };
    for (uint32_t c = (uint32_t)GEAR_REJ_LENGTH; c < (uint32_t)GEAR_REJ_COUNT; c++) {
        put_kv2(prefix, names[c], sup->count[c]);
    }
}

/* One line of figures on the semihosting console (the host parses it). */
static void report(const char *reason)
{
    gear_slcan_counters_t s;
    gear_slcan_counters(&s);
    gear_tick_stats_t t;
    gear_tick_stats(&t);
    gear_semihost_puts("PIL board=" GEAR_BOARD_NAME);
    gear_semihost_puts(GEAR_FIXED_POINT ? " numeric=fixed" : " numeric=float");
    gear_semihost_puts(" reason=");
    gear_semihost_puts(reason);
    put_kv("ticks", run.ticks);
    put_kv("stale_ticks", run.stale_ticks);
    put_kv("tick_rejected", run.tick_rejected);
    put_kv("state_rx", run.state_rx);
    put_kv("command_rx", run.command_rx);
    put_kv("rejected_rx", run.rejected_rx);
    put_kv("tx_errors", run.tx_errors);
    put_kv("torque_tx", run.torque_tx);
    put_kv("status_tx", run.status_tx);
    put_kv("lines", s.lines);
    put_kv("frames", s.frames);
    put_kv("filtered", s.filtered);
    put_kv("commands", s.commands);
    put_kv("malformed", s.malformed);
    put_kv("too_long", s.too_long);
    put_kv("uart_overruns", s.uart_overruns);
    put_kv("ring_drops", s.ring_drops);
    put_kv("lost_lines", s.lost_lines);
    put_kv("rx_bytes", s.rx_bytes);
    put_kv("tx_bytes", s.tx_bytes);
    put_kv("systick_periods", t.periods);
    put_kv("steps_timed", t.steps);
    put_kv("deadline_misses", t.deadline_misses);
    put_kv("step_max_us", t.max_us);
    put_kv("periods_measured", run.periods_measured);
    put_kv("periods_excluded", run.periods_excluded);
    put_kv("clock_glitches", run.clock_glitches);
    put_kv("app_counts_sum_lo", (uint32_t)run.app_counts_sum);
    put_kv("app_counts_sum_hi", (uint32_t)(run.app_counts_sum >> 32));
    put_kv("app_counts_max", run.app_counts_max);
    put_kv("period_counts_sum_lo", (uint32_t)run.period_counts_sum);
    put_kv("period_counts_sum_hi", (uint32_t)(run.period_counts_sum >> 32));
    put_kv("period_counts_max", run.period_counts_max);
    put_kv("step_counts_max", run.step_counts_max);
    put_kv("ns_per_count_x2", (uint32_t)(2000000000u / GEAR_BOARD_CORE_HZ));
    put_kv("state_accepted", app.state_sup.accepted);
    put_kv("state_timeouts", app.state_sup.count[GEAR_REJ_TIMEOUT]);
    put_kv("command_accepted", app.cmd_sup.accepted);
    put_kv("state_overruns", app.state_overruns);
    put_kv("controller_faults", app.controller_faults);
    put_kv("unknown_id_frames", app.unknown_id_frames);
    put_kv("app_deadline_misses", app.deadline_misses);
    put_causes("state_rej_", &app.state_sup);
    put_causes("command_rej_", &app.cmd_sup);
    put_kv("stack_used", gear_stack_used_bytes());
    put_kv("stack_size", gear_stack_size_bytes());
    gear_semihost_puts("\n");
}

__attribute__((noreturn)) void gear_port_fault(uint32_t exception_number)
{
    gear_irq_disable();
    gear_semihost_puts("PIL FAULT exception=");
    gear_semihost_put_u32(exception_number);
    gear_semihost_puts("\n");
    report("fault");
    gear_semihost_exit(GEAR_PIL_EXIT_FAULT);
}

/* The UART's RX and overrun interrupts sit in the bxCAN vectors' places (gear_board.h, GEAR_PIL). */
void gear_isr_can_rx0(void) { gear_bxcan_isr(); }
void gear_isr_can_sce(void) { gear_bxcan_isr(); }

static void send(const gear_app_frame_t *f)
{
    if (gear_app_can_send(f) != 0) {
        run.tx_errors++;
    }
}

/* Whether a SilTick frame steps (see the file comment); a refused one changes nothing. */
static bool tick_accept(tick_seq_t *seq, const gear_bxcan_frame_t *fr)
{
    gear_can_sil_tick_t tick;
    if (gear_can_unpack_sil_tick(&tick, fr->data, fr->dlc) != 0) {
        return false;
    }
    if (seq->synced && ((tick.alive_counter != (uint8_t)((seq->counter + 1u) % GEAR_E2E_COUNTER_MOD)) ||
                        (tick.tick != (uint16_t)((seq->tick + 1u) % GEAR_E2E_SEQ_MOD)))) {
        return false;
    }
    *seq = (tick_seq_t){.synced = true, .counter = tick.alive_counter, .tick = tick.tick};
    return true;
}

/* One step at the next virtual time, its frames out, timed against the deadline. */
static void step(uint64_t *vclock_us)
{
    gear_tick_begin();
    const bool fresh = app.state_sup.fresh;
    *vclock_us += GEAR_PERIOD_US;
    const uint32_t t0 = gear_tick_now_cycles();
    gear_app_can_note_port(&app, GEAR_CLOCK_SRC_HOST, false); /* the emulator's clock */
    gear_app_out_t out;
    int n = gear_app_tick(&app, *vclock_us, &out);
    run.app_counts += gear_tick_now_cycles() - t0;
    if (n >= 1) {
        send(&out.torque);
        run.torque_tx++;
        if (out.status_valid) {
            send(&out.status);
            run.status_tx++;
        }
    }
    bool met = gear_tick_end();
    gear_tick_stats_t st;
    gear_tick_stats(&st);
    const bool glitch = st.last_us >= GEAR_PERIOD_US;
    run.clock_glitches += glitch ? 1u : 0u;
    gear_app_note_timing(&app, glitch ? 0u : st.last_us, !met && !glitch);
    run.ticks++;
    run.stale_ticks += fresh ? 0u : 1u;
}

/* A refused configuration: one line, then status 2 (see the file comment). */
__attribute__((noreturn)) static void config_refused(const gear_app_opt_error_t *err)
{
    char lo[16];
    char hi[16];
    gear_semihost_puts("PIL CONFIG ");
    if (err == NULL) {
        gear_semihost_puts("the semihosting command line cannot be read (longer than ");
        gear_semihost_put_u32(GEAR_PIL_CMDLINE_BYTES - 1u);
        gear_semihost_puts(" bytes, or more than ");
        gear_semihost_put_u32(GEAR_PIL_ARGS_MAX - 1u);
        gear_semihost_puts(" words?)");
    } else if (err->code == -GEAR_APP_OPT_ECONFIG) {
        /* as gear_fw reports gear_ctrl_cfg_check's issue */
        (void)gear_app_opt_format_g(err->issue.value, lo, sizeof lo);
        gear_semihost_puts(err->issue.param != NULL ? err->issue.param : "the configuration");
        gear_semihost_puts(" = ");
        gear_semihost_puts(lo);
        (void)gear_app_opt_format_g(err->issue.min, lo, sizeof lo);
        (void)gear_app_opt_format_g(err->issue.max, hi, sizeof hi);
        gear_semihost_puts(", allowed [");
        gear_semihost_puts(lo);
        gear_semihost_puts(", ");
        gear_semihost_puts(hi);
        gear_semihost_puts("] (");
        gear_semihost_puts(err->issue.why != NULL ? err->issue.why : "");
        gear_semihost_puts(")");
    } else if (err->code == -GEAR_APP_OPT_ERANGE) {
        /* gear_fw's words: "--gpc-lambda 0: not a number in [1e-12, 1e+06]" */
        (void)gear_app_opt_format_g(err->opt->min, lo, sizeof lo);
        (void)gear_app_opt_format_g(err->opt->max, hi, sizeof hi);
        gear_semihost_puts("--");
        gear_semihost_puts(err->opt->name);
        gear_semihost_puts(" ");
        gear_semihost_puts(err->value);
        gear_semihost_puts(err->opt->kind == GEAR_APP_OPT_UINT ? ": not an integer in [" : ": not a number in [");
        gear_semihost_puts(lo);
        gear_semihost_puts(", ");
        gear_semihost_puts(hi);
        gear_semihost_puts("]");
    } else if (err->code == -GEAR_APP_OPT_EVALUE) {
        gear_semihost_puts("--");
        gear_semihost_puts(err->opt->name);
        gear_semihost_puts(" needs a value");
    } else {
        gear_semihost_puts("unknown option ");
        gear_semihost_puts(err->arg);
        gear_semihost_puts(" (the PIL image takes gear_fw's tuning options --gpc-* and --smc-*)");
    }
    gear_semihost_puts("\n");
    gear_semihost_exit(GEAR_PIL_EXIT_CONFIG);
}

/* The default tuning with the command line's options applied (see the file comment). */
static void tuning_from_cmdline(gear_app_cfg_t *cfg)
{
    static char line[GEAR_PIL_CMDLINE_BYTES];
    static const char *argv[GEAR_PIL_ARGS_MAX];
    if (gear_semihost_cmdline(line, sizeof line) < 0) {
        config_refused(NULL);
    }
    int argc = 0; /* split at blanks, in place */
    for (char *p = line; *p != '\0';) {
        while (*p == ' ') {
            *p++ = '\0';
        }
        if (*p == '\0') {
            break;
        }
        if (argc == (int)GEAR_PIL_ARGS_MAX) {
            config_refused(NULL);
        }
        argv[argc++] = p;
        while ((*p != ' ') && (*p != '\0')) {
            p++;
        }
    }
    gear_semihost_puts("PIL TUNING");
    for (int i = 1; i < argc; i++) {
        gear_semihost_puts(" ");
        gear_semihost_puts(argv[i]);
    }
    gear_semihost_puts(argc > 1 ? "\n" : " default\n");
    gear_app_opt_error_t err;
    if ((argc > 1) && (gear_app_opts_apply(cfg, argc - 1, &argv[1], &err) != 0)) {
        config_refused(&err);
    }
}

int main(void)
{
    gear_app_cfg_t cfg;
    gear_app_default_cfg(&cfg);
    tuning_from_cmdline(&cfg);
    if (gear_app_init(&app, &cfg) != 0) {
        gear_port_fault(0u);
    }
    const gear_bxcan_cfg_t can_cfg = {
        .pclk_hz = GEAR_BOARD_CORE_HZ,
        .core_hz = GEAR_BOARD_CORE_HZ,
        .bitrate = 500000u,
        .sample_permille = 875u,
        .min_tolerance_ppm = 0u,
        .rx_ids = {GEAR_CAN_ID_PLANT_STATE, GEAR_CAN_ID_COMMAND, GEAR_CAN_ID_SIL_TICK, 0u},
        .rx_id_count = 3u,
        .loopback = false,
    };
    if (gear_bxcan_init(&can_cfg) != 0) {
        gear_port_fault(0u);
    }
    /* UART reception preempts the step (priority 0x40 vs SysTick 0xFF), as CAN RX0 on the chip. */
    gear_app_can_irq_enable();
    const gear_tick_cfg_t tick_cfg = {GEAR_BOARD_CORE_HZ, GEAR_PERIOD_US, GEAR_DEADLINE_US};
    if (gear_tick_start(&tick_cfg) != 0) {
        gear_port_fault(0u);
    }

    uint64_t vclock_us = 0u;
    tick_seq_t seq = {.synced = false, .counter = 0u, .tick = 0u};
    /* The hello at the first SysTick period: from then on gear_tick's clock reads are monotonic (the
     * counter starts at 0 and reloads on its first count, before it counts down). */
    (void)gear_tick_wait();
    step(&vclock_us); /* the hello */
    run.app_counts = 0u;
    uint32_t period_start = gear_tick_now_cycles();
    uint32_t idle_counts = 0u;
    gear_tick_stats_t ts;
    gear_tick_stats(&ts);
    uint32_t period_systick = ts.periods;
    uint32_t last_rx_period = ts.periods;
    uint32_t last_rx_bytes = gear_slcan_rx_bytes();
    for (;;) {
        gear_irq_disable();
        if (!gear_slcan_rx_pending()) {
            const uint32_t t0 = gear_tick_now_cycles();
            gear_wfi(); /* wakes on a pending interrupt even while masked */
            idle_counts += gear_tick_now_cycles() - t0;
        }
        gear_irq_enable(); /* the pending interrupt runs here, counted as work */
        gear_bxcan_frame_t rx;
        while (gear_bxcan_receive(&rx)) {
            if (rx.id == GEAR_CAN_ID_SIL_TICK) {
                if (!tick_accept(&seq, &rx)) {
                    run.tick_rejected++;
                    continue;
                }
                const uint32_t step_start = gear_tick_now_cycles();
                step(&vclock_us);
                const uint32_t end = gear_tick_now_cycles();
                const uint32_t step_counts = end - step_start;
                const uint32_t period_counts = end - period_start - idle_counts;
                gear_tick_stats(&ts);
                const uint32_t one_period = GEAR_BOARD_CORE_HZ / (1000000u / GEAR_PERIOD_US);
                if ((ts.periods != period_systick) || (period_counts >= one_period) ||
                    (run.app_counts >= one_period) || (step_counts >= one_period)) {
                    run.periods_excluded++;
                } else {
                    run.app_counts_sum += run.app_counts;
                    run.app_counts_max = run.app_counts > run.app_counts_max ? run.app_counts : run.app_counts_max;
                    run.step_counts_max = step_counts > run.step_counts_max ? step_counts : run.step_counts_max;
                    run.period_counts_max =
                        period_counts > run.period_counts_max ? period_counts : run.period_counts_max;
                    run.period_counts_sum += period_counts;
                    run.periods_measured++;
                }
                period_start = gear_tick_now_cycles();
                period_systick = ts.periods;
                idle_counts = 0u;
                run.app_counts = 0u;
                continue;
            }
            const uint32_t t0 = gear_tick_now_cycles();
            int rc = gear_app_on_frame(&app, rx.id, rx.data, rx.dlc, vclock_us);
            run.app_counts += gear_tick_now_cycles() - t0;
            run.rejected_rx += rc < 0 ? 1u : 0u;
            run.state_rx += rx.id == GEAR_CAN_ID_PLANT_STATE ? 1u : 0u;
            run.command_rx += rx.id == GEAR_CAN_ID_COMMAND ? 1u : 0u;
        }
        gear_tick_stats(&ts);
        const uint32_t rx_bytes = gear_slcan_rx_bytes();
        if (rx_bytes != last_rx_bytes) {
            last_rx_bytes = rx_bytes;
            last_rx_period = ts.periods;
        }
        if (gear_slcan_closed()) {
            report("closed");
            gear_semihost_exit(0u);
        }
        if (ts.periods - last_rx_period > GEAR_PIL_IDLE_PERIODS) {
            report("silent");
            gear_semihost_exit(GEAR_PIL_EXIT_SILENT);
        }
    }
}

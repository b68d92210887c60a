/*
 * gear_batch.h: the batch closed-loop kernel. One call runs one closed-loop scenario of the SIL rig
 * in C: the plant of eq. (11) (sil/model/plant.py's PlantKernel: RK4 or Euler: whole steps plus a shorter
 * last one, the input changing inside a sample), the actuator (sil/model/actuator.py: frame and DAC
 * quantisation, saturation, deadband, transport delay, hysteresis, first- or second-order driver,
 * piecewise means over `pieces` intervals cut at every delayed-command edge), a timing model, and the
 * firmware core unchanged (gear_ctrl_init / gear_ctrl_step / gear_ctrl_set_mode), fed as
 * firmware/app/gear_app.c feeds it: x, y rounded to CAN counts, the last torque sent as u_applied,
 * the torque clamped to +-4 (400000 counts), OFF until the command channel is OK and Enable is set.
 *
 * Bit for bit: every floating-point operation is the one the Python rig (sil/loop.py's OfflineLoop, i.e.
 * sil/model/plant.py and sil/model/actuator.py) performs, in the same order (C11 without FP contraction, SSE2
 * doubles, glibc's cos/exp/log as Python's math module uses), so a lock-step scenario reproduces the
 * Python loop's trajectory exactly and its torque count for count (tests/test_batch_kernel.py).
 * The only saving is bit-identical: a cos whose argument is the same double as one just computed is
 * reused (the end of one RK4 step is the start of the next).
 *
 * Timing model (deterministic given `seed`): the torque frame of sample k arrives `apply_offset`
 * after the sample starts plus a jitter drawn from a counter-based generator (SplitMix64 of seed,
 * stream and k, so a perturbed copy of the loop sees the same draws): none, uniform on
 * [0, jitter_tau), or exponential with mean jitter_tau; or replayed from a latency trace
 * (`latency_tau[(latency_start + k) % latency_n]`, NaN = the frame never came). Every offset is
 * clipped to `offset_max_tau`. A lost torque frame (probability p_loss_torque per sample) never
 * reaches the actuator, which holds its target; the firmware does not know. A lost state frame
 * (p_loss_state) never reaches the firmware: the kernel mirrors gear_app's supervision of the state
 * channel (alive counter, so the frame after a loss is rejected as a JUMP; a stale tick holds the
 * last torque; timeout_ticks stale ticks in a row -> LOST, torque 0 and controller OFF; resume_frames
 * accepted frames -> OK and the controller restarts from cleared memory). The command channel
 * (GearCommand every 10 samples with Enable and the reference w of its time, OK from its second
 * frame, k = 10) is never lost.
 *
 * Figures per run (the last window [duration - window_tau, duration)): the largest Lyapunov exponent
 * by Benettin's method on the whole loop state (sil/loop.py's exponent_window: a perturbed copy
 * from align_tau before the window, d0, renormalised every renorm_tau; plant, actuator, controller
 * memory through gear_ctrl_memory_get/set, last torque), the orbit's half peak-to-peak of x and y,
 * RMS and peak of the commanded and the applied torque, the share of saturated samples, and the
 * counts of lost frames, rejections and timeouts over the whole run.
 *
 * Memory: everything lives in the caller's gear_batch_work_t (about 73 kB: two copies of the loop with
 * their command queues, and the per-sample buffers; no heap, no statics but one mutex), so runs in
 * several threads at once are independent. gear_ctrl_init is not reentrant
 * (the GPC design's workspace is static), so gear_batch_run holds a process-wide mutex around it.
 * Cost: bounded per sample (pieces + commands due in the sample); the whole run is
 * O(samples + window samples).
 */
#ifndef GEAR_BATCH_H
#define GEAR_BATCH_H

#include <stdbool.h>
#include <stdint.h>

#include "gear_ctrl.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Delayed commands in flight (delay + offset_max_tau <= 10.1 tau = 1010 samples fit). */
#define GEAR_BATCH_PENDING_MAX 1024u
/* Pieces per sample of the actuator output. */
#define GEAR_BATCH_PIECES_MAX 64u
/* Controller memory vector (gear_ctrl_memory_size) bound. */
#define GEAR_BATCH_MEMORY_MAX 128u
/* Steps of the reference schedule. */
#define GEAR_BATCH_REF_STEPS_MAX 8u

/* Error codes, returned negated; distinct from the core's GEAR_E* (1..4) and gear_app's (16). */
#define GEAR_BATCH_EINVAL 32    /* a configuration value is out of range (the result says which) */
#define GEAR_BATCH_ECTRL 33     /* gear_ctrl_init refused the controller configuration */
#define GEAR_BATCH_EDIVERGED 34 /* the plant state left |x|, |y| < 1e6 or became non-finite */
#define GEAR_BATCH_EMODEL 35    /* an input change fell outside its sample (the Python rig raises too) */
#define GEAR_BATCH_EOVERFLOW 36 /* more than GEAR_BATCH_PENDING_MAX commands in flight */

typedef enum { GEAR_BATCH_RK4 = 0, GEAR_BATCH_EULER = 1 } gear_batch_method_t;
typedef enum { GEAR_BATCH_FIRST_ORDER = 0, GEAR_BATCH_SECOND_ORDER = 1 } gear_batch_dynamics_t;
typedef enum {
    GEAR_BATCH_JITTER_NONE = 0,
    GEAR_BATCH_JITTER_UNIFORM = 1,     /* offset += jitter_tau * U[0, 1) */
    GEAR_BATCH_JITTER_EXPONENTIAL = 2, /* offset += -jitter_tau * log1p(-U): mean jitter_tau */
    GEAR_BATCH_JITTER_TRACE = 3        /* offset = latency_tau[(latency_start + k) % latency_n] */
} gear_batch_jitter_t;

/* The actuator: sil/model/actuator.py's ActuatorParams field for field (tau units, Hz = cycles per tau). */
typedef struct {
    uint32_t dynamics;   /* gear_batch_dynamics_t */
    uint32_t pieces;     /* 1..GEAR_BATCH_PIECES_MAX */
    double delay;        /* transport delay, [0, 10] */
    double bandwidth_hz; /* first order: the lag's bandwidth (inf = none); second order: inf */
    double rate_limit;   /* u per tau (inf = none): output slew (first) or reference slew (second) */
    double u_max;        /* force limit */
    double frame_lsb;    /* torque frame resolution (1e-5) */
    double dac_lsb;      /* 0 = none */
    double natural_hz;   /* second order */
    double damping;      /* second order */
    double deadband;     /* 0 = none */
    double hysteresis;   /* 0 = none */
} gear_batch_act_cfg_t;

typedef struct {
    uint32_t jitter;         /* gear_batch_jitter_t */
    uint32_t latency_n;      /* JITTER_TRACE: length of latency_tau */
    uint32_t latency_start;  /* JITTER_TRACE: index of sample 0 */
    uint16_t state_timeout_ticks; /* gear_app's state channel (defaults 3 and 5) */
    uint16_t state_resume_frames;
    double apply_offset;     /* arrival inside the sample, tau, [0, offset_max_tau] */
    double jitter_tau;       /* uniform: width; exponential: mean */
    double offset_max_tau;   /* every arrival offset is clipped to this, (0, 0.1] */
    double p_loss_torque;    /* per sample, [0, 1] */
    double p_loss_state;     /* per sample, [0, 1] */
    uint64_t seed;
    const double *latency_tau; /* JITTER_TRACE: arrival offsets in tau (NaN = lost), caller-owned */
} gear_batch_timing_cfg_t;

typedef struct {
    /* plant, eq. (11) (sil.model.plant.GearParams) and its start */
    double eps, f_m, omega_e, mu, phi_e, f_e, x0, y0;
    /* integrator (sil.model.plant.IntegratorConfig) */
    uint32_t method; /* gear_batch_method_t */
    uint32_t substeps;
    double h;
    /* scenario: controller 0 OFF, 1 GPC, 2 SMC; Enable from engage_tau on (sent every 10 samples) */
    uint32_t controller;
    int32_t gpc_d; /* tuning on top of gear_ctrl_default_cfg; < 0 / NaN = the default */
    double gpc_lambda, gpc_x_gain, smc_k, smc_phi;
    double engage_tau, duration_tau;
    /* the reference w: `reference`, then ref_step_w[i] from ref_step_tau[i] on (in time order),
     * taken by the firmware from each GearCommand frame (every 10 samples) */
    double reference;
    uint32_t ref_steps;
    double ref_step_tau[GEAR_BATCH_REF_STEPS_MAX];
    double ref_step_w[GEAR_BATCH_REF_STEPS_MAX];
    gear_batch_act_cfg_t act;
    gear_batch_timing_cfg_t timing;
    /* figures */
    uint32_t lyapunov; /* 1: Benettin on the last window */
    double window_tau; /* the last window's length (0 < window_tau <= duration_tau) */
    double lyap_align_tau, lyap_d0, lyap_renorm_tau;
} gear_batch_cfg_t;

/* Optional per-sample trace: each pointer NULL or an array of the run's sample count. */
typedef struct {
    double *x;         /* state at the start of the sample (what the state frame carries) */
    double *y;
    double *u_cmd;     /* the torque the firmware sent (physical units) */
    double *u_applied; /* mean of the actuator output over the sample (what the plant integrated) */
    double *arrival;   /* the torque frame's arrival offset inside the sample, tau; NaN when lost */
    double *lyap_running; /* running exponent after each counted renormalisation (or NULL) */
    uint32_t lyap_running_cap;
    uint32_t lyap_running_n; /* out */
} gear_batch_trace_t;

typedef struct {
    int32_t status;      /* 0, or the negative error code the run stopped with */
    int32_t bad_field;   /* -GEAR_BATCH_EINVAL: which field (gear_batch_field_name) */
    uint32_t samples;    /* samples run (all of them unless status != 0) */
    uint32_t window_samples;
    double lyapunov;     /* per tau, NaN when not computed */
    double lyap_tau;     /* tau measured */
    uint32_t lyap_renorms, lyap_restarts; /* counted renormalisations; copies merged and restarted */
    double x_half_pp, y_half_pp, x_mean, y_mean;
    double u_cmd_rms, u_cmd_peak, u_applied_rms, u_applied_peak;
    double saturated_share;        /* window samples with the torque or the actuator at its limit */
    uint32_t saturated_samples, fw_saturated_samples, act_saturated_samples;
    uint32_t torque_lost, state_lost, state_rejected, timeouts, ctrl_faults;
} gear_batch_result_t;

/* The caller-owned workspace of one run (two loop copies and the per-sample buffers). */
typedef struct gear_batch_work gear_batch_work_t;
uint32_t gear_batch_work_size(void);

/* The Python rig's defaults: the paper's plant, RK4 x4, GPC engaged at 500 of 1500 tau, the
 * magnetic actuator, lock-step arrival at 0.0005, no jitter or loss, exponent over the last 500 tau
 * (align 50, d0 1e-3, renormalised every 1 tau). */
void gear_batch_default_cfg(gear_batch_cfg_t *cfg);

/* Validates cfg (-GEAR_BATCH_EINVAL and res->bad_field on a bad value; nothing run), then runs the
 * scenario. Returns 0 or the negative code also in res->status; res is filled with the figures up
 * to where the run stopped, the trace (if given) up to res->samples. work must be at least
 * gear_batch_work_size() bytes, aligned for a double. Thread-safe for distinct work areas. */
int gear_batch_run(const gear_batch_cfg_t *cfg, gear_batch_work_t *work, gear_batch_trace_t *trace,
                   gear_batch_result_t *res);

/* The name of a bad_field value ("" for an unknown one). */
const char *gear_batch_field_name(int32_t field);

/* For bindings: 0 build flags as gear_core_abi(0), 1 sizeof(gear_batch_cfg_t),
 * 2 sizeof(gear_batch_result_t), 3 sizeof(gear_batch_trace_t), 4 sizeof(gear_batch_act_cfg_t),
 * 5 sizeof(gear_batch_timing_cfg_t), 6 GEAR_BATCH_PIECES_MAX, 7 GEAR_BATCH_PENDING_MAX; else 0. */
uint32_t gear_batch_abi(unsigned what);

/* Helpers shared with the tests (not needed to run a scenario). */

/* The counter-based generator: U[0, 1) of (seed, stream, k). Streams: 0 jitter, 1 torque loss,
 * 2 state loss. */
double gear_batch_uniform(uint64_t seed, uint32_t stream, uint32_t k);

/* sqrt(x^2 + y^2) correctly rounded in all but very rare cases (as CPython's math.hypot, which
 * sil/loop.py's exponent_window uses). */
double gear_batch_hypot(double x, double y);

/* The mirror of firmware/app/gear_app.c for one tick: the state channel's supervision (alive counter,
 * stale ticks, timeout, resume), the command channel (GearCommand every 10 samples with Enable from
 * engage_k on, OK from its second frame), the mode change, the controller call and the torque clamp.
 * tests/test_gear_batch.c checks it against gear_app itself, frame for frame. */
typedef struct {
    uint32_t sup;           /* 0 OK, 1 RECOVERING, 2 LOST (gear_sup_state_t) */
    uint32_t mode;          /* gear_mode_t the tick ran */
    uint16_t stale_ticks, good_run;
    uint16_t timeout_ticks, resume_frames;
    uint8_t last_counter;
    uint16_t last_seq; /* the SampleCounter reference (gear_e2e_rx_check_seq) */
    bool synced, fresh, enabled;
    int32_t x_raw, y_raw;   /* last accepted state frame */
    int32_t u_raw;          /* last torque sent, counts */
    uint16_t flags;         /* GEAR_FLAG_* of the last controller step (0 when none ran) */
    uint32_t rejected, timeouts, ctrl_faults;
} gear_batch_fw_t;

void gear_batch_fw_init(gear_batch_fw_t *fw, uint16_t timeout_ticks, uint16_t resume_frames);
/* A state frame reaches the firmware: alive counter (sample k mod 16) and the counts it carries. */
void gear_batch_fw_state_frame(gear_batch_fw_t *fw, uint8_t counter, uint16_t seq, int32_t x_raw, int32_t y_raw);
/* The tick of sample k: returns the torque sent, in counts (also fw->u_raw). controller is the
 * GearCommand's choice (1 GPC, 2 SMC). */
int32_t gear_batch_fw_tick(gear_batch_fw_t *fw, gear_ctrl_t *ctrl, uint32_t k, uint32_t controller,
                           uint32_t engage_k, int32_t w_raw);

#ifdef __cplusplus
}
#endif

#endif /* GEAR_BATCH_H */

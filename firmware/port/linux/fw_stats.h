/*
 * fw_stats: latency histograms of the Linux port (wake latency, step time, frame-to-torque).
 *
 * Fixed 1 us bins up to FW_HIST_BINS us, static storage, O(1) per sample (no allocation in the
 * loop); percentiles are read off the histogram at exit, so they are exact to the bin (1 us).
 */
#ifndef FW_STATS_H
#define FW_STATS_H

#include <stdint.h>
#include <stdio.h>

#ifndef FW_HIST_BINS
#define FW_HIST_BINS 50000u /* 50 ms: five periods */
#endif

typedef struct {
    uint32_t bins[FW_HIST_BINS]; /* bins[i]: samples in [i, i+1) us */
    uint64_t count;
    uint64_t overflow; /* samples >= FW_HIST_BINS us (kept in max_ns) */
    int64_t max_ns;
    int64_t min_ns;
    double sum_ns;
} fw_hist_t;

void fw_hist_reset(fw_hist_t *h);
/* Negative samples (clock steps) count in bin 0. */
void fw_hist_add(fw_hist_t *h, int64_t sample_ns);
/* The p-th percentile (0..100) in us: the upper edge of the bin that holds it; 0 when empty. */
double fw_hist_percentile_us(const fw_hist_t *h, double p);
/* Writes {"count", "p50", "p90", "p99", "p999", "max", "min", "mean", "overflow", "unit": "us",
 * "hist": [[bin_us, count], ...] (non-empty bins)} to f. */
void fw_hist_write_json(const fw_hist_t *h, FILE *f);

#endif /* FW_STATS_H */

/* fw_stats: see fw_stats.h. */
#include "fw_stats.h"

#include <string.h>

void fw_hist_reset(fw_hist_t *h)
{
    memset(h, 0, sizeof *h);
    h->min_ns = INT64_MAX;
}

void fw_hist_add(fw_hist_t *h, int64_t sample_ns)
{
    int64_t us = sample_ns > 0 ? sample_ns / 1000 : 0;
    if (us < (int64_t)FW_HIST_BINS) {
        h->bins[us]++;
    } else {
        h->overflow++;
    }
    h->count++;
    h->sum_ns += (double)sample_ns;
    if (sample_ns > h->max_ns || h->count == 1u) {
        h->max_ns = sample_ns;
    }
    if (sample_ns < h->min_ns) {
        h->min_ns = sample_ns;
    }
}

double fw_hist_percentile_us(const fw_hist_t *h, double p)
{
    if (h->count == 0u) {
        return 0.0;
    }
    /* rank of the sample (1-based) that the percentile names */
    uint64_t rank = (uint64_t)(p / 100.0 * (double)h->count + 0.999999);
    if (rank < 1u) {
        rank = 1u;
    }
    uint64_t seen = 0;
    for (uint32_t i = 0; i < FW_HIST_BINS; i++) {
        seen += h->bins[i];
        if (seen >= rank) {
            double edge = (double)(i + 1u);
            double max_us = (double)h->max_ns / 1000.0;
            return edge < max_us ? edge : max_us;
        }
    }
    return (double)h->max_ns / 1000.0;
}

void fw_hist_write_json(const fw_hist_t *h, FILE *f)
{
    double mean_us = h->count > 0u ? h->sum_ns / (double)h->count / 1000.0 : 0.0;
    fprintf(f,
            "{\"unit\": \"us\", \"count\": %llu, \"p50\": %.1f, \"p90\": %.1f, \"p99\": %.1f, \"p999\": %.1f, "
            "\"max\": %.3f, \"min\": %.3f, \"mean\": %.3f, \"overflow\": %llu, \"hist\": [",
            (unsigned long long)h->count, fw_hist_percentile_us(h, 50.0), fw_hist_percentile_us(h, 90.0),
            fw_hist_percentile_us(h, 99.0), fw_hist_percentile_us(h, 99.9),
            h->count > 0u ? (double)h->max_ns / 1000.0 : 0.0, h->count > 0u ? (double)h->min_ns / 1000.0 : 0.0,
            mean_us, (unsigned long long)h->overflow);
    const char *sep = "";
    for (uint32_t i = 0; i < FW_HIST_BINS; i++) {
        if (h->bins[i] != 0u) {
            fprintf(f, "%s[%u, %u]", sep, i, h->bins[i]);
            sep = ", ";
        }
    }
    fprintf(f, "]}");
}

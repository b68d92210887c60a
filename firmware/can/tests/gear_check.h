/* Minimal check macros for the CAN and app C unit tests: print every failure, exit non-zero at the end. */
#ifndef GEAR_CHECK_H
#define GEAR_CHECK_H

#include <stdio.h>

static int gear_check_failures;

#define CHECK(cond)                                                                  \
    do {                                                                             \
        if (!(cond)) {                                                               \
            ++gear_check_failures;                                                   \
            (void)fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                            \
    } while (0)

#define CHECK_EQ_INT(a, b)                                                                          \
    do {                                                                                            \
        const long long check_a_ = (long long)(a);                                                  \
        const long long check_b_ = (long long)(b);                                                  \
        if (check_a_ != check_b_) {                                                                 \
            ++gear_check_failures;                                                                  \
            (void)fprintf(stderr, "%s:%d: CHECK_EQ failed: %s = %lld, %s = %lld\n", __FILE__, __LINE__, \
                          #a, check_a_, #b, check_b_);                                              \
        }                                                                                           \
    } while (0)

#define CHECK_BYTES(got, want, n)                                                                  \
    do {                                                                                           \
        for (unsigned check_i_ = 0u; check_i_ < (unsigned)(n); ++check_i_) {                       \
            if ((got)[check_i_] != (want)[check_i_]) {                                             \
                ++gear_check_failures;                                                             \
                (void)fprintf(stderr, "%s:%d: byte %u: got 0x%02X, want 0x%02X\n", __FILE__, __LINE__, \
                              check_i_, (unsigned)(got)[check_i_], (unsigned)(want)[check_i_]);   \
            }                                                                                      \
        }                                                                                          \
    } while (0)

static inline int gear_check_report(const char *name)
{
    if (gear_check_failures != 0) {
        (void)fprintf(stderr, "%s: %d check(s) failed\n", name, gear_check_failures);
        return 1;
    }
    (void)printf("%s: all checks passed\n", name);
    return 0;
}

#endif /* GEAR_CHECK_H */

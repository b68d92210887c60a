/*
 * can_pingpong: the floor of the SIL bus benchmark. Two raw SocketCAN sockets exchange one frame
 * each way, N round trips, as plainly as C allows: blocking write(2) and read(2), one frame per
 * call, kernel ID filters so each side sees only the other's frames. Per round trip that is four
 * syscalls (write + read on each side), the least any lock-step peer pair can do on SocketCAN.
 *
 *   can_pingpong [--iface vcan0] [--count N] [--warmup N] [--role both|ping|echo]
 *                [--ping-id 0x100] [--pong-id 0x101] [--json PATH] [--rate-only]
 *
 * role both (default): forks an echo process and pings it. role ping: pings an echo elsewhere (e.g.
 * a Python peer) and sends a stop frame (DLC 0) at the end. role echo: answers each ping with a pong
 * carrying the same 8 bytes until a stop frame or SIGTERM. Prints one summary line; --json writes
 * {"rtt_us": {p50, p90, p99, max, mean, min}, "rate_hz", ...}. --rate-only: no clock reads inside
 * the loop (under user-mode Linux clock_gettime is a real syscall, no vDSO), only the rate; rtt_us
 * is then null. Exit 0, 1 on a bus error, 2 on bad use.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <inttypes.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <signal.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define PINGPONG_MAX_COUNT 1000000u

static uint32_t rtt_ns[PINGPONG_MAX_COUNT];
static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

/* Returns a bound raw CAN socket that receives only rx_id, or -1 with a message. */
static int open_can(const char *iface, canid_t rx_id)
{
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        fprintf(stderr, "can_pingpong: socket(PF_CAN): %s (does this kernel have CAN?)\n", strerror(errno));
        return -1;
    }
    struct can_filter filter = {.can_id = rx_id, .can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG};
    if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, &filter, sizeof filter) != 0) {
        fprintf(stderr, "can_pingpong: CAN_RAW_FILTER: %s\n", strerror(errno));
        close(fd);
        return -1;
    }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    snprintf(ifr.ifr_name, sizeof ifr.ifr_name, "%s", iface);
    if (ioctl(fd, SIOCGIFINDEX, &ifr) != 0) {
        fprintf(stderr, "can_pingpong: no interface %s: %s\n", iface, strerror(errno));
        close(fd);
        return -1;
    }
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "can_pingpong: bind %s: %s\n", iface, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

/* ready_fd >= 0: one byte is written to it once the socket is bound (then it is closed). */
static int run_echo(const char *iface, canid_t ping_id, canid_t pong_id, int ready_fd)
{
    int fd = open_can(iface, ping_id);
    if (ready_fd >= 0) {
        if (fd >= 0) {
            (void)!write(ready_fd, "r", 1);
        }
        close(ready_fd);
    }
    if (fd < 0) {
        return 1;
    }
    struct can_frame frame;
    uint64_t answered = 0;
    while (!stop_requested) {
        ssize_t n = read(fd, &frame, sizeof frame);
        if (n < 0 && errno == EINTR) {
            continue;
        }
        if (n != (ssize_t)sizeof frame) {
            fprintf(stderr, "can_pingpong echo: read: %s\n", n < 0 ? strerror(errno) : "short frame");
            close(fd);
            return 1;
        }
        if (frame.can_dlc == 0) {
            break; /* stop frame */
        }
        frame.can_id = pong_id;
        if (write(fd, &frame, sizeof frame) != (ssize_t)sizeof frame) {
            fprintf(stderr, "can_pingpong echo: write: %s\n", strerror(errno));
            close(fd);
            return 1;
        }
        answered++;
    }
    close(fd);
    fprintf(stderr, "can_pingpong echo: answered %" PRIu64 " frames\n", answered);
    return 0;
}

static int cmp_u32(const void *a, const void *b)
{
    uint32_t x = *(const uint32_t *)a;
    uint32_t y = *(const uint32_t *)b;
    return (x > y) - (x < y);
}

static double pct_us(const uint32_t *sorted, uint32_t n, double p)
{
    uint32_t i = (uint32_t)(p / 100.0 * (double)(n - 1u) + 0.5);
    return (double)sorted[i] / 1000.0;
}

static int run_ping(const char *iface, canid_t ping_id, canid_t pong_id, uint32_t count, uint32_t warmup,
                    const char *json_path, const char *peer, bool timed)
{
    int fd = open_can(iface, pong_id);
    if (fd < 0) {
        return 1;
    }
    struct can_frame tx;
    struct can_frame rx;
    memset(&tx, 0, sizeof tx);
    tx.can_id = ping_id;
    tx.can_dlc = 8;
    uint64_t t_start = 0;
    int status = 0;
    for (uint32_t i = 0; i < count + warmup && !stop_requested; i++) {
        if (i == warmup) {
            t_start = now_ns();
        }
        memcpy(tx.data, &i, sizeof i);
        uint64_t t0 = timed ? now_ns() : 0u;
        if (write(fd, &tx, sizeof tx) != (ssize_t)sizeof tx) {
            fprintf(stderr, "can_pingpong ping: write: %s\n", strerror(errno));
            status = 1;
            break;
        }
        ssize_t n;
        do {
            n = read(fd, &rx, sizeof rx);
        } while (n < 0 && errno == EINTR && !stop_requested);
        if (n != (ssize_t)sizeof rx || memcmp(rx.data, &i, sizeof i) != 0) {
            fprintf(stderr, "can_pingpong ping: bad or no answer to ping %" PRIu32 "\n", i);
            status = 1;
            break;
        }
        if (timed && i >= warmup) {
            rtt_ns[i - warmup] = (uint32_t)(now_ns() - t0);
        }
    }
    uint64_t t_end = now_ns();
    struct can_frame stop_frame = {.can_id = ping_id, .can_dlc = 0};
    if (write(fd, &stop_frame, sizeof stop_frame) != (ssize_t)sizeof stop_frame) {
        fprintf(stderr, "can_pingpong ping: could not send the stop frame: %s\n", strerror(errno));
    }
    close(fd);
    if (status != 0 || stop_requested) {
        return status != 0 ? status : 1;
    }
    double elapsed_s = (double)(t_end - t_start) / 1e9;
    double rate_hz = (double)count / elapsed_s;
    char rtt_json[320] = "null";
    if (timed) {
        qsort(rtt_ns, count, sizeof rtt_ns[0], cmp_u32);
        double sum_us = 0.0;
        for (uint32_t i = 0; i < count; i++) {
            sum_us += (double)rtt_ns[i] / 1000.0;
        }
        printf("can_pingpong: %" PRIu32 " round trips on %s: p50 %.1f us, p99 %.1f us, max %.1f us, %.0f round "
               "trips/s\n",
               count, iface, pct_us(rtt_ns, count, 50.0), pct_us(rtt_ns, count, 99.0),
               pct_us(rtt_ns, count, 100.0), rate_hz);
        snprintf(rtt_json, sizeof rtt_json,
                 "{\"p50\": %.3f, \"p90\": %.3f, \"p99\": %.3f, \"max\": %.3f, \"mean\": %.3f, \"min\": %.3f}",
                 pct_us(rtt_ns, count, 50.0), pct_us(rtt_ns, count, 90.0), pct_us(rtt_ns, count, 99.0),
                 pct_us(rtt_ns, count, 100.0), sum_us / (double)count, pct_us(rtt_ns, count, 0.0));
    } else {
        printf("can_pingpong: %" PRIu32 " round trips on %s (untimed): %.0f round trips/s\n", count, iface, rate_hz);
    }
    if (json_path != NULL) {
        FILE *f = fopen(json_path, "w");
        if (f == NULL) {
            fprintf(stderr, "can_pingpong: cannot write %s: %s\n", json_path, strerror(errno));
            return 1;
        }
        fprintf(f,
                "{\"tool\": \"can_pingpong\", \"iface\": \"%s\", \"peer\": \"%s\", \"count\": %" PRIu32
                ", \"warmup\": %" PRIu32 ", \"timed\": %s,\n \"rtt_us\": %s,\n \"rate_hz\": %.1f, \"elapsed_s\": %.6f, "
                "\"syscalls_per_round_trip\": {\"ping\": %d, \"echo\": 2}}\n",
                iface, peer, count, warmup, timed ? "true" : "false", rtt_json, rate_hz, elapsed_s, timed ? 4 : 2);
        fclose(f);
    }
    return 0;
}

static bool parse_u32(const char *s, uint32_t *out)
{
    char *end = NULL;
    errno = 0;
    unsigned long v = strtoul(s, &end, 0);
    if (errno != 0 || end == s || *end != '\0' || v > UINT32_MAX) {
        return false;
    }
    *out = (uint32_t)v;
    return true;
}

static int usage(void)
{
    fprintf(stderr, "usage: can_pingpong [--iface IF] [--count N] [--warmup N] [--role both|ping|echo]\n"
                    "                    [--ping-id ID] [--pong-id ID] [--json PATH] [--rate-only]\n");
    return 2;
}

int main(int argc, char **argv)
{
    const char *iface = "vcan0";
    const char *role = "both";
    const char *json_path = NULL;
    uint32_t count = 10000;
    uint32_t warmup = 100;
    uint32_t ping_id = 0x100;
    uint32_t pong_id = 0x101;
    bool timed = true;
    for (int i = 1; i < argc; i++) {
        const char *arg = argv[i];
        if (strcmp(arg, "--rate-only") == 0) {
            timed = false;
            continue;
        }
        const char *val = (i + 1 < argc) ? argv[i + 1] : NULL;
        bool ok = val != NULL;
        if (strcmp(arg, "--iface") == 0 && ok) {
            iface = val;
        } else if (strcmp(arg, "--role") == 0 && ok) {
            role = val;
        } else if (strcmp(arg, "--json") == 0 && ok) {
            json_path = val;
        } else if (strcmp(arg, "--count") == 0 && ok) {
            ok = parse_u32(val, &count) && count > 0 && count <= PINGPONG_MAX_COUNT;
        } else if (strcmp(arg, "--warmup") == 0 && ok) {
            ok = parse_u32(val, &warmup);
        } else if (strcmp(arg, "--ping-id") == 0 && ok) {
            ok = parse_u32(val, &ping_id) && ping_id <= CAN_SFF_MASK;
        } else if (strcmp(arg, "--pong-id") == 0 && ok) {
            ok = parse_u32(val, &pong_id) && pong_id <= CAN_SFF_MASK;
        } else {
            ok = false;
        }
        if (!ok) {
            fprintf(stderr, "can_pingpong: bad argument %s\n", arg);
            return usage();
        }
        i++;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    if (strcmp(role, "echo") == 0) {
        return run_echo(iface, ping_id, pong_id, -1);
    }
    if (strcmp(role, "ping") == 0) {
        return run_ping(iface, ping_id, pong_id, count, warmup, json_path, "external", timed);
    }
    if (strcmp(role, "both") != 0) {
        return usage();
    }
    /* The echo's socket must exist before the first ping; a pipe says when it is bound. */
    int ready[2];
    if (pipe(ready) != 0) {
        perror("can_pingpong: pipe");
        return 1;
    }
    pid_t child = fork();
    if (child < 0) {
        perror("can_pingpong: fork");
        return 1;
    }
    if (child == 0) {
        close(ready[0]);
        _exit(run_echo(iface, ping_id, pong_id, ready[1]));
    }
    close(ready[1]);
    char byte;
    ssize_t got = read(ready[0], &byte, 1);
    close(ready[0]);
    if (got != 1) {
        waitpid(child, NULL, 0);
        return 1;
    }
    int status = run_ping(iface, ping_id, pong_id, count, warmup, json_path, "C echo (forked)", timed);
    int child_status = 0;
    waitpid(child, &child_status, 0);
    if (status == 0 && !(WIFEXITED(child_status) && WEXITSTATUS(child_status) == 0)) {
        status = 1;
    }
    return status;
}

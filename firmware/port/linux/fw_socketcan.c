/* fw_socketcan: see fw_socketcan.h. */
#define _GNU_SOURCE
#include "fw_socketcan.h"

#include <errno.h>
#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

/* Room for SCM_TIMESTAMPNS (struct timespec) and SO_RXQ_OVFL (uint32), aligned for cmsghdr. */
#define FW_CMSG_BYTES (CMSG_SPACE(sizeof(struct timespec)) + CMSG_SPACE(sizeof(uint32_t)))
typedef struct {
    _Alignas(struct cmsghdr) char buf[FW_CMSG_BYTES];
} fw_cmsg_buf_t;

/* One socket for ids[0..n_ids) (see fw_can_set_open), with or without the controller error frames. */
static int can_open(const char *iface, const uint32_t *ids, size_t n_ids, uint32_t rx_queue_frames, bool errors)
{
    if (ids == NULL || n_ids == 0u || n_ids > FW_CAN_MAX_IDS) {
        fprintf(stderr, "gear_fw: a socket needs 1..%u receive IDs\n", FW_CAN_MAX_IDS);
        return -1;
    }
    int fd = socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
    if (fd < 0) {
        fprintf(stderr, "gear_fw: socket(PF_CAN, SOCK_RAW): %s (this kernel has no CAN: run it through "
                        "sil.canenv, which uses user-mode Linux)\n", strerror(errno));
        return -1;
    }
    /* One filter per ID: the ID itself, standard format (EFF = 0), data frame (RTR = 0). */
    struct can_filter filters[FW_CAN_MAX_IDS];
    for (size_t i = 0; i < n_ids; i++) {
        filters[i].can_id = ids[i] & CAN_SFF_MASK;
        filters[i].can_mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG;
    }
    const can_err_mask_t err_mask = errors ? (CAN_ERR_CRTL | CAN_ERR_PROT | CAN_ERR_ACK | CAN_ERR_BUSOFF) : 0u;
    int on = 1;
    const int rcvbuf = (int)(rx_queue_frames < 65536u ? rx_queue_frames : 65536u) * (int)FW_CAN_RCVBUF_BYTES_PER_FRAME;
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    if (strlen(iface) >= sizeof ifr.ifr_name) {
        fprintf(stderr, "gear_fw: interface name too long: %s\n", iface);
        close(fd);
        return -1;
    }
    memcpy(ifr.ifr_name, iface, strlen(iface) + 1u);
    if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, (socklen_t)(n_ids * sizeof filters[0])) != 0 ||
        setsockopt(fd, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask) != 0 ||
        setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on) != 0 ||
        setsockopt(fd, SOL_SOCKET, SO_RXQ_OVFL, &on, sizeof on) != 0 ||
        (rx_queue_frames > 0u && setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf) != 0)) {
        fprintf(stderr, "gear_fw: setsockopt: %s\n", strerror(errno));
        close(fd);
        return -1;
    }
    if (ioctl(fd, SIOCGIFINDEX, &ifr) != 0) {
        fprintf(stderr, "gear_fw: no CAN interface %s: %s\n", iface, strerror(errno));
        close(fd);
        return -1;
    }
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "gear_fw: bind to %s: %s\n", iface, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

/* Copies one received struct can_frame and its control messages; false for a malformed frame. */
static bool take(const struct can_frame *cf, ssize_t n, const struct msghdr *msg, fw_frame_t *frame,
                 fw_can_rx_stats_t *st)
{
    for (struct cmsghdr *c = CMSG_FIRSTHDR(msg); c != NULL; c = CMSG_NXTHDR((struct msghdr *)msg, c)) {
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
            struct timespec ts;
            memcpy(&ts, CMSG_DATA(c), sizeof ts);
            frame->rx_realtime_ns = (int64_t)ts.tv_sec * 1000000000 + (int64_t)ts.tv_nsec;
        } else if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_RXQ_OVFL && st != NULL) {
            uint32_t drops;
            memcpy(&drops, CMSG_DATA(c), sizeof drops);
            st->kernel_drops = drops; /* the kernel's running count for this socket */
        }
    }
    if (n != (ssize_t)sizeof *cf || cf->can_dlc > FW_CAN_MAX_DLC) {
        if (st != NULL) {
            st->malformed++;
        }
        return false;
    }
    frame->is_error = (cf->can_id & CAN_ERR_FLAG) != 0u;
    frame->id = frame->is_error ? (cf->can_id & CAN_ERR_MASK) : (cf->can_id & CAN_SFF_MASK);
    frame->dlc = cf->can_dlc;
    memcpy(frame->data, cf->data, FW_CAN_MAX_DLC);
    return true;
}

/* The batch buffers: static (one receiving thread per process), too large for the stack bound. */
static struct can_frame g_cf[FW_CAN_BATCH_MAX];
static fw_cmsg_buf_t g_ctrl[FW_CAN_BATCH_MAX];
static struct iovec g_iov[FW_CAN_BATCH_MAX];
static struct mmsghdr g_mm[FW_CAN_BATCH_MAX];

/* One recvmmsg of up to max frames; *raw: the frames the kernel returned (malformed included). */
static int recv_batch(int fd, fw_frame_t *frames, unsigned max, fw_can_rx_stats_t *st, unsigned *raw)
{
    struct can_frame *cf = g_cf;
    fw_cmsg_buf_t *ctrl = g_ctrl;
    struct iovec *iov = g_iov;
    struct mmsghdr *mm = g_mm;
    *raw = 0u;
    if (max > FW_CAN_BATCH_MAX) {
        max = FW_CAN_BATCH_MAX;
    }
    if (max == 0u) {
        return 0;
    }
    memset(mm, 0, sizeof mm[0] * max);
    for (unsigned i = 0; i < max; i++) {
        iov[i] = (struct iovec){.iov_base = &cf[i], .iov_len = sizeof cf[i]};
        mm[i].msg_hdr.msg_iov = &iov[i];
        mm[i].msg_hdr.msg_iovlen = 1;
        mm[i].msg_hdr.msg_control = ctrl[i].buf;
        mm[i].msg_hdr.msg_controllen = sizeof ctrl[i].buf;
    }
    int n = recvmmsg(fd, mm, max, MSG_DONTWAIT, NULL);
    if (n < 0) {
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : FW_CAN_RX_ERROR;
    }
    *raw = (unsigned)n;
    int kept = 0;
    for (int i = 0; i < n; i++) {
        fw_frame_t *f = &frames[kept];
        f->rx_realtime_ns = 0;
        if (take(&cf[i], (ssize_t)mm[i].msg_len, &mm[i].msg_hdr, f, st)) {
            kept++;
        }
    }
    return kept;
}

int fw_can_send(int fd, const fw_frame_t *frame)
{
    struct can_frame cf;
    memset(&cf, 0, sizeof cf);
    cf.can_id = frame->id & CAN_SFF_MASK;
    cf.can_dlc = frame->dlc;
    memcpy(cf.data, frame->data, FW_CAN_MAX_DLC);
    ssize_t n = write(fd, &cf, sizeof cf);
    if (n == (ssize_t)sizeof cf) {
        return 0;
    }
    return n < 0 ? -errno : -EIO;
}

bool fw_can_iface_up(const char *iface)
{
    char path[96];
    char state[16] = {0};
    snprintf(path, sizeof path, "/sys/class/net/%s/operstate", iface);
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
        return false;
    }
    ssize_t n = read(fd, state, sizeof state - 1u);
    close(fd);
    return n > 0 && (strncmp(state, "up", 2) == 0 || strncmp(state, "unknown", 7) == 0);
}

/* ------------------------------------------------------------------------------ the receive set */

void fw_can_set_close(fw_can_set_t *set)
{
    for (size_t i = 0; i < set->n; i++) {
        if (set->sock[i].fd >= 0) {
            close(set->sock[i].fd);
            set->sock[i].fd = -1;
        }
    }
    set->n = 0u;
}

int fw_can_set_open(fw_can_set_t *set, const char *iface, const uint32_t *ids, size_t n_ids,
                    uint32_t rx_queue_frames, uint32_t budget_frames)
{
    memset(set, 0, sizeof *set);
    if (ids == NULL || n_ids == 0u || n_ids > FW_CAN_MAX_IDS) {
        fprintf(stderr, "gear_fw: fw_can_set_open needs 1..%u receive IDs\n", FW_CAN_MAX_IDS);
        return -1;
    }
    for (size_t i = 0; i < n_ids; i++) {
        fw_can_sock_t *k = &set->sock[i];
        k->id = ids[i];
        k->fd = can_open(iface, &ids[i], 1u, rx_queue_frames, i == 0u);
        set->n = i + 1u;
        if (k->fd < 0) {
            fw_can_set_close(set);
            return -1;
        }
    }
    set->budget = budget_frames;
    for (size_t i = 0; i < set->n; i++) {
        set->sock[i].budget_left = budget_frames;
    }
    return 0;
}

int fw_can_set_tx_fd(const fw_can_set_t *set)
{
    return set->n > 0u ? set->sock[0].fd : -1;
}

void fw_can_set_budget(fw_can_set_t *set, uint32_t budget_frames)
{
    set->budget = budget_frames;
    for (size_t i = 0; i < set->n; i++) {
        fw_can_sock_t *k = &set->sock[i];
        k->budget_spent += k->budget_left == 0u ? 1u : 0u;
        k->budget_left = budget_frames;
        k->read_in_budget = 0u;
    }
}

bool fw_can_set_any_spent(const fw_can_set_t *set)
{
    for (size_t i = 0; i < set->n; i++) {
        if (set->sock[i].budget_left == 0u) {
            return true;
        }
    }
    return false;
}

uint32_t fw_can_set_read_in_budget(const fw_can_set_t *set)
{
    uint32_t sum = 0u;
    for (size_t i = 0; i < set->n; i++) {
        sum += set->sock[i].read_in_budget;
    }
    return sum;
}

int fw_can_set_poll(fw_can_set_t *set, int64_t timeout_ns)
{
    struct pollfd p[FW_CAN_MAX_IDS];
    size_t which[FW_CAN_MAX_IDS];
    nfds_t n = 0u;
    for (size_t i = 0; i < set->n; i++) {
        if (set->sock[i].budget_left > 0u) {
            p[n] = (struct pollfd){.fd = set->sock[i].fd, .events = POLLIN, .revents = 0};
            which[n] = i;
            n++;
        }
    }
    if (timeout_ns < 0) {
        timeout_ns = 0;
    }
    struct timespec ts = {.tv_sec = (time_t)(timeout_ns / 1000000000), .tv_nsec = (long)(timeout_ns % 1000000000)};
    int rc = ppoll(p, n, &ts, NULL); /* no socket with budget left (n == 0): sleeps the timeout */
    if (rc < 0) {
        return errno == EINTR ? FW_CAN_RX_INTERRUPTED : FW_CAN_RX_ERROR;
    }
    bool any = false;
    for (nfds_t j = 0; j < n; j++) {
        if ((p[j].revents & (POLLIN | POLLERR | POLLHUP)) != 0) {
            set->sock[which[j]].readable = true;
            any = true;
        }
    }
    return any ? 1 : 0;
}

void fw_can_set_mark_all(fw_can_set_t *set)
{
    for (size_t i = 0; i < set->n; i++) {
        set->sock[i].readable = set->sock[i].budget_left > 0u;
    }
}

bool fw_can_set_maybe_more(const fw_can_set_t *set)
{
    for (size_t i = 0; i < set->n; i++) {
        if (set->sock[i].maybe_more && set->sock[i].budget_left > 0u) {
            return true;
        }
    }
    return false;
}

/* Reads one batch into a socket whose pending frames are all handed over (within its budget). */
static int set_read(fw_can_set_t *set, fw_can_sock_t *k)
{
    k->readable = false;
    if (k->budget_left == 0u) {
        return 0;
    }
    unsigned want = FW_CAN_BATCH_MAX;
    if (k->budget_left < want) {
        want = (unsigned)k->budget_left;
    }
    const uint64_t seq = ++set->seq;
    unsigned raw;
    int n = recv_batch(k->fd, k->frames, want, &k->rx, &raw);
    if (n == FW_CAN_RX_ERROR) {
        return FW_CAN_RX_ERROR;
    }
    /* the frames read count against the budget (a malformed one, dropped in the batch, does not) */
    k->budget_left -= (uint32_t)n < k->budget_left ? (uint32_t)n : k->budget_left;
    k->read_in_budget += (uint32_t)n;
    k->max_per_budget = k->read_in_budget > k->max_per_budget ? k->read_in_budget : k->max_per_budget;
    k->frames_read += (uint64_t)n;
    k->head = 0u;
    k->count = (unsigned)n;
    k->batch_seq = seq;
    k->maybe_more = raw == want;
    if (raw < want) {
        k->empty_seq = seq; /* the queue was empty after these */
    }
    return 0;
}

int fw_can_set_next(fw_can_set_t *set, fw_frame_t *frame)
{
    for (;;) {
        /* the sockets ppoll found readable, once each */
        for (size_t i = 0; i < set->n; i++) {
            fw_can_sock_t *k = &set->sock[i];
            if (k->readable && k->head == k->count && set_read(set, k) != 0) {
                return FW_CAN_RX_ERROR;
            }
        }
        /* the oldest pending frame (ties: the earlier socket) */
        fw_can_sock_t *best = NULL;
        for (size_t i = 0; i < set->n; i++) {
            fw_can_sock_t *k = &set->sock[i];
            if (k->head < k->count &&
                (best == NULL || k->frames[k->head].rx_realtime_ns < best->frames[best->head].rx_realtime_ns)) {
                best = k;
            }
        }
        if (best == NULL) {
            return FW_CAN_RX_NONE;
        }
        /* a socket that may still hold an older frame: not read since best's frame was read, and
         * with budget left. Read it first (see the header: frames sent before best's are queued). */
        fw_can_sock_t *older = NULL;
        for (size_t i = 0; i < set->n && older == NULL; i++) {
            fw_can_sock_t *k = &set->sock[i];
            if (k != best && k->head == k->count && k->budget_left > 0u && k->empty_seq < best->batch_seq) {
                older = k;
            }
        }
        if (older == NULL) {
            *frame = best->frames[best->head++];
            return FW_CAN_RX_FRAME;
        }
        if (set_read(set, older) != 0) {
            return FW_CAN_RX_ERROR;
        }
    }
}

fw_can_rx_stats_t fw_can_set_totals(const fw_can_set_t *set)
{
    fw_can_rx_stats_t t = {.malformed = 0u, .kernel_drops = 0u};
    for (size_t i = 0; i < set->n; i++) {
        t.malformed += set->sock[i].rx.malformed;
        t.kernel_drops += set->sock[i].rx.kernel_drops;
    }
    return t;
}

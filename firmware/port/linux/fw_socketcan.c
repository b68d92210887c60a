/* fw_socketcan: see fw_socketcan.h. */
#define _GNU_SOURCE
#include "fw_socketcan.h"

#include <errno.h>
#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/time.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

int fw_can_open(const char *iface)
{
    int fd = socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
    if (fd < 0) {
        fprintf(stderr, "gear_fw: socket(PF_CAN, SOCK_RAW): %s (this kernel has no CAN: run it through "
                        "sil.canenv, which uses user-mode Linux)\n", strerror(errno));
        return -1;
    }
    /* Standard-format data frames only: the contract has no extended IDs. */
    struct can_filter filter = {.can_id = 0, .can_mask = CAN_EFF_FLAG | CAN_RTR_FLAG};
    int on = 1;
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    if (strlen(iface) >= sizeof ifr.ifr_name) {
        fprintf(stderr, "gear_fw: interface name too long: %s\n", iface);
        close(fd);
        return -1;
    }
    memcpy(ifr.ifr_name, iface, strlen(iface) + 1u);
    if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, &filter, sizeof filter) != 0 ||
        setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on) != 0) {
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

int fw_can_set_rx_timeout(int fd, uint32_t timeout_ms)
{
    struct timeval tv = {.tv_sec = (time_t)(timeout_ms / 1000u), .tv_usec = (suseconds_t)(timeout_ms % 1000u) * 1000};
    return setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv) == 0 ? 0 : -errno;
}

int fw_can_recv(int fd, fw_frame_t *frame, bool blocking, uint32_t *dropped)
{
    for (;;) {
        struct can_frame cf;
        /* Room for SCM_TIMESTAMPNS (struct timespec), aligned for cmsghdr. */
        union {
            char buf[CMSG_SPACE(sizeof(struct timespec))];
            struct cmsghdr align;
        } ctrl;
        struct iovec iov = {.iov_base = &cf, .iov_len = sizeof cf};
        struct msghdr msg;
        memset(&msg, 0, sizeof msg);
        msg.msg_iov = &iov;
        msg.msg_iovlen = 1;
        msg.msg_control = ctrl.buf;
        msg.msg_controllen = sizeof ctrl.buf;
        ssize_t n = recvmsg(fd, &msg, blocking ? 0 : MSG_DONTWAIT);
        if (n < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK) {
                return FW_CAN_RX_NONE; /* nothing queued, or the receive timeout passed */
            }
            if (errno == EINTR) {
                return FW_CAN_RX_INTERRUPTED;
            }
            return FW_CAN_RX_ERROR;
        }
        if (n != (ssize_t)sizeof cf || cf.can_dlc > FW_CAN_MAX_DLC) {
            if (dropped != NULL) {
                (*dropped)++;
            }
            continue;
        }
        frame->id = cf.can_id & CAN_SFF_MASK;
        frame->dlc = cf.can_dlc;
        memcpy(frame->data, cf.data, FW_CAN_MAX_DLC);
        frame->rx_realtime_ns = 0;
        for (struct cmsghdr *c = CMSG_FIRSTHDR(&msg); c != NULL; c = CMSG_NXTHDR(&msg, c)) {
            if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
                struct timespec ts;
                memcpy(&ts, CMSG_DATA(c), sizeof ts);
                frame->rx_realtime_ns = (int64_t)ts.tv_sec * 1000000000 + (int64_t)ts.tv_nsec;
            }
        }
        return FW_CAN_RX_FRAME;
    }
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

/*
 * fw_socketcan: the raw SocketCAN socket of the Linux port (classic CAN frames only).
 *
 * One socket bound to one interface, with kernel receive timestamps (SO_TIMESTAMPNS, CLOCK_REALTIME)
 * on every frame. Every call is one syscall (under user-mode Linux each syscall costs several
 * microseconds, so the lock-step path is one recvmsg and one write per step); none allocates.
 */
#ifndef FW_SOCKETCAN_H
#define FW_SOCKETCAN_H

#include <stdbool.h>
#include <stdint.h>

#define FW_CAN_MAX_DLC 8u

typedef struct {
    uint32_t id; /* 11-bit identifier (extended, RTR and error frames are dropped by the filter) */
    uint8_t dlc;
    uint8_t data[FW_CAN_MAX_DLC];
    int64_t rx_realtime_ns; /* kernel receive timestamp (CLOCK_REALTIME), 0 for frames to send */
} fw_frame_t;

/* Return codes of fw_can_recv. */
#define FW_CAN_RX_FRAME 1
#define FW_CAN_RX_NONE 0       /* non-blocking: nothing queued */
#define FW_CAN_RX_INTERRUPTED -1 /* a signal arrived (blocking wait) */
#define FW_CAN_RX_ERROR -2     /* the socket failed (errno kept), e.g. ENETDOWN: interface went down */

/* Opens, filters to standard data frames, enables SO_TIMESTAMPNS and binds to iface. Returns the
 * socket, or -1 after printing why (no AF_CAN in this kernel, no such interface). */
int fw_can_open(const char *iface);

/* Bounds a blocking fw_can_recv (SO_RCVTIMEO); 0 waits forever. Returns 0 or -errno. */
int fw_can_set_rx_timeout(int fd, uint32_t timeout_ms);

/* Receives one frame. blocking: waits until a frame, a signal (FW_CAN_RX_INTERRUPTED) or the
 * fw_can_set_rx_timeout bound (FW_CAN_RX_NONE); otherwise returns FW_CAN_RX_NONE at once when none
 * is queued. Frames with a DLC over 8 or of another size are dropped and counted in *dropped (may
 * be NULL). */
int fw_can_recv(int fd, fw_frame_t *frame, bool blocking, uint32_t *dropped);

/* Sends one frame; returns 0 or -errno (-ENOBUFS: TX queue full, -ENETDOWN: interface down). */
int fw_can_send(int fd, const fw_frame_t *frame);

/* True when the interface's operstate is up (reads sysfs; not for the hot path). */
bool fw_can_iface_up(const char *iface);

#endif /* FW_SOCKETCAN_H */

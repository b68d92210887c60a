/*
 * fw_socketcan: the raw SocketCAN socket of the Linux port (classic CAN frames only).
 *
 * One socket bound to one interface, with kernel receive timestamps (SO_TIMESTAMPNS, CLOCK_REALTIME)
 * on every frame, the kernel's count of frames dropped for a full receive queue (SO_RXQ_OVFL), and
 * the kernel filter (CAN_RAW_FILTER) set to the caller's IDs: a frame with any other ID, an
 * extended or a remote frame never reaches this process, so a flood on a foreign ID costs it
 * nothing. Controller error frames (error warning, error passive, bus-off, protocol errors) are
 * received too (CAN_RAW_ERR_FILTER), so the port can count them by kind as the bxCAN driver does.
 * Every call is at most one syscall (under user-mode Linux each syscall costs several
 * microseconds); none allocates.
 */
#ifndef FW_SOCKETCAN_H
#define FW_SOCKETCAN_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define FW_CAN_MAX_DLC 8u
/* Receive filters at most (one per consumed ID). */
#define FW_CAN_MAX_IDS 8u
/* Frames per fw_can_recv_batch call at most (one recvmmsg). */
#define FW_CAN_BATCH_MAX 16u

typedef struct {
    uint32_t id; /* 11-bit identifier; for an error frame the CAN_ERR_* class bits */
    uint8_t dlc;
    bool is_error; /* a controller error frame (CAN_ERR_FLAG): id holds the class, data the details */
    uint8_t data[FW_CAN_MAX_DLC];
    int64_t rx_realtime_ns; /* kernel receive timestamp (CLOCK_REALTIME), 0 for frames to send */
} fw_frame_t;

/* Return codes of fw_can_recv. */
#define FW_CAN_RX_FRAME 1
#define FW_CAN_RX_NONE 0         /* non-blocking: nothing queued; blocking: the receive timeout passed */
#define FW_CAN_RX_INTERRUPTED -1 /* a signal arrived (blocking wait) */
#define FW_CAN_RX_ERROR -2       /* the socket failed (errno kept), e.g. ENETDOWN: interface went down */

/* Bytes of SO_RCVBUF per queued frame: a classic CAN skb costs about 760 bytes of the (doubled)
 * receive buffer (measured under user-mode Linux 6.x: 131072 bytes held 171 frames). */
#define FW_CAN_RCVBUF_BYTES_PER_FRAME 384u

/* Opens the socket, sets the kernel filter to standard data frames with the ids[0..n_ids) (1..
 * FW_CAN_MAX_IDS) plus controller error frames, enables SO_TIMESTAMPNS and SO_RXQ_OVFL, sizes the
 * receive queue to about rx_queue_frames frames (0: the kernel's default; the kernel's minimum is
 * about 3 frames), and binds to iface. A small queue bounds the age of what is read under a flood:
 * the kernel drops the frames beyond it (counted, SO_RXQ_OVFL). Returns the socket, or -1 after
 * printing why (no AF_CAN in this kernel, no such interface). */
int fw_can_open(const char *iface, const uint32_t *ids, size_t n_ids, uint32_t rx_queue_frames);

/* Bounds a blocking fw_can_recv (SO_RCVTIMEO); 0 waits forever. Returns 0 or -errno. */
int fw_can_set_rx_timeout(int fd, uint32_t timeout_ms);

/* Receive statistics kept by the calls below. */
typedef struct {
    uint32_t malformed;     /* frames of a wrong size or with a DLC over 8, dropped */
    uint32_t kernel_drops;  /* the kernel's SO_RXQ_OVFL count: frames lost to a full receive queue */
} fw_can_rx_stats_t;

/* Receives one frame. blocking: waits until a frame, a signal (FW_CAN_RX_INTERRUPTED) or the
 * fw_can_set_rx_timeout bound (FW_CAN_RX_NONE); otherwise returns FW_CAN_RX_NONE at once when none
 * is queued. Malformed frames are dropped and counted in *st (may be NULL). */
int fw_can_recv(int fd, fw_frame_t *frame, bool blocking, fw_can_rx_stats_t *st);

/* Receives up to max (1..FW_CAN_BATCH_MAX) queued frames in one recvmmsg without waiting.
 * Returns the number received (0: none queued), or FW_CAN_RX_ERROR (errno kept). Malformed
 * frames are counted in *st (may be NULL) and not returned. */
int fw_can_recv_batch(int fd, fw_frame_t *frames, unsigned max, fw_can_rx_stats_t *st);

/* Waits until a frame is queued or timeout_ns passed (ppoll). Returns 1 (readable), 0 (timeout),
 * FW_CAN_RX_INTERRUPTED or FW_CAN_RX_ERROR (errno kept; POLLERR/POLLHUP as ENETDOWN). */
int fw_can_wait(int fd, int64_t timeout_ns);

/* Sends one frame; returns 0 or -errno (-ENOBUFS: TX queue full, -ENETDOWN: interface down). */
int fw_can_send(int fd, const fw_frame_t *frame);

/* True when the interface's operstate is up (reads sysfs; not for the hot path). */
bool fw_can_iface_up(const char *iface);

#endif /* FW_SOCKETCAN_H */

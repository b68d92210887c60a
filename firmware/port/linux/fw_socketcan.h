/*
 * fw_socketcan: the raw SocketCAN sockets of the Linux port (classic CAN frames only).
 *
 * A receive set: one socket per consumed ID, all bound to one interface, each with kernel receive
 * timestamps (SO_TIMESTAMPNS, CLOCK_REALTIME) on every frame, the kernel's count of frames dropped
 * for its full receive queue (SO_RXQ_OVFL), and the kernel filter (CAN_RAW_FILTER) set to its one
 * ID: a frame with any other ID, an extended or a remote frame never reaches this process, so a
 * flood on a foreign ID costs it nothing, and a flood on one of our IDs fills that ID's queue only.
 * Controller error frames (error warning, error passive, bus-off, protocol errors) are received
 * too (CAN_RAW_ERR_FILTER, on the first socket), so the port can count them by kind as the bxCAN
 * driver does. Frames are sent on the first socket. A read is one recvmmsg of up to a batch
 * (under user-mode Linux each syscall costs several microseconds); nothing allocates.
 */
#ifndef FW_SOCKETCAN_H
#define FW_SOCKETCAN_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define FW_CAN_MAX_DLC 8u
/* Receive filters at most (one per consumed ID). */
#define FW_CAN_MAX_IDS 8u
/* Frames per read of one socket at most (one recvmmsg). */
#define FW_CAN_BATCH_MAX 16u

typedef struct {
    uint32_t id; /* 11-bit identifier; for an error frame the CAN_ERR_* class bits */
    uint8_t dlc;
    bool is_error; /* a controller error frame (CAN_ERR_FLAG): id holds the class, data the details */
    uint8_t data[FW_CAN_MAX_DLC];
    int64_t rx_realtime_ns; /* kernel receive timestamp (CLOCK_REALTIME), 0 for frames to send */
} fw_frame_t;

/* Return codes of the receive calls. */
#define FW_CAN_RX_FRAME 1
#define FW_CAN_RX_NONE 0         /* nothing (more) to hand over now */
#define FW_CAN_RX_INTERRUPTED -1 /* a signal arrived (wait) */
#define FW_CAN_RX_ERROR -2       /* the socket failed (errno kept), e.g. ENETDOWN: interface went down */

/* Bytes of SO_RCVBUF per queued frame: a classic CAN skb costs about 760 bytes of the (doubled)
 * receive buffer (measured under user-mode Linux 6.x: 131072 bytes held 171 frames). */
#define FW_CAN_RCVBUF_BYTES_PER_FRAME 384u

/* Receive statistics of one socket. */
typedef struct {
    uint32_t malformed;     /* frames of a wrong size or with a DLC over 8, dropped */
    uint32_t kernel_drops;  /* the kernel's SO_RXQ_OVFL count: frames lost to a full receive queue */
} fw_can_rx_stats_t;

/* ------------------------------------------------------------------ the receive set: a socket per ID
 *
 * One socket per consumed ID, each with its own kernel filter (that one ID), its own receive queue
 * (SO_RCVBUF of about one budget), its own SO_RXQ_OVFL count and its own receive budget, so that a
 * flood at one ID fills and spends only that ID's queue and budget: the kernel drops the flood's
 * frames, never the other IDs' (one shared queue dropped them all alike). Controller error frames
 * arrive on the first socket only. All sockets are polled together (one ppoll), and the frames of
 * the different sockets are handed over one at a time in kernel-timestamp order (a merge of the
 * batches read from each), as one shared queue would have handed them over.
 *
 * The order is exact without comparing clocks across sockets: on vcan (and any CAN netdevice: the
 * kernel delivers a frame to every matching socket in one pass, synchronously inside the sender's
 * write for vcan) a frame is in EVERY socket's queue before the next frame is queued anywhere. So
 * once a frame f has been read from its socket, every frame sent before f is already queued on
 * its own socket. fw_can_set_next hands f over only when every other socket either holds a read
 * frame no older than f, or was found empty by a read that began after the read that fetched f
 * (it reads such a socket first: e.g. in lock-step, the tick socket being readable means the
 * state and command frames sent before the tick are queued, and they are drained before the tick
 * is handed over). A socket whose budget is spent does not hold the others back: its remaining
 * frames are read after the next fw_can_set_budget, and their order against the others' is given
 * up (the flood they belong to is over budget anyway). */

/* Frames one receive set holds read and not yet handed over, at most. */
#define FW_CAN_SET_PENDING_MAX (FW_CAN_MAX_IDS * FW_CAN_BATCH_MAX)

/* One socket of a receive set. Counters only increase (the budget fields excepted). */
typedef struct {
    int fd;
    uint32_t id;              /* the one standard ID its filter passes */
    fw_can_rx_stats_t rx;     /* its malformed frames and its own SO_RXQ_OVFL count */
    uint64_t frames_read;     /* frames read from it (malformed ones excepted) */
    uint64_t budget_spent;    /* budget periods in which its budget ran out */
    uint32_t max_per_budget;  /* most frames read from it within one budget period */
    /* internal */
    uint32_t budget_left;
    uint32_t read_in_budget;
    bool readable;            /* ppoll found it readable and it was not read since */
    bool maybe_more;          /* its last read filled the batch: more may be queued */
    uint64_t empty_seq;       /* sequence number of the last read that found it empty (0: none) */
    uint64_t batch_seq;       /* sequence number of the read that fetched its pending frames */
    unsigned head;            /* pending frames: frames[head..count) */
    unsigned count;
    fw_frame_t frames[FW_CAN_BATCH_MAX];
} fw_can_sock_t;

typedef struct {
    fw_can_sock_t sock[FW_CAN_MAX_IDS];
    size_t n;
    uint64_t seq; /* reads so far */
    uint32_t budget;
} fw_can_set_t;

/* Opens one socket per ID in ids[0..n_ids) (1..FW_CAN_MAX_IDS; the first one also receives the
 * controller error frames), each with its kernel filter set to standard data frames with that ID
 * (a frame with any other ID, an extended or a remote frame never reaches this process, so a
 * flood on a foreign ID costs it nothing), SO_TIMESTAMPNS and SO_RXQ_OVFL enabled, its receive
 * queue sized to about rx_queue_frames frames (0: the kernel's default; the kernel's minimum is
 * about 3 frames; a small queue bounds the age of what is read under a flood: the kernel drops
 * the frames beyond it, counted per socket), all bound to iface, and sets every socket's budget to budget_frames (UINT32_MAX: no bound). Returns 0, or -1 after
 * printing why (no AF_CAN in this kernel, no such interface; every socket opened so far closed
 * again). */
int fw_can_set_open(fw_can_set_t *set, const char *iface, const uint32_t *ids, size_t n_ids,
                    uint32_t rx_queue_frames, uint32_t budget_frames);

/* Closes every socket of the set. */
void fw_can_set_close(fw_can_set_t *set);

/* The socket to send on (the set's first). */
int fw_can_set_tx_fd(const fw_can_set_t *set);

/* Starts a new budget period: every socket may be read for budget_frames (UINT32_MAX: no bound)
 * more frames; a socket whose budget ran out in the period that ends is counted (budget_spent). */
void fw_can_set_budget(fw_can_set_t *set, uint32_t budget_frames);

/* True when some socket's budget ran out in the current period. */
bool fw_can_set_any_spent(const fw_can_set_t *set);

/* Frames read from all sockets in the current budget period. */
uint32_t fw_can_set_read_in_budget(const fw_can_set_t *set);

/* Waits (one ppoll on the sockets with budget left) until one is readable or timeout_ns passed,
 * and marks the readable ones for fw_can_set_next; when no socket has budget left it sleeps the
 * timeout (or until a signal). Returns 1 (readable), 0 (timeout), FW_CAN_RX_INTERRUPTED or FW_CAN_RX_ERROR (errno kept;
 * POLLERR/POLLHUP mark the socket readable, so that its read reports the error). */
int fw_can_set_poll(fw_can_set_t *set, int64_t timeout_ns);

/* Marks every socket with budget left as readable (the next fw_can_set_next reads each once). */
void fw_can_set_mark_all(fw_can_set_t *set);

/* True when some socket with budget left filled its last batch (more may be queued). */
bool fw_can_set_maybe_more(const fw_can_set_t *set);

/* Hands over the next frame in kernel-timestamp order (see above), reading a socket (one
 * recvmmsg of up to its budget) when it is marked readable, or when the order needs it. Returns
 * FW_CAN_RX_FRAME, FW_CAN_RX_NONE (nothing more can be handed over until the next poll), or
 * FW_CAN_RX_ERROR (errno kept). */
int fw_can_set_next(fw_can_set_t *set, fw_frame_t *frame);

/* The sums over the set's sockets of their malformed frames and kernel drops. */
fw_can_rx_stats_t fw_can_set_totals(const fw_can_set_t *set);

/* Sends one frame; returns 0 or -errno (-ENOBUFS: TX queue full, -ENETDOWN: interface down). */
int fw_can_send(int fd, const fw_frame_t *frame);

/* True when the interface's operstate is up (reads sysfs; not for the hot path). */
bool fw_can_iface_up(const char *iface);

#endif /* FW_SOCKETCAN_H */

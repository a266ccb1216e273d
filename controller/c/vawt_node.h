/* The controller node of docs/bus.md without its I/O: frames in (validated with the codec that
 * cantools generates from dbc/vawt.dbc, plus E2E), frames out through a callback, the timing of
 * controller/node.py (a command per complete tick, CtrlStatus every 10 steps, holding on stale
 * measurements in realtime) and parameter blocks. No heap, no OS calls: the SocketCAN main
 * (main_socketcan.c) and the test harness (harness.c) feed it. */
#ifndef VAWT_NODE_H
#define VAWT_NODE_H

#include <stdbool.h>
#include <stdint.h>

#include "vawt_ctl.h"
#include "vawt_e2e.h"
#include "vawt_param.h"

#define VAWT_FRAME_EXTENDED 1u
#define VAWT_FRAME_REMOTE 2u
#define VAWT_FRAME_ERROR 4u
#define VAWT_APPLIED_TICKS_MAX 64

struct vawt_frame {
    uint32_t id;
    uint8_t flags;  /* VAWT_FRAME_* */
    uint8_t len;
    uint8_t data[8];
};

/* frame reject reasons in the order dbc.codec checks them */
enum vawt_reject { VAWT_R_UNKNOWN_ID, VAWT_R_BAD_DLC, VAWT_R_BAD_CRC, VAWT_R_OUT_OF_RANGE,
                   VAWT_R_BAD_COUNTER, VAWT_R_N_REASONS };
extern const char *const vawt_reject_names[VAWT_R_N_REASONS];

/* send one frame; 0 on success */
typedef int (*vawt_send_fn)(void *ctx, const struct vawt_frame *frame);

struct vawt_node {
    struct vawt_ctl ctl;
    struct vawt_param param;
    vawt_send_fn send;
    void *send_ctx;
    struct vawt_counter_rx rx[3];  /* PlantMeasA, PlantMeasB, PlantStatus */
    uint8_t tx_counter[2];         /* CtrlCommand, CtrlStatus: the next counter */
    bool has_a, has_b;
    uint16_t a_tick16, b_tick16;
    double z[4];                   /* U_w, omega_r (A); I_L, V_L (B) */
    int64_t last_tick;             /* -1 before the first step */
    double t_meas;                 /* wall time of the last complete tick [s] */
    bool realtime;
    bool done;                     /* the plant reported DONE */
    bool has_pending;
    struct vawt_block pending;
    bool param_rejected;
    uint8_t health;                /* MEAS_STALE | HOLDING */
    /* figures, as controller/node.py reports them */
    uint32_t frames_received, frames_sent, send_errors, ignored;
    uint32_t rejects[VAWT_R_N_REASONS];
    uint32_t steps, incomplete_ticks, stale_events, held_commands, params_applied;
    uint32_t applied_ticks[VAWT_APPLIED_TICKS_MAX];
};

/* a node running policy p; key NULL for none (blocks on CRC-32 alone); store persists freshness */
void vawt_node_init(struct vawt_node *n, const struct vawt_policy *p, const uint8_t *key,
                    size_t key_len, uint32_t highest_freshness, vawt_freshness_store store,
                    void *store_ctx, vawt_send_fn send, void *send_ctx);
void vawt_node_rx(struct vawt_node *n, const struct vawt_frame *f, double now_s);
/* every control period of wall clock: half-way transfers, stale measurements (realtime) */
void vawt_node_cycle(struct vawt_node *n, double now_s);
uint32_t vawt_node_rejected(const struct vawt_node *n);

#endif

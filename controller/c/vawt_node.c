/* See vawt_node.h; the frame handling follows dbc/codec.py (Decoder) and controller/node.py. */
#include "vawt_node.h"

#include <math.h>
#include <string.h>

#include "vawt.h"
#include "vawt_calib.h"

const char *const vawt_reject_names[VAWT_R_N_REASONS] = {
    "unknown_id", "bad_dlc", "bad_crc", "out_of_range", "bad_counter"};

enum { RX_A, RX_B, RX_STATUS };
enum { TX_COMMAND, TX_STATUS };

static int theta_check(const double *theta, int n)
{
    struct vawt_policy scratch;
    return (int)vawt_policy_rbf(&scratch, theta, n, 0, 0);
}

void vawt_node_init(struct vawt_node *n, const struct vawt_policy *p, const uint8_t *key,
                    size_t key_len, uint32_t highest_freshness, vawt_freshness_store store,
                    void *store_ctx, vawt_send_fn send, void *send_ctx)
{
    memset(n, 0, sizeof *n);
    vawt_ctl_init(&n->ctl, p);
    vawt_param_init(&n->param, key, key_len, highest_freshness, theta_check, store, store_ctx,
                    VAWT_CAL_BLOCK_TIMEOUT_S);
    n->send = send;
    n->send_ctx = send_ctx;
    n->last_tick = -1;
}

uint32_t vawt_node_rejected(const struct vawt_node *n)
{
    return vawt_sum(n->rejects, VAWT_R_N_REASONS);
}

/* ---- frames out ---------------------------------------------------------------------------- */

static void emit(struct vawt_node *n, uint32_t id, uint8_t data[8], int e2e_counter)
{
    struct vawt_frame f;
    f.id = id;
    f.flags = 0;
    f.len = 8;
    if (e2e_counter >= 0) {
        data[1] = (uint8_t)((data[1] & 0xF0u) | (n->tx_counter[e2e_counter] & 0xFu));
        n->tx_counter[e2e_counter] = (uint8_t)((n->tx_counter[e2e_counter] + 1u) & 0xFu);
        data[0] = vawt_e2e_crc(data, (uint8_t)(id & 0xFFu));
    }
    memcpy(f.data, data, 8);
    if (n->send(n->send_ctx, &f) == 0)
        n->frames_sent++;
    else
        n->send_errors++;
}

static void send_command(struct vawt_node *n, int32_t raw, uint32_t tick)
{
    struct vawt_ctrl_command_t m;
    uint8_t data[8];
    memset(&m, 0, sizeof m);
    m.i_l_ref = (int16_t)raw;
    m.tick_echo = tick;
    vawt_ctrl_command_pack(data, &m, sizeof data);
    emit(n, VAWT_CTRL_COMMAND_FRAME_ID, data, TX_COMMAND);
}

static double clamp(double v, double lo, double hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

static void send_status(struct vawt_node *n)
{
    struct vawt_ctrl_status_t m;
    uint8_t data[8];
    const double *est = n->ctl.estimator.est;
    double du = est[1], dw = est[5];
    double q = VAWT_CAL_RATE_QUANT; /* the DBC scale of both rate signals */
    uint8_t health = (uint8_t)(n->health & (VAWT_CAL_H_MEAS_STALE | VAWT_CAL_H_HOLDING));
    if (!(du >= VAWT_CAL_RATE_MIN && du <= VAWT_CAL_RATE_MAX && dw >= VAWT_CAL_RATE_MIN &&
          dw <= VAWT_CAL_RATE_MAX))
        health |= VAWT_CAL_H_EST_SATURATED;
    if (n->param_rejected)
        health |= VAWT_CAL_H_PARAM_REJECTED;
    if (n->param.has_header)
        health |= VAWT_CAL_H_PARAM_LOADING;
    memset(&m, 0, sizeof m);
    m.policy_id = (uint8_t)(n->ctl.policy.policy_id & 0xF);
    m.health = health;
    /* round half to even, as cantools' Python encoder (round) */
    m.d_u_w_dt = (int16_t)nearbyint(clamp(du, VAWT_CAL_RATE_MIN, VAWT_CAL_RATE_MAX) / q);
    m.d_omega_r_dt = (int16_t)nearbyint(clamp(dw, VAWT_CAL_RATE_MIN, VAWT_CAL_RATE_MAX) / q);
    m.param_version = n->ctl.policy.version;
    vawt_ctrl_status_pack(data, &m, sizeof data);
    emit(n, VAWT_CTRL_STATUS_FRAME_ID, data, TX_STATUS);
}

/* ---- frames in ----------------------------------------------------------------------------- */

static void apply_pending(struct vawt_node *n, uint32_t tick)
{
    struct vawt_policy p;
    const struct vawt_block *b = &n->pending;
    int id = b->policy == VAWT_CAL_POLICY_RBF_PAPER ? VAWT_CAL_POLICY_RBF_PAPER
                                                    : VAWT_CAL_POLICY_RBF_RICH;
    if (!n->has_pending)
        return;
    n->has_pending = false;
    if (vawt_policy_rbf(&p, b->theta, b->n_values, id, b->version) != VAWT_THETA_OK) {
        n->param_rejected = true;
        return;
    }
    vawt_ctl_set_policy(&n->ctl, &p);
    if (n->params_applied < VAWT_APPLIED_TICKS_MAX)
        n->applied_ticks[n->params_applied] = tick;
    n->params_applied++;
    n->param_rejected = false;
}

static void on_status(struct vawt_node *n, const struct vawt_plant_status_t *s, double now_s)
{
    uint32_t tick = s->tick;
    uint16_t t16 = (uint16_t)(tick & 0xFFFFu);
    if (s->plant_mode == VAWT_PLANT_STATUS_PLANT_MODE_DONE_CHOICE) {
        n->done = true;
        return;
    }
    n->realtime = s->timing_mode == VAWT_PLANT_STATUS_TIMING_MODE_REALTIME_CHOICE;
    if (!n->has_a || !n->has_b || n->a_tick16 != t16 || n->b_tick16 != t16 ||
        (int64_t)tick <= n->last_tick) {
        n->incomplete_ticks++;
        return;
    }
    apply_pending(n, tick);
    vawt_ctl_step(&n->ctl, n->z);
    n->last_tick = tick;
    n->t_meas = now_s;
    n->health &= (uint8_t)~(VAWT_CAL_H_MEAS_STALE | VAWT_CAL_H_HOLDING);
    n->steps++;
    send_command(n, n->ctl.last_raw, tick);
    if ((n->steps - 1) % VAWT_CAL_STATUS_EVERY == 0) /* steps 1, 11, 21 ... */
        send_status(n);
}

static void on_block(struct vawt_node *n, bool done, const struct vawt_block *b,
                     uint32_t rejected_before)
{
    if (done) {
        n->pending = *b;
        n->has_pending = true;
    } else if (vawt_param_rejected(&n->param) > rejected_before) {
        n->param_rejected = true;
    }
}

static uint16_t running_version(const struct vawt_node *n)
{
    uint16_t v = n->ctl.policy.version;
    return n->has_pending && n->pending.version > v ? n->pending.version : v;
}

/* a consumed, well-formed frame of 8 bytes: range checks, E2E counter, handling */
static int handle(struct vawt_node *n, const struct vawt_frame *f, double now_s)
{
    const uint8_t *d = f->data;
    uint32_t before = vawt_param_rejected(&n->param);
    struct vawt_block b;
    switch (f->id) {
    case VAWT_PLANT_MEAS_A_FRAME_ID: {
        struct vawt_plant_meas_a_t m;
        vawt_plant_meas_a_unpack(&m, d, 8);
        if (!vawt_plant_meas_a_u_w_is_in_range(m.u_w) ||
            !vawt_plant_meas_a_omega_r_is_in_range(m.omega_r) ||
            !vawt_plant_meas_a_meas_a_tick16_is_in_range(m.meas_a_tick16))
            return VAWT_R_OUT_OF_RANGE;
        if (!vawt_e2e_counter_ok(&n->rx[RX_A], m.plant_meas_a_counter, VAWT_CAL_MAX_LOST))
            return VAWT_R_BAD_COUNTER;
        n->has_a = true;
        n->a_tick16 = m.meas_a_tick16;
        n->z[0] = vawt_plant_meas_a_u_w_decode(m.u_w);
        n->z[1] = vawt_plant_meas_a_omega_r_decode(m.omega_r);
        return -1;
    }
    case VAWT_PLANT_MEAS_B_FRAME_ID: {
        struct vawt_plant_meas_b_t m;
        vawt_plant_meas_b_unpack(&m, d, 8);
        if (!vawt_plant_meas_b_i_l_is_in_range(m.i_l) ||
            !vawt_plant_meas_b_v_l_is_in_range(m.v_l) ||
            !vawt_plant_meas_b_meas_b_tick16_is_in_range(m.meas_b_tick16))
            return VAWT_R_OUT_OF_RANGE;
        if (!vawt_e2e_counter_ok(&n->rx[RX_B], m.plant_meas_b_counter, VAWT_CAL_MAX_LOST))
            return VAWT_R_BAD_COUNTER;
        n->has_b = true;
        n->b_tick16 = m.meas_b_tick16;
        n->z[2] = vawt_plant_meas_b_i_l_decode(m.i_l);
        n->z[3] = vawt_plant_meas_b_v_l_decode(m.v_l);
        return -1;
    }
    case VAWT_PLANT_STATUS_FRAME_ID: {
        struct vawt_plant_status_t m;
        vawt_plant_status_unpack(&m, d, 8);
        if (!vawt_plant_status_plant_mode_is_in_range(m.plant_mode) ||
            !vawt_plant_status_faults_is_in_range(m.faults) ||
            !vawt_plant_status_tick_is_in_range(m.tick) ||
            !vawt_plant_status_timing_mode_is_in_range(m.timing_mode))
            return VAWT_R_OUT_OF_RANGE;
        if (!vawt_e2e_counter_ok(&n->rx[RX_STATUS], m.plant_status_counter, VAWT_CAL_MAX_LOST))
            return VAWT_R_BAD_COUNTER;
        on_status(n, &m, now_s);
        return -1;
    }
    case VAWT_PARAM_HEADER_FRAME_ID: {
        struct vawt_param_header_t m;
        vawt_param_header_unpack(&m, d, 8);
        if (!vawt_param_header_block_version_is_in_range(m.block_version) ||
            !vawt_param_header_block_policy_is_in_range(m.block_policy) ||
            !vawt_param_header_block_n_values_is_in_range(m.block_n_values) ||
            !vawt_param_header_block_crc32_is_in_range(m.block_crc32))
            return VAWT_R_OUT_OF_RANGE;
        vawt_param_header(&n->param, m.block_version, m.block_policy, m.block_n_values,
                          m.block_crc32, now_s);
        on_block(n, false, &b, before);
        return -1;
    }
    case VAWT_PARAM_FRESH_FRAME_ID: {
        struct vawt_param_fresh_t m;
        vawt_param_fresh_unpack(&m, d, 8);
        if (!vawt_param_fresh_block_freshness_is_in_range(m.block_freshness))
            return VAWT_R_OUT_OF_RANGE;
        vawt_param_fresh(&n->param, m.block_freshness, now_s);
        on_block(n, false, &b, before);
        return -1;
    }
    case VAWT_PARAM_DATA_FRAME_ID: {
        struct vawt_param_data_t m;
        bool done;
        vawt_param_data_unpack(&m, d, 8);
        if (!vawt_param_data_seg_index_is_in_range(m.seg_index) ||
            !vawt_param_data_seg_data_is_in_range(m.seg_data))
            return VAWT_R_OUT_OF_RANGE;
        done = vawt_param_data(&n->param, m.seg_index, m.seg_data, running_version(n), &b, now_s);
        on_block(n, done, &b, before);
        return -1;
    }
    default: { /* VAWT_PARAM_AUTH_FRAME_ID */
        struct vawt_param_auth_t m;
        bool done;
        vawt_param_auth_unpack(&m, d, 8);
        if (!vawt_param_auth_block_tag_is_in_range(m.block_tag))
            return VAWT_R_OUT_OF_RANGE;
        done = vawt_param_auth(&n->param, m.block_tag, running_version(n), &b, now_s);
        on_block(n, done, &b, before);
        return -1;
    }
    }
}

void vawt_node_rx(struct vawt_node *n, const struct vawt_frame *f, double now_s)
{
    int e2e, reason;
    n->frames_received++;
    if (f->flags & (VAWT_FRAME_EXTENDED | VAWT_FRAME_REMOTE | VAWT_FRAME_ERROR)) {
        n->rejects[VAWT_R_UNKNOWN_ID]++;
        return;
    }
    switch (f->id) {
    case VAWT_PLANT_MEAS_A_FRAME_ID:
    case VAWT_PLANT_MEAS_B_FRAME_ID:
    case VAWT_PLANT_STATUS_FRAME_ID:
        e2e = 1;
        break;
    case VAWT_PARAM_HEADER_FRAME_ID:
    case VAWT_PARAM_DATA_FRAME_ID:
    case VAWT_PARAM_FRESH_FRAME_ID:
    case VAWT_PARAM_AUTH_FRAME_ID:
        e2e = 0;
        break;
    case VAWT_CTRL_COMMAND_FRAME_ID:
    case VAWT_CTRL_STATUS_FRAME_ID:
        n->ignored++; /* a DBC message this node does not consume */
        return;
    default:
        n->rejects[VAWT_R_UNKNOWN_ID]++;
        return;
    }
    if (f->len != 8) {
        n->rejects[VAWT_R_BAD_DLC]++;
        return;
    }
    if (e2e && vawt_e2e_crc(f->data, (uint8_t)(f->id & 0xFFu)) != f->data[0]) {
        n->rejects[VAWT_R_BAD_CRC]++;
        return;
    }
    reason = handle(n, f, now_s);
    if (reason >= 0)
        n->rejects[reason]++;
}

void vawt_node_cycle(struct vawt_node *n, double now_s)
{
    if (n->param.has_header) {
        uint32_t before = vawt_param_rejected(&n->param);
        vawt_param_expire(&n->param, now_s); /* a transfer that stopped half-way: truncated */
        if (vawt_param_rejected(&n->param) > before)
            n->param_rejected = true;
    }
    if (!n->realtime || n->last_tick < 0)
        return;
    if (now_s - n->t_meas > VAWT_CAL_STALE_S) {
        if (!(n->health & VAWT_CAL_H_MEAS_STALE))
            n->stale_events++;
        n->health |= VAWT_CAL_H_MEAS_STALE | VAWT_CAL_H_HOLDING;
        n->held_commands++;
        send_command(n, n->ctl.last_raw, (uint32_t)n->last_tick);
        send_status(n);
    }
}

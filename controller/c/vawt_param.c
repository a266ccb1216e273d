/* See vawt_param.h; each function follows its counterpart in dbc/paramblock.py and dbc/auth.py. */
#include "vawt_param.h"

#include <math.h>
#include <string.h>

#include "vawt_calib.h"
#include "vawt_sha256.h"

const char *const vawt_param_reject_names[VAWT_P_N_REASONS] = {
    "truncated", "bad_crc", "bad_tag", "stale", "out_of_range", "state_error"};

static uint32_t crc32_update(uint32_t crc, const uint8_t *data, size_t n)
{
    size_t i;
    int bit;
    for (i = 0; i < n; i++) {
        crc ^= data[i];
        for (bit = 0; bit < 8; bit++)
            crc = (crc & 1u) ? (crc >> 1) ^ 0xEDB88320u : crc >> 1;
    }
    return crc;
}

uint32_t vawt_block_crc32(uint16_t version, uint8_t policy, const uint8_t *payload, int n_values)
{
    uint8_t head[4] = {(uint8_t)version, (uint8_t)(version >> 8), policy, (uint8_t)n_values};
    uint32_t crc = crc32_update(0xFFFFFFFFu, head, sizeof head);
    return crc32_update(crc, payload, (size_t)n_values * 8u) ^ 0xFFFFFFFFu;
}

static void put_le(uint8_t *out, uint64_t v, int n)
{
    int i;
    for (i = 0; i < n; i++)
        out[i] = (uint8_t)(v >> (8 * i));
}

static void reset(struct vawt_param *p)
{
    p->has_header = false;
    p->has_fresh = false;
    p->n_segs = 0;
    p->payload_done = false;
    p->t_last = 0.0;
}

static void reject(struct vawt_param *p, enum vawt_param_reject reason)
{
    p->rejects[reason]++;
    p->discard = true;
    reset(p);
}

void vawt_param_init(struct vawt_param *p, const uint8_t *key, size_t key_len,
                     uint32_t highest_freshness, vawt_theta_check check,
                     vawt_freshness_store store, void *store_ctx, double timeout_s)
{
    memset(p, 0, sizeof *p);
    p->key = key;
    p->key_len = key_len;
    p->highest_freshness = highest_freshness;
    p->check = check;
    p->store = store;
    p->store_ctx = store_ctx;
    p->timeout_s = timeout_s;
    reset(p);
}

uint32_t vawt_sum(const uint32_t *counts, int n)
{
    uint32_t sum = 0;
    int i;
    for (i = 0; i < n; i++)
        sum += counts[i];
    return sum;
}

uint32_t vawt_param_rejected(const struct vawt_param *p)
{
    return vawt_sum(p->rejects, VAWT_P_N_REASONS);
}

void vawt_param_expire(struct vawt_param *p, double now_s)
{
    if (p->has_header && now_s - p->t_last > p->timeout_s)
        reject(p, VAWT_P_TRUNCATED);
}

bool vawt_param_header(struct vawt_param *p, uint16_t version, uint8_t policy, uint8_t n_values,
                       uint32_t crc32, double now_s)
{
    vawt_param_expire(p, now_s);
    if (p->has_header)
        p->rejects[VAWT_P_TRUNCATED]++; /* a new header aborts an unfinished block */
    reset(p);
    p->has_header = true;
    p->version = version;
    p->policy = policy;
    p->n_values = n_values;
    p->crc32 = crc32;
    p->t_last = now_s;
    p->discard = false;
    return false;
}

/* the common start of ParamFresh, ParamData and ParamAuth: false when the frame is dropped */
static bool in_block(struct vawt_param *p, double now_s)
{
    vawt_param_expire(p, now_s);
    if (!p->has_header) {
        if (!p->discard)
            reject(p, VAWT_P_TRUNCATED); /* a piece of a block whose header was not heard */
        return false;
    }
    p->t_last = now_s;
    return true;
}

bool vawt_param_fresh(struct vawt_param *p, uint32_t freshness, double now_s)
{
    if (p->key == NULL) {
        vawt_param_expire(p, now_s);
        return false; /* without a key, freshness and tag are ignored: CRC alone */
    }
    if (!in_block(p, now_s))
        return false;
    if (p->n_segs > 0 || p->has_fresh) {
        reject(p, VAWT_P_TRUNCATED);
        return false;
    }
    p->has_fresh = true;
    p->fresh = freshness;
    return false;
}

static bool tag_ok(const struct vawt_param *p, uint64_t tag)
{
    struct vawt_hmac h;
    uint8_t head[12], digest[32], want[8];
    uint8_t diff = 0;
    int i;
    put_le(head, p->version, 2);
    head[2] = p->policy;
    head[3] = p->n_values;
    put_le(head + 4, p->crc32, 4);
    put_le(head + 8, p->fresh, 4);
    vawt_hmac_init(&h, p->key, p->key_len);
    vawt_hmac_update(&h, (const uint8_t *)VAWT_CAL_TAG_DOMAIN, sizeof VAWT_CAL_TAG_DOMAIN - 1);
    vawt_hmac_update(&h, head, sizeof head);
    vawt_hmac_update(&h, p->payload, (size_t)p->n_values * 8u);
    vawt_hmac_final(&h, digest);
    put_le(want, tag, 8);
    for (i = 0; i < 8; i++) /* constant time */
        diff |= (uint8_t)(digest[i] ^ want[i]);
    return diff == 0;
}

static double get_double(const uint8_t *b)
{
    uint64_t bits = 0;
    double v;
    int i;
    for (i = 7; i >= 0; i--)
        bits = bits << 8 | b[i];
    memcpy(&v, &bits, sizeof v);
    return v;
}

static bool finish(struct vawt_param *p, bool keyed, uint64_t tag, uint16_t running_version,
                   struct vawt_block *out)
{
    int n = p->n_values, i;
    bool ok;
    if (keyed && !tag_ok(p, tag)) {
        reject(p, VAWT_P_BAD_TAG);
        return false;
    }
    if (p->version <= running_version || (keyed && p->fresh <= p->highest_freshness)) {
        reject(p, VAWT_P_STALE);
        return false;
    }
    ok = (p->policy == VAWT_CAL_POLICY_RBF_PAPER && n == VAWT_CAL_N_PAPER) ||
         (p->policy == VAWT_CAL_POLICY_RBF_RICH && n == VAWT_CAL_N_RICH);
    for (i = 0; ok && i < n; i++) {
        out->theta[i] = get_double(p->payload + 8 * i);
        ok = isfinite(out->theta[i]) && fabs(out->theta[i]) <= VAWT_CAL_THETA_ABS_MAX &&
             (i >= 6 || out->theta[i] > 0.0);
    }
    if (!ok || (p->check != NULL && p->check(out->theta, n) != 0)) {
        reject(p, VAWT_P_OUT_OF_RANGE);
        return false;
    }
    if (keyed) {
        if (p->store(p->store_ctx, p->fresh) != 0) { /* recorded before the block can run */
            reject(p, VAWT_P_STATE_ERROR);
            return false;
        }
        if (p->fresh > p->highest_freshness)
            p->highest_freshness = p->fresh;
    }
    out->version = p->version;
    out->policy = p->policy;
    out->n_values = n;
    out->freshness = keyed ? p->fresh : 0;
    reset(p);
    p->accepted++;
    return true;
}

bool vawt_param_data(struct vawt_param *p, uint8_t index, uint64_t seg, uint16_t running_version,
                     struct vawt_block *out, double now_s)
{
    int n_seg;
    if (!in_block(p, now_s))
        return false;
    n_seg = (8 * p->n_values + VAWT_PARAM_SEG_BYTES - 1) / VAWT_PARAM_SEG_BYTES;
    if (index != p->n_segs + 1 || index > n_seg) {
        reject(p, VAWT_P_TRUNCATED); /* a missing, repeated or extra segment */
        return false;
    }
    put_le(p->payload + VAWT_PARAM_SEG_BYTES * p->n_segs, seg, VAWT_PARAM_SEG_BYTES);
    p->n_segs++;
    if (index < n_seg)
        return false;
    if (vawt_block_crc32(p->version, p->policy, p->payload, p->n_values) != p->crc32) {
        reject(p, VAWT_P_BAD_CRC);
        return false;
    }
    if (p->key == NULL)
        return finish(p, false, 0, running_version, out);
    if (!p->has_fresh) {
        reject(p, VAWT_P_BAD_TAG); /* no ParamFresh: an unauthenticated block */
        return false;
    }
    p->payload_done = true; /* wait for its ParamAuth */
    return false;
}

bool vawt_param_auth(struct vawt_param *p, uint64_t tag, uint16_t running_version,
                     struct vawt_block *out, double now_s)
{
    if (p->key == NULL) {
        vawt_param_expire(p, now_s);
        return false;
    }
    if (!in_block(p, now_s))
        return false;
    if (!p->payload_done) {
        reject(p, VAWT_P_TRUNCATED); /* a tag before the last segment */
        return false;
    }
    return finish(p, true, tag, running_version, out);
}

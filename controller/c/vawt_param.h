/* The parameter block of docs/bus.md ("Parameter block"): ParamHeader [+ ParamFresh] + ParamData
 * [+ ParamAuth] reassembled and checked in the order of dbc/paramblock.py (ParamAssembler):
 * sequence, CRC-32, with a key the HMAC-SHA256 tag, freshness and version, values. No heap. */
#ifndef VAWT_PARAM_H
#define VAWT_PARAM_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define VAWT_PARAM_MAX_VALUES 42
#define VAWT_PARAM_SEG_BYTES 7

/* block reject reasons, the order and names of dbc.paramblock.BLOCK_REJECT_REASONS (+ state) */
enum vawt_param_reject { VAWT_P_TRUNCATED, VAWT_P_BAD_CRC, VAWT_P_BAD_TAG, VAWT_P_STALE,
                         VAWT_P_OUT_OF_RANGE, VAWT_P_STATE_ERROR, VAWT_P_N_REASONS };
extern const char *const vawt_param_reject_names[VAWT_P_N_REASONS];

/* a whole, valid block */
struct vawt_block {
    uint16_t version;
    uint8_t policy;     /* 4 rbf-paper, 5 rbf-rich */
    int n_values;
    double theta[VAWT_PARAM_MAX_VALUES];
    uint32_t freshness;
};

/* what the controller checks on top (its policy's own rule): 0 when the theta is accepted */
typedef int (*vawt_theta_check)(const double *theta, int n);
/* record an accepted freshness durably before the block may run: 0 on success */
typedef int (*vawt_freshness_store)(void *ctx, uint32_t freshness);

struct vawt_param {
    /* configuration */
    const uint8_t *key;  /* NULL: no key, blocks are accepted on CRC-32 alone */
    size_t key_len;
    uint32_t highest_freshness;  /* the highest freshness ever accepted */
    vawt_theta_check check;
    vawt_freshness_store store;
    void *store_ctx;
    double timeout_s;    /* wall seconds between two frames of one block */
    /* the block in transfer */
    bool has_header;
    uint16_t version;
    uint8_t policy;
    uint8_t n_values;
    uint32_t crc32;
    bool has_fresh;
    uint32_t fresh;
    int n_segs;
    bool payload_done;   /* keyed: every segment in, CRC good, waiting for ParamAuth */
    uint8_t payload[VAWT_PARAM_MAX_VALUES * 8 + VAWT_PARAM_SEG_BYTES];
    double t_last;
    bool discard;        /* the rest of a rejected block: dropped, not counted again */
    /* figures */
    uint32_t rejects[VAWT_P_N_REASONS];
    uint32_t accepted;
};

void vawt_param_init(struct vawt_param *p, const uint8_t *key, size_t key_len,
                     uint32_t highest_freshness, vawt_theta_check check,
                     vawt_freshness_store store, void *store_ctx, double timeout_s);
/* the sum of n counters (reject counts) */
uint32_t vawt_sum(const uint32_t *counts, int n);
uint32_t vawt_param_rejected(const struct vawt_param *p);
/* count an unfinished block whose last frame is older than the timeout as truncated */
void vawt_param_expire(struct vawt_param *p, double now_s);
/* one decoded frame; true (and *out filled) when a block passed every check */
bool vawt_param_header(struct vawt_param *p, uint16_t version, uint8_t policy, uint8_t n_values,
                       uint32_t crc32, double now_s);
bool vawt_param_fresh(struct vawt_param *p, uint32_t freshness, double now_s);
bool vawt_param_data(struct vawt_param *p, uint8_t index, uint64_t seg, uint16_t running_version,
                     struct vawt_block *out, double now_s);
bool vawt_param_auth(struct vawt_param *p, uint64_t tag, uint16_t running_version,
                     struct vawt_block *out, double now_s);
/* zlib's CRC-32 of BlockVersion (u16 LE), BlockPolicy, BlockNValues and the payload */
uint32_t vawt_block_crc32(uint16_t version, uint8_t policy, const uint8_t *payload, int n_values);

#endif

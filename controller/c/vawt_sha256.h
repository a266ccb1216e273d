/* SHA-256 (FIPS 180-4) and HMAC-SHA256 (RFC 2104) for the parameter block's tag (docs/bus.md,
 * "Parameter block"); no heap, streaming. */
#ifndef VAWT_SHA256_H
#define VAWT_SHA256_H

#include <stddef.h>
#include <stdint.h>

struct vawt_sha256 {
    uint32_t h[8];
    uint64_t bytes;     /* message length so far */
    uint8_t block[64];
    size_t used;        /* bytes in block */
};

void vawt_sha256_init(struct vawt_sha256 *s);
void vawt_sha256_update(struct vawt_sha256 *s, const uint8_t *data, size_t n);
void vawt_sha256_final(struct vawt_sha256 *s, uint8_t out[32]);

struct vawt_hmac {
    struct vawt_sha256 inner;
    uint8_t opad_key[64]; /* the key block XOR 0x5c, for the outer hash */
};

void vawt_hmac_init(struct vawt_hmac *h, const uint8_t *key, size_t key_len);
void vawt_hmac_update(struct vawt_hmac *h, const uint8_t *data, size_t n);
void vawt_hmac_final(struct vawt_hmac *h, uint8_t out[32]);

#endif

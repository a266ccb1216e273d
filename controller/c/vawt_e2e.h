/* AUTOSAR E2E profile 2 of docs/bus.md ("E2E protection"): the CRC-8 (CRC8H2F) over bytes 1..7
 * plus the data ID, and the receiver's alive-counter rule (dbc/codec.py, Decoder._counter_ok). */
#ifndef VAWT_E2E_H
#define VAWT_E2E_H

#include <stdbool.h>
#include <stdint.h>

/* the receiver's counter state of one frame ID */
struct vawt_counter_rx {
    bool has_last;
    uint8_t last;
    bool has_candidate;
    uint8_t candidate;
};

/* CRC-8, polynomial 0x2F, initial 0xFF, final XOR 0xFF, over data[1..7] then data_id */
uint8_t vawt_e2e_crc(const uint8_t data[8], uint8_t data_id);
/* whether counter c is accepted (and the state moved): 1 .. 1 + max_lost ahead, or a resync */
bool vawt_e2e_counter_ok(struct vawt_counter_rx *rx, uint8_t c, int max_lost);

#endif

/* See vawt_e2e.h. */
#include "vawt_e2e.h"

static uint8_t crc_byte(uint8_t crc, uint8_t byte)
{
    int bit;
    crc ^= byte;
    for (bit = 0; bit < 8; bit++)
        crc = (uint8_t)((crc & 0x80u) ? ((unsigned)crc << 1) ^ 0x2Fu : (unsigned)crc << 1);
    return crc;
}

uint8_t vawt_e2e_crc(const uint8_t data[8], uint8_t data_id)
{
    uint8_t crc = 0xFFu;
    int i;
    for (i = 1; i < 8; i++)
        crc = crc_byte(crc, data[i]);
    return (uint8_t)(crc_byte(crc, data_id) ^ 0xFFu);
}

bool vawt_e2e_counter_ok(struct vawt_counter_rx *rx, uint8_t c, int max_lost)
{
    uint8_t delta;
    if (!rx->has_last) {
        rx->has_last = true;
        rx->last = c;
        return true;
    }
    delta = (uint8_t)((c - rx->last) & 0xFu);
    if (delta >= 1 && delta <= 1 + max_lost) {
        rx->last = c;
        rx->has_candidate = false;
        return true;
    }
    if (delta != 0 && rx->has_candidate && ((c - rx->candidate) & 0xFu) == 1) {
        rx->last = c; /* two consecutive frames agree: the sender restarted; resync */
        rx->has_candidate = false;
        return true;
    }
    if (delta != 0) {
        rx->has_candidate = true;
        rx->candidate = c;
    }
    return false;
}

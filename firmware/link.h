/* link.h: the frame link of main.c that the real-time mode (realtime.c) sends through.
 *
 * One transmit path for every frame the firmware sends: a whole frame goes into the board's
 * transmit queue or none of it (counted), so the UART never makes the firmware wait and the host
 * never sees half a frame. Reals travel in the core's hemsmc_real, little-endian. */
#ifndef HEMSMC_LINK_H
#define HEMSMC_LINK_H

#include <stddef.h>
#include <stdint.h>

#include "hemsmc_core.h"

/* Queue the n wire bytes of one frame, or nothing when the queue has less room; 1 when queued. */
int hemsmc_link_transmit(const uint8_t *wire, size_t n);
/* Frames not queued since boot (the real-time report carries those of its run). */
uint32_t hemsmc_link_tx_dropped(void);

/* Where a sender builds its frames: the payload (type, seq, body at payload + 2) and its wire
 * bytes, kept after sending (main.c answers a retried request from them). */
typedef struct {
    uint8_t *payload;
    uint8_t *wire;
    size_t wire_len;
} hemsmc_link_out;

/* Frame the payload of out (type and seq set here, the body already at payload + 2) and queue it;
 * 1 when queued (out->wire_len is the frame's length either way). */
int hemsmc_link_send(hemsmc_link_out *out, uint8_t type, uint8_t seq, size_t body_len);
/* An ERROR (protocol.h): error, type of the request, field (byte offset in the request's body,
 * HEMSMC_FIELD_LENGTH or HEMSMC_FIELD_NONE), expected (the body length due, or 0xFF) */
void hemsmc_link_error(hemsmc_link_out *out, uint8_t seq, uint8_t error, uint8_t type, uint8_t field,
                       uint8_t expected);
/* 1 when a request's body has the length it must have, else an ERROR that says which */
int hemsmc_link_length_ok(hemsmc_link_out *out, uint8_t seq, uint8_t type, size_t len, size_t want);

void hemsmc_put_real(uint8_t *p, hemsmc_real v);
hemsmc_real hemsmc_get_real(const uint8_t *p);

/* time * hz as ticks without overflow (amount in units of 1/per_second s); saturates at 2^32 - 1 */
uint32_t hemsmc_ticks_of(uint64_t amount, uint64_t per_second, uint32_t hz);

#endif

/* The firmware's codec as a shared library for the differential test of host/link/protocol.py:
 * one decoder, fed byte by byte, and the encoder. Built with -DHEMSMC_FRAME_MAX=N. */
#include "protocol.h"

static hemsmc_rx rx;

void shim_reset(void)
{
    hemsmc_rx_init(&rx);
}

/* returns the payload length (> 0), 0 (no frame ended) or -1 (a bad frame ended) */
int shim_byte(uint8_t byte, uint8_t *payload)
{
    return hemsmc_rx_byte(&rx, byte, payload, HEMSMC_FRAME_MAX);
}

uint32_t shim_frames_bad(void)
{
    return rx.frames_bad;
}

size_t shim_encode(const uint8_t *payload, size_t n, uint8_t *wire)
{
    return hemsmc_frame_encode(payload, n, wire);
}

size_t shim_frame_max(void)
{
    return HEMSMC_FRAME_MAX;
}

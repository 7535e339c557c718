/* protocol.c: COBS framing, CRC-32 (IEEE 802.3, reflected, as zlib's crc32). */
#include "protocol.h"

uint32_t hemsmc_crc32(const uint8_t *data, size_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    int b;
    for (i = 0; i < n; ++i) {
        crc ^= data[i];
        for (b = 0; b < 8; ++b)
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

void hemsmc_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

void hemsmc_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

uint16_t hemsmc_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

uint32_t hemsmc_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

/* COBS: every zero is replaced by the distance to the next zero; blocks of 254 non-zero bytes
 * get a 0xFF code without an implied zero. */
static size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t read = 0, write = 1, code_at = 0;
    uint8_t code = 1;
    while (read < n) {
        if (in[read] == 0) {
            out[code_at] = code;
            code = 1;
            code_at = write++;
        } else {
            out[write++] = in[read];
            if (++code == 0xFF) {
                out[code_at] = code;
                code = 1;
                code_at = write++;
            }
        }
        ++read;
    }
    out[code_at] = code;
    return write;
}

size_t hemsmc_frame_encode(const uint8_t *payload, size_t n, uint8_t *wire)
{
    uint8_t tmp[HEMSMC_FRAME_MAX + 4];
    size_t i, len;
    for (i = 0; i < n; ++i)
        tmp[i] = payload[i];
    hemsmc_put_u32(tmp + n, hemsmc_crc32(payload, n));
    wire[0] = 0;
    len = 1 + cobs_encode(tmp, n + 4, wire + 1);
    wire[len++] = 0;
    return len;
}

void hemsmc_rx_init(hemsmc_rx *rx)
{
    rx->len = 0;
    rx->overflow = 0;
    rx->frames_ok = 0;
    rx->frames_bad = 0;
}

/* decode rx->buf in place into out; returns the decoded length or -1 */
static int cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    size_t read = 0, write = 0;
    while (read < n) {
        const uint8_t code = in[read++];
        uint8_t k;
        if (code == 0)
            return -1;
        for (k = 1; k < code; ++k) {
            if (read >= n || write >= cap)
                return -1;
            out[write++] = in[read++];
        }
        if (code != 0xFF && read < n) {
            if (write >= cap)
                return -1;
            out[write++] = 0;
        }
    }
    return (int)write;
}

int hemsmc_rx_byte(hemsmc_rx *rx, uint8_t byte, uint8_t *payload, size_t cap)
{
    uint8_t tmp[HEMSMC_FRAME_MAX + 4];
    size_t i;
    int n;
    if (byte != 0) {
        if (rx->len < sizeof rx->buf)
            rx->buf[rx->len++] = byte;
        else
            rx->overflow = 1;
        return HEMSMC_RX_NONE;
    }
    if (rx->len == 0 && !rx->overflow)
        return HEMSMC_RX_NONE;   /* an empty frame: a bare delimiter, used to flush a line */
    n = rx->overflow ? -1 : cobs_decode(rx->buf, rx->len, tmp, sizeof tmp);
    rx->len = 0;
    rx->overflow = 0;
    if (n < 6 || (size_t)(n - 4) > cap
        || hemsmc_crc32(tmp, (size_t)(n - 4)) != hemsmc_get_u32(tmp + n - 4)) {
        rx->frames_bad++;
        return HEMSMC_RX_BAD;
    }
    for (i = 0; i < (size_t)(n - 4); ++i)
        payload[i] = tmp[i];
    rx->frames_ok++;
    return n - 4;
}

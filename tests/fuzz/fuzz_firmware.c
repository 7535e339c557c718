/* libFuzzer harness of the firmware: main.c with a stubbed board, run pass by pass on a fake clock.
 *
 * FUZZ_HANDLERS = 0 (the byte stream): the input is what arrives on the UART, one byte per pass,
 *   a byte time apart.
 * FUZZ_HANDLERS = 1 (the handlers past the CRC): the input is a script of operations: a payload
 *   framed with a correct CRC, raw garbage, an idle gap, the last frame again (a retry), or a
 *   transmit stall (a host that stops reading) switched on or off.
 * The fake clock starts where the input says, so that the tick counter wraps during a run; every
 * run ends with silence longer than link.safe_timeout.
 *
 * Invariants asserted after every pass (abort() on a violation, which libFuzzer reports):
 *  - every frame out decodes (COBS and CRC), has a known type and that type's exact length;
 *  - every DAC code written is in 0 .. 2^dac.bits;
 *  - a RESPONSE that says "committed" carries the code written in that pass, one that does not
 *    comes with no DAC write but the safe code;
 *  - a retry (the same request again) changes no state: workspace, DAC and session as they were,
 *    and its answer is the first answer again (or ERROR SAFE_SINCE after the safe state);
 *  - once safe_timeout has passed since the last accepted committed update, the DAC is at the safe
 *    code, and not before (whatever arrived meanwhile); the SAFE report goes out as soon as the
 *    transmit queue has room. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifndef HEMSMC_NO_MAIN
#define HEMSMC_NO_MAIN
#endif
#include "main.c"

#ifndef FUZZ_HANDLERS
#define FUZZ_HANDLERS 0
#endif
#ifndef FUZZ_TICK_HZ
#define FUZZ_TICK_HZ 1000000u
#endif

#include <stdio.h>

#define CHECK(cond)                                                                                \
    do {                                                                                           \
        if (!(cond))                                                                               \
            fuzz_fail(#cond, __LINE__);                                                            \
    } while (0)

static void fuzz_fail(const char *what, int line)
{
    fprintf(stderr, "invariant violated, fuzz_firmware.c:%d: %s\n", line, what);
    abort();
}

/* ---- the stub board ---- */
static uint64_t now;                  /* fake time in ticks; the firmware sees its low 32 bits */
static const uint8_t *uart_in;
static size_t uart_in_len, uart_in_pos;
static int tx_stalled;
static uint8_t tx_buf[HEMSMC_WIRE_MAX(HEMSMC_FRAME_MAX) * 4];
static size_t tx_len;                 /* bytes written in this pass */
static uint32_t dac_writes_in_pass, dac_now, dac_first_in_pass;

void hemsmc_hal_init(void) {}

int hemsmc_hal_uart_read(uint8_t *byte)
{
    if (uart_in_pos >= uart_in_len)
        return 0;
    *byte = uart_in[uart_in_pos++];
    return 1;
}

size_t hemsmc_hal_uart_tx_free(void)
{
    return tx_stalled ? 0 : sizeof tx_buf - tx_len;
}

void hemsmc_hal_uart_write(const uint8_t *buf, size_t n)
{
    CHECK(!tx_stalled && n <= sizeof tx_buf - tx_len);
    memcpy(tx_buf + tx_len, buf, n);
    tx_len += n;
}

void hemsmc_hal_poll(void) {}

uint32_t hemsmc_hal_ticks(void)
{
    return (uint32_t)now;
}

uint32_t hemsmc_hal_tick_hz(void)
{
    return FUZZ_TICK_HZ;
}

void hemsmc_hal_dac_write(uint32_t code)
{
    CHECK(code <= (1u << HEMSMC_DAC_BITS));
    if (dac_writes_in_pass++ == 0)
        dac_first_in_pass = code;
    dac_now = code;
}

void hemsmc_hal_control_timer_start(uint32_t rate_hz)
{
    (void)rate_hz;
}

void hemsmc_hal_control_timer_stop(void) {}

uint32_t hemsmc_hal_strain_read(void)
{
    return 0;
}

/* ---- what the harness knows, independently of the firmware's own state ---- */
static const uint64_t SAFE_TICKS = (uint64_t)HEMSMC_SAFE_TIMEOUT_US * FUZZ_TICK_HZ / 1000000u;
static hemsmc_rx shadow;              /* decodes the input as the firmware does */
static hemsmc_rx out_rx;              /* decodes the output */
static uint8_t shadow_frame[HEMSMC_FRAME_MAX];
static uint8_t last_req[HEMSMC_FRAME_MAX], last_reply[HEMSMC_FRAME_MAX];
static size_t last_req_len, last_reply_len;
static int have_last_req, went_safe_since_req;
static int armed_h;                   /* a committed update has been accepted this session */
static uint64_t t_commit;
static uint32_t committed_code;
static int safe_h, safe_report_due;
static uint64_t t_fire;
static uint64_t period_ticks_h(void)
{
    const uint64_t t = (uint64_t)HEMSMC_CONTROL_PERIOD_NS * FUZZ_TICK_HZ / 1000000000u;
    return t ? t : 1;
}
#define PERIOD_TICKS period_ticks_h()

static size_t reply_body_len(uint8_t type)
{
    const size_t R = sizeof(hemsmc_real);
    switch (type) {
    case HEMSMC_MSG_HELLO_ACK:
        return 26;
    case HEMSMC_MSG_RESPONSE:
        return 8 + 4 * R;
#ifdef HEMSMC_WITH_PLANT
    case HEMSMC_MSG_SIM_ACK:
        return 0;
    case HEMSMC_MSG_SIM_ROWS:
        return 8 + 4 * R + 12 + 16 * HEMSMC_CONTROL_PERIOD;
#endif
    case HEMSMC_MSG_SAFE:
        return 5;
    case HEMSMC_MSG_SAFE_HELD:
        return 6;
    case HEMSMC_MSG_ERROR:
        return 4;
    default:
        return (size_t)-1;
    }
}

/* The core's promise (hemsmc_core.h): finite input within the strain and rate limits is accepted */
static int input_valid(const uint8_t *p)
{
    hemsmc_real v[3];
    int k;
    memcpy(v, p, sizeof v);
    for (k = 0; k < 3; ++k) {   /* the limits in the core's real type, as the core compares */
        const hemsmc_real lim = (hemsmc_real)(k < 2 ? HEMSMC_INPUT_STRAIN_MAX : HEMSMC_INPUT_RATE_MAX);
        if (!(v[k] >= -lim && v[k] <= lim))
            return 0;
    }
    return 1;
}

/* One pass of the firmware at the current fake time, then every invariant. */
static void pass(void)
{
    static hemsmc_workspace ws_before;
    uint8_t out[HEMSMC_FRAME_MAX];
    int completed = 0, retry = 0, is_hello = 0, is_commit = 0, n;
    const int stale_before = went_safe_since_req, safe_before = safe;
    size_t req_len = 0, i;
    tx_len = 0;
    dac_writes_in_pass = 0;
    if (uart_in_pos < uart_in_len) {
        n = hemsmc_rx_byte(&shadow, uart_in[uart_in_pos], shadow_frame, sizeof shadow_frame);
        if (n > 0) {
            completed = 1;
            req_len = (size_t)n;
            retry = have_last_req && req_len == last_req_len && !memcmp(shadow_frame, last_req, req_len);
            is_hello = shadow_frame[0] == HEMSMC_MSG_HELLO && req_len == 2 + 4 && !retry;
            is_commit = shadow_frame[0] == HEMSMC_MSG_UPDATE && req_len == 2 + 1 + 3 * sizeof(hemsmc_real)
                        && shadow_frame[2] == HEMSMC_UPDATE_COMMIT && !retry && input_valid(shadow_frame + 3);
        }
    }
    if (retry)
        memcpy(&ws_before, &ws, sizeof ws);
    firmware_poll();

    /* what the request did to the session */
    if (is_hello) {                               /* a new session: as after a boot */
        CHECK(dac_writes_in_pass == 1 && dac_now == HEMSMC_SAFE_CODE);
        armed_h = 0;
        safe_h = 1;
        safe_report_due = 0;
    }
    if (is_commit) {                              /* accepted: the watchdog starts again */
        CHECK(dac_writes_in_pass == 1);
        armed_h = 1;
        safe_h = 0;
        t_commit = now;
        committed_code = dac_now;
    }
    if (retry) {                                  /* changes nothing (but a safe state now due) */
        CHECK(!memcmp(&ws_before, &ws, sizeof ws));
        CHECK(dac_writes_in_pass == 0
              || (dac_writes_in_pass == 1 && dac_now == HEMSMC_SAFE_CODE && !safe_before));
    }
    if (completed && !retry) {
        memcpy(last_req, shadow_frame, req_len);
        last_req_len = req_len;
        last_reply_len = 0;
        have_last_req = 1;
        went_safe_since_req = 0;
    }

    /* the watchdog: safe exactly when safe_timeout has passed since the last accepted commit */
    if (armed_h) {
        if (now - t_commit > SAFE_TICKS) {
            CHECK(dac_now == HEMSMC_SAFE_CODE);
            if (!safe_h) {
                safe_h = 1;
                safe_report_due = 1;
                went_safe_since_req = 1;
                t_fire = now;
            }
        } else {
            CHECK(dac_now == committed_code);
        }
    }

    /* every frame out decodes, with its type's exact length, and says what happened */
    for (i = 0; i < tx_len; ++i) {
        n = hemsmc_rx_byte(&out_rx, tx_buf[i], out, sizeof out);
        CHECK(n != HEMSMC_RX_BAD);
        if (n <= 0)
            continue;
        CHECK((size_t)n == 2 + reply_body_len(out[0]));
        if (out[0] == HEMSMC_MSG_SAFE) {
            CHECK(safe_report_due && out[1] == 0 && out[2] == HEMSMC_SAFE_SILENCE);
            safe_report_due = 0;
            continue;
        }
        if (out[0] == HEMSMC_MSG_SAFE_HELD) {
            CHECK(out[1] == 0 && hemsmc_get_u16(out + 2) == HEMSMC_SAFE_CODE);
            CHECK(hemsmc_get_u32(out + 4) <= (now - t_fire) / PERIOD_TICKS);
            continue;
        }
        CHECK(completed && out[1] == shadow_frame[1]);     /* an answer to this pass's request */
        if (retry) {
            if (stale_before)
                CHECK(out[0] == HEMSMC_MSG_ERROR && out[2] == HEMSMC_ERR_SAFE_SINCE);
            else if (last_reply_len)          /* the answer seen first (none if it was dropped) */
                CHECK((size_t)n == last_reply_len && !memcmp(out, last_reply, (size_t)n));
            else if (out[0] != HEMSMC_MSG_ERROR || out[2] != HEMSMC_ERR_SAFE_SINCE) {
                memcpy(last_reply, out, (size_t)n);
                last_reply_len = (size_t)n;
            }
            continue;
        }
        memcpy(last_reply, out, (size_t)n);
        last_reply_len = (size_t)n;
        if (out[0] == HEMSMC_MSG_RESPONSE) {
            if (out[2] & HEMSMC_STATUS_COMMITTED)
                CHECK(is_commit && dac_writes_in_pass == 1 && dac_now == hemsmc_get_u16(out + 3));
            else
                CHECK(dac_writes_in_pass == 0 || dac_now == HEMSMC_SAFE_CODE);
        }
    }
    /* a SAFE report waits only for room in the transmit queue: any pass that has room sends it */
    if (!tx_stalled)
        CHECK(!safe_report_due);
}

static void advance(uint64_t ticks)
{
    now += ticks;
}

/* Idle for `ticks`: passes at most a quarter of safe_timeout apart (and at least one). */
static void idle(uint64_t ticks)
{
    const uint64_t step = SAFE_TICKS / 4 + 1;
    while (ticks > 0) {
        const uint64_t dt = ticks < step ? ticks : step;
        advance(dt);
        pass();
        ticks -= dt;
    }
}

static void feed(const uint8_t *bytes, size_t n)
{
    const uint64_t byte_ticks = FUZZ_TICK_HZ / 11520u + 1;   /* 115200 baud */
    uart_in = bytes;
    uart_in_len = n;
    uart_in_pos = 0;
    while (uart_in_pos < uart_in_len) {
        advance(byte_ticks);
        pass();
    }
    uart_in_len = uart_in_pos = 0;
}

static void start(uint32_t clock0)
{
    now = clock0;
    tx_stalled = 0;
    tx_len = 0;
    hemsmc_rx_init(&shadow);
    hemsmc_rx_init(&out_rx);
    have_last_req = went_safe_since_req = 0;
    armed_h = 0;
    safe_h = 1;
    safe_report_due = 0;
    dac_writes_in_pass = 0;
    firmware_init();
    CHECK(dac_now == HEMSMC_SAFE_CODE);
}

static void finish(void)
{
    tx_stalled = 0;
    idle(SAFE_TICKS * 2 + 2);
    if (armed_h)
        CHECK(dac_now == HEMSMC_SAFE_CODE && !safe_report_due);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    uint32_t clock0;
    if (size < 4)
        return 0;
    /* start within 2^24 ticks of the wrap, so that most runs cross it */
    clock0 = 0xFF000000u | ((uint32_t)data[0] << 16 | (uint32_t)data[1] << 8 | data[2]);
    data += 3;
    size -= 3;
    start(clock0);
#if FUZZ_HANDLERS
    {
        static uint8_t frame[HEMSMC_WIRE_MAX(HEMSMC_FRAME_MAX)];
        size_t frame_len = 0, pos = 0;
        while (pos < size) {
            const uint8_t op = data[pos++] % 5;
            size_t n = pos < size ? data[pos++] : 0;
            if (n > size - pos)
                n = size - pos;
            switch (op) {
            case 0:               /* a payload of n bytes, framed with a correct CRC */
                /* the real-time messages (realtime.c) are outside this harness's model of the
                 * lockstep link: a run takes the DAC and refuses lockstep messages */
                if (n >= 2 && n <= HEMSMC_FRAME_MAX
                    && !(data[pos] >= HEMSMC_MSG_RT_START && data[pos] <= HEMSMC_MSG_RT_STATUS)) {
                    frame_len = hemsmc_frame_encode(data + pos, n, frame);
                    feed(frame, frame_len);
                }
                pos += n;
                break;
            case 1:               /* n bytes of garbage, as they come */
                feed(data + pos, n);
                pos += n;
                break;
            case 2:               /* an idle gap of n/64 safe_timeouts */
                idle(SAFE_TICKS * n / 64 + 1);
                break;
            case 3:               /* the last frame again */
                if (frame_len)
                    feed(frame, frame_len);
                break;
            default:              /* the host stops reading, or reads again */
                tx_stalled = !tx_stalled;
                break;
            }
        }
    }
#else
    feed(data, size);
#endif
    finish();
    return 0;
}

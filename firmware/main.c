/* main.c: the firmware main loop: frames in, core updates, frames out; the safe state on silence.
 * Independent of the config: everything config-specific comes from the generated core. Compiled
 * with HEMSMC_WITH_PLANT on the host board, which adds the native closed loop (SIM messages). */
#include <string.h>

#include "hal.h"
#include "hemsmc_core.h"
#include "protocol.h"
#include "realtime.h"
#ifdef HEMSMC_WITH_PLANT
#include "hemsmc_plant.h"
#endif

static hemsmc_workspace ws;
#ifdef HEMSMC_WITH_PLANT
static hemsmc_sim sim;
#endif
static hemsmc_rx rx;
static uint8_t request[HEMSMC_FRAME_MAX];
static uint8_t reply[HEMSMC_FRAME_MAX];
static uint8_t wire[HEMSMC_WIRE_MAX(HEMSMC_FRAME_MAX)];
static size_t last_wire_len;        /* the last reply, kept to answer a retried request */
static int last_seq = -1, last_type = -1;
static int safe = 1;   /* the DAC starts at the safe code and stays there until the first update */
static uint32_t tx_dropped;   /* frames that did not fit the board's transmit queue */

/* Queue a whole frame or none of it: the UART never makes the firmware wait. */
static void transmit(const uint8_t *frame, size_t n)
{
    if (hemsmc_hal_uart_tx_free() >= n)
        hemsmc_hal_uart_write(frame, n);
    else
        tx_dropped++;
}

static void put_real(uint8_t *p, hemsmc_real v)
{
    memcpy(p, &v, sizeof v);          /* little-endian targets */
}

static hemsmc_real get_real(const uint8_t *p)
{
    hemsmc_real v;
    memcpy(&v, p, sizeof v);
    return v;
}

static void send(uint8_t type, uint8_t seq, size_t body_len)
{
    reply[0] = type;
    reply[1] = seq;
    last_wire_len = hemsmc_frame_encode(reply, body_len + 2, wire);
    transmit(wire, last_wire_len);
}

static void send_error(uint8_t seq, uint8_t error, uint8_t type)
{
    reply[2] = error;
    reply[3] = type;
    send(HEMSMC_MSG_ERROR, seq, 2);
}

static size_t put_output(uint8_t *p, const hemsmc_output *out, uint32_t ticks)
{
    const size_t R = sizeof(hemsmc_real);
    p[0] = 0;
    hemsmc_put_u16(p + 1, out->code);
    put_real(p + 3, out->field);
    put_real(p + 3 + R, out->u);
    put_real(p + 3 + 2 * R, out->s);
    put_real(p + 3 + 3 * R, out->eps_mat_est);
    p[3 + 4 * R] = out->evaluations;
    hemsmc_put_u32(p + 4 + 4 * R, ticks);
    return 8 + 4 * R;
}

static void hello(uint8_t seq)
{
    static const uint8_t id[8] = HEMSMC_CONFIG_ID;
    uint8_t *p = reply + 2;
    hemsmc_put_u16(p, HEMSMC_PROTOCOL_VERSION);
    memcpy(p + 2, id, 8);
    p[10] = HEMSMC_DAC_BITS;
    p[11] = (uint8_t)sizeof(hemsmc_real);
    hemsmc_put_u16(p + 12, HEMSMC_N_FC);
    hemsmc_put_u16(p + 14, HEMSMC_N_EI);
    p[16] = HEMSMC_LAW;
    hemsmc_put_u16(p + 17, HEMSMC_CONTROL_PERIOD);
    hemsmc_put_u16(p + 19, HEMSMC_SAFE_CODE);
#ifdef HEMSMC_WITH_PLANT
    p[21] = 1;
#else
    p[21] = 0;
#endif
    send(HEMSMC_MSG_HELLO_ACK, seq, 22);
}

static void update(uint8_t seq, const uint8_t *body, size_t len)
{
    const size_t R = sizeof(hemsmc_real);
    hemsmc_input in;
    hemsmc_output out;
    uint32_t t0, t1;
    int commit;
    if (len != 1 + 3 * R) {
        send_error(seq, HEMSMC_ERR_LENGTH, HEMSMC_MSG_UPDATE);
        return;
    }
    commit = body[0] & 1;
    in.eps = get_real(body + 1);
    in.eps_ref = get_real(body + 1 + R);
    in.eps_ref_dot = get_real(body + 1 + 2 * R);
    t0 = hemsmc_hal_ticks();
    if (hemsmc_update(&ws, &in, commit, &out) != HEMSMC_OK) {
        send_error(seq, HEMSMC_ERR_REJECTED, HEMSMC_MSG_UPDATE);
        return;
    }
    t1 = hemsmc_hal_ticks();
    if (commit) {
        hemsmc_hal_dac_write(out.code);
        safe = 0;
    }
    send(HEMSMC_MSG_RESPONSE, seq, put_output(reply + 2, &out, t1 - t0));
}

#ifdef HEMSMC_WITH_PLANT
static void sim_start(uint8_t seq, const uint8_t *body, size_t len)
{
    double eps0;
    if (len != 9 || body[0] > 1) {
        send_error(seq, HEMSMC_ERR_LENGTH, HEMSMC_MSG_SIM_START);
        return;
    }
    memcpy(&eps0, body + 1, 8);
    hemsmc_sim_init(&sim, body[0], eps0);
    send(HEMSMC_MSG_SIM_ACK, seq, 0);
}

static void sim_period(uint8_t seq, const uint8_t *body, size_t len)
{
    static hemsmc_period res;
    double ref, ref_dot;
    size_t n;
    int k;
    uint32_t t0;
    if (len != 16) {
        send_error(seq, HEMSMC_ERR_LENGTH, HEMSMC_MSG_SIM_PERIOD);
        return;
    }
    memcpy(&ref, body, 8);
    memcpy(&ref_dot, body + 8, 8);
    t0 = hemsmc_hal_ticks();
    if (hemsmc_sim_period(&sim, ref, ref_dot, &res) != HEMSMC_OK) {
        send_error(seq, HEMSMC_ERR_REJECTED, HEMSMC_MSG_SIM_PERIOD);
        return;
    }
    n = 2 + put_output(reply + 2, &res.out, hemsmc_hal_ticks() - t0);
    hemsmc_put_u16(reply + n, res.iterations);
    reply[n + 2] = res.cycle;
    reply[n + 3] = res.cap;
    memcpy(reply + n + 4, &res.residual_kept, 8);
    n += 12;
    for (k = 0; k < HEMSMC_CONTROL_PERIOD; ++k, n += 16) {
        memcpy(reply + n, &res.eps[k], 8);
        memcpy(reply + n + 8, &res.eps_mat[k], 8);
    }
    send(HEMSMC_MSG_SIM_ROWS, seq, n - 2);
}
#endif

static void handle(const uint8_t *payload, size_t len)
{
    const uint8_t type = payload[0], seq = payload[1];
    if (hemsmc_rt_handle(payload, len))
        return;
    if (seq == last_seq && type == last_type) {
        transmit(wire, last_wire_len);   /* a retry: answer again, do not redo */
        return;
    }
    last_seq = seq;
    last_type = type;
    switch (type) {
    case HEMSMC_MSG_HELLO:
        hello(seq);
        break;
    case HEMSMC_MSG_UPDATE:
        update(seq, payload + 2, len - 2);
        break;
#ifdef HEMSMC_WITH_PLANT
    case HEMSMC_MSG_SIM_START:
        sim_start(seq, payload + 2, len - 2);
        break;
    case HEMSMC_MSG_SIM_PERIOD:
        sim_period(seq, payload + 2, len - 2);
        break;
#endif
    default:
        send_error(seq, HEMSMC_ERR_UNKNOWN_TYPE, type);
        break;
    }
}

int main(void)
{
    static uint8_t safe_wire[HEMSMC_WIRE_MAX(8)];
    uint8_t safe_msg[7];
    uint32_t last_valid, safe_ticks;
    hemsmc_hal_init();
    hemsmc_init(&ws);
    hemsmc_rt_init();
    hemsmc_rx_init(&rx);
    hemsmc_hal_dac_write(HEMSMC_SAFE_CODE);
    safe_ticks = (uint32_t)((uint64_t)HEMSMC_SAFE_TIMEOUT_US * hemsmc_hal_tick_hz() / 1000000u);
    last_valid = hemsmc_hal_ticks();
    for (;;) {
        uint8_t byte;
        if (hemsmc_hal_uart_read(&byte)) {
            const int n = hemsmc_rx_byte(&rx, byte, request, sizeof request);
            if (n > 0) {
                last_valid = hemsmc_hal_ticks();
                handle(request, (size_t)n);
            }
        } else if (!safe && !hemsmc_rt_active() && hemsmc_hal_ticks() - last_valid > safe_ticks) {
            hemsmc_hal_dac_write(HEMSMC_SAFE_CODE);
            safe = 1;
            safe_msg[0] = HEMSMC_MSG_SAFE;
            safe_msg[1] = 0;
            safe_msg[2] = HEMSMC_SAFE_SILENCE;
            hemsmc_put_u32(safe_msg + 3, rx.frames_bad);
            transmit(safe_wire, hemsmc_frame_encode(safe_msg, sizeof safe_msg, safe_wire));
        }
        hemsmc_rt_poll();
        hemsmc_hal_poll();
    }
}

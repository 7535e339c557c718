/* Host board: the firmware as a POSIX process. UART = stdin/stdout (a pipe or a pty), tick =
 * CLOCK_MONOTONIC in microseconds, DAC = a variable. End of input ends the process. Output goes
 * through a transmit queue to a non-blocking stdout: a host that stops reading never stalls
 * the firmware (the queue fills and the firmware drops and counts frames). */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "hal.h"
#include "txq.h"

static uint8_t in_buf[4096];
static uint8_t tx_storage[1u << 16];
static hemsmc_txq txq;
static size_t in_len, in_pos;
static volatile uint32_t dac_code;

void hemsmc_hal_init(void)
{
    struct termios t;
    if (tcgetattr(0, &t) == 0) {   /* a pty: raw bytes, no echo, no line discipline */
        t.c_iflag &= ~(tcflag_t)(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON);
        t.c_oflag &= ~(tcflag_t)OPOST;
        t.c_lflag &= ~(tcflag_t)(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
        t.c_cflag &= ~(tcflag_t)(CSIZE | PARENB);
        t.c_cflag |= CS8;
        tcsetattr(0, TCSANOW, &t);
    }
    fcntl(1, F_SETFL, fcntl(1, F_GETFL) | O_NONBLOCK);
    hemsmc_txq_init(&txq, tx_storage, sizeof tx_storage);
}

/* Give what is queued a bounded chance to leave before the process ends. */
static void drain_and_exit(int status)
{
    int tries;
    for (tries = 0; tries < 100 && hemsmc_txq_used(&txq) > 0; ++tries) {
        struct pollfd p;
        p.fd = 1;
        p.events = POLLOUT;
        if (poll(&p, 1, 1) > 0)
            hemsmc_hal_poll();
    }
    exit(status);
}

int hemsmc_hal_uart_read(uint8_t *byte)
{
    if (in_pos == in_len) {
        struct pollfd p;
        ssize_t n;
        p.fd = 0;
        p.events = POLLIN;
        if (poll(&p, 1, 1) <= 0)
            return 0;
        n = read(0, in_buf, sizeof in_buf);
        if (n == 0 || (n < 0 && errno != EINTR && errno != EAGAIN))
            drain_and_exit(0);
        if (n < 0)
            return 0;
        in_len = (size_t)n;
        in_pos = 0;
    }
    *byte = in_buf[in_pos++];
    return 1;
}

size_t hemsmc_hal_uart_tx_free(void)
{
    return hemsmc_txq_free(&txq);
}

void hemsmc_hal_uart_write(const uint8_t *buf, size_t n)
{
    hemsmc_txq_push(&txq, buf, n);
    hemsmc_hal_poll();
}

void hemsmc_hal_poll(void)
{
    const uint8_t *data;
    size_t n;
    while ((n = hemsmc_txq_peek(&txq, &data)) > 0) {
        const ssize_t w = write(1, data, n);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            if (errno == EAGAIN || errno == EWOULDBLOCK)
                return;          /* the reader is behind: keep the bytes queued */
            exit(1);             /* the reader is gone */
        }
        hemsmc_txq_pop(&txq, (size_t)w);
    }
}

uint32_t hemsmc_hal_ticks(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint32_t)((uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u);
}

uint32_t hemsmc_hal_tick_hz(void)
{
    return 1000000u;
}

void hemsmc_hal_dac_write(uint32_t code)
{
    dac_code = code;
}

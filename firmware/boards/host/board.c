/* Host board: the firmware as a POSIX process. UART = stdin/stdout (a pipe or a pty), tick =
 * CLOCK_MONOTONIC in microseconds, DAC = a variable. End of input ends the process. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <poll.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "hal.h"

static uint8_t in_buf[4096];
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
            exit(0);
        if (n < 0)
            return 0;
        in_len = (size_t)n;
        in_pos = 0;
    }
    *byte = in_buf[in_pos++];
    return 1;
}

void hemsmc_hal_uart_write(const uint8_t *buf, size_t n)
{
    while (n > 0) {
        const ssize_t w = write(1, buf, n);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            exit(1);
        }
        buf += w;
        n -= (size_t)w;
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

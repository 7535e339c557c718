/* Host board: the firmware as a POSIX process. UART = stdin/stdout (a pipe or a pty), tick =
 * CLOCK_MONOTONIC in microseconds, DAC = a variable. End of input ends the process. Output goes
 * through a transmit queue: a host that stops reading never stalls the firmware (the queue fills
 * and the firmware drops and counts frames).
 *
 * POSIX has no per-call non-blocking write to a pipe or a tty, and O_NONBLOCK on stdout would change
 * the open file for every process sharing it (a shell's terminal left non-blocking, a wrapper that
 * reads the same pty seeing EAGAIN). So stdout stays blocking: the queue is written only when poll
 * says stdout takes bytes, and a one-shot interval timer cuts a write that would still wait after
 * WRITE_LIMIT_US (EINTR or a partial count; the rest stays queued). A pass never waits longer. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/time.h>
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

#define WRITE_LIMIT_US 200

static void on_alarm(int sig)
{
    (void)sig;                        /* only there to interrupt a write */
}

static void write_limit(long us)
{
    struct itimerval t;
    memset(&t, 0, sizeof t);
    t.it_value.tv_usec = us;
    setitimer(ITIMER_REAL, &t, NULL);
}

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
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_alarm;         /* no SA_RESTART: the alarm ends a blocked write */
    sigemptyset(&sa.sa_mask);
    sigaction(SIGALRM, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);         /* a reader that is gone shows as EPIPE */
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
        struct pollfd p;
        ssize_t w;
        p.fd = 1;
        p.events = POLLOUT;
        if (poll(&p, 1, 0) <= 0 || !(p.revents & (POLLOUT | POLLERR | POLLHUP)))
            return;              /* the reader is behind: keep the bytes queued */
        write_limit(WRITE_LIMIT_US);
        w = write(1, data, n);
        write_limit(0);
        if (w < 0) {
            if (errno == EINTR || errno == EAGAIN)
                return;          /* it would have waited: the rest on a later pass */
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

/* Host board: the firmware as a POSIX process. UART = stdin/stdout (a pipe or a pty), tick =
 * CLOCK_MONOTONIC in microseconds, DAC = a variable. End of input ends the process. Output goes
 * through a transmit queue: a host that stops reading never stalls the firmware (the queue fills
 * and the firmware drops and counts frames).
 *
 * POSIX has no per-call non-blocking write to a pipe or a tty, and O_NONBLOCK on stdout would change
 * the open file for every process sharing it (a shell's terminal left non-blocking, a wrapper that
 * reads the same pty seeing EAGAIN). So stdout stays blocking: the queue is written only when poll
 * says stdout takes bytes, and a one-shot interval timer cuts a write that would still wait after
 * WRITE_LIMIT_US (EINTR or a partial count; the rest stays queued). A pass never waits longer.
 *
 * Control timer: a POSIX interval timer on CLOCK_MONOTONIC delivering SIGRTMIN (SIGALRM is the write
 * limit's); the kernel keeps the period on its own grid (no drift), and the handler interrupts the
 * main loop as a timer interrupt does on an MCU (the signal is blocked while its handler runs, so a
 * tick never nests). Strain sensor: the virtual actuator, the converged plant of hemsmc_plant.c,
 * stepped in the handler one control period (control_period substeps) with the code the DAC holds,
 * after the tick. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <poll.h>
#include <sched.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/time.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "hal.h"
#include "txq.h"
#ifdef HEMSMC_VIRTUAL_ACTUATOR
#include "hemsmc_plant.h"
#include "hemsmc_realtime.h"
#include "virtual_actuator.h"
#endif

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

uint32_t hemsmc_hal_clock_source(void)
{
    return HEMSMC_CLOCK_HOST;
}

void hemsmc_hal_dac_write(uint32_t code)
{
    dac_code = code;
}

/* ---- real-time mode ---- */

static timer_t control_timer;
static int control_timer_made;

#ifdef HEMSMC_VIRTUAL_ACTUATOR
static hemsmc_plant va;
static double va_eps, va_eps_mat;
static uint32_t va_ticks_max;
static int va_ticked;              /* a tick since the reset: the firmware's period 0 has begun */

void hemsmc_va_reset(void)
{
    double eps, eps_mat;
    int code;
    hemsmc_plant_init(&va, HEMSMC_RT_EPS0);
    /* the plant computes a code's step map (exponentials) on its first use: do it now for every
     * code the DAC can be given, not inside the control period (commit = 0: the state stays) */
    for (code = HEMSMC_CODE_LO; code <= HEMSMC_CODE_HI; ++code)
        hemsmc_plant_step(&va, (uint16_t)code, 0, &eps, &eps_mat);
    hemsmc_plant_step(&va, HEMSMC_SAFE_CODE, 0, &eps, &eps_mat);
    va_eps = va.eps;
    va_eps_mat = 0.0;
    va_ticks_max = 0;
    va_ticked = 0;
}

hemsmc_real hemsmc_va_eps_mat(void)
{
    return (hemsmc_real)va_eps_mat;
}

uint32_t hemsmc_va_ticks_max(void)
{
    return va_ticks_max;
}

/* `periods` control periods of the plant at the code the DAC holds */
static void va_step(int periods)
{
    const uint32_t t = hemsmc_hal_ticks();
    int p, k;
    for (p = 0; p < periods; ++p)
        for (k = 0; k < HEMSMC_CONTROL_PERIOD; ++k)
            hemsmc_plant_step(&va, (uint16_t)dac_code, 1, &va_eps, &va_eps_mat);
    if (hemsmc_hal_ticks() - t > va_ticks_max)
        va_ticks_max = hemsmc_hal_ticks() - t;
}
#endif

/* The tick first (its timing is the timer's), then the plant over the period that begins, at the
 * code just written; expirations that merged while the process was not running are periods the
 * plant spent at the old code, stepped before the tick. The first tick of a run is the firmware's
 * period 0 however late it came (realtime.c starts its grid there): nothing merged before it. */
static void on_control_timer(int sig)
{
    const int saved = errno;
    (void)sig;
#ifdef HEMSMC_VIRTUAL_ACTUATOR
    {
        const int merged = timer_getoverrun(control_timer);
        if (merged > 0 && va_ticked)
            va_step(merged);
        va_ticked = 1;
    }
#endif
    hemsmc_control_tick();
#ifdef HEMSMC_VIRTUAL_ACTUATOR
    va_step(1);
#endif
    errno = saved;
}

/* While the control timer runs the process asks for a real-time (FIFO) priority, so that a loaded
 * host does not delay its ticks; where that is not allowed it runs as it is, and late ticks show as
 * overruns. The main loop sleeps in poll(), so the priority never starves the host. */
static void realtime_priority(int on)
{
    struct sched_param sp;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = on ? sched_get_priority_min(SCHED_FIFO) + 10 : 0;
    (void)sched_setscheduler(0, on ? SCHED_FIFO : SCHED_OTHER, &sp);
}

void hemsmc_hal_control_timer_start(uint32_t rate_hz)
{
    struct sigaction sa;
    struct itimerspec its;
    realtime_priority(1);
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_control_timer;
    sigemptyset(&sa.sa_mask);
    sa.sa_flags = SA_RESTART;
    sigaction(SIGRTMIN, &sa, NULL);
    if (!control_timer_made) {
        struct sigevent sev;
        memset(&sev, 0, sizeof sev);
        sev.sigev_notify = SIGEV_SIGNAL;
        sev.sigev_signo = SIGRTMIN;
        if (timer_create(CLOCK_MONOTONIC, &sev, &control_timer) != 0)
            exit(3);
        control_timer_made = 1;
    }
    its.it_interval.tv_sec = (time_t)(rate_hz > 1 ? 0 : 1);
    its.it_interval.tv_nsec = rate_hz > 1 ? (long)(1000000000u / rate_hz) : 0;
    its.it_value = its.it_interval;
    timer_settime(control_timer, 0, &its, NULL);
}

void hemsmc_hal_control_timer_stop(void)
{
    struct itimerspec its;
    memset(&its, 0, sizeof its);
    if (control_timer_made)
        timer_settime(control_timer, 0, &its, NULL);
    realtime_priority(0);
}

uint32_t hemsmc_hal_strain_read(void)
{
#ifdef HEMSMC_VIRTUAL_ACTUATOR
    const double c = ((double)va_eps - (double)HEMSMC_SENSOR_OFFSET) / (double)HEMSMC_SENSOR_GAIN + 0.5;
    return c <= 0.0 ? 0u : (c >= (double)HEMSMC_SENSOR_MAX ? HEMSMC_SENSOR_MAX : (uint32_t)c);
#else
    return 0u;   /* no sensor on this build */
#endif
}

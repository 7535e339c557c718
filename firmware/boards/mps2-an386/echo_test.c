/* Board self-test: echoes every UART byte, except MEASURE_CMD, which answers with the
 * duration, in ticks (4 bytes, little-endian), of a fixed floating-point loop: 1000
 * iterations of a load, a multiply, an add and a store of a float, and the loop count.
 * It checks the UART, the FPU being on, the tick counter and its interrupt. */
#include "hal.h"

#define MEASURE_CMD 0x7E
#define LOOP_ITERATIONS 1000

/* Volatile, so each iteration really loads, computes and stores (and uses the FPU). */
static volatile float acc = 1.0f;

static uint32_t measure_loop(void)
{
    uint32_t start, end;
    int i;

    /* Start right after a SysTick interrupt, not at the UART byte: the byte arrives at
     * a host-dependent point of the tick, which makes the count vary by one. Under
     * QEMU's -icount sleep=off the wake-up is at an exact virtual instant, so every
     * measurement gives the same count. (On hardware this waits up to 0.67 s.) */
    __asm__ volatile("wfi");
    start = hemsmc_hal_ticks();
    for (i = 0; i < LOOP_ITERATIONS; i++) {
        acc = acc * 0.999f + 0.5f;
    }
    end = hemsmc_hal_ticks();
    return end - start; /* unsigned: right across a counter wrap too */
}

int main(void)
{
    uint8_t byte;

    hemsmc_hal_init();
    for (;;) {
        hemsmc_hal_poll();
        if (!hemsmc_hal_uart_read(&byte)) {
            continue;
        }
        if (byte == MEASURE_CMD) {
            uint32_t ticks = measure_loop();
            uint8_t out[4];
            out[0] = (uint8_t)ticks;
            out[1] = (uint8_t)(ticks >> 8);
            out[2] = (uint8_t)(ticks >> 16);
            out[3] = (uint8_t)(ticks >> 24);
            hemsmc_hal_uart_write(out, sizeof out);
        } else {
            hemsmc_hal_uart_write(&byte, 1);
        }
    }
}

/* The control timer is never started here; the board's timer interrupt needs the symbol. */
void hemsmc_control_tick(void)
{
}

/* Board interface of the hemsmc firmware: the only functions that touch hardware.
 * A board file (firmware/boards/NAME/board.c) implements every one of them. */
#ifndef HEMSMC_HAL_H
#define HEMSMC_HAL_H

#include <stddef.h>
#include <stdint.h>

/* Bring up clocks, UART, tick counter (and the FPU where there is one). */
void hemsmc_hal_init(void);

/* Non-blocking UART receive: returns 1 and stores a byte if one was waiting, else 0. */
int hemsmc_hal_uart_read(uint8_t *byte);

/* Blocking UART transmit of n bytes. */
void hemsmc_hal_uart_write(const uint8_t *buf, size_t n);

/* Free-running 32-bit tick counter (wraps), and its rate in ticks per second. */
uint32_t hemsmc_hal_ticks(void);
uint32_t hemsmc_hal_tick_hz(void);

/* Drive the actuator DAC to `code` (0 .. 2^m). */
void hemsmc_hal_dac_write(uint32_t code);

#endif

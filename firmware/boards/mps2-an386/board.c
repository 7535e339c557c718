/* hal.h for QEMU's mps2-an386 machine (Cortex-M4F at 25 MHz): CMSDK UART0 and SysTick.
 * The FPU is enabled by Reset_Handler (startup.c), before any C code runs. */
#include "hal.h"
#include "txq.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

#define CPU_HZ 25000000u

#define UART0_DATA REG(0x40004000u)
#define UART0_STATE REG(0x40004004u)
#define UART0_CTRL REG(0x40004008u)
#define UART0_BAUDDIV REG(0x40004010u)
#define UART_STATE_TX_FULL (1u << 0)
#define UART_STATE_RX_FULL (1u << 1)
#define UART_CTRL_TX_EN (1u << 0)
#define UART_CTRL_RX_EN (1u << 1)
#define UART_BAUD 115200u /* QEMU ignores it, but the CMSDK UART needs BAUDDIV >= 16 */

#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2) /* processor clock, not the 1 MHz reference */
#define SYST_RELOAD 0xFFFFFFu        /* full 24 bits: one period is 2^24 ticks */
#define SCB_ICSR REG(0xE000ED04u)
#define SCB_ICSR_PENDSTSET (1u << 26)

/* Periods completed, counted when SysTick reaches 0 (which is when its interrupt fires). */
static volatile uint32_t systick_periods;

/* Transmit queue, drained by hemsmc_hal_poll as far as the UART's holding register takes bytes. */
static uint8_t tx_storage[1024];
static hemsmc_txq txq;

/* This board has no DAC: the last code is kept here, for a debugger or a test to read. */
volatile uint32_t hemsmc_board_dac_code;

void SysTick_Handler(void); /* overrides the weak one in startup.c */

void SysTick_Handler(void)
{
    systick_periods++;
}

void hemsmc_hal_init(void)
{
    UART0_BAUDDIV = CPU_HZ / UART_BAUD;
    UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN;

    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0; /* any write clears it: the count starts from the reload value */
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    hemsmc_txq_init(&txq, tx_storage, sizeof tx_storage);
}

int hemsmc_hal_uart_read(uint8_t *byte)
{
    if (!(UART0_STATE & UART_STATE_RX_FULL)) {
        return 0;
    }
    *byte = (uint8_t)UART0_DATA;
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
    size_t n = hemsmc_txq_peek(&txq, &data), k = 0;
    while (k < n && !(UART0_STATE & UART_STATE_TX_FULL))
        UART0_DATA = data[k++];
    hemsmc_txq_pop(&txq, k);
}

uint32_t hemsmc_hal_ticks(void)
{
    uint32_t primask, periods, val;

    /* With interrupts masked the period count cannot change under us; a period that
     * ended but whose interrupt has not run yet shows as a pending SysTick. */
    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    periods = systick_periods;
    val = SYST_CVR;
    if (SCB_ICSR & SCB_ICSR_PENDSTSET) {
        val = SYST_CVR; /* read again: the first read may predate the end of the period */
        periods++;
    }
    __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");

    /* The counter runs RELOAD, ..., 1, 0, RELOAD, ...: the state 0 is where a period
     * ends (and the interrupt fires), so it counts as tick 0 of the next period. */
    return (periods << 24) + ((SYST_RELOAD + 1u - val) & SYST_RELOAD);
}

uint32_t hemsmc_hal_tick_hz(void)
{
    return CPU_HZ;
}

void hemsmc_hal_dac_write(uint32_t code)
{
    hemsmc_board_dac_code = code;
}

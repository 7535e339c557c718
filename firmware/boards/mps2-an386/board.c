/* hal.h for QEMU's mps2-an386 machine (Cortex-M4F at 25 MHz): CMSDK UART0 and SysTick.
 * The FPU is enabled by Reset_Handler (startup.c), before any C code runs.
 *
 * Control timer: CMSDK APB TIMER0 (0x40000000, IRQ 8), which counts the same 25 MHz clock as SysTick:
 * RELOAD = 25 MHz / rate - 1 gives the period exactly in SysTick ticks, with no drift, and SysTick
 * stays the free-running tick counter. TIMER0's interrupt has the highest priority (0), SysTick's
 * (a period counter) the lowest. Under QEMU -icount shift=S every instruction is 2^S ns of virtual
 * time and both timers count 25 MHz of that time: at 1 kHz the period is 25,000 ticks = 1 ms of
 * the target's (virtual) clock, i.e. 10^6 / 2^S instructions (125,000 at S = 3, the shift of
 * real-time runs; host/link/qemu.py).
 *
 * Built with HEMSMC_VIRTUAL_ACTUATOR (for QEMU) the strain sensor is served by the tabulated plant
 * of hemsmc_vplant.c, stepped in the timer interrupt after the control tick (over the period that
 * begins, at the code just written; the next tick reads its end); without it this board
 * has no sensor and reads 0 counts. */
#include "hal.h"
#include "txq.h"
#ifdef HEMSMC_VIRTUAL_ACTUATOR
#include "hemsmc_realtime.h"
#include "hemsmc_vplant.h"
#include "virtual_actuator.h"
#endif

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
#define UART_CTRL_RX_IRQ (1u << 3)
#define UART0_INTCLEAR REG(0x4000400Cu)
#define UART_INT_RX (1u << 1)
#define UART0_RX_IRQ 0u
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

#define TIMER0_CTRL REG(0x40000000u)
#define TIMER0_VALUE REG(0x40000004u)
#define TIMER0_RELOAD REG(0x40000008u)
#define TIMER0_INTCLEAR REG(0x4000000Cu)
#define TIMER_CTRL_ENABLE (1u << 0)
#define TIMER_CTRL_IRQ (1u << 3)
#define TIMER0_IRQ 8u
#define TIMER1_CTRL REG(0x40001000u)
#define TIMER1_RELOAD REG(0x40001008u)
#define TIMER1_VALUE REG(0x40001004u)
/* TIMER1 runs without an interrupt at 200 kHz in real-time mode, for QEMU only: its single-threaded
 * -icount emulation lets the host's bytes into the UART (one at a time) only when the CPU leaves its
 * run loop, which it does at timer deadlines. Measured under load: with TIMER1 at 20 kHz about 13
 * bytes got in per 1 ms period, at 200 kHz about 50; the reference stream needs 9. (On hardware the UART receives at its baud rate and the RX interrupt takes them.) */
#define IO_TIMER_RELOAD (CPU_HZ / 200000u - 1u)
#define NVIC_ISER0 REG(0xE000E100u)
#define NVIC_ICER0 REG(0xE000E180u)
#define NVIC_ICPR0 REG(0xE000E280u)
#define NVIC_ISPR0 REG(0xE000E200u)
#define NVIC_IPR_BYTE(irq) (*(volatile uint8_t *)(0xE000E400u + (irq)))
#define SCB_SHPR3 REG(0xE000ED20u)   /* bits 31..24: SysTick priority */

void SysTick_Handler(void); /* overrides the weak one in startup.c */
void TIMER0_Handler(void);
void UART0RX_Handler(void);

/* While the control timer runs, received bytes are taken by the UART's RX interrupt into this ring:
 * the control tick may hold the main loop longer than a byte time (87 us at 115200 bit/s) and the
 * UART holds one byte. Otherwise (lockstep) they are polled. */
static uint8_t rx_ring[512];
static volatile uint32_t rx_head, rx_tail;
static volatile uint8_t control_running;

void SysTick_Handler(void)
{
    systick_periods++;
}

void hemsmc_hal_init(void)
{
    UART0_BAUDDIV = CPU_HZ / UART_BAUD;
    UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN;

    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | (0xFFu << 24);   /* SysTick: lowest priority */
    NVIC_IPR_BYTE(TIMER0_IRQ) = 0;                           /* control timer: highest */
    NVIC_IPR_BYTE(UART0_RX_IRQ) = 0x80;
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0; /* any write clears it: the count starts from the reload value */
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
    hemsmc_txq_init(&txq, tx_storage, sizeof tx_storage);
}

/* The CMSDK UART raises its RX interrupt when a byte arrives with the interrupt on; a byte that
 * came before (and holds the UART full, so no other comes) is pended by hand. */
static void rx_irq_on(void)
{
    UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN | UART_CTRL_RX_IRQ;
    if (UART0_STATE & UART_STATE_RX_FULL)
        NVIC_ISPR0 = 1u << UART0_RX_IRQ;
}

void UART0RX_Handler(void)
{
    UART0_INTCLEAR = UART_INT_RX;     /* first: a byte that comes after the loop raises it again */
    while (UART0_STATE & UART_STATE_RX_FULL) {
        if (rx_head - rx_tail >= sizeof rx_ring) {
            /* full: leave the byte in the UART and stop taking more (under QEMU the sender then
             * waits); the main loop turns the interrupt on again once it has read some */
            UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN;
            break;
        }
        rx_ring[rx_head % sizeof rx_ring] = (uint8_t)UART0_DATA;
        rx_head = rx_head + 1;
    }
}

int hemsmc_hal_uart_read(uint8_t *byte)
{
    if (rx_head != rx_tail) {         /* bytes the interrupt took come first */
        *byte = rx_ring[rx_tail % sizeof rx_ring];
        rx_tail = rx_tail + 1;
        if (control_running && rx_head - rx_tail < sizeof rx_ring / 2
            && !(UART0_CTRL & UART_CTRL_RX_IRQ))
            rx_irq_on();
        return 1;
    }
    if (control_running || !(UART0_STATE & UART_STATE_RX_FULL)) {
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

uint32_t hemsmc_hal_clock_source(void)
{
    return HEMSMC_CLOCK_EMULATED; /* the FPGA image's fixed clock, as QEMU models it */
}

void hemsmc_hal_dac_write(uint32_t code)
{
    hemsmc_board_dac_code = code;
}

/* ---- real-time mode ---- */

#ifdef HEMSMC_VIRTUAL_ACTUATOR
static hemsmc_vplant va;
static uint32_t va_ticks_max;

void hemsmc_va_reset(void)
{
    hemsmc_vplant_init(&va);
    va_ticks_max = 0;
}

hemsmc_real hemsmc_va_eps_mat(void)
{
    return va.eps_mat;
}

uint32_t hemsmc_va_ticks_max(void)
{
    return va_ticks_max;
}

/* the coming control period of the plant, at the code the tick has just written */
static void va_step(void)
{
    const uint32_t t = hemsmc_hal_ticks();
    uint32_t dt;
    hemsmc_vplant_period(&va, (uint16_t)hemsmc_board_dac_code);
    dt = hemsmc_hal_ticks() - t;
    if (dt > va_ticks_max)
        va_ticks_max = dt;
}
#endif

void TIMER0_Handler(void)
{
    TIMER0_INTCLEAR = 1u;
    hemsmc_control_tick();
#ifdef HEMSMC_VIRTUAL_ACTUATOR
    va_step();     /* after the tick: its timing is the timer's, the plant's cost comes after */
#endif
}

void hemsmc_hal_control_timer_start(uint32_t rate_hz)
{
    TIMER0_CTRL = 0;
    TIMER0_RELOAD = CPU_HZ / rate_hz - 1u;
    TIMER0_VALUE = CPU_HZ / rate_hz - 1u;
    TIMER0_INTCLEAR = 1u;
    NVIC_ICPR0 = 1u << TIMER0_IRQ;
    NVIC_ISER0 = 1u << TIMER0_IRQ;
    TIMER0_CTRL = TIMER_CTRL_ENABLE | TIMER_CTRL_IRQ;
    control_running = 1;
    TIMER1_CTRL = 0;
    TIMER1_RELOAD = IO_TIMER_RELOAD;
    TIMER1_VALUE = IO_TIMER_RELOAD;
    TIMER1_CTRL = TIMER_CTRL_ENABLE;
    NVIC_ISER0 = 1u << UART0_RX_IRQ;
    rx_irq_on();
}

void hemsmc_hal_control_timer_stop(void)
{
    NVIC_ICER0 = 1u << UART0_RX_IRQ;
    UART0_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN;
    control_running = 0;
    TIMER1_CTRL = 0;
    TIMER0_CTRL = 0;
    NVIC_ICER0 = 1u << TIMER0_IRQ;
    TIMER0_INTCLEAR = 1u;
    NVIC_ICPR0 = 1u << TIMER0_IRQ;
}

uint32_t hemsmc_hal_strain_read(void)
{
#ifdef HEMSMC_VIRTUAL_ACTUATOR
    const hemsmc_real c = (va.eps - HEMSMC_SENSOR_OFFSET) / HEMSMC_SENSOR_GAIN + (hemsmc_real)0.5;
    return c <= 0 ? 0u : (c >= (hemsmc_real)HEMSMC_SENSOR_MAX ? HEMSMC_SENSOR_MAX : (uint32_t)c);
#else
    return 0u;   /* no sensor on this board */
#endif
}

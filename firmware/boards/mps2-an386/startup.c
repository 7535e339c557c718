/* Start-up code of the mps2-an386 board (Cortex-M4F): vector table and reset handler.
 * Symbols come from link.ld. */
#include "boards/cortex_m.h"

#define NUM_IRQS 32 /* external interrupts QEMU's mps2-an386 wires to the NVIC */

/* Weak, so the board file overrides them by defining them. */
void UART0RX_Handler(void) __attribute__((weak, alias("Default_Handler")));  /* IRQ 0 */
void TIMER0_Handler(void) __attribute__((weak, alias("Default_Handler")));   /* IRQ 8 */

__attribute__((section(".isr_vector"), used))
const vector_t vector_table[16 + NUM_IRQS] = {
    CORTEX_M_SYSTEM_VECTORS,
    /* Reserved entries stay 0; C99 has no range initialiser, so the IRQs are listed. */
#define D {.handler = Default_Handler}
    {.handler = UART0RX_Handler}, D, D, D, D, D, D, D, {.handler = TIMER0_Handler}, D, D, D, D, D, D, D,
    D, D, D, D, D, D, D, D, D, D, D, D, D, D, D, D,
#undef D
};

/* Only UART0 RX and TIMER0 (the control timer, in real-time mode) are ever enabled; a fault parks
 * the core here, where a debugger shows it (and a test over the UART gets no answer). */
void Default_Handler(void)
{
    for (;;) {
    }
}

void Reset_Handler(void)
{
    cortex_m_reset_init();
    main();
    for (;;) {
    }
}

/* Start-up code of the mps2-an386 board (Cortex-M4F): vector table and reset handler.
 * Symbols come from link.ld. */
#include <stdint.h>

typedef void (*handler_t)(void);

/* The first vector table entry is a stack address, not a function; ISO C forbids
 * converting between object and function pointers, so each entry is a union. */
typedef union {
    void *stack;
    handler_t handler;
} vector_t;

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;

int main(void);

void Reset_Handler(void);
void Default_Handler(void);

/* Weak, so a board or application file overrides any of them by defining it. */
void NMI_Handler(void) __attribute__((weak, alias("Default_Handler")));
void HardFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void MemManage_Handler(void) __attribute__((weak, alias("Default_Handler")));
void BusFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void UsageFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SVC_Handler(void) __attribute__((weak, alias("Default_Handler")));
void DebugMon_Handler(void) __attribute__((weak, alias("Default_Handler")));
void PendSV_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
void UART0RX_Handler(void) __attribute__((weak, alias("Default_Handler")));  /* IRQ 0 */
void TIMER0_Handler(void) __attribute__((weak, alias("Default_Handler")));   /* IRQ 8 */

#define NUM_IRQS 32 /* external interrupts QEMU's mps2-an386 wires to the NVIC */

__attribute__((section(".isr_vector"), used))
const vector_t vector_table[16 + NUM_IRQS] = {
    [0] = {.stack = &_estack},
    [1] = {.handler = Reset_Handler},
    [2] = {.handler = NMI_Handler},
    [3] = {.handler = HardFault_Handler},
    [4] = {.handler = MemManage_Handler},
    [5] = {.handler = BusFault_Handler},
    [6] = {.handler = UsageFault_Handler},
    [11] = {.handler = SVC_Handler},
    [12] = {.handler = DebugMon_Handler},
    [14] = {.handler = PendSV_Handler},
    [15] = {.handler = SysTick_Handler},
    /* Reserved entries stay 0; C99 has no range initialiser, so the IRQs are listed. */
#define D {.handler = Default_Handler}
    {.handler = UART0RX_Handler}, D, D, D, D, D, D, D, {.handler = TIMER0_Handler}, D, D, D, D, D, D, D,
    D, D, D, D, D, D, D, D, D, D, D, D, D, D, D, D,
#undef D
};

/* Only UART0 RX and TIMER0 (the control timer, in real-time mode) are ever enabled; a fault parks the core here, where a
 * debugger shows it (and a test over the UART gets no answer). */
void Default_Handler(void)
{
    for (;;) {
    }
}

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst;

    /* Full access to CP10/CP11 first: the compiler may emit FPU instructions in any
     * code built with -mfloat-abi=hard, and they fault while the FPU is off. */
    SCB_CPACR |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");

    for (dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    main();
    for (;;) {
    }
}

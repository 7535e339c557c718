/* Start-up code of the STM32F405 board (Cortex-M4F): vector table (RM0090 table 61) and reset
 * handler. Symbols come from link.ld. */
#include <stdint.h>

typedef void (*handler_t)(void);

/* The first entry is a stack address, not a function; ISO C forbids converting between object
 * and function pointers, so each entry is a union. */
typedef union {
    void *stack;
    handler_t handler;
} vector_t;

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack, _sitables, _stables, _etables;

int main(void);

void Reset_Handler(void);
void Default_Handler(void);

/* Weak, so board.c (or an application) overrides any of them by defining it. */
void NMI_Handler(void) __attribute__((weak, alias("Default_Handler")));
void HardFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void MemManage_Handler(void) __attribute__((weak, alias("Default_Handler")));
void BusFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void UsageFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SVC_Handler(void) __attribute__((weak, alias("Default_Handler")));
void DebugMon_Handler(void) __attribute__((weak, alias("Default_Handler")));
void PendSV_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));
void TIM2_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));
void USART1_IRQHandler(void) __attribute__((weak, alias("Default_Handler")));

#define NUM_IRQS 82 /* STM32F405/407: IRQ 0 (WWDG) .. 81 (FPU) */

#define D {.handler = Default_Handler}
#define D4 D, D, D, D
#define D8 D4, D4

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
    /* Every external interrupt parks in Default_Handler unless the board handles it (C99 has
     * no range initialiser, so the entries are counted out). */
    D8, D8, D8, D4,                     /* IRQ 0 .. 27 */
    {.handler = TIM2_IRQHandler},       /* IRQ 28 */
    D8,                                 /* IRQ 29 .. 36 */
    {.handler = USART1_IRQHandler},     /* IRQ 37 */
    D8, D8, D8, D8, D8, D4,             /* IRQ 38 .. 81 */
};

#undef D8
#undef D4
#undef D

/* A fault, or an interrupt nobody enabled, parks the core here, where a debugger shows it (and
 * the host gets no answer). */
void Default_Handler(void)
{
    for (;;) {
    }
}

#define SCB_VTOR (*(volatile uint32_t *)0xE000ED08u)
#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst;

    /* Full access to CP10/CP11 before anything else: code built with -mfloat-abi=hard may use
     * FPU registers anywhere (even for copies), and they fault while the FPU is off. */
    SCB_CPACR |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    /* The table is at the start of flash; booting from flash it is also seen at 0, but say so. */
    SCB_VTOR = 0x08000000u;

    for (dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    /* the tables placed in SRAM by make TABLES=ram (none by default) */
    for (src = &_sitables, dst = &_stables; dst < &_etables;) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    main();
    for (;;) {
    }
}

/* Start-up pieces every Cortex-M4F board shares: the vector table's entry type, the system
 * exceptions (weak aliases of Default_Handler, so a board file overrides any of them by defining
 * it) and the reset-time work before main(). Included once, by the board's startup.c; the
 * symbols come from its link.ld. */
#ifndef HEMSMC_CORTEX_M_H
#define HEMSMC_CORTEX_M_H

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

void NMI_Handler(void) __attribute__((weak, alias("Default_Handler")));
void HardFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void MemManage_Handler(void) __attribute__((weak, alias("Default_Handler")));
void BusFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void UsageFault_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SVC_Handler(void) __attribute__((weak, alias("Default_Handler")));
void DebugMon_Handler(void) __attribute__((weak, alias("Default_Handler")));
void PendSV_Handler(void) __attribute__((weak, alias("Default_Handler")));
void SysTick_Handler(void) __attribute__((weak, alias("Default_Handler")));

/* The 16 system entries of a vector table (reserved ones stay 0). */
#define CORTEX_M_SYSTEM_VECTORS                  \
    [0] = {.stack = &_estack},                   \
    [1] = {.handler = Reset_Handler},            \
    [2] = {.handler = NMI_Handler},              \
    [3] = {.handler = HardFault_Handler},        \
    [4] = {.handler = MemManage_Handler},        \
    [5] = {.handler = BusFault_Handler},         \
    [6] = {.handler = UsageFault_Handler},       \
    [11] = {.handler = SVC_Handler},             \
    [12] = {.handler = DebugMon_Handler},        \
    [14] = {.handler = PendSV_Handler},          \
    [15] = {.handler = SysTick_Handler}

#define CORTEX_M_CPACR (*(volatile uint32_t *)0xE000ED88u)

/* Copy words from flash to RAM: [dst, end) from src. */
static inline void cortex_m_copy(const uint32_t *src, uint32_t *dst, const uint32_t *end)
{
    while (dst < end) {
        *dst++ = *src++;
    }
}

/* FPU on, .data copied, .bss zeroed. Full access to CP10/CP11 first: the compiler may emit FPU
 * instructions in any code built with -mfloat-abi=hard (even for copies), and they fault while
 * the FPU is off. */
static inline void cortex_m_reset_init(void)
{
    uint32_t *dst;
    CORTEX_M_CPACR |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    cortex_m_copy(&_sidata, &_sdata, &_edata);
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
}

#endif

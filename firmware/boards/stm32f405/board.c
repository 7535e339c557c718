/* hal.h for the STM32F405 (register level, RM0090 addresses):
 *   clocks  HSE (HSE_HZ, default 8 MHz) -> PLL -> SYSCLK 168 MHz, AHB 168, APB1 42, APB2 84 MHz;
 *           flash 5 wait states with the ART accelerator (prefetch, I- and D-cache) on
 *   link    USART1, PA9 TX / PA10 RX (AF7), 8N1 at HEMSMC_UART_BAUD (QEMU: the first -serial);
 *           receive and transmit through ring buffers that its interrupt serves
 *   ticks   SysTick on the processor clock (168 MHz), extended to 32 bits by its interrupt
 *   control TIM2 (32-bit, on the 84 MHz APB1 timer clock) update interrupt, highest priority
 *   field   DAC channel 1, PA4, 12 bits; an m-bit code is left-aligned into it (m <= 12)
 *   strain  ADC1 channel 1, PA1, 12 bits, one software-started conversion per read
 * The FPU is enabled by Reset_Handler (startup.c), before any C code runs.
 *
 * Every wait on the hardware is bounded. If the HSE does not start, the PLL runs from the 16 MHz
 * HSI instead (same 168 MHz, the HSI's accuracy). QEMU's netduinoplus2 does not model the RCC or
 * the flash interface (their registers read 0); the board recognises that (RCC_CR reads 0, which
 * silicon never does: HSI is on and ready out of reset) and takes the clocks QEMU fixes: the CPU
 * and SysTick at 168 MHz, TIM2..5 at 48 MHz. */
#include "hal.h"
#include "txq.h"
#ifndef HEMSMC_DAC_BITS /* the generated core's; the board self-test defines it */
#include "hemsmc_config.h"
#endif

#define REG(addr) (*(volatile uint32_t *)(addr))

#ifndef HSE_HZ
#define HSE_HZ 8000000u /* the board's crystal; 4 .. 26 MHz, a whole number of MHz */
#endif
#ifndef HEMSMC_UART_BAUD
#define HEMSMC_UART_BAUD 115200u /* the config's link.baud of a real port */
#endif

#if HSE_HZ < 4000000u || HSE_HZ > 26000000u || HSE_HZ % 1000000u != 0
#error "HSE_HZ: the crystal must be 4 .. 26 MHz, a whole number of MHz"
#endif
#if HEMSMC_DAC_BITS > 12
#error "the STM32F405 DAC has 12 bits: dac.bits must be <= 12"
#endif

/* ---- RCC, PWR, flash interface ---- */
#define RCC_CR REG(0x40023800u)
#define RCC_PLLCFGR REG(0x40023804u)
#define RCC_CFGR REG(0x40023808u)
#define RCC_AHB1ENR REG(0x40023830u)
#define RCC_APB1ENR REG(0x40023840u)
#define RCC_APB2ENR REG(0x40023844u)
#define RCC_CR_HSION (1u << 0)
#define RCC_CR_HSIRDY (1u << 1)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_PLLCFGR_SRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV4 (5u << 10)
#define RCC_CFGR_PPRE2_DIV2 (4u << 13)
#define RCC_AHB1ENR_GPIOA (1u << 0)
#define RCC_APB1ENR_TIM2 (1u << 0)
#define RCC_APB1ENR_PWR (1u << 28)
#define RCC_APB1ENR_DAC (1u << 29)
#define RCC_APB2ENR_USART1 (1u << 4)
#define RCC_APB2ENR_ADC1 (1u << 8)

#define PWR_CR REG(0x40007000u)
#define PWR_CR_VOS (1u << 14) /* regulator scale 1: needed above 144 MHz */

#define FLASH_ACR REG(0x40023C00u)
#define FLASH_ACR_LATENCY_5WS 5u /* 150 < HCLK <= 168 MHz at 2.7 .. 3.6 V (RM0090 table 10) */
#define FLASH_ACR_LATENCY_MASK 7u
#define FLASH_ACR_PRFTEN (1u << 8)
#define FLASH_ACR_ICEN (1u << 9)
#define FLASH_ACR_DCEN (1u << 10)
#define FLASH_ACR_ICRST (1u << 11)
#define FLASH_ACR_DCRST (1u << 12)

/* PLL: VCO input 2 MHz (1 MHz for an odd crystal), VCO 336 MHz, /2 -> 168 MHz, /7 -> 48 MHz. */
#define PLL_CFG(in_hz) (((in_hz) % 2000000u == 0 ? (in_hz) / 2000000u | 168u << 6      \
                                                 : (in_hz) / 1000000u | 336u << 6) \
                        | 0u << 16 | 7u << 24)
#define SYSCLK_PLL_HZ 168000000u
#define HSI_HZ 16000000u
#define QEMU_TIMER_HZ 48000000u /* QEMU's fixed clock of its TIM2..5 model */

/* Polls of a ready flag before giving up: > 20 ms at 16 MHz, far beyond the HSE's 2 ms start-up
 * and the PLL's 0.1 ms lock; a few hundred microseconds under QEMU. */
#define READY_POLLS 100000u

/* ---- GPIO, USART1, TIM2, DAC, ADC1 ---- */
#define GPIOA_MODER REG(0x40020000u)
#define GPIOA_OSPEEDR REG(0x40020008u)
#define GPIOA_PUPDR REG(0x4002000Cu)
#define GPIOA_AFRH REG(0x40020024u)

#define USART1_SR REG(0x40011000u)
#define USART1_DR REG(0x40011004u)
#define USART1_BRR REG(0x40011008u)
#define USART1_CR1 REG(0x4001100Cu)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)

#define TIM2_CR1 REG(0x40000000u)
#define TIM2_DIER REG(0x4000000Cu)
#define TIM2_SR REG(0x40000010u)
#define TIM2_EGR REG(0x40000014u)
#define TIM2_CNT REG(0x40000024u)
#define TIM2_PSC REG(0x40000028u)
#define TIM2_ARR REG(0x4000002Cu)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_DIER_UIE (1u << 0)
#define TIM_SR_UIF (1u << 0)
#define TIM_EGR_UG (1u << 0)

#define DAC_CR REG(0x40007400u)
#define DAC_DHR12L1 REG(0x4000740Cu) /* 12-bit left-aligned: bits 15..4 */
#define DAC_CR_EN1 (1u << 0)

#define ADC1_SR REG(0x40012000u)
#define ADC1_CR1 REG(0x40012004u)
#define ADC1_CR2 REG(0x40012008u)
#define ADC1_SMPR2 REG(0x40012010u)
#define ADC1_SQR1 REG(0x4001202Cu)
#define ADC1_SQR3 REG(0x40012034u)
#define ADC1_DR REG(0x4001204Cu)
#define ADC_CCR REG(0x40012304u)
#define ADC_SR_EOC (1u << 1)
#define ADC_CR2_ADON (1u << 0)
#define ADC_CR2_SWSTART (1u << 30)
#define ADC_CCR_ADCPRE_DIV4 (1u << 16) /* ADCCLK = 84 / 4 = 21 MHz (<= 36 MHz) */
#define ADC_CHANNEL 1u                  /* PA1 = ADC123_IN1 */
#define ADC_SMP_15 1u                   /* 15 + 12 ADCCLK cycles: 1.3 us a conversion */
#define ADC_POLLS 256u                  /* bound of the wait for EOC: ~5 us at 168 MHz */

/* ---- core peripherals ---- */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2) /* processor clock (not HCLK/8) */
#define SYST_RELOAD 0xFFFFFFu        /* 24 bits: one period is 2^24 ticks, 99.9 ms at 168 MHz */
#define SCB_ICSR REG(0xE000ED04u)
#define SCB_ICSR_PENDSTSET (1u << 26)
#define SCB_SHPR3 REG(0xE000ED20u)
#define NVIC_ISER(n) REG(0xE000E100u + 4u * (n))
#define NVIC_ICER(n) REG(0xE000E180u + 4u * (n))
#define NVIC_ICPR(n) REG(0xE000E280u + 4u * (n))
#define NVIC_IPR8(irq) (*(volatile uint8_t *)(0xE000E400u + (irq)))
#define IRQ_TIM2 28u
#define IRQ_USART1 37u
/* Priorities (4 bits, in the top nibble; lower is more urgent): the control tick above the
 * SysTick wrap count above the link. */
#define PRIO_CONTROL 0x00u
#define PRIO_SYSTICK 0x40u
#define PRIO_UART 0x80u

/* Clocks as brought up (for the baud rate, the control timer and hemsmc_hal_tick_hz). */
static uint32_t sysclk_hz = HSI_HZ, pclk2_hz = HSI_HZ, tim2_hz = HSI_HZ;

/* Where the clock came from: 0 HSI only (PLL failed), 1 PLL from HSE, 2 PLL from HSI (no
 * crystal), 3 QEMU's model (no RCC). For a debugger. */
volatile uint32_t hemsmc_board_clock_source;

/* The last DAC code written, for a debugger or a test (QEMU does not model the DAC). */
volatile uint32_t hemsmc_board_dac_code;

/* Link queues (txq.h): transmit filled by the firmware and drained by the USART interrupt (or
 * tx_pump); receive filled by the interrupt and emptied by hemsmc_hal_uart_read. */
static uint8_t tx_storage[1024], rx_storage[256];
static hemsmc_txq txq, rxq;
/* Bytes lost: received while the receive queue was full (or overrun in the USART), and bytes
 * given to hemsmc_hal_uart_write beyond its free space. For a debugger. */
volatile uint32_t hemsmc_board_rx_lost, hemsmc_board_tx_dropped;

static volatile uint32_t systick_periods;

void SysTick_Handler(void);
void TIM2_IRQHandler(void);
void USART1_IRQHandler(void);

static uint32_t irq_save(void)
{
    uint32_t primask;
    __asm__ volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}

static void irq_restore(uint32_t primask)
{
    __asm__ volatile("msr primask, %0" ::"r"(primask) : "memory");
}

/* 1 when `mask` of `reg` reads `want` within READY_POLLS polls. */
static int wait_for(volatile uint32_t *reg, uint32_t mask, uint32_t want)
{
    uint32_t n;
    for (n = 0; n < READY_POLLS; ++n) {
        if ((*reg & mask) == want) {
            return 1;
        }
    }
    return 0;
}

static void clocks_init(void)
{
    uint32_t pll_in = HSE_HZ, pll_src = RCC_PLLCFGR_SRC_HSE;

    if (RCC_CR == 0) {
        /* QEMU's netduinoplus2: no RCC, the clocks are what QEMU fixes. The flash interface
         * is not modelled either; the ACR write below is made all the same. */
        hemsmc_board_clock_source = 3;
        FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
        sysclk_hz = SYSCLK_PLL_HZ;
        pclk2_hz = SYSCLK_PLL_HZ / 2u;
        tim2_hz = QEMU_TIMER_HZ;
        return;
    }

    RCC_APB1ENR |= RCC_APB1ENR_PWR;
    (void)RCC_APB1ENR; /* the write must reach the RCC before PWR is touched */
    PWR_CR |= PWR_CR_VOS;

    RCC_CR |= RCC_CR_HSEON;
    if (!wait_for(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY)) {
        RCC_CR &= ~RCC_CR_HSEON; /* no crystal: the PLL runs from the HSI */
        pll_in = HSI_HZ;
        pll_src = 0;
    }

    /* Wait states before the clock goes up; the caches are reset while they are off. */
    FLASH_ACR = FLASH_ACR_LATENCY_5WS;
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_ICRST | FLASH_ACR_DCRST;
    FLASH_ACR = FLASH_ACR_LATENCY_5WS;
    FLASH_ACR = FLASH_ACR_LATENCY_5WS | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    if ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != FLASH_ACR_LATENCY_5WS) {
        hemsmc_board_clock_source = 0; /* cannot run at 168 MHz without them: stay on the HSI */
        return;
    }

    RCC_CFGR = RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2; /* AHB /1, APB1 /4, APB2 /2 */
    RCC_PLLCFGR = (pll_in == HSI_HZ ? PLL_CFG(HSI_HZ) : PLL_CFG(HSE_HZ)) | pll_src;
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_for(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY)) {
        hemsmc_board_clock_source = 0;
        pclk2_hz = HSI_HZ / 2u;
        tim2_hz = HSI_HZ / 2u; /* 2 x PCLK1 = 2 x 4 MHz */
        return;
    }
    RCC_CFGR = (RCC_CFGR & ~3u) | RCC_CFGR_SW_PLL;
    if (!wait_for(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL)) {
        hemsmc_board_clock_source = 0;
        pclk2_hz = HSI_HZ / 2u;
        tim2_hz = HSI_HZ / 2u;
        return;
    }
    hemsmc_board_clock_source = pll_src ? 1u : 2u;
    sysclk_hz = SYSCLK_PLL_HZ;
    pclk2_hz = SYSCLK_PLL_HZ / 2u;
    tim2_hz = SYSCLK_PLL_HZ / 2u; /* APB1 prescaler != 1: timers run at 2 x PCLK1 */
}

static void gpio_init(void)
{
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIOA;
    (void)RCC_AHB1ENR;
    /* PA1 analog (ADC1_IN1), PA4 analog (DAC_OUT1), PA9/PA10 alternate function 7 (USART1). */
    GPIOA_MODER = (GPIOA_MODER & ~(3u << 2 | 3u << 8 | 3u << 18 | 3u << 20))
                  | 3u << 2 | 3u << 8 | 2u << 18 | 2u << 20;
    GPIOA_OSPEEDR |= 2u << 18;                                  /* TX: fast */
    GPIOA_PUPDR = (GPIOA_PUPDR & ~(3u << 20)) | 1u << 20;       /* RX: pull-up (idle high) */
    GPIOA_AFRH = (GPIOA_AFRH & ~(0xFu << 4 | 0xFu << 8)) | 7u << 4 | 7u << 8;
}

static void uart_init(void)
{
    hemsmc_txq_init(&txq, tx_storage, sizeof tx_storage);
    hemsmc_txq_init(&rxq, rx_storage, sizeof rx_storage);
    RCC_APB2ENR |= RCC_APB2ENR_USART1;
    (void)RCC_APB2ENR;
    USART1_BRR = (pclk2_hz + HEMSMC_UART_BAUD / 2u) / HEMSMC_UART_BAUD; /* oversampling 16 */
    USART1_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_IPR8(IRQ_USART1) = PRIO_UART;
    NVIC_ISER(IRQ_USART1 / 32u) = 1u << (IRQ_USART1 % 32u);
}

static void dac_init(void)
{
    RCC_APB1ENR |= RCC_APB1ENR_DAC;
    (void)RCC_APB1ENR;
    DAC_CR = DAC_CR_EN1; /* output buffer on, no trigger: a DHR write reaches the pin at once */
}

static void adc_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_ADC1;
    (void)RCC_APB2ENR;
    ADC_CCR = ADC_CCR_ADCPRE_DIV4;
    ADC1_CR1 = 0;                          /* 12 bits, no scan */
    ADC1_SMPR2 = ADC_SMP_15 << (3u * ADC_CHANNEL);
    ADC1_SQR1 = 0;                         /* one conversion in the sequence */
    ADC1_SQR3 = ADC_CHANNEL;
    ADC1_CR2 = ADC_CR2_ADON;
}

static void systick_init(void)
{
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | PRIO_SYSTICK << 24;
    SYST_RVR = SYST_RELOAD;
    SYST_CVR = 0; /* any write clears it: the count starts from the reload value */
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
}

void hemsmc_hal_init(void)
{
    clocks_init();
    systick_init();
    gpio_init();
    uart_init();
    dac_init();
    adc_init();
}

/* ---- link ---- */

/* Receive: bytes move from DR to the receive queue (from the interrupt). */
static void rx_take(void)
{
    const uint32_t sr = USART1_SR;
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        const uint8_t byte = (uint8_t)USART1_DR; /* reading SR then DR also clears ORE */
        if (sr & USART_SR_ORE) {
            hemsmc_board_rx_lost++;
        }
        if (hemsmc_txq_free(&rxq) == 0) {
            hemsmc_board_rx_lost++;
        } else {
            hemsmc_txq_push(&rxq, &byte, 1);
        }
    }
}

/* Transmit: queued bytes go to DR while it takes them (TXE); what is left is sent by the TXE
 * interrupt. Called with interrupts masked, or from the interrupt. QEMU 7.2's USART model raises
 * no TXE interrupt (its TXE is always set), so there everything leaves from here at once. */
static void tx_pump(void)
{
    const uint8_t *data;
    size_t n = hemsmc_txq_peek(&txq, &data), k = 0;
    while (k < n && (USART1_SR & USART_SR_TXE)) {
        USART1_DR = data[k++];
    }
    hemsmc_txq_pop(&txq, k);
    if (hemsmc_txq_used(&txq) == 0) {
        USART1_CR1 &= ~USART_CR1_TXEIE;
    } else {
        USART1_CR1 |= USART_CR1_TXEIE; /* the rest (or the part past the ring's end) */
    }
}

void USART1_IRQHandler(void)
{
    rx_take();
    if (USART1_CR1 & USART_CR1_TXEIE) {
        tx_pump();
    }
}

int hemsmc_hal_uart_read(uint8_t *byte)
{
    const uint8_t *data;
    if (hemsmc_txq_used(&rxq) == 0) {
        /* A byte whose interrupt was lost (a model that drops the line) is taken here. */
        const uint32_t primask = irq_save();
        rx_take();
        irq_restore(primask);
    }
    if (hemsmc_txq_peek(&rxq, &data) == 0) {
        return 0;
    }
    *byte = data[0];
    hemsmc_txq_pop(&rxq, 1);
    return 1;
}

size_t hemsmc_hal_uart_tx_free(void)
{
    return hemsmc_txq_free(&txq);
}

void hemsmc_hal_uart_write(const uint8_t *buf, size_t n)
{
    uint32_t primask;
    if (n > hemsmc_txq_free(&txq)) {
        hemsmc_board_tx_dropped += (uint32_t)n; /* the contract is n <= free: nothing is queued */
        return;
    }
    hemsmc_txq_push(&txq, buf, n);
    primask = irq_save();
    tx_pump();
    irq_restore(primask);
}

void hemsmc_hal_poll(void)
{
    const uint32_t primask = irq_save();
    tx_pump();
    irq_restore(primask);
}

/* ---- time ---- */

void SysTick_Handler(void)
{
    systick_periods++;
}

uint32_t hemsmc_hal_ticks(void)
{
    const uint32_t primask = irq_save();
    uint32_t periods = systick_periods, val = SYST_CVR;
    /* A wrap whose interrupt has not run yet (masked here, or below the caller's priority)
     * shows as a pending SysTick; read the counter again, it may predate the wrap. */
    if (SCB_ICSR & SCB_ICSR_PENDSTSET) {
        val = SYST_CVR;
        periods++;
    }
    irq_restore(primask);
    /* The counter runs RELOAD .. 1, 0, RELOAD ...; 0 is where a period ends: tick 0 of the next. */
    return (periods << 24) + ((SYST_RELOAD + 1u - val) & SYST_RELOAD);
}

uint32_t hemsmc_hal_tick_hz(void)
{
    return sysclk_hz;
}

/* ---- control timer ---- */

/* QEMU 7.2's TIM2..5 model cannot run this: it arms each alarm at now + (now + period) (an
 * absolute time added to the current one), so its interrupts come ever later; later QEMU
 * versions rewrote the model. On QEMU 7.2 the control timer starts but does not keep its rate. */
void TIM2_IRQHandler(void)
{
    if (TIM2_SR & TIM_SR_UIF) {
        TIM2_SR = ~TIM_SR_UIF; /* rc_w0: writing 1 elsewhere leaves the other flags alone */
        hemsmc_control_tick();
    }
}

void hemsmc_hal_control_timer_start(uint32_t rate_hz)
{
    const uint32_t ticks = rate_hz ? (tim2_hz + rate_hz / 2u) / rate_hz : 0u;
    if (ticks < 2u) {
        return; /* 0 Hz, or faster than the timer clock can divide */
    }
    RCC_APB1ENR |= RCC_APB1ENR_TIM2;
    (void)RCC_APB1ENR;
    TIM2_CR1 = 0;
    TIM2_PSC = 0;
    TIM2_ARR = ticks - 1u; /* 32-bit counter: no prescaler needed */
    TIM2_EGR = TIM_EGR_UG;      /* load PSC and ARR now */
    TIM2_SR = 0;
    TIM2_CNT = 0;
    TIM2_DIER = TIM_DIER_UIE;
    NVIC_IPR8(IRQ_TIM2) = PRIO_CONTROL;
    NVIC_ICPR(IRQ_TIM2 / 32u) = 1u << (IRQ_TIM2 % 32u);
    NVIC_ISER(IRQ_TIM2 / 32u) = 1u << (IRQ_TIM2 % 32u);
    TIM2_CR1 = TIM_CR1_ARPE | TIM_CR1_CEN;
}

void hemsmc_hal_control_timer_stop(void)
{
    TIM2_CR1 = 0;
    TIM2_DIER = 0;
    NVIC_ICER(IRQ_TIM2 / 32u) = 1u << (IRQ_TIM2 % 32u);
    NVIC_ICPR(IRQ_TIM2 / 32u) = 1u << (IRQ_TIM2 % 32u);
    TIM2_SR = 0;
}

/* The firmware's real-time mode (realtime.c) defines the tick; an image without it (the board
 * self-test) links with this empty one. */
__attribute__((weak)) void hemsmc_control_tick(void)
{
}

/* ---- field and strain ---- */

void hemsmc_hal_dac_write(uint32_t code)
{
    const uint32_t max = (1u << HEMSMC_DAC_BITS) - 1u;
    if (code > max) {
        code = max;
    }
    hemsmc_board_dac_code = code;
    /* m-bit code -> bits 15 .. 16 - m of the left-aligned register: full scale stays full scale */
    DAC_DHR12L1 = code << (16u - HEMSMC_DAC_BITS);
}

uint32_t hemsmc_hal_strain_read(void)
{
    uint32_t n;
    ADC1_CR2 |= ADC_CR2_SWSTART;
    for (n = 0; n < ADC_POLLS && !(ADC1_SR & ADC_SR_EOC); ++n) {
    }
    /* Reading DR clears EOC. Under QEMU EOC never rises (its model converts when DR is read). */
    return ADC1_DR & 0xFFFu;
}

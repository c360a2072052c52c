/* Reset, fault handlers and the vector table of the STM32F407 image (RM0090 table 61).
 * NOT YET RUN ON HARDWARE (see board_stm32f407.c). */
#include <stdint.h>

#include "stm32f407_regs.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void USART1_IRQHandler(void);
void TIM6_DAC_IRQHandler(void);
void d4_reset_entry(void);
void d4_fault(void);

/* Anything unexpected: servo-on off at once, then hang until the IWDG (20 ms) resets us. */
void d4_fault(void) {
    REG32(GPIOE_BASE + 0x18) = 0xFu << 16; /* BSRR: SON1..4 low */
    for (;;) {
    }
}

void d4_reset_entry(void) {
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    SCB_CPACR |= 0xFu << 20; /* FPU: CP10, CP11 full access */
    __asm volatile("dsb\n isb");
    main();
    d4_fault();
}

#define N_VECTORS (16 + 82)

__attribute__((section(".isr_vector"), used)) const void *const d4_vectors[N_VECTORS] = {
    [0] = &_estack,
    [1] = (const void *)d4_reset_entry,
    [2] = (const void *)d4_fault,  /* NMI */
    [3] = (const void *)d4_fault,  /* HardFault */
    [4] = (const void *)d4_fault,  /* MemManage */
    [5] = (const void *)d4_fault,  /* BusFault */
    [6] = (const void *)d4_fault,  /* UsageFault */
    [11] = (const void *)d4_fault, /* SVCall */
    [14] = (const void *)d4_fault, /* PendSV */
    [15] = (const void *)d4_fault, /* SysTick (unused) */
    [16 + 37] = (const void *)USART1_IRQHandler,
    [16 + 54] = (const void *)TIM6_DAC_IRQHandler,
};

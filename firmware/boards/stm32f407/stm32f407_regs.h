/* STM32F407 register definitions used by board_stm32f407.c, written here from the reference
 * manual RM0090 (no vendor HAL or CMSIS). Only what the board uses. */
#ifndef D4_STM32F407_REGS_H
#define D4_STM32F407_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(addr))

/* RCC (RM0090 6.3) */
#define RCC_BASE 0x40023800u
#define RCC_CR REG32(RCC_BASE + 0x00)
#define RCC_PLLCFGR REG32(RCC_BASE + 0x04)
#define RCC_CFGR REG32(RCC_BASE + 0x08)
#define RCC_AHB1ENR REG32(RCC_BASE + 0x30)
#define RCC_APB1ENR REG32(RCC_BASE + 0x40)
#define RCC_APB2ENR REG32(RCC_BASE + 0x44)
#define RCC_CSR REG32(RCC_BASE + 0x74)

/* FLASH interface (RM0090 3.9) */
#define FLASH_ACR REG32(0x40023C00u)

/* GPIO (RM0090 8.4) */
#define GPIOA_BASE 0x40020000u
#define GPIOB_BASE 0x40020400u
#define GPIOC_BASE 0x40020800u
#define GPIOD_BASE 0x40020C00u
#define GPIOE_BASE 0x40021000u
#define GPIO_MODER(b) REG32((b) + 0x00)
#define GPIO_OTYPER(b) REG32((b) + 0x04)
#define GPIO_OSPEEDR(b) REG32((b) + 0x08)
#define GPIO_PUPDR(b) REG32((b) + 0x0C)
#define GPIO_IDR(b) REG32((b) + 0x10)
#define GPIO_BSRR(b) REG32((b) + 0x18)
#define GPIO_AFRL(b) REG32((b) + 0x20)
#define GPIO_AFRH(b) REG32((b) + 0x24)

/* general-purpose timers (RM0090 18.4): TIM2, TIM5 32-bit; TIM3, TIM4 16-bit */
#define TIM2_BASE 0x40000000u
#define TIM3_BASE 0x40000400u
#define TIM4_BASE 0x40000800u
#define TIM5_BASE 0x40000C00u
#define TIM6_BASE 0x40001000u
#define TIM_CR1(b) REG32((b) + 0x00)
#define TIM_SMCR(b) REG32((b) + 0x08)
#define TIM_DIER(b) REG32((b) + 0x0C)
#define TIM_SR(b) REG32((b) + 0x10)
#define TIM_EGR(b) REG32((b) + 0x14)
#define TIM_CCMR1(b) REG32((b) + 0x18)
#define TIM_CCER(b) REG32((b) + 0x20)
#define TIM_CNT(b) REG32((b) + 0x24)
#define TIM_PSC(b) REG32((b) + 0x28)
#define TIM_ARR(b) REG32((b) + 0x2C)

/* USART1 (RM0090 30.6), on APB2 */
#define USART1_BASE 0x40011000u
#define USART_SR(b) REG32((b) + 0x00)
#define USART_DR(b) REG32((b) + 0x04)
#define USART_BRR(b) REG32((b) + 0x08)
#define USART_CR1(b) REG32((b) + 0x0C)
#define USART_CR3(b) REG32((b) + 0x14)
#define USART_SR_TXE (1u << 7)

/* DMA2 (RM0090 10.5): stream 2 channel 4 = USART1_RX */
#define DMA2_BASE 0x40026400u
#define DMA_SCR(b, s) REG32((b) + 0x10 + 0x18 * (s))
#define DMA_SNDTR(b, s) REG32((b) + 0x14 + 0x18 * (s))
#define DMA_SPAR(b, s) REG32((b) + 0x18 + 0x18 * (s))
#define DMA_SM0AR(b, s) REG32((b) + 0x1C + 0x18 * (s))

/* SPI1 (RM0090 28.5), on APB2: the external quad DAC */
#define SPI1_BASE 0x40013000u
#define SPI_CR1(b) REG32((b) + 0x00)
#define SPI_SR(b) REG32((b) + 0x08)
#define SPI_DR(b) REG32((b) + 0x0C)
#define SPI_SR_TXE (1u << 1)
#define SPI_SR_RXNE (1u << 0)
#define SPI_SR_BSY (1u << 7)

/* independent watchdog (RM0090 21.4) */
#define IWDG_KR REG32(0x40003000u)
#define IWDG_PR REG32(0x40003004u)
#define IWDG_RLR REG32(0x40003008u)

/* Cortex-M4 core: DWT cycle counter, NVIC, SCB */
#define DEMCR REG32(0xE000EDFCu)
#define DWT_CTRL REG32(0xE0001000u)
#define DWT_CYCCNT REG32(0xE0001004u)
#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n))
#define NVIC_ICER(n) REG32(0xE000E180u + 4u * (n))
#define NVIC_IPR8(n) (*(volatile uint8_t *)(0xE000E400u + (n)))
#define SCB_CPACR REG32(0xE000ED88u)

#define IRQ_TIM6_DAC 54u
#define IRQ_USART1 37u

#endif

/*
 * Bare-metal start-up for the STM32F405 (Cortex-M4F), enough for qemu's netduinoplus2 and
 * for the size report: vector table, .data copy, .bss clear, FPU on, main().
 */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);

void Reset_Handler(void);
void Default_Handler(void);

void Default_Handler(void)
{
    for (;;) {
    }
}

void Reset_Handler(void)
{
    /* CP10/CP11 full access before any floating-point instruction runs */
    *(volatile uint32_t *)0xE000ED88u |= (0xFu << 20);
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    const uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    (void)main();
    for (;;) {
    }
}

/* Cortex-M core vectors only: the runtime uses no peripheral interrupts. */
__attribute__((section(".isr_vector"), used)) static const uintptr_t vectors[16] = {
    (uintptr_t)&_estack,         (uintptr_t)Reset_Handler,   (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler,  (uintptr_t)Default_Handler, (uintptr_t)Default_Handler,
    (uintptr_t)Default_Handler,  0u, 0u, 0u, 0u,
    (uintptr_t)Default_Handler,  (uintptr_t)Default_Handler, 0u,
    (uintptr_t)Default_Handler,  (uintptr_t)Default_Handler,
};

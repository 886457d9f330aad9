/*
 * Minimal reporting for the test programs: printf on the host, ARM semihosting (no libc
 * stdio) on the emulated STM32F405. Integers only, so no float formatting is needed on target.
 */
#ifndef LAE_REPORT_H
#define LAE_REPORT_H

#include <stdint.h>

#ifdef LAE_SEMIHOSTING
static inline int32_t sh_call(int32_t op, const void *arg)
{
    register int32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}
static inline void rpt_str(const char *s) { (void)sh_call(0x04, s); } /* SYS_WRITE0 */
static inline void rpt_exit(int code)
{
    /* SYS_EXIT: ADP_Stopped_ApplicationExit (0x20026) -> status 0, RunTimeErrorUnknown -> 1 */
    (void)sh_call(0x18, (const void *)(uintptr_t)(code == 0 ? 0x20026u : 0x20023u));
    for (;;) {
    }
}
#else
#include <stdio.h>
#include <stdlib.h>
static inline void rpt_str(const char *s) { fputs(s, stdout); }
static inline void rpt_exit(int code)
{
    fflush(stdout);
    exit(code);
}
#endif

static inline void rpt_u32(uint32_t v)
{
    char buf[11];
    int i = 10;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + (v % 10u));
        v /= 10u;
    } while (v && i > 0);
    rpt_str(&buf[i]);
}

#endif /* LAE_REPORT_H */

/*
 * Host timing of lae_step over the golden sequence, N steps, in one of three modes:
 *   mixed  replay the sequence with the editor on (flags as they come)
 *   edit   every step edited: only the sequence's flagged observations, with the buffer
 *          primed to n - 1 entries before each step (the worst case: classifier + GRU)
 *   base   the editor off (the base policy alone)
 * Prints one line: mode, steps, microseconds per step, edited steps. Under
 * `valgrind --tool=callgrind --toggle-collect=lae_step` the collected Ir / N is the
 * instruction count per step.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "lae.h"
#include "lae_golden.h"

int main(int argc, char **argv)
{
    const long steps = argc > 1 ? atol(argv[1]) : 20000L;
    const char *mode = argc > 2 ? argv[2] : "mixed";
    const int edit = strcmp(mode, "edit") == 0, base = strcmp(mode, "base") == 0;
    int flagged[LAE_GOLDEN_T], n_flagged = 0;
    for (int s = 0; s < LAE_GOLDEN_T; ++s) {
        if (LAE_GOLDEN_SEQ_FLAGS[s] & LAE_FLAG_UNSAFE) {
            flagged[n_flagged++] = s;
        }
    }
    if (edit && n_flagged == 0) {
        fprintf(stderr, "no flagged step in the golden sequence\n");
        return 1;
    }
    lae_state_t st;
    lae_state_init(&st, base ? 0 : 1);
    float thrust[LAE_ACT_DIM], sink = 0.0f;
    long edited = 0;
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long s = 0; s < steps; ++s) {
        int idx = (int)(s % LAE_GOLDEN_T);
        if (edit) {
            idx = flagged[s % n_flagged];
            st.count = LAE_HISTORY_N - 1;
        }
        const uint32_t f = lae_step(&st, LAE_GOLDEN_SEQ_OBS[idx], thrust);
        edited += (f & LAE_FLAG_EDITED) ? 1 : 0;
        sink += thrust[0];
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    const double us = (double)(b.tv_sec - a.tv_sec) * 1e6 + (double)(b.tv_nsec - a.tv_nsec) * 1e-3;
    printf("mode %s steps %ld us_per_step %.4f edited %ld checksum %g\n", mode, steps,
           us / (double)steps, edited, (double)sink);
    return 0;
}

/*
 * The smallest program that links the whole runtime for the size report: one drone's state,
 * lae_step in a loop on an observation the compiler cannot see through.
 */
#include "lae.h"

static lae_state_t drone; /* the per-drone state: the runtime's whole RAM besides the stack */

int main(void)
{
    volatile float sink;
    float obs[LAE_OBS_DIM], thrust[LAE_ACT_DIM];
    lae_state_init(&drone, 1);
    for (uint32_t t = 0;; ++t) {
        for (int i = 0; i < LAE_OBS_DIM; ++i) {
            obs[i] = *(volatile const float *)(0x20000000u + 4u * (uint32_t)i);
        }
        const uint32_t flags = lae_step(&drone, obs, thrust);
        sink = thrust[0] + thrust[1] + thrust[2] + thrust[3] + (float)(flags + t);
    }
    (void)sink;
    return 0;
}

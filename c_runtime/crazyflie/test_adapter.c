/*
 * Host unit test of the Crazyflie observation mapping, with hand-worked cases.
 * (tests/test_c_runtime_crazyflie.py also checks it against the simulator's observe().)
 */
#include <math.h>
#include <stdio.h>

#include "lae_cf_adapter.h"

static int failures = 0;

static void near(const char *what, float got, float want)
{
    if (!(fabsf(got - want) <= 1e-6f + 1e-6f * fabsf(want))) {
        printf("FAIL %s: got %.9g want %.9g\n", what, (double)got, (double)want);
        ++failures;
    }
}

int main(void)
{
    float obs[LAE_CF_OBS_DIM];
    /* level, yawed by +90 degrees about z: q = (0, 0, sin 45, cos 45) */
    const float s = 0.70710678f;
    lae_cf_self_t self = {{1.0f, 2.0f, 1.5f}, {0.5f, 0.0f, -0.1f}, 0.0f, 0.0f, s, s,
                          {180.0f, 0.0f, -90.0f}};
    const lae_cf_vec3_t goal = {4.0f, 2.0f, 2.0f};
    lae_cf_neighbour_t nb[3] = {
        {{1.0f, 5.0f, 1.5f}, {0.0f, 0.0f, 0.0f}, 1},   /* 3 m away, no closing speed */
        {{1.0f, 2.0f, 3.5f}, {0.5f, 0.0f, -1.1f}, 1},  /* 2 m above, closing at 1 m/s */
        {{1.1f, 2.0f, 1.5f}, {0.0f, 0.0f, 0.0f}, 0},   /* closest, but invalid */
    };
    const lae_cf_column_t col[1] = {{1.0f, 3.0f, 0.3f}};
    lae_cf_build_obs(&self, &goal, nb, 3, col, 1, obs);
    near("rel goal x", obs[0], -3.0f);
    near("rel goal z", obs[2], -0.5f);
    near("vel x", obs[3], 0.5f);
    /* R = yaw 90: body x -> world y. Row-major: [0 -1 0; 1 0 0; 0 0 1] */
    near("R00", obs[6], 0.0f);
    near("R01", obs[7], -1.0f);
    near("R10", obs[9], 1.0f);
    near("R22", obs[14], 1.0f);
    near("omega x (rad/s)", obs[15], 3.14159265f);
    near("omega z (rad/s)", obs[17], -1.57079633f);
    near("altitude", obs[18], 1.5f);
    /* ranking: neighbour 1 scores 2 + (-1) = 1, neighbour 0 scores 3: 1 first */
    near("n1 dz", obs[21], 2.0f);
    near("n1 dvz", obs[24], -1.0f);
    near("n1 dvx", obs[22], 0.0f);
    near("n2 dy", obs[26], 3.0f);
    /* SDF: centre point (1, 2) is 1 m from the axis (1, 3): 0.7; (dx=0, dy=+0.1) -> 0.6 */
    near("sdf centre", obs[35], 0.7f);
    near("sdf dy+", obs[36], 0.6f);
    near("sdf dx-,dy-", obs[31], sqrtf(0.01f + 1.21f) - 0.3f);

    /* no neighbours, no columns: parked neighbours and the SDF cap */
    lae_cf_build_obs(&self, &goal, NULL, 0, NULL, 0, obs);
    near("missing neighbour pos", obs[19], LAE_CF_POS_CLIP);
    near("missing neighbour vel", obs[28], 0.0f);
    near("sdf cap", obs[39], LAE_CF_SDF_MAX);

    /* clipping of far and fast neighbours */
    lae_cf_neighbour_t far = {{30.0f, -30.0f, 1.5f}, {10.0f, 0.0f, 0.0f}, 1};
    lae_cf_build_obs(&self, &goal, &far, 1, NULL, 0, obs);
    near("clip pos +", obs[19], 10.0f);
    near("clip pos -", obs[20], -10.0f);
    near("clip vel", obs[22], 6.0f);

    /* actions -> forces */
    const float act[4] = {-1.0f, 1.0f, 0.0526f, NAN};
    float forces[4];
    lae_cf_actions_to_forces(act, forces);
    near("force idle", forces[0], 0.0f);
    near("force max", forces[1], 1.0f);
    near("force hover", forces[2], 0.5263f);
    near("force NaN", forces[3], 0.0f);
    const float wild[4] = {-7.0f, 7.0f, INFINITY, -INFINITY};
    lae_cf_actions_to_forces(wild, forces);
    near("clip low", forces[0], 0.0f);
    near("clip high", forces[1], 1.0f);
    near("inf", forces[2], 1.0f);
    near("-inf", forces[3], 0.0f);

    if (failures) {
        printf("adapter FAILED (%d)\n", failures);
        return 1;
    }
    printf("adapter PASS\n");
    return 0;
}

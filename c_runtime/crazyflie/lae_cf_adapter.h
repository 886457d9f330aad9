/*
 * Crazyflie adapter: firmware quantities -> the policy's 40-value observation, and the
 * policy's four actions -> normalised motor forces.
 *
 * Firmware-independent (plain structs, C99, no heap, no globals) so that the mapping is unit
 * tested on the host against the simulator (tests/test_c_runtime_crazyflie.py); the firmware
 * glue in controller_lae.c fills these structs from state_t, sensorData_t and setpoint_t.
 *
 * Observation layout (envs/observation.py, K = 2 neighbours):
 *   0:3 position - goal (world, m)   3:6 velocity (world, m/s)   6:15 R body->world, row-major
 *   15:18 body rates (rad/s)          18 altitude z (m)
 *   19:25, 25:31 neighbours ranked by distance + dot(unit(p_j - p_i), v_j - v_i), lower index
 *   first on ties: p_j - p_i, v_j - v_i, clipped to +-10 m and +-6 m/s; a missing neighbour
 *   reads (10, 10, 10) m, (0, 0, 0) m/s
 *   31:40 distance to the nearest column surface on the 3x3 grid (dx_a, dy_b),
 *   d in (-0.1, 0, 0.1) m, index 31 + 3a + b, capped at 10 m
 */
#ifndef LAE_CF_ADAPTER_H
#define LAE_CF_ADAPTER_H

#include <stdint.h>

#define LAE_CF_OBS_DIM 40
#define LAE_CF_K_NEIGHBOURS 2
#define LAE_CF_POS_CLIP 10.0f
#define LAE_CF_VEL_CLIP 6.0f
#define LAE_CF_SDF_SPACING 0.1f
#define LAE_CF_SDF_MAX 10.0f

typedef struct {
    float x, y, z;
} lae_cf_vec3_t;

typedef struct {
    lae_cf_vec3_t pos;        /* state->position, world frame, m */
    lae_cf_vec3_t vel;        /* state->velocity, world frame, m/s */
    float qx, qy, qz, qw;     /* state->attitudeQuaternion (x, y, z, w), body -> world */
    lae_cf_vec3_t gyro_deg_s; /* sensors->gyro, body frame, deg/s (converted to rad/s) */
} lae_cf_self_t;

typedef struct {
    lae_cf_vec3_t pos, vel; /* world frame */
    int32_t valid;          /* 0: slot unused or stale */
} lae_cf_neighbour_t;

typedef struct {
    float x, y, radius; /* a vertical column (floor to ceiling), m */
} lae_cf_column_t;

/* Fill obs[40]. goal: the position setpoint. Neighbours and columns may be NULL when n is 0. */
void lae_cf_build_obs(const lae_cf_self_t *self, const lae_cf_vec3_t *goal,
                      const lae_cf_neighbour_t *neighbours, int n_neighbours,
                      const lae_cf_column_t *columns, int n_columns, float obs[LAE_CF_OBS_DIM]);

/* Actions in [-1, 1] (the runtime's thrust[4], motor order M1..M4 = FR, BR, BL, FL as the
 * simulator) -> normalised forces in [0, 1] for control_t.normalizedForces: 0.5 (a + 1),
 * clipped; NaN gives 0 (motor idle). */
void lae_cf_actions_to_forces(const float action[4], float forces[4]);

#endif /* LAE_CF_ADAPTER_H */

/*
 * Crazyflie adapter implementation; see lae_cf_adapter.h. Mirrors envs/observation.py and
 * envs/sdf.py step by step (float32).
 */
#include "lae_cf_adapter.h"

#include <math.h>

#define DEG2RAD 0.017453292519943295f

static float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

/* Rotation body -> world of the unit quaternion (x, y, z, w), row-major. */
static void quat_to_rot(float qx, float qy, float qz, float qw, float r[9])
{
    r[0] = 1.0f - 2.0f * (qy * qy + qz * qz);
    r[1] = 2.0f * (qx * qy - qz * qw);
    r[2] = 2.0f * (qx * qz + qy * qw);
    r[3] = 2.0f * (qx * qy + qz * qw);
    r[4] = 1.0f - 2.0f * (qx * qx + qz * qz);
    r[5] = 2.0f * (qy * qz - qx * qw);
    r[6] = 2.0f * (qx * qz - qy * qw);
    r[7] = 2.0f * (qy * qz + qx * qw);
    r[8] = 1.0f - 2.0f * (qx * qx + qy * qy);
}

/* The simulator's ranking score: distance + closing term (lower ranks first). */
static float rank_score(const lae_cf_self_t *self, const lae_cf_neighbour_t *nb)
{
    const float rx = nb->pos.x - self->pos.x, ry = nb->pos.y - self->pos.y,
                rz = nb->pos.z - self->pos.z;
    const float dist = sqrtf(rx * rx + ry * ry + rz * rz);
    const float inv = 1.0f / (dist > 1e-9f ? dist : 1e-9f);
    const float vx = nb->vel.x - self->vel.x, vy = nb->vel.y - self->vel.y,
                vz = nb->vel.z - self->vel.z;
    return dist + (rx * inv * vx + ry * inv * vy + rz * inv * vz);
}

static void neighbour_block(const lae_cf_self_t *self, const lae_cf_neighbour_t *neighbours,
                            int n, float *out)
{
    int picked[LAE_CF_K_NEIGHBOURS];
    for (int k = 0; k < LAE_CF_K_NEIGHBOURS; ++k) {
        int best = -1;
        float best_score = INFINITY;
        for (int j = 0; j < n; ++j) {
            int taken = 0;
            for (int m = 0; m < k; ++m) {
                taken |= picked[m] == j;
            }
            if (!neighbours[j].valid || taken) {
                continue;
            }
            const float s = rank_score(self, &neighbours[j]);
            if (s < best_score) { /* strict: ties go to the lower index */
                best_score = s;
                best = j;
            }
        }
        picked[k] = best;
        float *o = out + 6 * k;
        if (best < 0) {
            o[0] = o[1] = o[2] = LAE_CF_POS_CLIP;
            o[3] = o[4] = o[5] = 0.0f;
            continue;
        }
        const lae_cf_neighbour_t *nb = &neighbours[best];
        o[0] = clampf(nb->pos.x - self->pos.x, -LAE_CF_POS_CLIP, LAE_CF_POS_CLIP);
        o[1] = clampf(nb->pos.y - self->pos.y, -LAE_CF_POS_CLIP, LAE_CF_POS_CLIP);
        o[2] = clampf(nb->pos.z - self->pos.z, -LAE_CF_POS_CLIP, LAE_CF_POS_CLIP);
        o[3] = clampf(nb->vel.x - self->vel.x, -LAE_CF_VEL_CLIP, LAE_CF_VEL_CLIP);
        o[4] = clampf(nb->vel.y - self->vel.y, -LAE_CF_VEL_CLIP, LAE_CF_VEL_CLIP);
        o[5] = clampf(nb->vel.z - self->vel.z, -LAE_CF_VEL_CLIP, LAE_CF_VEL_CLIP);
    }
}

static float sdf_at(float x, float y, const lae_cf_column_t *columns, int n)
{
    float best = LAE_CF_SDF_MAX;
    for (int c = 0; c < n; ++c) {
        const float dx = x - columns[c].x, dy = y - columns[c].y;
        const float d = sqrtf(dx * dx + dy * dy) - columns[c].radius;
        best = d < best ? d : best;
    }
    return best;
}

void lae_cf_build_obs(const lae_cf_self_t *self, const lae_cf_vec3_t *goal,
                      const lae_cf_neighbour_t *neighbours, int n_neighbours,
                      const lae_cf_column_t *columns, int n_columns, float obs[LAE_CF_OBS_DIM])
{
    obs[0] = self->pos.x - goal->x;
    obs[1] = self->pos.y - goal->y;
    obs[2] = self->pos.z - goal->z;
    obs[3] = self->vel.x;
    obs[4] = self->vel.y;
    obs[5] = self->vel.z;
    quat_to_rot(self->qx, self->qy, self->qz, self->qw, obs + 6);
    obs[15] = self->gyro_deg_s.x * DEG2RAD;
    obs[16] = self->gyro_deg_s.y * DEG2RAD;
    obs[17] = self->gyro_deg_s.z * DEG2RAD;
    obs[18] = self->pos.z;
    neighbour_block(self, neighbours, neighbours ? n_neighbours : 0, obs + 19);
    static const float offsets[3] = {-LAE_CF_SDF_SPACING, 0.0f, LAE_CF_SDF_SPACING};
    for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 3; ++b) {
            obs[31 + 3 * a + b] = sdf_at(self->pos.x + offsets[a], self->pos.y + offsets[b],
                                         columns, columns ? n_columns : 0);
        }
    }
}

void lae_cf_actions_to_forces(const float action[4], float forces[4])
{
    for (int i = 0; i < 4; ++i) {
        const float f = 0.5f * (action[i] + 1.0f);
        forces[i] = f == f ? clampf(f, 0.0f, 1.0f) : 0.0f; /* NaN -> idle */
    }
}

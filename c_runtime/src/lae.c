/*
 * LAE runtime implementation. See include/lae.h for the contract; lae_jax/ for the reference.
 */
#include "lae.h"

#include <math.h>
#include <string.h>

#include "lae_params.h"

#if LAE_EDIT_OFFSET + LAE_EDIT_DIM > LAE_Z_DIM
#error "edited slice exceeds the site latent"
#endif

/* y = W x + b, W stored [n_out][n_in]; the bias is added after the dot product, as XLA. */
static void dense(const float *w, const float *b, const float *x, float *y, int n_in,
                  int n_out)
{
    for (int o = 0; o < n_out; ++o) {
        const float *row = w + (size_t)o * (size_t)n_in;
        float acc = 0.0f;
        for (int i = 0; i < n_in; ++i) {
            acc += row[i] * x[i];
        }
        y[o] = b ? acc + b[o] : acc;
    }
}

static float sigmoidf(float x) { return 1.0f / (1.0f + expf(-x)); }

/* Flax LayerNorm over the last axis: fast variance E[x^2] - E[x]^2, clipped at 0. */
static void layer_norm(const float *x, float *y, int n)
{
    float mean = 0.0f, mean_sq = 0.0f;
    for (int i = 0; i < n; ++i) {
        mean += x[i];
        mean_sq += x[i] * x[i];
    }
    mean /= (float)n;
    mean_sq /= (float)n;
    float var = mean_sq - mean * mean;
    var = var > 0.0f ? var : 0.0f;
    const float inv = 1.0f / sqrtf(var + LAE_LN_EPSILON);
    for (int i = 0; i < n; ++i) {
        y[i] = (x[i] - mean) * (inv * LAE_LN_SCALE[i]) + LAE_LN_BIAS[i];
    }
}

void lae_policy_encode(const float obs[LAE_OBS_DIM], float z1[LAE_Z_DIM],
                       lae_encode_trace_t *trace)
{
    enum { W = LAE_ENC_WIDTH, T = LAE_N_TOKENS };
    float pre[3][W], tok[T][W], q[T][W], k[T][W], v[T][W], ctx[T][W], att[T][W];
    dense(&LAE_W_SELF[0][0], LAE_B_SELF, obs, pre[0], LAE_SELF_DIM, W);
    dense(&LAE_W_NEIGH[0][0], LAE_B_NEIGH, obs + LAE_SELF_DIM, pre[1], LAE_NEIGH_DIM, W);
    dense(&LAE_W_OBST[0][0], LAE_B_OBST, obs + LAE_SELF_DIM + LAE_NEIGH_DIM, pre[2],
          LAE_OBST_DIM, W);
    for (int i = 0; i < W; ++i) {
        z1[i] = tanhf(pre[0][i]);
        tok[0][i] = tanhf(pre[1][i]);
        tok[1][i] = tanhf(pre[2][i]);
    }
    for (int t = 0; t < T; ++t) {
        dense(&LAE_W_Q[0][0], NULL, tok[t], q[t], W, W);
        dense(&LAE_W_K[0][0], NULL, tok[t], k[t], W, W);
        dense(&LAE_W_V[0][0], NULL, tok[t], v[t], W, W);
    }
    /* single-head attention of the two tokens over each other, softmax over keys */
    for (int t = 0; t < T; ++t) {
        float s[T], mx = -INFINITY, sum = 0.0f;
        for (int u = 0; u < T; ++u) {
            float dot = 0.0f;
            for (int i = 0; i < W; ++i) {
                dot += q[t][i] * k[u][i];
            }
            s[u] = dot / LAE_ATTN_DIVISOR;
            mx = s[u] > mx ? s[u] : mx;
        }
        for (int u = 0; u < T; ++u) {
            s[u] = expf(s[u] - mx);
            sum += s[u];
        }
        for (int i = 0; i < W; ++i) {
            float c = 0.0f;
            for (int u = 0; u < T; ++u) {
                c += (s[u] / sum) * v[u][i];
            }
            ctx[t][i] = c;
        }
        dense(&LAE_W_O[0][0], NULL, ctx[t], att[t], W, W);
        float res[W];
        for (int i = 0; i < W; ++i) {
            res[i] = tok[t][i] + att[t][i];
        }
        layer_norm(res, z1 + W * (t + 1), W);
    }
    if (trace) {
        memcpy(trace->self_pre, pre[0], sizeof pre[0]);
        memcpy(trace->neigh_pre, pre[1], sizeof pre[1]);
        memcpy(trace->obst_pre, pre[2], sizeof pre[2]);
        memcpy(trace->q, q, sizeof q);
        memcpy(trace->k, k, sizeof k);
        memcpy(trace->v, v, sizeof v);
        memcpy(trace->attn_out, att, sizeof att);
        memcpy(trace->norm_out, z1 + W, sizeof trace->norm_out);
    }
}

void lae_policy_mix(const float z1[LAE_Z_DIM], float z2[LAE_Z_DIM])
{
    dense(&LAE_W_MIX[0][0], LAE_B_MIX, z1, z2, LAE_Z_DIM, LAE_Z_DIM);
    for (int i = 0; i < LAE_Z_DIM; ++i) {
        z2[i] = tanhf(z2[i]);
    }
}

void lae_policy_act(const float z2[LAE_Z_DIM], float action[LAE_ACT_DIM])
{
    dense(&LAE_W_ACT[0][0], LAE_B_ACT, z2, action, LAE_Z_DIM, LAE_ACT_DIM);
}

void lae_policy_forward(const float obs[LAE_OBS_DIM], float z1[LAE_Z_DIM], float z2[LAE_Z_DIM],
                        float action[LAE_ACT_DIM])
{
    lae_policy_encode(obs, z1, NULL);
    lae_policy_mix(z1, z2);
    lae_policy_act(z2, action);
}

float lae_classifier_logit(const float z[LAE_Z_DIM], float hidden[LAE_CLF_HIDDEN])
{
    float h[LAE_CLF_HIDDEN];
    dense(&LAE_CLF_W1[0][0], LAE_CLF_B1, z, h, LAE_Z_DIM, LAE_CLF_HIDDEN);
    float acc = 0.0f;
    for (int j = 0; j < LAE_CLF_HIDDEN; ++j) {
        acc += (h[j] > 0.0f ? h[j] : 0.0f) * LAE_CLF_W2[j];
    }
    if (hidden) {
        memcpy(hidden, h, sizeof h);
    }
    return acc + LAE_CLF_B2[0];
}

int lae_is_unsafe(float logit) { return logit > LAE_LOGIT_THRESHOLD; }

void lae_gru_step(const float h[LAE_GRU_HIDDEN], const float x[LAE_EDIT_DIM],
                  float h_out[LAE_GRU_HIDDEN])
{
    enum { H = LAE_GRU_HIDDEN, D = LAE_EDIT_DIM };
    float ir[H], iz[H], in[H], hr[H], hz[H], hn[H];
    dense(&LAE_GRU_W_IR[0][0], LAE_GRU_B_IR, x, ir, D, H);
    dense(&LAE_GRU_W_IZ[0][0], LAE_GRU_B_IZ, x, iz, D, H);
    dense(&LAE_GRU_W_IN[0][0], LAE_GRU_B_IN, x, in, D, H);
    dense(&LAE_GRU_W_HR[0][0], NULL, h, hr, H, H);
    dense(&LAE_GRU_W_HZ[0][0], NULL, h, hz, H, H);
    dense(&LAE_GRU_W_HN[0][0], LAE_GRU_B_HN, h, hn, H, H);
    for (int j = 0; j < H; ++j) {
        const float r = sigmoidf(ir[j] + hr[j]);
        const float z = sigmoidf(iz[j] + hz[j]);
        const float n = tanhf(in[j] + r * hn[j]);
        h_out[j] = (1.0f - z) * n + z * h[j];
    }
}

void lae_gru_head(const float h[LAE_GRU_HIDDEN], float out[LAE_EDIT_DIM])
{
    dense(&LAE_GRU_W_HEAD[0][0], LAE_GRU_B_HEAD, h, out, LAE_GRU_HIDDEN, LAE_EDIT_DIM);
}

void lae_lcwm_predict(const float *history, float out[LAE_EDIT_DIM])
{
    float h[2][LAE_GRU_HIDDEN];
    memset(h[0], 0, sizeof h[0]);
    for (int i = 0; i < LAE_HISTORY_N; ++i) {
        lae_gru_step(h[i & 1], history + i * LAE_EDIT_DIM, h[(i + 1) & 1]);
    }
    lae_gru_head(h[LAE_HISTORY_N & 1], out);
}

void lae_state_init(lae_state_t *state, int editor_enabled)
{
    memset(state, 0, sizeof *state);
    state->editor_enabled = editor_enabled ? 1 : 0;
}

void lae_set_editor(lae_state_t *state, int editor_enabled) { lae_state_init(state, editor_enabled); }

static void reset_buffer(lae_state_t *state)
{
    memset(state->buffer, 0, sizeof state->buffer);
    state->count = 0;
}

/* Algorithm 1 on the site latent z (30), in place. Returns the LAE_FLAG_UNSAFE/EDITED bits. */
static uint32_t edit_site(lae_state_t *state, float z[LAE_Z_DIM], float *logit_out)
{
    const float logit = lae_classifier_logit(z, NULL);
    *logit_out = logit;
    if (!lae_is_unsafe(logit)) {
        reset_buffer(state);
        return 0u;
    }
    /* append the original latent, dropping the oldest once full */
    memmove(state->buffer[0], state->buffer[1], sizeof(float) * LAE_EDIT_DIM * (LAE_HISTORY_N - 1));
    memcpy(state->buffer[LAE_HISTORY_N - 1], z + LAE_EDIT_OFFSET, sizeof(float) * LAE_EDIT_DIM);
    state->count = state->count < LAE_HISTORY_N ? state->count + 1 : LAE_HISTORY_N;
    if (state->count < LAE_HISTORY_N) {
        return LAE_FLAG_UNSAFE;
    }
    float pred[LAE_EDIT_DIM];
    lae_lcwm_predict(&state->buffer[0][0], pred);
    if (LAE_EDIT_GAIN == 1.0f) {
        memcpy(z + LAE_EDIT_OFFSET, pred, sizeof pred);
    } else { /* as the JAX step: subtract, multiply, add */
        for (int i = 0; i < LAE_EDIT_DIM; ++i) {
            const float part = z[LAE_EDIT_OFFSET + i];
            z[LAE_EDIT_OFFSET + i] = part + LAE_EDIT_GAIN * (pred[i] - part);
        }
    }
    return LAE_FLAG_UNSAFE | LAE_FLAG_EDITED;
}

static void fallback(lae_state_t *state, float thrust[LAE_ACT_DIM])
{
    for (int i = 0; i < LAE_ACT_DIM; ++i) {
        thrust[i] = LAE_FALLBACK_ACTION;
    }
    reset_buffer(state);
}

uint32_t lae_step_ex(lae_state_t *state, const float obs[LAE_OBS_DIM],
                     float thrust[LAE_ACT_DIM], lae_trace_t *trace)
{
    for (int i = 0; i < LAE_OBS_DIM; ++i) {
        if (!isfinite(obs[i])) {
            fallback(state, thrust);
            return LAE_FLAG_BAD_INPUT;
        }
    }
    float z1[LAE_Z_DIM], z2[LAE_Z_DIM], logit = 0.0f;
    uint32_t flags = 0u;
    lae_policy_encode(obs, z1, NULL);
    if (trace) {
        memcpy(trace->z1, z1, sizeof z1);
    }
    if (LAE_SITE == LAE_SITE_Z2_ALL) {
        lae_policy_mix(z1, z2);
        if (trace) {
            memcpy(trace->z2, z2, sizeof z2);
        }
        if (state->editor_enabled) {
            flags = edit_site(state, z2, &logit);
        }
        lae_policy_act(z2, thrust);
        if (trace) {
            memcpy(trace->z_site, z2, sizeof z2);
        }
    } else {
        if (state->editor_enabled) {
            flags = edit_site(state, z1, &logit);
        }
        if (trace) {
            memcpy(trace->z_site, z1, sizeof z1);
        }
        lae_policy_mix(z1, z2);
        if (trace) {
            memcpy(trace->z2, z2, sizeof z2);
        }
        lae_policy_act(z2, thrust);
    }
    if (trace) {
        trace->logit = logit;
    }
    for (int i = 0; i < LAE_ACT_DIM; ++i) {
        if (!isfinite(thrust[i])) {
            fallback(state, thrust);
            return flags | LAE_FLAG_BAD_OUTPUT;
        }
    }
    return flags;
}

uint32_t lae_step(lae_state_t *state, const float obs[LAE_OBS_DIM], float thrust[LAE_ACT_DIM])
{
    return lae_step_ex(state, obs, thrust, NULL);
}

void lae_step_many(lae_state_t *states, size_t n, const float *obs, float *thrust,
                   uint32_t *flags)
{
    for (size_t d = 0; d < n; ++d) {
        const uint32_t f = lae_step(&states[d], obs + d * LAE_OBS_DIM, thrust + d * LAE_ACT_DIM);
        if (flags) {
            flags[d] = f;
        }
    }
}

/*
 * The C runtime against JAX's golden vectors (lae_golden.h), on the host and on the emulated
 * STM32F405. Tolerance: |c - jax| <= 1e-5 + 1e-4 |jax|. Editing flags must match exactly.
 * Also: editor off = the base policy, the bad-input contract of lae_step, and lae_step_m (the
 * weights copied, the GRU cache; what the firmware app calls) giving lae_step's bits exactly.
 * Prints "bits_hash H": a hash of the bits of every output, equal wherever the same numerics
 * run (the host with -DLAE_OWN_MATH=1 and the Cortex-M4 build).
 * On the target (LAE_SEMIHOSTING) it also times lae_step with SysTick under qemu -icount.
 */
#include <math.h>
#include <string.h>

#include "lae.h"
#include "lae_golden.h"
#include "report.h"

#define ATOL 1e-5f
#define RTOL 1e-4f

typedef struct {
    uint32_t checked, failed;
    float worst; /* largest |c - jax| / (ATOL + RTOL |jax|) */
} tally_t;

static uint32_t bits_hash = 2166136261u; /* FNV-1a over the outputs' bits */
static void hash_floats(const float *x, int n)
{
    for (int i = 0; i < n; ++i) {
        uint32_t u;
        memcpy(&u, &x[i], sizeof u);
        for (int b = 0; b < 4; ++b) {
            bits_hash = (bits_hash ^ ((u >> (8 * b)) & 0xFFu)) * 16777619u;
        }
    }
}

static void check(tally_t *t, const char *what, const float *got, const float *want, int n)
{
    hash_floats(got, n);
    int bad = 0;
    for (int i = 0; i < n; ++i) {
        const float err = fabsf(got[i] - want[i]);
        const float ratio = err / (ATOL + RTOL * fabsf(want[i]));
        if (!(ratio <= 1.0f)) { /* also catches NaN */
            bad = 1;
        }
        if (ratio > t->worst || ratio != ratio) {
            t->worst = ratio;
        }
    }
    t->checked += 1u;
    if (bad) {
        t->failed += 1u;
        rpt_str("FAIL ");
        rpt_str(what);
        rpt_str("\n");
    }
}

static void expect(tally_t *t, const char *what, int ok)
{
    t->checked += 1u;
    if (!ok) {
        t->failed += 1u;
        rpt_str("FAIL ");
        rpt_str(what);
        rpt_str("\n");
    }
}

#ifdef LAE_SEMIHOSTING
/* SysTick on the processor clock; under `qemu -icount shift=0` one instruction is one ns of
 * virtual time, so instructions = ticks * 1e9 / LAE_SYSCLK_HZ. */
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#ifndef LAE_SYSCLK_HZ
#define LAE_SYSCLK_HZ 168000000u
#endif
static void ticks_start(void)
{
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enable, processor clock, no interrupt */
}
static uint32_t ticks_now(void) { return SYST_CVR; }
static uint32_t ticks_elapsed(uint32_t from, uint32_t to) { return (from - to) & 0x00FFFFFFu; }
#endif

#ifdef LAE_SEMIHOSTING
static void rpt_kv(const char *k, uint32_t v)
{
    rpt_str(k);
    rpt_str(" ");
    rpt_u32(v);
    rpt_str("\n");
}

/* SysTick ticks of lae_step over the golden sequence in three modes (see tests/bench_step.c):
 * mixed (as the sequence comes), edit (every step edited: flagged inputs, buffer primed to
 * n - 1), base (editor off). Also a calibration loop of a known instruction count. */
static void time_modes(void)
{
    ticks_start();
    uint32_t a = ticks_now();
    __asm__ volatile("movw r0, #50000\n1:\n\tsubs r0, r0, #1\n\tbne 1b" ::: "r0", "cc");
    rpt_kv("calib_ticks_100000_insns", ticks_elapsed(a, ticks_now()));
    for (int mode = 0; mode < 3; ++mode) {
        lae_state_t st;
        lae_state_init(&st, mode != 2);
        uint32_t total = 0u, worst = 0u, n = 0u;
        for (int s = 0; s < LAE_GOLDEN_T; ++s) {
            if (mode == 1) {
                if (!(LAE_GOLDEN_SEQ_FLAGS[s] & LAE_FLAG_UNSAFE)) {
                    continue;
                }
                st.count = LAE_HISTORY_N - 1;
            }
            float act[LAE_ACT_DIM];
            a = ticks_now();
            (void)lae_step(&st, LAE_GOLDEN_SEQ_OBS[s], act);
            const uint32_t d = ticks_elapsed(a, ticks_now());
            total += d;
            worst = d > worst ? d : worst;
            n += 1u;
        }
        static const char *const names[3] = {"mixed", "edit", "base"};
        rpt_str("timing ");
        rpt_str(names[mode]);
        rpt_str(" steps ");
        rpt_u32(n);
        rpt_str(" ticks_total ");
        rpt_u32(total);
        rpt_str(" ticks_max ");
        rpt_u32(worst);
        rpt_str("\n");
    }
}
#endif

static void golden_single(tally_t *t)
{
    for (int g = 0; g < LAE_GOLDEN_N; ++g) {
        float z1[LAE_Z_DIM], z2[LAE_Z_DIM], act[LAE_ACT_DIM], hid[LAE_CLF_HIDDEN];
        lae_encode_trace_t tr;
        lae_policy_encode(LAE_GOLDEN_OBS[g], z1, &tr);
        check(t, "self_pre", tr.self_pre, LAE_GOLDEN_SELF_PRE[g], LAE_ENC_WIDTH);
        check(t, "neigh_pre", tr.neigh_pre, LAE_GOLDEN_NEIGH_PRE[g], LAE_ENC_WIDTH);
        check(t, "obst_pre", tr.obst_pre, LAE_GOLDEN_OBST_PRE[g], LAE_ENC_WIDTH);
        check(t, "q", &tr.q[0][0], &LAE_GOLDEN_Q[g][0][0], 2 * LAE_ENC_WIDTH);
        check(t, "k", &tr.k[0][0], &LAE_GOLDEN_K[g][0][0], 2 * LAE_ENC_WIDTH);
        check(t, "v", &tr.v[0][0], &LAE_GOLDEN_V[g][0][0], 2 * LAE_ENC_WIDTH);
        check(t, "attn_out", &tr.attn_out[0][0], &LAE_GOLDEN_ATTN_OUT[g][0][0],
              2 * LAE_ENC_WIDTH);
        check(t, "norm_out", &tr.norm_out[0][0], &LAE_GOLDEN_NORM_OUT[g][0][0],
              2 * LAE_ENC_WIDTH);
        check(t, "z1", z1, LAE_GOLDEN_Z1[g], LAE_Z_DIM);
        lae_policy_mix(z1, z2);
        check(t, "z2", z2, LAE_GOLDEN_Z2[g], LAE_Z_DIM);
        lae_policy_act(z2, act);
        check(t, "action", act, LAE_GOLDEN_ACTION[g], LAE_ACT_DIM);
        const float logit = lae_classifier_logit(LAE_GOLDEN_CLF_INPUT[g], hid);
        check(t, "clf_hidden", hid, LAE_GOLDEN_CLF_HIDDEN[g], LAE_CLF_HIDDEN);
        check(t, "clf_logit", &logit, &LAE_GOLDEN_CLF_LOGIT[g], 1);
        float h[LAE_GRU_HIDDEN] = {0}, h2[LAE_GRU_HIDDEN], out[LAE_EDIT_DIM];
        for (int i = 0; i < LAE_HISTORY_N; ++i) {
            lae_gru_step(h, LAE_GOLDEN_GRU_HISTORY[g][i], h2);
            check(t, "gru_h", h2, LAE_GOLDEN_GRU_H[g][i], LAE_GRU_HIDDEN);
            memcpy(h, h2, sizeof h);
        }
        lae_lcwm_predict(&LAE_GOLDEN_GRU_HISTORY[g][0][0], out);
        check(t, "lcwm_out", out, LAE_GOLDEN_LCWM_OUT[g], LAE_EDIT_DIM);
#if LAE_GAIN_HEAD
        float edit[LAE_EDIT_DIM], scores[LAE_GAIN_K];
        const float gain = lae_gain_edit(&LAE_GOLDEN_GRU_HISTORY[g][0][0],
                                         LAE_GOLDEN_GRU_HISTORY[g][LAE_HISTORY_N - 1],
                                         LAE_GOLDEN_LCWM_OUT[g], edit, scores);
        check(t, "gain_scores", scores, LAE_GOLDEN_GAIN_SCORES[g], LAE_GAIN_K);
        expect(t, "gain_chosen", gain == LAE_GOLDEN_GAIN_CHOSEN[g]);
        check(t, "gain_out", edit, LAE_GOLDEN_GAIN_OUT[g], LAE_EDIT_DIM);
#endif
    }
}

static void golden_sequence(tally_t *t)
{
    lae_state_t on, off;
    lae_state_init(&on, 1);
    lae_state_init(&off, 0);
    uint32_t n_flagged = 0u, n_edited = 0u;
    for (int s = 0; s < LAE_GOLDEN_T; ++s) {
        float act[LAE_ACT_DIM], act_off[LAE_ACT_DIM];
        lae_trace_t tr;
        const uint32_t f = lae_step_ex(&on, LAE_GOLDEN_SEQ_OBS[s], act, &tr);
        expect(t, "seq flags", f == LAE_GOLDEN_SEQ_FLAGS[s]);
        check(t, "seq z_site", tr.z_site, LAE_GOLDEN_SEQ_Z_SITE[s], LAE_Z_DIM);
        check(t, "seq action", act, LAE_GOLDEN_SEQ_ACTION[s], LAE_ACT_DIM);
        const uint32_t f_off = lae_step(&off, LAE_GOLDEN_SEQ_OBS[s], act_off);
        expect(t, "editor off: no flags", f_off == 0u);
        check(t, "editor off = base policy", act_off, LAE_GOLDEN_SEQ_ACTION_BASE[s], LAE_ACT_DIM);
        n_flagged += (f & LAE_FLAG_UNSAFE) ? 1u : 0u;
        n_edited += (f & LAE_FLAG_EDITED) ? 1u : 0u;
    }
    rpt_str("sequence steps ");
    rpt_u32((uint32_t)LAE_GOLDEN_T);
    rpt_str(" flagged ");
    rpt_u32(n_flagged);
    rpt_str(" edited ");
    rpt_u32(n_edited);
    rpt_str("\n");
}

/* lae_step_m with every weight group copied, and with the firmware app's placement (the
 * classifier left in flash), each with a GRU cache, against lae_step: the same bits. Then the
 * cache is made stale behind the runtime's back (a primed buffer, as the benchmarks do): its
 * keys must catch it. */
static lae_policy_weights_t copy_policy;
static lae_classifier_weights_t copy_classifier;
static lae_gru_weights_t copy_gru;

static void model_path(tally_t *t)
{
    lae_copy_policy_weights(&copy_policy);
    lae_copy_classifier_weights(&copy_classifier);
    lae_copy_gru_weights(&copy_gru);
    lae_model_t all, app;
    lae_model_init(&all, &copy_policy, &copy_classifier, &copy_gru);
    lae_model_init(&app, &copy_policy, NULL, &copy_gru);
    lae_state_t ref, a, b;
    lae_gru_cache_t ca, cb;
    lae_state_init(&ref, 1);
    lae_state_init(&a, 1);
    lae_state_init(&b, 1);
    lae_gru_cache_init(&ca);
    lae_gru_cache_init(&cb);
    int same = 1;
    for (int pass = 0; pass < 2; ++pass) {
        for (int s = 0; s < LAE_GOLDEN_T; ++s) {
            if (pass == 1 && (s % 7) == 3) { /* stale cache: the buffer changed underneath */
                ref.count = a.count = b.count = LAE_HISTORY_N - 1;
                ref.buffer[0][s % LAE_EDIT_DIM] += 0.25f;
                a.buffer[0][s % LAE_EDIT_DIM] += 0.25f;
                b.buffer[0][s % LAE_EDIT_DIM] += 0.25f;
            }
            float x[LAE_ACT_DIM], ya[LAE_ACT_DIM], yb[LAE_ACT_DIM];
            const uint32_t f = lae_step(&ref, LAE_GOLDEN_SEQ_OBS[s], x);
            const uint32_t fa = lae_step_m(&a, &all, &ca, LAE_GOLDEN_SEQ_OBS[s], ya);
            const uint32_t fb = lae_step_m(&b, &app, &cb, LAE_GOLDEN_SEQ_OBS[s], yb);
            same &= f == fa && f == fb && memcmp(x, ya, sizeof x) == 0 &&
                    memcmp(x, yb, sizeof x) == 0 && memcmp(&ref, &a, sizeof ref) == 0 &&
                    memcmp(&ref, &b, sizeof ref) == 0;
        }
    }
    expect(t, "lae_step_m (copies, cache) = lae_step, bit for bit", same);
}

static void bad_input(tally_t *t)
{
    const float specials[3] = {NAN, INFINITY, -INFINITY};
    for (int k = 0; k < 3; ++k) {
        for (int pos = 0; pos < LAE_OBS_DIM; pos += 13) {
            lae_state_t st;
            lae_state_init(&st, 1);
            st.count = LAE_HISTORY_N; /* a full buffer must be emptied */
            st.buffer[0][0] = 1.0f;
            float obs[LAE_OBS_DIM], act[LAE_ACT_DIM];
            memcpy(obs, LAE_GOLDEN_OBS[0], sizeof obs);
            obs[pos] = specials[k];
            const uint32_t f = lae_step(&st, obs, act);
            expect(t, "bad input flag", f == LAE_FLAG_BAD_INPUT);
            int all_fallback = 1;
            for (int i = 0; i < LAE_ACT_DIM; ++i) {
                all_fallback &= act[i] == LAE_FALLBACK_ACTION;
            }
            expect(t, "bad input fallback action", all_fallback);
            expect(t, "bad input empties buffer", st.count == 0 && st.buffer[0][0] == 0.0f);
        }
    }
    /* absurd but finite inputs: either a finite action or the output flag, never UB */
    lae_state_t st;
    lae_state_init(&st, 1);
    float obs[LAE_OBS_DIM], act[LAE_ACT_DIM];
    for (int i = 0; i < LAE_OBS_DIM; ++i) {
        obs[i] = (i & 1) ? 3.0e38f : -3.0e38f;
    }
    const uint32_t f = lae_step(&st, obs, act);
    int finite = 1;
    for (int i = 0; i < LAE_ACT_DIM; ++i) {
        finite &= isfinite(act[i]) ? 1 : 0;
    }
    expect(t, "huge input: finite action", finite);
    expect(t, "huge input: no bad-input flag", (f & LAE_FLAG_BAD_INPUT) == 0u);
}

int main(void)
{
    tally_t t = {0u, 0u, 0.0f};
    golden_single(&t);
    golden_sequence(&t);
    model_path(&t);
    bad_input(&t);
#ifdef LAE_SEMIHOSTING
    time_modes();
#endif
    rpt_str("bits_hash ");
    rpt_u32(bits_hash);
    rpt_str("\n");
    rpt_str("checks ");
    rpt_u32(t.checked);
    rpt_str(" failed ");
    rpt_u32(t.failed);
    rpt_str(" worst_ratio_x1000 ");
    rpt_u32(t.worst == t.worst && t.worst < 4.0e6f ? (uint32_t)(t.worst * 1000.0f) : 0xFFFFFFFFu);
    rpt_str("\n");
    rpt_str(t.failed == 0u ? "PASS\n" : "FAILED\n");
    rpt_exit(t.failed == 0u ? 0 : 1);
    return 0;
}

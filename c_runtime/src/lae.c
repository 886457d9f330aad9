/*
 * LAE runtime implementation. See include/lae.h for the contract; lae_jax/ for the reference.
 *
 * Arithmetic order. Every dot product is one float accumulator that starts at 0.0f and adds
 * w[o][i] * x[i] for i = 0, 1, ... in turn, each product rounded before it is added (no fused
 * multiply-add: builds use -ffp-contract=off), the bias added last; whatever the kernel (the C
 * loop or the Cortex-M4 one below), the sums are the same bit for bit. What changed for speed
 * is only what runs, not the arithmetic: the Cortex-M4 kernel keeps eight rows' sums in FPU
 * registers and streams the weights with VLDM; the GRU runs in blocks of eight hidden units
 * (its six gate products, then the gates, fused); the first GRU step skips W_h h, whose h is
 * zero (the skipped sum is exactly +0.0f, which is what the code uses).
 *
 * Exponentials. LAE_OWN_MATH (default: on for ARM targets, off elsewhere) replaces libm's
 * expf/tanhf by float32-only versions (Cody-Waite reduction and Cephes' minimax polynomials,
 * within about 2 ulp); newlib's take 60-90 instructions a call on the Cortex-M4. With
 * LAE_OWN_MATH the host and the target compute the same bits.
 */
#include "lae.h"

#include <math.h>
#include <string.h>

#include "lae_params.h"

#if LAE_EDIT_OFFSET + LAE_EDIT_DIM > LAE_Z_DIM
#error "edited slice exceeds the site latent"
#endif

#ifndef LAE_OWN_MATH
#if defined(__arm__)
#define LAE_OWN_MATH 1
#else
#define LAE_OWN_MATH 0
#endif
#endif

/* The Cortex-M4F kernel: ARMv7E-M with a single-precision FPU, hard-float ABI, Thumb. */
#ifndef LAE_M4_ASM
#if defined(__ARM_ARCH_7EM__) && defined(__ARM_FP) && defined(__ARM_PCS_VFP) && \
    defined(__thumb2__)
#define LAE_M4_ASM 1
#else
#define LAE_M4_ASM 0
#endif
#endif

/* ---- exponentials ------------------------------------------------------------------------ */

/* a * b + c, the product rounded first. On the Cortex-M4 GCC would fuse the pair into one
 * VMLA (also rounded twice, the same bits, but 3 cycles against 1 + 1): the empty asm keeps
 * the product in a register of its own, so that VMUL and VADD are issued. */
#if LAE_M4_ASM
#define LAE_KEEP(x) __asm__("" : "+t"(x))
#else
#define LAE_KEEP(x) ((void)0)
#endif
static inline float mul_add(float a, float b, float c)
{
    float t = a * b;
    LAE_KEEP(t);
    return t + c;
}

#if LAE_OWN_MATH
/* e^x for -87.33654 < x < 88.72284 (normal results): x = k ln2 + r, |r| <= ln2 / 2 (ln2 in two
 * parts, Cody-Waite), e^r from Cephes' expf polynomial, then k added to the exponent bits
 * (exact: the result is normal). */
static inline float exp_normal(float x)
{
    const float kf = mul_add(x, 1.44269504f, 12582912.0f) - 12582912.0f; /* round to nearest */
    const int32_t k = (int32_t)kf;
    float t = kf * 0.693359375f;
    LAE_KEEP(t);
    const float r = mul_add(kf, 2.12194440e-4f, x - t);
    const float z = r * r;
    float p = mul_add(1.9875691500e-4f, r, 1.3981999507e-3f);
    p = mul_add(p, r, 8.3334519073e-3f);
    p = mul_add(p, r, 4.1665795894e-2f);
    p = mul_add(p, r, 1.6666665459e-1f);
    p = mul_add(p, r, 5.0000001201e-1f);
    p = mul_add(p, z, r) + 1.0f;
    uint32_t bits;
    memcpy(&bits, &p, sizeof bits);
    bits += (uint32_t)k << 23;
    float out;
    memcpy(&out, &bits, sizeof out);
    return out;
}

static float pow2i(int k) /* 2^k for -126 <= k <= 127 */
{
    const uint32_t bits = (uint32_t)(k + 127) << 23;
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

/* e^x, subnormal results: two exact power-of-two scalings, the last multiply rounds once */
static float exp_subnormal(float x)
{
    const float kf = (x * 1.44269504f + 12582912.0f) - 12582912.0f;
    const int k = (int)kf;
    float r = x - kf * 0.693359375f;
    r = r + kf * 2.12194440e-4f;
    const float z = r * r;
    const float p = (((((1.9875691500e-4f * r + 1.3981999507e-3f) * r + 8.3334519073e-3f) * r +
                       4.1665795894e-2f) * r + 1.6666665459e-1f) * r + 5.0000001201e-1f) * z +
                    r + 1.0f;
    const int k1 = k / 2;
    return p * pow2i(k1) * pow2i(k - k1);
}

static inline float lae_expf(float x)
{
    if (!(x < 88.72284f)) { /* overflows; +inf; NaN stays NaN */
        return x > 0.0f ? INFINITY : x;
    }
    if (x > -87.33654f) {
        return exp_normal(x);
    }
    return x < -103.97208f ? 0.0f : exp_subnormal(x);
}

/* lae_expf for x >= 0 or NaN: the same bits, with only the overflow test (tanh's e^2|x|, whose
 * argument is never below 1.25; the tests it skips cost the policy's 60 tanh a taken branch
 * each on the Cortex-M4) */
static inline float lae_expf_nonneg(float x)
{
    if (__builtin_expect(!(x < 88.72284f), 0)) {
        return x > 0.0f ? INFINITY : x;
    }
    return exp_normal(x);
}

/* tanh: Cephes' odd polynomial below 0.625, else 1 - 2 / (e^2|x| + 1) with the sign of x
 * (e^2|x| = inf gives exactly 1). */
static inline float lae_tanhf(float x)
{
    const float a = fabsf(x);
    if (a < 0.625f) {
        const float z = x * x;
        float p = mul_add(-5.70498872745e-3f, z, 2.06390887954e-2f);
        p = mul_add(p, z, -5.37397155531e-2f);
        p = mul_add(p, z, 1.33314422036e-1f);
        p = mul_add(p, z, -3.33332819422e-1f);
        return mul_add(p * z, x, x);
    }
    const float t = 1.0f - 2.0f / (lae_expf_nonneg(a + a) + 1.0f);
    return x < 0.0f ? -t : t;
}
#define LAE_EXPF lae_expf
#define LAE_TANHF lae_tanhf

/* The GRU's gates. One exponential each, no data-dependent path except a test that is never
 * taken for gate arguments within +-44 (the slow path clamps there: sigmoid is 1 or 8e-20 and
 * tanh +-1 to float32 beyond; NaN goes to -44, but the gates' arguments are finite: the site
 * latent is bounded). r and z share one division: with a = 1 + e^-x_r and b = 1 + e^-x_z,
 * 1 / (a b) times b and a (within 2 ulp of 1 / a and 1 / b; a b stays below 2^127).
 * tanh(c) = 2 / (1 + e^-2c) - 1. */
static float clamp44(float x)
{
    x = x >= -44.0f ? x : -44.0f;
    return x <= 44.0f ? x : 44.0f;
}
static inline float gate_arg(float x)
{
    if (__builtin_expect(!(fabsf(x) <= 44.0f), 0)) {
        x = clamp44(x);
    }
    return x;
}
static inline void gate_rz(float xr, float xz, float *r, float *z)
{
    const float a = 1.0f + exp_normal(-gate_arg(xr));
    const float b = 1.0f + exp_normal(-gate_arg(xz));
    const float inv = 1.0f / (a * b);
    *r = b * inv;
    *z = a * inv;
}
static inline float gate_tanh(float x)
{
    return 2.0f / (1.0f + exp_normal(-2.0f * gate_arg(x))) - 1.0f;
}
#else
#define LAE_EXPF expf
#define LAE_TANHF tanhf
static void gate_rz(float xr, float xz, float *r, float *z)
{
    *r = 1.0f / (1.0f + expf(-xr));
    *z = 1.0f / (1.0f + expf(-xz));
}
static float gate_tanh(float x) { return tanhf(x); }
#endif

/* ---- dot products -------------------------------------------------------------------------- */

#if LAE_M4_ASM
/* lae_m4_dotR(w, n, x, out, b, blocks, wstride, bstride), R = 8, 5, 4, 2, 1: `blocks` blocks of
 * R rows of a row-major [.][n] matrix, block k's first row at w + k wstride bytes (its bias at
 * b + k bstride bytes; b may be NULL), out[R k + r] = sum_i w_kr[i] x[i] (+ b_kr). One call
 * covers a whole matrix (wstride = 4 R n) or the same rows of several gates (wstride = the
 * gates' distance).
 * Each sum starts at +0.0 and adds the products in index order, each product rounded first
 * (VMUL then VADD; never VMLA, 3 cycles, or VFMA, one rounding), and the bias is added last:
 * the C loop's bits. x comes in chunks of 8 (s16-s23, one VLDM), each row's weights too (s0-s7,
 * the rows' pointers in r4-r11), the products go to s8-s15 and the R sums stay in s24-s31; then
 * a chunk of 4 and single steps. Cycles per multiply-add (Cortex-M4 TRM): 1 (VLDM, per weight)
 * + 1 (VMUL) + 1 (VADD) + the x chunk's VLDM shared by the R rows. */
#define LAE_S8_MUL                                                                            \
    "vmul.f32 s8, s0, s16\n\t"                                                                \
    "vmul.f32 s9, s1, s17\n\t"                                                                \
    "vmul.f32 s10, s2, s18\n\t"                                                               \
    "vmul.f32 s11, s3, s19\n\t"                                                               \
    "vmul.f32 s12, s4, s20\n\t"                                                               \
    "vmul.f32 s13, s5, s21\n\t"                                                               \
    "vmul.f32 s14, s6, s22\n\t"                                                               \
    "vmul.f32 s15, s7, s23\n\t"
#define LAE_ROW8(P, A)                                                                        \
    "vldmia " P "!, {s0-s7}\n\t" LAE_S8_MUL                                                   \
    "vadd.f32 " A ", " A ", s8\n\t"                                                           \
    "vadd.f32 " A ", " A ", s9\n\t"                                                           \
    "vadd.f32 " A ", " A ", s10\n\t"                                                          \
    "vadd.f32 " A ", " A ", s11\n\t"                                                          \
    "vadd.f32 " A ", " A ", s12\n\t"                                                          \
    "vadd.f32 " A ", " A ", s13\n\t"                                                          \
    "vadd.f32 " A ", " A ", s14\n\t"                                                          \
    "vadd.f32 " A ", " A ", s15\n\t"
#define LAE_ROW4(P, A)                                                                        \
    "vldmia " P "!, {s0-s3}\n\t"                                                              \
    "vmul.f32 s8, s0, s16\n\t"                                                                \
    "vmul.f32 s9, s1, s17\n\t"                                                                \
    "vmul.f32 s10, s2, s18\n\t"                                                               \
    "vmul.f32 s11, s3, s19\n\t"                                                               \
    "vadd.f32 " A ", " A ", s8\n\t"                                                           \
    "vadd.f32 " A ", " A ", s9\n\t"                                                           \
    "vadd.f32 " A ", " A ", s10\n\t"                                                          \
    "vadd.f32 " A ", " A ", s11\n\t"
#define LAE_ROW1(P, A)                                                                        \
    "vldmia " P "!, {s0}\n\t"                                                                 \
    "vmul.f32 s8, s0, s16\n\t"                                                                \
    "vadd.f32 " A ", " A ", s8\n\t"
#define LAE_ZROW(P, A) "vmov " A ", r1\n\t"
#define LAE_BROW(S, A) "vadd.f32 " A ", " A ", " S "\n\t"
/* the rows of a block: pointer register, sum register, bias register */
#define LAE_ROWS1(ROW) ROW("r4", "s24")
#define LAE_ROWS2(ROW) LAE_ROWS1(ROW) ROW("r5", "s25")
#define LAE_ROWS4(ROW) LAE_ROWS2(ROW) ROW("r6", "s26") ROW("r7", "s27")
#define LAE_ROWS5(ROW) LAE_ROWS4(ROW) ROW("r8", "s28")
#define LAE_ROWS8(ROW) LAE_ROWS5(ROW) ROW("r9", "s29") ROW("r10", "s30") ROW("r11", "s31")
#define LAE_BIAS1 LAE_BROW("s0", "s24")
#define LAE_BIAS2 LAE_BIAS1 LAE_BROW("s1", "s25")
#define LAE_BIAS4 LAE_BIAS2 LAE_BROW("s2", "s26") LAE_BROW("s3", "s27")
#define LAE_BIAS5 LAE_BIAS4 LAE_BROW("s4", "s28")
#define LAE_BIAS8 LAE_BIAS5 LAE_BROW("s5", "s29") LAE_BROW("s6", "s30") LAE_BROW("s7", "s31")
#define LAE_PTRS1 "mov r4, r0\n\t"
#define LAE_PTRS2 LAE_PTRS1 "add r5, r4, r12\n\t"
#define LAE_PTRS4 LAE_PTRS2 "add r6, r5, r12\n\tadd r7, r6, r12\n\t"
#define LAE_PTRS5 LAE_PTRS4 "add r8, r7, r12\n\t"
#define LAE_PTRS8 LAE_PTRS5 "add r9, r8, r12\n\tadd r10, r9, r12\n\tadd r11, r10, r12\n\t"
#define LAE_UNUSED __attribute__((unused)) /* the asm reads them from r0-r3 and the stack */
/* Stack after the prologue: [sp] the block's first row, [sp+4] blocks left, 36 + 64 bytes
 * saved registers, then the arguments b (+108), blocks (+112), wstride (+116), bstride (+120). */
/* the bias of a block: added last, then b advances by bstride (the `_b` kernels only) */
#define LAE_BIAS_ADD(R, BLIST)                                                                \
    "ldr r0, [sp, #108]\n\t"                                                                  \
    "vldmia r0, " BLIST "\n\t" LAE_BIAS##R "ldr r1, [sp, #120]\n\t"                           \
    "add r0, r0, r1\n\t"                                                                      \
    "str r0, [sp, #108]\n\t"
/* The kernel around an inner part INNER (the sums of one block over x): prologue, the block
 * loop (pointers, zeroed sums, INNER, the bias, the store, the next block), epilogue. */
#define LAE_DOT_KERNEL_AROUND(NAME, R, INNER, BIAS, SLIST)                                    \
    void NAME(const float *w, int n, const float *x, float *out, const float *b, int blocks, \
              int wstride, int bstride);                                                      \
    __attribute__((naked, noinline)) void NAME(                                               \
        const float *w LAE_UNUSED, int n LAE_UNUSED, const float *x LAE_UNUSED,              \
        float *out LAE_UNUSED, const float *b LAE_UNUSED, int blocks LAE_UNUSED,             \
        int wstride LAE_UNUSED, int bstride LAE_UNUSED)                                       \
    {                                                                                         \
        __asm__ volatile(                                                                     \
            "push {r4-r11, lr}\n\t"                                                           \
            "vpush {s16-s31}\n\t"                                                             \
            "sub sp, sp, #8\n\t"                                                              \
            "str r0, [sp]\n\t"                                                                \
            "ldr r0, [sp, #112]\n\t"                                                          \
            "str r0, [sp, #4]\n\t"                                                            \
            "lsls r12, r1, #2\n\t" /* row stride in bytes */                                  \
            "mov lr, r2\n"         /* x */                                                    \
            "0:\n\t"                                                                          \
            "ldr r0, [sp]\n\t" LAE_PTRS##R "movs r1, #0\n\t" /* the sums start at +0.0 */     \
            LAE_ROWS##R(LAE_ZROW) "mov r2, lr\n\t" INNER BIAS                                 \
            "vstmia r3!, " SLIST "\n\t"                                                       \
            "ldr r0, [sp]\n\t"                                                                \
            "ldr r1, [sp, #116]\n\t"                                                          \
            "add r0, r0, r1\n\t"                                                              \
            "str r0, [sp]\n\t"                                                                \
            "ldr r0, [sp, #4]\n\t"                                                            \
            "subs r0, r0, #1\n\t"                                                             \
            "str r0, [sp, #4]\n\t"                                                            \
            "bne 0b\n\t"                                                                      \
            "add sp, sp, #8\n\t"                                                              \
            "vpop {s16-s31}\n\t"                                                              \
            "pop {r4-r11, pc}\n\t");                                                          \
    }
/* any width n: chunks of 8 in a loop, then a chunk of 4 and single steps */
#define LAE_DOT_INNER(R)                                                                      \
    "ubfx r0, r12, #2, #3\n\t" /* n & 7 */                                                    \
    "lsrs r1, r12, #5\n\t"     /* n >> 3 */                                                   \
    "beq 2f\n"                                                                                \
    "1:\n\t"                                                                                  \
    "vldmia r2!, {s16-s23}\n\t" LAE_ROWS##R(LAE_ROW8)                                         \
    "subs r1, r1, #1\n\t"                                                                     \
    "bne 1b\n"                                                                                \
    "2:\n\t"                                                                                  \
    "cmp r0, #0\n\t" /* n % 8 == 0: one branch past both tails */                             \
    "beq 5f\n\t"                                                                              \
    "cmp r0, #4\n\t"                                                                          \
    "blt 4f\n\t"                                                                              \
    "vldmia r2!, {s16-s19}\n\t" LAE_ROWS##R(LAE_ROW4)                                         \
    "subs r0, r0, #4\n\t"                                                                     \
    "beq 5f\n"                                                                                \
    "4:\n\t"                                                                                  \
    "vldmia r2!, {s16}\n\t" LAE_ROWS##R(LAE_ROW1)                                             \
    "subs r0, r0, #1\n\t"                                                                     \
    "bne 4b\n"                                                                                \
    "5:\n\t"
#define LAE_DOT_KERNEL(NAME, R, BIAS, SLIST)                                                  \
    LAE_DOT_KERNEL_AROUND(NAME, R, LAE_DOT_INNER(R), BIAS, SLIST)
/* One input width N known when it is built (the policy's layers, whose widths are 9 to 30,
 * and the editor's): the chunk loop only where N >= 16, then the tail as straight code, so a
 * block costs one taken branch (the block loop's) plus one per extra chunk, where the inner
 * part above takes three to five for these widths. The same instructions on each weight, in
 * the same order: the same bits. */
#define LAE_STR_(x) #x
#define LAE_STR(x) LAE_STR_(x)
#define LAE_DOT_INNER_FIXED(R, N)                                                             \
    ".if (" LAE_STR(N) ") >= 16\n\t"                                                          \
    "movs r1, #((" LAE_STR(N) ") >> 3)\n"                                                     \
    "1:\n\t"                                                                                  \
    "vldmia r2!, {s16-s23}\n\t" LAE_ROWS##R(LAE_ROW8)                                         \
    "subs r1, r1, #1\n\t"                                                                     \
    "bne 1b\n\t"                                                                              \
    ".elseif (" LAE_STR(N) ") >= 8\n\t"                                                       \
    "vldmia r2!, {s16-s23}\n\t" LAE_ROWS##R(LAE_ROW8)                                         \
    ".endif\n\t"                                                                              \
    ".if ((" LAE_STR(N) ") & 7) >= 4\n\t"                                                     \
    "vldmia r2!, {s16-s19}\n\t" LAE_ROWS##R(LAE_ROW4)                                         \
    ".endif\n\t"                                                                              \
    ".rept ((" LAE_STR(N) ") & 3)\n\t"                                                        \
    "vldmia r2!, {s16}\n\t" LAE_ROWS##R(LAE_ROW1)                                             \
    ".endr\n\t"
#define LAE_DOT_KERNEL_FIXED(NAME, R, N, BIAS, SLIST)                                         \
    LAE_DOT_KERNEL_AROUND(NAME, R, LAE_DOT_INNER_FIXED(R, N), BIAS, SLIST)
/* _b: with a bias (b not NULL); _n: without (b ignored) */
#define LAE_DOT_KERNELS(R, BLIST, SLIST)                                                      \
    LAE_DOT_KERNEL(lae_m4_dot##R##_b, R, LAE_BIAS_ADD(R, BLIST), SLIST)                       \
    LAE_DOT_KERNEL(lae_m4_dot##R##_n, R, "", SLIST)
LAE_DOT_KERNELS(8, "{s0-s7}", "{s24-s31}")
LAE_DOT_KERNELS(5, "{s0-s4}", "{s24-s28}")
LAE_DOT_KERNELS(4, "{s0-s3}", "{s24-s27}")
LAE_DOT_KERNELS(2, "{s0-s1}", "{s24-s25}")
LAE_DOT_KERNELS(1, "{s0}", "{s24}")
/* the policy's layers, each at its own input width (5 rows: its widths are multiples of 5) */
#define LAE_POLICY_FIXED (LAE_ENC_WIDTH % 5 == 0 && LAE_Z_DIM % 5 == 0 && LAE_ACT_DIM == 4)
#if LAE_POLICY_FIXED
LAE_DOT_KERNEL_FIXED(lae_m4_dot5_b_self, 5, LAE_SELF_DIM, LAE_BIAS_ADD(5, "{s0-s4}"), "{s24-s28}")
LAE_DOT_KERNEL_FIXED(lae_m4_dot5_b_neigh, 5, LAE_NEIGH_DIM, LAE_BIAS_ADD(5, "{s0-s4}"), "{s24-s28}")
LAE_DOT_KERNEL_FIXED(lae_m4_dot5_b_obst, 5, LAE_OBST_DIM, LAE_BIAS_ADD(5, "{s0-s4}"), "{s24-s28}")
LAE_DOT_KERNEL_FIXED(lae_m4_dot5_n_enc, 5, LAE_ENC_WIDTH, "", "{s24-s28}")
LAE_DOT_KERNEL_FIXED(lae_m4_dot5_b_mix, 5, LAE_Z_DIM, LAE_BIAS_ADD(5, "{s0-s4}"), "{s24-s28}")
LAE_DOT_KERNEL_FIXED(lae_m4_dot4_b_act, 4, LAE_Z_DIM, LAE_BIAS_ADD(4, "{s0-s3}"), "{s24-s27}")
#endif
/* the editor's: the GRU's input and recurrent products, the classifier's and the gain head's
 * hidden layers */
LAE_DOT_KERNEL_FIXED(lae_m4_dot8_b_in, 8, LAE_EDIT_DIM, LAE_BIAS_ADD(8, "{s0-s7}"), "{s24-s31}")
LAE_DOT_KERNEL_FIXED(lae_m4_dot8_n_h, 8, LAE_GRU_HIDDEN, "", "{s24-s31}")
#define LAE_CLF_FIXED (LAE_CLF_HIDDEN % 8 == 0)
#if LAE_CLF_FIXED
LAE_DOT_KERNEL_FIXED(lae_m4_dot8_b_clf, 8, LAE_Z_DIM, LAE_BIAS_ADD(8, "{s0-s7}"), "{s24-s31}")
#endif
#define LAE_GAIN_FIXED (LAE_GAIN_HEAD && LAE_GAIN_HIDDEN % 8 == 0)
#if LAE_GAIN_FIXED
LAE_DOT_KERNEL_FIXED(lae_m4_dot8_b_gain, 8, LAE_GAIN_FEATURES, LAE_BIAS_ADD(8, "{s0-s7}"),
                     "{s24-s31}")
#endif
/* one block-kernel call: the _b or the _n variant */
#define LAE_DOT(R, w, n, x, out, b, blocks, ws, bs)                                           \
    ((b) ? lae_m4_dot##R##_b((w), (n), (x), (out), (b), (blocks), (ws), (bs))                 \
         : lae_m4_dot##R##_n((w), (n), (x), (out), NULL, (blocks), (ws), (bs)))
#endif

/* y = W x + b, W stored [n_out][n_in]; the bias is added after the dot product, as XLA. */
static void dense(const float *w, const float *b, const float *x, float *y, int n_in,
                  int n_out)
{
#if LAE_M4_ASM
    const int row = 4 * n_in; /* bytes */
    if (n_out % 8 == 0) {
        LAE_DOT(8, w, n_in, x, y, b, n_out / 8, 8 * row, 32);
        return;
    }
    if (n_out % 5 == 0) { /* the policy's widths: 10, 30 */
        LAE_DOT(5, w, n_in, x, y, b, n_out / 5, 5 * row, 20);
        return;
    }
    int o = n_out & ~7;
    if (o) {
        LAE_DOT(8, w, n_in, x, y, b, o / 8, 8 * row, 32);
    }
    if (n_out - o >= 4) {
        LAE_DOT(4, w + (size_t)o * (size_t)n_in, n_in, x, y + o, b ? b + o : NULL, 1, 0, 0);
        o += 4;
    }
    if (n_out - o >= 2) {
        LAE_DOT(2, w + (size_t)o * (size_t)n_in, n_in, x, y + o, b ? b + o : NULL, 1, 0, 0);
        o += 2;
    }
    if (n_out - o >= 1) {
        LAE_DOT(1, w + (size_t)o * (size_t)n_in, n_in, x, y + o, b ? b + o : NULL, 1, 0, 0);
    }
#else
    for (int o = 0; o < n_out; ++o) {
        const float *row = w + (size_t)o * (size_t)n_in;
        float acc = 0.0f;
        for (int i = 0; i < n_in; ++i) {
            acc += row[i] * x[i];
        }
        y[o] = b ? acc + b[o] : acc;
    }
#endif
}

/* y = W x (+ b) by one of the policy's fixed-width kernels K (R rows a block), or dense() */
#if LAE_M4_ASM && LAE_POLICY_FIXED
#define DENSE_FIXED(K, R, w, b, x, y, n_in, n_out)                                            \
    K((w), (n_in), (x), (y), (b), (n_out) / (R), (R) * 4 * (n_in), 4 * (R))
#else
#define DENSE_FIXED(K, R, w, b, x, y, n_in, n_out) dense((w), (b), (x), (y), (n_in), (n_out))
#endif

/* ---- the weights: the generated flash arrays or the caller's copies -------------------- */

typedef lae_policy_ptrs_t policy_w_t;
typedef lae_editor_ptrs_t editor_w_t;

static const policy_w_t FLASH_P = {
    &LAE_W_SELF[0][0], LAE_B_SELF,      &LAE_W_NEIGH[0][0], LAE_B_NEIGH,     &LAE_W_OBST[0][0],
    LAE_B_OBST,        &LAE_W_Q[0][0],  &LAE_W_K[0][0],     &LAE_W_V[0][0],  &LAE_W_O[0][0],
    LAE_LN_SCALE,      LAE_LN_BIAS,     &LAE_W_MIX[0][0],   LAE_B_MIX,       &LAE_W_ACT[0][0],
    LAE_B_ACT,         0,
};

static const editor_w_t FLASH_W = {
    &LAE_CLF_W1[0][0],   LAE_CLF_B1,         LAE_CLF_W2,          LAE_CLF_B2,
    &LAE_GRU_W_IR[0][0], &LAE_GRU_W_IZ[0][0], &LAE_GRU_W_IN[0][0], &LAE_GRU_W_HR[0][0],
    &LAE_GRU_W_HZ[0][0], &LAE_GRU_W_HN[0][0], LAE_GRU_B_IR,        LAE_GRU_B_IZ,
    LAE_GRU_B_IN,        LAE_GRU_B_HN,        &LAE_GRU_W_HEAD[0][0], LAE_GRU_B_HEAD,
    0,                   0,                   0, /* separate arrays: one gate at a time */
};

static policy_w_t policy_of(const lae_policy_weights_t *c)
{
    if (!c) {
        return FLASH_P;
    }
    const policy_w_t p = {
        &c->w_self[0][0], c->b_self,      &c->w_neigh[0][0], c->b_neigh,      &c->w_obst[0][0],
        c->b_obst,        &c->w_qkv[0][0][0], &c->w_qkv[1][0][0], &c->w_qkv[2][0][0],
        &c->w_o[0][0],    c->ln_scale,    c->ln_bias,        &c->w_mix[0][0], c->b_mix,
        &c->w_act[0][0],  c->b_act,       1,
    };
    return p;
}

static editor_w_t editor_of(const lae_classifier_weights_t *c, const lae_gru_weights_t *g)
{
    editor_w_t w = FLASH_W;
    if (c) {
        w.clf_w1 = &c->w1[0][0];
        w.clf_b1 = c->b1;
        w.clf_w2 = c->w2;
        w.clf_b2 = c->b2;
    }
    if (g) {
        w.w_ir = &g->w_i[0][0][0];
        w.w_iz = &g->w_i[1][0][0];
        w.w_in = &g->w_i[2][0][0];
        w.w_hr = &g->w_h[0][0][0];
        w.w_hz = &g->w_h[1][0][0];
        w.w_hn = &g->w_h[2][0][0];
        w.b_ir = g->b_i[0];
        w.b_iz = g->b_i[1];
        w.b_in = g->b_i[2];
        w.b_hn = g->b_hn;
        w.w_head = &g->w_head[0][0];
        w.b_head = g->b_head;
        w.gate_stride_i = (int)sizeof g->w_i[0];
        w.gate_stride_h = (int)sizeof g->w_h[0];
        w.bias_stride_i = (int)sizeof g->b_i[0];
    }
    return w;
}

/* the copies' members must have the generated arrays' sizes (a negative size fails the build) */
#define LAE_SAME_SIZE(T, m, a) (sizeof(((T *)0)->m) == sizeof(a))
typedef char lae_check_sizes_[LAE_SAME_SIZE(lae_policy_weights_t, w_self, LAE_W_SELF) &&
                                      LAE_SAME_SIZE(lae_policy_weights_t, w_qkv[0], LAE_W_Q) &&
                                      LAE_SAME_SIZE(lae_policy_weights_t, w_mix, LAE_W_MIX) &&
                                      LAE_SAME_SIZE(lae_policy_weights_t, w_act, LAE_W_ACT) &&
                                      LAE_SAME_SIZE(lae_classifier_weights_t, w1, LAE_CLF_W1) &&
                                      LAE_SAME_SIZE(lae_gru_weights_t, w_i[0], LAE_GRU_W_IR) &&
                                      LAE_SAME_SIZE(lae_gru_weights_t, w_h[0], LAE_GRU_W_HR) &&
                                      LAE_SAME_SIZE(lae_gru_weights_t, w_head, LAE_GRU_W_HEAD)
                                  ? 1
                                  : -1];

#define LAE_COPY(dst, src) memcpy((dst), (src), sizeof(src))
void lae_copy_policy_weights(lae_policy_weights_t *d)
{
    LAE_COPY(d->w_self, LAE_W_SELF);
    LAE_COPY(d->b_self, LAE_B_SELF);
    LAE_COPY(d->w_neigh, LAE_W_NEIGH);
    LAE_COPY(d->b_neigh, LAE_B_NEIGH);
    LAE_COPY(d->w_obst, LAE_W_OBST);
    LAE_COPY(d->b_obst, LAE_B_OBST);
    LAE_COPY(d->w_qkv[0], LAE_W_Q);
    LAE_COPY(d->w_qkv[1], LAE_W_K);
    LAE_COPY(d->w_qkv[2], LAE_W_V);
    LAE_COPY(d->w_o, LAE_W_O);
    LAE_COPY(d->ln_scale, LAE_LN_SCALE);
    LAE_COPY(d->ln_bias, LAE_LN_BIAS);
    LAE_COPY(d->w_mix, LAE_W_MIX);
    LAE_COPY(d->b_mix, LAE_B_MIX);
    LAE_COPY(d->w_act, LAE_W_ACT);
    LAE_COPY(d->b_act, LAE_B_ACT);
}

void lae_copy_classifier_weights(lae_classifier_weights_t *d)
{
    LAE_COPY(d->w1, LAE_CLF_W1);
    LAE_COPY(d->b1, LAE_CLF_B1);
    LAE_COPY(d->w2, LAE_CLF_W2);
    LAE_COPY(d->b2, LAE_CLF_B2);
}

void lae_copy_gru_weights(lae_gru_weights_t *d)
{
    LAE_COPY(d->w_i[0], LAE_GRU_W_IR);
    LAE_COPY(d->w_i[1], LAE_GRU_W_IZ);
    LAE_COPY(d->w_i[2], LAE_GRU_W_IN);
    LAE_COPY(d->w_h[0], LAE_GRU_W_HR);
    LAE_COPY(d->w_h[1], LAE_GRU_W_HZ);
    LAE_COPY(d->w_h[2], LAE_GRU_W_HN);
    LAE_COPY(d->b_i[0], LAE_GRU_B_IR);
    LAE_COPY(d->b_i[1], LAE_GRU_B_IZ);
    LAE_COPY(d->b_i[2], LAE_GRU_B_IN);
    LAE_COPY(d->b_hn, LAE_GRU_B_HN);
    LAE_COPY(d->w_head, LAE_GRU_W_HEAD);
    LAE_COPY(d->b_head, LAE_GRU_B_HEAD);
}

/* ---- the base policy --------------------------------------------------------------------- */

/* Flax LayerNorm over the last axis: fast variance E[x^2] - E[x]^2, clipped at 0. */
static void layer_norm(const policy_w_t *p, const float *x, float *y, int n)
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
        y[i] = (x[i] - mean) * (inv * p->ln_scale[i]) + p->ln_bias[i];
    }
}

static void policy_encode(const policy_w_t *p, const float obs[LAE_OBS_DIM],
                          float z1[LAE_Z_DIM], lae_encode_trace_t *trace)
{
    enum { W = LAE_ENC_WIDTH, T = LAE_N_TOKENS };
    float pre[3][W], tok[T][W], qkv[T][3][W], ctx[W], att[T][W];
    DENSE_FIXED(lae_m4_dot5_b_self, 5, p->w_self, p->b_self, obs, pre[0], LAE_SELF_DIM, W);
    DENSE_FIXED(lae_m4_dot5_b_neigh, 5, p->w_neigh, p->b_neigh, obs + LAE_SELF_DIM, pre[1],
                LAE_NEIGH_DIM, W);
    DENSE_FIXED(lae_m4_dot5_b_obst, 5, p->w_obst, p->b_obst, obs + LAE_SELF_DIM + LAE_NEIGH_DIM,
                pre[2], LAE_OBST_DIM, W);
    for (int i = 0; i < W; ++i) {
        z1[i] = LAE_TANHF(pre[0][i]);
        tok[0][i] = LAE_TANHF(pre[1][i]);
        tok[1][i] = LAE_TANHF(pre[2][i]);
    }
    for (int t = 0; t < T; ++t) {
        if (p->qkv) {
            DENSE_FIXED(lae_m4_dot5_n_enc, 5, p->w_q, NULL, tok[t], qkv[t][0], W, 3 * W);
        } else {
            DENSE_FIXED(lae_m4_dot5_n_enc, 5, p->w_q, NULL, tok[t], qkv[t][0], W, W);
            DENSE_FIXED(lae_m4_dot5_n_enc, 5, p->w_k, NULL, tok[t], qkv[t][1], W, W);
            DENSE_FIXED(lae_m4_dot5_n_enc, 5, p->w_v, NULL, tok[t], qkv[t][2], W, W);
        }
    }
    /* single-head attention of the two tokens over each other, softmax over keys */
    for (int t = 0; t < T; ++t) {
        float s[T], mx = -INFINITY, sum = 0.0f;
        for (int u = 0; u < T; ++u) {
            float dot = 0.0f;
            for (int i = 0; i < W; ++i) {
                dot += qkv[t][0][i] * qkv[u][1][i];
            }
            s[u] = dot / LAE_ATTN_DIVISOR;
            mx = s[u] > mx ? s[u] : mx;
        }
        for (int u = 0; u < T; ++u) {
            s[u] = LAE_EXPF(s[u] - mx);
            sum += s[u];
        }
        for (int i = 0; i < W; ++i) {
            float c = 0.0f;
            for (int u = 0; u < T; ++u) {
                c += (s[u] / sum) * qkv[u][2][i];
            }
            ctx[i] = c;
        }
        DENSE_FIXED(lae_m4_dot5_n_enc, 5, p->w_o, NULL, ctx, att[t], W, W);
        float res[W];
        for (int i = 0; i < W; ++i) {
            res[i] = tok[t][i] + att[t][i];
        }
        layer_norm(p, res, z1 + W * (t + 1), W);
    }
    if (trace) {
        memcpy(trace->self_pre, pre[0], sizeof pre[0]);
        memcpy(trace->neigh_pre, pre[1], sizeof pre[1]);
        memcpy(trace->obst_pre, pre[2], sizeof pre[2]);
        for (int t = 0; t < T; ++t) {
            memcpy(trace->q[t], qkv[t][0], sizeof trace->q[t]);
            memcpy(trace->k[t], qkv[t][1], sizeof trace->k[t]);
            memcpy(trace->v[t], qkv[t][2], sizeof trace->v[t]);
        }
        memcpy(trace->attn_out, att, sizeof att);
        memcpy(trace->norm_out, z1 + W, sizeof trace->norm_out);
    }
}

static void policy_mix(const policy_w_t *p, const float z1[LAE_Z_DIM], float z2[LAE_Z_DIM])
{
    DENSE_FIXED(lae_m4_dot5_b_mix, 5, p->w_mix, p->b_mix, z1, z2, LAE_Z_DIM, LAE_Z_DIM);
    for (int i = 0; i < LAE_Z_DIM; ++i) {
        z2[i] = LAE_TANHF(z2[i]);
    }
}

static void policy_act(const policy_w_t *p, const float z2[LAE_Z_DIM], float action[LAE_ACT_DIM])
{
    DENSE_FIXED(lae_m4_dot4_b_act, 4, p->w_act, p->b_act, z2, action, LAE_Z_DIM, LAE_ACT_DIM);
}

void lae_policy_encode(const float obs[LAE_OBS_DIM], float z1[LAE_Z_DIM],
                       lae_encode_trace_t *trace)
{
    policy_encode(&FLASH_P, obs, z1, trace);
}

void lae_policy_mix(const float z1[LAE_Z_DIM], float z2[LAE_Z_DIM]) { policy_mix(&FLASH_P, z1, z2); }

void lae_policy_act(const float z2[LAE_Z_DIM], float action[LAE_ACT_DIM])
{
    policy_act(&FLASH_P, z2, action);
}

void lae_policy_forward(const float obs[LAE_OBS_DIM], float z1[LAE_Z_DIM], float z2[LAE_Z_DIM],
                        float action[LAE_ACT_DIM])
{
    lae_policy_encode(obs, z1, NULL);
    lae_policy_mix(z1, z2);
    lae_policy_act(z2, action);
}

/* ---- the classifier and the GRU ---------------------------------------------------------- */

enum { BLK = 8 }; /* hidden units per block: the Cortex-M4 kernel's rows */

/* logit = W2 . relu(W1 z + b1) + b2 (the sum over j in order); hidden (pre-ReLU) if not NULL */
static float classifier_logit(const editor_w_t *w, const float z[LAE_Z_DIM],
                              float hidden[LAE_CLF_HIDDEN])
{
    float h[LAE_CLF_HIDDEN];
#if LAE_M4_ASM && LAE_CLF_FIXED
    lae_m4_dot8_b_clf(w->clf_w1, LAE_Z_DIM, z, h, w->clf_b1, LAE_CLF_HIDDEN / 8,
                      8 * 4 * LAE_Z_DIM, 32);
#else
    dense(w->clf_w1, w->clf_b1, z, h, LAE_Z_DIM, LAE_CLF_HIDDEN);
#endif
    float acc = 0.0f;
#if defined(__GNUC__)
#pragma GCC unroll 8
#endif
    for (int j = 0; j < LAE_CLF_HIDDEN; ++j) {
        acc = mul_add(h[j] > 0.0f ? h[j] : 0.0f, w->clf_w2[j], acc);
    }
    if (hidden) {
        memcpy(hidden, h, sizeof h);
    }
    return acc + w->clf_b2[0];
}

float lae_classifier_logit(const float z[LAE_Z_DIM], float hidden[LAE_CLF_HIDDEN])
{
    return classifier_logit(&FLASH_W, z, hidden);
}

int lae_is_unsafe(float logit) { return logit > LAE_LOGIT_THRESHOLD; }

/* The GRU (Flax GRUCell) in blocks of eight hidden units: for each block its gate products,
 * then its gates. The input products W_i x + b_i of a block are laid out [gate][unit] (3 x 8
 * floats; the last block may be shorter): projections of whole entries (3 H floats, block after
 * block) are what the cache holds. */
enum { H_ = LAE_GRU_HIDDEN, D_ = LAE_EDIT_DIM };

/* block j0's three gates' rows of W (gate g's matrix at gates[g]) times v, into out[3][n] */
static inline void gate_block(const float *const gates[3], const float *const bias[3], int gate_stride,
                       int bias_stride, int j0, int n, int n_in, const float *v, float *out)
{
#if LAE_M4_ASM
    if (n == BLK && gate_stride) { /* the three gates' blocks in one kernel call */
        const float *w0 = gates[0] + (size_t)j0 * (size_t)n_in;
        if (n_in == D_ && bias[0]) { /* W_i x + b_i */
            lae_m4_dot8_b_in(w0, n_in, v, out, bias[0] + j0, 3, gate_stride, bias_stride);
        } else if (n_in == H_ && !bias[0]) { /* W_h h */
            lae_m4_dot8_n_h(w0, n_in, v, out, NULL, 3, gate_stride, 0);
        } else {
            LAE_DOT(8, w0, n_in, v, out, bias[0] ? bias[0] + j0 : NULL, 3, gate_stride,
                    bias_stride);
        }
        return;
    }
#else
    (void)gate_stride;
    (void)bias_stride;
#endif
    for (int g = 0; g < 3; ++g) {
        dense(gates[g] + (size_t)j0 * (size_t)n_in, bias[g] ? bias[g] + j0 : NULL, v, out + g * n,
              n_in, n);
    }
}

/* W_i x + b_i of one input x for all H units, [block][gate][unit] */
static void gru_project(const editor_w_t *w, const float x[LAE_EDIT_DIM], float proj[3 * H_])
{
    const float *const gi[3] = {w->w_ir, w->w_iz, w->w_in};
    const float *const bi[3] = {w->b_ir, w->b_iz, w->b_in};
    for (int j0 = 0; j0 < H_; j0 += BLK) {
        const int n = H_ - j0 < BLK ? H_ - j0 : BLK;
        gate_block(gi, bi, w->gate_stride_i, w->bias_stride_i, j0, n, D_, x, proj + 3 * j0);
    }
}

/* One cell step. proj: the input's projections (gru_project), or NULL to compute them here
 * block by block. h NULL: h is all zeros (the first step of a prediction), so W_h h = +0.0
 * exactly and is not computed. */
static void gru_step(const editor_w_t *w, const float *h, const float x[LAE_EDIT_DIM],
                     const float *proj, float h_out[LAE_GRU_HIDDEN])
{
    const float *const gi[3] = {w->w_ir, w->w_iz, w->w_in};
    const float *const bi[3] = {w->b_ir, w->b_iz, w->b_in};
    const float *const gh[3] = {w->w_hr, w->w_hz, w->w_hn};
    const float *const bh[3] = {NULL, NULL, NULL}; /* b_hn is added below, after the sum */
    for (int j0 = 0; j0 < H_; j0 += BLK) {
        const int n = H_ - j0 < BLK ? H_ - j0 : BLK;
        float pi_local[3 * BLK], ph[3 * BLK];
        const float *pi = proj ? proj + 3 * j0 : pi_local;
        if (!proj) {
            gate_block(gi, bi, w->gate_stride_i, w->bias_stride_i, j0, n, D_, x, pi_local);
        }
        if (!h) { /* W_h h = +0.0 and z h = +0.0: the same operations with those zeros */
#if defined(__GNUC__)
#pragma GCC unroll 2
#endif
            for (int j = 0; j < n; ++j) {
                float r, z;
                gate_rz(pi[j] + 0.0f, pi[n + j] + 0.0f, &r, &z);
                const float hn = 0.0f + w->b_hn[j0 + j];
                const float nn = gate_tanh(pi[2 * n + j] + r * hn);
                h_out[j0 + j] = (1.0f - z) * nn + z * 0.0f;
            }
            continue;
        }
        gate_block(gh, bh, w->gate_stride_h, 0, j0, n, H_, h, ph);
#if defined(__GNUC__)
#pragma GCC unroll 2
#endif
        for (int j = 0; j < n; ++j) {
            float r, z;
            gate_rz(pi[j] + ph[j], pi[n + j] + ph[n + j], &r, &z);
            const float hn = ph[2 * n + j] + w->b_hn[j0 + j];
            const float nn = gate_tanh(pi[2 * n + j] + r * hn);
            h_out[j0 + j] = (1.0f - z) * nn + z * h[j0 + j];
        }
    }
}

void lae_gru_step(const float h[LAE_GRU_HIDDEN], const float x[LAE_EDIT_DIM],
                  float h_out[LAE_GRU_HIDDEN])
{
    gru_step(&FLASH_W, h, x, NULL, h_out);
}

void lae_gru_head(const float h[LAE_GRU_HIDDEN], float out[LAE_EDIT_DIM])
{
    dense(&LAE_GRU_W_HEAD[0][0], LAE_GRU_B_HEAD, h, out, LAE_GRU_HIDDEN, LAE_EDIT_DIM);
}

/* the cache slot of buffer entry i: a ring, the oldest entry at slot head */
static int cache_slot(const lae_gru_cache_t *c, int i)
{
    const int s = (int)c->head + i;
    return s < LAE_HISTORY_N ? s : s - LAE_HISTORY_N;
}

static int same_bits(const float *a, const float *b, int n)
{
    uint32_t diff = 0u;
    for (int i = 0; i < n; ++i) {
        uint32_t ua, ub;
        memcpy(&ua, &a[i], sizeof ua);
        memcpy(&ub, &b[i], sizeof ub);
        diff |= ua ^ ub;
    }
    return diff == 0u;
}

/* the cached projection of buffer entry i, if the cache holds that entry's exact bits */
static const float *cached_proj(const lae_gru_cache_t *c, int i, const float *entry)
{
    if (!c) {
        return NULL;
    }
    const int s = cache_slot(c, i);
    return c->valid[s] && same_bits(c->key[s], entry, LAE_EDIT_DIM) ? c->proj[s] : NULL;
}

static void lcwm_predict(const editor_w_t *w, const float *history, const lae_gru_cache_t *c,
                         float out[LAE_EDIT_DIM])
{
    float h[2][LAE_GRU_HIDDEN];
    for (int i = 0; i < LAE_HISTORY_N; ++i) { /* h starts at zeros: NULL for the first step */
        const float *x = history + i * LAE_EDIT_DIM;
        gru_step(w, i ? h[i & 1] : NULL, x, cached_proj(c, i, x), h[(i + 1) & 1]);
    }
    dense(w->w_head, w->b_head, h[LAE_HISTORY_N & 1], out, LAE_GRU_HIDDEN, LAE_EDIT_DIM);
}

void lae_lcwm_predict(const float *history, float out[LAE_EDIT_DIM])
{
    lcwm_predict(&FLASH_W, history, NULL, out);
}

void lae_gru_cache_init(lae_gru_cache_t *cache) { memset(cache, 0, sizeof *cache); }

/* ---- the outcome-trained editor's gain head (lae_jax/gain_editor.py) ---------------------- */
#if LAE_GAIN_HEAD
float lae_gain_edit(const float *history, const float z[LAE_EDIT_DIM],
                    const float pred[LAE_EDIT_DIM], float out[LAE_EDIT_DIM],
                    float scores[LAE_GAIN_K])
{
    /* features: the buffer flattened, then the LCWM's step; standardised */
    float x[LAE_GAIN_FEATURES], h[LAE_GAIN_HIDDEN], s[LAE_GAIN_K];
    for (int i = 0; i < LAE_HISTORY_N * LAE_EDIT_DIM; ++i) {
        x[i] = history[i];
    }
    for (int i = 0; i < LAE_EDIT_DIM; ++i) {
        x[LAE_HISTORY_N * LAE_EDIT_DIM + i] = pred[i] - z[i];
    }
#if defined(__GNUC__)
#pragma GCC unroll 4
#endif
    for (int i = 0; i < LAE_GAIN_FEATURES; ++i) {
        x[i] = (x[i] - LAE_GAIN_MEAN[i]) / LAE_GAIN_STD[i];
    }
#if LAE_M4_ASM && LAE_GAIN_FIXED
    lae_m4_dot8_b_gain(&LAE_GAIN_W0[0][0], LAE_GAIN_FEATURES, x, h, LAE_GAIN_B0,
                       LAE_GAIN_HIDDEN / 8, 8 * 4 * LAE_GAIN_FEATURES, 32);
#else
    dense(&LAE_GAIN_W0[0][0], LAE_GAIN_B0, x, h, LAE_GAIN_FEATURES, LAE_GAIN_HIDDEN);
#endif
    for (int i = 0; i < LAE_GAIN_HIDDEN; ++i) {
        h[i] = h[i] > 0.0f ? h[i] : 0.0f;
    }
    dense(&LAE_GAIN_W1[0][0], LAE_GAIN_B1, h, s, LAE_GAIN_HIDDEN, LAE_GAIN_K);
    int best = 0; /* the first of the best scores, as argmax */
    for (int k = 1; k < LAE_GAIN_K; ++k) {
        if (s[k] > s[best]) {
            best = k;
        }
    }
    const float g = LAE_GAIN_VALUES[best];
#if defined(__GNUC__)
#pragma GCC unroll 4
#endif
    for (int i = 0; i < LAE_EDIT_DIM; ++i) { /* as the JAX edit: subtract, multiply, add */
        float v = g == 1.0f ? pred[i] : z[i] + g * (pred[i] - z[i]);
        const float lo = LAE_GAIN_LO[i] < pred[i] ? LAE_GAIN_LO[i] : pred[i];
        const float hi = LAE_GAIN_HI[i] > pred[i] ? LAE_GAIN_HI[i] : pred[i];
        v = v > lo ? v : lo;
        out[i] = v < hi ? v : hi;
    }
    if (scores) {
        memcpy(scores, s, sizeof s);
    }
    return g;
}
#endif

/* ---- Algorithm 1 ------------------------------------------------------------------------- */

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
static uint32_t edit_site(lae_state_t *state, const editor_w_t *w, lae_gru_cache_t *cache,
                          float z[LAE_Z_DIM], float *logit_out)
{
    const float logit = classifier_logit(w, z, NULL);
    *logit_out = logit;
    if (!lae_is_unsafe(logit)) {
        reset_buffer(state);
        return 0u;
    }
    /* append the original latent, dropping the oldest once full */
    for (int i = 0; i + 1 < LAE_HISTORY_N; ++i) {
        for (int j = 0; j < LAE_EDIT_DIM; ++j) {
            state->buffer[i][j] = state->buffer[i + 1][j];
        }
    }
    for (int j = 0; j < LAE_EDIT_DIM; ++j) {
        state->buffer[LAE_HISTORY_N - 1][j] = z[LAE_EDIT_OFFSET + j];
    }
    if (cache) { /* the ring turns with the buffer; the new entry is projected once, now */
        if (cache->head < 0 || cache->head >= LAE_HISTORY_N) {
            cache->head = 0;
        }
        const int slot = (int)cache->head; /* the dropped entry's */
        cache->head = slot + 1 < LAE_HISTORY_N ? slot + 1 : 0;
        memcpy(cache->key[slot], state->buffer[LAE_HISTORY_N - 1], sizeof cache->key[slot]);
        gru_project(w, state->buffer[LAE_HISTORY_N - 1], cache->proj[slot]);
        cache->valid[slot] = 1;
    }
    state->count = state->count < LAE_HISTORY_N ? state->count + 1 : LAE_HISTORY_N;
    if (state->count < LAE_HISTORY_N) {
        return LAE_FLAG_UNSAFE;
    }
    float pred[LAE_EDIT_DIM];
    lcwm_predict(w, &state->buffer[0][0], cache, pred);
#if LAE_GAIN_HEAD /* the edit at the gain the head chooses, in the policy's range */
    {
        float chosen[LAE_EDIT_DIM];
        (void)lae_gain_edit(&state->buffer[0][0], z + LAE_EDIT_OFFSET, pred, chosen, NULL);
        memcpy(pred, chosen, sizeof chosen);
    }
#endif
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

static uint32_t step(lae_state_t *state, const policy_w_t *p, const editor_w_t *w,
                     lae_gru_cache_t *cache, const float obs[LAE_OBS_DIM],
                     float thrust[LAE_ACT_DIM], lae_trace_t *trace)
{
    uint32_t bad = 0u; /* any exponent field all ones: +-inf or NaN */
#if defined(__GNUC__)
#pragma GCC unroll 10
#endif
    for (int i = 0; i < LAE_OBS_DIM; ++i) {
        uint32_t u;
        memcpy(&u, &obs[i], sizeof u);
        bad |= (u & 0x7F800000u) == 0x7F800000u;
    }
    if (bad) {
        fallback(state, thrust);
        return LAE_FLAG_BAD_INPUT;
    }
    float z1[LAE_Z_DIM], z2[LAE_Z_DIM], logit = 0.0f;
    uint32_t flags = 0u;
    policy_encode(p, obs, z1, NULL);
    if (trace) {
        memcpy(trace->z1, z1, sizeof z1);
    }
    if (LAE_SITE == LAE_SITE_Z2_ALL) {
        policy_mix(p, z1, z2);
        if (trace) {
            memcpy(trace->z2, z2, sizeof z2);
        }
        if (state->editor_enabled) {
            flags = edit_site(state, w, cache, z2, &logit);
        }
        policy_act(p, z2, thrust);
        if (trace) {
            memcpy(trace->z_site, z2, sizeof z2);
        }
    } else {
        if (state->editor_enabled) {
            flags = edit_site(state, w, cache, z1, &logit);
        }
        if (trace) {
            memcpy(trace->z_site, z1, sizeof z1);
        }
        policy_mix(p, z1, z2);
        if (trace) {
            memcpy(trace->z2, z2, sizeof z2);
        }
        policy_act(p, z2, thrust);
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

uint32_t lae_step_ex(lae_state_t *state, const float obs[LAE_OBS_DIM],
                     float thrust[LAE_ACT_DIM], lae_trace_t *trace)
{
    return step(state, &FLASH_P, &FLASH_W, NULL, obs, thrust, trace);
}

uint32_t lae_step(lae_state_t *state, const float obs[LAE_OBS_DIM], float thrust[LAE_ACT_DIM])
{
    return step(state, &FLASH_P, &FLASH_W, NULL, obs, thrust, NULL);
}

void lae_model_init(lae_model_t *model, const lae_policy_weights_t *policy,
                    const lae_classifier_weights_t *classifier, const lae_gru_weights_t *gru)
{
    model->policy = policy_of(policy);
    model->editor = editor_of(classifier, gru);
}

uint32_t lae_step_m(lae_state_t *state, const lae_model_t *model, lae_gru_cache_t *cache,
                    const float obs[LAE_OBS_DIM], float thrust[LAE_ACT_DIM])
{
    return step(state, &model->policy, &model->editor, cache, obs, thrust, NULL);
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

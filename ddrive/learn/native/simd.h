/* 16-lane float vectors for ddpg_update.c, in one of three instruction sets.

   The kernel is written once against V16, a vector of 16 floats, and compiled once per path:
   - DDRIVE_ISA_AVX512: one __m512 register (-mavx512f -mfma);
   - DDRIVE_ISA_AVX2:   two __m256 registers (-mavx2 -mfma);
   - neither:           plain C over float[16], for any CPU and compiler (ARM64 included);
                        the compiler vectorizes it as its target allows.
   Every operation here acts lane by lane and rounds once, as IEEE 754 prescribes for +, −, ×,
   ÷, √ and fused multiply-add; the only operation across lanes, v_sum, adds in one fixed
   tree. Built with -ffp-contract=off, so no compiler fuses a product into a sum on its own,
   the three paths compute the same bits on the same data (tests/test_native.py checks it).

   Lanes past a tail of n < 16 floats read as 0 and are never written. */

#ifndef DDRIVE_SIMD_H
#define DDRIVE_SIMD_H

#include <math.h>
#include <string.h>

#if defined(DDRIVE_ISA_AVX512)

#include <immintrin.h>
#define DDRIVE_ISA_NAME "avx512"
typedef __m512 V16;
static inline V16 v_zero(void) { return _mm512_setzero_ps(); }
static inline V16 v_set1(float x) { return _mm512_set1_ps(x); }
static inline V16 v_load(const float *p) { return _mm512_loadu_ps(p); }
static inline void v_store(float *p, V16 a) { _mm512_storeu_ps(p, a); }
static inline __mmask16 v_lanes(int n) { return n >= 16 ? (__mmask16)0xFFFF : (__mmask16)((1u << n) - 1); }
static inline V16 v_load_n(const float *p, int n) { return _mm512_maskz_loadu_ps(v_lanes(n), p); }
static inline void v_store_n(float *p, V16 a, int n) { _mm512_mask_storeu_ps(p, v_lanes(n), a); }
static inline V16 v_fmadd(V16 a, V16 b, V16 c) { return _mm512_fmadd_ps(a, b, c); }
static inline V16 v_add(V16 a, V16 b) { return _mm512_add_ps(a, b); }
static inline V16 v_sub(V16 a, V16 b) { return _mm512_sub_ps(a, b); }
static inline V16 v_mul(V16 a, V16 b) { return _mm512_mul_ps(a, b); }
static inline V16 v_div(V16 a, V16 b) { return _mm512_div_ps(a, b); }
static inline V16 v_sqrt(V16 a) { return _mm512_sqrt_ps(a); }
/* a > b ? a : b per lane (b where either is NaN), as maxps */
static inline V16 v_max(V16 a, V16 b) { return _mm512_max_ps(a, b); }
/* g where h > 0, else 0 */
static inline V16 v_where_positive(V16 h, V16 g) {
    return _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(h, _mm512_setzero_ps(), _CMP_GT_OQ), g);
}

#elif defined(DDRIVE_ISA_AVX2)

#include <immintrin.h>
#define DDRIVE_ISA_NAME "avx2"
typedef struct { __m256 lo, hi; } V16;  /* lanes 0-7 and 8-15 */
static inline V16 v_pair(__m256 lo, __m256 hi) { V16 r = {lo, hi}; return r; }
static inline V16 v_zero(void) { return v_pair(_mm256_setzero_ps(), _mm256_setzero_ps()); }
static inline V16 v_set1(float x) { __m256 s = _mm256_set1_ps(x); return v_pair(s, s); }
static inline V16 v_load(const float *p) { return v_pair(_mm256_loadu_ps(p), _mm256_loadu_ps(p + 8)); }
static inline void v_store(float *p, V16 a) { _mm256_storeu_ps(p, a.lo); _mm256_storeu_ps(p + 8, a.hi); }
static inline V16 v_load_n(const float *p, int n) {
    float tmp[16] = {0};
    memcpy(tmp, p, sizeof(float) * (size_t)(n < 16 ? n : 16));
    return v_load(tmp);
}
static inline void v_store_n(float *p, V16 a, int n) {
    float tmp[16];
    v_store(tmp, a);
    memcpy(p, tmp, sizeof(float) * (size_t)(n < 16 ? n : 16));
}
#define V16_BINARY(name, op) \
    static inline V16 name(V16 a, V16 b) { return v_pair(op(a.lo, b.lo), op(a.hi, b.hi)); }
V16_BINARY(v_add, _mm256_add_ps)
V16_BINARY(v_sub, _mm256_sub_ps)
V16_BINARY(v_mul, _mm256_mul_ps)
V16_BINARY(v_div, _mm256_div_ps)
V16_BINARY(v_max, _mm256_max_ps)
static inline V16 v_fmadd(V16 a, V16 b, V16 c) { return v_pair(_mm256_fmadd_ps(a.lo, b.lo, c.lo), _mm256_fmadd_ps(a.hi, b.hi, c.hi)); }
static inline V16 v_sqrt(V16 a) { return v_pair(_mm256_sqrt_ps(a.lo), _mm256_sqrt_ps(a.hi)); }
static inline V16 v_where_positive(V16 h, V16 g) {
    const __m256 zero = _mm256_setzero_ps();
    return v_pair(_mm256_and_ps(_mm256_cmp_ps(h.lo, zero, _CMP_GT_OQ), g.lo), _mm256_and_ps(_mm256_cmp_ps(h.hi, zero, _CMP_GT_OQ), g.hi));
}

#else

#define DDRIVE_ISA_NAME "generic"
typedef struct { float v[16]; } V16;
#define V16_LANES(expr) \
    V16 r;              \
    for (int k = 0; k < 16; k++) r.v[k] = (expr); \
    return r
static inline V16 v_zero(void) { V16_LANES(0.0f); }
static inline V16 v_set1(float x) { V16_LANES(x); }
static inline V16 v_load(const float *p) { V16_LANES(p[k]); }
static inline void v_store(float *p, V16 a) { for (int k = 0; k < 16; k++) p[k] = a.v[k]; }
static inline V16 v_load_n(const float *p, int n) { V16_LANES(k < n ? p[k] : 0.0f); }
static inline void v_store_n(float *p, V16 a, int n) { for (int k = 0; k < 16 && k < n; k++) p[k] = a.v[k]; }
static inline V16 v_fmadd(V16 a, V16 b, V16 c) { V16_LANES(fmaf(a.v[k], b.v[k], c.v[k])); }
static inline V16 v_add(V16 a, V16 b) { V16_LANES(a.v[k] + b.v[k]); }
static inline V16 v_sub(V16 a, V16 b) { V16_LANES(a.v[k] - b.v[k]); }
static inline V16 v_mul(V16 a, V16 b) { V16_LANES(a.v[k] * b.v[k]); }
static inline V16 v_div(V16 a, V16 b) { V16_LANES(a.v[k] / b.v[k]); }
static inline V16 v_sqrt(V16 a) { V16_LANES(sqrtf(a.v[k])); }
static inline V16 v_max(V16 a, V16 b) { V16_LANES(a.v[k] > b.v[k] ? a.v[k] : b.v[k]); }
static inline V16 v_where_positive(V16 h, V16 g) { V16_LANES(h.v[k] > 0.0f ? g.v[k] : 0.0f); }

#endif

/* The sum of the 16 lanes in one fixed tree: halves (lanes k + 8 and k), quarters, pairs, as
   GCC's _mm512_reduce_add_ps does, so the AVX-512 path keeps the numbers it always had. */
#if defined(DDRIVE_ISA_AVX512) || defined(DDRIVE_ISA_AVX2)
static inline float v_sum_halves(__m256 hi, __m256 lo) {
    __m256 h = _mm256_add_ps(hi, lo);
    __m128 q = _mm_add_ps(_mm256_extractf128_ps(h, 1), _mm256_castps256_ps128(h));
    __m128 p = _mm_add_ps(q, _mm_shuffle_ps(q, q, _MM_SHUFFLE(1, 0, 3, 2)));
    return _mm_cvtss_f32(p) + _mm_cvtss_f32(_mm_shuffle_ps(p, p, _MM_SHUFFLE(1, 1, 1, 1)));
}
#endif
#if defined(DDRIVE_ISA_AVX512)
static inline float v_sum(V16 a) {
    return v_sum_halves(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(a), 1)), _mm512_castps512_ps256(a));
}
#elif defined(DDRIVE_ISA_AVX2)
static inline float v_sum(V16 a) { return v_sum_halves(a.hi, a.lo); }
#else
static inline float v_sum(V16 a) {
    float h[8], q[4];
    for (int k = 0; k < 8; k++) h[k] = a.v[k + 8] + a.v[k];
    for (int k = 0; k < 4; k++) q[k] = h[k + 4] + h[k];
    return (q[0] + q[2]) + (q[1] + q[3]);
}
#endif

#endif

/* One DDPG or TD3 gradient step of every member of a population, one member at a time (SPEC §3).

   The native engine of ddrive.learn.trainer. A member's whole update runs here:
   - the critic target from the target networks (TD3: the smaller of two target critics, at a
     smoothed target action);
   - each critic's gradient, norm clip and Adam step;
   - on actor steps (every one for DDPG, every policy_delay-th for TD3): the actor's gradient
     against the updated first critic, its clip and Adam step, and the soft updates of the
     actor's and every critic's target.
   A member's data stays in L1/L2 while it is updated, and its arithmetic is the same code
   on the same data in any population, so a member learns exactly what it would learn
   alone. The numbers are not bit-identical to the torch engine's: the products sum in
   another order.

   Layout, as in ddrive.learn.networks: a network of one member is one flat float32 row,
   its layers W_l [in, out] (row-major) then b_l [out], one after another. Hidden widths are
   multiples of 16 (at most MAXW); the input layer may have any width and the output
   layer at most 16 units.

   The vector arithmetic is V16 of simd.h, compiled as AVX-512, AVX2 or plain C; all three
   give the same bits. Built with -ffp-contract=off: every fused multiply-add is written out,
   so one source gives the same numbers on every machine with the same C library (tanhf)
   and the same handling of denormal floats. */

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "layout.h"
#include "simd.h"

#define MAXW 64    /* widest layer */
#define MAXL 8     /* most layers per network */
#define MAXOUT 16  /* widest output layer */

/* Rows per block in the products, per 16·V outputs: as many accumulators as registers allow.
   Blocking changes no result, only speed. */
#if defined(DDRIVE_ISA_AVX512)
#define ROWS_V1 8
#define ROWS_V2 4
#define ROWS_V3 2
#define ROWS_V4 2
#else /* 16 vector registers of 8 floats */
#define ROWS_V1 6
#define ROWS_V2 3
#define ROWS_V3 2
#define ROWS_V4 1
#endif

/* The generic path unrolls its register blocks, so that its accumulators stay in registers. */
#if defined(DDRIVE_ISA_AVX512) || defined(DDRIVE_ISA_AVX2)
#define UNROLL
#else
#define UNROLL _Pragma("GCC unroll 16")
#endif

typedef struct {
    int n_layers;
    const int *sizes;        /* n_layers + 1 widths */
    int w_off[MAXL], b_off[MAXL];
    int n_weights;
} Net;

static void net_init(Net *net, int n_layers, const int *sizes) {
    int offset = 0;
    net->n_layers = n_layers;
    net->sizes = sizes;
    for (int l = 0; l < n_layers; l++) {
        net->w_off[l] = offset;
        offset += sizes[l] * sizes[l + 1];
        net->b_off[l] = offset;
        offset += sizes[l + 1];
    }
    net->n_weights = offset;
}

/* ---- products ---------------------------------------------------------------------------
   dense_vV: out[r, :] = b + sum_i h[r, i] W[i, :] for OUT = 16 V outputs, R rows at a time
   (R V accumulators), then an optional ReLU. b may be NULL (no bias). */

#define DEFINE_DENSE(V, R)                                                                           \
    static void dense_v##V(int B, int in, const float *h, int ldh, const float *W, const float *b, \
                           float *out, int relu) {                                                 \
        const int OUT = 16 * V;                                                                    \
        const V16 zero = v_zero();                                                                 \
        V16 bias[V];                                                                               \
        UNROLL for (int v = 0; v < V; v++) bias[v] = b ? v_load(b + 16 * v) : zero;                       \
        int r = 0;                                                                                 \
        for (; r + R <= B; r += R) {                                                               \
            V16 acc[R][V];                                                                         \
            UNROLL for (int k = 0; k < R; k++)                                                            \
                UNROLL for (int v = 0; v < V; v++) acc[k][v] = bias[v];                                   \
            for (int i = 0; i < in; i++) {                                                         \
                V16 w[V];                                                                          \
                UNROLL for (int v = 0; v < V; v++) w[v] = v_load(W + i * OUT + 16 * v);                   \
                UNROLL for (int k = 0; k < R; k++) {                                                      \
                    V16 x = v_set1(h[(r + k) * ldh + i]);                                          \
                    UNROLL for (int v = 0; v < V; v++) acc[k][v] = v_fmadd(x, w[v], acc[k][v]);           \
                }                                                                                  \
            }                                                                                      \
            UNROLL for (int k = 0; k < R; k++)                                                            \
                UNROLL for (int v = 0; v < V; v++)                                                        \
                    v_store(out + (r + k) * OUT + 16 * v, relu ? v_max(zero, acc[k][v]) : acc[k][v]); \
        }                                                                                          \
        for (; r < B; r++) {                                                                       \
            V16 acc[V];                                                                            \
            UNROLL for (int v = 0; v < V; v++) acc[v] = bias[v];                                          \
            for (int i = 0; i < in; i++) {                                                         \
                V16 x = v_set1(h[r * ldh + i]);                                                    \
                UNROLL for (int v = 0; v < V; v++) acc[v] = v_fmadd(x, v_load(W + i * OUT + 16 * v), acc[v]); \
            }                                                                                      \
            UNROLL for (int v = 0; v < V; v++) v_store(out + r * OUT + 16 * v, relu ? v_max(zero, acc[v]) : acc[v]); \
        }                                                                                          \
    }

/* wgrad_vV: gW[i, :] = sum_r h[r, i] g[r, :] and gb = sum_r g[r, :], OUT = 16 V. */
#define DEFINE_WGRAD(V, R)                                                                          \
    static void wgrad_v##V(int B, int in, const float *h, int ldh, const float *g, float *gW,      \
                           float *gb) {                                                            \
        const int OUT = 16 * V;                                                                    \
        V16 sum[V];                                                                                \
        UNROLL for (int v = 0; v < V; v++) sum[v] = v_zero();                                             \
        for (int r = 0; r < B; r++)                                                                \
            UNROLL for (int v = 0; v < V; v++) sum[v] = v_add(sum[v], v_load(g + r * OUT + 16 * v));      \
        UNROLL for (int v = 0; v < V; v++) v_store(gb + 16 * v, sum[v]);                                  \
        int i = 0;                                                                                 \
        for (; i + R <= in; i += R) {                                                              \
            V16 acc[R][V];                                                                         \
            UNROLL for (int k = 0; k < R; k++)                                                            \
                UNROLL for (int v = 0; v < V; v++) acc[k][v] = v_zero();                                  \
            for (int r = 0; r < B; r++) {                                                          \
                V16 gv[V];                                                                         \
                UNROLL for (int v = 0; v < V; v++) gv[v] = v_load(g + r * OUT + 16 * v);                  \
                UNROLL for (int k = 0; k < R; k++) {                                                      \
                    V16 x = v_set1(h[r * ldh + i + k]);                                            \
                    UNROLL for (int v = 0; v < V; v++) acc[k][v] = v_fmadd(x, gv[v], acc[k][v]);          \
                }                                                                                  \
            }                                                                                      \
            UNROLL for (int k = 0; k < R; k++)                                                            \
                UNROLL for (int v = 0; v < V; v++) v_store(gW + (i + k) * OUT + 16 * v, acc[k][v]);       \
        }                                                                                          \
        for (; i < in; i++) {                                                                      \
            V16 acc[V];                                                                            \
            UNROLL for (int v = 0; v < V; v++) acc[v] = v_zero();                                         \
            for (int r = 0; r < B; r++) {                                                          \
                V16 x = v_set1(h[r * ldh + i]);                                                    \
                UNROLL for (int v = 0; v < V; v++) acc[v] = v_fmadd(x, v_load(g + r * OUT + 16 * v), acc[v]); \
            }                                                                                      \
            UNROLL for (int v = 0; v < V; v++) v_store(gW + i * OUT + 16 * v, acc[v]);                    \
        }                                                                                          \
    }

DEFINE_DENSE(1, ROWS_V1)
DEFINE_DENSE(2, ROWS_V2)
DEFINE_DENSE(3, ROWS_V3)
DEFINE_DENSE(4, ROWS_V4)
DEFINE_WGRAD(1, ROWS_V1)
DEFINE_WGRAD(2, ROWS_V2)
DEFINE_WGRAD(3, ROWS_V3)
DEFINE_WGRAD(4, ROWS_V4)

static void dense(int B, int in, int out, const float *h, int ldh, const float *W, const float *b, float *dst, int relu) {
    switch (out / 16) {
        case 1: dense_v1(B, in, h, ldh, W, b, dst, relu); break;
        case 2: dense_v2(B, in, h, ldh, W, b, dst, relu); break;
        case 3: dense_v3(B, in, h, ldh, W, b, dst, relu); break;
        default: dense_v4(B, in, h, ldh, W, b, dst, relu); break;
    }
}

static void wgrad(int B, int in, int out, const float *h, int ldh, const float *g, float *gW, float *gb) {
    switch (out / 16) {
        case 1: wgrad_v1(B, in, h, ldh, g, gW, gb); break;
        case 2: wgrad_v2(B, in, h, ldh, g, gW, gb); break;
        case 3: wgrad_v3(B, in, h, ldh, g, gW, gb); break;
        default: wgrad_v4(B, in, h, ldh, g, gW, gb); break;
    }
}

/* Wt [out, in] = W [in, out]ᵀ. It only moves floats, so every way of doing it gives the same
   bits; the x86 paths move 8×8 blocks in AVX registers (a tenth of the kernel's time otherwise). */
#if defined(DDRIVE_ISA_AVX512) || defined(DDRIVE_ISA_AVX2)
static inline void transpose8x8(const float *src, int lds, float *dst, int ldd) {
    __m256 r[8], t[8], s[8];
    for (int k = 0; k < 8; k++) r[k] = _mm256_loadu_ps(src + k * lds);
    for (int k = 0; k < 4; k++) {
        t[2 * k] = _mm256_unpacklo_ps(r[2 * k], r[2 * k + 1]);
        t[2 * k + 1] = _mm256_unpackhi_ps(r[2 * k], r[2 * k + 1]);
    }
    for (int k = 0; k < 2; k++) {  /* rows 4k … 4k + 3, as pairs of columns */
        s[4 * k] = _mm256_shuffle_ps(t[4 * k], t[4 * k + 2], _MM_SHUFFLE(1, 0, 1, 0));
        s[4 * k + 1] = _mm256_shuffle_ps(t[4 * k], t[4 * k + 2], _MM_SHUFFLE(3, 2, 3, 2));
        s[4 * k + 2] = _mm256_shuffle_ps(t[4 * k + 1], t[4 * k + 3], _MM_SHUFFLE(1, 0, 1, 0));
        s[4 * k + 3] = _mm256_shuffle_ps(t[4 * k + 1], t[4 * k + 3], _MM_SHUFFLE(3, 2, 3, 2));
    }
    for (int k = 0; k < 4; k++) {
        _mm256_storeu_ps(dst + k * ldd, _mm256_permute2f128_ps(s[k], s[k + 4], 0x20));
        _mm256_storeu_ps(dst + (k + 4) * ldd, _mm256_permute2f128_ps(s[k], s[k + 4], 0x31));
    }
}
#endif

static void transpose(int in, int out, const float *W, float *Wt) {
#if defined(DDRIVE_ISA_AVX512) || defined(DDRIVE_ISA_AVX2)
    if (in % 8 == 0 && out % 8 == 0) {
        for (int i = 0; i < in; i += 8)
            for (int j = 0; j < out; j += 8) transpose8x8(W + i * out + j, out, Wt + j * in + i, in);
        return;
    }
#endif
    for (int i = 0; i < in; i++)
        for (int j = 0; j < out; j++) Wt[j * in + i] = W[i * out + j];
}

/* sum of x[0..n) with n a multiple of 16 times y, as 16 lanes then a fixed tree */
static inline float dot16(int n, const float *x, const float *y) {
    V16 acc = v_zero();
    for (int i = 0; i < n; i += 16) acc = v_fmadd(v_load(x + i), v_load(y + i), acc);
    return v_sum(acc);
}

/* ---- narrow output layers (out <= MAXOUT, in = 16 k) ---------------------------------------- */

static void narrow_forward(int B, int in, int out, const float *h, const float *W, const float *b, float *dst, float *Wt) {
    transpose(in, out, W, Wt);
    for (int r = 0; r < B; r++)
        for (int j = 0; j < out; j++) dst[r * out + j] = b[j] + dot16(in, h + r * in, Wt + j * in);
}

static void narrow_wgrad(int B, int in, int out, const float *h, const float *g, float *gW, float *gb, float *gWt) {
    for (int j = 0; j < out; j++) {
        float sum = 0.0f;
        for (int r = 0; r < B; r++) sum += g[r * out + j];
        gb[j] = sum;
        for (int i = 0; i < in; i += 16) {
            V16 acc = v_zero();
            for (int r = 0; r < B; r++) acc = v_fmadd(v_set1(g[r * out + j]), v_load(h + r * in + i), acc);
            v_store(gWt + j * in + i, acc);
        }
    }
    transpose(out, in, gWt, gW);
}

/* gin[r, :] = sum_j g[r, j] Wt[j, :] */
static void narrow_ingrad(int B, int in, int out, const float *g, const float *Wt, float *gin) {
    for (int r = 0; r < B; r++)
        for (int i = 0; i < in; i += 16) {
            V16 acc = v_zero();
            for (int j = 0; j < out; j++) acc = v_fmadd(v_set1(g[r * out + j]), v_load(Wt + j * in + i), acc);
            v_store(gin + r * in + i, acc);
        }
}

/* g = 0 where the layer's input (a ReLU output) is not positive, as ReLU's backward */
static void relu_mask(int n, const float *h, float *g) {
    int k = 0;
    for (; k + 16 <= n; k += 16) v_store(g + k, v_where_positive(v_load(h + k), v_load(g + k)));
    if (k < n) v_store_n(g + k, v_where_positive(v_load_n(h + k, n - k), v_load_n(g + k, n - k)), n - k);
}

/* ---- networks --------------------------------------------------------------------------------
   acts[l] holds the input of layer l, [B, sizes[l]] (acts[0] is the network's input). */

static void forward(const Net *net, const float *row, float *const *acts, int B, float *out, float *scratch) {
    const int L = net->n_layers;
    for (int l = 0; l < L; l++) {
        int in = net->sizes[l], width = net->sizes[l + 1];
        float *dst = l == L - 1 ? out : acts[l + 1];
        const float *W = row + net->w_off[l], *b = row + net->b_off[l];
        if (width % 16 == 0)
            dense(B, in, width, acts[l], in, W, b, dst, l < L - 1);
        else
            narrow_forward(B, in, width, acts[l], W, b, dst, scratch);
    }
}

/* Gradients of a loss whose gradient w.r.t. the output is g_out [B, out]: of the row into
   grad (if not NULL; every entry is written, so grad needs no zeroing), and of the input
   columns [c0, c1) into gin0 [B, c1 - c0] (if not NULL). */
static void backward(const Net *net, const float *row, float *const *acts, int B, const float *g_out,
                     float *grad, int c0, int c1, float *gin0, float *scratch) {
    const int L = net->n_layers;
    float *buf[2] = {scratch, scratch + B * MAXW};
    float *Wt = scratch + 2 * B * MAXW;
    const float *g = g_out;
    for (int l = L - 1; l >= 0; l--) {
        int in = net->sizes[l], width = net->sizes[l + 1];
        const float *W = row + net->w_off[l];
        int narrow = width % 16 != 0;
        if (grad) {
            if (narrow)
                narrow_wgrad(B, in, width, acts[l], g, grad + net->w_off[l], grad + net->b_off[l], Wt);
            else
                wgrad(B, in, width, acts[l], in, g, grad + net->w_off[l], grad + net->b_off[l]);
        }
        if (l > 0) {
            float *gin = buf[l & 1];
            transpose(in, width, W, Wt);
            if (narrow)
                narrow_ingrad(B, in, width, g, Wt, gin);
            else
                dense(B, width, in, g, width, Wt, NULL, gin, 0);
            relu_mask(B * in, acts[l], gin);
            g = gin;
        } else if (gin0) {
            for (int r = 0; r < B; r++)
                for (int c = c0; c < c1; c++) {
                    float sum = 0.0f;
                    if (narrow)
                        for (int j = 0; j < width; j++) sum += g[r * width + j] * W[c * width + j];
                    else
                        sum = dot16(width, g + r * width, W + c * width);
                    gin0[r * (c1 - c0) + c - c0] = sum;
                }
        }
    }
}

/* ---- optimiser ---------------------------------------------------------------------------- */

static float norm(int n, const float *g) {
    V16 acc = v_zero();
    int k = 0;
    for (; k + 16 <= n; k += 16) acc = v_fmadd(v_load(g + k), v_load(g + k), acc);
    if (k < n) {
        V16 gv = v_load_n(g + k, n - k);
        acc = v_fmadd(gv, gv, acc);
    }
    return sqrtf(v_sum(acc));
}

/* Norm clip, Keras Adam (p -= step m / (sqrt(v) + eps), step = lr sqrt(1 - b2^t) / (1 - b1^t))
   and, unless target is NULL, the soft update target += tau (p - target), in one pass.
   Elementwise, so written as plain loops: every path's compiler vectorizes them, and each
   element rounds as the V16 operations would (fmaf is one fused multiply-add). */
static void clip_adam_soft_update(int n, const float *restrict g, float max_norm, float *restrict p, float *restrict m,
                                  float *restrict v, float *restrict target, float beta1, float beta2, float step, float eps, float tau) {
    float scale = max_norm / (norm(n, g) + 1e-6f);
    if (!(scale < 1.0f)) scale = 1.0f;
    const float c1 = 1.0f - beta1, c2 = 1.0f - beta2;
    for (int i = 0; i < n; i++) {
        float gv = g[i] * scale;
        float mv = fmaf(beta1, m[i], c1 * gv);
        float vv = fmaf(beta2, v[i], c2 * (gv * gv));
        float pv = p[i] - (step * mv) / (sqrtf(vv) + eps);
        m[i] = mv;
        v[i] = vv;
        p[i] = pv;
        if (target) target[i] = fmaf(tau, pv - target[i], target[i]);  /* loop-invariant: the compiler unswitches it */
    }
}

/* ---- the update -------------------------------------------------------------------------- */

/* The kernel's one argument, as one list of fields: layout.h makes the struct and the table of
   its layout (ddrive_update_args_layout) from it, and ddrive.learn.native.structs.UpdateArgs
   declares the same fields in the same order (checked when the library is loaded). Networks
   hold one member per row, *_stride floats apart (TD3's second critic of member p is row P + p
   of the critic arrays); per-member settings are [P] (scale [P, A]); the gradient outputs may
   be NULL. */
#define UPDATE_ARGS_FIELDS(X)                                                                                   \
    X(int, members)                  /* P */                                                                    \
    X(int, batch)                    /* B, the minibatch */                                                     \
    X(int, features)                 /* F, the networks' input features */                                      \
    X(int, actions)                  /* A, the action's width */                                                \
    X(int, actor_layers)                                                                                        \
    X(const int *, actor_sizes)      /* actor_layers + 1 widths */                                              \
    X(int, critic_layers)                                                                                       \
    X(const int *, critic_sizes)                                                                                \
    X(int, critics)                  /* 1 (DDPG) or 2 (TD3's twins) */                                          \
    X(int, actor_update)             /* 1: the actor and every target step too */                               \
    X(const float *, obs)            /* sample (p, r) at (p B + r) stride, or see index */                      \
    X(const float *, action)                                                                                    \
    X(const float *, reward)                                                                                    \
    X(const float *, next_obs)                                                                                  \
    X(const float *, done)                                                                                      \
    X(long, obs_stride)                                                                                         \
    X(long, action_stride)                                                                                      \
    X(long, reward_stride)                                                                                      \
    X(long, next_obs_stride)                                                                                    \
    X(long, done_stride)                                                                                        \
    X(const float *, smoothing)      /* [P, B, A] standard normal draws, or NULL: no smoothing */               \
    X(float *, actor)                                                                                           \
    X(float *, actor_target)                                                                                    \
    X(float *, actor_m)                                                                                         \
    X(float *, actor_v)                                                                                         \
    X(long, actor_stride)                                                                                       \
    X(float *, critic)                                                                                          \
    X(float *, critic_target)                                                                                   \
    X(float *, critic_m)                                                                                        \
    X(float *, critic_v)                                                                                        \
    X(long, critic_stride)                                                                                      \
    X(const float *, gamma)                                                                                     \
    X(const float *, tau)                                                                                       \
    X(const float *, clip)                                                                                      \
    X(const float *, scale)                                                                                     \
    X(const float *, target_noise)                                                                              \
    X(const float *, target_noise_clip)                                                                         \
    X(const unsigned char *, bounded)                                                                           \
    X(float, beta1)                                                                                             \
    X(float, beta2)                                                                                             \
    X(float, actor_step)             /* lr sqrt(1 - b2^t) / (1 - b1^t) of each network */                       \
    X(float, critic_step)                                                                                       \
    X(float, eps)                                                                                               \
    X(float *, critic_loss)          /* [P] */                                                                  \
    X(float *, actor_loss)           /* [P], written on actor steps only */                                     \
    X(float *, critic_grad_out)      /* unclipped gradients, rows as the networks, or NULL */                   \
    X(float *, actor_grad_out)                                                                                  \
    X(float *, scratch)              /* working memory of ddpg_scratch_floats floats, or NULL: allocated per call */ \
    X(long, scratch_floats)                                                                                     \
    X(const long *, index)           /* [P, B]: sample (p, r) at index[p B + r] stride (the replay's rows), or NULL */ \
    X(const double *, smoothing64)   /* as smoothing, in float64 (each rounded to float32 as it is read), or NULL */

typedef struct {
    UPDATE_ARGS_FIELDS(DECLARE_FIELD)
} UpdateArgs;

#define UPDATE_ARGS_ENTRY(type, name) FIELD_LAYOUT(UpdateArgs, name)
DEFINE_LAYOUT(ddrive_update_args_layout, UpdateArgs, UPDATE_ARGS_FIELDS, UPDATE_ARGS_ENTRY)

static size_t scratch_floats(int B, int actor_weights, int critic_weights) {
    return (size_t)(2 * MAXL + 8) * B * MAXW + 2 * B * MAXW + MAXW * MAXW + actor_weights + critic_weights + 16;
}

/* The working memory ddpg_update needs for a minibatch of B and networks of these sizes. */
long ddpg_scratch_floats(const UpdateArgs *args) {
    Net an, cn;
    net_init(&an, args->actor_layers, args->actor_sizes);
    net_init(&cn, args->critic_layers, args->critic_sizes);
    return (long)scratch_floats(args->batch, an.n_weights, cn.n_weights);
}

static float head(float z, float scale, int bounded) { return bounded ? scale * tanhf(z) : z; }
/* d loss/dz from d loss/d action, given t = tanhf(z) from the forward pass */
static float head_backward(float t, float grad, float scale, int bounded) { return bounded ? grad * scale * (1.0f - t * t) : grad; }
static float clamp(float x, float low, float high) { return fmaxf(fminf(x, high), low); }

/* TD3's target-policy smoothing of a target action a: noise of z·sigma·scale clipped at
   ±clip·scale, and a bounded action kept inside ±scale. */
static float smoothed(float a, float z, float sigma, float clip, float scale, int bounded) {
    float bound = clip * scale;
    float noisy = a + clamp(z * sigma * scale, -bound, bound);
    return bounded ? clamp(noisy, -scale, scale) : noisy;
}

/* The smaller of two target values, NaN if either is NaN (as torch.minimum). */
static float smaller(float a, float b) { return isnan(a) || isnan(b) ? a + b : (a < b ? a : b); }

/* Returns 0, or -1 if a scratch buffer could not be allocated. */
int ddpg_update(const UpdateArgs *args) {
    const int P = args->members, B = args->batch, F = args->features, A = args->actions, critics = args->critics, actor_update = args->actor_update;
    const float *obs = args->obs, *action = args->action, *reward = args->reward, *next_obs = args->next_obs, *done = args->done;
    const float *smoothing = args->smoothing;
    float *actor = args->actor, *actor_target = args->actor_target, *actor_m = args->actor_m, *actor_v = args->actor_v;
    float *critic = args->critic, *critic_target = args->critic_target, *critic_m = args->critic_m, *critic_v = args->critic_v;
    const long actor_stride = args->actor_stride, critic_stride = args->critic_stride;
    const float *gamma = args->gamma, *tau = args->tau, *clip = args->clip, *scale = args->scale;
    const unsigned char *bounded = args->bounded;
    const float beta1 = args->beta1, beta2 = args->beta2, actor_step = args->actor_step, critic_step = args->critic_step, eps = args->eps;
    float *critic_loss = args->critic_loss, *actor_loss = args->actor_loss;
    float *critic_grad_out = args->critic_grad_out, *actor_grad_out = args->actor_grad_out;
    if (critics < 1 || critics > 2) return -2;
    Net an, cn;
    net_init(&an, args->actor_layers, args->actor_sizes);
    net_init(&cn, args->critic_layers, args->critic_sizes);
    const int CI = F + A; /* the critic's input: state features and action */
    const int act_size = B * MAXW;
    const size_t needed = scratch_floats(B, an.n_weights, cn.n_weights);
    float *mem = args->scratch && args->scratch_floats >= (long)needed ? args->scratch : malloc(sizeof(float) * needed);
    if (!mem) return -1;
    float *a_acts[MAXL], *c_acts[MAXL], *cursor = mem;
    for (int l = 0; l < MAXL; l++) { a_acts[l] = cursor; cursor += act_size; }
    for (int l = 0; l < MAXL; l++) { c_acts[l] = cursor; cursor += act_size; }
    float *z = cursor; cursor += act_size;             /* actor output [B, A] */
    float *q = cursor; cursor += act_size;             /* critic output [B] */
    float *g_out = cursor; cursor += act_size;
    float *g_action = cursor; cursor += act_size;      /* [B, A] */
    float *y = cursor; cursor += act_size;             /* critic target [B] */
    float *q_first = cursor; cursor += act_size;       /* the first target critic's values [B] */
    float *tanh_z = cursor; cursor += act_size;        /* tanh of the actor's output [B, A] */
    long *sample = (long *)cursor;                     /* [B] the member's samples' row numbers */
    float *noise32 = cursor + B * (sizeof(long) / sizeof(float));  /* [B, A] smoothing draws in float32 */
    cursor += act_size;
    float *scratch = cursor; cursor += 2 * B * MAXW + MAXW * MAXW;
    float *a_grad = cursor; cursor += an.n_weights;
    float *c_grad = cursor;

    for (int p = 0; p < P; p++) {
        const long os = args->obs_stride, as = args->action_stride, rs = args->reward_stride, ns = args->next_obs_stride, ds = args->done_stride;
        /* sample r of member p: its row of the inputs, as given or through the index */
        for (int r = 0; r < B; r++) sample[r] = args->index ? args->index[(long)p * B + r] : (long)p * B + r;
        const float *sc = scale + p * A;
        const float *noise = smoothing ? smoothing + (long)p * B * A : NULL;
        if (args->smoothing64) {
            for (int k = 0; k < B * A; k++) noise32[k] = (float)args->smoothing64[(long)p * B * A + k];
            noise = noise32;
        }
        const int bd = bounded[p];
        float *ar = actor + p * actor_stride, *atr = actor_target + p * actor_stride;

        /* critic target: y = r + gamma (1 - done) min_k Q'_k(s', mu'(s') + smoothing) */
        for (int r = 0; r < B; r++) memcpy(a_acts[0] + r * F, next_obs + sample[r] * ns, sizeof(float) * F);
        forward(&an, atr, a_acts, B, z, scratch);
        for (int r = 0; r < B; r++) {
            memcpy(c_acts[0] + r * CI, next_obs + sample[r] * ns, sizeof(float) * F);
            for (int j = 0; j < A; j++) {
                float next = head(z[r * A + j], sc[j], bd);
                if (noise) next = smoothed(next, noise[r * A + j], args->target_noise[p], args->target_noise_clip[p], sc[j], bd);
                c_acts[0][r * CI + F + j] = next;
            }
        }
        forward(&cn, critic_target + p * critic_stride, c_acts, B, q, scratch);
        if (critics == 2) {
            memcpy(q_first, q, sizeof(float) * B);
            forward(&cn, critic_target + (long)(P + p) * critic_stride, c_acts, B, q, scratch);
            for (int r = 0; r < B; r++) q[r] = smaller(q_first[r], q[r]);
        }
        for (int r = 0; r < B; r++) y[r] = reward[sample[r] * rs] + gamma[p] * (1.0f - done[sample[r] * ds]) * q[r];

        /* each critic: minimise 0.5 mean((y - Q_k(s, a))^2) */
        for (int r = 0; r < B; r++) {
            memcpy(c_acts[0] + r * CI, obs + sample[r] * os, sizeof(float) * F);
            memcpy(c_acts[0] + r * CI + F, action + sample[r] * as, sizeof(float) * A);
        }
        float losses = 0.0f;
        for (int k = 0; k < critics; k++) {
            const long row = (long)(k * P + p) * critic_stride;
            forward(&cn, critic + row, c_acts, B, q, scratch);
            float loss = 0.0f;
            for (int r = 0; r < B; r++) {
                float e = q[r] - y[r];
                loss += e * e;
                g_out[r] = e / (float)B;
            }
            losses += 0.5f * loss / (float)B;
            backward(&cn, critic + row, c_acts, B, g_out, c_grad, 0, 0, NULL, scratch);
            if (critic_grad_out) memcpy(critic_grad_out + row, c_grad, sizeof(float) * cn.n_weights);
            clip_adam_soft_update(cn.n_weights, c_grad, clip[p], critic + row, critic_m + row, critic_v + row,
                                  actor_update ? critic_target + row : NULL, beta1, beta2, critic_step, eps, tau[p]);
        }
        critic_loss[p] = critics == 2 ? losses / 2.0f : losses;
        if (!actor_update) continue;

        /* actor: maximise mean Q_1(s, mu(s)) under the updated first critic */
        float *cr = critic + p * critic_stride;
        for (int r = 0; r < B; r++) memcpy(a_acts[0] + r * F, obs + sample[r] * os, sizeof(float) * F);
        forward(&an, ar, a_acts, B, z, scratch);
        for (int r = 0; r < B; r++)
            for (int j = 0; j < A; j++) {
                tanh_z[r * A + j] = bd ? tanhf(z[r * A + j]) : 0.0f;
                c_acts[0][r * CI + F + j] = bd ? sc[j] * tanh_z[r * A + j] : z[r * A + j];
            }
        forward(&cn, cr, c_acts, B, q, scratch);
        float q_sum = 0.0f;
        for (int r = 0; r < B; r++) {
            q_sum += q[r];
            g_out[r] = -1.0f / (float)B;
        }
        actor_loss[p] = -q_sum / (float)B;
        backward(&cn, cr, c_acts, B, g_out, NULL, F, F + A, g_action, scratch);
        for (int r = 0; r < B; r++)
            for (int j = 0; j < A; j++) g_action[r * A + j] = head_backward(tanh_z[r * A + j], g_action[r * A + j], sc[j], bd);
        backward(&an, ar, a_acts, B, g_action, a_grad, 0, 0, NULL, scratch);
        if (actor_grad_out) memcpy(actor_grad_out + p * actor_stride, a_grad, sizeof(float) * an.n_weights);
        clip_adam_soft_update(an.n_weights, a_grad, clip[p], ar, actor_m + p * actor_stride, actor_v + p * actor_stride,
                              atr, beta1, beta2, actor_step, eps, tau[p]);
    }
    if (mem != args->scratch) free(mem);
    return 0;
}

/* The path this build computes with: "avx512", "avx2" or "generic". */
const char *ddrive_isa(void) { return DDRIVE_ISA_NAME; }

/* One DDPG gradient step of every member of a population, one member at a time (SPEC §3).

   The native engine of ddrive.ddpg.trainer. A member's whole update runs here:
   - the critic target from the target networks;
   - the critic's gradient, norm clip, Adam step and soft target update;
   - the actor's gradient against the updated critic, its clip, Adam step and soft update.
   A member's data stays in L1/L2 while it is updated, and its arithmetic is the same code
   on the same data in any population, so a member learns exactly what it would learn
   alone. The numbers are not bit-identical to the torch engine's: the products sum in
   another order.

   Layout, as in ddrive.ddpg.networks: a network of one member is one flat float32 row,
   its layers W_l [in, out] (row-major) then b_l [out], one after another. Hidden widths are
   multiples of 16 (at most MAXW); the input layer may have any width and the output
   layer at most 16 units.

   Built with -mavx512f -mfma -ffp-contract=off: every fused multiply-add is written out,
   so one binary gives the same numbers on every AVX-512 machine with the same C library
   (tanhf). */

#include <immintrin.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAXW 64    /* widest layer */
#define MAXL 8     /* most layers per network */
#define MAXOUT 16  /* widest output layer */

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
        const __m512 zero = _mm512_setzero_ps();                                                   \
        __m512 bias[V];                                                                            \
        for (int v = 0; v < V; v++) bias[v] = b ? _mm512_loadu_ps(b + 16 * v) : zero;             \
        int r = 0;                                                                                 \
        for (; r + R <= B; r += R) {                                                               \
            __m512 acc[R][V];                                                                      \
            for (int k = 0; k < R; k++)                                                            \
                for (int v = 0; v < V; v++) acc[k][v] = bias[v];                                   \
            for (int i = 0; i < in; i++) {                                                         \
                __m512 w[V];                                                                       \
                for (int v = 0; v < V; v++) w[v] = _mm512_loadu_ps(W + i * OUT + 16 * v);          \
                for (int k = 0; k < R; k++) {                                                      \
                    __m512 x = _mm512_set1_ps(h[(r + k) * ldh + i]);                               \
                    for (int v = 0; v < V; v++) acc[k][v] = _mm512_fmadd_ps(x, w[v], acc[k][v]);   \
                }                                                                                  \
            }                                                                                      \
            for (int k = 0; k < R; k++)                                                            \
                for (int v = 0; v < V; v++)                                                        \
                    _mm512_storeu_ps(out + (r + k) * OUT + 16 * v,                                 \
                                     relu ? _mm512_max_ps(zero, acc[k][v]) : acc[k][v]);           \
        }                                                                                          \
        for (; r < B; r++) {                                                                       \
            __m512 acc[V];                                                                         \
            for (int v = 0; v < V; v++) acc[v] = bias[v];                                          \
            for (int i = 0; i < in; i++) {                                                         \
                __m512 x = _mm512_set1_ps(h[r * ldh + i]);                                         \
                for (int v = 0; v < V; v++)                                                        \
                    acc[v] = _mm512_fmadd_ps(x, _mm512_loadu_ps(W + i * OUT + 16 * v), acc[v]);    \
            }                                                                                      \
            for (int v = 0; v < V; v++)                                                            \
                _mm512_storeu_ps(out + r * OUT + 16 * v, relu ? _mm512_max_ps(zero, acc[v]) : acc[v]); \
        }                                                                                          \
    }

/* wgrad_vV: gW[i, :] = sum_r h[r, i] g[r, :] and gb = sum_r g[r, :], OUT = 16 V. */
#define DEFINE_WGRAD(V, R)                                                                          \
    static void wgrad_v##V(int B, int in, const float *h, int ldh, const float *g, float *gW,      \
                           float *gb) {                                                            \
        const int OUT = 16 * V;                                                                    \
        __m512 sum[V];                                                                             \
        for (int v = 0; v < V; v++) sum[v] = _mm512_setzero_ps();                                  \
        for (int r = 0; r < B; r++)                                                                \
            for (int v = 0; v < V; v++) sum[v] = _mm512_add_ps(sum[v], _mm512_loadu_ps(g + r * OUT + 16 * v)); \
        for (int v = 0; v < V; v++) _mm512_storeu_ps(gb + 16 * v, sum[v]);                         \
        int i = 0;                                                                                 \
        for (; i + R <= in; i += R) {                                                              \
            __m512 acc[R][V];                                                                      \
            for (int k = 0; k < R; k++)                                                            \
                for (int v = 0; v < V; v++) acc[k][v] = _mm512_setzero_ps();                       \
            for (int r = 0; r < B; r++) {                                                          \
                __m512 gv[V];                                                                      \
                for (int v = 0; v < V; v++) gv[v] = _mm512_loadu_ps(g + r * OUT + 16 * v);         \
                for (int k = 0; k < R; k++) {                                                      \
                    __m512 x = _mm512_set1_ps(h[r * ldh + i + k]);                                 \
                    for (int v = 0; v < V; v++) acc[k][v] = _mm512_fmadd_ps(x, gv[v], acc[k][v]);  \
                }                                                                                  \
            }                                                                                      \
            for (int k = 0; k < R; k++)                                                            \
                for (int v = 0; v < V; v++) _mm512_storeu_ps(gW + (i + k) * OUT + 16 * v, acc[k][v]); \
        }                                                                                          \
        for (; i < in; i++) {                                                                      \
            __m512 acc[V];                                                                         \
            for (int v = 0; v < V; v++) acc[v] = _mm512_setzero_ps();                              \
            for (int r = 0; r < B; r++) {                                                          \
                __m512 x = _mm512_set1_ps(h[r * ldh + i]);                                         \
                for (int v = 0; v < V; v++)                                                        \
                    acc[v] = _mm512_fmadd_ps(x, _mm512_loadu_ps(g + r * OUT + 16 * v), acc[v]);    \
            }                                                                                      \
            for (int v = 0; v < V; v++) _mm512_storeu_ps(gW + i * OUT + 16 * v, acc[v]);           \
        }                                                                                          \
    }

DEFINE_DENSE(1, 8)
DEFINE_DENSE(2, 4)
DEFINE_DENSE(3, 2)
DEFINE_DENSE(4, 2)
DEFINE_WGRAD(1, 8)
DEFINE_WGRAD(2, 4)
DEFINE_WGRAD(3, 2)
DEFINE_WGRAD(4, 2)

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

/* Wt [out, in] = W [in, out]ᵀ */
static void transpose(int in, int out, const float *W, float *Wt) {
    for (int i = 0; i < in; i++)
        for (int j = 0; j < out; j++) Wt[j * in + i] = W[i * out + j];
}

/* sum of x[0..n) with n a multiple of 16 times y, as 16 lanes then a fixed tree */
static inline float dot16(int n, const float *x, const float *y) {
    __m512 acc = _mm512_setzero_ps();
    for (int i = 0; i < n; i += 16) acc = _mm512_fmadd_ps(_mm512_loadu_ps(x + i), _mm512_loadu_ps(y + i), acc);
    return _mm512_reduce_add_ps(acc);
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
            __m512 acc = _mm512_setzero_ps();
            for (int r = 0; r < B; r++)
                acc = _mm512_fmadd_ps(_mm512_set1_ps(g[r * out + j]), _mm512_loadu_ps(h + r * in + i), acc);
            _mm512_storeu_ps(gWt + j * in + i, acc);
        }
    }
    transpose(out, in, gWt, gW);
}

/* gin[r, :] = sum_j g[r, j] Wt[j, :] */
static void narrow_ingrad(int B, int in, int out, const float *g, const float *Wt, float *gin) {
    for (int r = 0; r < B; r++)
        for (int i = 0; i < in; i += 16) {
            __m512 acc = _mm512_setzero_ps();
            for (int j = 0; j < out; j++)
                acc = _mm512_fmadd_ps(_mm512_set1_ps(g[r * out + j]), _mm512_loadu_ps(Wt + j * in + i), acc);
            _mm512_storeu_ps(gin + r * in + i, acc);
        }
}

/* g = 0 where the layer's input (a ReLU output) is not positive, as ReLU's backward */
static void relu_mask(int n, const float *h, float *g) {
    const __m512 zero = _mm512_setzero_ps();
    for (int k = 0; k < n; k += 16) {
        __mmask16 lanes = n - k >= 16 ? 0xFFFF : (__mmask16)((1u << (n - k)) - 1);
        __m512 hv = _mm512_maskz_loadu_ps(lanes, h + k), gv = _mm512_maskz_loadu_ps(lanes, g + k);
        _mm512_mask_storeu_ps(g + k, lanes, _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(hv, zero, _CMP_GT_OQ), gv));
    }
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
   grad (if not NULL), and of the input columns [c0, c1) into gin0 [B, c1 - c0] (if not NULL). */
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
    __m512 acc = _mm512_setzero_ps();
    for (int k = 0; k < n; k += 16) {
        __mmask16 lanes = n - k >= 16 ? 0xFFFF : (__mmask16)((1u << (n - k)) - 1);
        __m512 gv = _mm512_maskz_loadu_ps(lanes, g + k);
        acc = _mm512_fmadd_ps(gv, gv, acc);
    }
    return sqrtf(_mm512_reduce_add_ps(acc));
}

/* Norm clip, Keras Adam (p -= step m / (sqrt(v) + eps), step = lr sqrt(1 - b2^t) / (1 - b1^t))
   and the soft update target += tau (p - target), in one pass. */
static void clip_adam_soft_update(int n, const float *g, float max_norm, float *p, float *m, float *v, float *target,
                                  float beta1, float beta2, float step, float eps, float tau) {
    float scale = max_norm / (norm(n, g) + 1e-6f);
    if (!(scale < 1.0f)) scale = 1.0f;
    const __m512 s = _mm512_set1_ps(scale), b1 = _mm512_set1_ps(beta1), b2 = _mm512_set1_ps(beta2);
    const __m512 c1 = _mm512_set1_ps(1.0f - beta1), c2 = _mm512_set1_ps(1.0f - beta2);
    const __m512 st = _mm512_set1_ps(step), ep = _mm512_set1_ps(eps), ta = _mm512_set1_ps(tau);
    for (int k = 0; k < n; k += 16) {
        __mmask16 lanes = n - k >= 16 ? 0xFFFF : (__mmask16)((1u << (n - k)) - 1);
        __m512 gv = _mm512_mul_ps(_mm512_maskz_loadu_ps(lanes, g + k), s);
        __m512 mv = _mm512_fmadd_ps(b1, _mm512_maskz_loadu_ps(lanes, m + k), _mm512_mul_ps(c1, gv));
        __m512 vv = _mm512_fmadd_ps(b2, _mm512_maskz_loadu_ps(lanes, v + k), _mm512_mul_ps(c2, _mm512_mul_ps(gv, gv)));
        __m512 pv = _mm512_sub_ps(_mm512_maskz_loadu_ps(lanes, p + k),
                                  _mm512_div_ps(_mm512_mul_ps(st, mv), _mm512_add_ps(_mm512_sqrt_ps(vv), ep)));
        __m512 tv = _mm512_maskz_loadu_ps(lanes, target + k);
        tv = _mm512_fmadd_ps(ta, _mm512_sub_ps(pv, tv), tv);
        _mm512_mask_storeu_ps(m + k, lanes, mv);
        _mm512_mask_storeu_ps(v + k, lanes, vv);
        _mm512_mask_storeu_ps(p + k, lanes, pv);
        _mm512_mask_storeu_ps(target + k, lanes, tv);
    }
}

/* ---- the update -------------------------------------------------------------------------- */

/* The kernel's one argument; ddrive.ddpg.native.UpdateArgs declares the same fields in the
   same order. Networks hold one member per row, *_stride floats apart; per-member settings
   are [P] (scale [P, A]); the gradient outputs may be NULL. */
typedef struct {
    int P, B, F, A;                            /* members, minibatch, feature and action widths */
    int actor_layers;
    const int *actor_sizes;                    /* actor_layers + 1 widths */
    int critic_layers;
    const int *critic_sizes;
    const float *obs, *action, *reward, *next_obs, *done;   /* [P, B, k] */
    float *actor, *actor_target, *actor_m, *actor_v;
    long actor_stride;
    float *critic, *critic_target, *critic_m, *critic_v;
    long critic_stride;
    const float *gamma, *tau, *clip, *scale;
    const unsigned char *bounded;
    float beta1, beta2;
    float actor_step, critic_step;             /* lr sqrt(1 - b2^t) / (1 - b1^t) of each network */
    float eps;
    float *critic_loss, *actor_loss;           /* [P] */
    float *critic_grad_out, *actor_grad_out;   /* unclipped gradients, rows as the networks, or NULL */
} UpdateArgs;

static float head(float z, float scale, int bounded) { return bounded ? scale * tanhf(z) : z; }
static float head_backward(float z, float grad, float scale, int bounded) {
    if (!bounded) return grad;
    float t = tanhf(z);
    return grad * scale * (1.0f - t * t);
}

/* Returns 0, or -1 if a scratch buffer could not be allocated. */
int ddpg_update(const UpdateArgs *args) {
    const int P = args->P, B = args->B, F = args->F, A = args->A;
    const float *obs = args->obs, *action = args->action, *reward = args->reward, *next_obs = args->next_obs, *done = args->done;
    float *actor = args->actor, *actor_target = args->actor_target, *actor_m = args->actor_m, *actor_v = args->actor_v;
    float *critic = args->critic, *critic_target = args->critic_target, *critic_m = args->critic_m, *critic_v = args->critic_v;
    const long actor_stride = args->actor_stride, critic_stride = args->critic_stride;
    const float *gamma = args->gamma, *tau = args->tau, *clip = args->clip, *scale = args->scale;
    const unsigned char *bounded = args->bounded;
    const float beta1 = args->beta1, beta2 = args->beta2, actor_step = args->actor_step, critic_step = args->critic_step, eps = args->eps;
    float *critic_loss = args->critic_loss, *actor_loss = args->actor_loss;
    float *critic_grad_out = args->critic_grad_out, *actor_grad_out = args->actor_grad_out;
    Net an, cn;
    net_init(&an, args->actor_layers, args->actor_sizes);
    net_init(&cn, args->critic_layers, args->critic_sizes);
    const int CI = F + A; /* the critic's input: state features and action */
    const int act_size = B * MAXW;
    float *mem = malloc(sizeof(float) * ((size_t)(2 * MAXL + 8) * act_size + 2 * B * MAXW + MAXW * MAXW +
                                         an.n_weights + cn.n_weights + 16));
    if (!mem) return -1;
    float *a_acts[MAXL], *c_acts[MAXL], *cursor = mem;
    for (int l = 0; l < MAXL; l++) { a_acts[l] = cursor; cursor += act_size; }
    for (int l = 0; l < MAXL; l++) { c_acts[l] = cursor; cursor += act_size; }
    float *z = cursor; cursor += act_size;             /* actor output [B, A] */
    float *q = cursor; cursor += act_size;             /* critic output [B] */
    float *g_out = cursor; cursor += act_size;
    float *g_action = cursor; cursor += act_size;      /* [B, A] */
    float *y = cursor; cursor += act_size;             /* critic target [B] */
    cursor += 3 * act_size;
    float *scratch = cursor; cursor += 2 * B * MAXW + MAXW * MAXW;
    float *a_grad = cursor; cursor += an.n_weights;
    float *c_grad = cursor;

    for (int p = 0; p < P; p++) {
        const float *o = obs + (long)p * B * F, *a = action + (long)p * B * A, *rw = reward + (long)p * B;
        const float *no = next_obs + (long)p * B * F, *dn = done + (long)p * B;
        const float *sc = scale + p * A;
        const int bd = bounded[p];
        float *ar = actor + p * actor_stride, *atr = actor_target + p * actor_stride;
        float *cr = critic + p * critic_stride, *ctr = critic_target + p * critic_stride;

        /* critic target: y = r + gamma (1 - done) Q'(s', mu'(s')) */
        memcpy(a_acts[0], no, sizeof(float) * B * F);
        forward(&an, atr, a_acts, B, z, scratch);
        for (int r = 0; r < B; r++) {
            memcpy(c_acts[0] + r * CI, no + r * F, sizeof(float) * F);
            for (int j = 0; j < A; j++) c_acts[0][r * CI + F + j] = head(z[r * A + j], sc[j], bd);
        }
        forward(&cn, ctr, c_acts, B, q, scratch);
        for (int r = 0; r < B; r++) y[r] = rw[r] + gamma[p] * (1.0f - dn[r]) * q[r];

        /* critic: minimise 0.5 mean((y - Q(s, a))^2) */
        for (int r = 0; r < B; r++) {
            memcpy(c_acts[0] + r * CI, o + r * F, sizeof(float) * F);
            memcpy(c_acts[0] + r * CI + F, a + r * A, sizeof(float) * A);
        }
        forward(&cn, cr, c_acts, B, q, scratch);
        float loss = 0.0f;
        for (int r = 0; r < B; r++) {
            float e = q[r] - y[r];
            loss += e * e;
            g_out[r] = e / (float)B;
        }
        critic_loss[p] = 0.5f * loss / (float)B;
        memset(c_grad, 0, sizeof(float) * cn.n_weights);
        backward(&cn, cr, c_acts, B, g_out, c_grad, 0, 0, NULL, scratch);
        if (critic_grad_out) memcpy(critic_grad_out + p * critic_stride, c_grad, sizeof(float) * cn.n_weights);
        clip_adam_soft_update(cn.n_weights, c_grad, clip[p], cr, critic_m + p * critic_stride, critic_v + p * critic_stride,
                              ctr, beta1, beta2, critic_step, eps, tau[p]);

        /* actor: maximise mean Q(s, mu(s)) under the updated critic */
        memcpy(a_acts[0], o, sizeof(float) * B * F);
        forward(&an, ar, a_acts, B, z, scratch);
        for (int r = 0; r < B; r++)
            for (int j = 0; j < A; j++) c_acts[0][r * CI + F + j] = head(z[r * A + j], sc[j], bd);
        forward(&cn, cr, c_acts, B, q, scratch);
        float q_sum = 0.0f;
        for (int r = 0; r < B; r++) {
            q_sum += q[r];
            g_out[r] = -1.0f / (float)B;
        }
        actor_loss[p] = -q_sum / (float)B;
        backward(&cn, cr, c_acts, B, g_out, NULL, F, F + A, g_action, scratch);
        for (int r = 0; r < B; r++)
            for (int j = 0; j < A; j++) g_action[r * A + j] = head_backward(z[r * A + j], g_action[r * A + j], sc[j], bd);
        memset(a_grad, 0, sizeof(float) * an.n_weights);
        backward(&an, ar, a_acts, B, g_action, a_grad, 0, 0, NULL, scratch);
        if (actor_grad_out) memcpy(actor_grad_out + p * actor_stride, a_grad, sizeof(float) * an.n_weights);
        clip_adam_soft_update(an.n_weights, a_grad, clip[p], ar, actor_m + p * actor_stride, actor_v + p * actor_stride,
                              atr, beta1, beta2, actor_step, eps, tau[p]);
    }
    free(mem);
    return 0;
}

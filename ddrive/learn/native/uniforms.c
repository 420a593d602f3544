/* ddrive.rng.numpy_uniform_blocks in C: the counter-based draws of many streams, with NumPy's bits.

   Draw i of a stream with key k is mix64(k + i·φ) (SplitMix64's finaliser, uint64 arithmetic
   that wraps as NumPy's does), and its uniform is the top 53 bits times 2⁻⁵³, which is exact.
   So this gives exactly the NumPy function's numbers, eight times as fast; ddrive.learn.native.
   uniforms compares the two on a probe before the engine uses it. */

#include <stdint.h>

static inline uint64_t mix64(uint64_t z) {
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

/* out [count, n_keys, n]: out[c, k, j] = draw (first + c)·n + j + 1 of stream k, as a uniform in [0, 1) */
void ddrive_uniform_blocks(const uint64_t *keys, int n_keys, uint64_t first, int count, int n, double *out) {
    const uint64_t golden = 0x9E3779B97F4A7C15ULL;
    for (int c = 0; c < count; c++)
        for (int k = 0; k < n_keys; k++) {
            const uint64_t base = keys[k] + ((first + (uint64_t)c) * (uint64_t)n + 1) * golden;
            double *dst = out + ((long)c * n_keys + k) * n;
            for (int j = 0; j < n; j++) dst[j] = (double)(mix64(base + (uint64_t)j * golden) >> 11) * (1.0 / 9007199254740992.0);
        }
}

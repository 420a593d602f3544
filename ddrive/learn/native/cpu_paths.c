/* Which vector paths of ddpg_update.c this CPU can run, built with no instruction-set flags so
   it runs on any CPU: bit 1 FMA (with AVX), bit 2 AVX2 with FMA, bit 4 AVX-512F with FMA.
   Other architectures answer 0; their generic path needs nothing more. */

int ddrive_cpu_paths(void) {
    int paths = 0;
#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
    __builtin_cpu_init();
    if (__builtin_cpu_supports("fma")) paths |= 1;
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) paths |= 2;
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("fma")) paths |= 4;
#endif
    return paths;
}

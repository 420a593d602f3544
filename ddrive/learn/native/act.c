/* The actor's action for one observation per member, as the torch engine computes it.

   PopulationTrainer.act runs the actor on one observation of each member every step. In torch
   that is a dozen small calls; here it is one. It must give torch's bits, because the action
   it feeds is stored in the replay memory and in the run's results. For a product of one row
   h [1, in] and W [in, out] with in·out < 400, torch's bmm runs its plain loop
   (baddbmm_cpu_kernel): each output is acc = 0, acc += h[k]·W[k, j] for k in order, in
   float32, with the product rounded before the sum. Then the bias is added (add_), and
   hidden layers go through ReLU (NaN stays NaN). This file does exactly that, built with
   -ffp-contract=off so no product is fused into its sum. ddrive.learn.native.act checks it
   against torch on the population's own networks before it is used.

   Layout, as in ddrive.learn.networks: a member's network is one flat float32 row, W_l [in, out]
   (row-major) then b_l [out] per layer. */

#define MAXW 64

/* z [P, sizes[layers]]: the actor's linear output for the observations obs [P, sizes[0]],
   each rounded from float64 to float32 first (as NumPy's astype). Returns 0, or -1 if a layer
   is wider than MAXW. */
int ddrive_act(int P, int layers, const int *sizes, const float *rows, long stride, const double *obs, float *z) {
    float h[2][MAXW];
    for (int l = 0; l <= layers; l++)
        if (sizes[l] > MAXW) return -1;
    for (int p = 0; p < P; p++) {
        const float *W = rows + p * stride;
        int in = sizes[0], cur = 0;
        for (int k = 0; k < in; k++) h[0][k] = (float)obs[(long)p * in + k];
        for (int l = 0; l < layers; l++) {
            const int out = sizes[l + 1], last = l == layers - 1;
            const float *b = W + in * out;
            float *dst = last ? z + (long)p * out : h[1 - cur];
            for (int j = 0; j < out; j++) {
                float acc = 0.0f;
                for (int k = 0; k < in; k++) acc += h[cur][k] * W[k * out + j];
                float v = acc + b[j];
                dst[j] = last || v > 0.0f || v != v ? v : 0.0f;
            }
            W = b + out;
            in = out;
            cur = 1 - cur;
        }
    }
    return 0;
}

/* Simulate the robot in C with an exported ddrive actor: no runtime, no allocation.
 *   ddrive export RUN --format c && make -C examples/c_controller DDRIVE_C=$PWD/artifacts/exports/RUN/c
 *   ./examples/c_controller/controller 0.5 -0.8 0.6      # start state theta x y
 * Calls the actor once per control period (DDRIVE_CONTROL_STEPS steps of DDRIVE_DT) and holds
 * its action in between, as in training; an actor with last-action inputs gets the actions it
 * returned at its last calls. Prints the state every 100 steps and whether the robot parked. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "ddrive_actor.h"

#ifdef DDRIVE_INPUT_DIM /* the actor also takes its last actions: keep them beside the state */
static float input[DDRIVE_INPUT_DIM];
static void act(const float q[3], float u[2])
{
    int i;
    for (i = 0; i < 3; ++i) {
        input[i] = q[i];
    }
    ddrive_actor(input, u);
    for (i = DDRIVE_INPUT_DIM - 1; i >= 5; --i) { /* shift the older actions back, newest first */
        input[i] = input[i - 2];
    }
    input[3] = u[0];
    input[4] = u[1];
}
#else
static void act(const float q[3], float u[2]) { ddrive_actor(q, u); }
#endif

#ifndef DDRIVE_MAX_EPISODE_STEPS
#define DDRIVE_MAX_EPISODE_STEPS 800 /* the paper's robot: 4 s */
#endif

int main(int argc, char **argv)
{
    float q[3] = {0.5f, -0.8f, 0.6f};
    float u[2];
    int k, i;
    for (i = 0; i < 3 && i + 1 < argc; ++i) {
        q[i] = (float)atof(argv[i + 1]);
    }
    for (k = 0; k <= DDRIVE_MAX_EPISODE_STEPS; ++k) {
        double omega, v;
        if (k % 100 == 0) {
            printf("k=%3d  theta=% .4f  x=% .4f  y=% .4f\n", k, q[0], q[1], q[2]);
        }
        if (fabsf(q[1]) >= 2.5f || fabsf(q[2]) >= 2.5f) {
            printf("left the world at step %d\n", k);
            return 1;
        }
        if (k % DDRIVE_CONTROL_STEPS == 0) {
            act(q, u);
        }
#if DDRIVE_INPUT_IS_U
        omega = u[0];
        v = u[1];
#else /* U = J * Omega with J = [[r/b, -r/b], [r/2, r/2]] */
        omega = DDRIVE_WHEEL_RADIUS / DDRIVE_HALF_TRACK * (u[0] - u[1]);
        v = DDRIVE_WHEEL_RADIUS / 2.0 * (u[0] + u[1]);
#endif
        {
            double theta = q[0] + DDRIVE_DT * omega;
            q[1] = (float)(q[1] + DDRIVE_DT * cos(q[0]) * v);
            q[2] = (float)(q[2] + DDRIVE_DT * sin(q[0]) * v);
            theta = fmod(theta + M_PI, 2.0 * M_PI);
            q[0] = (float)((theta < 0 ? theta + 2.0 * M_PI : theta) - M_PI);
        }
    }
    printf("final distance %.4f m, heading error %.4f rad\n", sqrt(q[1] * q[1] + q[2] * q[2]), fabs(q[0]));
    return 0;
}

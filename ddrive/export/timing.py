"""What one decision costs on this CPU: a policy callable, an ONNX model, or a C export.

Each figure is the wall time of one call, at batch 1 (the control loop of one robot) and at a
batch of many states (a suite's tests at once, per call). The C export is timed inside a compiled
loop (``gcc -O2``), so its figures exclude Python and process overhead; the others include the
Python call, as a deployment in Python pays it.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ddrive.errors import ConfigError
from ddrive.export.c_format import CFLAGS

C_HARNESS = r"""
#include <stdio.h>
#include <time.h>
#include "ddrive_actor.h"
#ifndef DDRIVE_INPUT_DIM
#define DDRIVE_INPUT_DIM DDRIVE_STATE_DIM
#endif
#define BATCH %(batch)d
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
static float inputs[BATCH][DDRIVE_INPUT_DIM], actions[BATCH][2];
int main(void)
{
    volatile float sink = 0.0f;
    int i, j, r, n = 20000, rounds = 20;
    double t0, single, batch;
    for (i = 0; i < BATCH; ++i) for (j = 0; j < DDRIVE_INPUT_DIM; ++j) inputs[i][j] = 0.001f * (float)((i * 7 + j * 13) %% 1000) - 0.5f;
    t0 = now();
    for (r = 0; r < n; ++r) { ddrive_actor(inputs[r %% BATCH], actions[0]); sink += actions[0][0]; }
    single = (now() - t0) / n;
    t0 = now();
    for (r = 0; r < rounds; ++r) { for (i = 0; i < BATCH; ++i) ddrive_actor(inputs[i], actions[i]); sink += actions[7 %% BATCH][1]; }
    batch = (now() - t0) / rounds;
    printf("%%.9g %%.9g %%g\n", single, batch, (double)sink);
    return 0;
}
"""


def seconds_per_call(call: Callable[[], object], minimum_seconds: float = 0.2, minimum_calls: int = 3) -> float:
    """The mean wall time of ``call`` after one warm-up call, over at least ``minimum_calls`` calls
    and ``minimum_seconds``."""
    call()
    calls, start = 0, time.perf_counter()
    while calls < minimum_calls or time.perf_counter() - start < minimum_seconds:
        call()
        calls += 1
    return (time.perf_counter() - start) / calls


def c_export_seconds(c_folder: Path, batch: int) -> tuple[float, float]:
    """(seconds per call at batch 1, seconds per call of ``batch`` inputs) of the C export in
    ``c_folder`` (``ddrive_actor.h``, ``ddrive_actor.c``), compiled here with gcc."""
    source = Path(c_folder) / "ddrive_actor.c"
    if not source.is_file():
        raise ConfigError(f"{c_folder} holds no C export (ddrive_actor.c)")
    with tempfile.TemporaryDirectory(prefix="ddrive-timing-") as folder:
        harness, binary = Path(folder) / "harness.c", Path(folder) / "harness"
        harness.write_text(C_HARNESS % {"batch": batch})
        command = ["gcc", *CFLAGS, "-D_POSIX_C_SOURCE=199309L", f"-I{c_folder}", "-o", str(binary), str(harness), str(source), "-lm"]
        try:
            subprocess.run(command, check=True, capture_output=True, text=True)
        except FileNotFoundError:
            raise ConfigError("timing the C export needs gcc on the PATH") from None
        except subprocess.CalledProcessError as error:
            raise ConfigError(f"the C export in {c_folder} does not compile: {error.stderr.strip()[:300]}") from None
        single, many, _ = (float(v) for v in subprocess.run([str(binary)], capture_output=True, text=True, check=True).stdout.split())
    return single, many


def policy_seconds(make: Callable[[], Callable[[np.ndarray], np.ndarray]], states: np.ndarray) -> float:
    """Seconds per call of a fresh policy from ``make()`` on ``states`` (n, 3), one decision each
    (a controller with memory keeps it from call to call, as in a rollout)."""
    policy = make()
    return seconds_per_call(lambda: policy(states))


def onnx_seconds(model: bytes, states: np.ndarray, last_actions: int) -> float:
    """Seconds per call of an ONNX actor (ddrive's contract) on ``states`` (n, 3), in onnxruntime
    on one thread, with zeros for its last actions."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name
    inputs = np.concatenate([states, np.zeros((len(states), 2 * last_actions))], axis=1).astype(np.float32)
    return seconds_per_call(lambda: session.run(None, {name: inputs}))

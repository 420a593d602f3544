"""Inference latency of an exported actor: torch eager, TorchScript, onnxruntime and compiled C, in one run.

    python bench/inference_latency.py

Trains a short run (U, c8) into a temporary store, exports every format, and times each on
one state per call (the control-loop case) and on a batch of 1,024 states. The C figures
are timed inside a compiled loop, so they exclude process overhead.
"""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ddrive.export.actor import DeployableActor
from ddrive.export.c_format import CFLAGS
from ddrive.export.exporter import export_run
from ddrive.export.onnx_format import OnnxPolicy
from ddrive.export.torchscript_format import TorchScriptPolicy, build_module
from ddrive.learn.config import TrainConfig
from ddrive.pipeline import RunRecord, TrainOptions, load_actor, train
from ddrive.store.files import Store

C_BENCH = r"""
#include <stdio.h>
#include <time.h>
#include "ddrive_actor.h"
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
int main(void)
{
    static float states[1024][3], actions[1024][2];
    volatile float sink = 0.0f;
    int i, r, n = 200000;
    double t0, single, batch;
    for (i = 0; i < 1024; ++i) { states[i][0] = 0.001f * i; states[i][1] = 0.5f - 0.001f * i; states[i][2] = 0.3f; }
    t0 = now();
    for (r = 0; r < n; ++r) { ddrive_actor(states[r & 1023], actions[0]); sink += actions[0][0]; }
    single = (now() - t0) / n;
    t0 = now();
    for (r = 0; r < 200; ++r) { for (i = 0; i < 1024; ++i) ddrive_actor(states[i], actions[i]); sink += actions[7][1]; }
    batch = (now() - t0) / 200;
    printf("%.9g %.9g %g\n", single, batch, (double)sink);
    return 0;
}
"""


def per_call(fn, n: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def main() -> None:
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        store = Store(folder)
        run = train(TrainConfig(steps=400), store, TrainOptions(checkpoint_every=10_000))
        out = Path(folder) / "export"
        export_run(run.run_id, store, ["all"], out)
        record = RunRecord.read(run.path)
        actor = DeployableActor.from_arrays(run.run_id, record.train_config, load_actor(run.path, record))
        one = np.array([[0.3, -0.5, 0.4]], dtype=np.float32)
        batch = np.random.default_rng(0).uniform(-1, 1, (1024, 3)).astype(np.float32)
        eager = build_module(actor)
        rows = []
        with torch.no_grad():
            t_one, t_batch = torch.from_numpy(one), torch.from_numpy(batch)
            rows.append(("torch eager", per_call(lambda: eager(t_one), 5000), per_call(lambda: eager(t_batch), 500)))
            script = TorchScriptPolicy((out / "actor.torchscript.pt").read_bytes()).module
            rows.append(("TorchScript", per_call(lambda: script(t_one), 5000), per_call(lambda: script(t_batch), 500)))
        session = OnnxPolicy((out / "actor.onnx").read_bytes()).session
        rows.append(("onnxruntime", per_call(lambda: session.run(["action"], {"state": one}), 5000), per_call(lambda: session.run(["action"], {"state": batch}), 500)))
        (Path(folder) / "bench.c").write_text(C_BENCH)
        binary = Path(folder) / "bench"
        subprocess.run(["gcc", *CFLAGS, "-D_POSIX_C_SOURCE=199309L", f"-I{out / 'c'}", "-o", str(binary), str(Path(folder) / "bench.c"), str(out / "c" / "ddrive_actor.c"), "-lm"], check=True)
        single, batch_time, _ = (float(v) for v in subprocess.run([str(binary)], capture_output=True, text=True, check=True).stdout.split())
        rows.append(("C (gcc -O2)", single, batch_time))
    print(f"{'runtime':<14} {'1 state / call':>16} {'batch 1024':>14} {'states/s at 1024':>18}")
    for name, t_one_call, t_batch_call in rows:
        print(f"{name:<14} {t_one_call * 1e6:13.2f} µs {t_batch_call * 1e6:11.1f} µs {1024 / t_batch_call:18,.0f}")
    print("targets: C at most 1 µs per call, onnxruntime at most 20 µs per call")


if __name__ == "__main__":
    main()

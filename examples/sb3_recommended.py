"""Stable-Baselines3's TD3 on the recommended recipe's environment, judged by ``ddrive eval`` on the same suites.

    python examples/sb3_recommended.py --out docs/results/sb3-recommended --store STORE           # 3 seeds, 160,000 steps each
    python examples/sb3_recommended.py --out /tmp/sb3rec --steps 5000 --seeds 1 --tests 50        # a quick look
    python examples/sb3_recommended.py --out docs/results/sb3-recommended --from-results         # README.md from results.json alone

The environment is ``gym.make("ddrive/DiffDrive-v0", recipe="recommended", …)`` through
``ddrive.integrations.sb3.SB3VecEnv``: the robot ddrive trains the recommended recipe on (U, c8,
δ = 1.0), with its latency of 0–100 ms drawn per episode, its last 2 actions in the observation,
its 50 ms control period and its reward scale 0.1, from the same objects (``ddrive.learn.recipe_env``).
The learner is SB3's TD3 with the recipe's learner settings where SB3 has them: actor 16×3 and
critic 32×3 (ReLU), Adam 1e-3, batch 32, replay 100,000, 100 warm-up steps, τ = 0.001, γ = 0.99,
policy delay 2, target noise 0.2 clipped at 0.5, and Gaussian exploration noise of 0.3 of each
action's limit annealed to a floor of 0.2 of itself over 8,000 steps. SB3 keeps its own
defaults elsewhere (Adam ε, no gradient clipping).

Each SB3 actor is written as an ONNX model in ddrive's contract (``ddrive.export``), committed
beside the results, and judged by ``ddrive eval --model MODEL --suite robustness --delta 1.0``;
ddrive's own recommended runs of the same seeds (``ddrive sweep --recipes recommended``, native
engine) by ``ddrive eval RUN… --suite robustness``: the same 11 scenarios, start states, noise and
latencies. ``results.json`` keeps every seed's figures; ``README.md`` the table.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DELTA = 1.0
INPUT = "U"
SUITE = "robustness"


def sb3_model_path(out: Path, seed: int) -> Path:
    return out / f"sb3-td3-{INPUT}-s{seed}.onnx"


def train_sb3(seed: int, steps: int, out: str) -> float:
    """Train SB3's TD3 on the recommended recipe's environment; write its actor as a ddrive ONNX model. Returns the seconds it took."""
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import ActionNoise

    from ddrive.export.actor import DeployableActor
    from ddrive.export.onnx_format import to_bytes
    from ddrive.integrations.sb3 import SB3VecEnv
    from ddrive.learn.noise import annealed_sigma

    torch.set_num_threads(1)
    env = SB3VecEnv(num_envs=1, seed=seed, recipe="recommended", input_type=INPUT, delta=DELTA, normalize_actions=True)
    config = env.env.recipe
    floor, anneal = 0.2, 8000  # the recipe's noise: relnoise σ = 0.3 of each limit, floor and anneal switches

    class AnnealedRelativeNoise(ActionNoise):
        """σ = 0.3 of each limit, i.e. 0.3 in SB3's normalised action space, annealed as ddrive anneals it."""

        def __init__(self) -> None:
            super().__init__()
            self.calls, self.gen = 0, np.random.default_rng(seed)

        def __call__(self) -> np.ndarray:
            sigma = annealed_sigma(np.full(2, 0.3), np.full(2, anneal), self.calls, floor)
            self.calls += 1
            return sigma * self.gen.standard_normal(2)

        def reset(self) -> None:
            pass

    model = TD3(
        "MlpPolicy", env, learning_rate=1e-3, buffer_size=100_000, learning_starts=100, batch_size=32, tau=0.001, gamma=0.99,
        train_freq=1, gradient_steps=1, action_noise=AnnealedRelativeNoise(), policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
        policy_kwargs={"net_arch": {"pi": [16, 16, 16], "qf": [32, 32, 32]}}, seed=seed, device="cpu", verbose=0,
    )
    started = time.perf_counter()
    model.learn(steps)
    seconds = time.perf_counter() - started
    # SB3's actor: Linear–ReLU ×3, Linear, tanh; scaled to the limits by the environment: ddrive's bounded head
    linears = [m for m in model.actor.mu if isinstance(m, torch.nn.Linear)]
    arrays = {}
    for i, layer in enumerate(linears):
        arrays[f"l{i}.weight"] = layer.weight.detach().numpy().T.astype(np.float32)
        arrays[f"l{i}.bias"] = layer.bias.detach().numpy().astype(np.float32)
    from dataclasses import replace

    actor = DeployableActor.from_arrays(f"sb3-td3-{INPUT}-s{seed}", replace(config, seed=seed), arrays)
    import stable_baselines3

    path = sb3_model_path(Path(out), seed)
    path.write_bytes(to_bytes(actor, {"trained_by": f"stable-baselines3 {stable_baselines3.__version__} TD3, examples/sb3_recommended.py", "steps": str(steps)}))
    check_parity(model, path, config)
    return seconds


def check_parity(model, path: Path, config) -> None:
    """The ONNX model gives SB3's own actions (its deterministic predict, scaled to the limits) on random observations."""
    from ddrive.export.onnx_format import OnnxPolicy

    gen = np.random.default_rng(0)
    limits = config.robot.action_limits(config.input_type)
    obs = np.column_stack([gen.uniform(-3, 3, 500), gen.uniform(-2, 2, (500, 2)), gen.uniform(-1, 1, (500, 4))]).astype(np.float32)
    theirs = model.predict(obs, deterministic=True)[0] * limits
    physical = obs.copy().astype(np.float64)
    physical[:, 3:] *= np.tile(limits.astype(np.float32), 2)  # the model takes its last actions in physical units
    ours = OnnxPolicy(path.read_bytes())(physical)
    assert np.allclose(ours, theirs, rtol=1e-4, atol=1e-4), float(np.abs(ours - theirs).max())


def _ddrive(*args: str) -> dict:
    """Run a ddrive command as a user would, and read its --json output."""
    done = subprocess.run([sys.executable, "-m", "ddrive", *args, "--json"], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"ddrive {' '.join(args)} failed ({done.returncode}): {done.stderr.strip()[-500:]}")
    return json.loads(done.stdout)


def ddrive_runs(store: Path, seeds: int, steps: int) -> list[str]:
    """ddrive's recommended runs of the same seeds (trained if the store lacks them)."""
    args = ["sweep", "--recipes", "recommended", "--inputs", INPUT, "--noises", "gaussian", "--deltas", str(DELTA), "--seeds", str(seeds), "--engine", "native", "--store", str(store)]
    if steps != 160_000:
        args += ["--steps", str(steps)]
    done = subprocess.run([sys.executable, "-m", "ddrive", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"ddrive sweep failed ({done.returncode}): {done.stderr.strip()[-500:]}")
    from ddrive.sweep.grid import SweepSpec

    spec = SweepSpec(inputs=(INPUT,), costs=("c8",), noises=("gaussian",), deltas=(DELTA,), seeds=seeds, steps=steps, recipes=("recommended",), overrides={"engine": "native"})
    return [c.run_id for c in spec.configs()]


def t_interval(values: list[float]) -> tuple[float, float, float]:
    """The mean over seeds and its 95 % Student-t interval (ddrive's seed-level interval)."""
    from ddrive.evaluate.stats import unit_interval

    mean, (low, high) = unit_interval(np.asarray(values, dtype=float))
    return float(mean), float(low), float(high)


def write_readme(out: Path, result: dict, command: str) -> None:
    rows = []
    for name in result["scenarios"]:
        cells = []
        for who in ("ddrive", "sb3"):
            mean, low, high = t_interval([seed[name]["success_rate"] for seed in result[who]])
            j = float(np.mean([seed[name]["mean_J_xy"] for seed in result[who]]))
            cells.append(f"{100 * mean:.1f} [{100 * max(low, 0):.1f}, {100 * min(high, 1):.1f}] · {j:.3g}")
        rows.append(f"| {name} | {cells[0]} | {cells[1]} |")
    text = f"""# Stable-Baselines3's TD3 on the recommended recipe's environment

Generated by `{command}` ({result['steps']:,} steps per run, {len(result['sb3'])} seeds each, U, c8, δ = {DELTA};
SB3's runs took {result['sb3_seconds'] / max(len(result['sb3']), 1) / 60:.0f} min each, trained side by side on 2 shared cores).
`python examples/sb3_recommended.py --out {result['out']} --from-results` rebuilds this page from `results.json` alone.

The environment is `gym.make("ddrive/DiffDrive-v0", recipe="recommended", input_type="U", delta=1.0)`, the
one ddrive trains the recipe in (latency 0–100 ms per episode, the last 2 actions observed, a 50 ms
control period, rewards × 0.1; `tests/test_gym_recipe.py` replays a ddrive run's transitions through it
bit for bit). SB3's TD3 learns on it with the recipe's learner settings where SB3 has them; see
`examples/sb3_recommended.py`. Both are judged by `ddrive eval --suite {SUITE}` ({result['tests']} tests per
scenario, the same start states, noise and latencies): SB3's actors as the committed ONNX models
(`ddrive eval --model sb3-td3-U-s0.onnx --suite robustness --delta 1.0` rebuilds a row), ddrive's
runs (`ddrive sweep --recipes recommended --inputs U --noises gaussian --deltas 1.0 --seeds {len(result['ddrive'])} --engine native`,
`ddrive eval RUN… --suite robustness`) from the store.

Success rate in % with its 95 % t-interval over the seeds, then the mean J̄_xy (m²) of the seeds:

| scenario | ddrive, recommended recipe | SB3 TD3, same environment |
|---|---|---|
{chr(10).join(rows)}

With {len(result['sb3'])} seeds the intervals are wide: this shows that another library trains on the
recipe's environment and that ddrive judges its policy like its own; it does not rank the two
learners. Every seed's figures are in `results.json`.
"""
    (out / "README.md").write_text(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for the ONNX models, results.json and README.md")
    parser.add_argument("--store", type=Path, default=None, help="ddrive store of the recommended runs (default: <out>/ddrive-store)")
    parser.add_argument("--steps", type=int, default=160_000, help="training steps (control periods) per run, both learners")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0…N−1 of each learner")
    parser.add_argument("--tests", type=int, default=1000, help="tests per scenario of the suite")
    parser.add_argument("--jobs", type=int, default=3, help="SB3 runs trained at once")
    parser.add_argument("--from-results", action="store_true", help="rebuild README.md from <out>/results.json alone: no training, no evaluation")
    args = parser.parse_args()
    if args.from_results:
        result = json.loads((args.out / "results.json").read_text())
        write_readme(args.out, result, result["command"])
        print(f"wrote {args.out / 'README.md'} from {args.out / 'results.json'}")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    earlier = json.loads((args.out / "results.json").read_text()) if (args.out / "results.json").exists() else {}
    todo = [s for s in range(args.seeds) if not sb3_model_path(args.out, s).exists()]
    seconds = 0.0
    if todo:
        with mp.get_context("spawn").Pool(min(args.jobs, len(todo))) as pool:
            seconds = sum(pool.starmap(train_sb3, [(s, args.steps, str(args.out)) for s in todo]))
    store = args.store or args.out / "ddrive-store"
    runs = ddrive_runs(store, args.seeds, args.steps)
    suite = ["--suite", SUITE, "--tests", str(args.tests)]
    ours = _ddrive("eval", *runs, *suite, "--store", str(store))
    per_run = {s["scenario"]: s["per_run"] for s in ours["scenarios"]}
    names = [s["scenario"] for s in ours["scenarios"]]
    command = f"python examples/sb3_recommended.py --out {args.out}" + (" --store STORE" if args.store else "") + (f" --steps {args.steps}" if args.steps != 160_000 else "") + (f" --seeds {args.seeds}" if args.seeds != 3 else "") + (f" --tests {args.tests}" if args.tests != 1000 else "")
    result = {
        "steps": args.steps, "tests": args.tests, "scenarios": names, "ddrive_runs": runs, "command": command, "out": str(args.out),
        "sb3_seconds": seconds if todo else earlier.get("sb3_seconds", seconds),
        "ddrive": [{n: next(r for r in per_run[n] if r["run"] == run) for n in names} for run in runs],
        "sb3": [],
    }
    for seed in range(args.seeds):
        theirs = _ddrive("eval", "--model", str(sb3_model_path(args.out, seed)), "--delta", str(DELTA), *suite)
        result["sb3"].append({s["scenario"]: s for s in theirs["scenarios"]})
    (args.out / "results.json").write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    write_readme(args.out, result, command)
    print(f"wrote {args.out / 'README.md'} and {args.out / 'results.json'}")


if __name__ == "__main__":
    main()

"""An independent check of ddrive's paper recipe: Stable-Baselines3's DDPG with the paper's settings.

    python examples/sb3_crosscheck.py --out docs/results/sb3-crosscheck
    python examples/sb3_crosscheck.py --out docs/results/sb3-crosscheck --from-results   # generated.md from results.json alone
    python examples/sb3_crosscheck.py --out /tmp/check --steps 20000 --seeds 2            # a quick look

SB3 trains DDPG on ``ddrive/DiffDrive-v0`` (U, δ = 1.0, costs c3 and c8, seeds 0–3, 160,000
steps each) with the paper's hyperparameters: actor 16×3 and critic 32×3, Adam 1e-3, batch 32,
replay 100,000, 100 warm-up steps, τ = 0.001, γ = 0.99, one gradient step per step, and
Gaussian exploration noise of σ = 1 in the action's units annealed linearly to 0 over 800
steps. SB3 adds the noise in its normalised [−1, 1] action space, so σ there is 1/limit of each
component (1/π for ω, 1 for v). ddrive trains the same 8 runs with its paper recipe (torch
engine) in one population. Both are validated on ddrive's 10 validation start states with
ddrive's indicators; the script writes ``results.json`` (every seed's numbers) and
``generated.md`` into ``--out``: the table with 95 % intervals over seeds, Welch's intervals of
ddrive − SB3 over seeds, and the equivalence test (TOST) that "the two agree" needs, with its
margin stated in advance (``EQUIVALENCE_MARGIN``). ``--from-results`` rebuilds generated.md from
results.json alone, without training or validating.

Where SB3's DDPG differs from keras-rl's (which ddrive follows, SPEC §3), SB3 is left at its
defaults, because the point is an independent implementation; README.md lists the differences.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

COSTS = ("c3", "c8")
DELTA = 1.0
ANNEAL_STEPS = 800
EQUIVALENCE_MARGIN = 0.25
"""The two implementations are called equivalent on an indicator only if the 90 % interval of
ddrive − SB3 lies within ± this fraction of ddrive's mean (chosen before looking: a quarter of
the paper recipe's J̄_xy is far less than the factors of 4–20 that separate both from the paper)."""
INDICATOR_NAMES = ("J_xy", "J_q", "J_qk", "J_a")


def train_sb3(cost: str, seed: int, steps: int, out: str, queue) -> None:
    """Train one SB3 DDPG run and save its actor's weights (safetensors) in ``out``."""
    import torch
    from safetensors.torch import save_file
    from stable_baselines3 import DDPG
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import ActionNoise

    from ddrive.integrations.gym_env import DiffDriveEnv

    class AnnealedGaussian(ActionNoise):
        """σ·max(0, 1 − n/800) Gaussian noise, n the calls so far (one per environment step)."""

        def __init__(self, sigma: np.ndarray, anneal_steps: int, seed: int) -> None:
            super().__init__()
            self.sigma, self.anneal_steps, self.calls = sigma, anneal_steps, 0
            self.gen = np.random.default_rng(seed)

        def __call__(self) -> np.ndarray:
            scale = max(0.0, 1.0 - self.calls / self.anneal_steps)
            self.calls += 1
            return self.gen.normal(0.0, 1.0, self.sigma.shape) * self.sigma * scale

    torch.set_num_threads(1)
    env = DiffDriveEnv("U", cost, DELTA)
    limits = np.asarray(env.action_space.high, dtype=np.float64)
    model = DDPG(
        "MlpPolicy", env, learning_rate=1e-3, buffer_size=100_000, learning_starts=100, batch_size=32, tau=0.001, gamma=0.99,
        train_freq=1, gradient_steps=1, action_noise=AnnealedGaussian(1.0 / limits, ANNEAL_STEPS, seed),
        policy_kwargs={"net_arch": {"pi": [16, 16, 16], "qf": [32, 32, 32]}}, seed=seed, device="cpu", verbose=0,
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    start = time.perf_counter()
    model.learn(steps)
    weights = {k: v.detach().contiguous() for k, v in model.policy.actor.state_dict().items()}
    save_file(weights, str(Path(out) / f"sb3-U-{cost}-s{seed}.safetensors"))
    queue.put((cost, seed, time.perf_counter() - start))


class SB3Actor:
    """A saved SB3 actor as a ddrive policy: states (n, 3) → actions (n, 2) in physical units
    (SB3's tanh output in [−1, 1], scaled to the limits as SB3's ``unscale_action`` does)."""

    def __init__(self, path: Path, limits: np.ndarray) -> None:
        from safetensors.torch import load_file

        self.weights = load_file(str(path))
        self.limits = limits
        self.layers = sorted({k.rsplit(".", 1)[0] for k in self.weights}, key=lambda k: int(k.split(".")[1]))

    def __call__(self, states: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            h = torch.from_numpy(np.asarray(states, dtype=np.float32))
            for i, name in enumerate(self.layers):
                h = torch.nn.functional.linear(h, self.weights[f"{name}.weight"], self.weights[f"{name}.bias"])
                h = torch.relu(h) if i < len(self.layers) - 1 else torch.tanh(h)
            return h.double().numpy() * self.limits


def sb3_validations(out: Path, seeds: int) -> dict[str, list]:
    from ddrive.evaluate.indicators import validate
    from ddrive.sim.env import RobotSpec
    from ddrive.sim.model import DEFAULT_PARAMS, InputType

    limits = DEFAULT_PARAMS.action_limits(InputType.U)
    return {cost: [validate(SB3Actor(out / f"sb3-U-{cost}-s{s}.safetensors", limits), RobotSpec("U", cost, DELTA)) for s in range(seeds)] for cost in COSTS}


def ddrive_validations(store_path: Path, steps: int, seeds: int) -> dict[str, list]:
    """ddrive's paper recipe on the same 8 runs, trained here in one population (resumed, or
    skipped where the store has them already)."""
    from ddrive.evaluate.indicators import validate
    from ddrive.learn.config import TrainConfig
    from ddrive.learn.policy import ActorPolicy
    from ddrive.pipeline import train_population
    from ddrive.store.artifacts import trained_actor
    from ddrive.store.files import Store
    from ddrive.store.record import RunRecord

    store = Store(store_path)
    configs = [TrainConfig(input_type="U", cost=cost, delta=DELTA, seed=s, steps=steps) for cost in COSTS for s in range(seeds)]
    train_population(configs, store)
    out: dict[str, list] = {cost: [] for cost in COSTS}
    for config in configs:
        folder = store.run_dir(config.run_id)
        _, arrays = trained_actor(folder, RunRecord.read(folder), "validation")
        out[config.cost].append(validate(ActorPolicy(config, arrays), config.robot_spec))
    return out


def compare(ours: dict[str, list], theirs: dict[str, list]) -> dict:
    """Every seed's success and indicator means, of each implementation and cost."""
    result: dict = {}
    for cost in COSTS:
        a, b = ours[cost], theirs[cost]
        result[cost] = {"per_seed": {
            who: {"success": [v.means()["success_rate"] for v in runs]} | {name: [v.means()[f"mean_{name}"] for v in runs] for name in INDICATOR_NAMES}
            for who, runs in (("ddrive", a), ("sb3", b))
        }}
    return result


def analysis(result: dict) -> dict:
    """From the seeds' numbers alone: each side's mean with its 95 % t-interval over seeds, and per
    indicator ddrive − SB3 with Welch's 95 % interval and p, Holm-corrected over the family of every
    cost and indicator, and TOST at ± EQUIVALENCE_MARGIN of ddrive's mean with the seeds it would need."""
    from ddrive.evaluate.stats import NON_NEGATIVE, difference_of_units, equivalence, holm, rate_interval, unit_interval

    out: dict = {}
    family = []
    for cost in COSTS:
        seeds = result[cost]["per_seed"]
        entry: dict = {"means": {}, "differences": {}}
        for who in ("ddrive", "sb3"):
            rates = seeds[who]["success"]  # 10 validation tests per seed: Wilson's interval of the pooled tests bounds it below
            entry["means"][who] = {"success": rate_interval(rates, round(10 * sum(rates)), 10 * len(rates))}
            entry["means"][who] |= {name: unit_interval(seeds[who][name], bounds=NON_NEGATIVE) for name in INDICATOR_NAMES}
        for name in ("success", *INDICATOR_NAMES):
            a, b = np.asarray(seeds["ddrive"][name]), np.asarray(seeds["sb3"][name])
            at95, at90 = difference_of_units(a, b), difference_of_units(a, b, level=0.90)
            margin = EQUIVALENCE_MARGIN * float(a.mean()) if name != "success" else 0.10
            spread = (a.var(ddof=1) + b.var(ddof=1)) / 2
            needed = int(np.ceil(2 * (1.645 + 1.2816) ** 2 * spread / margin**2)) if margin > 0 and spread > 0 else None  # 80 % power at a true difference of 0
            entry["differences"][name] = {
                "difference": at95.difference, "ci95": list(at95.interval), "p": at95.p_value, "ci90": list(at90.interval),
                "margin": margin, "equivalence": equivalence(at90, margin), "seeds_needed": needed,
            }
            family.append(entry["differences"][name])
        out[cost] = entry
    for d, p in zip(family, holm([d["p"] for d in family]), strict=True):
        d["p_holm"] = float(p)
    return out | {"family": sum(np.isfinite(d["p"]) for d in family)}


def write_readme(out: Path, result: dict, command: str) -> None:
    stats = analysis(result)

    def cell(interval: tuple, name: str) -> str:
        mean, (low, high) = interval
        if name == "success":
            return f"{mean:.0%} [{low:.0%}, {high:.0%}]"
        return f"{mean:.3g} [{low:.3g}, {high:.3g}]"

    names = ("success", *INDICATOR_NAMES)
    lines = [
        "# SB3's DDPG beside ddrive's paper recipe (generated)", "",
        f"Regenerate with `{command}` (training and validating), or from results.json alone with "
        "`python examples/sb3_crosscheck.py --out docs/results/sb3-crosscheck --from-results`. "
        f"U, δ = 1.0, {result['seeds']} seeds × 10 validation tests, {result['steps']:,} steps per run. "
        "Means over seeds with 95 % t-intervals over seeds (the seed is the unit: docs/evaluation.md#intervals).", "",
        "| cost | implementation | success | J̄_xy | J̄_q | J̄_qk | J̄_a |", "|---|---|---|---|---|---|---|",
    ]
    for cost in COSTS:
        for who in ("ddrive", "sb3"):
            lines.append(f"| {cost} | {who} | " + " | ".join(cell(stats[cost]["means"][who][n], n) for n in names) + " |")
    def differences(cell_of) -> list[str]:
        """One row per cost of ddrive − SB3, one cell per indicator."""
        rows = [f"| {cost} | " + " | ".join(cell_of(stats[cost]["differences"][n]) for n in names) + " |" for cost in COSTS]
        return ["| cost | success | J̄_xy | J̄_q | J̄_qk | J̄_a |", "|---|---|---|---|---|---|", *rows]

    lines += ["", f"ddrive − SB3 over seeds: Welch's 95 % interval, and p Holm-corrected over the family of all {stats['family']} differences "
              "(resolved when the corrected p is below 0.05):", ""]
    lines += differences(lambda d: f"{d['difference']:.3g} [{d['ci95'][0]:.3g}, {d['ci95'][1]:.3g}], p = {d['p_holm']:.2g}{' resolved' if d['p_holm'] < 0.05 else ''}")
    lines += ["", f"Equivalence (TOST, Schuirmann 1987): equivalent only if the 90 % interval of ddrive − SB3 lies within ±{EQUIVALENCE_MARGIN:.0%} of "
              "ddrive's mean (success: ±10 points); the seeds per implementation a test at that margin would need (80 % power, the spread seen here):", ""]
    lines += differences(lambda d: f"{d['equivalence']}: [{d['ci90'][0]:.3g}, {d['ci90'][1]:.3g}] vs ±{d['margin']:.3g}; " + (f"~{d['seeds_needed']} seeds" if d["seeds_needed"] else "no spread to size a test on"))
    seconds = result.get("sb3_seconds") or {}
    lines += ["", f"SB3 training time per run: {np.median(list(seconds.values())) / 60:.1f} min (median, one core)." if seconds else ""]
    (out / "generated.md").write_text("\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for the SB3 actors, results.json and generated.md")
    parser.add_argument("--steps", type=int, default=160_000, help="training steps of every run")
    parser.add_argument("--seeds", type=int, default=4, help="seeds 0 … N−1 of each cost")
    parser.add_argument("--store", type=Path, default=None, help="ddrive store for its 8 runs (default: <out>/ddrive-store)")
    parser.add_argument("--jobs", type=int, default=2, help="SB3 runs trained at once, one process each")
    parser.add_argument("--costs", default=",".join(COSTS), help="train only the SB3 runs of these costs (comma-separated), e.g. to share the work between two invocations; the comparison needs all of them")
    parser.add_argument("--from-results", action="store_true", help="rebuild generated.md from <out>/results.json alone: no training, no validation")
    args = parser.parse_args()
    if args.from_results:
        result = json.loads((args.out / "results.json").read_text())
        if "command" not in result or not isinstance(result.get("c3", {}).get("per_seed", {}).get("ddrive"), dict):
            parser.error(f"{args.out / 'results.json'} is from before issue 28 (no per-seed indicators); rerun the script without --from-results to rebuild it")
        write_readme(args.out, result, result["command"])
        print((args.out / "generated.md").read_text())
        return
    wanted = [c for c in args.costs.split(",") if c]
    if not set(wanted) <= set(COSTS):
        parser.error(f"--costs must be out of {', '.join(COSTS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    todo = [(c, s) for c in wanted for s in range(args.seeds) if not (args.out / f"sb3-U-{c}-s{s}.safetensors").exists()]
    seconds: dict = {}
    context = mp.get_context("spawn")
    queue = context.Queue()
    for i in range(0, len(todo), args.jobs):
        batch = [context.Process(target=train_sb3, args=(c, s, args.steps, str(args.out), queue)) for c, s in todo[i : i + args.jobs]]
        for p in batch:
            p.start()
        for _ in batch:
            cost, seed, took = queue.get()
            seconds[f"{cost}-s{seed}"] = took
            print(f"SB3 U {cost} seed {seed}: {took / 60:.1f} min", flush=True)
        for p in batch:
            p.join()
    if any(not (args.out / f"sb3-U-{c}-s{s}.safetensors").exists() for c in COSTS for s in range(args.seeds)):
        print("some SB3 runs are still missing; run the script again without --costs to compare", flush=True)
        return
    ours = ddrive_validations(args.store or args.out / "ddrive-store", args.steps, args.seeds)
    theirs = sb3_validations(args.out, args.seeds)
    earlier = json.loads((args.out / "results.json").read_text()).get("sb3_seconds", {}) if (args.out / "results.json").exists() else {}
    command = (f"python examples/sb3_crosscheck.py --out {args.out}" + (" --store STORE" if args.store else "")
               + (f" --steps {args.steps}" if args.steps != 160_000 else "") + (f" --seeds {args.seeds}" if args.seeds != 4 else ""))
    result = compare(ours, theirs) | {"steps": args.steps, "seeds": args.seeds, "sb3_seconds": earlier | seconds, "command": command}
    (args.out / "results.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    write_readme(args.out, result, command)
    print((args.out / "generated.md").read_text())


if __name__ == "__main__":
    main()

"""The robust-recipe ablation as one table: every recipe × input × robot of the given stores,
its suite's success per scenario averaged over the seeds, with the 95 % Wilson interval of the
pooled tests and the worst seed.

    python docs/results/robust-recipe/ablation.py /tmp/robust_ablation /tmp/robust_round2 ...

Reads each run's record (``suites.robustness``, written by ``ddrive eval RUN --suite
robustness``); runs without the suite are listed with their validation's success.
"""

from __future__ import annotations

import re
import sys
from collections import defaultdict
from pathlib import Path

from ddrive.evaluate.stats import wilson_interval
from ddrive.store.record import RunRecord

SHORT = {"nominal": "nominal", "radius-0.5": "r 0.5", "radius-1.5": "r 1.5", "radius-2.0": "r 2.0", "disk": "disk",
         "wheel-radius+5%": "wheel +5 %", "half-track+5%": "track +5 %", "obs-noise-1cm-1deg": "obs. noise",
         "latency-10ms": "10 ms", "latency-50ms": "50 ms", "latency-100ms": "100 ms"}


def groups(stores: list[str]) -> dict[tuple, list[dict]]:
    """(store, recipe, input, robot, transitions, training starts) → each seed's {scenario: (success rate, tests)}."""
    out: dict[tuple, list[dict]] = defaultdict(list)
    for store in stores:
        for folder in sorted(Path(store, "runs").iterdir()):
            record = RunRecord.read(folder)
            c = record.config
            radius = c.get("spawn_radius_max")
            starts = f"{c['spawn_radius_min']:g}–{radius:g} m" if radius else "1 m"
            key = (Path(store).name, c["recipe"], c["input_type"], c.get("robot_preset", "paper"), c["steps"], starts)
            suite = record.suites.get("robustness", {}).get("scenarios", [])
            seed = {s["scenario"]: (s["success_rate"], s["tests"]) for s in suite}
            out[key].append(seed or {"validation": (record.eval["success_rate"], record.eval["tests"])})
    return out


def main(stores: list[str]) -> None:
    names = list(SHORT)
    print("| store | recipe | input | robot | transitions | training starts | seeds | " + " | ".join(SHORT.values()) + " | worst |")
    print("|---|---|---|---|---:|---|---:|" + "---:|" * (len(names) + 1))
    for (store, recipe, input_type, robot, steps, starts), seeds in groups(stores).items():
        label = re.sub(r"^parking\+relnoise\+td3", "base", recipe)
        if any("validation" in seed for seed in seeds):
            rate = sum(seed["validation"][0] for seed in seeds if "validation" in seed) / len(seeds)
            print(f"| {store} | {label} | {input_type} | {robot} | {steps:,} | {starts} | {len(seeds)} | " + " | ".join("—" for _ in names)
                  + f" | no suite: {100 * rate:.0f} % of the validation tests |")
            continue
        cells, worst = [], (2.0, "")
        for name in names:
            rates = [s[name][0] for s in seeds]
            k, n = sum(round(r * s[name][1]) for r, s in zip(rates, seeds, strict=True)), sum(s[name][1] for s in seeds)
            low, high = wilson_interval(k, n)
            mean = sum(rates) / len(rates)
            worst = min(worst, (mean, SHORT[name]))
            cells.append(f"{100 * mean:.1f} ({100 * low:.1f}–{100 * high:.1f}; ≥ {100 * min(rates):.0f})")
        print(f"| {store} | {label} | {input_type} | {robot} | {steps:,} | {starts} | {len(seeds)} | " + " | ".join(cells) + f" | {worst[1]} |")


if __name__ == "__main__":
    main(sys.argv[1:])

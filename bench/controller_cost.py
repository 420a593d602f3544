"""The cost of a decision: every league controller beside a learned actor's ONNX and C exports, in one run.

    python bench/controller_cost.py [--input U|Omega] [--robot paper|turtlebot3-burger]

Trains a short run of the recommended recipe (its network has the recipe's shape; its weights do
not matter for timing) into a temporary store, exports it (ONNX and C), and times one decision of
each, at batch 1 (one robot's control loop) and for a batch of 1,000 tests per call, with the
league's own timing code (``ddrive.report.league.decision_costs``). Prints each as a ratio to the
C export at batch 1, the deployed artifact's cost.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.report.league import COST_BATCH, DEFAULT_CONTROLLERS, controller_competitors, decision_costs, learned_competitors
from ddrive.sim.model import InputType
from ddrive.store.files import Store


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--input", default="U", choices=["U", "Omega"])
    parser.add_argument("--robot", default="paper", choices=["paper", "turtlebot3-burger"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="ddrive-bench-") as folder:
        store = Path(folder) / "store"
        command = ["train", "--recipe", "recommended", "--input", args.input, "--delta", "1.0", "--steps", "400", "--robot", args.robot, "--store", str(store), "--engine", "torch"]
        result = CliRunner().invoke(app, command)
        if result.exit_code != 0:
            raise SystemExit(result.output)
        learned, exports = learned_competitors(Store(store), args.robot, "recommended", 1.0, Path(folder) / "exports", 1)
        competitors = learned + controller_competitors(DEFAULT_CONTROLLERS, [InputType.parse(args.input)], args.robot, dict.fromkeys(DEFAULT_CONTROLLERS, 1))
        rows = decision_costs(competitors, exports, args.robot)
    reference = next(r["seconds"] for r in rows if r["runtime"] == "c" and r["batch"] == 1)
    print(f"{args.robot} robot, input {args.input}: seconds per call; ratio = batch-1 time / the C export's batch-1 time")
    print(f"{'competitor':<14} {'runtime':<12} {'batch 1':>12} {f'batch {COST_BATCH:,}':>14} {'per test at 1,000':>18} {'ratio to C':>11}")
    by_key: dict[tuple[str, str], dict[int, float]] = {}
    for r in rows:
        by_key.setdefault((r["label"], r["runtime"]), {})[r["batch"]] = r["seconds"]
    for (label, runtime), times in by_key.items():
        single, many = times[1], times[COST_BATCH]
        print(f"{label[:14]:<14} {runtime:<12} {single * 1e6:9.1f} µs {many * 1e3:11.2f} ms {many / COST_BATCH * 1e6:15.2f} µs {single / reference:10,.0f}×")


if __name__ == "__main__":
    main()

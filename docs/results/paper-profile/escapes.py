"""Split the validation tests of a store by whether they escaped the world, per input type.

    python docs/results/paper-profile/escapes.py /tmp/paper_profile /tmp/paper_store

Prints, per store and input: the escape rate (Wilson 95 %), and over the tests that stayed in
the world their count and mean J̄_xy, J̄_qk and J̄_a with 95 % bootstrap intervals (runs, then
tests), plus the medians over every test. The paper's Table 4 is printed beside them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from ddrive.evaluate.stats import mean_with_interval, rate_with_interval

PAPER_TABLE_4 = {"U": {"J_xy": 0.253, "J_qk": 469, "J_a": 1.93e6}, "Omega": {"J_xy": 0.392, "J_qk": 577, "J_a": 5.97e6}}


def tests_of(store: Path) -> dict[str, list[dict[str, np.ndarray]]]:
    """Per input type, one dict of columns per run."""
    out: dict[str, list[dict[str, np.ndarray]]] = {}
    for path in sorted(store.glob("runs/*/eval/tests.parquet")):
        table = pq.read_table(path).to_pydict()
        out.setdefault(table["input_type"][0], []).append({k: np.asarray(v) for k, v in table.items()})
    return out


def cell(groups: list[np.ndarray]) -> str:
    groups = [g for g in groups if len(g)]
    mean, (low, high) = mean_with_interval(groups, np.random.default_rng(0))
    return f"{mean:.3g} [{low:.3g}, {high:.3g}]"


def main(stores: list[str]) -> None:
    print("| store | input | escaped | tests in the world | J̄_xy | J̄_qk | J̄_a | median J_xy, J_qk, J_a (all tests) | paper J̄_xy, J̄_qk, J̄_a |")
    print("|---|---|---|---|---|---|---|---|---|")
    for store in stores:
        for input_type, runs in sorted(tests_of(Path(store)).items(), reverse=True):
            escaped = np.concatenate([r["escaped"] for r in runs])
            rate, (low, high) = rate_with_interval(escaped)
            inside = [{k: v[~r["escaped"]] for k, v in r.items()} for r in runs]
            medians = ", ".join(f"{np.median(np.concatenate([r[k] for r in runs])):.3g}" for k in ("J_xy", "J_qk", "J_a"))
            paper = ", ".join(f"{v:.3g}" for v in PAPER_TABLE_4[input_type].values())
            cells = " | ".join(cell([r[k] for r in inside]) for k in ("J_xy", "J_qk", "J_a"))
            print(f"| {Path(store).name} | {input_type} | {rate:.1%} [{low:.1%}, {high:.1%}] | {int((~escaped).sum())} | {cells} | {medians} | {paper} |")


if __name__ == "__main__":
    main(sys.argv[1:])

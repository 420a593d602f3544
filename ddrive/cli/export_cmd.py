"""``ddrive export``: a trained actor as ONNX, TorchScript or C, proven equal to the original."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ddrive.cli.run_cmd import DEFAULT_STORE, JsonOption, StoreOption


def export(
    run: Annotated[str, typer.Argument(help="A run id, a run folder, or 'latest' (the most recently updated run); RUN:best takes its best actor of the evaluation during training (--eval-every).", metavar="RUN", show_default=False)],
    format: Annotated[list[str] | None, typer.Option("--format", "-f", help="onnx (recommended), torchscript, c, or all; repeat it for several. Default: onnx.", metavar="FORMAT", show_default=False)] = None,
    out: Annotated[Path | None, typer.Option(help="Output folder: new, empty, or an earlier ddrive export, replaced as a whole when every format passes; never '.', a symlink or the store (default: <store>/exports/<run_id>, or <run_id>-best for RUN:best).")] = None,
    store: StoreOption = DEFAULT_STORE,
    json_output: JsonOption = False,
) -> None:
    """Export a run's actor: state [θ, x, y] in (any real θ), physical action out. Every format
    is checked against the actor on 80,000+ states and in the run's validation tests;
    a refused export writes nothing and exits 7."""
    from rich.markup import escape

    from ddrive.cli.common import print_json, stderr_console
    from ddrive.export.exporter import export_run
    from ddrive.store.artifacts import split_actor_ref
    from ddrive.store.files import Store

    root = Store(store)
    name, actor = split_actor_ref(run)
    folder = root.resolve(name)
    if name == "latest":
        stderr_console.print(f"latest is run {escape(folder.name)}")
    result = export_run(f"{folder}:{actor}", root, format or ["onnx"], out)
    if json_output:
        print_json(result.to_dict())
        return
    _print_checks(result, stderr_console)


def _print_checks(result, console) -> None:
    from rich.markup import escape

    baseline = result.summary["torch_one_ulp"]
    for fmt, check in result.checks.items():
        loop = check.closed_loop
        states = sum(int(p["states"]) for p in check.parity.values())
        vs_torch = max(float(p["max_error_vs_torch"]) for p in check.parity.values())
        vs_exact = max(float(p["max_error"]) for p in check.parity.values())
        used = max(float(p["allowance_used"]) for p in check.parity.values())
        names = ", ".join(str(Path(f).relative_to(result.out)) for f in result.files[fmt])
        console.print(f"[bold]{fmt}[/]: {escape(names)}")
        console.print(
            f"  parity: {states:,} states; largest difference {vs_torch:.2g} from the torch actor, {vs_exact:.2g} from the exact "
            f"(float64) actor; {used:.2%} of the allowance used"
        )
        differences = loop["outcome_differences"]
        outcome = "same outcome in every test" if not differences else f"{len(differences)} outcome(s) differ, from amplification"
        console.print(
            f"  closed loop: {loop['tests']} tests, {loop['identical_tests']} identical, largest gap {loop['max_position_gap_m']:.2g} m / "
            f"{loop['max_heading_gap_rad']:.2g} rad, {outcome} (the torch actor moved by one ulp: {baseline['max_position_gap_m']:.2g} m)"
        )
    console.print(f"→ {escape(str(result.out))} (export.json holds every figure)")

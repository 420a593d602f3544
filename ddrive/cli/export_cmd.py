"""``ddrive export``: a trained actor as ONNX, TorchScript or C, proven equal to the original."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ddrive.cli.run_cmd import DEFAULT_STORE, JsonOption, StoreOption


def export(
    run: Annotated[str, typer.Argument(help="A run id, a run folder, or 'latest'.")],
    format: Annotated[Optional[list[str]], typer.Option("--format", "-f", help="onnx (recommended), torchscript, c, or all; repeat it for several. Default: onnx.")] = None,
    out: Annotated[Optional[Path], typer.Option(help="Output folder (default: <run>/export).")] = None,
    store: StoreOption = DEFAULT_STORE,
    json_output: JsonOption = False,
) -> None:
    """Export a run's actor: state [θ, x, y] in, physical action out, checked on 12,000 states."""
    from ddrive.cli.common import print_json, stderr_console
    from ddrive.export.exporter import export_run
    from ddrive.store import Store

    result = export_run(run, Store(store), format or ["onnx"], out)
    if json_output:
        print_json(result.to_dict())
        return
    for fmt, files in result.files.items():
        stderr_console.print(f"{fmt}: {', '.join(files)}  (max error {result.parity[fmt]:.2g} on {result.states_checked} states)")
    if result.closed_loop:
        c = result.closed_loop
        stderr_console.print(f"closed loop through onnxruntime: {c['tests']} validation tests, indicators within {c['max_relative_difference']:.2g} relative")

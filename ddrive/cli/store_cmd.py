"""``ddrive store``: list, show, verify and clean a store."""

from __future__ import annotations

from typing import Annotated

import typer

from ddrive.cli.help import PanelCommand
from ddrive.cli.run_cmd import DEFAULT_STORE, JsonOption, StoreOption

app = typer.Typer(help="Inspect and look after an artifact store: ls, show, verify, index, gc.", no_args_is_help=True, rich_markup_mode=None)


@app.command("ls", short_help="List the runs with their status and results.", cls=PanelCommand)
def list_command(store: StoreOption = DEFAULT_STORE, json_output: JsonOption = False) -> None:
    """List the runs of the store with their status, progress and validation summary."""
    from rich.markup import escape
    from rich.table import Table

    from ddrive.cli.common import print_json, stdout_console
    from ddrive.store.files import Store
    from ddrive.store.inventory import list_runs

    rows = list_runs(Store(store))
    if json_output:
        print_json(rows)
        return
    table = Table(title=f"{len(rows)} run{'' if len(rows) == 1 else 's'} in {store}")
    for column in ("run", "status", "step", "success", "J̄_xy"):
        table.add_column(column, justify="left" if column in ("run", "status") else "right")
    for r in rows:
        step = f"{r.get('step')}/{r.get('steps')}" if r.get("steps") else ""
        success = "" if r.get("success_rate") is None else f"{r['success_rate']:.0%}"
        j_xy = "" if r.get("mean_J_xy") is None else f"{r['mean_J_xy']:.3g}"
        table.add_row(escape(str(r["run_id"])), escape(str(r["status"])), step, success, j_xy)
    stdout_console.print(table)


@app.command("show", short_help="Show a run's record and whether its files verify.", cls=PanelCommand)
def show_command(
    run: Annotated[str, typer.Argument(help="A run id, a run folder, or 'latest'.", metavar="RUN", show_default=False)],
    store: StoreOption = DEFAULT_STORE,
    json_output: JsonOption = False,
) -> None:
    """Show a run's record (config, status, timings, checksums) and whether its files verify."""
    import json

    from ddrive.cli.common import print_json, stdout_console
    from ddrive.store.files import Store
    from ddrive.store.inventory import show_run

    record = show_run(Store(store), run)
    if json_output:
        print_json(record)
        return
    stdout_console.print_json(json.dumps(record))


@app.command("verify", short_help="Check every checksum of the store (exit 4 on damage).", cls=PanelCommand)
def verify_command(store: StoreOption = DEFAULT_STORE, json_output: JsonOption = False) -> None:
    """Check every run record and every checksum; exit 4 if anything is damaged."""
    from rich.markup import escape

    from ddrive.cli.common import print_json, stderr_console
    from ddrive.errors import CorruptArtifactError, printable
    from ddrive.store.files import Store
    from ddrive.store.inventory import verify_store

    report = verify_store(Store(store))
    if json_output:
        print_json(report.to_dict())
    else:
        for p in report.problems:
            stderr_console.print(escape(printable(f"{p['file']}: {p['problem']}")))
        skipped = f"; {len(report.busy)} runs in use by another process skipped" if report.busy else ""
        making = f"; {len(report.in_progress)} runs being created" if report.in_progress else ""
        stderr_console.print(escape(f"{report.runs} runs, {report.files} files checked, {len(report.problems)} problems{skipped}{making}"))
    if report.problems:
        raise CorruptArtifactError(f"{len(report.problems)} damaged files in store {store}")


@app.command("index", short_help="Rebuild the store's tables for pandas, polars and duckdb.", cls=PanelCommand)
def index_command(store: StoreOption = DEFAULT_STORE, json_output: JsonOption = False) -> None:
    """Rebuild <store>/index/{runs,tests,episodes,suites}.parquet from every run's verified files:
    one file per kind, with every config column, for pandas, polars and duckdb (docs/artifacts.md)."""
    from ddrive.cli.common import print_json, stderr_console
    from ddrive.store.files import Store
    from ddrive.store.index import build_index

    report = build_index(Store(store))
    if json_output:
        print_json(report.to_dict())
        return
    rows = ", ".join(f"{n:,} {name}" for name, n in report.rows.items())
    skipped = f"; {len(report.skipped)} damaged files left out" if report.skipped else ""
    stderr_console.print(f"Indexed {report.runs} runs: {rows}{skipped} → {report.folder}")


@app.command("gc", short_help="Remove finished runs' checkpoints and temporary files.", cls=PanelCommand)
def gc_command(store: StoreOption = DEFAULT_STORE, json_output: JsonOption = False) -> None:
    """Remove checkpoints of finished runs and leftover temporary files; say how much space it freed."""
    from ddrive.cli.common import print_json, stderr_console
    from ddrive.store.files import Store
    from ddrive.store.inventory import collect_garbage

    report = collect_garbage(Store(store))
    if json_output:
        print_json(report.to_dict())
        return
    busy = f"; {len(report.busy)} runs in use were skipped" if report.busy else ""
    stderr_console.print(f"Removed {len(report.removed)} items, freed {report.bytes_freed / 2**20:.1f} MiB{busy}.")

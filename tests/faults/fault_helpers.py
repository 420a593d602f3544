"""Helpers of the fault-injection suite: ddrive commands in killable child processes, and
fingerprints of a store to compare an interrupted-then-resumed store with a clean one.

Children come from a fork server that has imported ddrive and torch once, so a command
starts in milliseconds rather than the seconds a fresh interpreter takes. Each child leads
its own process group: ``DDRIVE_FAULTS=kill:…`` kills the command with its workers, as
``kill -9`` of a process group does, and never the test process.
"""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
from pathlib import Path

from safetensors.numpy import load_file

from ddrive.store.files import TEMP_MARK, Store, read_run_json
from ddrive.store.inventory import verify_store

_CONTEXT = mp.get_context("forkserver")
_CONTEXT.set_forkserver_preload(["torch", "ddrive.cli", "ddrive.pipeline", "ddrive.sweep.runner", "ddrive.store.mcap_log", "ddrive.store.tables"])


def _child(commands: list[list[str]], faults: str | None, log_path: str) -> None:
    os.setpgid(0, 0)
    if faults:
        os.environ["DDRIVE_FAULTS"] = faults
    else:
        os.environ.pop("DDRIVE_FAULTS", None)
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    from ddrive.cli import app

    for argv in commands:
        try:
            app(argv, prog_name="ddrive")
        except SystemExit as done:
            code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
            if code:
                os._exit(code)
    os._exit(0)


def run_commands(commands: list[list[str]], log_path: Path, faults: str | None = None, timeout: float = 300) -> int:
    """Run ddrive command lines one after another in a child; its exit code (−9 when killed)."""
    child = _CONTEXT.Process(target=_child, args=(commands, faults, str(log_path)))
    child.start()
    child.join(timeout)
    if child.is_alive():
        child.kill()
        child.join()
        raise TimeoutError(f"{commands} did not finish in {timeout} s")
    return child.exitcode


def traced_points(commands: list[list[str]], tmp: Path) -> list[str]:
    """The fault points an uninterrupted run of ``commands`` reaches, in order (in a scratch store)."""
    trace = tmp / "trace.txt"
    code = run_commands(commands, tmp / "trace.log", faults=f"trace:{trace}")
    assert code == 0, (tmp / "trace.log").read_text()
    return trace.read_text().split()


def _digest(path: Path) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def fingerprint(store: Path) -> dict[str, dict]:
    """What a finished store must hold: per run its status, actor tensors, tables, logs and indicators."""
    out = {}
    for folder in sorted((store / "runs").iterdir()):
        record = read_run_json(folder)
        actor = folder / "actor.safetensors"
        out[folder.name] = {
            "status": record["status"],
            "actor": {k: v.tobytes() for k, v in load_file(actor).items()} if actor.is_file() else None,
            "files": {rel: _digest(folder / rel) for rel in ("train/episodes.parquet", "train/episodes.mcap", "eval/tests.parquet", "eval/tests.mcap")},
            "eval": record.get("eval"),
            "checkpoints": sorted(p.name for p in (folder / "checkpoints").glob("*")),
        }
    return out


def store_problems(store: Path) -> list[str]:
    """Temporary files, quarantined runs and failed checksums: everything a clean store has none of."""
    problems = [f"temporary file {p}" for p in store.rglob(f"*{TEMP_MARK}*")]
    problems += [f"quarantined {p}" for p in (store / "quarantine").glob("*")]
    problems += [f"{p['file']}: {p['problem']}" for p in verify_store(Store(store)).problems]
    return problems

"""``ddrive export``: write the chosen formats of a run's actor, each checked against the torch actor."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ddrive.errors import ConfigError, DDriveError, NotFoundError, choice_error
from ddrive.export.actor import (
    DeployableActor,
    check_parity,
    parity_states,
    reference_float64,
)
from ddrive.store import Store, atomic_write_bytes, read_run_json

FORMATS = ("onnx", "torchscript", "c")
CLOSED_LOOP_TOLERANCE = 1e-6


@dataclass
class ExportResult:
    run_id: str
    files: dict[str, list[str]] = field(default_factory=dict)
    parity: dict[str, float] = field(default_factory=dict)
    states_checked: int = 0
    closed_loop: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"run_id": self.run_id, "files": self.files, "parity_max_error": self.parity, "states_checked": self.states_checked, "closed_loop": self.closed_loop}


def parse_formats(values: Sequence[str]) -> list[str]:
    """``["onnx", "c"]`` or ``["all"]`` → the formats, in a fixed order."""
    chosen = set()
    for value in values or ["onnx"]:
        for part in value.split(","):
            part = part.strip().lower()
            if part == "all":
                chosen |= set(FORMATS)
            elif part in FORMATS:
                chosen.add(part)
            else:
                raise choice_error("format", part, [*FORMATS, "all"])
    return [f for f in FORMATS if f in chosen]


def export_run(ref: str, store: Store, formats: Sequence[str], out: Path | None = None) -> ExportResult:
    """Export a trained run's actor in ``formats`` into ``out`` (default ``<run>/export``)."""
    from ddrive.ddpg.policy import ActorPolicy
    from ddrive.pipeline import load_actor, run_config, warn_about_damage

    formats = parse_formats(formats)
    folder = store.resolve(ref)
    record = read_run_json(folder)
    if record.get("status") != "done":
        why = f" ({record.get('reason')})" if record.get("reason") else ""
        raise NotFoundError(f"run {record['run_id']} has no trained actor to export: its status is {record.get('status')}{why}")
    config = run_config(record, folder)
    arrays = load_actor(folder, record)
    warn_about_damage(folder, record, "export")
    actor = DeployableActor.from_arrays(record["run_id"], config, arrays)
    out = Path(out) if out is not None else folder / "export"
    _check_writable(out)
    states = parity_states()
    reference = ActorPolicy(config, arrays)(states.astype(np.float64))
    result = ExportResult(record["run_id"], states_checked=len(states))
    for fmt in formats:
        written, error = _EXPORTERS[fmt](actor, states, reference, out)
        result.files[fmt] = [str(p) for p in written]
        result.parity[fmt] = error
    if "onnx" in formats:
        result.closed_loop = closed_loop_check(out / "actor.onnx", folder, record, config)
    return result


def _check_writable(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot create the output folder {out}: {error.strerror}") from None
    if not os.access(out, os.W_OK):
        raise ConfigError(f"the output folder {out} is not writable")


def _export_single_file(module_name: str, label: str, filename: str):
    """The writer of a one-file format whose module has ``to_bytes(actor)`` and ``Policy(bytes)``."""

    def export(actor: DeployableActor, states, reference, out: Path):
        import importlib

        module = importlib.import_module(f"ddrive.export.{module_name}")
        data = module.to_bytes(actor)
        error = check_parity(label, module.Policy(data)(states), reference)
        path = out / filename
        atomic_write_bytes(path, data)
        return [path], error

    return export


def _export_c(actor: DeployableActor, states, reference, out: Path):
    from ddrive.export import c_format

    sources = c_format.files(actor)
    error = check_parity("C", c_format.run_compiled(sources, states), reference_float64(actor, states))
    paths = []
    for name, text in sources.items():
        atomic_write_bytes(out / "c" / name, text.encode())
        paths.append(out / "c" / name)
    return paths, error


_EXPORTERS = {
    "onnx": _export_single_file("onnx_format", "ONNX", "actor.onnx"),
    "torchscript": _export_single_file("torchscript_format", "TorchScript", "actor.torchscript.pt"),
    "c": _export_c,
}


def closed_loop_check(onnx_path: Path, folder: Path, record: dict, config) -> dict[str, Any]:
    """Drive the run's validation tests with the ONNX model in onnxruntime and compare the indicators with ddrive eval's."""
    from ddrive.ddpg.policy import ActorPolicy
    from ddrive.evaluate import DEFAULT_TESTS, INDICATORS, validate_many
    from ddrive.export.onnx_format import OnnxPolicy
    from ddrive.pipeline import load_actor
    from ddrive.rollout import held_policy

    n_tests = (record.get("eval") or {}).get("tests", DEFAULT_TESTS)
    spec = config.robot_spec
    hold = config.action_repeat
    onnx_run = validate_many(held_policy(OnnxPolicy(onnx_path.read_bytes()), hold), [spec], n_tests, config.robot)[0]
    torch_run = validate_many(held_policy(ActorPolicy(config, load_actor(folder, record)), hold), [spec], n_tests, config.robot)[0]
    worst = 0.0
    for name in INDICATORS:
        a, b = onnx_run.indicators[name], torch_run.indicators[name]
        worst = max(worst, float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12))))
    same_outcomes = bool(np.array_equal(onnx_run.success, torch_run.success) and np.array_equal(onnx_run.escaped, torch_run.escaped))
    if worst > CLOSED_LOOP_TOLERANCE or not same_outcomes:
        raise DDriveError(f"the ONNX model does not reproduce the validation of run {record['run_id']}: largest relative indicator difference {worst:.3g}")
    return {"tests": n_tests, "max_relative_difference": worst, "same_success_and_escape": same_outcomes}

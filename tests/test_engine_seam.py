"""The engine seam: an engine builds everything it computes for one population, and nothing
else; and the structs the native engine shares with C are checked when a library is loaded."""

from __future__ import annotations

import ctypes
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from native_support import requires_native

import ddrive
from ddrive import rng
from ddrive.learn.config import TrainConfig
from ddrive.learn.engines import ENGINES, label_suffix
from ddrive.learn.recipes import recipe_fields
from ddrive.learn.trainer import PopulationTrainer
from ddrive.sim.env import BatchedDiffDrive

PACKAGE = Path(ddrive.__file__).parent


def _trained(engine: str) -> PopulationTrainer:
    """A small population of a recipe that draws everything (replay, noise, TD3's smoothing, latency), on one torch thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        trainer = PopulationTrainer(_configs(engine))
        trainer.run()
    finally:
        torch.set_num_threads(threads)
    return trainer


def _configs(engine: str) -> list[TrainConfig]:
    return [TrainConfig(**recipe_fields("recommended"), input_type=i, seed=s, steps=300, warmup_steps=100, engine=engine) for i, s in (("U", 0), ("Omega", 1))]


FRESH = f"""
import sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_engine_seam import _state, _trained
sys.stdout.buffer.write(b"".join(_state(_trained("torch"))))
"""
"""``_state(_trained("torch"))`` in a process of its own."""


def _state(trainer: PopulationTrainer) -> list[bytes]:
    nets = trainer.nets
    return [t.numpy().tobytes() for t in (nets.actor, nets.critic, nets.actor_target, trainer.replay.data)]


def test_the_torch_engine_builds_torchs_update_and_leaves_the_rest_to_numpy_and_torch():
    parts = PopulationTrainer([TrainConfig(steps=200)]).parts
    assert type(parts.update).__name__ == "TorchUpdate"
    assert parts.act is None and parts.held_period_loop is None and parts.uniform_blocks is rng.numpy_uniform_blocks


@requires_native
def test_training_a_native_population_changes_nothing_for_later_code_in_the_process(monkeypatch):
    from ddrive.learn.native import uniforms

    calls = []
    exact = uniforms.uniform_blocks

    def counted(*args):
        calls.append(args)
        return exact(*args)

    monkeypatch.setattr(uniforms, "uniform_blocks", counted)
    keys = rng.stream_keys(range(4), "seam")
    before = {name: value for name, value in vars(rng).items() if not name.startswith("__")}
    draws_before = rng.StepDraws(keys, 7).at(6).tobytes()
    torch_before = _state(_trained("torch"))
    assert not calls

    native = _trained("native")
    assert native.parts.uniform_blocks is counted and len(calls) > 10  # it drew with C while it trained …
    assert native.noise._step_draws.blocks is native.replay.blocks is counted  # handed to each of its draws, not set for the process
    assert native.parts.act is not None and native.env.held_period_loop is not None
    calls.clear()

    # … and nothing of it is left outside the population
    assert {name: value for name, value in vars(rng).items() if not name.startswith("__")} == before
    assert all(vars(rng)[name] is value for name, value in before.items())
    assert rng.StepDraws(keys, 7).at(6).tobytes() == draws_before == rng.uniforms(keys, 6, 7).tobytes()
    assert not calls  # a StepDraws made after it draws with NumPy
    assert BatchedDiffDrive.held_period_loop is None
    torch_after = _trained("torch")
    assert not calls
    assert torch_after.env.held_period_loop is None and torch_after.parts.act is None
    assert _state(torch_after) == torch_before  # the same run as before the native one …
    fresh = subprocess.run([sys.executable, "-c", FRESH], capture_output=True, check=True).stdout
    assert fresh == b"".join(torch_before)  # … and as in a process of its own


def test_the_engine_declarations_import_without_torch():
    code = "import sys, ddrive.learn.engines as e; assert 'torch' not in sys.modules, 'torch'; print(sorted(e.ENGINES))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["['native',", "'torch']"]


def test_an_engine_is_labeled_by_its_declaration():
    assert [ENGINES[name].run_id_prefix for name in ("torch", "native")] == ["", "native-"]
    assert [label_suffix(name) for name in (None, "torch", "native", "cuda")] == ["", "", "@native", "@cuda"]
    assert TrainConfig(engine="native").run_id.startswith(ENGINES["native"].run_id_prefix + "U-c8-")


COMPARISON = re.compile(r"""engine\s*[!=]=\s*["']|["'](?:torch|native)["']\s*[!=]=\s*\S*engine|\.engine\s+(?:not\s+)?in\s*\(""")
PENDING: set[str] = set()
"""Modules with an engine-name comparison that their own change removes (issue 27); empty once it is in."""


def test_no_module_outside_the_engine_declarations_compares_an_engine_name():
    found = set()
    for path in PACKAGE.rglob("*.py"):
        relative = path.relative_to(PACKAGE.parent).as_posix()
        if relative == "ddrive/learn/engines.py":
            continue
        if COMPARISON.search(path.read_text()):
            found.add(relative)
    assert found <= PENDING, sorted(found - PENDING)


# --- the struct layout check ---------------------------------------------------------------


@requires_native
def test_c_and_python_lay_out_every_shared_struct_alike():
    from ddrive.learn.native import ddpg_update, held, structs

    for struct, lib, function in ((structs.UpdateArgs, ddpg_update.library(), "ddrive_update_args_layout"), (structs.HeldArgs, held.library(), "ddrive_held_args_layout")):
        ours, size = structs.python_layout(struct)
        assert structs.c_layout(lib, function) == (ours, size)
        assert len(ours) == len(struct._fields_) > 20 and size == ctypes.sizeof(struct)


@requires_native
def test_a_field_retyped_or_moved_in_python_alone_fails_loudly_at_load(monkeypatch):
    from ddrive.learn.native import ddpg_update, held, structs
    from ddrive.learn.native.toolchain import NativeEngineError

    class UpdateArgs(ctypes.Structure):  # one int widened to a long: every later offset moves
        _fields_ = [(name, ctypes.c_long if name == "features" else kind) for name, kind in structs.UpdateArgs._fields_]

    monkeypatch.setattr(ddpg_update, "UpdateArgs", UpdateArgs)
    ddpg_update._library.cache_clear()
    try:
        with pytest.raises(NativeEngineError, match=r"UpdateArgs differs between ddpg_update.c and ddrive.learn.native.structs: field 2 is 'features' at byte 8 \(4 bytes\) in C but 'features' at byte 8 \(8 bytes\) in Python"):
            ddpg_update.library()
    finally:
        ddpg_update._library.cache_clear()
    fields = list(structs.HeldArgs._fields_)
    fields[1], fields[2] = fields[2], fields[1]  # two pointers swapped: the same offsets, other names

    class HeldArgs(ctypes.Structure):
        _fields_ = fields

    monkeypatch.setattr(held, "HeldArgs", HeldArgs)
    held.library.cache_clear()
    try:
        with pytest.raises(NativeEngineError, match=r"HeldArgs differs between held_steps.c .*: field 1 is 'state' at byte 8 \(8 bytes\) in C but 'omega_v' at byte 8"):
            held.library()
    finally:
        held.library.cache_clear()


@requires_native
def test_a_field_added_in_c_alone_fails_loudly_at_load(tmp_path, monkeypatch):
    from ddrive.learn.native import structs, toolchain

    monkeypatch.setenv("DDRIVE_NATIVE_CACHE", str(tmp_path / "cache"))
    source = (toolchain.HERE / "held_steps.c").read_text()
    assert source.count("X(int, robots)") == 1
    (tmp_path / "held_steps.c").write_text(source.replace("X(int, robots)", "X(int, robots) X(int, added_in_c)"))
    (tmp_path / "layout.h").write_bytes(toolchain.LAYOUT_HEADER.read_bytes())
    lib = toolchain.build_and_load("held_steps-altered", (tmp_path / "held_steps.c", tmp_path / "layout.h"), ())
    with pytest.raises(toolchain.NativeEngineError, match="field 1 is 'added_in_c' at byte 4 \\(4 bytes\\) in C but 'state' at byte 8 \\(8 bytes\\) in Python"):
        structs.check_layout(structs.HeldArgs, lib, "ddrive_held_args_layout", "held_steps.c")

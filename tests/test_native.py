"""The native engine: its gradients against autograd, resume, what it refuses, and its errors."""

import functools
import shutil
import subprocess

import numpy as np
import pytest
import torch
from native_support import RUNNABLE_ISAS, requires_native, use_isa
from population_support import whole_and_resumed
from test_ddpg_parts import _flat_of, _reference_mlp, reference_critic_loss
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError
from ddrive.learn import native
from ddrive.learn.config import TrainConfig
from ddrive.learn.native import ddpg_update, toolchain
from ddrive.learn.policy import features
from ddrive.learn.recipes import recipe_fields
from ddrive.learn.trainer import PopulationTrainer

runner = CliRunner()


def _filled_trainer(configs: list[TrainConfig], seed: int = 0) -> PopulationTrainer:
    trainer = PopulationTrainer(configs)
    gen = np.random.default_rng(seed)
    p = len(configs)
    for _ in range(64):
        trainer.replay.add(gen.normal(size=(p, 3)), gen.normal(size=(p, 2)) * 3, gen.normal(size=p) * 10, gen.normal(size=(p, 3)), (gen.random(p) < 0.2).astype(float))
    return trainer


@requires_native
@pytest.mark.parametrize("observation", ["raw", "sincos"])
def test_native_gradients_equal_autograd_before_clipping(observation):
    """Adam's first step hides a gradient's scale, so the raw gradients are compared too."""
    configs = [TrainConfig(input_type=i, profile=p, seed=s, warmup_steps=0, engine="native", observation=observation)
               for i, p, s in (("U", "bounded", 0), ("Omega", "paper", 1), ("Omega", "bounded", 2))]
    trainer = _filled_trainer(configs)
    nets = trainer.nets
    before = {name: getattr(nets, name).clone() for name in ("actor", "critic", "actor_target", "critic_target")}
    batch = trainer.replay.sample(32, 5)
    obs, next_obs = (features(x, observation) for x in (batch.obs, batch.next_obs))
    critic_grad, actor_grad = torch.zeros_like(nets.critic), torch.zeros_like(nets.actor)
    trainer.update.step(obs, batch.action, batch.reward, next_obs, batch.done, None, True, grads_out=(critic_grad, actor_grad))
    for m in range(len(configs)):
        s = obs[m]
        loss, head, actor, actor_params, critic_params = reference_critic_loss(trainer, before, m, (s, batch.action[m], batch.reward[m], next_obs[m], batch.done[m]))
        loss.backward()
        expected = _flat_of([p.grad for p in critic_params])
        assert torch.allclose(critic_grad[m], expected, rtol=1e-4, atol=1e-6 * float(expected.abs().max()))
        updated_critic, _ = _reference_mlp(trainer.critic_layout, nets.critic[m])
        (-updated_critic(torch.cat([s, head(actor(s))], dim=1)).mean()).backward()
        expected = _flat_of([p.grad for p in actor_params])
        assert torch.allclose(actor_grad[m], expected, rtol=1e-4, atol=1e-6 * float(expected.abs().max()))
        assert float(expected.abs().max()) > 0


@requires_native
def test_a_native_population_resumes_from_member_states_to_the_same_bits():
    configs = [TrainConfig(input_type=i, cost=c, seed=s, steps=900, engine="native") for i, c, s in (("U", "c1", 0), ("Omega", "c8", 1))]
    whole, resumed = whole_and_resumed(configs, 400)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(getattr(whole.nets, name), getattr(resumed.nets, name)), name
    assert torch.equal(whole.nets.critic_adam.v, resumed.nets.critic_adam.v)


@requires_native
def test_native_and_torch_engines_learn_the_same_first_update_but_are_different_runs():
    torch_run = _filled_trainer([TrainConfig(warmup_steps=0)])
    native_run = _filled_trainer([TrainConfig(warmup_steps=0, engine="native")])
    assert torch.equal(torch_run.nets.actor, native_run.nets.actor)  # same initial weights and replay
    for trainer in (torch_run, native_run):
        trainer.step = 5
        trainer._learn()
    assert torch.allclose(torch_run.nets.critic, native_run.nets.critic, atol=1e-6)
    assert torch.allclose(torch_run.nets.actor, native_run.nets.actor, atol=1e-6)
    assert not torch.equal(torch_run.nets.critic, native_run.nets.critic)  # the products round differently
    assert TrainConfig(engine="native").run_id.startswith("native-U-c8-gaussian-d0.8-s0-")
    assert TrainConfig().run_id == "U-c8-gaussian-d0.8-s0-4c15deee"  # the id from before engines existed


def test_the_native_engine_trains_every_recipe_and_refuses_only_other_network_shapes():
    from ddrive.learn.recipes import NAMED, RECOMMENDED, SWITCHES

    with pytest.raises(ConfigError, match="unknown engine 'cuda'; allowed: 'torch', 'native'"):
        TrainConfig(engine="cuda")
    for recipe in [*NAMED, RECOMMENDED, *(f"paper+{s}" for s in SWITCHES), "+".join(["parking", *SWITCHES])]:
        assert TrainConfig(engine="native", **recipe_fields(recipe)).engine == "native", recipe
    with pytest.raises(ConfigError, match="hidden layers of 16, 32, 48, 64 units; critic_hidden is \\[32, 20\\]"):
        TrainConfig(engine="native", critic_hidden=(32, 20))
    assert TrainConfig(engine="native", actor_hidden=(64, 48), critic_hidden=(16,)).engine == "native"
    with pytest.raises(ConfigError, match="share"):
        PopulationTrainer([TrainConfig(), TrainConfig(seed=1, engine="native")])


def test_without_a_compiler_the_native_engine_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setenv("DDRIVE_NATIVE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    native.clear_caches()
    try:
        result = runner.invoke(app, ["train", "--engine", "native", "--steps", "300", "--store", str(tmp_path / "store")])
        assert result.exit_code == 2
        assert "needs a C compiler" in result.output and "Traceback" not in result.output
        assert len(result.output.strip().splitlines()) == 1
    finally:
        native.clear_caches()
    assert not (tmp_path / "store" / "runs").exists() or not any((tmp_path / "store" / "runs").iterdir())


def test_a_forced_path_must_be_one_this_cpu_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("DDRIVE_NATIVE_CACHE", str(tmp_path / "cache"))
    native.clear_caches()
    try:
        monkeypatch.setenv(native.ISA_VARIABLE, "sse9")
        result = runner.invoke(app, ["train", "--engine", "native", "--steps", "300", "--store", str(tmp_path / "store")])
        assert result.exit_code == 2 and "Traceback" not in result.output
        assert "DDRIVE_NATIVE_ISA='sse9' is not a path of the native engine; use one of avx512, avx2, generic" in result.output
        # A CPU without AVX2 or AVX-512 (an ARM64 one, or an old x86): only the generic path, chosen by itself.
        monkeypatch.setattr(toolchain, "_cpu_bits", functools.cache(lambda: 0))
        monkeypatch.setenv(native.ISA_VARIABLE, "avx512")
        with pytest.raises(native.NativeEngineError, match="this CPU cannot run the avx512 path; it runs generic"):
            native.library()
        monkeypatch.delenv(native.ISA_VARIABLE)
        assert native.runnable_isas() == ("generic",) and native.selected_isa() == "generic"
        assert toolchain.isa_flags("generic") == ()  # plain C: the C library's fmaf, no FMA instructions assumed
    finally:
        native.clear_caches()


def test_a_failing_build_leaves_no_partial_library(tmp_path, monkeypatch):
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\n[ \"$1\" = --version ] && echo 'broken cc 1.0' && exit 0\necho 'error: no' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("DDRIVE_NATIVE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(broken))
    native.clear_caches()
    try:
        with pytest.raises(native.NativeEngineError, match="failed: error: no"):
            native.library()
    finally:
        native.clear_caches()
    assert list((tmp_path / "cache").iterdir()) == []


@requires_native
def test_cli_trains_and_evaluates_a_native_run(tmp_path):
    result = runner.invoke(app, ["train", "--engine", "native", "--steps", "400", "--store", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    assert '"run_id": "native-U-c8-gaussian-d0.8-s0-' in result.stdout
    evaluated = runner.invoke(app, ["eval", "latest", "--tests", "2", "--store", str(tmp_path), "--json"])
    assert evaluated.exit_code == 0, evaluated.output


@requires_native
def test_the_paper_tables_warn_when_a_store_mixes_engines(tmp_path, caplog):
    from ddrive.pipeline import evaluate_run, train
    from ddrive.report.dataset import load_tests
    from ddrive.store.files import Store

    store = Store(tmp_path)
    for engine in ("torch", "native"):
        evaluate_run(train(TrainConfig(steps=300, engine=engine), store).run_id, store, 2)
    with caplog.at_level("WARNING", logger="ddrive"):
        tests = load_tests(store)
    assert tests.num_rows == 4
    assert "several engines (1 of the native engine, 1 of the torch engine)" in caplog.text


@requires_native
def test_a_damaged_cached_kernel_is_built_again(tmp_path, monkeypatch):
    monkeypatch.setenv("DDRIVE_NATIVE_CACHE", str(tmp_path))
    path = ddpg_update.library_path(toolchain.compiler())
    path.write_bytes(b"not a shared library")
    ddpg_update._library.cache_clear()
    try:
        assert native.library().ddpg_update is not None
    finally:
        ddpg_update._library.cache_clear()
    assert path.read_bytes()[:4] == b"\x7fELF" and path.name in [p.name for p in tmp_path.iterdir()]
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def _trained_nets(recipe: str, steps: int) -> dict[str, torch.Tensor]:
    """A native population of U and Ω runs over several costs, seeds and (for DDPG) profiles."""
    extra = {"profile": "paper"} if recipe == "paper" else {}
    configs = [
        TrainConfig(**recipe_fields(recipe), input_type=i, cost=c, seed=s, steps=steps, engine="native", **(extra if s == 2 else {}))
        for i, c, s in (("U", "c8", 0), ("Omega", "c1", 1), ("U", "c5", 2), ("Omega", "c7", 3))
    ]
    trainer = PopulationTrainer(configs)
    initial = trainer.nets.actor.clone()
    trainer.run()
    nets = trainer.nets
    assert float((nets.actor - initial).abs().max()) > 1e-3  # the updates moved the actors
    return {name: getattr(nets, name).clone() for name in ("actor", "critic", "actor_target", "critic_target")} | {"critic_v": nets.critic_adam.v.clone()}


@requires_native
@pytest.mark.parametrize("recipe", ["paper", "parking+relnoise+td3+sincos"])
def test_every_vector_path_trains_the_same_bits(recipe, monkeypatch):
    """AVX-512, AVX2 and plain C round alike, so a run is the same run whichever path trained it."""
    results = {}
    for isa in RUNNABLE_ISAS:
        use_isa(monkeypatch, isa)
        results[isa] = _trained_nets(recipe, 700)
    reference = results[RUNNABLE_ISAS[0]]
    for isa, nets in results.items():
        for name, tensor in nets.items():
            assert torch.equal(tensor, reference[name]), (isa, name)
    assert "generic" in RUNNABLE_ISAS


def _arm64_compiler() -> list[str] | None:
    """A cross compiler for ARM64 Linux with its C library (Debian: gcc-aarch64-linux-gnu)."""
    return ["aarch64-linux-gnu-gcc"] if shutil.which("aarch64-linux-gnu-gcc") else None


@pytest.mark.skipif(_arm64_compiler() is None, reason="no ARM64 compiler here (apt-get install gcc-aarch64-linux-gnu); .ci/run installs one")
def test_the_generic_path_and_the_step_helpers_compile_for_arm64(tmp_path):
    compiler = _arm64_compiler()
    assert compiler is not None
    for name, flags in (("ddpg_update-generic", ddpg_update.kernel_flags("generic")), ("held_steps", ()), ("act", ()), ("uniforms", ())):
        source = toolchain.HERE / ("ddpg_update.c" if name.startswith("ddpg") else f"{name}.c")
        flags = tuple(f for f in flags if f != "-mfma")  # ARM64 has fused multiply-add in its base instruction set
        out = tmp_path / f"{name}.so"
        done = subprocess.run([*compiler, *toolchain.BASE_FLAGS, *flags, "-Wall", "-Werror", "-o", str(out), str(source), "-lm"], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        header = out.read_bytes()[:20]
        assert header[:4] == b"\x7fELF" and int.from_bytes(header[18:20], "little") == 183  # EM_AARCH64

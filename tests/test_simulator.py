"""The simulator seam: the kinematic environment is a ``Simulator`` made by name, the callers
reach it through the interface only, and a perturbed robot's single steps are its held periods."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import ddrive
from ddrive.errors import ConfigError
from ddrive.sim.env import BatchedDiffDrive, RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS
from ddrive.sim.perturbations import Latency, ModelMismatch, Perturbations
from ddrive.sim.simulator import KINEMATIC, SIMULATORS, BatchStep, Simulator, make_simulator, simulator_factory

PACKAGE = Path(ddrive.__file__).parent
CALLERS = ("sim/rollout.py", "evaluate/indicators.py", "evaluate/suites.py", "evaluate/controllers/aicardi.py", "evaluate/controllers/graceful.py", "evaluate/controllers/mppi.py", "evaluate/controllers/nmpc.py", "runs/suite_runs.py")


def _conforms(sim: Simulator) -> Simulator:
    """mypy checks that the argument is a ``Simulator``; at run time, that it has every member."""
    for name in ("specs", "params", "n_robots", "state", "episode_index", "episode_step", "limits", "reset", "start_states", "step", "step_held"):
        assert hasattr(sim, name), name
    return sim


def test_the_kinematic_simulator_is_the_batched_environment_made_by_name():
    specs = [RobotSpec("U", "c8", 0.8), RobotSpec("Omega", "c3", 1.0, "paper")]
    sim = _conforms(make_simulator(specs, [0, 1], DEFAULT_PARAMS))
    assert type(sim) is BatchedDiffDrive and simulator_factory(KINEMATIC) is BatchedDiffDrive and list(SIMULATORS) == [KINEMATIC, "mujoco"]
    direct = BatchedDiffDrive(specs, [0, 1], DEFAULT_PARAMS)
    assert np.array_equal(sim.state, direct.state)
    assert np.array_equal(sim.limits[0], DEFAULT_PARAMS.action_limits("U")) and np.isinf(sim.limits[1]).all()
    out = sim.step_held(np.array([[0.5, 0.3], [10.0, 8.0]]), np.array([3, 2]))
    assert isinstance(out, BatchStep) and out.executed is out.omega_v  # nothing stands between the command and the wheels
    with pytest.raises(ConfigError, match="unknown simulator 'gazebo'; allowed: 'kinematic', 'mujoco'"):
        make_simulator(specs, [0, 1], kind="gazebo")


def test_rollouts_validation_suites_and_controllers_reach_the_simulator_through_the_interface_only():
    """They import neither ``ddrive.sim.env`` nor a private name of a simulator."""
    for relative in CALLERS:
        tree = ast.parse((PACKAGE / relative).read_text())
        imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
        imported |= {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
        assert "ddrive.sim.env" not in imported, relative
        assert not [n for n in ast.walk(tree) if isinstance(n, ast.Name) and n.id == "BatchedDiffDrive"], relative


def test_no_module_reads_a_private_name_of_an_environment():
    private = set()
    for path in PACKAGE.rglob("*.py"):
        if path == PACKAGE / "sim" / "env.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                owner = node.value
                name = owner.attr if isinstance(owner, ast.Attribute) else owner.id if isinstance(owner, ast.Name) else ""
                if name in ("env", "numpy_env", "native_env", "sim", "simulator"):
                    private.add(f"{path.relative_to(PACKAGE)} {name}.{node.attr}")
    assert not private, private


@pytest.mark.parametrize("latency", [0, 1, 7])
def test_a_perturbed_robots_single_steps_are_its_held_periods_of_one_step(latency):
    """``step`` under a latency and a mismatch moves the robot as ``step_held`` of one step does,
    and reports the command that arrived as ``executed``."""
    specs = [RobotSpec("U", "c8", 0.8), RobotSpec("Omega", "c1", 1.0), RobotSpec("U", "c3", 1.0, "paper")]
    perturbed = [Perturbations(Latency(latency, latency), ModelMismatch(1.05, 0.96))] * 3
    single, held = (BatchedDiffDrive(specs, [0, 1, 2], DEFAULT_PARAMS, perturbed) for _ in range(2))
    gen = np.random.default_rng(2)
    for k in range(60):
        actions = gen.normal(0, 1, (3, 2)) * np.where(np.isfinite(single.limits), single.limits * 1.3, 2.0)
        a, b = single.step(actions), held.step_held(actions, np.ones(3, dtype=np.int64))
        for field in ("state", "final_state", "reward", "terminated", "truncated", "applied_action", "omega_v", "executed", "in_goal", "episode_step"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (k, field)
        if k < latency:
            assert not a.executed.any()

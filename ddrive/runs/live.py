"""Live training metrics that TensorBoard reads (``ddrive train|sweep --tensorboard DIR``).

While a population trains, every progress tick (each 250 transitions) writes, for each run into
``DIR/<run_id>/`` and for the whole population into ``DIR/population-<n>-<id>/``:

- ``train/episode_return``, ``train/success`` and ``train/episode_length``: the means over the
  training episodes that ended since the last tick (success: the episode ended in Q_s);
- ``loss/critic`` and ``loss/actor``: the last update's losses;
- ``q/mean``: the critic's mean value of the actor's actions on the last batch, −``loss/actor``
  (DDPG's and TD3's actor loss is −mean Q);
- ``noise/sigma``: the exploration σ at this step, the mean over the action's components;
- ``time/steps_per_second``: transitions per second of the population.

The x axis is the transition. It reads the trainer's state and never draws a random number, so a
run is the same, bit for bit, with and without it; the event files hold wall-clock times and
live outside the store's run folders. TensorBoard comes with ``pip install 'ddrive[live]'``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from ddrive.errors import ConfigError
from ddrive.learn.noise import annealed_sigma

FLUSH_SECONDS = 10
"""Event files are flushed this often, so that TensorBoard sees a run while it trains."""


def summary_writer() -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ConfigError("--tensorboard needs TensorBoard: pip install 'ddrive[live]'") from None
    return SummaryWriter


def check_folder(folder: Path, store_root: Path) -> str:
    """``folder`` as an absolute path for the workers, unless it lies in the store's run folders
    (whose every file is an artifact with a checksum); a ConfigError then."""
    absolute, runs = folder.expanduser().resolve(), (store_root / "runs").expanduser().resolve()
    if absolute == runs or runs in absolute.parents:
        raise ConfigError(f"--tensorboard {folder} lies inside the store's runs/ folder; give another folder (e.g. <store>/tensorboard)")
    if absolute.exists() and not absolute.is_dir():
        raise ConfigError(f"--tensorboard {folder} exists and is not a folder")
    return str(absolute)


def tick(trainer: Any, seen: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[list[tuple]]]:
    """Each run's critic and actor loss, its σ now (the mean over the action's components) and the
    episodes that ended since ``seen`` (updated in place): what both watchers show at a tick."""
    critic, actor = (np.asarray(loss.detach().numpy(), dtype=float) for loss in trainer.last_losses)
    noise = trainer.noise
    sigma = annealed_sigma(noise.sigma, noise.anneal_steps, int(trainer.step), noise.floor).mean(axis=1)
    new = []
    for m, rows in enumerate(trainer.recorder.rows):
        new.append(rows[seen[m] :])
        seen[m] = len(rows)
    return critic, actor, sigma, new


class TensorBoardLog:
    """One event folder per run and one for the population, written at each progress tick."""

    def __init__(self, folder: Path, run_ids: list[str], episodes_before: list[int] | None = None) -> None:
        writer = summary_writer()
        self.writers = [writer(str(folder / run_id), flush_secs=FLUSH_SECONDS) for run_id in run_ids]
        population = hashlib.sha256("\n".join(run_ids).encode()).hexdigest()[:8]
        self.population = writer(str(folder / f"population-{len(run_ids)}-{population}"), flush_secs=FLUSH_SECONDS) if len(run_ids) > 1 else None
        self.seen = list(episodes_before or [0] * len(run_ids))
        """Each run's episodes already written (a resumed run's from before its checkpoint count as written)."""

    def write(self, trainer: Any, steps_per_second: float) -> None:
        """The scalars of ``trainer`` (a ``PopulationTrainer``) at its current step."""
        step = int(trainer.step)
        critic, actor, sigma, ended = tick(trainer, self.seen)
        rows = []
        for m, writer in enumerate(self.writers):
            scalars = {"loss/critic": critic[m], "loss/actor": actor[m], "q/mean": -actor[m], "noise/sigma": sigma[m]}
            new = ended[m]
            if new:
                scalars |= {"train/episode_return": np.mean([r[3] for r in new]), "train/success": np.mean([r[8] for r in new]), "train/episode_length": np.mean([r[2] for r in new])}
            for name, value in scalars.items():
                writer.add_scalar(name, float(value), step)
            rows.append(scalars)
        if self.population is not None:
            for name in sorted({n for r in rows for n in r}):
                self.population.add_scalar(name, float(np.mean([r[name] for r in rows if name in r])), step)
            self.population.add_scalar("time/steps_per_second", float(steps_per_second), step)
        else:
            self.writers[0].add_scalar("time/steps_per_second", float(steps_per_second), step)

    def write_evaluations(self, step: int, points: dict[int, Any]) -> None:
        """The evaluation during training of the runs that evaluated at ``step`` (``EvalPoint`` by run index), as SB3's ``eval/`` scalars."""
        for m, point in points.items():
            for name in ("success_rate", "escape_rate", "mean_J_xy", "mean_return"):
                self.writers[m].add_scalar(f"eval/{name}", float(getattr(point, name)), step)
        if self.population is not None and points:
            self.population.add_scalar("eval/success_rate", float(np.mean([p.success_rate for p in points.values()])), step)

    def close(self) -> None:
        for writer in [*self.writers, *([self.population] if self.population is not None else [])]:
            writer.close()


LEARNING_SCHEMA = {
    "title": "ddrive.Learning",
    "description": "A population's training at one progress tick: the means over its runs (ddrive.runs.live).",
    "type": "object",
    "properties": {
        "step": {"type": "integer", "description": "Training transition"},
        "runs": {"type": "integer", "description": "Runs of the population"},
        "episode_return": {"type": ["number", "null"], "description": "Mean return of the episodes that ended since the last tick"},
        "success": {"type": ["number", "null"], "description": "Fraction of those episodes that ended in Q_s"},
        "critic_loss": {"type": "number"}, "actor_loss": {"type": "number"}, "q_mean": {"type": "number", "description": "−actor loss"},
        "sigma": {"type": "number", "description": "Exploration σ, mean over the action's components"},
        "steps_per_second": {"type": "number"},
    },
}


class FoxgloveLive:
    """A Foxglove WebSocket server (the ``foxglove-sdk`` package, ``pip install 'ddrive[live]'``)
    on 127.0.0.1 that shows the first run's robot (``/tf``: odom → base_link; ``/goal`` and
    ``/robot/footprint`` as in ddrive's MCAP logs) and the population's learning curve
    (``/ddrive/learning``) at every progress tick. Open it in Foxglove with "Open connection"."""

    def __init__(self, port: int, run_ids: list[str], delta: float, params: Any, episodes_before: list[int] | None = None) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("--live needs the Foxglove SDK: pip install 'ddrive[live]'") from None
        import json

        from ddrive.store import mcap_log

        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name="ddrive", host="127.0.0.1", port=port, context=self.context)
        except Exception as error:  # noqa: BLE001 - the SDK reports a taken port in its own way
            raise ConfigError(f"--live cannot listen on 127.0.0.1:{port} ({error})") from None
        schemas = mcap_log.schemas()

        def channel(topic: str, name: str, schema: dict) -> Any:
            return foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode()), message_encoding="json", context=self.context)

        self.tf = channel("/tf", "foxglove.FrameTransform", schemas["/tf"])
        self.scenes = {"/goal": channel("/goal", "foxglove.SceneUpdate", schemas["/goal"]), "/robot/footprint": channel("/robot/footprint", "foxglove.SceneUpdate", schemas["/goal"])}
        self.learning = channel("/ddrive/learning", "ddrive.Learning", LEARNING_SCHEMA)
        self.goal = mcap_log.goal_scene(delta, params.x_max, params.y_max)
        self.footprint = mcap_log.footprint_scene(params.half_track, params.wheel_radius)
        self.dt = params.dt
        self.seen = list(episodes_before or [0] * len(run_ids))
        """Each run's episodes already shown (a resumed run's from before its checkpoint count as shown)."""
        self.port = int(self.server.port)

    def write(self, trainer: Any, steps_per_second: float) -> None:
        import math

        step = int(trainer.step)
        stamp_ns = int(round(step * self.dt * 1e9))
        stamp = {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}
        theta, x, y = (float(v) for v in trainer.env.state[0])
        self.tf.log({"timestamp": stamp, "parent_frame_id": "odom", "child_frame_id": "base_link",
                     "translation": {"x": x, "y": y, "z": 0.0}, "rotation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}, log_time=stamp_ns)
        self.scenes["/goal"].log(self.goal, log_time=stamp_ns)
        self.scenes["/robot/footprint"].log(self.footprint, log_time=stamp_ns)
        critic, actor, sigma, ended = tick(trainer, self.seen)
        new = [row for rows in ended for row in rows]
        self.learning.log({
            "step": step, "runs": len(trainer.recorder.rows), "episode_return": float(np.mean([r[3] for r in new])) if new else None,
            "success": float(np.mean([r[8] for r in new])) if new else None, "critic_loss": float(critic.mean()), "actor_loss": float(actor.mean()),
            "q_mean": float(-actor.mean()), "sigma": float(sigma.mean()), "steps_per_second": float(steps_per_second),
        }, log_time=stamp_ns)

    def write_evaluations(self, step: int, points: dict[int, Any]) -> None:
        """Nothing: the live view shows the learning curve of training episodes."""

    def close(self) -> None:
        self.server.stop()

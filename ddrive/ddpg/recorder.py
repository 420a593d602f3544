"""Per-episode statistics and the step log of every k-th episode, for a population."""

from __future__ import annotations

import numpy as np

from ddrive.model import distance, heading_error

EPISODE_COLUMNS = ("episode", "first_step", "length", "return", "terminated", "truncated", "final_d", "final_alpha", "in_goal")
STEP_COLUMNS = ("episode", "k", "global_step", "theta", "x", "y", "action0", "action1", "omega", "v", "reward")


class EpisodeRecorder:
    """Accumulates each member's episode rows, and the steps of the episodes it logs."""

    def __init__(self, n_members: int, log_every: int) -> None:
        self.log_every = log_every
        self.returns = np.zeros(n_members)
        self.first_step = np.zeros(n_members, dtype=np.int64)
        self.rows: list[list[tuple]] = [[] for _ in range(n_members)]
        self.step_log: list[list[np.ndarray]] = [[] for _ in range(n_members)]

    def logged(self, episode_index: np.ndarray) -> np.ndarray:
        """Which members' current episode is logged step by step (0: none)."""
        if self.log_every <= 0:
            return np.zeros(len(episode_index), dtype=bool)
        return episode_index % self.log_every == 0

    def record(self, global_step: int, state: np.ndarray, out, episode_index: np.ndarray) -> None:
        """Add one step: ``state`` was acted on, ``out`` is the env's BatchStep."""
        self.returns += out.reward
        log = self.logged(episode_index)
        done = out.terminated | out.truncated
        if log.any():
            for m in np.flatnonzero(log):
                row = [episode_index[m], out.episode_step[m] - 1, global_step, *state[m], *out.applied_action[m], *out.omega_v[m], out.reward[m]]
                self.step_log[m].append(np.array(row, dtype=float))
                if done[m]:
                    final = [episode_index[m], out.episode_step[m], global_step + 1, *out.final_state[m]] + [np.nan] * 5
                    self.step_log[m].append(np.array(final, dtype=float))
        for m in np.flatnonzero(done):
            final = out.final_state[m]
            self.rows[m].append(
                (
                    int(episode_index[m]),
                    int(self.first_step[m]),
                    int(out.episode_step[m]),
                    float(self.returns[m]),
                    bool(out.terminated[m]),
                    bool(out.truncated[m]),
                    float(distance(final)),
                    float(heading_error(final)),
                    bool(out.in_goal[m]),
                )
            )
            self.returns[m] = 0.0
            self.first_step[m] = global_step + 1

    def episode_table(self, member: int) -> dict[str, np.ndarray]:
        """Columns of the member's finished episodes, with the mean reward per step."""
        rows = self.rows[member]
        columns = {name: np.array([r[i] for r in rows]) for i, name in enumerate(EPISODE_COLUMNS)}
        if rows:
            columns["mean_reward"] = columns["return"] / columns["length"]
        else:
            columns = {name: np.zeros(0) for name in EPISODE_COLUMNS} | {"mean_reward": np.zeros(0)}
        return columns

    def step_table(self, member: int) -> np.ndarray:
        """The logged steps of a member, [n, len(STEP_COLUMNS)]."""
        log = self.step_log[member]
        return np.stack(log) if log else np.zeros((0, len(STEP_COLUMNS)))

    def member_state(self, member: int) -> dict:
        episodes = np.array(self.rows[member], dtype=float).reshape(-1, len(EPISODE_COLUMNS))
        return {
            "episodes": episodes,
            "steps": self.step_table(member),
            "return": float(self.returns[member]),
            "first_step": int(self.first_step[member]),
        }

    def load_member_state(self, member: int, state: dict) -> None:
        kinds = (int, int, int, float, bool, bool, float, float, bool)
        self.rows[member] = [tuple(kind(v) for kind, v in zip(kinds, row)) for row in np.asarray(state["episodes"])]
        steps = np.asarray(state["steps"])
        self.step_log[member] = list(steps) if len(steps) else []
        self.returns[member] = state["return"]
        self.first_step[member] = state["first_step"]

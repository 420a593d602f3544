"""Per-episode statistics and the step log of every k-th episode, for a population."""

from __future__ import annotations

import numpy as np

from ddrive.sim.model import distance, heading_error

EPISODE_COLUMNS = ("episode", "first_step", "length", "episode_return", "terminated", "truncated", "final_d", "final_alpha", "in_goal")
STEP_COLUMNS = ("episode", "k", "global_step", "theta", "x", "y", "action0", "action1", "omega", "v", "reward")


class EpisodeRecorder:
    """Accumulates each member's episode rows, and the steps of the episodes it logs."""

    def __init__(self, n_members: int, log_every: int) -> None:
        self.log_every = log_every
        self.returns = np.zeros(n_members)
        self.first_step = np.zeros(n_members, dtype=np.int64)
        self.rows: list[list[tuple]] = [[] for _ in range(n_members)]
        self._blocks: list[tuple[np.ndarray, np.ndarray]] = []  # (members, rows) of logged steps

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
            members = np.flatnonzero(log)
            n = len(members)
            rows = np.empty((n, len(STEP_COLUMNS)))
            rows[:, 0] = episode_index[members]
            rows[:, 1] = out.episode_step[members] - 1
            rows[:, 2] = global_step
            rows[:, 3:6] = state[members]
            rows[:, 6:8] = out.applied_action[members]
            rows[:, 8:10] = out.omega_v[members]
            rows[:, 10] = out.reward[members]
            self._blocks.append((members, rows))
            ended = members[done[members]]
            if len(ended):
                finals = np.full((len(ended), len(STEP_COLUMNS)), np.nan)
                finals[:, 0] = episode_index[ended]
                finals[:, 1] = out.episode_step[ended]
                finals[:, 2] = global_step + 1
                finals[:, 3:6] = out.final_state[ended]
                self._blocks.append((ended, finals))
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
            columns["mean_reward"] = columns["episode_return"] / columns["length"]
        else:
            columns = {name: np.zeros(0) for name in EPISODE_COLUMNS} | {"mean_reward": np.zeros(0)}
        return columns

    def step_tables(self) -> list[np.ndarray]:
        """The logged steps of every member, each [n, len(STEP_COLUMNS)] in time order."""
        if not self._blocks:
            return [np.zeros((0, len(STEP_COLUMNS))) for _ in self.rows]
        members = np.concatenate([m for m, _ in self._blocks])
        rows = np.concatenate([r for _, r in self._blocks])
        self._blocks = [(members, rows)]  # compact, so the next call is cheap
        order = np.argsort(members, kind="stable")
        bounds = np.searchsorted(members[order], np.arange(len(self.rows) + 1))
        return [rows[order[bounds[m] : bounds[m + 1]]] for m in range(len(self.rows))]

    def member_states(self) -> list[dict]:
        """What each member needs to resume its records."""
        tables = self.step_tables()
        return [
            {
                "episodes": np.array(self.rows[m], dtype=float).reshape(-1, len(EPISODE_COLUMNS)),
                "steps": tables[m],
                "return": float(self.returns[m]),
                "first_step": int(self.first_step[m]),
            }
            for m in range(len(self.rows))
        ]

    def load_member_states(self, states: list[dict]) -> None:
        kinds = (int, int, int, float, bool, bool, float, float, bool)
        blocks = []
        for m, state in enumerate(states):
            self.rows[m] = [tuple(kind(v) for kind, v in zip(kinds, row, strict=True)) for row in np.asarray(state["episodes"])]
            steps = np.asarray(state["steps"], dtype=float)
            if len(steps):
                blocks.append((np.full(len(steps), m), steps))
            self.returns[m] = state["return"]
            self.first_step[m] = state["first_step"]
        if blocks:  # restore the time order across members
            members = np.concatenate([b[0] for b in blocks])
            rows = np.concatenate([b[1] for b in blocks])
            order = np.argsort(rows[:, 2], kind="stable")
            self._blocks = [(members[order], rows[order])]
        else:
            self._blocks = []

"""Shared by the resume tests: a population trained straight through, and the same one resumed."""

from __future__ import annotations

from ddrive.learn.trainer import PopulationTrainer


def whole_and_resumed(configs: list, stop_at: int) -> tuple[PopulationTrainer, PopulationTrainer]:
    """The population trained to the end, and one stopped at ``stop_at``, saved and resumed from
    its member states to the end."""
    whole = PopulationTrainer(configs)
    whole.run()
    first = PopulationTrainer(configs)
    first.run(stop_at)
    resumed = PopulationTrainer(configs)
    resumed.load_member_states(list(first.member_states()))
    resumed.run()
    return whole, resumed

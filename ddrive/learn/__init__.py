"""Learning: DDPG (and its TD3 options) for a population of independent runs: the config and
recipes, stacked networks, replay, exploration noise, the trainer and the engines that compute
its updates (``engines``; the C one in ``native/``)."""

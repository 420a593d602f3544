"""DDPG for a population of independent runs: stacked networks, replay, the trainer."""

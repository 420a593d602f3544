"""Sweeps: the experiment grid, shards, and the backends that train it."""

"""The robot and its world: kinematics, rewards, perturbations and the simulators that step them.

The lowest layer above ``ddrive.errors`` and ``ddrive.rng``: nothing here knows of learning,
evaluation or the store. ``simulator`` is the seam a second simulator plugs into;
``perturbations`` holds every way a world can differ from the nominal one.
"""

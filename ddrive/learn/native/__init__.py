"""The native engine: a population's training in C, member by member, with the torch engine's
update and NumPy's and torch's bits everywhere else.

Its parts, one module each:

- ``toolchain``: compiling the C files into a cache folder, the CPU probe and the choice of the
  update kernel's vector path (``avx512``, ``avx2`` or ``generic``, the same bits);
- ``structs``: the structs C shares with Python, and the check of their layout when a library
  is loaded;
- ``ddpg_update``: ``NativeUpdate``, each member's whole DDPG or TD3 step (``ddpg_update.c``);
- ``held``: whole held control periods of the environment (``held_steps.c``);
- ``act``: the actor's action (``act.c``);
- ``uniforms``: the counter-based uniform draws (``uniforms.c``);
- ``engine``: getting all of it ready on this machine.

``ddrive.learn.engines.NativeEngine`` builds them for a population; nothing here is installed
for the process. The names below are kept here for the benchmarks and older imports.
"""

from ddrive.learn.native.ddpg_update import NativeUpdate, library
from ddrive.learn.native.engine import clear_caches, prepare, unavailable_reason
from ddrive.learn.native.toolchain import ISA_VARIABLE, ISAS, NativeEngineError, runnable_isas, selected_isa

__all__ = [
    "ISAS", "ISA_VARIABLE", "NativeEngineError", "NativeUpdate", "clear_caches", "library", "prepare", "runnable_isas", "selected_isa", "unavailable_reason",
]

"""Runs in a store: their record, training, artifacts and validation.

- ``record``: the typed run record (``run.json``), one reader and one writer;
- ``training``: train runs as populations, checkpoint and resume them;
- ``artifacts``: the actor, episode and test files a run writes, and reading them back verified;
- ``validation``: validate trained runs (and reference controllers) and write ``eval/``.

``ddrive.pipeline`` gathers the functions most callers need.
"""

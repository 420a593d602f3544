"""``python -m ddrive`` is the ``ddrive`` command."""

from ddrive.cli import main

main()

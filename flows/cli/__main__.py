"""``python -m flows.cli``: the ``pilot`` command."""

from flows.cli import main

main()

"""``python -m hexcal``: the same as the ``hexcal`` command."""

from .cli import main

main()

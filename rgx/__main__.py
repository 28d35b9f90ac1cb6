"""``python -m rgx``: the same command line as the ``rgx`` script."""

from rgx.cli import main

main()

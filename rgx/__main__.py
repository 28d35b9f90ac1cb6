"""``python -m rgx``: the same command line as the ``rgx`` script.

May import: rgx.cli.
"""

from rgx.cli import main

main()

"""The ``rgx`` command line: builds the configuration once and runs one job.

One module a group of commands; :mod:`rgx.cli.common` holds what they share. Importing the
package registers every command on :data:`app`, in the order ``rgx --help`` lists them.

May import: any part of rgx.
"""

# ruff: noqa: I001  (the import order is the order of the commands in --help)
from rgx.cli.common import app, main
from rgx.cli import planning, nodes, recording, team, bench, rogue

__all__ = ["app", "bench", "main", "nodes", "planning", "recording", "rogue", "team"]

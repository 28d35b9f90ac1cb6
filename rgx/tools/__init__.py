"""Tools for testing a team from outside: ``rogue`` sends invalid messages on every key.

May import: rgx.tools, rgx.transport, rgx.protocol, rgx.algo.
"""

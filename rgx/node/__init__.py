"""What every node process is built from: the serving loop that runs a pure core against
the bus (``serving``), the plan worker that keeps OR-Tools off the event loop
(``planjob``), and signals, logging and the Zenoh session of one process (``process``).

May import: rgx.node, rgx.transport, rgx.protocol, rgx.algo.
"""

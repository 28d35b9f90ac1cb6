"""What every node process is built from: the one core API (:class:`serving.NodeCore`:
``handle``, ``next_deadline``, ``tick``, plans) and the one runner that serves any such
core against the bus (``serving``), state tables (``states``), the plan worker that keeps
OR-Tools off the event loop (``planjob``), and signals, logging and the Zenoh session of
one process (``process``).

May import: rgx.node, rgx.transport, rgx.protocol, rgx.algo.
"""

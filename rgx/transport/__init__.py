"""The transport: the :class:`~rgx.transport.bus.Bus` interface with its Zenoh and
in-memory implementations (``bus``), maps as tiles on the wire and whole maps by query
(``tiles``, ``maplink``), and the TLS credentials and router access rules of a secure
deployment (``secure``).

``rgx.transport.bus`` is the only module of rgx that imports zenoh.

May import: rgx.transport, rgx.protocol, rgx.algo (grid types, for maps as tiles), rgx.fileio.
"""

"""rgx: RegionGraph hierarchical multi-robot exploration over Eclipse Zenoh.

The parts, from the bottom up; each part's docstring says what it may import of rgx, and
``tests/test_layers.py`` holds the code to it:

- ``rgx.algo``: the method's computation, pure (numpy, scipy, OR-Tools, numba; no I/O);
- ``rgx.fileio``, ``rgx.maps``: atomic file writes; map files and the built-in maps;
- ``rgx.protocol``: the messages, their keys and their codec;
- ``rgx.transport``: the bus (the only zenoh import) and secure deployment;
- ``rgx.node``: what every planning node is built from (serving loop, plan worker, process);
- ``rgx.recording``: recordings, the live view, pictures, videos and ROS bags;
- ``rgx.center``, ``rgx.client``, ``rgx.sim_world``: the three nodes, each a pure core and a
  runner;
- ``rgx.team``, ``rgx.evaluation``, ``rgx.tools``: a local team, the benchmark, the rogue;
- ``rgx.cli``: the command line.

May import: nothing of rgx.
"""

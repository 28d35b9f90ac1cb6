"""``rgx team``: a whole local team, every node its own OS process, on a loopback router.

The team process starts a Zenoh router, the world simulator, the center and one client
per robot (``python -m rgx ...``), waits for every node's liveliness token, sends the
start command, shows progress, and stops everything when the center announces that the
exploration is complete (or on Ctrl-C, a time limit, or the router or simulator dying). It
then writes a results folder: the final merged map (map_server format), trajectories,
metrics and a picture. Nothing is left running: children get SIGTERM, then SIGKILL.

A center or client that dies does not end the run: the rest of the team is built to carry
on (see :mod:`rgx.center` and :mod:`rgx.client`), and the run completes when the center
says so or, with no center up, when every client left reports that it found nothing more
to explore on its own. ``faults`` injects failures on a schedule (``kill:client-r2@60``:
SIGKILL at 60 simulated seconds; ``stop:client-r2@60+30``: SIGSTOP, SIGCONT 30 s later;
``restart:center@60+10``: SIGKILL, start again 10 s later) and the metrics record when the
team noticed. The results are checkpointed while the team runs (every
``checkpoint_s``), into a ``<folder>.partial-*`` folder renamed to the results folder at
the end, so even a killed team process leaves what was explored.

The modules: ``options`` (options and faults), ``launch`` (processes), ``monitor`` (what
the bus shows), ``display``, ``results`` and ``supervisor`` (:func:`run_team`).

May import: rgx.team, rgx.recording, rgx.transport, rgx.maps, rgx.protocol, rgx.algo,
rgx.fileio.
"""

from rgx.team.launch import free_port
from rgx.team.monitor import Monitor
from rgx.team.options import Fault, TeamOptions
from rgx.team.supervisor import TeamReport, run_team

__all__ = ["Fault", "Monitor", "TeamOptions", "TeamReport", "free_port", "run_team"]

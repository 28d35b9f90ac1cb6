"""Evaluation: the baselines' framework, the simulated-clock benchmark and its report,
the full-knowledge reference, the planner benchmark (``rgx bench-plan``) and the kernels'
precompiling (``rgx precompile``).

The benchmark drives the same node cores as a live team, on a simulated clock.

May import: rgx.evaluation, rgx.center, rgx.client, rgx.sim_world, rgx.node,
rgx.recording, rgx.maps, rgx.protocol, rgx.algo, rgx.fileio.
"""

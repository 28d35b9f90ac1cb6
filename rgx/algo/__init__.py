"""The method's computation: occupancy grids, frontiers, the RRG, viewpoints, the
partition into regions, the RegionGraph, routing, the planner and the baselines.

Pure: numpy, scipy, OR-Tools and numba only, with no I/O, no clock but the solver's own
time guard, and no bus. The same functions run live, in tests and in the benchmark.

May import: rgx.algo.
"""

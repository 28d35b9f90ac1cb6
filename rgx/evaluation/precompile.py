"""Compile rgx's numba kernels once, in one process, before the processes that use them.

numba keeps a kernel's machine code on disk (``cache=True``, see :mod:`rgx.algo.kernels`),
keyed by the source file's stamp, numba's version and the CPU. A fresh install, a fresh
clone or an upgrade has none, and every process then compiles what it calls the first
time it calls it: about 20 s of one core for the center's first plan alone. In a live
16-robot team that is 18 processes compiling the same kernels at once on two cores, and
the center's first plan (which every robot waits for) came 16-28 s after the start.

:func:`precompile` compiles them instead, serially, by running tiny benchmark-mode
episodes (:func:`episodes`) through the same cores as a live team, so that every kernel
is compiled for the argument types a run gives it; and only when :func:`cold_kernels`
finds a kernel with no machine code cached for this machine. ``rgx team`` runs it before
it starts the nodes (``python -m rgx.evaluation.precompile``, which skips the CLI's
imports); ``rgx precompile`` does it by hand, for example once on each robot after an
install. ``rgx bench`` runs it in each worker before each run.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

from rgx.algo import descent, kernels, traversable

if TYPE_CHECKING:
    from rgx.evaluation.simrun import RunSpec

KERNEL_MODULES: tuple[ModuleType, ...] = (kernels, descent, traversable)
"""The modules whose ``@njit(cache=True)`` functions make up rgx's kernels."""


def episodes() -> list[RunSpec]:
    """What :func:`precompile` runs: 20 simulated seconds of two robots on the campus map,
    with rgx's center and with the greedy baseline's (``--method gre``). Together they call
    every kernel that a run calls but for :data:`NOT_IN_A_RUN`, with the argument types a
    run gives it: the simulator's sensing, the center's plan (the compiled routing descent
    included), the clients' local plans and the benchmark's bookkeeping. 21-26 s of one
    core on a cold cache."""
    from rgx.evaluation.simrun import RunSpec

    return [
        RunSpec(method=m, map_name="campus", robots=2, compute_time="ignored", time_cap_s=20.0)
        for m in ("rgx", "gre")
    ]


def _kernels() -> Iterator[tuple[str, Any]]:
    """(``module.name``, numba dispatcher) of every kernel in :data:`KERNEL_MODULES`."""
    from numba.core.registry import CPUDispatcher

    for module in KERNEL_MODULES:
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher):
                yield f"{module.__name__}.{name}", value


def _machine() -> tuple[Any, ...]:
    """numba's key for this machine's CPU, as its cache indexes record it."""
    from numba.core.registry import cpu_target

    return tuple(cpu_target.target_context.codegen().magic_tuple())


NOT_IN_A_RUN: frozenset[str] = frozenset(
    {"rgx.algo.kernels._held_karp", "rgx.algo.kernels._unknown_in_view"}
)
"""Kernels that no run with the default settings calls (the "held-karp" routing back end
and the view-gain estimate, for the tests and the experiments that ask for them): they
compile when first used, as before."""


def cold_kernels() -> list[str]:
    """The kernels (``module.name``) with no machine code cached for this machine, this
    numba and their module's source as it is now, but for :data:`NOT_IN_A_RUN`; every
    kernel if numba's cache cannot be read the way this expects.

    An install, an upgrade or an edit changes a module's source stamp, which makes every
    entry of its kernels stale at once; a process that called some kernels already (the
    team's supervisor measures the map with a few) leaves the others cold.
    """
    kernels = list(_kernels())
    try:
        machine = _machine()
        return [
            name
            for name, d in kernels
            if name not in NOT_IN_A_RUN
            # {} when absent or stale
            and not any(tuple(key[1]) == machine for key in d._cache._cache_file._load_index())
        ]
    except (AttributeError, TypeError, IndexError, OSError):
        # numba's cache internals moved: compiling again costs seconds, never a wrong result.
        return [name for name, _ in kernels]


@dataclass(frozen=True)
class Precompiled:
    """What :func:`precompile` did."""

    cold: tuple[str, ...]
    """The kernels found cold (nothing was run when empty)."""
    compiled: int
    """Kernel signatures compiled (and written to numba's cache)."""
    loaded: int
    """Kernel signatures loaded from numba's cache."""
    seconds: float

    def describe(self) -> str:
        if not self.cold:
            return "rgx's kernels are compiled already (numba's cache)"
        return (
            f"compiled {self.compiled} kernel signatures ({self.loaded} cached already) "
            f"in {self.seconds:.1f} s"
        )


def _cache_counts() -> tuple[int, int]:
    """(compiled, loaded) signatures so far in this process, over every kernel."""
    compiled = loaded = 0
    for _, d in _kernels():
        compiled += sum(d.stats.cache_misses.values())
        loaded += sum(d.stats.cache_hits.values())
    return compiled, loaded


def precompile(*, force: bool = False, announce: Callable[[], None] | None = None) -> Precompiled:
    """Compile rgx's kernels into numba's cache if one of them is cold (always with
    ``force``), by running :func:`episodes`; ``announce`` is called first when it does."""
    t0 = time.perf_counter()
    cold = cold_kernels()
    if force and not cold:
        cold = ["forced"]
    if not cold:
        return Precompiled((), 0, 0, time.perf_counter() - t0)
    if announce is not None:
        announce()
    for spec in episodes():
        run_once(spec)
    compiled, loaded = _cache_counts()
    return Precompiled(tuple(cold), compiled, loaded, time.perf_counter() - t0)


def run_once(spec: RunSpec) -> object:
    """:func:`rgx.evaluation.simrun.run_once`, imported only when a kernel is cold (the
    nodes' modules cost a second of imports that a warm check does not need)."""
    from rgx.evaluation.simrun import run_once as run

    return run(spec)


ANNOUNCEMENT = (
    "rgx: compiling the kernels into numba's cache, once after an install or an upgrade "
    "(about 30 s of one core)"
)
"""What :func:`main` says on stderr before it compiles (and only then)."""


def main(force: bool = False) -> None:
    """``rgx precompile`` and ``python -m rgx.evaluation.precompile``: say on stderr that
    the kernels compile (when they do), compile them, and print what was done on stdout."""
    done = precompile(
        force=force, announce=lambda: print(ANNOUNCEMENT, file=sys.stderr, flush=True)
    )
    print(done.describe(), flush=True)


if __name__ == "__main__":  # what `rgx team` runs first
    main()

"""The progress of a running team: a rich progress bar on a terminal, a log line every
5 s otherwise.
"""

from __future__ import annotations

import logging
import sys
import time

from rgx.team.monitor import (
    Monitor,
)

log = logging.getLogger("rgx.team")


class Display:
    """A rich progress bar on a terminal; a log line every 5 s otherwise."""

    def __init__(self, enabled: bool, monitor: Monitor) -> None:
        self.monitor = monitor
        self.enabled = enabled
        self._last = 0.0
        self._bar = None
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, Progress, TextColumn

            self._bar = Progress(
                TextColumn("explored"),
                BarColumn(),
                TextColumn("{task.percentage:>5.1f}%"),
                TextColumn("{task.fields[info]}"),
                transient=False,
            )
            self._task = self._bar.add_task("explored", total=100.0, info="")
            self._bar.start()

    def _info(self) -> str:
        m = self.monitor
        t = m.elapsed
        states = " ".join(f"{r}:{tr.state}" for r, tr in m.tracks.items())
        return f"t={t:6.0f} s  {states}"

    def update(self) -> None:
        if not self.enabled:
            return
        share = 100 * self.monitor.explored_share
        if self._bar is not None:
            self._bar.update(self._task, completed=share, info=self._info())
        elif time.monotonic() - self._last > 5.0:
            self._last = time.monotonic()
            print(f"explored {share:5.1f}%  {self._info()}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()

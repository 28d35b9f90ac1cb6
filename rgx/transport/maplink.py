"""A process's maps on the bus: tiles out, tiles in, and snapshots on request.

:class:`MapLink` is :class:`~rgx.transport.tiles.MapWire` bound to a bus. A map this
process sends goes out as the tiles that changed, and a queryable on its key answers with
the whole map (declared with the first message of that map). A map it receives reaches
the caller whole, once the link holds every update of it; when it joined late or missed
one, the link asks the sender's queryable for a snapshot: at most one question per map
every :attr:`retry_s`, and one more then if the map is still incomplete. So a restarted
center, a node that joins late and a live viewer get the whole picture without anyone
re-sending everything, and a lost update is repaired.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Final

from rgx.protocol import DropCounter, Keys, MapTiles, MapUpdate, Message, encode
from rgx.transport.bus import Bus
from rgx.transport.tiles import MapWire

__all__ = ["RETRY_S", "MapLink"]

log = logging.getLogger("rgx.transport")

RETRY_S: Final = 1.0
"""Wall seconds before a map still incomplete is asked for again."""

Deliver = Callable[[str, MapUpdate], None]


class MapLink:
    """Maps as tiles on ``bus``.

    Args:
        bus: the bus.
        drops: counts replies that do not decode or do not match their key.
        deliver: called on the event loop with (key, whole map) for a map completed by a
            snapshot (maps completed by an update are returned by :meth:`receive`).
        wall: the wall clock for :attr:`retry_s`.
    """

    def __init__(
        self,
        bus: Bus,
        drops: DropCounter,
        deliver: Deliver,
        *,
        wall: Callable[[], float] = time.monotonic,
        retry_s: float = RETRY_S,
    ) -> None:
        self.bus, self.drops, self.deliver = bus, drops, deliver
        self.wire = MapWire()
        self.wall, self.retry_s = wall, retry_s
        self._served: set[str] = set()
        self._asked: dict[str, float] = {}
        self._later: dict[str, asyncio.TimerHandle] = {}
        self._tasks: set[asyncio.Task[None]] = set()
        self.snapshots_asked = 0
        self.snapshots_served = 0

    # -- sending ---------------------------------------------------------------------------

    def outgoing(self, msg: Message) -> Message:
        """What to publish for ``msg``: its tiles for a map, else ``msg`` itself."""
        out = self.wire.outgoing(msg)
        if isinstance(out, MapTiles) and out.source not in self._served:
            self._served.add(out.source)
            self.bus.declare_queryable(Keys.maps(out.source), self._answer)
        return out

    def _answer(self, key: str) -> bytes | None:
        snap = self.wire.snapshot(key.rsplit("/", 1)[-1])
        if snap is None:
            return None
        self.snapshots_served += 1
        return encode(snap)

    # -- receiving -------------------------------------------------------------------------

    def receive(self, key: str, msg: MapTiles) -> MapUpdate | None:
        """The whole map once ``msg`` completes it, else None (and a snapshot is asked)."""
        update = self.wire.incoming(msg)
        if update is None:
            self.ask(msg.source)
        return update

    def ask(self, source: str) -> None:
        """Ask for the snapshot of ``source``'s map, unless a question is out or was
        asked less than :attr:`retry_s` ago."""
        now = self.wall()
        wait = self._asked.get(source, -float("inf")) + self.retry_s - now
        if wait > 0:  # asked just now: ask again then, if it is still needed
            if source not in self._later:
                self._later[source] = asyncio.get_running_loop().call_later(
                    wait, self._ask_again, source
                )
            return
        self._asked[source] = now
        self.snapshots_asked += 1
        task = asyncio.get_running_loop().create_task(self._fetch(source))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    def _ask_again(self, source: str) -> None:
        self._later.pop(source, None)
        receiver = self.wire.receivers.get(source)
        if receiver is not None and receiver.needs_snapshot:
            self.ask(source)

    async def _fetch(self, source: str) -> None:
        key = Keys.maps(source)
        try:
            replies = await self.bus.query(key)
        except Exception as exc:  # a failed question is asked again later
            log.debug("snapshot query on %s failed: %s", key, exc)
            return
        for sample in replies:
            msg = self.drops.sample(sample.key, sample.payload, MapTiles)
            if msg is None or not msg.full or msg.source != source:
                continue
            update = self.wire.incoming(msg)
            if update is not None:
                log.info(
                    "map %s: the whole map from its sender (%d tiles, seq %d)",
                    source, len(msg.tiles()), msg.seq,
                )  # fmt: skip
                self.deliver(key, update)

    async def aclose(self) -> None:
        for handle in self._later.values():
            handle.cancel()
        self._later.clear()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task

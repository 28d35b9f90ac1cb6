"""Where a recorder's channels go: an MCAP file (:func:`open_recording`), a Foxglove
WebSocket server (:func:`start_live_view`), or both (:class:`RecordSession`); and
``rgx view``'s loop (:func:`run_view`).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import foxglove
from foxglove.mcap import MCAPWriteOptions
from foxglove.websocket import ServerListener, WebSocketServer

from rgx.algo.grid import BoolArray
from rgx.protocol import (
    Keys,
    MapTiles,
    topic_of,
)
from rgx.recording.channels import (
    METADATA_NAME,
    TOPIC_MAP,
    TOPIC_MAP_TILES,
    TOPIC_REGION_TILES,
    TOPIC_REGIONS,
)
from rgx.recording.recorder import (
    Recorder,
)
from rgx.transport.bus import Bus
from rgx.transport.maplink import MapLink

log = logging.getLogger("rgx.record")


CHUNK_BYTES: Final = 256 * 1024


"""Uncompressed size of an MCAP chunk. A writer that is killed loses the chunk it has not
closed; with the map as tiles, a chunk of the SDK's default size (1 MiB) can hold minutes
of a small team's run, this one some tens of seconds."""


_WRITE_OPTIONS: Final = MCAPWriteOptions(chunk_size=CHUNK_BYTES)


@contextmanager
def open_recording(
    path: str | Path, context: foxglove.Context, *, overwrite: bool = False
) -> Iterator[foxglove.MCAPWriter]:
    """An MCAP file receiving every channel of ``context`` while inside; closed (and
    complete, with its summary and index) on the way out, also after an error. It is
    written next to its final name and moved there when closed, so ``path`` is never a
    half-written file."""
    target = Path(path)
    if target.exists() and not overwrite:
        raise FileExistsError(f"recording {target} exists; choose another name")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"folder {target.parent} of the recording does not exist")
    part = target.with_name(f".{target.name}.partial")
    writer = foxglove.open_mcap(
        part, allow_overwrite=True, context=context, writer_options=_WRITE_OPTIONS
    )
    try:
        yield writer
    finally:
        writer.close()
        part.replace(target)


KEYFRAME_TOPICS: Final = frozenset({TOPIC_MAP, TOPIC_REGIONS})


"""The whole-grid channels, which recordings keep (for seeking and the exporters) and the
live view leaves out: on a 200 x 200 m map one such grid is 20 MB."""


@dataclass
class LiveView:
    """A Foxglove WebSocket server serving a recorder's channels."""

    server: WebSocketServer
    host: str

    @property
    def port(self) -> int:
        return int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def banner(self) -> str:
        return (
            f"live view: open Foxglove (app.foxglove.dev or the desktop app), "
            f"'Open connection', Foxglove WebSocket, {self.url}; in a 3D panel, show "
            f"{TOPIC_MAP_TILES} and {TOPIC_REGION_TILES}"
        )

    def stop(self) -> None:
        self.server.stop()


class _Rejoin(ServerListener):
    """Tells the recorder when a viewer subscribes, so it sends the current state."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.recorder.resend(str(channel.topic))


def start_live_view(
    context: foxglove.Context,
    host: str = "127.0.0.1",
    port: int = 8765,
    recorder: Recorder | None = None,
) -> LiveView:
    """Serve ``context``'s channels over the Foxglove WebSocket protocol (port 0: any free
    port), all but the whole-grid keyframes (:data:`KEYFRAME_TOPICS`): a viewer has the
    tiles, which carry only what changed. With ``recorder``, a viewer that subscribes gets
    the current map and regions (every tile), subtasks and goals at once. OSError with the
    address if it cannot listen."""
    try:
        server = foxglove.start_server(
            name="rgx",
            host=host,
            port=port,
            context=context,
            session_id=str(time.time_ns()),
            server_listener=_Rejoin(recorder) if recorder is not None else None,
            channel_filter=lambda channel: channel.topic not in KEYFRAME_TOPICS,
        )
    except Exception as exc:  # the SDK raises its own error types for bind failures
        raise OSError(f"cannot serve the live view on {host}:{port}: {exc}") from exc
    return LiveView(server, host)


class RecordSession:
    """A recorder with its sinks: an MCAP file, a live view, or both; :meth:`close` logs
    what is pending and closes them (the file complete and in place)."""

    def __init__(
        self,
        *,
        record: Path | None = None,
        live: tuple[str, int] | None = None,
        robots: Sequence[str] = (),
        observable: BoolArray | None = None,
        metadata: dict[str, str] | None = None,
    ) -> None:
        """``metadata``: what the run is (map, method, seed...), written into the file as
        its ``rgx`` metadata record, with the robots in colour order."""
        self.context = foxglove.Context()
        self.path = record
        self.live: LiveView | None = None
        self._sinks = ExitStack()
        try:
            if record is not None:
                writer = self._sinks.enter_context(open_recording(record, self.context))
                info = {"robots": ",".join(robots), **(metadata or {})}
                writer.write_metadata(METADATA_NAME, {k: str(v) for k, v in info.items()})
            self.recorder = Recorder(self.context, robots=robots, observable=observable)
            if live is not None:
                self.live = start_live_view(self.context, *live, recorder=self.recorder)
                self._sinks.callback(self.live.stop)
        except BaseException:
            self._sinks.close()
            raise
        self.closed = False

    def close(self) -> dict[str, object]:
        """Finish and close; what was recorded (for the metrics)."""
        if self.closed:
            return {}
        self.closed = True
        try:
            stats = self.recorder.finish()
        finally:
            self._sinks.close()
        out: dict[str, object] = {
            "messages": dict(sorted(stats.messages.items())),
            "first_t_s": stats.first_t,
            "last_t_s": stats.last_t,
        }
        if self.path is not None and self.path.exists():
            out["path"] = str(self.path)
            out["bytes"] = self.path.stat().st_size
        return out


async def run_view(bus: Bus, recorder: Recorder, stop: asyncio.Event) -> None:
    """Feed ``recorder`` with everything on ``bus`` until ``stop`` is set (``rgx view``)."""
    everything = bus.subscribe("**", policy="fifo", depth=1 << 14)
    live = bus.watch_liveliness(Keys.ALIVE_ALL)
    # Maps come as tiles; one that joined late is completed by a snapshot query.
    maps = MapLink(bus, recorder.drops, recorder.feed)
    try:
        while not stop.is_set():
            s = await everything.get(wait_s=0.1)
            while s is not None:
                topic = topic_of(s.key)
                is_map = topic is not None and topic.type is MapTiles
                tiles = recorder.drops.sample(s.key, s.payload, MapTiles) if is_map else None
                if tiles is not None:
                    update = maps.receive(s.key, tiles)
                    if update is not None:
                        recorder.feed(s.key, update)
                else:
                    recorder.feed_sample(s)
                s = everything.get_nowait()
            while (ev := live.get_nowait()) is not None:
                recorder.event(recorder.t, f"{ev.key} {'up' if ev.payload == b'1' else 'gone'}")
            recorder.advance(recorder.t)
    finally:
        everything.close()
        live.close()
        await maps.aclose()

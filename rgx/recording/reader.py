"""Reading a recording back (``rgx render``, ``rgx export-ros``): :class:`RecordingReader`
gives its channels, robots, time span and run metadata when opened, then its messages,
decoded when asked for; also one cut short by a killed writer.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

from rgx.recording.channels import (
    METADATA_NAME,
    pose_topic,
)

log = logging.getLogger("rgx.record")


class RecordingError(ValueError):
    """A file that is not a readable rgx recording (the message says which and why)."""


def topic_robot(topic: str, topic_of: Callable[[str], str]) -> str | None:
    """The robot ``r`` with ``topic_of(r) == topic`` (``topic_of``: :func:`pose_topic` or
    :func:`path_topic`), or None."""
    prefix, suffix = topic_of("\x00").split("\x00")
    long_enough = len(topic) > len(prefix) + len(suffix)
    if long_enough and topic.startswith(prefix) and topic.endswith(suffix):
        return topic[len(prefix) : len(topic) - len(suffix)]
    return None


def find_recording(path: Path) -> Path:
    """``path`` if it is an ``.mcap`` file (or the ``.mcap.partial`` of a killed writer);
    the one ``*.mcap`` in it if it is a folder.

    FileNotFoundError if it does not exist; ValueError if it is another kind of file or a
    folder with no or several recordings (naming what it holds)."""
    p = Path(path)
    if p.is_dir():
        found = sorted(q for q in p.glob("*.mcap") if q.is_file())
        if len(found) == 1:
            return found[0]
        if not found:
            raise ValueError(f"folder {p} holds no *.mcap recording")
        names = ", ".join(q.name for q in found[:5]) + (", ..." if len(found) > 5 else "")
        raise ValueError(f"folder {p} holds {len(found)} recordings ({names}); name one of them")
    if not p.exists():
        raise FileNotFoundError(f"recording {p} does not exist")
    if p.suffix.lower() != ".mcap" and not p.name.lower().endswith(".mcap.partial"):
        # (a killed writer leaves its recording as .NAME.mcap.partial: that one is taken)
        raise ValueError(f"{p} is not an MCAP recording (expected a .mcap file or a folder)")
    return p


@dataclass(frozen=True)
class RecordedChannel:
    id: int
    topic: str
    schema_name: str
    """The schema's name (``foxglove.Grid``...), "" for a channel without a schema."""
    encoding: str
    """The message encoding: ``protobuf`` or ``json``."""


@dataclass(frozen=True, eq=False)
class RecordedMessage:
    """One message of a recording, decoded when :attr:`message` is first asked for."""

    channel: RecordedChannel
    log_time_ns: int
    data: bytes = field(repr=False)
    _decode: Callable[[RecordedMessage], Any] = field(repr=False)

    @property
    def topic(self) -> str:
        return self.channel.topic

    @property
    def schema_name(self) -> str:
        return self.channel.schema_name

    @property
    def t(self) -> float:
        return self.log_time_ns / 1e9

    @cached_property
    def message(self) -> Any:
        """The decoded message: a foxglove protobuf object, or a dict for JSON channels
        (RecordingError if it cannot be decoded)."""
        return self._decode(self)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class RecordingReader:
    """An MCAP recording opened for reading: what it holds (:attr:`channels`,
    :attr:`robots`, the time span, the run's :attr:`metadata`) and its :meth:`messages`.

    A complete recording (one with a summary) is read in log-time order through its index.
    One cut short (a killed writer leaves no summary) is read in file order up to the cut:
    once when opened, to learn its channels and time span, and again for each
    :meth:`messages`. Every error of the MCAP library becomes a one-line
    :class:`RecordingError` naming the file; FileNotFoundError for a missing file.
    """

    def __init__(self, path: str | Path) -> None:
        from mcap.exceptions import InvalidMagic
        from mcap.reader import make_reader
        from mcap_protobuf.decoder import DecoderFactory

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"recording {self.path} does not exist")
        if not self.path.is_file():
            raise RecordingError(f"recording {self.path} is not a file")
        if self.path.stat().st_size == 0:
            raise RecordingError(
                f"recording {self.path} is empty (0 bytes), not a readable MCAP file"
            )
        self.metadata: dict[str, str] = {}
        """The run's :data:`METADATA_NAME` metadata record (empty without one)."""
        self.counts: dict[str, int] | None = None
        """Messages per topic, from the summary (None without one)."""
        self.cut: str | None = None
        """Why a recording cut short ends where it does (None if it does not)."""
        self.start_ns = self.end_ns = 0
        """Log times of the first and last message (0 without messages)."""
        self._channels: dict[int, RecordedChannel] = {}
        self._schemas: dict[int, Any] = {}  # by channel id (mcap Schema or None)
        self._factory = DecoderFactory()
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        with self.path.open("rb") as f:
            try:
                reader = make_reader(f)
                summary = reader.get_summary()
            except InvalidMagic as exc:
                raise self._error(exc) from None
            except Exception:
                summary = None  # no usable summary: read it in file order
            self.complete = summary is not None and bool(
                summary.statistics or summary.chunk_indexes
            )
            if summary is not None and self.complete:
                self._summary(summary)
                try:
                    for record in reader.iter_metadata():
                        self._metadata(record)
                except Exception as exc:
                    raise self._error(exc) from None
        if not self.complete:
            self._scan()
        self.channels = [self._channels[i] for i in sorted(self._channels)]
        """In channel-id order."""
        self.topics = [c.topic for c in self.channels]
        self.robots = [r for t in self.topics if (r := topic_robot(t, pose_topic)) is not None]
        """The robots with a pose channel, in channel-id order."""

    def _error(self, exc: BaseException | str) -> RecordingError:
        why = exc if isinstance(exc, str) else _first_line(exc)
        return RecordingError(f"recording {self.path} is not a readable MCAP file: {why}")

    def _summary(self, summary: Any) -> None:
        for channel in summary.channels.values():
            self._channel(channel, summary.schemas.get(channel.schema_id))
        stats = summary.statistics
        if stats is not None:
            counts = stats.channel_message_counts.items()
            self.counts = {summary.channels[cid].topic: n for cid, n in counts}
        if stats is not None and stats.message_count > 0:
            self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        elif summary.chunk_indexes:
            self.start_ns = min(c.message_start_time for c in summary.chunk_indexes)
            self.end_ns = max(c.message_end_time for c in summary.chunk_indexes)

    def _channel(self, channel: Any, schema: Any) -> None:
        name = schema.name if schema is not None else ""
        self._channels[channel.id] = RecordedChannel(
            channel.id, channel.topic, name, channel.message_encoding
        )
        self._schemas[channel.id] = schema

    def _metadata(self, record: Any) -> None:
        if record.name == METADATA_NAME:
            self.metadata = dict(record.metadata)

    def _scan(self) -> None:
        """Channels, metadata and time span of a recording without a summary."""
        n = 0
        for _, t, _ in self._stream():
            self.start_ns = t if n == 0 else min(self.start_ns, t)
            self.end_ns = max(self.end_ns, t)
            n += 1
        if n == 0:
            raise self._error(
                f"no complete message ({self.cut})" if self.cut else "it holds no messages"
            )

    def _stream(self) -> Iterator[tuple[RecordedChannel, int, bytes]]:
        """(channel, log time, data) in file order, up to the first unreadable record (its
        error in :attr:`cut`)."""
        from mcap.records import Channel, Metadata, Schema
        from mcap.records import Message as McapMessage
        from mcap.stream_reader import StreamReader

        schemas: dict[int, Any] = {}
        with self.path.open("rb") as f:
            try:  # (the caller's errors do not come in here: only the MCAP library's)
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self._channel(record, schemas.get(record.schema_id))
                    elif isinstance(record, Metadata):
                        self._metadata(record)
                    elif isinstance(record, McapMessage) and record.channel_id in self._channels:
                        yield self._channels[record.channel_id], record.log_time, record.data
            except Exception as exc:
                self.cut = _first_line(exc)

    def messages(
        self, topics: Iterable[str] | Callable[[str], bool] | None = None
    ) -> Iterator[RecordedMessage]:
        """The messages (those on ``topics``, or on the topics it accepts) in log-time order,
        or in file order up to the cut for a recording cut short (with a warning there)."""
        from mcap.reader import make_reader

        if topics is None:
            wanted = set(self.topics)
        elif callable(topics):
            wanted = {t for t in self.topics if topics(t)}
        else:
            wanted = set(topics)
        if not wanted:
            return
        if not self.complete:
            n = 0
            for channel, t, data in self._stream():
                if channel.topic in wanted:
                    n += 1
                    yield RecordedMessage(channel, t, data, self._decode)
            if self.cut is not None:
                to = f"read its first {n} messages, to t = {self.end_ns / 1e9:.0f} s"
                log.warning("recording %s is cut short (%s): %s", self.path, self.cut, to)
            return
        with self.path.open("rb") as f:
            only = None if topics is None else sorted(wanted)
            try:  # (the caller's errors do not come in here: only the MCAP library's)
                for _, c, m in make_reader(f).iter_messages(topics=only, log_time_order=True):
                    yield RecordedMessage(self._channels[c.id], m.log_time, m.data, self._decode)
            except Exception as exc:
                raise self._error(exc) from None

    def _decode(self, msg: RecordedMessage) -> Any:
        channel = msg.channel
        try:
            decoder = self._decoders.get(channel.id)
            if decoder is None:
                if channel.encoding == "json":
                    decoder = json.loads
                else:
                    decoder = self._factory.decoder_for(channel.encoding, self._schemas[channel.id])
                if decoder is None:
                    raise RecordingError(
                        f"channel {channel.topic} is {channel.encoding or 'not encoded'}, "
                        "not protobuf or JSON"
                    )
                self._decoders[channel.id] = decoder
            return decoder(msg.data)
        except Exception as exc:
            raise RecordingError(
                f"recording {self.path}: cannot decode a {channel.topic} message: "
                f"{_first_line(exc)}"
            ) from None


def read_recording(
    path: str | Path, topics: Iterable[str] | Callable[[str], bool] | None = None
) -> Iterator[RecordedMessage]:
    """The messages of a recording (see :meth:`RecordingReader.messages`)."""
    return RecordingReader(path).messages(topics)


def recording_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic, from the recording's summary (RecordingError without one)."""
    reader = RecordingReader(path)
    if reader.counts is None:
        raise RecordingError(f"recording {reader.path} has no summary (was it cut short?)")
    return reader.counts

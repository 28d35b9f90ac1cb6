"""A rogue publisher: garbage on every key a team uses, to test that a running team shrugs it
off (``rgx rogue``).

:func:`garbage` is pure (a seeded :class:`random.Random` in, bytes out) and never produces a
payload that decodes as valid for its key: every kind below is invalid by construction, and
each payload is checked with :func:`rgx.protocol.decode` before it is returned (a payload
that would decode is replaced by ``0xc1``, a byte msgpack never uses). In particular it never
sends a valid start, stop or replan :class:`Command`.

Kinds (see :data:`KINDS`):

=================  ===========================================================================
``random_bytes``   1 to 512 random bytes
``empty``          no bytes at all
``wrong_shape``    valid msgpack that is not a message map (a list, a number, a map of junk)
``wrong_type``     a valid message of another type than the key carries
``foreign_robot``  the key's message about another robot, with one unknown field
``wrong_version``  the key's message with a protocol version other than 1
``bad_values``     the key's message with NaN, infinity or an out-of-range value in a field
``truncated``      the key's message cut short
``oversized``      about 17 MB (over :data:`~rgx.protocol.MAX_PAYLOAD_BYTES`); rare
``bad_grid``       a map's tiles (or a subtask's mask) whose rows and cols do not match the data
``unknown_robot``  the key's message naming a robot id no robot can have (``R1``, ``global``)
=================  ===========================================================================

:func:`run_rogue` publishes garbage round-robin on :func:`rogue_keys` at a given rate, and
optionally floods one key at another rate, counting what it sent.
"""

from __future__ import annotations

import asyncio
import functools
import math
import random
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import msgpack
import numpy as np

from rgx.algo.grid import OccupancyGrid
from rgx.protocol import (
    GLOBAL,
    MAX_LOG_CHARS,
    MAX_PAYLOAD_BYTES,
    CenterStatus,
    Clock,
    Command,
    LogLine,
    MapTiles,
    MaskPayload,
    Message,
    NavGoal,
    NavResult,
    Pose,
    Progress,
    ProtocolError,
    Subtask,
    decode,
    encode,
    robot_of,
    valid_robot_id,
)
from rgx.transport.bus import Bus

KINDS: Final = (
    "random_bytes",
    "empty",
    "wrong_shape",
    "wrong_type",
    "foreign_robot",
    "wrong_version",
    "bad_values",
    "truncated",
    "oversized",
    "bad_grid",
    "unknown_robot",
)
"""Every kind of garbage :func:`garbage` makes."""

OVERSIZED_WEIGHT: Final = 0.001
"""Weight of ``oversized`` when :func:`garbage` picks a kind (every other kind weighs 1): one
message in about 10 000 is 17 MB."""
OVERSIZED_BYTES: Final = MAX_PAYLOAD_BYTES + 768 * 1024

ROGUE_KEYS: Final = (
    "clock",
    "cmd",
    "status/center",
    "log/center",
    "maps/global",
    "maps/{robot}",
    "pose/{robot}",
    "nav/goal/{robot}",
    "nav/result/{robot}",
    "subtask/{robot}",
    "progress/{robot}",
)
"""Every key rgx publishes data on; ``{robot}`` stands for each robot id of the team (the
``alive/...`` liveliness tokens are not data keys). See :func:`rogue_keys`."""

_TYPE_OF_KEY: Final[dict[str, type[Message]]] = {
    "clock": Clock,
    "cmd": Command,
    "status": CenterStatus,
    "log": LogLine,
    "maps": MapTiles,
    "pose": Pose,
    "nav/goal": NavGoal,
    "nav/result": NavResult,
    "subtask": Subtask,
    "progress": Progress,
}

_ROBOT_KEY_PREFIXES: Final = tuple(t.split("{")[0] for t in ROGUE_KEYS if "{robot}" in t)
_BAD_ROBOT_IDS: Final = ("R1", "global", "robot-9", "", "1r", "r 1", "r" * 40, "r1/x", "é")
_INVALID: Final = b"\xc1"
"""A byte msgpack never uses: the payload of last resort, never a message."""


def rogue_keys(robots: Sequence[str]) -> list[str]:
    """:data:`ROGUE_KEYS` for the team ``robots`` (ValueError on a bad or repeated id)."""
    bad = [r for r in robots if not valid_robot_id(r)]
    if not robots or bad or len(set(robots)) != len(robots):
        raise ValueError(f"robots must be distinct valid robot ids, got {list(robots)!r}")
    keys: list[str] = []
    for template in ROGUE_KEYS:
        if "{robot}" in template:
            keys += [template.format(robot=r) for r in robots]
        else:
            keys.append(template)
    return keys


def message_type(key: str) -> type[Message]:
    """The message type ``key`` carries (see the key table of :mod:`rgx.protocol`)."""
    head, _, rest = key.partition("/")
    if head == "nav":
        head = f"nav/{rest.partition('/')[0]}"
    try:
        return _TYPE_OF_KEY[head]
    except KeyError:
        raise ValueError(f"{key!r} is not a key rgx publishes on") from None


# -- valid messages to spoil ------------------------------------------------------------------


def _grid(rng: random.Random) -> OccupancyGrid:
    rows, cols = rng.randint(2, 8), rng.randint(2, 8)
    cells = np.array(rng.choices((0, 100, -1), k=rows * cols), dtype=np.int8)
    origin = (rng.uniform(-5, 5), rng.uniform(-5, 5), 0.0)
    return OccupancyGrid(cells.reshape(rows, cols), rng.choice((0.05, 0.1, 0.2)), origin)


def _path(rng: random.Random) -> list[tuple[float, float]]:
    return [(rng.uniform(-20, 20), rng.uniform(-20, 20)) for _ in range(rng.randint(1, 6))]


def sample_message(rng: random.Random, kind: type[Message], robot: str = "r1") -> Message:
    """A valid message of type ``kind`` about ``robot`` (a map from ``robot``; "global" is
    allowed as the source of a map), with random values."""
    t = round(rng.uniform(0.0, 600.0), 3)
    seq = rng.randint(0, 10_000)
    if kind is Clock:
        return Clock(t=t, speed=rng.choice((1.0, 10.0, 50.0)), running=rng.random() < 0.9)
    if kind is MapTiles:
        grid = _grid(rng)
        tiles = [0] if rng.random() < 0.8 else []  # the grids are smaller than a tile
        seq = max(1, seq)
        return MapTiles.of(
            grid, tiles, [rng.randint(1, seq)] * len(tiles), source=robot,
            epoch=rng.randrange(2**62), seq=seq, t=t, full=rng.random() < 0.2,
        )  # fmt: skip
    if robot == GLOBAL:
        robot = "r1"
    if kind is Pose:
        return Pose(
            robot=robot,
            seq=seq,
            t=t,
            x=rng.uniform(-20, 20),
            y=rng.uniform(-20, 20),
            yaw=rng.uniform(-math.pi, math.pi),
            odometry_m=rng.uniform(0, 300),
            goal_id=rng.randint(-1, 50),
        )
    if kind is NavGoal:
        return NavGoal(robot=robot, goal_id=rng.randint(0, 50), t=t, path=_path(rng))
    if kind is NavResult:
        status = rng.choice(("reached", "unreachable", "blocked", "timeout", "cancelled"))
        return NavResult(robot=robot, goal_id=rng.randint(0, 50), t=t, status=status)
    if kind is Subtask:
        mask = np.array(rng.choices((True, False), k=24)).reshape(4, 6)
        return Subtask(
            robot=robot,
            subtask_id=rng.randint(0, 100),
            plan_id=rng.randint(0, 100),
            t=t,
            roi=MaskPayload.from_mask(mask),
            guide_path=_path(rng),
            expected_workload_m=rng.uniform(0, 100),
            regions=rng.randint(0, 9),
        )
    if kind is Progress:
        return Progress(
            robot=robot,
            seq=seq,
            t=t,
            subtask_id=rng.randint(-1, 100),
            state=rng.choice(("idle", "guiding", "exploring", "done", "failed")),
            explored_workload_m=rng.uniform(0, 100),
            remaining_workload_m=rng.uniform(0, 100),
            expected_workload_m=rng.uniform(0, 100),
        )
    if kind is Command:
        return Command(kind=rng.choice(("start", "stop", "replan")), issued_by="rogue")
    if kind is CenterStatus:
        return CenterStatus(
            seq=seq,
            t=t,
            state=rng.choice(("waiting", "exploring", "complete", "stopped")),
            plans=rng.randint(0, 50),
            explored_area_m2=rng.uniform(0, 5000),
            regions=rng.randint(0, 30),
        )
    if kind is LogLine:
        return LogLine(
            node="center",
            seq=seq,
            t=t,
            level=rng.choice(("info", "warning", "error")),
            logger="rgx.center",
            text=f"plan {rng.randint(1, 50)}: {rng.randint(0, 30)} regions",
        )
    raise ValueError(f"no sample for message type {kind.TYPE!r}")


_SAMPLED: Final = tuple(_TYPE_OF_KEY.values())


def _body(msg: Message) -> dict[str, Any]:
    body: dict[str, Any] = msgpack.unpackb(encode(msg), raw=False)
    return body


def _pack(value: Any) -> bytes:
    out: bytes = msgpack.packb(value, use_bin_type=True)
    return out


# -- the kinds --------------------------------------------------------------------------------

_Maker = Callable[[random.Random, type[Message], str, Sequence[str]], bytes]


def _random_bytes(
    rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]
) -> bytes:
    return rng.randbytes(rng.randint(1, 512))


def _empty(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    return b""


def _wrong_shape(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    valid = _body(sample_message(rng, kind, robot))
    shapes: list[Any] = [
        [1, 2, 3],
        rng.randint(-(2**63), 2**64 - 1),
        rng.random(),
        kind.TYPE,
        None,
        True,
        {"foo": "bar", "n": rng.randint(0, 9)},
        {"type": kind.TYPE},  # the right tag, nothing else (no version either)
        [valid],  # a message wrapped in a list
        list(valid.values()),  # its values without their names
        msgpack.ExtType(rng.randint(0, 127), rng.randbytes(8)),
    ]
    return _pack(rng.choice(shapes))


def _wrong_type(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    other = rng.choice([k for k in _SAMPLED if k is not kind])
    return encode(sample_message(rng, other, robot))


def _other_robot(rng: random.Random, robot: str, team: Sequence[str]) -> str:
    others = [r for r in team if r != robot]
    return rng.choice(others) if others else f"{robot[:24]}_other"


def _foreign_robot(
    rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]
) -> bytes:
    """A message about another team robot, spoilt by one field no schema has (so it never
    decodes: a real foreign message is what the nodes' key checks are for)."""
    body = _body(sample_message(rng, kind, _other_robot(rng, robot, team)))
    body[rng.choice(("relayed_for", "origin_robot", "via"))] = robot
    return _pack(body)


def _wrong_version(
    rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]
) -> bytes:
    body = _body(sample_message(rng, kind, robot))
    body["v"] = rng.choice((0, 2, 3, 99, -1, "1", None, 1.5, [1], b"\x01"))
    return _pack(body)


_BAD_FLOATS: Final = (math.nan, math.inf, -math.inf)
_BAD_STRING: Final = "X" * (MAX_LOG_CHARS + 1)
"""Fails every string field: patterns, literals and lengths (at most MAX_LOG_CHARS, the
longest: a log line's text)."""


def _bad_values(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    body = _body(sample_message(rng, kind, robot))
    names = [n for n in body if n not in ("type", "v")]
    name = rng.choice(names)
    value = body[name]
    if isinstance(value, bool):
        body[name] = rng.choice((_BAD_STRING, [value], {"bool": value}))
    elif isinstance(value, float):
        body[name] = rng.choice(_BAD_FLOATS)
    elif isinstance(value, int):
        body[name] = rng.choice((-(10**6), -2, 0.5, rng.choice(_BAD_FLOATS)))
    elif isinstance(value, str):
        body[name] = _BAD_STRING
    elif isinstance(value, list) and value and isinstance(value[0], list):  # a path
        value[rng.randrange(len(value))][rng.randrange(2)] = rng.choice(_BAD_FLOATS)
    elif isinstance(value, dict):  # a grid or mask: a declared size out of range
        value[rng.choice(("rows", "cols"))] = rng.choice((0, -1, 10**9, 2**64 - 1))
    else:  # an empty list or a field of a new kind
        body[name] = rng.choice(_BAD_FLOATS)
    return _pack(body)


def _truncated(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    wire = encode(sample_message(rng, kind, robot))
    return wire[: rng.randrange(1, len(wire))]


@functools.cache
def _filler() -> bytes:
    return bytes(OVERSIZED_BYTES)


def _oversized(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    head = encode(sample_message(rng, kind, robot))
    return head + _filler()[: OVERSIZED_BYTES - len(head)]


def _bad_grid(rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]) -> bytes:
    """A map's tiles (a subtask's mask, on a subtask key) whose shape does not match
    their data."""
    if kind is Subtask:
        body = _body(sample_message(rng, Subtask, robot))
        payload = body["roi"]
        n = payload["rows"] * payload["cols"]
        raw_bytes = (n + 7) // 8
    else:
        while not (body := _body(sample_message(rng, MapTiles, robot)))["indices"]:
            pass  # a message with a tile, whose data to spoil
        payload = body  # a map's tiles are fields of the message itself
        n = payload["rows"] * payload["cols"]
        raw_bytes = n
    how = rng.randrange(4)
    if how == 0:  # one more row than the data holds
        payload["rows"] += 1
    elif how == 1:  # data for a grid of another size
        payload["data"] = zlib.compress(bytes(raw_bytes + rng.randint(1, 40)))
    elif how == 2:  # a huge declared size over a few bytes of data
        payload["rows"], payload["cols"] = 10**9, rng.randint(1, 10**6)
    else:  # data that is not zlib
        payload["data"] = rng.randbytes(max(1, raw_bytes))
    return _pack(body)


def _unknown_robot(
    rng: random.Random, kind: type[Message], robot: str, team: Sequence[str]
) -> bytes:
    body = _body(sample_message(rng, kind, robot))
    bad = rng.choice(_BAD_ROBOT_IDS)
    if "robot" in body:
        body["robot"] = bad
    elif "source" in body:
        body["source"] = rng.choice([b for b in _BAD_ROBOT_IDS if b != GLOBAL])
    else:  # no robot in this message: a robot field is one field too many
        body["robot"] = bad
    return _pack(body)


_MAKERS: Final[dict[str, _Maker]] = {
    "random_bytes": _random_bytes,
    "empty": _empty,
    "wrong_shape": _wrong_shape,
    "wrong_type": _wrong_type,
    "foreign_robot": _foreign_robot,
    "wrong_version": _wrong_version,
    "bad_values": _bad_values,
    "truncated": _truncated,
    "oversized": _oversized,
    "bad_grid": _bad_grid,
    "unknown_robot": _unknown_robot,
}
assert set(_MAKERS) == set(KINDS)
_WEIGHTS: Final = [OVERSIZED_WEIGHT if k == "oversized" else 1.0 for k in KINDS]


def pick_kind(rng: random.Random, *, oversized: bool = True) -> str:
    """A kind of garbage (``oversized`` rarely, or never if ``oversized`` is False)."""
    if oversized:
        return rng.choices(KINDS, weights=_WEIGHTS)[0]
    while True:
        kind = rng.choice(KINDS)
        if kind != "oversized":
            return kind


def make_garbage(
    rng: random.Random, key: str, kind: str, robots: Sequence[str] = (), *, checked: bool = True
) -> bytes:
    """Garbage of ``kind`` for ``key``: never a valid message of the type ``key`` carries.

    ``robots`` (the team) are the other robots a ``foreign_robot`` message may be about.
    ``checked`` False skips the final decode check (for tests of the kinds themselves).
    """
    expected = message_type(key)
    if key == "maps/global":
        robot = GLOBAL
    elif key.startswith(_ROBOT_KEY_PREFIXES):
        robot = robot_of(key) or "r1"
    else:  # clock, cmd, status/center, log/center: about no robot
        robot = "r1"
    payload = _MAKERS[kind](rng, expected, robot, robots)
    if not checked:
        return payload
    try:
        decode(payload, expected)
    except ProtocolError:
        return payload
    return _INVALID  # not reached by any kind above; a guarantee, not a hope


def garbage(rng: random.Random, key: str, robots: Sequence[str] = ()) -> bytes:
    """A payload for ``key`` of a random kind (:data:`KINDS`) that never decodes as the
    message ``key`` carries."""
    return make_garbage(rng, key, pick_kind(rng), robots)


# -- the runner -------------------------------------------------------------------------------

_MAX_BATCH_S: Final = 0.25
"""After a stall the runner catches up on at most this many seconds of messages."""
_TICK_S: Final = 0.002
"""Shortest sleep between two batches (the event loop runs in between)."""
OVERSIZED_EVERY_S: Final = 2.0
"""The runner sends at most one oversized payload in this many seconds."""


@dataclass
class RogueStats:
    """What :func:`run_rogue` sent."""

    kinds: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    """Messages per kind (round-robin and flood together)."""
    keys: dict[str, int] = field(default_factory=dict)
    """Messages per key."""
    flood_key: str | None = None
    flood_sent: int = 0
    bytes_sent: int = 0
    elapsed_s: float = 0.0

    @property
    def sent(self) -> int:
        return sum(self.kinds.values())

    def summary(self) -> dict[str, Any]:
        """A JSON-able summary (the ``rgx rogue`` output)."""
        rate = self.sent / self.elapsed_s if self.elapsed_s > 0 else 0.0
        return {
            "sent": self.sent,
            "seconds": round(self.elapsed_s, 3),
            "rate_hz": round(rate, 1),
            "bytes": self.bytes_sent,
            "kinds": dict(self.kinds),
            "keys": dict(self.keys),
            "flood": {"key": self.flood_key, "sent": self.flood_sent},
        }


class _Stream:
    """Messages due at ``hz`` since ``start``: how many to send now (at most a quarter
    second's worth after a stall, so a stalled loop does not end in a burst)."""

    def __init__(self, hz: float, start: float) -> None:
        self.hz = hz
        self.start = start
        self.sent = 0

    def due(self, now: float) -> int:
        if self.hz <= 0:
            return 0
        target = math.floor((now - self.start) * self.hz)
        behind = target - self.sent
        cap = max(1, math.ceil(self.hz * _MAX_BATCH_S))
        if behind > cap:  # skip what a stall made us miss
            self.sent = target - cap
            behind = cap
        return max(0, behind)

    def next_at(self) -> float:
        return self.start + (self.sent + 1) / self.hz if self.hz > 0 else math.inf


def _check_rate(name: str, hz: float) -> None:
    if not (math.isfinite(hz) and hz >= 0):
        raise ValueError(f"{name} must be a finite rate >= 0, got {hz}")


async def run_rogue(
    bus: Bus,
    robots: Sequence[str],
    *,
    hz: float,
    flood_key: str | None = None,
    flood_hz: float = 0.0,
    seed: int = 0,
    stop: asyncio.Event,
    duration_s: float | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> RogueStats:
    """Publish garbage on every key of :func:`rogue_keys` in turn, ``hz`` messages a second
    in all, and on ``flood_key`` another ``flood_hz`` a second, until ``stop`` is set or
    ``duration_s`` seconds have passed.

    Messages are sent in batches, as many as are due each time the loop gives the runner a
    turn (every 2 ms or so), so that rates of thousands a second are reached. At most one
    oversized (17 MB) payload goes out every :data:`OVERSIZED_EVERY_S` seconds. ValueError
    on a bad robot id, a negative rate, or a flood key that is not a team key.
    """
    keys = rogue_keys(robots)
    _check_rate("hz", hz)
    _check_rate("flood_hz", flood_hz)
    if flood_hz > 0 and flood_key is None:
        raise ValueError("flood_hz needs a flood_key")
    if flood_key is not None and flood_key not in keys:
        raise ValueError(f"flood key {flood_key!r} is not one of {', '.join(keys)}")
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"duration_s must be a finite number >= 0, got {duration_s}")
    rng = random.Random(seed)
    stats = RogueStats(keys=dict.fromkeys(keys, 0), flood_key=flood_key)
    start = clock()
    end = math.inf if duration_s is None else start + duration_s
    main, flood = _Stream(hz, start), _Stream(flood_hz if flood_key else 0.0, start)
    last_oversized = -math.inf
    turn = 0

    def send(key: str) -> None:
        nonlocal last_oversized
        now = clock()
        big_ok = now - last_oversized >= OVERSIZED_EVERY_S
        kind = pick_kind(rng, oversized=big_ok)
        if kind == "oversized":
            last_oversized = now
        payload = make_garbage(rng, key, kind, robots)
        bus.publish(key, payload)
        stats.kinds[kind] += 1
        stats.keys[key] += 1
        stats.bytes_sent += len(payload)

    while not stop.is_set():
        now = clock()
        if now >= end:
            break
        for _ in range(main.due(now)):
            send(keys[turn % len(keys)])
            turn += 1
            main.sent += 1
        if flood_key is not None:
            for _ in range(flood.due(now)):
                send(flood_key)
                flood.sent += 1
                stats.flood_sent += 1
        wake = min(main.next_at(), flood.next_at(), end)
        wait_s = min(max(wake - clock(), _TICK_S), 1.0)
        try:
            async with asyncio.timeout(wait_s):
                await stop.wait()
        except TimeoutError:
            pass
    stats.elapsed_s = clock() - start
    return stats

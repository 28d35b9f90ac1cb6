"""Wire protocol: message models, key expressions, and the one place bytes become objects.

Every message is a pydantic model encoded as a msgpack map ``{"type": ..., "v": ...,
fields...}``. Grids and masks travel zlib-compressed with their shape and geometry, never
as lists of numbers. :func:`decode` raises :class:`ProtocolError` for anything that does
not validate; :class:`DropCounter` turns those into a count and one log line per kind.

Key expressions (relative to the team's Zenoh namespace); :data:`TOPICS` is the same table
as data, and :meth:`DropCounter.sample` the one way in that holds a sample to it (the type
for its key, and the robot the key names). A real robot's body, standing in for the
simulator, publishes its own ``pose``, ``maps`` and ``nav/result`` keys. A map travels as
the tiles that changed (:class:`MapTiles`); a query on its key gets the whole map from its
sender, and the receivers rebuild the :class:`MapUpdate` their cores take
(:mod:`rgx.transport.tiles`):

=====================  ==========================  ==========================
key                    message                     published by
=====================  ==========================  ==========================
``clock``              :class:`Clock`              simulator
``maps/<robot>``       :class:`MapTiles`           simulator (robot's local map)
``maps/global``        :class:`MapTiles`           center (merged map)
``pose/<robot>``       :class:`Pose`               simulator
``nav/goal/<robot>``   :class:`NavGoal`            client
``nav/result/<robot>`` :class:`NavResult`          simulator
``subtask/<robot>``    :class:`Subtask`            center
``progress/<robot>``   :class:`Progress`           client
``cmd``                :class:`Command`            anyone (CLI, team)
``status/center``      :class:`CenterStatus`       center
``log/center``         :class:`LogLine`            center (its log, for recordings)
``alive/<role>/<id>``  liveliness token            every process
=====================  ==========================  ==========================

May import: rgx.algo.
"""

from __future__ import annotations

import logging
import math
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Final, Literal, TypeAlias, TypeVar

import msgpack
import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    model_validator,
)

from rgx.algo.grid import BoolArray, FloatArray, GridError, OccupancyGrid

PROTOCOL_VERSION: Final = 1
MAX_PAYLOAD_BYTES: Final = 16 * 1024 * 1024
"""Messages larger than this are refused before decoding (16 MiB)."""
MAX_GRID_CELLS: Final = 25_000_000
"""Largest grid accepted from the wire (5000 x 5000 cells)."""
MAX_PATH_POINTS: Final = 10_000
MAX_STRUCTURE_BYTES: Final = 512 * 1024
"""Most bytes a payload may hold outside the binary values (grid and mask data) of its map
and of the maps in it. The rest unpacks into Python objects of up to 70 times its size:
16 MiB of empty arrays would be a gigabyte of lists and 20 s of garbage collection. A
longest path takes about 190 kB."""

GLOBAL: Final = "global"
_SOURCE_GRID: Final = "rgx.source_grid"
"""Validation context key: the grid :meth:`GridPayload.from_grid` encodes."""
_ROBOT_PATTERN = r"^[a-z][a-z0-9_]{0,31}$"

log = logging.getLogger("rgx.protocol")


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected kind."""

    def __init__(self, kind: str, problem: str) -> None:
        super().__init__(f"{kind}: {problem}")
        self.kind = kind
        self.problem = problem


def _robot_id(value: str) -> str:
    if value == GLOBAL:
        raise ValueError(f"{GLOBAL!r} is reserved for the merged map")
    return value


RobotId = Annotated[str, Field(pattern=_ROBOT_PATTERN, max_length=32), AfterValidator(_robot_id)]
"""A robot name: lower-case letter, then letters, digits or '_' (at most 32); not 'global'."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Point = tuple[Finite, Finite]


def valid_robot_id(name: str) -> bool:
    """Whether ``name`` can be used as a robot id (and in key expressions)."""
    import re

    return bool(re.fullmatch(_ROBOT_PATTERN, name)) and name != GLOBAL


# -- payload pieces ------------------------------------------------------------------------


class GridPayload(BaseModel):
    """An occupancy grid: int8 cells (0 free, 100 occupied, -1 unknown), zlib-compressed."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    rows: int = Field(ge=1)
    cols: int = Field(ge=1)
    resolution: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    origin: tuple[Finite, Finite, Finite]
    data: bytes

    _grid: OccupancyGrid | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _decode(self, info: ValidationInfo) -> GridPayload:
        """A grid that decodes is a valid grid: decompress once, here, and keep it.

        A payload made by :meth:`from_grid` keeps the grid it was made from instead (a
        checked grid, and the very cells its bytes hold: nothing to decode). Payloads
        from the wire (:func:`decode`) always decode. Pydantic runs this again on a
        payload put into a message: one decoded already is left as it is.
        """
        if self._grid is not None:
            return self
        if self.rows * self.cols > MAX_GRID_CELLS:
            raise ValueError(f"grid of {self.rows} x {self.cols} cells is too large")
        source = info.context.get(_SOURCE_GRID) if isinstance(info.context, dict) else None
        if isinstance(source, OccupancyGrid):
            self._grid = source
            return self
        raw = _inflate(self.data, self.rows * self.cols, "grid")
        data = np.frombuffer(raw, dtype=np.int8).reshape(self.rows, self.cols).copy()
        try:
            self._grid = OccupancyGrid(data, self.resolution, self.origin)
        except GridError as exc:
            raise ValueError(str(exc)) from None
        return self

    @classmethod
    def from_grid(cls, grid: OccupancyGrid, level: int = 1) -> GridPayload:
        """The payload of ``grid``, which it keeps (no decompression to get it back):
        ``grid`` must not be modified afterwards (rgx treats grids as values)."""
        rows, cols = grid.shape
        raw = np.ascontiguousarray(grid.data).tobytes()
        fields = {
            "rows": rows,
            "cols": cols,
            "resolution": grid.resolution,
            "origin": grid.origin,
            "data": zlib.compress(raw, level),
        }
        return cls.model_validate(fields, context={_SOURCE_GRID: grid})

    @classmethod
    def wrap(cls, grid: OccupancyGrid) -> GridPayload:
        """A payload that holds ``grid`` for a core in this process, without compressing
        it: its ``data`` is empty, so it is not for the wire (maps travel as
        :class:`MapTiles`; a receiver would drop it)."""
        rows, cols = grid.shape
        fields = {
            "rows": rows, "cols": cols, "resolution": grid.resolution, "origin": grid.origin,
            "data": b"",
        }  # fmt: skip
        return cls.model_validate(fields, context={_SOURCE_GRID: grid})

    def to_grid(self) -> OccupancyGrid:
        """The grid (decoded and checked when the payload was validated, or the one it was
        made from)."""
        assert self._grid is not None
        return self._grid


class MaskPayload(BaseModel):
    """A boolean mask, bit-packed then zlib-compressed."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    rows: int = Field(ge=1)
    cols: int = Field(ge=1)
    data: bytes

    _mask: BoolArray | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _decode(self) -> MaskPayload:
        if self._mask is not None:
            return self  # decoded already (see GridPayload._decode)
        if self.rows * self.cols > MAX_GRID_CELLS:
            raise ValueError(f"mask of {self.rows} x {self.cols} cells is too large")
        n = self.rows * self.cols
        raw = _inflate(self.data, (n + 7) // 8, "mask")
        bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8), count=n)
        self._mask = bits.astype(bool).reshape(self.rows, self.cols)
        return self

    @classmethod
    def from_mask(cls, mask: BoolArray) -> MaskPayload:
        rows, cols = mask.shape
        packed = np.packbits(np.ascontiguousarray(mask, dtype=bool).ravel())
        return cls(rows=int(rows), cols=int(cols), data=zlib.compress(packed.tobytes(), 1))

    def to_mask(self) -> BoolArray:
        assert self._mask is not None
        return self._mask


def _inflate(data: bytes, expected: int, what: str) -> bytes:
    d = zlib.decompressobj()
    try:
        raw = d.decompress(data, expected + 1)
    except zlib.error as exc:
        raise ValueError(f"{what} data is not valid zlib: {exc}") from None
    if len(raw) != expected or d.unconsumed_tail:
        raise ValueError(f"{what} data holds {len(raw)}+ bytes, expected {expected}")
    return raw


def path_to_wire(path_xy: FloatArray) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)]


def path_from_wire(path: Sequence[tuple[float, float]]) -> FloatArray:
    return np.asarray(path, dtype=np.float64).reshape(-1, 2)


# -- messages ------------------------------------------------------------------------------


class Message(BaseModel):
    """Base of every message: a type tag and the protocol version."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    TYPE: ClassVar[str] = "message"
    v: Literal[1] = PROTOCOL_VERSION


class Clock(Message):
    """Simulated time, published by the simulator; every node uses it."""

    TYPE: ClassVar[str] = "clock"
    t: NonNegative
    """Simulated seconds since the simulator started."""
    speed: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    """Simulated seconds per real second."""
    running: bool = True


class MapUpdate(Message):
    """A robot's local map (``maps/<robot>``) or the merged map (``maps/global``), whole:
    what the cores take and give. On a bus it travels as :class:`MapTiles`; the
    benchmark hands it from core to core."""

    TYPE: ClassVar[str] = "map"
    source: str = Field(pattern=r"^[a-z][a-z0-9_]{0,31}$")
    """Robot id, or 'global' for the center's merged map."""
    seq: int = Field(ge=0)
    t: NonNegative
    grid: GridPayload


MAP_TILE_CELLS: Final = 64
"""Side of a map tile [cells] (6.4 m at 0.1 m/cell): small enough that a robot's view
(a 6 m sensor) touches a handful of tiles, large enough that the index costs little."""
_U32: Final = np.dtype("<u4")


def tile_grid_shape(rows: int, cols: int, tile: int) -> tuple[int, int]:
    """(tile rows, tile columns) covering a ``rows`` x ``cols`` grid (edge tiles smaller)."""
    return -(-rows // tile), -(-cols // tile)


def tile_window(index: int, rows: int, cols: int, tile: int) -> tuple[slice, slice]:
    """The cells of tile ``index`` (row-major over the tile grid)."""
    _, tc = tile_grid_shape(rows, cols, tile)
    r, c = divmod(index, tc)
    return slice(r * tile, min(rows, (r + 1) * tile)), slice(c * tile, min(cols, (c + 1) * tile))


class MapTiles(Message):
    """The tiles of a map that changed (``maps/<robot>``, ``maps/global``), or all of them.

    The wire form of a map: what travels is the tiles whose cells changed since the
    sender's previous message (``seq`` one higher), each with its version (the ``seq`` of
    the message that last changed it). ``full``: a snapshot, every tile that ever changed
    (the answer to a query on the same key). Tiles not listed are as the receiver has
    them; a receiver that missed a ``seq`` asks for a snapshot, and applies a tile only if
    its version is newer than the one it holds, so updates may come in any order.
    ``epoch`` tells a sender's streams apart (a restarted sender starts a new one).

    ``indices`` and ``versions`` are little-endian uint32 arrays (indices increasing,
    versions >= 1); ``data`` is one zlib stream of the listed tiles' int8 cells, tile by
    tile, each row-major (edge tiles are smaller).
    """

    TYPE: ClassVar[str] = "map_tiles"
    source: str = Field(pattern=r"^[a-z][a-z0-9_]{0,31}$")
    """Robot id, or 'global' for the center's merged map."""
    epoch: int = Field(ge=0, lt=2**63)
    seq: int = Field(ge=0, lt=2**32)
    t: NonNegative
    full: bool = False
    rows: int = Field(ge=1)
    cols: int = Field(ge=1)
    resolution: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    origin: tuple[Finite, Finite, Finite]
    tile: int = Field(default=MAP_TILE_CELLS, ge=8, le=1024)
    indices: bytes = b""
    versions: bytes = b""
    data: bytes = b""

    _tiles: list[tuple[int, int, np.ndarray]] | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _decode(self) -> MapTiles:
        if self._tiles is not None:
            return self
        if self.rows * self.cols > MAX_GRID_CELLS:
            raise ValueError(f"grid of {self.rows} x {self.cols} cells is too large")
        if len(self.indices) % 4 or len(self.indices) != len(self.versions):
            raise ValueError("indices and versions must be uint32 arrays of one length")
        idx = np.frombuffer(self.indices, dtype=_U32).astype(np.int64)
        ver = np.frombuffer(self.versions, dtype=_U32).astype(np.int64)
        tr, tc = tile_grid_shape(self.rows, self.cols, self.tile)
        if idx.size and (idx[0] < 0 or idx[-1] >= tr * tc or np.any(np.diff(idx) <= 0)):
            raise ValueError("tile indices must increase and lie on the tile grid")
        if np.any(ver < 1) or np.any(ver > self.seq):
            raise ValueError("tile versions must be in [1, seq]")
        windows = [tile_window(int(i), self.rows, self.cols, self.tile) for i in idx]
        sizes = [(w[0].stop - w[0].start) * (w[1].stop - w[1].start) for w in windows]
        if not idx.size:
            if self.data:
                raise ValueError("tile data without tiles")
            self._tiles = []
            return self
        raw = np.frombuffer(_inflate(self.data, sum(sizes), "tile"), dtype=np.int8)
        if not np.isin(raw, (-1, 0, 100)).all():
            raise ValueError("tile cells must be -1 (unknown), 0 (free) or 100 (occupied)")
        tiles, at = [], 0
        for i, v, w, n in zip(idx.tolist(), ver.tolist(), windows, sizes, strict=True):
            shape = (w[0].stop - w[0].start, w[1].stop - w[1].start)
            tiles.append((i, v, raw[at : at + n].reshape(shape)))
            at += n
        self._tiles = tiles
        return self

    @classmethod
    def of(
        cls,
        grid: OccupancyGrid,
        tiles: Sequence[int],
        versions: Sequence[int],
        *,
        source: str,
        epoch: int,
        seq: int,
        t: float,
        full: bool = False,
        tile: int = MAP_TILE_CELLS,
        level: int = 1,
    ) -> MapTiles:
        """The message carrying ``tiles`` (increasing indices) of ``grid``."""
        rows, cols = grid.shape
        parts = [grid.data[tile_window(i, rows, cols, tile)] for i in tiles]
        raw = b"".join(np.ascontiguousarray(p).tobytes() for p in parts)
        return cls(
            source=source, epoch=epoch, seq=seq, t=t, full=full, rows=rows, cols=cols,
            resolution=grid.resolution, origin=grid.origin, tile=tile,
            indices=np.asarray(tiles, dtype=_U32).tobytes(),
            versions=np.asarray(versions, dtype=_U32).tobytes(),
            data=zlib.compress(raw, level) if tiles else b"",
        )  # fmt: skip

    @property
    def geometry(self) -> tuple[int, int, float, tuple[float, float, float], int]:
        """(rows, cols, resolution, origin, tile): what must match to combine tiles."""
        return (self.rows, self.cols, self.resolution, self.origin, self.tile)

    def tiles(self) -> list[tuple[int, int, np.ndarray]]:
        """(index, version, cells) of every tile carried (decoded when validated)."""
        assert self._tiles is not None
        return self._tiles


class Pose(Message):
    """Where a robot is and what its navigation is doing."""

    TYPE: ClassVar[str] = "pose"
    robot: RobotId
    seq: int = Field(ge=0)
    t: NonNegative
    x: Finite
    y: Finite
    yaw: Finite
    odometry_m: NonNegative
    """Distance driven since the start, metres."""
    goal_id: int = Field(default=-1, ge=-1)
    """The navigation goal being executed, or -1."""


class NavGoal(Message):
    """Drive along ``path`` (world metres) to its last point."""

    TYPE: ClassVar[str] = "nav_goal"
    robot: RobotId
    goal_id: int = Field(ge=0)
    t: NonNegative
    path: list[Point] = Field(min_length=1, max_length=MAX_PATH_POINTS)


NavStatus = Literal["reached", "unreachable", "blocked", "timeout", "cancelled"]


class NavResult(Message):
    TYPE: ClassVar[str] = "nav_result"
    robot: RobotId
    goal_id: int = Field(ge=0)
    t: NonNegative
    status: NavStatus
    detail: str = Field(default="", max_length=500)


SubtaskMode = Literal["region", "goal"]


class Subtask(Message):
    """The center's assignment to one robot: an ROI and a guide path to its first region.

    ``mode`` "region" (rgx): the client explores the ROI on its own after the guide path.
    ``mode`` "goal" (the centralized baselines): the end of the guide path is the robot's
    navigation goal; the client drives there and reports the subtask done, and plans
    nothing itself.
    """

    TYPE: ClassVar[str] = "subtask"
    robot: RobotId
    subtask_id: int = Field(ge=0)
    """Increases with every subtask the center sends (to any robot)."""
    plan_id: int = Field(ge=0)
    t: NonNegative
    roi: MaskPayload
    guide_path: list[Point] = Field(max_length=MAX_PATH_POINTS)
    expected_workload_m: NonNegative
    """The route cost the center expects (travel + workload), metres."""
    regions: int = Field(ge=0)
    travel_per_area_m_per_m2: NonNegative = 1.0 / 12.0
    """The center's workload ratio, so that clients report workloads in the same unit."""
    mode: SubtaskMode = "region"
    assignment_id: int = Field(-1, ge=-1)
    """The robot's work on one region across plans: a re-issue that hands the robot its
    current region again keeps the id (see ``rgx.center.CenterCore._continues``); -1 for
    a goal or when the sender keeps no identity."""
    greedy: bool = False
    """The region of a greedy plan (one region per robot, no route behind it; see
    ``rgx.algo.settings.PlannerSettings.assigns_greedily``)."""


ClientState = Literal["idle", "guiding", "exploring", "done", "failed"]


class Progress(Message):
    """A client's report on its subtask (workloads in metres).

    ``explored_workload_m`` is the distance driven since the subtask began (the effort
    spent), ``remaining_workload_m`` the ratio times the open unknown area left in the ROI,
    ``expected_workload_m`` the center's estimate: the center replans when
    explored + remaining - expected reaches its threshold.
    """

    TYPE: ClassVar[str] = "progress"
    robot: RobotId
    seq: int = Field(ge=0)
    t: NonNegative
    subtask_id: int = Field(ge=-1)
    """-1 before the first subtask."""
    state: ClientState
    explored_workload_m: NonNegative
    remaining_workload_m: NonNegative
    expected_workload_m: NonNegative
    plans: int = Field(default=0, ge=0)
    last_plan_ms: NonNegative = 0.0
    autonomous: bool = False
    """Exploring on its own (the whole map as ROI) because no center is up."""
    barren: list[Point] = Field(default_factory=list, max_length=MAX_PATH_POINTS)
    """The goals (viewpoints, world metres) this robot reached without seeing a cell of
    their region, all of them so far (see ``rgx.client.ClientSettings.skip_barren_goals``):
    the center's plans choose no viewpoint near one."""


CommandKind = Literal["start", "stop", "replan"]


class Command(Message):
    TYPE: ClassVar[str] = "command"
    kind: CommandKind
    issued_by: str = Field(default="cli", max_length=64)


CenterState = Literal["waiting", "exploring", "complete", "stopped"]


class CenterStatus(Message):
    TYPE: ClassVar[str] = "center_status"
    seq: int = Field(ge=0)
    t: NonNegative
    state: CenterState
    plans: int = Field(ge=0)
    explored_area_m2: NonNegative
    regions: int = Field(ge=0)
    """Regions left in the last plan."""
    last_plan_ms: NonNegative = 0.0
    reason: str = Field(default="", max_length=200)
    robots: list[RobotId] = Field(default_factory=list, max_length=256)
    """The robots taking part in plans (whose clients are up)."""


LogLevel = Literal["debug", "info", "warning", "error", "critical"]
MAX_LOG_CHARS: Final = 2000


class LogLine(Message):
    """One record of a node's log (plans, triggers, failures), for recordings and live
    views. ``t`` is the simulated time at which it was written."""

    TYPE: ClassVar[str] = "log"
    node: str = Field(pattern=r"^[a-z][a-z0-9_-]{0,31}$")
    seq: int = Field(ge=0)
    t: NonNegative
    level: LogLevel
    logger: str = Field(default="", max_length=100)
    text: str = Field(max_length=MAX_LOG_CHARS)


MESSAGE_TYPES: Final[dict[str, type[Message]]] = {
    cls.TYPE: cls
    for cls in (
        Clock,
        MapUpdate,
        MapTiles,
        Pose,
        NavGoal,
        NavResult,
        Subtask,
        Progress,
        Command,
        CenterStatus,
        LogLine,
    )
}

M = TypeVar("M", bound=Message)


def encode(msg: Message) -> bytes:
    """The msgpack bytes of ``msg``."""
    body: dict[str, Any] = {"type": msg.TYPE}
    body.update(msg.model_dump(mode="python"))
    packed: bytes = msgpack.packb(body, use_bin_type=True)
    return packed


def decode(payload: bytes, expected: type[M]) -> M:
    """Parse ``payload`` as a message of type ``expected``; :class:`ProtocolError` if not."""
    kind = expected.TYPE
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(kind, f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        if len(payload) > MAX_STRUCTURE_BYTES and _structure_bytes(payload) > MAX_STRUCTURE_BYTES:
            raise ProtocolError(
                kind, f"more than {MAX_STRUCTURE_BYTES} bytes outside binary values"
            )
        body = msgpack.unpackb(
            payload, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES
        )
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types
        raise ProtocolError(kind, f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(body, dict):
        raise ProtocolError(kind, f"expected a map, got {type(body).__name__}")
    tag = body.pop("type", None)
    if tag != kind:
        raise ProtocolError(kind, f"type tag {tag!r} is not {kind!r}")
    version = body.get("v")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(kind, f"protocol version {version!r} is not {PROTOCOL_VERSION}")
    try:
        return expected.model_validate(body)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ()))
        raise ProtocolError(kind, f"{where or 'message'}: {first.get('msg', 'invalid')}") from None


_BIN_HEADER_BYTES: Final = {0xC4: 2, 0xC5: 3, 0xC6: 5}
"""msgpack bin 8, 16 and 32: the bytes of the header before the data."""
_MAX_MAP_ENTRIES: Final = 64


def _structure_bytes(payload: bytes) -> int:
    """The bytes of ``payload`` outside the bin values of its top-level map and of the maps
    directly in it, measured without unpacking anything (msgpack's ``skip``); counting stops
    once past :data:`MAX_STRUCTURE_BYTES`. Raises ValueError (or another msgpack error) on a
    map of more than 64 entries or a malformed payload."""
    unpacker = msgpack.Unpacker(max_buffer_size=len(payload))
    unpacker.feed(payload)
    total = 0

    def walk(depth: int) -> None:
        nonlocal total
        start = unpacker.tell()
        head = payload[start]
        if head in _BIN_HEADER_BYTES:
            unpacker.skip()
            total += _BIN_HEADER_BYTES[head]
        elif depth < 2 and (0x80 <= head <= 0x8F or head in (0xDE, 0xDF)):
            entries = unpacker.read_map_header()
            if entries > _MAX_MAP_ENTRIES:
                raise ValueError(f"a map of {entries} entries")
            total += unpacker.tell() - start
            for _ in range(2 * entries):
                if total > MAX_STRUCTURE_BYTES:
                    return
                walk(depth + 1)
        else:
            unpacker.skip()
            total += unpacker.tell() - start

    walk(0)
    return total


# -- key expressions -----------------------------------------------------------------------


class Keys:
    """Key expression builders (relative to the team namespace)."""

    CLOCK: Final = "clock"
    CMD: Final = "cmd"
    STATUS: Final = "status/center"
    MAPS_GLOBAL: Final = "maps/global"
    MAPS_ALL: Final = "maps/*"
    POSE_ALL: Final = "pose/*"
    PROGRESS_ALL: Final = "progress/*"
    SUBTASK_ALL: Final = "subtask/*"
    NAV_GOAL_ALL: Final = "nav/goal/*"
    NAV_RESULT_ALL: Final = "nav/result/*"
    ALIVE_ALL: Final = "alive/**"
    LOG_ALL: Final = "log/*"

    @staticmethod
    def maps(robot: str) -> str:
        return f"maps/{robot}"

    @staticmethod
    def pose(robot: str) -> str:
        return f"pose/{robot}"

    @staticmethod
    def subtask(robot: str) -> str:
        return f"subtask/{robot}"

    @staticmethod
    def progress(robot: str) -> str:
        return f"progress/{robot}"

    @staticmethod
    def nav_goal(robot: str) -> str:
        return f"nav/goal/{robot}"

    @staticmethod
    def nav_result(robot: str) -> str:
        return f"nav/result/{robot}"

    @staticmethod
    def log(node: str) -> str:
        return f"log/{node}"

    @staticmethod
    def alive(role: Literal["center", "client", "sim", "team", "router"], name: str = "") -> str:
        return f"alive/{role}/{name}" if name else f"alive/{role}"


def robot_of(key: str) -> str | None:
    """The last chunk of a per-robot key (``pose/r1`` -> ``r1``), if it is a valid id."""
    last = key.rsplit("/", 1)[-1]
    return last if valid_robot_id(last) else None


Publisher = Literal["sim", "center", "robot", "team"]


MessageClass: TypeAlias = "type[Message]"


@dataclass(frozen=True)
class Topic:
    """What one kind of key carries: its message type, who publishes it, and the field
    that must name the same robot (or node) as the key's last chunk."""

    key: str
    """An exact key, or a prefix and ``*`` for one chunk (``pose/*``)."""
    type: type[Message]
    publishers: tuple[Publisher, ...]
    """The roles that publish on it ("robot": a robot's client, or a real robot's body
    about itself). A sample does not say who sent it; in a secure team the router holds
    every identity to these (:mod:`rgx.transport.secure`, checked against this table)."""
    names: str | None = None
    core_type: MessageClass | None = None
    """What a core gets from this key, if not ``type``: the whole map that a map's tiles
    rebuild (:mod:`rgx.transport.tiles`); the benchmark routes that type directly."""

    @property
    def accepts(self) -> tuple[MessageClass, ...]:
        """The message types that may come on this key in a process."""
        return (self.type,) if self.core_type is None else (self.type, self.core_type)

    def matches(self, key: str) -> bool:
        if not self.key.endswith("*"):
            return key == self.key
        prefix = self.key[:-1]
        rest = key[len(prefix) :]
        return key.startswith(prefix) and rest != "" and "/" not in rest


TOPICS: Final[tuple[Topic, ...]] = (
    Topic(Keys.CLOCK, Clock, ("sim",)),
    Topic(Keys.CMD, Command, ("team",)),
    Topic(Keys.STATUS, CenterStatus, ("center",)),
    # maps/global (the center's merged map) carries source "global".
    Topic(Keys.MAPS_ALL, MapTiles, ("sim", "robot", "center"), "source", MapUpdate),
    Topic(Keys.POSE_ALL, Pose, ("sim", "robot"), "robot"),
    Topic(Keys.PROGRESS_ALL, Progress, ("robot",), "robot"),
    Topic(Keys.SUBTASK_ALL, Subtask, ("center",), "robot"),
    Topic(Keys.NAV_GOAL_ALL, NavGoal, ("robot",), "robot"),
    Topic(Keys.NAV_RESULT_ALL, NavResult, ("sim", "robot"), "robot"),
    Topic(Keys.LOG_ALL, LogLine, ("center",), "node"),
)


def topic_of(key: str) -> Topic | None:
    """The entry of :data:`TOPICS` for ``key``; None for a key that carries no message
    (liveliness tokens) or no key of rgx."""
    return next((t for t in TOPICS if t.matches(key)), None)


# -- dropping bad input --------------------------------------------------------------------


MAX_DROP_KINDS: Final = 64
"""Kinds a :class:`DropCounter` tells apart; later new kinds count as "other problems"."""
_MAX_PROBLEM_CHARS: Final = 200


class DropCounter:
    """Counts refused messages per (key, problem kind) and logs each kind once per
    ``log_every_s`` seconds, so a flood of garbage costs one log line, not thousands.

    A problem can quote the sender (a type tag, a field name), so kinds are cut to 200
    characters and at most :data:`MAX_DROP_KINDS` of them are kept apart: random tags
    cannot grow the counts or the log without bound.
    """

    def __init__(self, logger: logging.Logger | None = None, log_every_s: float = 10.0) -> None:
        self.counts: dict[str, int] = {}
        self._last_log: dict[str, float] = {}
        self._log = logger or log
        self._every = log_every_s

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def drop(self, key: str, problem: str) -> None:
        prefix = key.split("/", 1)[0][:_MAX_PROBLEM_CHARS]
        kind = f"{prefix}: {problem.split(':', 1)[0]}"[:_MAX_PROBLEM_CHARS]
        if kind not in self.counts and len(self.counts) >= MAX_DROP_KINDS:
            kind = f"{prefix}: other problems"
        self.counts[kind] = self.counts.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last_log.get(kind, -math.inf) >= self._every:
            self._last_log[kind] = now
            self._log.warning(
                "dropped message on %s (%s); %d of this kind so far",
                key[:_MAX_PROBLEM_CHARS],
                problem[:_MAX_PROBLEM_CHARS],
                self.counts[kind],
            )

    def parse(self, key: str, payload: bytes, expected: type[M]) -> M | None:
        """:func:`decode`, or None (counted and maybe logged) if the payload is bad."""
        try:
            return decode(payload, expected)
        except ProtocolError as exc:
            self.drop(key, exc.problem)
            return None

    def sample(self, key: str, payload: bytes, expected: type[M]) -> M | None:
        """The one way in for a sample off the bus: the message ``key`` carries, if it is an
        ``expected``, validates, and names the robot (or node) of its key; otherwise None,
        counted and maybe logged."""
        topic = topic_of(key)
        if topic is None or topic.type is not expected:
            self.drop(key, f"wrong key: no {expected.TYPE} message comes on {key}")
            return None
        msg = self.parse(key, payload, expected)
        return msg if msg is not None and self._names_its_key(key, msg, topic) else None

    def any_sample(self, key: str, payload: bytes) -> Message | None:
        """:meth:`sample` for whatever message ``key`` carries (a monitor, a recorder); None,
        and nothing counted, for a key that carries no message."""
        topic = topic_of(key)
        if topic is None:
            return None
        msg = self.parse(key, payload, topic.type)
        return msg if msg is not None and self._names_its_key(key, msg, topic) else None

    def on_its_key(self, key: str, msg: Message) -> bool:
        """Whether ``msg`` may come on ``key`` (its type, and the robot or node it names);
        a message that may not is counted. The check of :meth:`sample` for a message that
        was never bytes (the benchmark routes objects)."""
        topic = topic_of(key)
        if topic is None or not isinstance(msg, topic.accepts):
            self.drop(key, f"wrong key: no {msg.TYPE} message comes on {key}")
            return False
        return self._names_its_key(key, msg, topic)

    def _names_its_key(self, key: str, msg: Message, topic: Topic) -> bool:
        """Whether ``msg`` (of ``topic``'s type) names the robot or node of ``key``."""
        if topic.names is not None:
            named = getattr(msg, topic.names)
            if named != key.rsplit("/", 1)[-1]:
                self.drop(key, f"key mismatch: {msg.TYPE} message for {named}")
                return False
        return True

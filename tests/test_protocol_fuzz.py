"""Fuzzing every decoder: whatever the bytes, ``decode(payload, T)`` returns a valid ``T`` or
raises :class:`ProtocolError`; never another exception, never a hang, never a huge allocation.

The properties run against every type in :data:`rgx.protocol.MESSAGE_TYPES` at once, so a new
message type is fuzzed as soon as it has an example in :data:`EXAMPLES`.
"""

from __future__ import annotations

import logging
import math
import time
import tracemalloc
import zlib
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rgx.algo.grid import OccupancyGrid
from rgx.protocol import (
    MAX_DROP_KINDS,
    MAX_GRID_CELLS,
    MAX_PAYLOAD_BYTES,
    MAX_STRUCTURE_BYTES,
    MESSAGE_TYPES,
    CenterStatus,
    Clock,
    Command,
    DropCounter,
    GridPayload,
    LogLine,
    MapTiles,
    MapUpdate,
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
)

FUZZ = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
SLOW_DECODE_S = 2.0
"""A decode whose thread used more CPU time than this counts as a hang. CPU time, not wall
time: a decode that waited for a busy machine's cores did not work longer (a wall-clock
bound failed once under load, 2.3 s for a decode of a few milliseconds' work)."""

_GRID = OccupancyGrid(
    np.array([[100, 100, 100, 100], [100, 0, 0, -1], [100, 0, -1, -1]], dtype=np.int8),
    0.25,
    (-1.0, 2.0, 0.1),
)
_MASK = np.array([[True, False, True, True, False], [False, False, True, False, True]])

EXAMPLES: dict[type[Message], Message] = {
    Clock: Clock(t=3.5, speed=10.0),
    MapUpdate: MapUpdate(source="r1", seq=2, t=1.5, grid=GridPayload.from_grid(_GRID)),
    MapTiles: MapTiles.of(_GRID, [0], [2], source="r1", epoch=9, seq=2, t=1.5, tile=8),
    Pose: Pose(robot="r2", seq=9, t=4.0, x=-1.5, y=2.0, yaw=0.5, odometry_m=3.0, goal_id=2),
    NavGoal: NavGoal(robot="r1", goal_id=3, t=2.0, path=[(0.0, 0.0), (1.0, 0.5), (2.0, 2.0)]),
    NavResult: NavResult(robot="r1", goal_id=3, t=8.0, status="reached"),
    Subtask: Subtask(
        robot="r3",
        subtask_id=4,
        plan_id=2,
        t=6.0,
        roi=MaskPayload.from_mask(_MASK),
        guide_path=[(0.5, 0.5), (1.5, 0.5)],
        expected_workload_m=12.0,
        regions=2,
    ),
    Progress: Progress(
        robot="r1",
        seq=5,
        t=7.0,
        subtask_id=4,
        state="exploring",
        explored_workload_m=2.0,
        remaining_workload_m=3.5,
        expected_workload_m=12.0,
    ),
    Command: Command(kind="start", issued_by="fuzz"),
    CenterStatus: CenterStatus(
        seq=3, t=9.0, state="exploring", plans=2, explored_area_m2=40.0, regions=3
    ),
    LogLine: LogLine(node="center", seq=4, t=9.5, level="warning", text="robot r2 lost"),
}
TYPES = list(MESSAGE_TYPES.values())
"""Every message type on the wire."""


def body_of(msg: Message) -> dict[str, Any]:
    body: dict[str, Any] = msgpack.unpackb(encode(msg), raw=False)
    return body


def pack(value: Any) -> bytes:
    out: bytes = msgpack.packb(value, use_bin_type=True)
    return out


def decode_checked(payload: bytes, kind: type[Message]) -> Message | None:
    """decode(): a valid message of ``kind`` (its encoding decodes to the same bytes), or
    None for a ProtocolError. Any other exception, or a decode of pathological cost, fails
    the test."""
    t0 = time.thread_time()
    refused_as: str | None = None
    try:
        msg = decode(payload, kind)
    except ProtocolError as exc:
        refused_as = exc.kind
        msg = None
    assert refused_as in (None, kind.TYPE)
    took = time.thread_time() - t0
    assert took < SLOW_DECODE_S, f"decode as {kind.TYPE} took {took:.1f} s of CPU"
    if msg is not None:
        assert type(msg) is kind
        wire = encode(msg)
        assert encode(decode(wire, kind)) == wire
    return msg


def test_every_message_type_has_an_example() -> None:
    assert set(EXAMPLES) == set(TYPES)
    for kind, msg in EXAMPLES.items():
        back = decode_checked(encode(msg), kind)
        assert back is not None and encode(back) == encode(msg)


# -- (a) arbitrary bytes ---------------------------------------------------------------------


@FUZZ
@given(st.binary(max_size=4096))
def test_arbitrary_bytes(payload: bytes) -> None:
    for kind in TYPES:
        decode_checked(payload, kind)


# msgpack type bytes followed by anything: the header paths (lengths, ext, nesting) of the
# unpacker are reached far more often than by uniform bytes.
_HEADERS = st.sampled_from(
    [bytes([b]) for b in [*range(0xC0, 0x100), 0x80, 0x8F, 0x90, 0x9F, 0xA0, 0xBF]]
)


@FUZZ
@given(st.lists(_HEADERS | st.binary(max_size=8), max_size=40).map(b"".join))
def test_msgpack_headers_and_fragments(payload: bytes) -> None:
    for kind in TYPES:
        decode_checked(payload, kind)


# -- (b) arbitrary msgpack values ------------------------------------------------------------

INTS = st.integers(-(2**63), 2**64 - 1)
FLOATS = st.floats(allow_nan=True, allow_infinity=True)
LEAVES = (
    st.none()
    | st.booleans()
    | INTS
    | st.integers(-3, 300)
    | FLOATS
    | st.text(max_size=24)
    | st.binary(max_size=48)
    | st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=8))
)
TREES = st.recursive(
    LEAVES,
    lambda kids: (
        st.lists(kids, max_size=6)
        | st.dictionaries(st.text(max_size=10) | INTS | st.binary(max_size=6), kids, max_size=6)
    ),
    max_leaves=40,
)
FIELD_NAMES = sorted({name for kind in TYPES for name in kind.model_fields})
GRID_FIELDS = sorted(set(GridPayload.model_fields) | set(MaskPayload.model_fields))


@st.composite
def message_like(draw: st.DrawFn) -> dict[Any, Any]:
    """Maps that mostly carry the right tag and version and real field names (random values),
    so that the validation of the fields themselves is reached."""
    kind = draw(st.sampled_from(TYPES))
    body: dict[Any, Any] = {}
    if draw(st.integers(0, 9)) > 1:
        body["type"] = kind.TYPE
        body["v"] = draw(st.sampled_from([1, 1, 1, 1, 2, 0, -1, "1", None, 1.0, True, 2**64 - 1]))
    names = list(kind.model_fields) if draw(st.booleans()) else FIELD_NAMES
    for name in draw(st.lists(st.sampled_from(names), max_size=12)):
        if name in ("grid", "roi") and draw(st.booleans()):
            body[name] = draw(
                st.dictionaries(st.sampled_from(GRID_FIELDS), TREES | INTS, max_size=6)
            )
        else:
            body[name] = draw(TREES)
    if draw(st.integers(0, 4)) == 0:
        body.update(draw(st.dictionaries(st.text(max_size=8), TREES, max_size=3)))
    return body


@FUZZ
@given(message_like() | st.dictionaries(st.text(max_size=12), TREES, max_size=8) | TREES)
def test_arbitrary_msgpack_values(value: Any) -> None:
    payload = pack(value)
    for kind in TYPES:
        decode_checked(payload, kind)


# -- (c) valid messages, one thing wrong -----------------------------------------------------


def _retyped(value: Any) -> list[Any]:
    """The same value in other clothes (some of which lax validation may accept)."""
    out: list[Any] = [None, str(value), [value], {"value": value}, True, b"x", -1, 2**64 - 1]
    if isinstance(value, bool):
        out += [int(value), "true", "yes"]
    elif isinstance(value, int | float):
        out += [str(value).encode(), float(value), int(value) if math.isfinite(value) else 0]
        out += [-value, value * 1e300, math.nan, math.inf]
    elif isinstance(value, str):
        out += [value.encode(), value.upper(), value + "\x00", "", value * 100]
    elif isinstance(value, bytes):
        out += [value.decode("latin-1"), value[:-1], value + b"\x00", b""]
    elif isinstance(value, list):
        out += [tuple(value), value[:-1], value * 2, [], [[]], value[::-1]]
    elif isinstance(value, dict):
        out += [list(value.values()), {}, {**value, "extra": 1}]
    return out


def _paths(body: dict[str, Any]) -> list[tuple[Any, ...]]:
    """Every field path (into nested maps and lists) of a message body."""
    out: list[tuple[Any, ...]] = []

    def walk(node: Any, where: tuple[Any, ...]) -> None:
        if isinstance(node, dict):
            items: list[tuple[Any, Any]] = list(node.items())
        elif isinstance(node, list):
            items = list(enumerate(node))
        else:
            return
        for k, v in items:
            out.append((*where, k))
            walk(v, (*where, k))

    walk(body, ())
    return out


def _parent(body: Any, path: tuple[Any, ...]) -> Any:
    for k in path[:-1]:
        body = body[k]
    return body


@FUZZ
@given(st.sampled_from(list(EXAMPLES.values())), st.data())
def test_one_field_mutated_removed_or_retyped(msg: Message, data: st.DataObject) -> None:
    body = body_of(msg)
    path = data.draw(st.sampled_from(_paths(body)), label="path")
    parent = _parent(body, path)
    key = path[-1]
    action = data.draw(st.sampled_from(["mutate", "remove", "retype", "add"]), label="action")
    if action == "mutate":
        parent[key] = data.draw(TREES, label="value")
    elif action == "retype":
        parent[key] = data.draw(st.sampled_from(_retyped(parent[key])), label="value")
    elif action == "remove":
        del parent[key]
    else:  # a field that no schema has, beside this one
        target = parent if isinstance(parent, dict) else body
        target[data.draw(st.text(min_size=1, max_size=8), label="name")] = data.draw(TREES)
    got = decode_checked(pack(body), type(msg))
    if action == "remove" and path == ("type",):
        assert got is None
    fields = type(msg).model_fields
    removed = path[0] if action == "remove" and len(path) == 1 else None
    if removed in fields and (removed == "v" or fields[removed].is_required()):
        assert got is None


@FUZZ
@given(st.sampled_from(list(EXAMPLES.values())), st.data())
def test_truncated_and_spliced_bytes(msg: Message, data: st.DataObject) -> None:
    wire = encode(msg)
    cut = data.draw(st.integers(0, len(wire) - 1), label="cut")
    assert decode_checked(wire[:cut], type(msg)) is None  # a prefix is never a message
    where = data.draw(st.integers(0, len(wire)), label="where")
    junk = data.draw(st.binary(min_size=1, max_size=16), label="junk")
    for payload in (wire[:where] + junk + wire[where:], wire + junk, wire[:where] + wire[cut:]):
        for kind in TYPES:
            decode_checked(payload, kind)


@FUZZ
@given(st.sampled_from(list(EXAMPLES.values())), st.data())
def test_flipped_bytes(msg: Message, data: st.DataObject) -> None:
    wire = bytearray(encode(msg))
    for _ in range(data.draw(st.integers(1, 6))):
        wire[data.draw(st.integers(0, len(wire) - 1))] = data.draw(st.integers(0, 255))
    for kind in TYPES:
        decode_checked(bytes(wire), kind)


# -- (d) grids, floats, versions, tags, declared sizes ---------------------------------------

SIZES = st.integers(-2, 8) | st.integers(-(2**63), 2**64 - 1) | st.sampled_from([10**9, 10**18])
CELLS = st.sampled_from([0, 100, -1]) | st.integers(-128, 127)


@st.composite
def grid_fields(draw: st.DrawFn) -> dict[str, Any]:
    """Grid fields whose declared shape often disagrees with their data."""
    rows, cols = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    true_rows, true_cols = rows, cols
    if draw(st.booleans()):
        true_rows, true_cols = draw(st.integers(0, 7)), draw(st.integers(0, 7))
    cells = draw(st.lists(CELLS, min_size=true_rows * true_cols, max_size=true_rows * true_cols))
    raw = np.array(cells, dtype=np.int8).tobytes()
    data = zlib.compress(raw) if draw(st.integers(0, 5)) else raw
    return {
        "rows": draw(st.just(rows) | SIZES),
        "cols": draw(st.just(cols) | SIZES),
        "resolution": draw(st.just(0.1) | FLOATS),
        "origin": draw(st.just([0.0, 0.0, 0.0]) | st.lists(FLOATS, min_size=0, max_size=4)),
        "data": data,
    }


@FUZZ
@given(grid_fields())
def test_grids_whose_shape_does_not_match_their_data(grid: dict[str, Any]) -> None:
    body = body_of(EXAMPLES[MapUpdate])
    body["grid"] = grid
    got = decode_checked(pack(body), MapUpdate)
    if got is not None:
        out = got.grid.to_grid()
        assert out.shape == (grid["rows"], grid["cols"])
        assert zlib.decompress(grid["data"]) == out.data.tobytes()


@FUZZ
@given(st.integers(-2, 70), st.integers(-2, 70), st.integers(0, 600), st.booleans())
def test_masks_whose_shape_does_not_match_their_data(
    rows: int, cols: int, nbytes: int, compress: bool
) -> None:
    body = body_of(EXAMPLES[Subtask])
    raw = bytes(range(256)) * (nbytes // 256) + bytes(nbytes % 256)
    body["roi"] = {"rows": rows, "cols": cols, "data": zlib.compress(raw) if compress else raw}
    got = decode_checked(pack(body), Subtask)
    if got is not None:
        assert got.roi.to_mask().shape == (rows, cols)
        assert (rows * cols + 7) // 8 == nbytes


def _float_fields(body: dict[str, Any]) -> list[tuple[Any, ...]]:
    return [p for p in _paths(body) if isinstance(_parent(body, p)[p[-1]], float)]


@FUZZ
@given(
    st.sampled_from([m for m in EXAMPLES.values() if _float_fields(body_of(m))]),
    st.data(),
    st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_nan_and_inf_are_refused(msg: Message, data: st.DataObject, bad: float) -> None:
    body = body_of(msg)
    path = data.draw(st.sampled_from(_float_fields(body)))
    _parent(body, path)[path[-1]] = bad
    assert decode_checked(pack(body), type(msg)) is None


@FUZZ
@given(
    st.sampled_from(list(EXAMPLES.values())),
    st.one_of(
        st.integers(-(2**63), 2**64 - 1).filter(lambda v: v != 1),
        FLOATS.filter(lambda v: v != 1),
        st.text(max_size=4),
        st.none(),
        st.just(False),
        st.binary(max_size=2),
    ),
)
def test_wrong_version_is_refused(msg: Message, version: Any) -> None:
    body = body_of(msg)
    body["v"] = version
    assert decode_checked(pack(body), type(msg)) is None


@FUZZ
@given(st.sampled_from(list(EXAMPLES.values())), TREES)
def test_wrong_type_tag_is_refused(msg: Message, tag: Any) -> None:
    body = body_of(msg)
    if tag == msg.TYPE:
        return
    body["type"] = tag
    assert decode_checked(pack(body), type(msg)) is None
    for kind in TYPES:  # and as every other type: the tag decides
        if kind is not type(msg):
            assert decode_checked(encode(msg), kind) is None


@FUZZ
@given(st.sampled_from(["path", "guide_path"]), st.integers(10_001, 40_000))
def test_overlong_paths_are_refused(field: str, n: int) -> None:
    kind = NavGoal if field == "path" else Subtask
    body = body_of(EXAMPLES[kind])
    body[field] = [[0.0, 0.0]] * n
    assert decode_checked(pack(body), kind) is None


def _bounded(fn: Callable[[], object], max_mb: float) -> None:
    """Run ``fn`` and check that it allocated at most ``max_mb`` MB at its peak."""
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < max_mb * 1e6, f"peak allocation {peak / 1e6:.0f} MB"


def _refused(payload: bytes, kind: type[Message]) -> Callable[[], None]:
    def run() -> None:
        assert decode_checked(payload, kind) is None

    return run


@pytest.mark.parametrize(
    ("rows", "cols"), [(10**9, 1), (1, 10**9), (31_623, 31_623), (2**64 - 1, 2**64 - 1)]
)
@pytest.mark.parametrize("kind", [MapUpdate, MapTiles, Subtask], ids=lambda t: t.TYPE)
def test_huge_declared_grids_are_refused_without_allocating_them(
    kind: type[Message], rows: int, cols: int
) -> None:
    assert rows * cols > MAX_GRID_CELLS
    body = body_of(EXAMPLES[kind])
    fields = {MapUpdate: body.get("grid"), MapTiles: body, Subtask: body.get("roi")}[kind]
    fields.update(rows=rows, cols=cols, data=zlib.compress(bytes(1000), 9))
    _bounded(_refused(pack(body), kind), max_mb=5)


@pytest.mark.parametrize(
    "header",
    [
        b"\xdd\xff\xff\xff\xff",  # array32 of 4 G items
        b"\xdf\xff\xff\xff\xff",  # map32 of 4 G pairs
        b"\xdb\xff\xff\xff\xff",  # str32 of 4 GB
        b"\xc6\xff\xff\xff\xff",  # bin32 of 4 GB
        b"\xc9\xff\xff\xff\xff\x01",  # ext32 of 4 GB
        b"\x82\xa4type\xa3map\xa4grid\xdd\xff\xff\xff\xff",  # inside a real-looking map
    ],
)
def test_huge_declared_msgpack_lengths_are_refused_without_allocating_them(
    header: bytes,
) -> None:
    for kind in TYPES:
        _bounded(_refused(header + bytes(64), kind), max_mb=5)


def _array32(n: int) -> bytes:
    return b"\xdd" + n.to_bytes(4, "big")


def _container_bomb(kind: str) -> bytes:
    """About 16 MB of msgpack that would unpack into millions of small Python objects."""
    n = MAX_PAYLOAD_BYTES - 64
    if kind == "empty arrays":
        return _array32(n) + b"\x90" * n
    if kind == "empty maps":
        return _array32(n) + b"\x80" * n
    if kind == "tree of empty arrays":
        inner = _array32(10_000) + b"\x90" * 10_000
        return _array32(n // len(inner)) + inner * (n // len(inner))
    if kind == "nested strings":  # each level holds 20 000 short strings, then the next level
        level = _array32(20_000) + b"\xa2ab" * 19_999
        return level * (n // len(level)) + b"\xc0"
    assert kind == "map with a bomb in its grid"
    head = pack({"type": "map", "v": 1, "source": "r1", "seq": 0, "t": 0.0})
    head = bytes([head[0] + 1]) + head[1:] + pack("grid") + b"\x81" + pack("data")
    return head + _array32(n - len(head)) + b"\x90" * (n - len(head))


@pytest.mark.parametrize(
    "bomb",
    [
        "empty arrays",
        "empty maps",
        "tree of empty arrays",
        "nested strings",
        "map with a bomb in its grid",
    ],
)
def test_container_bombs_are_refused_quickly_and_in_bounded_memory(bomb: str) -> None:
    payload = _container_bomb(bomb)
    assert len(payload) <= MAX_PAYLOAD_BYTES
    t0 = time.thread_time()  # CPU time, as SLOW_DECODE_S
    for kind in (MapUpdate, Subtask, Pose):
        _bounded(_refused(payload, kind), max_mb=64)
    assert time.thread_time() - t0 < 3.0


def test_a_large_real_grid_still_decodes() -> None:
    """The limits above do not refuse a real large map (its bulk is one bin value)."""
    rng = np.random.default_rng(0)
    data = rng.choice(np.array([0, 100, -1], dtype=np.int8), size=(2000, 3000))
    grid = OccupancyGrid(data, 0.05)
    msg = MapUpdate(source="global", seq=1, t=0.0, grid=GridPayload.from_grid(grid, level=1))
    wire = encode(msg)
    assert 256 * 1024 < len(wire) <= MAX_PAYLOAD_BYTES
    back = decode(wire, MapUpdate)
    assert np.array_equal(back.grid.to_grid().data, data)


def test_a_longest_path_still_decodes() -> None:
    """Beside a large mask, too: the structure of a large payload is measured, not refused."""
    path = [(float(i), float(-i)) for i in range(10_000)]
    mask = np.random.default_rng(1).random((3000, 3000)) < 0.5
    roi = MaskPayload.from_mask(mask).model_dump()
    for kind, fields in ((NavGoal, {"path": path}), (Subtask, {"guide_path": path, "roi": roi})):
        msg = kind.model_validate({**EXAMPLES[kind].model_dump(), **fields})
        wire = encode(msg)
        assert encode(decode(wire, kind)) == wire
    assert len(wire) > MAX_STRUCTURE_BYTES


def test_sender_chosen_problems_do_not_grow_the_drop_counter(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Type tags and field names are quoted in problems: 500 different ones must not make
    500 kinds (and 500 log lines), nor keep a 100 kB tag."""
    counter = DropCounter(log_every_s=3600.0)
    with caplog.at_level(logging.WARNING, logger="rgx.protocol"):
        for i in range(500):
            counter.parse("pose/r1", pack({"type": f"tag{i}" * (1 + i * 20)}), Pose)
        counter.parse("pose/r1", pack({"type": "pose", "v": 1, "x" * 100_000: 1}), Pose)
    assert counter.total == 501
    assert len(counter.counts) == MAX_DROP_KINDS + 1
    assert counter.counts["pose: other problems"] == 501 - MAX_DROP_KINDS
    assert max(len(kind) for kind in counter.counts) <= 200
    assert len(caplog.records) == MAX_DROP_KINDS + 1
    assert max(len(r.getMessage()) for r in caplog.records) < 600

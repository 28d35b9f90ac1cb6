"""The wire protocol: exact round trips, and hostile bytes that must end as ProtocolError."""

from __future__ import annotations

import logging
import math
import time
import zlib
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from rgx.algo.grid import OccupancyGrid, grid_from_strings
from rgx.maps import builtin_map
from rgx.protocol import (
    MAX_PAYLOAD_BYTES,
    MESSAGE_TYPES,
    TOPICS,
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
    topic_of,
)

SMALL_GRID = grid_from_strings(
    [
        "#####",
        "#..?#",
        "#.??#",
        "#####",
    ],
    resolution=0.25,
)
MASK = np.array(
    [[True, False, True, True, False, False, True], [False, True, False, False, True, True, False]]
)

EXAMPLES: dict[type[Message], Message] = {
    Clock: Clock(t=12.5, speed=2.0, running=False),
    MapUpdate: MapUpdate(source="global", seq=3, t=1.0, grid=GridPayload.from_grid(SMALL_GRID)),
    MapTiles: MapTiles.of(SMALL_GRID, [0], [2], source="r1", epoch=5, seq=3, t=1.0, tile=8),
    Pose: Pose(robot="r1", seq=7, t=2.5, x=1.25, y=-3.5, yaw=math.pi, odometry_m=10.0, goal_id=4),
    NavGoal: NavGoal(robot="r2", goal_id=1, t=0.5, path=[(0.0, 0.0), (1.5, 2.25)]),
    NavResult: NavResult(robot="r2", goal_id=1, t=9.0, status="blocked", detail="door shut"),
    Subtask: Subtask(
        robot="robot_7",
        subtask_id=12,
        plan_id=3,
        t=4.0,
        roi=MaskPayload.from_mask(MASK),
        guide_path=[(1.0, 1.0), (2.0, 1.5)],
        expected_workload_m=42.5,
        regions=5,
    ),
    Progress: Progress(
        robot="r1",
        seq=2,
        t=5.0,
        subtask_id=-1,
        state="idle",
        explored_workload_m=0.0,
        remaining_workload_m=0.0,
        expected_workload_m=0.0,
        plans=3,
        last_plan_ms=12.5,
    ),
    Command: Command(kind="replan", issued_by="test"),
    CenterStatus: CenterStatus(
        seq=1,
        t=3.0,
        state="exploring",
        plans=2,
        explored_area_m2=150.25,
        regions=8,
        last_plan_ms=80.0,
        reason="new map",
    ),
    LogLine: LogLine(
        node="center", seq=7, t=3.5, level="info", logger="rgx.center", text="plan 3: 8 regions"
    ),
}
TYPES = list(MESSAGE_TYPES.values())
VALID_PAYLOADS = [encode(m) for m in EXAMPLES.values()]


def body_of(msg: Message) -> dict[str, Any]:
    """The unpacked map of a message, to be edited into an invalid one."""
    body: dict[str, Any] = msgpack.unpackb(encode(msg), raw=False)
    return body


def packed(body: dict[str, Any]) -> bytes:
    out: bytes = msgpack.packb(body, use_bin_type=True)
    return out


def decode_or_refuse(payload: bytes, kind: type[Message]) -> Message | None:
    """decode(), with ProtocolError as None; any other exception fails the test."""
    try:
        return decode(payload, kind)
    except ProtocolError:
        return None


# -- round trips ---------------------------------------------------------------------------


def test_every_message_type_has_an_example() -> None:
    assert set(EXAMPLES) == set(TYPES)


@pytest.mark.parametrize("kind", TYPES, ids=lambda t: t.TYPE)
def test_every_message_round_trips_exactly(kind: type[Message]) -> None:
    msg = EXAMPLES[kind]
    wire = encode(msg)
    back = decode(wire, kind)
    assert type(back) is kind
    assert encode(back) == wire
    assert back.model_dump() == msg.model_dump()


@pytest.mark.parametrize("kind", TYPES, ids=lambda t: t.TYPE)
def test_a_message_is_refused_as_another_type(kind: type[Message]) -> None:
    wire = encode(EXAMPLES[kind])
    for other in TYPES:
        if other is not kind:
            with pytest.raises(ProtocolError, match="type tag"):
                decode(wire, other)


def test_a_real_map_round_trips_cell_for_cell() -> None:
    grid = builtin_map("campus").grid
    msg = MapUpdate(source="r1", seq=1, t=0.0, grid=GridPayload.from_grid(grid))
    wire = encode(msg)
    assert len(wire) < grid.data.size // 10  # compressed, not a list of numbers
    back = decode(wire, MapUpdate).grid.to_grid()
    assert back.shape == grid.shape
    assert back.data.dtype == np.int8
    assert np.array_equal(back.data, grid.data)
    assert (back.resolution, back.origin) == (grid.resolution, grid.origin)


def test_small_grid_keeps_its_geometry() -> None:
    grid = OccupancyGrid(SMALL_GRID.data, 0.05, (-2.5, 1.0, 0.5))
    back = decode(
        encode(MapUpdate(source="r3", seq=0, t=0.0, grid=GridPayload.from_grid(grid))), MapUpdate
    )
    out = back.grid.to_grid()
    assert np.array_equal(out.data, grid.data)
    assert (out.resolution, out.origin) == (0.05, (-2.5, 1.0, 0.5))


def test_a_payload_keeps_its_grid_and_bytes_from_elsewhere_always_decode() -> None:
    grid = builtin_map("campus").grid
    payload = GridPayload.from_grid(grid)
    assert payload.to_grid() is grid  # in-process: no decompression round trip
    msg = MapUpdate(source="r1", seq=0, t=0.0, grid=payload)
    assert msg.grid.to_grid() is grid  # nor when the payload goes into a message
    fields = payload.model_dump()
    again = GridPayload.model_validate(fields)  # the same fields, not made by from_grid
    assert again.to_grid() is not grid
    assert np.array_equal(again.to_grid().data, grid.data)
    bad = {**fields, "data": fields["data"][: len(fields["data"]) // 2]}
    with pytest.raises(ValidationError):
        GridPayload.model_validate(bad)
    with pytest.raises(ValidationError):  # a context from outside is no way around it
        GridPayload.model_validate(bad, context={"rgx.source_grid": "not a grid"})


@pytest.mark.parametrize("shape", [(1, 1), (2, 7), (3, 8), (13, 5), (64, 65)])
def test_mask_round_trips(shape: tuple[int, int]) -> None:
    mask = np.random.default_rng(sum(shape)).random(shape) < 0.4
    payload = MaskPayload.from_mask(mask)
    back = MaskPayload.model_validate(payload.model_dump())
    assert back.to_mask().dtype == bool
    assert np.array_equal(back.to_mask(), mask)
    msg = Subtask.model_validate({**EXAMPLES[Subtask].model_dump(), "roi": payload.model_dump()})
    assert np.array_equal(decode(encode(msg), Subtask).roi.to_mask(), mask)


# -- hostile bytes -------------------------------------------------------------------------

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=512))
def test_random_bytes_are_refused(payload: bytes) -> None:
    for kind in TYPES:
        decode_or_refuse(payload, kind)


@FUZZ
@given(st.sampled_from(VALID_PAYLOADS), st.data())
def test_truncated_payloads_are_refused(payload: bytes, data: st.DataObject) -> None:
    cut = data.draw(st.integers(0, len(payload) - 1))
    for kind in TYPES:
        assert decode_or_refuse(payload[:cut], kind) is None


@FUZZ
@given(
    st.sampled_from(VALID_PAYLOADS),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 255)), min_size=1, max_size=8),
)
def test_flipped_bytes_decode_or_are_refused(payload: bytes, flips: list[tuple[int, int]]) -> None:
    mutated = bytearray(payload)
    for where, xor in flips:
        mutated[where % len(mutated)] ^= xor
    for kind in TYPES:
        decode_or_refuse(bytes(mutated), kind)


MSGPACK_INT = st.integers(-(2**63), 2**64 - 1)
LEAVES = (
    st.none()
    | st.booleans()
    | MSGPACK_INT
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20)
    | st.binary(max_size=40)
)
TREES = st.recursive(
    LEAVES,
    lambda children: (
        st.lists(children, max_size=5)
        | st.dictionaries(
            st.text(max_size=10) | MSGPACK_INT | st.binary(max_size=5), children, max_size=5
        )
    ),
    max_leaves=30,
)
FIELD_NAMES = sorted({name for kind in TYPES for name in kind.model_fields} | {"type"})


@st.composite
def message_like_maps(draw: st.DrawFn) -> dict[Any, Any]:
    """Maps that often carry a right type tag and version, so validation is reached."""
    kind = draw(st.sampled_from(TYPES))
    body: dict[Any, Any] = {}
    if draw(st.booleans()):
        body["type"] = kind.TYPE
        body["v"] = draw(st.sampled_from([1, 1, 1, 2, 0, "1", None, 1.0, True]))
    for name in draw(st.lists(st.sampled_from(FIELD_NAMES), max_size=10)):
        body[name] = draw(TREES)
    body.update(draw(st.dictionaries(st.text(max_size=8) | MSGPACK_INT, TREES, max_size=3)))
    return body


@FUZZ
@given(message_like_maps() | st.dictionaries(st.text(max_size=10), TREES, max_size=6) | TREES)
def test_random_msgpack_values_are_refused(value: Any) -> None:
    payload = packed(value)
    for kind in TYPES:
        decode_or_refuse(payload, kind)


@FUZZ
@given(st.sampled_from(list(EXAMPLES.values())), st.data())
def test_one_bad_field_is_refused(msg: Message, data: st.DataObject) -> None:
    body = body_of(msg)
    name = data.draw(st.sampled_from(sorted(set(body) - {"type", "v"})))
    body[name] = data.draw(TREES)
    decoded = decode_or_refuse(packed(body), type(msg))
    if decoded is not None:  # a lucky value that is valid after all: it must re-encode
        assert type(decoded) is type(msg)
        encode(decoded)


def test_oversized_payload_is_refused_before_parsing() -> None:
    with pytest.raises(ProtocolError, match="exceeds"):
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1), MapUpdate)


def grid_body(rows: int, cols: int, data: bytes) -> dict[str, Any]:
    body = body_of(EXAMPLES[MapUpdate])
    body["grid"].update(rows=rows, cols=cols, data=data)
    return body


def test_zlib_bomb_is_refused_quickly() -> None:
    bomb = zlib.compress(bytes(64_000_000), 9)  # 64 MB of zeros in about 60 kB
    assert len(bomb) < MAX_PAYLOAD_BYTES
    payload = packed(grid_body(100, 100, bomb))
    t0 = time.perf_counter()
    with pytest.raises(ProtocolError, match="expected 10000"):
        decode(payload, MapUpdate)
    assert time.perf_counter() - t0 < 0.5
    mask_bomb = body_of(EXAMPLES[Subtask])
    mask_bomb["roi"].update(rows=10, cols=10, data=bomb)
    t0 = time.perf_counter()
    with pytest.raises(ProtocolError, match="roi"):
        decode(packed(mask_bomb), Subtask)
    assert time.perf_counter() - t0 < 0.5


@pytest.mark.parametrize(
    ("rows", "cols", "raw", "problem"),
    [
        (2, 2, bytes([0, 100, 50, 0]), "other than 0, 100 and -1"),
        (2, 2, bytes([0, 1, 0, 0]), "other than 0, 100 and -1"),
        (2, 2, bytes([0, 100, 0]), "expected 4"),  # too short
        (2, 2, bytes(5), "expected 4"),  # too long
        (5001, 5001, bytes(1), "too large"),
    ],
)
def test_bad_grids_are_refused(rows: int, cols: int, raw: bytes, problem: str) -> None:
    with pytest.raises(ProtocolError, match=problem):
        decode(packed(grid_body(rows, cols, zlib.compress(raw))), MapUpdate)


def test_grid_data_that_is_not_zlib_is_refused() -> None:
    with pytest.raises(ProtocolError, match="not valid zlib"):
        decode(packed(grid_body(2, 2, b"\x00\x00\x00\x00")), MapUpdate)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["x", "y", "yaw", "t", "odometry_m"])
def test_non_finite_pose_is_refused(field: str, bad: float) -> None:
    body = body_of(EXAMPLES[Pose])
    body[field] = bad
    with pytest.raises(ProtocolError, match=field):
        decode(packed(body), Pose)


@pytest.mark.parametrize("robot", ["global", "R1", "a/b", "", "r" * 40, "1r", "r 1", 7, None])
@pytest.mark.parametrize("kind", [Pose, Subtask, Progress], ids=lambda t: t.TYPE)
def test_bad_robot_ids_are_refused(kind: type[Message], robot: object) -> None:
    body = body_of(EXAMPLES[kind])
    body["robot"] = robot
    with pytest.raises(ProtocolError, match="robot"):
        decode(packed(body), kind)


@pytest.mark.parametrize("robot", ["r1", "robot_7", "a", "a" + "b" * 31])
def test_good_robot_ids_are_accepted(robot: str) -> None:
    body = body_of(EXAMPLES[Pose])
    body["robot"] = robot
    assert decode(packed(body), Pose).robot == robot


@pytest.mark.parametrize("version", [2, 0, "1", None])
def test_wrong_version_is_refused(version: object) -> None:
    body = body_of(EXAMPLES[Clock])
    body["v"] = version
    with pytest.raises(ProtocolError, match="version"):
        decode(packed(body), Clock)


@pytest.mark.parametrize("tag", ["pose", "Clock", "", None, 1])
def test_wrong_type_tag_is_refused(tag: object) -> None:
    body = body_of(EXAMPLES[Clock])
    body["type"] = tag
    with pytest.raises(ProtocolError, match="type tag"):
        decode(packed(body), Clock)
    del body["type"]
    with pytest.raises(ProtocolError, match="type tag"):
        decode(packed(body), Clock)


def test_unknown_fields_are_refused() -> None:
    body = body_of(EXAMPLES[Command])
    body["extra"] = 1
    with pytest.raises(ProtocolError, match="extra"):
        decode(packed(body), Command)


def test_not_a_map_is_refused() -> None:
    with pytest.raises(ProtocolError, match="expected a map"):
        decode(packed([1, 2]), Clock)  # type: ignore[arg-type]


# -- counting drops ------------------------------------------------------------------------


def test_drop_counter_counts_every_drop_and_logs_each_kind_once_per_window(
    caplog: pytest.LogCaptureFixture,
) -> None:
    counter = DropCounter(log_every_s=3600.0)
    garbage = b"\xc1"
    with caplog.at_level(logging.WARNING, logger="rgx.protocol"):
        for _ in range(100):
            assert counter.parse("pose/r1", garbage, Pose) is None
        for _ in range(5):
            assert counter.parse("pose/r2", packed({"type": "clock"}), Pose) is None
        for _ in range(3):
            assert counter.parse("maps/r1", garbage, MapUpdate) is None
        assert counter.parse("pose/r1", encode(EXAMPLES[Pose]), Pose) == EXAMPLES[Pose]
    assert counter.total == 108
    assert counter.counts == {
        "pose: not msgpack (FormatError)": 100,
        "pose: type tag 'clock' is not 'pose'": 5,
        "maps: not msgpack (FormatError)": 3,
    }
    assert len(caplog.records) == 3  # one line per kind, not 108
    assert all(r.levelno == logging.WARNING for r in caplog.records)
    assert "pose/r1" in caplog.records[0].getMessage()


def test_drop_counter_logs_again_after_its_window(caplog: pytest.LogCaptureFixture) -> None:
    counter = DropCounter(log_every_s=0.0)
    with caplog.at_level(logging.WARNING, logger="rgx.protocol"):
        for _ in range(3):
            counter.drop("cmd", "bad")
    assert counter.counts == {"cmd: bad": 3}
    messages = [r.getMessage() for r in caplog.records]
    assert [m.endswith(f"{i} of this kind so far") for i, m in enumerate(messages, 1)] == [True] * 3


# -- the topic table: one way in -------------------------------------------------------------

KEY_OF: dict[type[Message], str] = {
    Clock: "clock",
    MapTiles: "maps/r1",
    Pose: "pose/r1",
    NavGoal: "nav/goal/r2",
    NavResult: "nav/result/r2",
    Subtask: "subtask/robot_7",
    Progress: "progress/r1",
    Command: "cmd",
    CenterStatus: "status/center",
    LogLine: "log/center",
}


def test_every_message_type_has_its_key_in_the_topic_table():
    assert {t.type for t in TOPICS} == set(KEY_OF)
    cores = {t.core_type for t in TOPICS if t.core_type is not None}
    assert cores == {MapUpdate}  # a whole map: rebuilt from tiles, never on the wire
    assert {t.type for t in TOPICS} | cores == set(MESSAGE_TYPES.values())
    for cls, key in KEY_OF.items():
        topic = topic_of(key)
        assert topic is not None and topic.type is cls, key
    assert DropCounter().on_its_key("maps/global", EXAMPLES[MapUpdate])
    for key in ("alive/client/r1", "pose", "pose/r1/x", "nav/r1", "maps/", "clocks", ""):
        assert topic_of(key) is None, key


@pytest.mark.parametrize("cls", list(KEY_OF))
def test_a_message_on_its_own_key_comes_through(cls):
    drops = DropCounter()
    msg = EXAMPLES[cls]
    got, anything = (
        drops.sample(KEY_OF[cls], encode(msg), cls),
        drops.any_sample(KEY_OF[cls], encode(msg)),
    )
    assert got is not None and anything is not None
    assert encode(got) == encode(anything) == encode(msg)
    assert drops.on_its_key(KEY_OF[cls], msg)
    assert drops.total == 0


def test_a_message_about_another_robot_than_its_key_is_dropped_and_counted():
    drops = DropCounter()
    pose = EXAMPLES[Pose]  # robot r1
    assert drops.sample("pose/r2", encode(pose), Pose) is None
    assert drops.any_sample("pose/r2", encode(pose)) is None
    assert not drops.on_its_key("pose/r2", pose)
    subtask = EXAMPLES[Subtask]  # robot robot_7: a robot's subtask on another's key
    assert drops.sample("subtask/r1", encode(subtask), Subtask) is None
    tiles = {"source": "global", "epoch": 1, "seq": 1, "t": 0.0, "tile": 8}
    merged = MapTiles.of(SMALL_GRID, [0], [1], **tiles)  # not a robot's own map
    assert drops.sample("maps/r1", encode(merged), MapTiles) is None
    own = MapTiles.of(SMALL_GRID, [0], [1], **(tiles | {"source": "r1"}))
    assert drops.sample("maps/global", encode(own), MapTiles) is None
    got = drops.sample("maps/r1", encode(own), MapTiles)
    assert got is not None and encode(got) == encode(own)
    assert drops.total == 6
    assert set(drops.counts) == {f"{k}: key mismatch" for k in ("pose", "subtask", "maps")}


def test_a_message_on_a_key_of_another_type_is_dropped_and_counted():
    drops = DropCounter()
    pose = EXAMPLES[Pose]
    assert drops.sample("progress/r1", encode(pose), Pose) is None  # not a progress key
    assert drops.sample("progress/r1", encode(pose), Progress) is None  # payload of a pose
    assert not drops.on_its_key("progress/r1", pose)
    assert not drops.on_its_key("alive/client/r1", pose)
    assert drops.any_sample("alive/client/r1", b"1") is None  # no message: not counted
    assert drops.total == 4
    assert drops.counts["progress: wrong key"] == 2

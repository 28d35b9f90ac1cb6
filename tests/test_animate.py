"""Videos of recordings (rgx.recording.video): frames, geometry, formats and bad inputs."""

import math
import shutil
import sys
from pathlib import Path

import foxglove
import numpy as np
import pytest
from foxglove.channels import GridChannel, PoseInFrameChannel
from foxglove.messages import Pose, PoseInFrame, Quaternion, Vector3
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from PIL import Image

from rgx.algo.grid import FREE, UNKNOWN, OccupancyGrid
from rgx.evaluation.simrun import RunSpec, run_once
from rgx.protocol import GridPayload, MapUpdate, MaskPayload, Subtask
from rgx.recording import video as animate
from rgx.recording.channels import (
    TOPIC_MAP,
    TOPIC_MAP_TILES,
    TOPIC_REGION_TILES,
    TOPIC_REGIONS,
    TOPIC_STATS,
    map_grid_message,
    pose_topic,
    robot_colour,
)
from rgx.recording.live import open_recording
from rgx.recording.reader import RecordingError
from rgx.recording.recorder import Recorder
from rgx.recording.render import FREE_RGB, UNKNOWN_RGB
from rgx.recording.video import RenderStats, find_recording, render_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A short run of two robots on the empty map (30 simulated seconds)."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    spec = RunSpec(
        method="rgx", map_name="empty", robots=2, seed=0, compute_time="ignored", time_cap_s=30.0
    )
    run_once(spec, record=path)
    return path


@pytest.fixture(scope="module")
def facts(recording):
    """What the test needs to know about the recording, read with the MCAP library."""
    with recording.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        st = reader.get_summary().statistics
        first_map = None
        last_pose = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(
            topics=[TOPIC_MAP, pose_topic("r1"), pose_topic("r2")], log_time_order=True
        ):
            if channel.topic == TOPIC_MAP and first_map is None:
                first_map = (message.log_time, decoded)
            elif channel.topic != TOPIC_MAP:
                last_pose[channel.topic] = decoded.pose
    t0, grid = first_map
    rows = len(grid.data) // grid.row_stride
    return {
        "start": t0,
        "end": st.message_end_time,
        "rows": rows,
        "cols": grid.column_count,
        "res": grid.cell_size.x,
        "origin": (grid.pose.position.x, grid.pose.position.y),
        "last_pose": last_pose,
    }


@pytest.fixture(scope="module")
def gif(recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("gif") / "run.gif"
    return render_recording(recording, out)


def frames_of(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        out = []
        for k in range(im.n_frames):
            im.seek(k)
            out.append(np.asarray(im.convert("RGB")))
        return out


def expected_frames(facts, fps=10.0, speedup=20.0) -> int:
    span = facts["end"] - facts["start"]
    dt = round(speedup / fps * 1e9)
    return math.ceil(span / dt) + 1


def count(frame: np.ndarray, rgb) -> int:
    return int(np.all(frame == np.asarray(rgb, np.uint8), axis=-1).sum())


def test_gif_has_a_frame_per_step_and_the_map_size(gif, facts, recording):
    assert isinstance(gif, RenderStats)
    assert gif.path.is_file()
    scale = max(1, round(600 / max(facts["rows"], facts["cols"])))
    assert (gif.width, gif.height) == (facts["cols"] * scale, facts["rows"] * scale)
    assert gif.frames == expected_frames(facts)
    assert gif.sim_span_s == pytest.approx((facts["end"] - facts["start"]) / 1e9)
    assert gif.seconds > 0
    with Image.open(gif.path) as im:
        assert im.n_frames == gif.frames
        assert im.size == (gif.width, gif.height)
        assert im.info["duration"] == 100
        assert im.info["loop"] == 0
    assert [p.name for p in gif.path.parent.iterdir()] == ["run.gif"], "no temporary file left"


def test_frames_show_the_exploration(gif, facts):
    frames = frames_of(gif.path)
    first, last = frames[0], frames[-1]
    assert not np.array_equal(first, last)
    # The known area grows: fewer unknown-grey pixels at the end.
    assert count(last, UNKNOWN_RGB) < 0.9 * count(first, UNKNOWN_RGB)
    # Trajectories and robots in their colours (exact: the GIF palette holds them).
    for r in ("r1", "r2"):
        assert count(last, robot_colour(r)) > count(first, robot_colour(r)) > 0


def test_robots_are_where_the_recording_puts_them(gif, facts):
    """North up: world y grows upwards in the picture; x to the right."""
    last = frames_of(gif.path)[-1]
    scale = gif.width // facts["cols"]
    ox, oy = facts["origin"]
    for r in ("r1", "r2"):
        p = facts["last_pose"][pose_topic(r)]
        yaw = 2.0 * math.atan2(p.orientation.z, p.orientation.w)
        col = (p.position.x - ox) / facts["res"] * scale
        row = (facts["rows"] - (p.position.y - oy) / facts["res"]) * scale
        # Behind the robot's heading (its disc, not the white heading tick).
        x = round(col - 3 * math.cos(yaw))
        y = round(row + 3 * math.sin(yaw))
        patch = last[y - 1 : y + 2, x - 1 : x + 2]
        assert count(patch, robot_colour(r)) >= 5, (r, x, y)


def test_max_frames_caps_the_count_and_scale_sets_the_size(recording, facts, tmp_path):
    st = render_recording(recording, tmp_path / "few.gif", max_frames=4, scale=2)
    assert st.frames == 4
    assert (st.width, st.height) == (2 * facts["cols"], 2 * facts["rows"])
    with Image.open(st.path) as im:
        assert im.n_frames == 4
    one = render_recording(recording, tmp_path / "one.gif", max_frames=1, scale=1)
    assert one.frames == 1


def test_fps_and_speedup_set_the_frame_times(recording, facts, tmp_path):
    st = render_recording(recording, tmp_path / "fast.gif", fps=5, speedup=40, scale=1)
    assert st.frames == expected_frames(facts, fps=5, speedup=40)
    with Image.open(st.path) as im:
        assert im.info["duration"] == 200


def test_mp4(recording, tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "sub" / "run.mp4"
    st = render_recording(recording, out, max_frames=8)
    assert st.frames == 8
    assert st.width % 2 == 0 and st.height % 2 == 0
    data = out.read_bytes()
    assert len(data) > 1000
    assert data[4:8] == b"ftyp"
    assert [p.name for p in out.parent.iterdir()] == ["run.mp4"]


def test_a_failing_ffmpeg_leaves_no_video(recording, tmp_path, monkeypatch):
    false = shutil.which("false")
    if false is None:
        pytest.skip("no 'false' program")
    monkeypatch.setattr(animate, "ffmpeg_exe", lambda: false)
    with pytest.raises(RuntimeError, match="ffmpeg failed"):
        render_recording(recording, tmp_path / "run.mp4", max_frames=3)
    assert not list(tmp_path.iterdir())


def test_mp4_without_imageio_ffmpeg_says_what_to_install(recording, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(RuntimeError, match=r"rgx\[video\]"):
        render_recording(recording, tmp_path / "run.mp4")
    assert not list(tmp_path.iterdir())


def test_find_recording(recording, tmp_path):
    assert find_recording(recording) == recording
    assert find_recording(recording.parent) == recording
    with pytest.raises(ValueError, match="no"):
        find_recording(tmp_path)
    (tmp_path / "a.mcap").write_bytes(b"x")
    (tmp_path / "b.mcap").write_bytes(b"x")
    with pytest.raises(ValueError, match=r"2 recordings \(a\.mcap, b\.mcap\)"):
        find_recording(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"missing\.mcap"):
        find_recording(tmp_path / "missing.mcap")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(ValueError, match="not an MCAP"):
        find_recording(tmp_path / "notes.txt")


def test_a_folder_with_one_recording_renders(recording, tmp_path):
    st = render_recording(recording.parent, tmp_path / "v.gif", max_frames=2)
    assert st.frames == 2


def test_bad_recordings_give_one_line_errors(tmp_path):
    out = tmp_path / "out" / "v.gif"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        render_recording(tmp_path / "missing.mcap", out)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(RecordingError, match=r"garbage\.mcap is not a readable MCAP file") as e:
        render_recording(garbage, out)
    assert "\n" not in str(e.value)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.mcap is empty"):
        render_recording(empty, out)
    assert not out.parent.exists(), "nothing written for an unusable recording"


def test_a_recording_cut_short_renders_up_to_the_cut(recording, facts, tmp_path, caplog):
    """A killed writer leaves no summary: the frames go as far as the file does."""
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    st = render_recording(cut, tmp_path / "v.gif", scale=1)
    full = (facts["end"] - facts["start"]) / 1e9
    assert 0 < st.sim_span_s < full
    assert st.frames == math.ceil(st.sim_span_s / 2.0 - 1e-9) + 1
    assert "cut short" in caplog.text
    # What a killed writer leaves (rgx.recording.live.open_recording) is taken as it is.
    partial = tmp_path / ".run.mcap.partial"
    cut.rename(partial)
    assert find_recording(partial) == partial
    assert render_recording(partial, tmp_path / "p.gif", max_frames=2).frames == 2
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:64])
    with pytest.raises(ValueError, match=r"head\.mcap"):
        render_recording(head, tmp_path / "w.gif")


def test_recording_without_a_map(tmp_path):
    path = tmp_path / "poses.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, context=ctx):
        ch = PoseInFrameChannel(pose_topic("r1"), context=ctx)
        pose = Pose(position=Vector3(x=1, y=2, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))
        for k in range(3):
            ch.log(PoseInFrame(frame_id="map", pose=pose), log_time=k * 10**9)
    with pytest.raises(ValueError, match=r"poses\.mcap has no /map"):
        render_recording(path, tmp_path / "v.gif")


def test_bad_arguments(recording, tmp_path):
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        render_recording(recording, tmp_path / "v.avi")
    with pytest.raises(ValueError, match="fps"):
        render_recording(recording, tmp_path / "v.gif", fps=0)
    with pytest.raises(ValueError, match="speedup"):
        render_recording(recording, tmp_path / "v.gif", speedup=-1)
    with pytest.raises(ValueError, match="scale"):
        render_recording(recording, tmp_path / "v.gif", scale=0)
    with pytest.raises(ValueError, match="max_frames"):
        render_recording(recording, tmp_path / "v.gif", max_frames=0)
    assert not list(tmp_path.iterdir())


def test_failed_render_keeps_the_old_video(tmp_path):
    out = tmp_path / "v.gif"
    out.write_bytes(b"old")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    with pytest.raises(ValueError, match=r"bad\.mcap"):
        render_recording(bad, out)
    assert out.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap", "v.gif"]


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_grid_pose_places_maps_and_robots(tmp_path, yaw):
    """A map away from the world origin (and turned): robots and a later, smaller map of
    the same cells land where they belong; without an explored share the caption shows
    the known area."""
    res, rows, cols = 0.25, 40, 60
    o = np.array([-5.0, 3.0])
    c, s = math.cos(yaw), math.sin(yaw)

    def world(col, row):
        return o + np.array([c * col * res - s * row * res, s * col * res + c * row * res])

    first = OccupancyGrid(np.full((rows, cols), UNKNOWN, np.int8), res, (*o, yaw))
    patch_origin = world(10, 5)
    patch = OccupancyGrid(np.full((10, 10), FREE, np.int8), res, (*patch_origin, yaw))
    path = tmp_path / "placed.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(path, context=ctx):
        grid = GridChannel(TOPIC_MAP, context=ctx)
        pose = PoseInFrameChannel(pose_topic("r1"), context=ctx)
        stats = foxglove.Channel(TOPIC_STATS, message_encoding="json", context=ctx)
        grid.log(map_grid_message(first, 0.0), log_time=0)
        x, y = world(20.5, 8.5)
        q = Quaternion(x=0, y=0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        for k in range(11):
            p = Pose(position=Vector3(x=x, y=y, z=0), orientation=q)
            pose.log(PoseInFrame(frame_id="map", pose=p), log_time=k * 10**9)
        stats.log(b'{"known_m2": 6.25, "explored_share": null}', log_time=5 * 10**9)
        grid.log(map_grid_message(patch, 6.0), log_time=6 * 10**9)
        stats.log(b'{"known_m2": 6.25, "explored_share": null}', log_time=10 * 10**9)
    st = render_recording(path, tmp_path / "v.gif")
    scale = round(600 / cols)
    assert (st.width, st.height, st.frames) == (cols * scale, rows * scale, 6)
    last = frames_of(st.path)[-1]

    def pixel(col, row):
        return last[round((rows - row) * scale - 0.5), round(col * scale - 0.5)]

    # The robot (heading right in the picture: look left of its centre).
    px, py = 20.5 * scale - 0.5, (rows - 8.5) * scale - 0.5
    disc = last[round(py) - 1 : round(py) + 2, round(px) - 4 : round(px) - 1]
    assert count(disc, robot_colour("r1")) >= 6
    # The later map's free cells (its cells 0..9 are the canvas's columns 10..19, rows 5..14).
    assert tuple(pixel(15.5, 10.5)) == FREE_RGB
    assert tuple(pixel(8.5, 10.5)) == UNKNOWN_RGB
    assert tuple(pixel(45.5, 30.5)) == UNKNOWN_RGB


@pytest.mark.parametrize("yaw", [0.0, 0.5])
def test_between_keyframes_the_frames_show_the_map_and_regions_from_tiles(tmp_path, yaw):
    """The whole map comes only now and then (keyframes); the frames between them draw
    the tiles that changed."""
    res, rows, cols = 0.25, 70, 90
    blank = OccupancyGrid(np.full((rows, cols), UNKNOWN, np.int8), res, (-5.0, 3.0, yaw))
    data = blank.data.copy()
    data[30:40, 58:70] = FREE  # across the first two columns of tiles
    seen = blank.with_data(data)
    roi = np.zeros((rows, cols), bool)
    roi[5:25, 40:60] = True
    path = tmp_path / "tiles.mcap"
    ctx = foxglove.Context()
    with open_recording(path, ctx):
        rec = Recorder(ctx, robots=["r1"], keyframe_bytes_per_s=1.0)  # no keyframe between
        maps = [(0.0, blank), (5.0, seen)]
        for seq, (t, grid) in enumerate(maps):
            payload = GridPayload.from_grid(grid)
            rec.feed("maps/r1", MapUpdate(source="r1", seq=seq, t=t, grid=payload))
            rec.advance(t)
        subtask = Subtask(
            robot="r1", subtask_id=1, plan_id=1, t=5.0, roi=MaskPayload.from_mask(roi),
            guide_path=[], expected_workload_m=1.0, regions=1,
        )  # fmt: skip
        rec.feed("subtask/r1", subtask)
        rec.event(10.0, "end")
        rec.advance(10.0)
        counts = dict(rec.stats.messages)
        rec.finish()
    assert counts[TOPIC_MAP] == 1 and counts[TOPIC_MAP_TILES] == 2, counts
    assert counts[TOPIC_REGIONS] == 1 and counts[TOPIC_REGION_TILES] == 1, counts
    st = render_recording(path, tmp_path / "v.gif", scale=1, fps=10.0, speedup=20.0)
    assert st.frames == 6  # t = 0, 2, ..., 10: the last keyframe comes only at 10
    frames = frames_of(st.path)
    before, between = frames[1], frames[4]  # t = 2 and t = 8

    def cell(frame, row, col):
        return tuple(frame[rows - 1 - row, col])

    for col in (60, 66):  # one cell in each tile
        assert cell(before, 35, col) == UNKNOWN_RGB
        assert cell(between, 35, col) == FREE_RGB
    assert cell(between, 35, 80) == UNKNOWN_RGB
    assert cell(before, 15, 50) == UNKNOWN_RGB and cell(between, 15, 50) != UNKNOWN_RGB
    # The frame between keyframes shows what the final keyframe shows (below the caption).
    middle = (slice(28, rows), slice(0, cols))
    np.testing.assert_array_equal(between[middle], frames[-1][middle])

"""Videos of recordings: a run's MCAP file (see :mod:`rgx.recording`) as a GIF or an MP4.

:func:`render_recording` reads the recording once, in log-time order, and draws a frame
every ``speedup / fps`` simulated seconds (the last one at the end of the recording): the
team's map (``/map``), each robot's region of interest (``/regions``) tinted over it, each
robot's trajectory so far (its ``/robots/<r>/pose`` messages) and its current pose, its
current guide path (``/subtasks``, dotted) and a caption with the simulated time, the
explored share (``/stats``) and the robots in their colours.

Frames are drawn with numpy and Pillow only. Map and regions are decoded only when a frame
needs them (a recording holds many more maps than a video shows), the trajectories are
drawn incrementally into a layer of their own, so a frame costs about the same at the end
of a long run as at its start.

The picture has the geometry of the first ``/map`` (north up, ``scale`` pixels per cell);
a later map or regions grid of another size or origin is placed by its origin. A recording
cut short (no summary: its writer was killed) is rendered up to the cut.

GIFs get a fixed palette holding the exact colours of the map, robots and tints
(:func:`_gif_palette`); writing the files is :mod:`rgx.recording.encode`'s.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw

from rgx.fileio import atomic_file
from rgx.recording.channels import (
    MAP_TILE_PREFIX,
    REGION_TILE_PREFIX,
    TOPIC_MAP,
    TOPIC_MAP_TILES,
    TOPIC_REGION_TILES,
    TOPIC_REGIONS,
    TOPIC_STATS,
    TOPIC_SUBTASKS,
    pose_topic,
    region_table,
    robot_colour,
    tile_from_entity,
)
from rgx.recording.encode import ffmpeg_exe, write_gif, write_mp4
from rgx.recording.reader import RecordedMessage, RecordingError, RecordingReader, topic_robot
from rgx.recording.reader import find_recording as find_recording
from rgx.recording.render import FREE_RGB, OCCUPIED_RGB, ROBOT_RGB, UNKNOWN_RGB, _font

log = logging.getLogger("rgx.animate")

Rgb = tuple[int, int, int]
U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]

FORMATS: Final = (".gif", ".mp4")
TARGET_SIDE_PX: Final = 600
"""The default ``scale`` makes the picture's longer side about this long."""
REGION_ALPHA_MAX: Final = 70
"""Region tints are at most this opaque (of 255), so that the map stays readable under
them; walls are not tinted."""
RIM_ALPHA: Final = 200
"""Opacity of a region's colour on its rim (the cells along its border)."""
CAPTION_VEIL: Final = 215
"""Opacity of the caption's white box (of 255)."""
CAPTION_RIM_RGB: Final[Rgb] = (120, 120, 120)
OUTLINE_RGB: Final[Rgb] = (30, 30, 30)
_SUBTASK_ID: Final = "subtask-"
_LINE_STRIP: Final = 0  # foxglove.LinePrimitive.Type.LINE_STRIP
_DELETE_ALL: Final = 1  # foxglove.SceneEntityDeletion.Type.ALL


@dataclass(frozen=True)
class RenderStats:
    """What :func:`render_recording` made: ``frames`` frames of ``width`` x ``height``
    pixels (an MP4's padded to even sizes) covering ``sim_span_s`` simulated seconds, in
    ``seconds`` of wall time, written to ``path``."""

    frames: int
    width: int
    height: int
    sim_span_s: float
    seconds: float
    path: Path


def render_recording(
    recording: Path,
    out: Path,
    *,
    fps: float = 10.0,
    speedup: float = 20.0,
    scale: int | None = None,
    max_frames: int = 3000,
) -> RenderStats:
    """Render ``recording`` (an ``.mcap`` file, or a folder holding one) as a video.

    ``out`` ending in ``.gif``: an animated GIF (looping); ``.mp4``: H.264 through the
    ffmpeg of ``imageio-ffmpeg`` (``pip install 'rgx[video]'``). ``speedup``: simulated
    seconds per second of video; ``scale``: pixels per map cell (default: the longer side
    about :data:`TARGET_SIDE_PX`). At most ``max_frames`` frames: a longer run is shown
    faster. The video is written next to ``out`` and moved there when complete.

    ValueError for a bad argument, :class:`rgx.recording.reader.RecordingError` (a
    ValueError) for an unusable recording (corrupt, empty, no ``/map``), FileNotFoundError
    for a missing one, RuntimeError if ffmpeg is missing or fails.
    """
    started = time.perf_counter()
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"cannot write {out}: the video must end in .gif or .mp4")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, not {fps}")
    if not (math.isfinite(speedup) and speedup > 0):
        raise ValueError(f"speedup must be a positive number, not {speedup}")
    if scale is not None and scale < 1:
        raise ValueError(f"scale must be at least 1 pixel per cell, not {scale}")
    if max_frames < 1:
        raise ValueError(f"max_frames must be at least 1, not {max_frames}")
    ffmpeg = ffmpeg_exe() if suffix == ".mp4" else None
    reader = RecordingReader(find_recording(Path(recording)))
    if TOPIC_MAP not in reader.topics:
        have = ", ".join(sorted(set(reader.topics))) or "none"
        raise RecordingError(
            f"recording {reader.path} has no {TOPIC_MAP} channel (channels: {have})"
        )
    frames = _Frames(reader, fps=fps, speedup=speedup, scale=scale, max_frames=max_frames)
    with atomic_file(out, suffix=".partial") as tmp:
        _write(frames, tmp, fps, ffmpeg)
    return RenderStats(
        frames=frames.count,
        width=frames.out_size[0],
        height=frames.out_size[1],
        sim_span_s=frames.span_s,
        seconds=time.perf_counter() - started,
        path=out,
    )


# -- grids ------------------------------------------------------------------------------------


def _yaw(q: Any) -> float:
    """Yaw of a quaternion message (an all-zero one counts as no rotation)."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@dataclass(frozen=True)
class _Geometry:
    """Where a grid lies: its shape, cell size and pose (origin and yaw) in the world."""

    rows: int
    cols: int
    res_x: float
    res_y: float
    x: float
    y: float
    yaw: float

    def same(self, other: _Geometry) -> bool:
        return (
            (self.rows, self.cols) == (other.rows, other.cols)
            and math.isclose(self.res_x, other.res_x)
            and math.isclose(self.res_y, other.res_y)
            and abs(self.x - other.x) < 1e-6
            and abs(self.y - other.y) < 1e-6
            and abs(self.yaw - other.yaw) < 1e-6
        )

    def cells(self, xy: F64) -> F64:
        """World points (n, 2) to continuous (column, row) cell coordinates."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = xy[:, 0] - self.x
        dy = xy[:, 1] - self.y
        return np.stack(((c * dx + s * dy) / self.res_x, (-s * dx + c * dy) / self.res_y), 1)


def _grid(msg: RecordedMessage, path: Path) -> tuple[_Geometry, dict[str, U8]]:
    """A foxglove.Grid message: its geometry and its uint8 fields by name, (rows, cols)."""
    g = msg.message
    cols, stride, row_stride = int(g.column_count), int(g.cell_stride), int(g.row_stride)
    data = bytes(g.data)
    where = f"recording {path}: a {msg.topic} grid"
    if cols <= 0 or stride <= 0 or row_stride < cols * stride or not data:
        raise RecordingError(f"{where} has a bad layout ({cols} columns, {len(data)} bytes)")
    rows = len(data) // row_stride
    if rows == 0:
        raise RecordingError(f"{where} holds less than one row")
    packed = np.frombuffer(data, np.uint8, rows * row_stride).reshape(rows, row_stride)
    cells = packed[:, : cols * stride].reshape(rows, cols, stride)
    fields = {f.name: cells[:, :, int(f.offset)] for f in g.fields if 0 <= int(f.offset) < stride}
    p = g.pose
    geom = _Geometry(
        rows,
        cols,
        float(g.cell_size.x) or 1.0,
        float(g.cell_size.y) or float(g.cell_size.x) or 1.0,
        float(p.position.x),
        float(p.position.y),
        _yaw(p.orientation),
    )
    return geom, fields


def _place(values: U8, geom: _Geometry, canvas: _Geometry, fill: Sequence[int]) -> U8 | None:
    """``values`` (rows, cols, k) of a grid with ``geom``, on the canvas grid: moved by
    whole cells, cropped and padded with ``fill``; None if the grids do not line up (other
    cell size or rotation)."""
    if geom.same(canvas):
        return values
    if not (
        math.isclose(geom.res_x, canvas.res_x, rel_tol=1e-6)
        and math.isclose(geom.res_y, canvas.res_y, rel_tol=1e-6)
        and abs(geom.yaw - canvas.yaw) < 1e-6
    ):
        return None
    col0, row0 = canvas.cells(np.array([[geom.x, geom.y]]))[0]
    dc, dr = round(col0), round(row0)
    out = np.empty((canvas.rows, canvas.cols, values.shape[2]), np.uint8)
    out[...] = np.asarray(fill, np.uint8)
    r0, r1 = max(0, dr), min(canvas.rows, dr + geom.rows)
    c0, c1 = max(0, dc), min(canvas.cols, dc + geom.cols)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = values[r0 - dr : r1 - dr, c0 - dc : c1 - dc]
    return out


# -- drawing ----------------------------------------------------------------------------------


def _blend(base: npt.ArrayLike, rgb: npt.ArrayLike, alpha: npt.ArrayLike) -> U8:
    """``rgb`` over ``base`` with opacity ``alpha`` (0 to 255), in integers."""
    a = np.asarray(alpha, np.uint16)
    b = np.asarray(base, np.uint16)
    c = np.asarray(rgb, np.uint16)
    out: U8 = ((b * (255 - a) + c * a + 127) // 255).astype(np.uint8)
    return out


def _blend_rgb(base: Sequence[int], rgb: Sequence[int], alpha: int) -> Rgb:
    r, g, b = (int(v) for v in _blend(base, rgb, alpha))
    return (r, g, b)


def _shade(rgb: Sequence[int], f: float) -> Rgb:
    return (round(rgb[0] * f), round(rgb[1] * f), round(rgb[2] * f))


_STATE_RGB: Final = np.array([UNKNOWN_RGB, FREE_RGB, OCCUPIED_RGB], np.uint8)


"""A map tile's colour per cell state (:func:`rgx.recording.channels.cell_states`)."""


_MAP_LUT: Final = np.zeros((256, 3), np.uint8)
"""Occupancy (int8 read as uint8) to colour, for a map without colour fields."""
_MAP_LUT[:] = UNKNOWN_RGB
_MAP_LUT[0:51] = FREE_RGB
_MAP_LUT[51:101] = OCCUPIED_RGB


@dataclass
class _Robot:
    name: str
    rgb: Rgb
    xy: list[tuple[float, float]] = field(default_factory=list)
    yaw: float = 0.0
    drawn: int = 0
    """Points of :attr:`xy` already in the trail layer."""
    guide: F64 | None = None


class _Scene:
    """The state of the recording at the current time, and its picture."""

    def __init__(self, reader: RecordingReader, scale: int | None, dt_s: float) -> None:
        self.reader = reader
        self.scale_arg = scale
        self.decimals = 0 if dt_s >= 1.0 else 1 if dt_s >= 0.1 else 2
        self.robots = {r: _Robot(r, robot_colour(r, reader.robots)) for r in reader.robots}
        self.map_msg: RecordedMessage | None = None
        self.regions_msg: RecordedMessage | None = None
        self.tiles: dict[str, list[Any]] = {TOPIC_MAP_TILES: [], TOPIC_REGION_TILES: []}
        """Tile entities since the last picture (the map and regions between keyframes)."""
        self.dirty = False
        self.stats: dict[str, Any] = {}
        self.canvas: _Geometry | None = None
        self.scale = 1
        self.map_rgb: U8 | None = None
        self.walls: npt.NDArray[np.bool_] | None = None
        self.regions: U8 | None = None  # (rows, cols, 5): r, g, b, alpha, label
        self.region_alpha: npt.NDArray[np.uint16] | None = None  # (rows, cols, 1), capped
        self.region_rim: npt.NDArray[np.bool_] | None = None
        self.base: U8 | None = None  # the map with its regions, in pixels
        self.trail: Image.Image | None = None  # "L": robot index + 1 along its trajectory
        self.trail_lut = np.zeros((256, 3), np.uint8)
        self._warned: set[str] = set()
        self.corner = 0
        """Where the caption is (top left, top right, bottom left, bottom right)."""

    # -- state --------------------------------------------------------------------------------
    def take(self, msg: RecordedMessage) -> None:
        topic = msg.topic
        if topic == TOPIC_MAP:
            self.map_msg = msg
            self.tiles[TOPIC_MAP_TILES].clear()  # the keyframe holds them
            self.dirty = True
        elif topic == TOPIC_REGIONS:
            self.regions_msg = msg
            self.tiles[TOPIC_REGION_TILES].clear()
            self.dirty = True
        elif topic in self.tiles:
            update = msg.message
            if any(int(d.type) == _DELETE_ALL for d in update.deletions):
                self.tiles[topic].clear()
            self.tiles[topic].extend(update.entities)
            self.dirty = True
        elif topic == TOPIC_STATS:
            try:
                stats = msg.message
            except RecordingError:
                self._warn("stats", f"{self.reader.path}: a {TOPIC_STATS} message is not JSON")
                return
            if isinstance(stats, dict):
                self.stats = stats
        elif topic == TOPIC_SUBTASKS:
            self._subtasks(msg.message)
        elif (robot := self.robots.get(topic_robot(topic, pose_topic) or "")) is not None:
            p = msg.message.pose
            robot.xy.append((float(p.position.x), float(p.position.y)))
            robot.yaw = _yaw(p.orientation)

    def _subtasks(self, update: Any) -> None:
        for d in update.deletions:
            if int(d.type) == _DELETE_ALL:
                for robot in self.robots.values():
                    robot.guide = None
            elif str(d.id).startswith(_SUBTASK_ID):
                gone = self.robots.get(str(d.id)[len(_SUBTASK_ID) :])
                if gone is not None:
                    gone.guide = None
        for entity in update.entities:
            if not str(entity.id).startswith(_SUBTASK_ID):
                continue
            owner = self.robots.get(str(entity.id)[len(_SUBTASK_ID) :])
            if owner is None:
                continue
            owner.guide = None
            for line in entity.lines:
                if int(line.type) == _LINE_STRIP and len(line.points) >= 2:
                    owner.guide = np.array([(p.x, p.y) for p in line.points], np.float64)

    def _warn(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning("%s", text)

    # -- picture ------------------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        assert self.canvas is not None
        return self.canvas.cols * self.scale, self.canvas.rows * self.scale

    def _update_base(self) -> None:
        if self.map_msg is not None:
            geom, fields = _grid(self.map_msg, self.reader.path)
            self.map_msg = None
            if self.canvas is None:
                self.canvas = geom
                side = max(geom.rows, geom.cols)
                self.scale = self.scale_arg or max(1, round(TARGET_SIDE_PX / side))
            self._set_map(geom, fields)
        if self.regions_msg is not None:
            geom, fields = _grid(self.regions_msg, self.reader.path)
            self.regions_msg = None
            self._set_regions(geom, fields)
        self._paste_tiles()
        if self.map_rgb is None:
            return
        cells = self.map_rgb
        if self.regions is not None and self.region_alpha is not None:
            reg = self.regions[..., :3]
            a = self.region_alpha
            if self.walls is not None:
                a = np.where(self.walls[..., None], np.uint16(0), a)
            cells = _blend(cells, reg, a)
            if self.region_rim is not None:
                rim = self.region_rim & (a[..., 0] > 0)
                cells = np.where(rim[..., None], _blend(cells, reg, RIM_ALPHA), cells)
        px = np.ascontiguousarray(cells[::-1])
        if self.scale > 1:
            px = px.repeat(self.scale, axis=0).repeat(self.scale, axis=1)
        self.base = px

    def _set_map(self, geom: _Geometry, fields: dict[str, U8]) -> None:
        assert self.canvas is not None
        if all(k in fields for k in ("red", "green", "blue")):
            rgb = np.stack((fields["red"], fields["green"], fields["blue"]), axis=-1)
        elif "occupancy" in fields:
            rgb = _MAP_LUT[fields["occupancy"]]
        else:
            raise RecordingError(
                f"recording {self.reader.path}: its {TOPIC_MAP} grid has neither colour "
                f"(red, green, blue) nor occupancy fields"
            )
        occ = fields.get("occupancy")
        values = rgb if occ is None else np.concatenate((rgb, occ[..., None]), axis=-1)
        placed = _place(values, geom, self.canvas, (*UNKNOWN_RGB, 255))
        if placed is None:
            self._warn("map", f"{self.reader.path}: skipped a {TOPIC_MAP} of another geometry")
            return
        self.map_rgb = np.ascontiguousarray(placed[..., :3])
        self.walls = None if occ is None else placed[..., 3].view(np.int8) > 50

    def _paste_tiles(self) -> None:
        """Draw the tiles that came since the last picture over the map and the regions."""
        canvas = self.canvas
        if canvas is None or canvas.res_x != canvas.res_y:
            return
        origin = (canvas.x, canvas.y, canvas.yaw)
        for topic, prefix in (
            (TOPIC_MAP_TILES, MAP_TILE_PREFIX),
            (TOPIC_REGION_TILES, REGION_TILE_PREFIX),
        ):
            entities, self.tiles[topic] = self.tiles[topic], []
            if topic == TOPIC_MAP_TILES and self.map_rgb is None:
                continue
            values = None
            for entity in entities:
                if not str(entity.id).startswith(prefix):
                    continue
                tile = tile_from_entity(entity, canvas.res_x)
                if tile is None or abs(tile.yaw - canvas.yaw) > 1e-6:
                    self._warn(topic, f"{self.reader.path}: skipped a {topic} tile it cannot place")
                    continue
                if values is None:
                    values = np.full((canvas.rows, canvas.cols), -2, np.int16)
                tile.paste(values, tile.first_cell(origin, canvas.res_x), fill=0)
            if values is None:
                continue
            if topic == TOPIC_MAP_TILES:
                assert self.map_rgb is not None
                new = values >= 0
                states = np.clip(values, 0, 2)
                self.map_rgb[new] = _STATE_RGB[states[new]]
                walls = self.walls if self.walls is not None else np.zeros(values.shape, bool)
                walls[new] = states[new] == 2
                self.walls = walls
            else:
                regions = self.regions
                if regions is None:
                    regions = np.zeros((canvas.rows, canvas.cols, 5), np.uint8)
                new = values >= 0
                label = np.clip(values, 0, 255).astype(np.uint8)
                regions[new] = region_table(self.reader.robots)[label[new]]
                self._set_region_cells(regions)

    def _set_regions(self, geom: _Geometry, fields: dict[str, U8]) -> None:
        if self.canvas is None or not all(k in fields for k in ("red", "green", "blue")):
            return
        alpha = fields.get("alpha", np.full((geom.rows, geom.cols), 110, np.uint8))
        label = fields.get("robot", (alpha > 0).astype(np.uint8))
        values = np.stack((fields["red"], fields["green"], fields["blue"], alpha, label), -1)
        placed = _place(values, geom, self.canvas, (0, 0, 0, 0, 0))
        if placed is None:
            self._warn("regions", f"{self.reader.path}: skipped {TOPIC_REGIONS} of another grid")
            return
        self._set_region_cells(np.array(placed))

    def _set_region_cells(self, placed: U8) -> None:
        """The regions (rows, cols, 5: red, green, blue, alpha, label) on the canvas."""
        self.regions = placed
        capped = np.minimum(placed[..., 3:4], REGION_ALPHA_MAX).astype(np.uint16)
        self.region_alpha = capped
        # The rim: region cells next to a cell of another region or of none.
        lab = placed[..., 4]
        rim = np.zeros(lab.shape, bool)
        rows, cols = lab[1:, :] != lab[:-1, :], lab[:, 1:] != lab[:, :-1]
        rim[1:, :] |= rows
        rim[:-1, :] |= rows
        rim[:, 1:] |= cols
        rim[:, :-1] |= cols
        self.region_rim = rim & (capped[..., 0] > 0)

    def _px(self, xy: F64) -> F64:
        """World points (n, 2) to picture pixels (north up; pixel centres on integers)."""
        assert self.canvas is not None
        cr = self.canvas.cells(xy)
        out = np.empty_like(cr)
        out[:, 0] = cr[:, 0] * self.scale - 0.5
        out[:, 1] = (self.canvas.rows - cr[:, 1]) * self.scale - 0.5
        return out

    def frame(self, t_ns: int) -> Image.Image | None:
        """The picture at ``t_ns`` (None before the first map)."""
        if self.dirty:
            self.dirty = False
            self._update_base()
        if self.base is None:
            return None
        w, h = self.size
        side = max(w, h)
        line_w = 2 if side < 900 else 3
        if self.trail is None:
            self.trail = Image.new("L", (w, h), 0)
            for i, robot in enumerate(self.robots.values()):
                self.trail_lut[i + 1] = robot.rgb
        trail_draw = ImageDraw.Draw(self.trail)
        for i, robot in enumerate(self.robots.values()):
            start = max(0, robot.drawn - 1)
            if len(robot.xy) - start >= 2:
                pts = self._px(np.asarray(robot.xy[start:], np.float64))
                trail_draw.line(
                    [(float(a), float(b)) for a, b in pts], fill=i + 1, width=line_w, joint="curve"
                )
            robot.drawn = len(robot.xy)
        frame = self.base.copy()
        trail = np.asarray(self.trail)
        on = trail > 0
        frame[on] = self.trail_lut[trail[on]]
        img = Image.fromarray(frame, mode="RGB")
        draw = ImageDraw.Draw(img)
        radius = max(5.0, side / 75.0)
        label_font = _font(max(10, round(side / 50)))
        for robot in self.robots.values():
            if robot.guide is not None:
                self._dots(draw, self._px(robot.guide), robot.rgb, spacing=max(5.0, side / 100))
        at = {
            r.name: self._px(np.asarray(r.xy[-1:], np.float64))[0]
            for r in self.robots.values()
            if r.xy
        }
        self._caption(img, draw, t_ns, side, [(float(x), float(y)) for x, y in at.values()])
        # The robots last: on top of everything, the caption included.
        for robot in self.robots.values():
            if robot.name not in at:
                continue
            (x, y) = at[robot.name]
            draw.ellipse(
                [x - radius, y - radius, x + radius, y + radius],
                fill=robot.rgb,
                outline=OUTLINE_RGB,
                width=2,
            )
            # Heading: the yaw in the picture (rows grow downwards, the grid may be turned).
            assert self.canvas is not None
            a = robot.yaw - self.canvas.yaw
            hx, hy = x + 0.9 * radius * math.cos(a), y - 0.9 * radius * math.sin(a)
            draw.line([(x, y), (hx, hy)], fill=(255, 255, 255), width=2)
            # Its name above right of it, or above left near the picture's right edge.
            right = x + radius + 2 + draw.textlength(robot.name, font=label_font) < w
            draw.text(
                (x + radius + 2 if right else x - radius - 2, max(y - radius - 1, 12.0)),
                robot.name,
                fill=robot.rgb,
                font=label_font,
                anchor="lb" if right else "rb",
                stroke_width=2,
                stroke_fill=(255, 255, 255),
            )
        return img

    @staticmethod
    def _dots(draw: ImageDraw.ImageDraw, pts: F64, rgb: Rgb, spacing: float) -> None:
        """A dotted line along ``pts`` (pixels): dots ``spacing`` pixels apart."""
        seg = np.hypot(*np.diff(pts, axis=0).T)
        s = np.concatenate(([0.0], np.cumsum(seg)))
        if s[-1] <= 0:
            return
        at = np.arange(0.0, s[-1], spacing)
        xs, ys = np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])
        r = 1.5 if spacing < 8 else 2.0
        for x, y in zip(xs.tolist(), ys.tolist(), strict=True):
            draw.ellipse([x - r, y - r, x + r, y + r], fill=rgb)

    def _caption(
        self,
        img: Image.Image,
        draw: ImageDraw.ImageDraw,
        t_ns: int,
        side: int,
        robots_px: Sequence[tuple[float, float]],
    ) -> None:
        """Time, explored share and the robots' names in their colours, in a white box in a
        corner: the top left one, or another one while a robot is under it."""
        size = max(11, min(24, round(side / 38)))
        font = _font(size)
        text = f"t = {t_ns / 1e9:.{self.decimals}f} s"
        share = self.stats.get("explored_share")
        known = self.stats.get("known_m2")
        if isinstance(share, int | float):
            text += f"  explored {100.0 * share:.1f}%"
        elif isinstance(known, int | float):
            text += f"  known {known:.0f} m2"  # the default font has no ²
        pad, gap, margin = 5, round(size * 0.7), 6
        _, top, tw, bottom = draw.textbbox((0, 0), text, font=font)
        widths = [draw.textlength(r, font=font) for r in self.robots]
        bw = min(round(pad + tw + sum(gap + w for w in widths) + pad), img.width - 2 * margin)
        bh = round(pad + (bottom - top) + pad)
        corners = [
            (margin, margin),
            (img.width - margin - bw, margin),
            (margin, img.height - margin - bh),
            (img.width - margin - bw, img.height - margin - bh),
        ]
        clear = 2.0 * max(5.0, side / 75.0)

        def free(corner: int) -> bool:
            x0, y0 = corners[corner]
            return not any(
                x0 - clear <= x <= x0 + bw + clear and y0 - clear <= y <= y0 + bh + clear
                for x, y in robots_px
            )

        if not free(self.corner):
            self.corner = next((c for c in range(4) if free(c)), self.corner)
        x0, y0 = corners[self.corner]
        box = (x0, y0, x0 + bw, y0 + bh)
        veil = Image.new("L", (bw, bh), CAPTION_VEIL)
        img.paste((255, 255, 255), box, mask=veil)
        draw.rectangle(box, outline=CAPTION_RIM_RGB, width=1)
        x: float = x0 + pad
        y: float = y0 + pad - top
        draw.text((x, y), text, fill=(0, 0, 0), font=font)
        x += tw
        for robot, w in zip(self.robots.values(), widths, strict=True):
            x += gap
            draw.text((x, y), robot.name, fill=_shade(robot.rgb, 0.85), font=font)
            x += w


class _Frames:
    """The video's frames, drawn while reading the recording (an iterator of pictures);
    :attr:`count` and :attr:`out_size` once it is exhausted."""

    def __init__(
        self,
        reader: RecordingReader,
        *,
        fps: float,
        speedup: float,
        scale: int | None,
        max_frames: int,
    ) -> None:
        self.reader = reader
        self.dt_ns = max(1, round(speedup / fps * 1e9))
        self.max_frames = max_frames
        self.scene = _Scene(reader, scale, self.dt_ns / 1e9)
        self.count = 0
        self.out_size = (0, 0)
        self.span_s = 0.0

    def schedule(self, first_ns: int) -> list[int]:
        """Frame times: every ``dt`` from ``first_ns``, the last one at the recording's end."""
        end = max(first_ns, self.reader.end_ns)
        span = end - first_ns
        self.span_s = span / 1e9
        dt = self.dt_ns
        if span == 0 or self.max_frames == 1:
            return [end]
        n = -(-span // dt) + 1
        if n > self.max_frames:
            dt = -(-span // (self.max_frames - 1))
            n = -(-span // dt) + 1
        return [first_ns + k * dt for k in range(n - 1)] + [end]

    def __iter__(self) -> Iterator[Image.Image]:
        times: list[int] | None = None
        i = 0
        shown = [
            TOPIC_MAP,
            TOPIC_REGIONS,
            TOPIC_MAP_TILES,
            TOPIC_REGION_TILES,
            TOPIC_STATS,
            TOPIC_SUBTASKS,
        ]
        for msg in self.reader.messages(shown + [pose_topic(r) for r in self.reader.robots]):
            t = msg.log_time_ns
            if times is not None:
                while i < len(times) and times[i] < t:
                    yield self._frame(times[i])
                    i += 1
            self.scene.take(msg)
            if times is None and msg.topic == TOPIC_MAP:
                times = self.schedule(t)
        if times is None:
            raise RecordingError(f"recording {self.reader.path} has no {TOPIC_MAP} message")
        while i < len(times):
            yield self._frame(times[i])
            i += 1

    def _frame(self, t_ns: int) -> Image.Image:
        img = self.scene.frame(t_ns)
        assert img is not None, "a frame comes after the first map"
        self.count += 1
        self.out_size = img.size
        return img


# -- writing ----------------------------------------------------------------------------------


def _gif_palette() -> U8:
    """A fixed palette (256, 3): the map's, the robots' and the tints' exact colours, a
    grey ramp (text) and a colour cube for everything else."""
    white = (255, 255, 255)
    colours: list[Rgb] = [FREE_RGB, OCCUPIED_RGB, UNKNOWN_RGB, OUTLINE_RGB, CAPTION_RIM_RGB]
    colours += [(0, 0, 0), white]
    for base in (FREE_RGB, OCCUPIED_RGB, UNKNOWN_RGB):
        colours.append(_blend_rgb(base, white, CAPTION_VEIL))
    for rgb in ROBOT_RGB:
        colours += [rgb, _shade(rgb, 0.85)]
        for base in (FREE_RGB, UNKNOWN_RGB):
            tinted = _blend_rgb(base, rgb, REGION_ALPHA_MAX)
            colours += [tinted, _blend_rgb(tinted, rgb, RIM_ALPHA)]
            colours.append(_blend_rgb(tinted, white, CAPTION_VEIL))
        colours += [_blend_rgb(white, rgb, a) for a in (80, 160)]
    colours += [(v, v, v) for v in range(0, 256, 17)]
    levels = (0, 64, 128, 192, 255)
    colours += [(r, g, b) for r in levels for g in levels for b in levels]
    unique = list(dict.fromkeys(colours))[:256]
    out = np.zeros((256, 3), np.uint8)
    out[: len(unique)] = unique
    return out


def _write(frames: _Frames, path: Path, fps: float, ffmpeg: str | None) -> None:
    """The frames as a GIF (``ffmpeg`` None) or an MP4 at ``path``."""
    if ffmpeg is None:
        write_gif(frames, path, fps, _gif_palette())
    else:
        frames.out_size = write_mp4(frames, path, fps, ffmpeg)

"""Pictures of maps and plans (numpy colour lookup + Pillow; no matplotlib).

The image is north up: grid row 0 (lowest y) is the bottom row of the picture.
"""

from __future__ import annotations

import colorsys
import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
from PIL import Image, ImageDraw, ImageFont

from rgx.algo.grid import BoolArray, FloatArray, OccupancyGrid
from rgx.algo.planner import Plan
from rgx.fileio import atomic_write

FREE_RGB = (250, 250, 250)
OCCUPIED_RGB = (25, 25, 25)
UNKNOWN_RGB = (150, 150, 150)
FRONTIER_RGB = (230, 80, 0)
RRG_RGB = (165, 195, 235)
ROBOT_RGB = (
    (214, 39, 40),
    (31, 119, 180),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (23, 190, 207),
    (227, 119, 194),
    (140, 86, 75),
)


def distinct_colours(n: int, seed: int = 7) -> npt.NDArray[np.uint8]:
    """``n`` well separated colours (golden-ratio hues, alternating lightness)."""
    out = np.zeros((max(n, 0), 3), dtype=np.uint8)
    h = (seed * 0.1) % 1.0
    for i in range(n):
        h = (h + 0.618033988749895) % 1.0
        light = 0.55 if i % 2 == 0 else 0.7
        r, g, b = colorsys.hls_to_rgb(h, light, 0.75)
        out[i] = (round(r * 255), round(g * 255), round(b * 255))
    return out


def map_image(grid: OccupancyGrid, scale: int = 2) -> Image.Image:
    """The grid as an RGB picture, ``scale`` pixels per cell."""
    rgb = np.empty((*grid.shape, 3), dtype=np.uint8)
    rgb[grid.free] = FREE_RGB
    rgb[grid.occupied] = OCCUPIED_RGB
    rgb[grid.unknown] = UNKNOWN_RGB
    return _to_image(rgb, scale)


def _to_image(rgb: npt.NDArray[np.uint8], scale: int) -> Image.Image:
    flipped = np.ascontiguousarray(rgb[::-1])
    if scale > 1:
        flipped = flipped.repeat(scale, axis=0).repeat(scale, axis=1)
    return Image.fromarray(flipped, mode="RGB")


class _Canvas:
    """World metres to picture pixels."""

    def __init__(self, grid: OccupancyGrid, scale: int) -> None:
        self.grid = grid
        self.scale = scale

    def px(self, xy: FloatArray) -> list[tuple[float, float]]:
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        g = self.grid
        # Cell coordinates (continuous) then flip rows.
        dx = pts[:, 0] - g.origin[0]
        dy = pts[:, 1] - g.origin[1]
        c, s = np.cos(g.origin[2]), np.sin(g.origin[2])
        col = (c * dx + s * dy) / g.resolution
        row = (-s * dx + c * dy) / g.resolution
        x = col * self.scale
        y = (g.shape[0] - row) * self.scale
        return [(float(a), float(b)) for a, b in zip(x, y, strict=True)]


def render_plan(
    grid: OccupancyGrid,
    plan: Plan,
    *,
    scale: int = 2,
    robot_names: Sequence[str] | None = None,
    title: str | None = None,
    show_rrg: bool = True,
) -> Image.Image:
    """Draw a plan: map, regions in distinct colours, frontiers, RRG, viewpoints, robots,
    guide paths and each robot's visiting order (numbers at the viewpoints)."""
    rgb = np.empty((*grid.shape, 3), dtype=np.uint8)
    rgb[grid.free] = FREE_RGB
    rgb[grid.occupied] = OCCUPIED_RGB
    rgb[grid.unknown] = UNKNOWN_RGB
    n_labels = len(plan.viewpoints.viewpoints)
    colours = distinct_colours(n_labels)
    if n_labels:
        lab = plan.labels
        m = lab >= 0
        tint = colours[lab[m]].astype(np.float64)
        rgb[m] = (0.35 * rgb[m] + 0.65 * tint).astype(np.uint8)
        # Region borders in a darker shade, so neighbouring regions stay apart.
        border = np.zeros(grid.shape, dtype=bool)
        border[1:, :] |= (lab[1:, :] != lab[:-1, :]) & (lab[1:, :] >= 0) & (lab[:-1, :] >= 0)
        border[:, 1:] |= (lab[:, 1:] != lab[:, :-1]) & (lab[:, 1:] >= 0) & (lab[:, :-1] >= 0)
        rgb[border] = (rgb[border] * 0.55).astype(np.uint8)
    for f in plan.frontiers:
        rgb[f.cells[:, 0], f.cells[:, 1]] = FRONTIER_RGB
    img = _to_image(rgb, scale)
    draw = ImageDraw.Draw(img)
    cv = _Canvas(grid, scale)
    if show_rrg and plan.rrg.n_edges:
        a = cv.px(plan.rrg.nodes[plan.rrg.edges[:, 0]])
        b = cv.px(plan.rrg.nodes[plan.rrg.edges[:, 1]])
        for p, q in zip(a, b, strict=True):
            draw.line([p, q], fill=RRG_RGB, width=1)
    font = _font(max(10, 6 * scale))
    small = _font(max(9, 5 * scale))
    vp_r = 2.5 * scale
    for i, vp in enumerate(plan.viewpoints.viewpoints):
        (x, y) = cv.px(vp.xy)[0]
        draw.ellipse(
            [x - vp_r, y - vp_r, x + vp_r, y + vp_r], fill=tuple(colours[i]), outline=(0, 0, 0)
        )
    names = (
        list(robot_names)
        if robot_names is not None
        else [f"r{i + 1}" for i in range(plan.robots_xy.shape[0])]
    )
    for asg in plan.assignments:
        colour = ROBOT_RGB[asg.robot % len(ROBOT_RGB)]
        if asg.guide_path_xy.shape[0] >= 2:
            draw.line(cv.px(asg.guide_path_xy), fill=colour, width=max(3, 2 * scale), joint="curve")
        seq_xy = [plan.graph.regions[r].viewpoint_xy for r in asg.regions]
        if len(seq_xy) >= 2:
            draw.line(cv.px(np.stack(seq_xy)), fill=colour, width=1)
        for order, xy in enumerate(seq_xy, start=1):
            (x, y) = cv.px(xy)[0]
            draw.text(
                (x + vp_r + 1, y - vp_r - 1), str(order), fill=colour, font=small, anchor="lb"
            )
    robot_r = 5 * scale
    for i, xy in enumerate(plan.robots_xy):
        colour = ROBOT_RGB[i % len(ROBOT_RGB)]
        (x, y) = cv.px(xy)[0]
        draw.ellipse(
            [x - robot_r, y - robot_r, x + robot_r, y + robot_r],
            fill=colour,
            outline=(0, 0, 0),
            width=2,
        )
        draw.text((x, y), names[i], fill=(255, 255, 255), font=small, anchor="mm")
    caption = title or (
        f"{len(plan.frontiers)} frontiers, {plan.graph.size} regions, "
        f"{plan.robots_xy.shape[0]} robots, makespan {plan.routes.makespan_m:.0f} m, "
        f"plan {plan.total_time_s * 1000:.0f} ms"
    )
    _caption(draw, caption, font)
    return img


OVERLAP_RGB = (230, 0, 0)
"""Cells known by two or more robots in :func:`overlap_image`."""
OVERLAP_ROBOT_RGB = (*ROBOT_RGB[1:], (188, 189, 34))
"""Robot colours for :func:`overlap_image`: :data:`ROBOT_RGB` without its red, so that red
only ever means overlap there."""


def overlap_image(
    truth: OccupancyGrid,
    known_by_robot: Sequence[BoolArray],
    scale: int = 2,
    *,
    title: str | None = None,
) -> Image.Image:
    """Who explored what (like the paper's Fig. 10), with a legend strip below the map.

    ``known_by_robot[i]`` is True where robot ``i`` has observed the cell. A free cell known
    by exactly one robot gets that robot's colour (:data:`OVERLAP_ROBOT_RGB`), one known by
    two or more robots :data:`OVERLAP_RGB`; known walls get a dark shade of the same colour.
    Cells no robot knows are grey with the true map showing through faintly. The map part
    has the geometry of :func:`map_image` (the strip is added at the bottom); the caption
    (``title``, or the known and overlapping shares) is drawn at the top left.
    """
    masks = [np.asarray(k, dtype=bool) for k in known_by_robot]
    for i, m in enumerate(masks):
        if m.shape != truth.shape:
            raise ValueError(
                f"known_by_robot[{i}] has shape {m.shape}, the map has shape {truth.shape}"
            )
    count = np.zeros(truth.shape, dtype=np.intp)
    owner = np.full(truth.shape, -1, dtype=np.intp)
    for i, m in enumerate(masks):
        count += m
        owner[m] = i
    # Faint truth under grey where nobody looked.
    faint = np.empty((*truth.shape, 3), dtype=np.float64)
    faint[...] = FREE_RGB
    faint[truth.occupied] = OCCUPIED_RGB
    faint[truth.unknown] = UNKNOWN_RGB
    rgb = 0.3 * faint + 0.7 * np.asarray(UNKNOWN_RGB, dtype=np.float64)
    palette = np.asarray(OVERLAP_ROBOT_RGB, dtype=np.float64)
    single = count == 1
    rgb[single] = palette[owner[single] % len(palette)]
    rgb[count >= 2] = OVERLAP_RGB
    walls = (count >= 1) & truth.occupied
    rgb[walls] *= 0.45
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    img = _to_image(out, scale)
    font = _font(max(10, 6 * scale))
    known_any = count >= 1
    n_known = int(known_any.sum())
    caption = title or (
        f"{len(masks)} robots: {n_known} cells known, "
        f"{100.0 * int((count >= 2).sum()) / max(n_known, 1):.0f}% of them by 2+ robots"
    )
    _caption(ImageDraw.Draw(img), caption, font)
    items = [
        (f"r{i + 1}", OVERLAP_ROBOT_RGB[i % len(OVERLAP_ROBOT_RGB)]) for i in range(len(masks))
    ]
    nobody = tuple(round(0.3 * f + 0.7 * u) for f, u in zip(FREE_RGB, UNKNOWN_RGB, strict=True))
    items += [("known by 2+", OVERLAP_RGB), ("known by none", (nobody[0], nobody[1], nobody[2]))]
    return _with_legend(img, items, font)


def _with_legend(
    img: Image.Image,
    items: Sequence[tuple[str, tuple[int, int, int]]],
    font: ImageFont.ImageFont | ImageFont.FreeTypeFont,
) -> Image.Image:
    """``img`` with a white strip below it: a colour swatch and a label per item, wrapped."""
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    _, top, _, bottom = measure.textbbox((0, 0), "Hg", font=font)
    line_h = int(bottom - top) + 8
    sw = line_h - 8
    pad = 6
    placed: list[tuple[int, int, str, tuple[int, int, int]]] = []
    x, line = pad, 0
    for label, colour in items:
        w = sw + 4 + round(measure.textlength(label, font=font)) + 12
        if x > pad and x + w > img.width:
            x, line = pad, line + 1
        placed.append((x, line, label, colour))
        x += w
    strip_h = (line + 1) * line_h + 4
    out = Image.new("RGB", (img.width, img.height + strip_h), (255, 255, 255))
    out.paste(img, (0, 0))
    draw = ImageDraw.Draw(out)
    for x, line, label, colour in placed:
        y = img.height + 4 + line * line_h
        draw.rectangle([x, y, x + sw, y + sw], fill=colour, outline=(0, 0, 0))
        draw.text((x + sw + 4, y + sw / 2), label, fill=(0, 0, 0), font=font, anchor="lm")
    return out


def _caption(
    draw: ImageDraw.ImageDraw, text: str, font: ImageFont.ImageFont | ImageFont.FreeTypeFont
) -> None:
    x0, y0, x1, y1 = draw.textbbox((6, 6), text, font=font)
    draw.rectangle([x0 - 3, y0 - 3, x1 + 3, y1 + 3], fill=(255, 255, 255))
    draw.text((6, 6), text, fill=(0, 0, 0), font=font)


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def save_png(img: Image.Image, path: str | os.PathLike[str]) -> Path:
    """Write ``img`` to ``path`` as PNG, atomically."""
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return atomic_write(path, buf.getvalue())

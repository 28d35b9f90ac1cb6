"""Read and write ROS ``map_server`` maps (a YAML description plus a PGM/PNG image).

The YAML keys follow the ROS map_server specification:

``image``
    Image file, relative to the YAML file's folder or absolute.
``resolution``
    Metres per cell (> 0).
``origin``
    ``[x, y, yaw]``: world pose (metres, metres, radians) of the lower-left corner of the
    lower-left pixel.
``occupied_thresh``, ``free_thresh``
    Occupancy probability thresholds in [0, 1], ``free_thresh < occupied_thresh``.
``negate``
    0 or 1: whether white means occupied instead of free.
``mode`` (optional)
    ``trinary`` (default), ``scale`` or ``raw``.

Pixel interpretation follows ROS 1 ``map_server`` (``image_loader.cpp``):

* A pixel's *shade* is the mean of its R, G and B channels (not its luminance). In
  ``trinary`` mode an alpha channel (opacity) is averaged in as a fourth channel, as
  map_server does for backward compatibility: an opaque black pixel of an RGBA or grey+alpha
  image has shade 63.75. In ``scale`` and ``raw`` modes alpha is left out. Grey images count
  as R = G = B, palette images are expanded to RGB(A) first and 16-bit images are scaled to
  0..255.
* ``trinary``: ``p = (255 - shade) / 255`` (``p = shade / 255`` when ``negate`` is 1);
  ``p > occupied_thresh`` is occupied, ``p < free_thresh`` is free, anything else unknown.
* ``scale``: as ``trinary``, except that the alpha channel is not averaged in. map_server
  would give in-between values a graded occupancy (1..99); :class:`OccupancyGrid` is trinary,
  so in-between values load as **unknown** (and so do fully transparent in-between pixels).
* ``raw``: the shade *is* the cell value (after ``255 - shade`` when ``negate`` is 1, as
  map_server does): 0 is free, 100 occupied, 255 (-1 as int8) unknown. Any other value
  cannot be stored in a trinary grid and raises :class:`MapFormatError`.

Image row 0 is the *top* of the map (largest y), grid row 0 the bottom: rows are flipped on
load and on save.

Start poses are read from YAML comment lines of the form written by
:func:`start_pose_comment`::

    # start pose (x, y, yaw) in map frame: [11.45, 11.45, 0.0]
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import yaml
from PIL import Image

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from rgx.fileio import atomic_write

__all__ = [
    "FREE_PIXEL",
    "MODES",
    "OCCUPIED_PIXEL",
    "UNKNOWN_PIXEL",
    "MapFile",
    "MapFormatError",
    "Pose",
    "load_map",
    "save_map",
    "start_pose_comment",
]

Pose = tuple[float, float, float]
"""A planar pose (x [m], y [m], yaw [rad]) in the map frame."""

MODES: Final = ("trinary", "scale", "raw")
"""The ``mode`` values map_server accepts."""

FREE_PIXEL: Final = 254
"""Grey value written for free cells."""
OCCUPIED_PIXEL: Final = 0
"""Grey value written for occupied cells."""
UNKNOWN_PIXEL: Final = 205
"""Grey value written for unknown cells (p = 50/255 = 0.196078... > free_thresh 0.196)."""

SAVE_OCCUPIED_THRESH: Final = 0.65
SAVE_FREE_THRESH: Final = 0.196

_REQUIRED_KEYS: Final = (
    "image",
    "resolution",
    "origin",
    "negate",
    "occupied_thresh",
    "free_thresh",
)
_KNOWN_KEYS: Final = frozenset((*_REQUIRED_KEYS, "mode"))

_START_POSE_RE: Final = re.compile(
    r"^\s*#\s*start pose \(x, y, yaw\) in map frame:\s*\[(?P<values>[^\]]*)\]",
    re.IGNORECASE,
)

_FloatArray = npt.NDArray[np.float64]


class MapFormatError(ValueError):
    """A map file is missing, unreadable or inconsistent.

    Attributes:
        path: the offending file (the YAML file, or the image it names).
        problem: what is wrong, without the file name.
    """

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self) -> tuple[type[MapFormatError], tuple[Path, str]]:
        return (type(self), (self.path, self.problem))


@dataclass(frozen=True, eq=False)
class MapFile:
    """A map loaded from a map_server YAML file.

    Attributes:
        grid: the occupancy grid (row 0 = lowest y; resolution in m/cell; origin in m, m, rad).
        yaml_path: the YAML file it was read from.
        image_path: the image file the YAML names, resolved against the YAML's folder.
        metadata: YAML keys other than the map_server ones (image, resolution, origin,
            negate, occupied_thresh, free_thresh, mode).
        start_poses: poses (x [m], y [m], yaw [rad]) from ``# start pose ...`` comment lines,
            in file order; empty when the file has none.
    """

    grid: OccupancyGrid
    yaml_path: Path
    image_path: Path
    metadata: dict[str, Any] = field(default_factory=dict)
    start_poses: tuple[Pose, ...] = ()


# -- loading ---------------------------------------------------------------------------


def load_map(yaml_path: str | os.PathLike[str]) -> MapFile:
    """Load a map_server map (YAML + image).

    Args:
        yaml_path: path of the YAML file.

    Returns:
        The map, its files, extra YAML keys and any start poses from comment lines.

    Raises:
        MapFormatError: the YAML or image file is missing, unreadable or inconsistent.
    """
    path = Path(yaml_path)
    text = _read_text(path)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise MapFormatError(path, f"YAML syntax error: {_one_line(str(exc))}") from None
    if not isinstance(doc, Mapping):
        kind = "empty" if doc is None else f"a {type(doc).__name__}"
        raise MapFormatError(path, f"YAML document must be a mapping of keys, got {kind}")

    missing = [key for key in _REQUIRED_KEYS if key not in doc]
    if missing:
        raise MapFormatError(path, f"missing required key(s): {', '.join(missing)}")

    image = doc["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapFormatError(path, f"'image' must be a non-empty file name, got {image!r}")
    resolution = _number(path, doc, "resolution")
    if not (math.isfinite(resolution) and resolution > 0):
        raise MapFormatError(path, f"'resolution' must be a finite number > 0, got {resolution}")
    origin = _origin(path, doc["origin"])
    occupied_thresh = _threshold(path, doc, "occupied_thresh")
    free_thresh = _threshold(path, doc, "free_thresh")
    if not free_thresh < occupied_thresh:
        raise MapFormatError(
            path,
            f"'free_thresh' ({free_thresh}) must be less than 'occupied_thresh' "
            f"({occupied_thresh})",
        )
    negate = doc["negate"]
    if not isinstance(negate, int) or isinstance(negate, bool) or negate not in (0, 1):
        raise MapFormatError(path, f"'negate' must be 0 or 1, got {negate!r}")
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise MapFormatError(path, f"'mode' must be one of {', '.join(MODES)}, got {mode!r}")

    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    data = _load_image(
        image_path,
        path,
        mode=mode,
        negate=bool(negate),
        occupied_thresh=occupied_thresh,
        free_thresh=free_thresh,
    )
    grid = OccupancyGrid(data, resolution, origin)
    metadata = {str(k): v for k, v in doc.items() if k not in _KNOWN_KEYS}
    return MapFile(grid, path, image_path, metadata, _start_poses(path, text))


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapFormatError(path, "YAML file not found") from None
    except IsADirectoryError:
        raise MapFormatError(path, "is a directory, not a YAML file") from None
    except UnicodeDecodeError:
        raise MapFormatError(path, "YAML file is not UTF-8 text") from None
    except (OSError, ValueError) as exc:  # ValueError: e.g. a NUL byte in the path
        raise MapFormatError(path, f"cannot read YAML file: {exc}") from None


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _number(path: Path, doc: Mapping[Any, Any], key: str) -> float:
    value = doc[key]
    if not _is_number(value):
        raise MapFormatError(path, f"'{key}' must be a number, got {value!r}")
    return float(value)


def _threshold(path: Path, doc: Mapping[Any, Any], key: str) -> float:
    value = _number(path, doc, key)
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise MapFormatError(path, f"'{key}' must lie in [0, 1], got {value}")
    return value


def _origin(path: Path, value: object) -> Pose:
    if (
        not isinstance(value, list | tuple)
        or len(value) != 3
        or not all(_is_number(v) and math.isfinite(v) for v in value)
    ):
        raise MapFormatError(
            path, f"'origin' must be a list of three finite numbers [x, y, yaw], got {value!r}"
        )
    return (float(value[0]), float(value[1]), float(value[2]))


def _start_poses(path: Path, text: str) -> tuple[Pose, ...]:
    poses: list[Pose] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        match = _START_POSE_RE.match(line)
        if match is None:
            continue
        parts = [p.strip() for p in match["values"].split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            raise MapFormatError(
                path, f"line {lineno}: start pose must be three finite numbers [x, y, yaw]"
            )
        poses.append((values[0], values[1], values[2]))
    return tuple(poses)


def _load_image(
    image_path: Path,
    yaml_path: Path,
    *,
    mode: str,
    negate: bool,
    occupied_thresh: float,
    free_thresh: float,
) -> npt.NDArray[np.int8]:
    where = f"(named by {yaml_path.name})"
    try:
        size = image_path.stat().st_size
    except FileNotFoundError:
        raise MapFormatError(image_path, f"image file not found {where}") from None
    except (OSError, ValueError) as exc:
        raise MapFormatError(image_path, f"cannot read image {where}: {exc}") from None
    if not image_path.is_file():
        raise MapFormatError(image_path, f"image is not a regular file {where}")
    if size == 0:
        raise MapFormatError(image_path, f"image file is empty {where}")
    try:
        with Image.open(image_path) as im:
            im.load()
            if im.width == 0 or im.height == 0:
                raise MapFormatError(image_path, f"image has no pixels {where}")
            shade = _shade(im, include_alpha=(mode == "trinary"))
    except MapFormatError:
        raise
    except (OSError, ValueError, SyntaxError, EOFError, Image.DecompressionBombError) as exc:
        raise MapFormatError(
            image_path, f"cannot decode image (corrupt, truncated or unsupported) {where}: {exc}"
        ) from None

    shade = shade[::-1]  # image row 0 is the top of the map
    if mode == "raw":
        value = 255.0 - shade if negate else shade
        data = np.full(value.shape, UNKNOWN, dtype=np.int8)
        data[value == 0.0] = FREE
        data[value == 100.0] = OCCUPIED
        bad = (value != 0.0) & (value != 100.0) & (value != 255.0)
        if bad.any():
            examples = ", ".join(f"{v:g}" for v in np.unique(value[bad])[:5])
            raise MapFormatError(
                image_path,
                f"raw mode allows only the values 0 (free), 100 (occupied) and 255 (unknown); "
                f"found {examples} {where}",
            )
        return data

    p = shade / 255.0 if negate else (255.0 - shade) / 255.0
    data = np.full(p.shape, UNKNOWN, dtype=np.int8)
    data[p > occupied_thresh] = OCCUPIED
    data[p < free_thresh] = FREE
    return data


def _shade(im: Image.Image, *, include_alpha: bool) -> _FloatArray:
    """Mean channel value (0..255) per pixel, as map_server computes it."""
    if im.mode in ("I", "I;16", "I;16B", "I;16L", "I;16N"):  # 16-bit grey
        return np.asarray(im, dtype=np.float64) / 257.0
    if im.mode == "P":
        im = im.convert("RGBA" if "transparency" in im.info else "RGB")
    elif im.mode == "PA":
        im = im.convert("RGBA")
    elif im.mode == "1":
        im = im.convert("L")
    elif im.mode not in ("L", "LA", "RGB", "RGBA"):
        im = im.convert("RGB")
    arr = np.asarray(im, dtype=np.float64)
    if arr.ndim == 2:
        return arr
    if im.mode not in ("LA", "RGBA"):
        return np.asarray(arr.mean(axis=-1), dtype=np.float64)
    colour, alpha = arr[..., :-1], arr[..., -1]
    if not include_alpha:
        return np.asarray(colour.mean(axis=-1), dtype=np.float64)
    # map_server sees grey + alpha as RGBA (L, L, L, A): the mean is (3 L + A) / 4
    total = colour.sum(axis=-1) * (3 / colour.shape[-1]) + alpha
    return np.asarray(total / 4.0, dtype=np.float64)


# -- saving ----------------------------------------------------------------------------


def start_pose_comment(pose: Iterable[float]) -> str:
    """The comment text (without ``#``) that :func:`load_map` reads back as a start pose.

    Args:
        pose: (x [m], y [m], yaw [rad]).
    """
    values = [float(v) for v in pose]
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"a start pose is three finite numbers (x, y, yaw), got {values}")
    return f"start pose (x, y, yaw) in map frame: [{', '.join(repr(v) for v in values)}]"


def save_map(
    grid: OccupancyGrid,
    yaml_path: str | os.PathLike[str],
    *,
    image_name: str | None = None,
    comments: Iterable[str] = (),
) -> Path:
    """Write ``grid`` as a map_server map: a binary PGM (P5) and a YAML file.

    Free cells are written as 254, occupied as 0 and unknown as 205, with
    ``negate: 0``, ``occupied_thresh: 0.65``, ``free_thresh: 0.196`` and ``mode: trinary``,
    so :func:`load_map` (and map_server) read back the same grid. Both files are written to a
    temporary file in the target folder and moved into place with :func:`os.replace`; the
    image is written first, so the YAML never names a missing image.

    Args:
        grid: the grid to save (resolution in m/cell, origin in m, m, rad).
        yaml_path: where to write the YAML file; missing folders are created.
        image_name: file name of the image, in the YAML's folder; defaults to the YAML's
            stem plus ``.pgm``.
        comments: lines written as ``# <line>`` at the top of the YAML, e.g.
            :func:`start_pose_comment` lines.

    Returns:
        The path of the YAML file.
    """
    if not isinstance(grid, OccupancyGrid):
        raise TypeError(f"grid must be an OccupancyGrid, got {type(grid).__name__}")
    path = Path(yaml_path)
    name = f"{path.stem}.pgm" if image_name is None else image_name
    if not name or Path(name).name != name or name in (".", ".."):
        raise ValueError(f"image_name must be a plain file name, got {image_name!r}")
    lines = [str(c) for c in comments]
    for line in lines:
        if "\n" in line or "\r" in line:
            raise ValueError(f"a comment must be a single line, got {line!r}")

    rows, cols = grid.shape
    pixels = np.full(grid.data.shape, UNKNOWN_PIXEL, dtype=np.uint8)
    pixels[grid.data == FREE] = FREE_PIXEL
    pixels[grid.data == OCCUPIED] = OCCUPIED_PIXEL
    pgm = f"P5\n{cols} {rows}\n255\n".encode("ascii") + np.ascontiguousarray(pixels[::-1]).tobytes()

    doc = {
        "image": name,
        "resolution": float(grid.resolution),
        "origin": [float(v) for v in grid.origin],
        "negate": 0,
        "occupied_thresh": SAVE_OCCUPIED_THRESH,
        "free_thresh": SAVE_FREE_THRESH,
        "mode": "trinary",
    }
    header = "".join(f"# {line}\n" if line else "#\n" for line in lines)
    text = header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)

    atomic_write(path.parent / name, pgm)
    atomic_write(path, text.encode("utf-8"))
    return path

"""The maps rgx writes (:func:`rgx.maps.save_map`, e.g. every run's ``map.yaml``) load in
Nav2's map_server unchanged.

:func:`nav2_load_map_yaml` and :func:`nav2_load_map_from_file` below re-implement
``nav2_map_server``'s ``loadMapYaml`` and ``loadMapFromFile`` independently of rgx's own
loader (the image is read with Pillow, the YAML scalars converted as yaml-cpp converts them).
What they rely on:

* ``nav2_map_server/src/map_io.cpp`` (ros-navigation/navigation2): ``loadMapYaml`` reads
  ``image`` as ``std::string`` (empty is an error; a name not starting with ``/`` is
  prefixed with ``dirname(yaml) + "/"``), ``resolution`` as ``double``, ``origin`` as
  ``std::vector<double>`` that must have 3 elements, ``free_thresh`` and
  ``occupied_thresh`` as ``double``, ``mode`` optional (``trinary`` when absent, else
  ``map_mode_from_string``: trinary, scale or raw), ``negate`` as ``int`` (a YAML bool is
  accepted only through a fallback). ``loadMapFromFile`` averages the pixel's R, G and B
  quanta (plus ``MaxRGB - alphaQuantum``, i.e. the opacity, in trinary mode when the image
  has an alpha channel), ``shade = scaleQuantumToDouble(mean)``, ``occ = negate ? shade :
  1.0 - shade``; trinary: ``occupied_thresh < occ`` is 100, else ``occ < free_thresh`` is 0,
  else -1; scale: not opaque is -1, then the same thresholds, else ``rint((occ - free) /
  (occupied - free) * 100)``; raw: ``round(shade * 255)`` in [0, 100], else -1. Image row
  ``y`` goes to ``data[width * (height - y - 1) + x]`` (image top = largest y); the origin
  is ``(origin[0], origin[1], 0)`` with ``orientationAroundZAxis(origin[2])``.
* The map_server YAML format (docs.ros.org ``map_server`` API pages, ``image_loader.h``:
  modes TRINARY, SCALE, RAW; Nav2's ``LoadParameters``: ``std::vector<double> origin``,
  ``bool negate``).
* yaml-cpp ``node/convert.h``: a scalar converts to a number through a
  ``std::stringstream`` that must consume it entirely (``.inf`` / ``.nan`` spellings aside);
  ``as<std::string>`` takes any scalar.

GraphicsMagick as ROS packages it is Q16: an 8-bit value ``v`` is the quantum ``257 v``.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from rgx.maps import save_map, start_pose_comment

MAX_RGB = 65535  # GraphicsMagick Q16
OCC_GRID_OCCUPIED, OCC_GRID_FREE, OCC_GRID_UNKNOWN = 100, 0, -1


class YamlCppError(Exception):
    """What yaml-cpp (through nav2's ``yaml_get_value``) would throw."""


# -- yaml-cpp conversions ----------------------------------------------------------------

_DOUBLE_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\s*")
_INT_RE = re.compile(r"[+-]?[0-9]+\s*")


def _scalar(node: yaml.Node | None, key: str) -> str:
    if node is None:
        raise YamlCppError(f"'{key}': invalid node (key missing)")
    if not isinstance(node, yaml.ScalarNode):
        raise YamlCppError(f"'{key}': bad conversion (not a scalar)")
    return str(node.value)


def _as_double(node: yaml.Node | None, key: str) -> float:
    text = _scalar(node, key)
    if text in (".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF"):
        return math.inf
    if text in ("-.inf", "-.Inf", "-.INF"):
        return -math.inf
    if text in (".nan", ".NaN", ".NAN"):
        return math.nan
    if not _DOUBLE_RE.fullmatch(text):
        raise YamlCppError(f"'{key}': bad conversion of {text!r} to double")
    return float(text)


def _as_int(node: yaml.Node | None, key: str) -> int:
    text = _scalar(node, key)
    if not _INT_RE.fullmatch(text):
        raise YamlCppError(f"'{key}': bad conversion of {text!r} to int")
    digits = text.strip().lstrip("+-")
    # the stream's base is unset: a leading 0 means octal
    value = int(digits, 8) if len(digits) > 1 and digits[0] == "0" else int(digits)
    return -value if text.startswith("-") else value


def _as_double_vector(node: yaml.Node | None, key: str) -> list[float]:
    if node is None:
        raise YamlCppError(f"'{key}': invalid node (key missing)")
    if not isinstance(node, yaml.SequenceNode):
        raise YamlCppError(f"'{key}': bad conversion (not a sequence)")
    return [_as_double(item, key) for item in node.value]


# -- nav2_map_server ---------------------------------------------------------------------


@dataclass(frozen=True)
class LoadParameters:
    image_file_name: str
    resolution: float
    origin: list[float]
    free_thresh: float
    occupied_thresh: float
    mode: str
    negate: int


@dataclass(frozen=True)
class Nav2Map:
    """The fields of the nav_msgs/OccupancyGrid loadMapFromFile fills."""

    width: int
    height: int
    resolution: float
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    data: np.ndarray  # int8, row-major, row 0 = lowest y


def nav2_load_map_yaml(yaml_filename: str) -> LoadParameters:
    """``nav2_map_server::loadMapYaml``."""
    with open(yaml_filename, encoding="utf-8") as f:
        doc = yaml.compose(f)
    if not isinstance(doc, yaml.MappingNode):
        raise YamlCppError("the document is not a map")
    keys: dict[str, yaml.Node] = {}
    for k, v in doc.value:
        keys.setdefault(str(k.value), v)

    image_file_name = _scalar(keys.get("image"), "image")
    if not image_file_name:
        raise YamlCppError("The image tag was empty.")
    if not image_file_name.startswith("/"):
        folder = os.path.dirname(yaml_filename) or "."  # as C's dirname(3)
        image_file_name = folder + "/" + image_file_name
    resolution = _as_double(keys.get("resolution"), "resolution")
    origin = _as_double_vector(keys.get("origin"), "origin")
    if len(origin) != 3:
        raise YamlCppError(f"value of the 'origin' tag should have 3 elements, not {len(origin)}")
    free_thresh = _as_double(keys.get("free_thresh"), "free_thresh")
    occupied_thresh = _as_double(keys.get("occupied_thresh"), "occupied_thresh")
    mode_node = keys.get("mode")
    mode = "trinary" if mode_node is None else _scalar(mode_node, "mode")
    if mode not in ("trinary", "scale", "raw"):
        raise YamlCppError(f"Invalid mode string: {mode}")  # map_mode_from_string throws
    negate = _as_int(keys.get("negate"), "negate")
    return LoadParameters(
        image_file_name, resolution, origin, free_thresh, occupied_thresh, mode, negate
    )


def nav2_load_map_from_file(p: LoadParameters) -> Nav2Map:
    """``nav2_map_server::loadMapFromFile``, the image read with Pillow."""
    with Image.open(p.image_file_name) as im:
        im.load()
        if im.mode == "P":
            im = im.convert("RGBA" if "transparency" in im.info else "RGB")
        elif im.mode == "1":
            im = im.convert("L")
        assert im.mode in ("L", "LA", "RGB", "RGBA"), f"image mode {im.mode} not modelled"
        has_alpha = im.mode in ("LA", "RGBA")
        pixels = np.asarray(im, dtype=np.float64)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    colour = pixels[..., :-1] if has_alpha else pixels
    if colour.shape[-1] == 1:
        colour = np.repeat(colour, 3, axis=-1)  # grey: R = G = B
    quanta = colour * 257.0  # 8 bits to Q16
    opaque = np.ones(pixels.shape[:2], dtype=bool)
    if has_alpha:
        opacity = pixels[..., -1] * 257.0  # MaxRGB - alphaQuantum (GM's alpha is transparency)
        opaque = opacity == MAX_RGB
        if p.mode == "trinary":
            quanta = np.concatenate([quanta, opacity[..., None]], axis=-1)
    shade = (quanta.sum(axis=-1) / quanta.shape[-1]) / MAX_RGB
    occ = shade if p.negate else 1.0 - shade

    height, width = shade.shape
    cells = np.empty((height, width), dtype=np.int8)
    if p.mode == "trinary":
        cells[:] = OCC_GRID_UNKNOWN
        cells[occ < p.free_thresh] = OCC_GRID_FREE
        cells[p.occupied_thresh < occ] = OCC_GRID_OCCUPIED
    elif p.mode == "scale":
        scaled = np.rint((occ - p.free_thresh) / (p.occupied_thresh - p.free_thresh) * 100.0)
        cells[:] = scaled.astype(np.int8)
        cells[occ < p.free_thresh] = OCC_GRID_FREE
        cells[p.occupied_thresh < occ] = OCC_GRID_OCCUPIED
        cells[~opaque] = OCC_GRID_UNKNOWN
    else:  # raw
        percent = np.round(shade * 255)
        inside = (percent >= OCC_GRID_FREE) & (percent <= OCC_GRID_OCCUPIED)
        cells[:] = OCC_GRID_UNKNOWN
        cells[inside] = percent[inside].astype(np.int8)
    # data[width * (height - y - 1) + x] = cell(x, y): image row y becomes map row height-1-y
    data = cells[::-1].reshape(-1).copy()
    yaw = p.origin[2]
    return Nav2Map(
        width=width,
        height=height,
        resolution=p.resolution,
        position=(p.origin[0], p.origin[1], 0.0),
        orientation=(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)),
        data=data,
    )


def nav2_load(yaml_path: Path) -> Nav2Map:
    return nav2_load_map_from_file(nav2_load_map_yaml(str(yaml_path)))


def assert_loads_unchanged(grid: OccupancyGrid, yaml_path: Path) -> None:
    m = nav2_load(yaml_path)
    rows, cols = grid.shape
    assert (m.height, m.width) == (rows, cols)
    np.testing.assert_array_equal(m.data.reshape(rows, cols), grid.data)
    assert m.resolution == grid.resolution
    x, y, yaw = grid.origin
    assert m.position == (x, y, 0.0)
    assert m.orientation == (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def assert_nav2_types(yaml_path: Path) -> dict[str, Any]:
    """The keys have the types Nav2's reads expect, strictly (not just what yaml-cpp would
    coerce): negate the int 0 or 1 (not a bool), thresholds and resolution floats, origin
    a list of 3 floats, image a plain file name next to the YAML."""
    doc = yaml.safe_load(yaml_path.read_text(encoding="utf-8"))
    assert isinstance(doc, dict)
    required = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"}
    assert required <= doc.keys()
    assert type(doc["negate"]) is int and doc["negate"] in (0, 1)
    for key in ("resolution", "occupied_thresh", "free_thresh"):
        assert type(doc[key]) is float, key
    assert 0.0 <= doc["free_thresh"] < doc["occupied_thresh"] <= 1.0
    assert doc["resolution"] > 0
    origin = doc["origin"]
    assert type(origin) is list and len(origin) == 3
    assert all(type(v) is float and math.isfinite(v) for v in origin)
    image = doc["image"]
    assert type(image) is str and image and Path(image).name == image
    assert not image.startswith("/") and "\\" not in image
    assert (yaml_path.parent / image).is_file()
    assert doc.get("mode", "trinary") in ("trinary", "scale", "raw")
    assert type(doc.get("mode", "trinary")) is str
    return doc


# -- the re-implementation itself, on a map written by hand --------------------------------


def test_reference_model_on_a_hand_written_map(tmp_path: Path) -> None:
    # Top image row first: 0 (black) is occupied, 254 free, 205 unknown (occ 0.19608).
    pixels = bytes([0, 254, 205, 254, 254, 254, 254, 0, 205, 0, 254, 254])
    (tmp_path / "m.pgm").write_bytes(b"P5\n4 3\n255\n" + pixels)
    (tmp_path / "m.yaml").write_text(
        "image: m.pgm\nresolution: 0.5\norigin: [-1.0, 2.0, 1.5707963267948966]\n"
        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    m = nav2_load(tmp_path / "m.yaml")
    assert m.data.reshape(3, 4).tolist() == [  # row 0 = bottom image row
        [-1, 100, 0, 0],
        [0, 0, 0, 100],
        [100, 0, -1, 0],
    ]
    assert (m.width, m.height, m.resolution, m.position) == (4, 3, 0.5, (-1.0, 2.0, 0.0))
    assert m.orientation[2] == pytest.approx(math.sqrt(0.5))

    (tmp_path / "n.yaml").write_text(
        "image: m.pgm\nresolution: 0.5\norigin: [0, 0, 0]\nnegate: 1\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
    )
    negated = nav2_load(tmp_path / "n.yaml")
    assert negated.data.reshape(3, 4)[0].tolist() == [100, 0, 100, 100]  # 205/255 > 0.65


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        # map_io.cpp reads negate as an int; a bool only gets through its fallback, which
        # this model leaves out, so that an int is required
        ("negate: false", "negate"),
        ("negate: 0.0", "negate"),
        ("origin: [1.0, 2.0]", "3 elements"),
        ("origin: 1.0", "origin"),
        ("resolution: 0.1m", "resolution"),
        ("mode: ternary", "mode"),
        ("image: ''", "image tag was empty"),
    ],
)
def test_reference_model_rejects_malformed_yaml(tmp_path: Path, line: str, problem: str) -> None:
    base = {
        "image": "image: m.pgm",
        "resolution": "resolution: 0.1",
        "origin": "origin: [0.0, 0.0, 0.0]",
        "negate": "negate: 0",
        "occupied_thresh": "occupied_thresh: 0.65",
        "free_thresh": "free_thresh: 0.196",
    }
    base[line.split(":")[0]] = line
    (tmp_path / "m.yaml").write_text("\n".join(base.values()) + "\n")
    with pytest.raises(YamlCppError, match=problem):
        nav2_load_map_yaml(str(tmp_path / "m.yaml"))


# -- save_map's files ----------------------------------------------------------------------

_CELLS = np.array([FREE, OCCUPIED, UNKNOWN], dtype=np.int8)
_COORD = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False, allow_subnormal=False)


@settings(max_examples=60, deadline=None)
@given(
    data=hnp.arrays(
        np.int8,
        st.tuples(st.integers(1, 41), st.integers(1, 41)),
        elements=st.sampled_from(_CELLS.tolist()),
    ),
    resolution=st.sampled_from([0.05, 0.1, 0.025, 0.2, 1 / 3, 0.07, 1.0, 2.5]),
    x=_COORD,
    y=_COORD,
    yaw=st.floats(-math.pi, math.pi, allow_nan=False, allow_subnormal=False),
)
def test_random_grids_load_unchanged(
    data: np.ndarray, resolution: float, x: float, y: float, yaw: float
) -> None:
    grid = OccupancyGrid(data, resolution, (x, y, yaw))
    with tempfile.TemporaryDirectory() as folder:
        yaml_path = save_map(grid, Path(folder) / "map.yaml")  # as a run's results folder
        assert_nav2_types(yaml_path)
        assert_loads_unchanged(grid, yaml_path)


@pytest.mark.parametrize(("rows", "cols"), [(1, 1), (1, 7), (9, 1), (3, 5), (101, 57)])
def test_every_cell_state_at_odd_sizes(tmp_path: Path, rows: int, cols: int) -> None:
    rng = np.random.default_rng(rows * 1000 + cols)
    data = rng.choice(_CELLS, size=(rows, cols))
    data.flat[: min(3, data.size)] = _CELLS[: min(3, data.size)]
    grid = OccupancyGrid(data, 0.05, (-12.375, 7.125, -0.3))
    yaml_path = save_map(grid, tmp_path / "map.yaml")
    assert_loads_unchanged(grid, yaml_path)
    doc = assert_nav2_types(yaml_path)
    assert doc == {
        "image": "map.pgm",
        "resolution": 0.05,
        "origin": [-12.375, 7.125, -0.3],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    text = yaml_path.read_text()
    assert re.search(r"^negate: 0$", text, re.MULTILINE)  # an int scalar, not false/0.0
    with Image.open(tmp_path / "map.pgm") as im:
        assert (im.format, im.mode, im.size) == ("PPM", "L", (cols, rows))
    assert (tmp_path / "map.pgm").read_bytes().startswith(f"P5\n{cols} {rows}\n255\n".encode())


def test_with_start_pose_comments_and_other_image_names(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    grid = OccupancyGrid(rng.choice(_CELLS, size=(13, 21)), 0.1, (0.5, -0.25, 0.0))
    comments = [start_pose_comment((1.0, 2.0, 0.5)), start_pose_comment((-3.0, 4.5, -1.0))]
    for i, name in enumerate([None, "run 7.pgm", "yes", "123", "null.pgm", "#x.pgm"]):
        folder = tmp_path / str(i)
        yaml_path = save_map(grid, folder / "map.yaml", image_name=name, comments=comments)
        doc = assert_nav2_types(yaml_path)
        assert doc["image"] == (name or "map.pgm")
        assert nav2_load_map_yaml(str(yaml_path)).image_file_name == str(folder / doc["image"])
        assert_loads_unchanged(grid, yaml_path)


def test_yaml_named_relative_to_the_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``yaml_filename:=map.yaml`` given to map_server from the map's folder: the image is
    found through ``dirname("map.yaml")``, which is ``.``."""
    grid = OccupancyGrid(np.array([[FREE, OCCUPIED, UNKNOWN]], dtype=np.int8), 0.1)
    save_map(grid, tmp_path / "map.yaml")
    monkeypatch.chdir(tmp_path)
    params = nav2_load_map_yaml("map.yaml")
    assert params.image_file_name == "./map.pgm"
    m = nav2_load_map_from_file(params)
    np.testing.assert_array_equal(m.data.reshape(1, 3), grid.data)

"""map_server YAML + PGM reading and writing, on small maps written byte by byte."""

from __future__ import annotations

import math
import pickle
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from rgx.algo.grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid, grid_from_strings
from rgx.maps import MapFormatError, load_map, save_map, start_pose_comment

# A 4 x 3 image, top row first as stored in the file:
#   0   254 205 254      ->  # . ? .
#   254 254 254 0        ->  . . . #
#   205 0   254 254      ->  ? # . .
PIXELS_4X3 = bytes([0, 254, 205, 254, 254, 254, 254, 0, 205, 0, 254, 254])

YAML_TEMPLATE = """\
image: {image}
resolution: 0.5
origin: [-1.0, 2.0, 0.0]
negate: {negate}
occupied_thresh: {occ}
free_thresh: {free}
"""


def pgm(cols: int, rows: int, pixels: bytes) -> bytes:
    return f"P5\n{cols} {rows}\n255\n".encode() + pixels


def write_map(
    folder: Path,
    pixels: bytes = PIXELS_4X3,
    size: tuple[int, int] = (4, 3),
    *,
    negate: int = 0,
    occ: float = 0.65,
    free: float = 0.196,
    extra: str = "",
) -> Path:
    (folder / "m.pgm").write_bytes(pgm(*size, pixels))
    yaml_path = folder / "m.yaml"
    text = YAML_TEMPLATE.format(image="m.pgm", negate=negate, occ=occ, free=free)
    yaml_path.write_text(text + extra)
    return yaml_path


def assert_same_grid(a: OccupancyGrid, b: OccupancyGrid) -> None:
    assert a.data.dtype == b.data.dtype == np.int8
    np.testing.assert_array_equal(a.data, b.data)
    assert a.resolution == b.resolution
    assert a.origin == b.origin


# -- reading ---------------------------------------------------------------------------


def test_trinary_rows_are_flipped(tmp_path: Path) -> None:
    mf = load_map(write_map(tmp_path))
    expected = grid_from_strings(["#.?.", "...#", "?#.."])  # first string = top row
    np.testing.assert_array_equal(mf.grid.data, expected.data)
    # grid row 0 is the bottom image row: (205, 0, 254, 254)
    assert mf.grid.data[0].tolist() == [-1, 100, 0, 0]
    assert mf.grid.resolution == 0.5
    assert mf.grid.origin == (-1.0, 2.0, 0.0)
    assert mf.yaml_path == tmp_path / "m.yaml"
    assert mf.image_path == tmp_path / "m.pgm"
    assert mf.metadata == {}
    assert mf.start_poses == ()


def test_explicit_trinary_mode_is_the_default(tmp_path: Path) -> None:
    default = load_map(write_map(tmp_path)).grid
    explicit = load_map(write_map(tmp_path, extra="mode: trinary\n")).grid
    assert_same_grid(default, explicit)


def test_negate_swaps_black_and_white(tmp_path: Path) -> None:
    # p = shade / 255: 0 -> 0 (free), 254 -> 0.996 (occupied), 205 -> 0.804 (occupied)
    mf = load_map(write_map(tmp_path, negate=1))
    expected = grid_from_strings([".###", "###.", "#.##"])
    np.testing.assert_array_equal(mf.grid.data, expected.data)


def test_thresholds_are_strict(tmp_path: Path) -> None:
    # p = (255 - shade) / 255 for shades 102, 103, 204, 205:
    #     0.6 (= occupied_thresh: unknown), 0.596 (unknown), 0.2 (= free_thresh: unknown),
    #     0.196 (< 0.2: free); and 101 -> 0.604 (occupied), 206 -> 0.192 (free)
    pixels = bytes([102, 103, 204, 205, 101, 206])
    mf = load_map(write_map(tmp_path, pixels, (6, 1), occ=0.6, free=0.2))
    assert mf.grid.data[0].tolist() == [-1, -1, -1, 0, 100, 0]


def test_saved_unknown_value_205_stays_unknown_with_free_thresh_0196(tmp_path: Path) -> None:
    pixels = bytes([205, 254, 0])
    mf = load_map(write_map(tmp_path, pixels, (3, 1), free=0.196))
    assert mf.grid.data[0].tolist() == [-1, 0, 100]
    # the well-known pitfall: with free_thresh 0.25, 205 (p = 0.196) reads as free
    mf = load_map(write_map(tmp_path, pixels, (3, 1), free=0.25))
    assert mf.grid.data[0].tolist() == [0, 0, 100]


def test_raw_mode(tmp_path: Path) -> None:
    pixels = bytes([0, 100, 255, 0, 100, 100])  # top row, then bottom row
    mf = load_map(write_map(tmp_path, pixels, (3, 2), extra="mode: raw\n"))
    assert mf.grid.data.tolist() == [[0, 100, 100], [0, 100, -1]]


def test_raw_mode_with_negate_inverts_values_first(tmp_path: Path) -> None:
    pixels = bytes([255, 155, 0])  # 255 - x: 0 (free), 100 (occupied), 255 (unknown)
    mf = load_map(write_map(tmp_path, pixels, (3, 1), negate=1, extra="mode: raw\n"))
    assert mf.grid.data[0].tolist() == [0, 100, -1]


def test_scale_mode_loads_in_between_values_as_unknown(tmp_path: Path) -> None:
    pixels = bytes([0, 128, 254])  # p = 1.0, 0.498, 0.004
    mf = load_map(write_map(tmp_path, pixels, (3, 1), extra="mode: scale\n"))
    assert mf.grid.data[0].tolist() == [100, -1, 0]


def write_png(folder: Path, pixels: Sequence[tuple[int, ...]], mode: str, extra: str = "") -> Path:
    im = Image.new(mode, (len(pixels), 1))
    im.putdata(pixels)
    im.save(folder / "m.png")
    yaml_path = folder / "m.yaml"
    text = YAML_TEMPLATE.format(image="m.png", negate=0, occ=0.65, free=0.196)
    yaml_path.write_text(text + extra)
    return yaml_path


def test_rgb_uses_the_channel_mean_like_map_server(tmp_path: Path) -> None:
    # yellow (255, 255, 0): mean 170 -> p = 0.333 -> unknown (luminance 226 would be free)
    pixels = [(255, 255, 0), (254, 254, 254), (0, 0, 0), (255, 0, 0)]
    mf = load_map(write_png(tmp_path, pixels, "RGB"))
    assert mf.grid.data[0].tolist() == [-1, 0, 100, 100]


def test_alpha_is_averaged_in_trinary_mode_only(tmp_path: Path) -> None:
    # a transparent white pixel: mean of (254, 254, 254, 0) is 190.5 -> p = 0.25 -> unknown
    pixels = [(254, 254, 254, 0), (254, 254, 254, 255), (0, 0, 0, 255)]
    trinary = load_map(write_png(tmp_path, pixels, "RGBA"))
    assert trinary.grid.data[0].tolist() == [-1, 0, 100]
    scale = load_map(write_png(tmp_path, pixels, "RGBA", extra="mode: scale\n"))
    assert scale.grid.data[0].tolist() == [0, 0, 100]


def test_greyscale_with_alpha(tmp_path: Path) -> None:
    # read as RGBA (L, L, L, A); trinary mean (3 L + A) / 4: 254.25, 63.75, 217.5, 157.5
    pixels = [(254, 255), (0, 255), (205, 255), (210, 0)]
    trinary = load_map(write_png(tmp_path, pixels, "LA"))
    assert trinary.grid.data[0].tolist() == [0, 100, 0, -1]
    scale = load_map(write_png(tmp_path, pixels, "LA", extra="mode: scale\n"))
    assert scale.grid.data[0].tolist() == [0, 100, -1, 0]


def test_absolute_image_path_and_metadata(tmp_path: Path) -> None:
    sub = tmp_path / "img"
    sub.mkdir()
    (sub / "m.pgm").write_bytes(pgm(4, 3, PIXELS_4X3))
    yaml_path = tmp_path / "m.yaml"
    text = YAML_TEMPLATE.format(image=sub / "m.pgm", negate=0, occ=0.65, free=0.196)
    yaml_path.write_text(text + "name: lab\nfloor: 2\n")
    mf = load_map(str(yaml_path))
    assert mf.image_path == sub / "m.pgm"
    assert mf.metadata == {"name": "lab", "floor": 2}
    assert mf.grid.shape == (3, 4)


def test_start_pose_comments(tmp_path: Path) -> None:
    extra = (
        "# start pose (x, y, yaw) in map frame: [11.45, 11.45, 0.0]  (clearance 1.6 m)\n"
        "# Start pose (x, y, yaw) in map frame: [-1, 2.5e1, 1.5707963267948966]\n"
        "# a start pose elsewhere is not a start pose line\n"
    )
    mf = load_map(write_map(tmp_path, extra=extra))
    assert mf.start_poses == ((11.45, 11.45, 0.0), (-1.0, 25.0, math.pi / 2))


# -- errors ------------------------------------------------------------------------------

VALID = pgm(4, 3, PIXELS_4X3)
GOOD = YAML_TEMPLATE.format(image="m.pgm", negate=0, occ=0.65, free=0.196)


def yaml_without(key: str) -> str:
    return "".join(line + "\n" for line in GOOD.splitlines() if not line.startswith(key))


def yaml_with(key: str, value: str) -> str:
    return yaml_without(key) + f"{key}: {value}\n"


# (case id, YAML text or None for no file, image bytes or None for no file, the file named
#  in the error, part of the message)
ERROR_CASES = [
    ("missing yaml", None, VALID, "m.yaml", "not found"),
    ("yaml syntax", "image: [unclosed\nresolution: 0.1\n", VALID, "m.yaml", "syntax"),
    ("yaml list", "- image\n- resolution\n", VALID, "m.yaml", "mapping"),
    ("yaml empty", "", VALID, "m.yaml", "mapping"),
    ("yaml scalar", "just text\n", VALID, "m.yaml", "mapping"),
    ("missing image key", yaml_without("image"), VALID, "m.yaml", "image"),
    ("missing resolution", yaml_without("resolution"), VALID, "m.yaml", "resolution"),
    ("missing origin", yaml_without("origin"), VALID, "m.yaml", "origin"),
    ("missing negate", yaml_without("negate"), VALID, "m.yaml", "negate"),
    ("missing occ", yaml_without("occupied_thresh"), VALID, "m.yaml", "occupied_thresh"),
    ("missing free", yaml_without("free_thresh"), VALID, "m.yaml", "free_thresh"),
    ("image not text", yaml_with("image", "5"), VALID, "m.yaml", "image"),
    ("image empty", yaml_with("image", "''"), VALID, "m.yaml", "image"),
    ("resolution text", yaml_with("resolution", "fine"), VALID, "m.yaml", "resolution"),
    ("resolution bool", yaml_with("resolution", "true"), VALID, "m.yaml", "resolution"),
    ("resolution zero", yaml_with("resolution", "0"), VALID, "m.yaml", "resolution"),
    ("resolution < 0", yaml_with("resolution", "-0.1"), VALID, "m.yaml", "resolution"),
    ("resolution nan", yaml_with("resolution", ".nan"), VALID, "m.yaml", "resolution"),
    ("resolution inf", yaml_with("resolution", ".inf"), VALID, "m.yaml", "resolution"),
    ("origin 2 numbers", yaml_with("origin", "[0, 0]"), VALID, "m.yaml", "origin"),
    ("origin 4 numbers", yaml_with("origin", "[0, 0, 0, 0]"), VALID, "m.yaml", "origin"),
    ("origin text", yaml_with("origin", "'0 0 0'"), VALID, "m.yaml", "origin"),
    ("origin item text", yaml_with("origin", "[0, a, 0]"), VALID, "m.yaml", "origin"),
    ("origin nan", yaml_with("origin", "[0, .nan, 0]"), VALID, "m.yaml", "origin"),
    ("occ > 1", yaml_with("occupied_thresh", "1.5"), VALID, "m.yaml", "occupied_thresh"),
    ("free < 0", yaml_with("free_thresh", "-0.1"), VALID, "m.yaml", "free_thresh"),
    ("free nan", yaml_with("free_thresh", ".nan"), VALID, "m.yaml", "free_thresh"),
    ("thresh text", yaml_with("free_thresh", "low"), VALID, "m.yaml", "free_thresh"),
    ("free >= occ", yaml_with("free_thresh", "0.65"), VALID, "m.yaml", "less than"),
    ("negate 2", yaml_with("negate", "2"), VALID, "m.yaml", "negate"),
    ("negate bool", yaml_with("negate", "true"), VALID, "m.yaml", "negate"),
    ("negate float", yaml_with("negate", "0.5"), VALID, "m.yaml", "negate"),
    ("unknown mode", GOOD + "mode: ternary\n", VALID, "m.yaml", "mode"),
    ("mode not text", GOOD + "mode: [raw]\n", VALID, "m.yaml", "mode"),
    (
        "bad start pose",
        GOOD + "# start pose (x, y, yaw) in map frame: [1.0, 2.0]\n",
        VALID,
        "m.yaml",
        "start pose",
    ),
    ("missing image", GOOD, None, "m.pgm", "not found"),
    ("empty image", GOOD, b"", "m.pgm", "empty"),
    ("undecodable image", GOOD, b"this is not an image at all", "m.pgm", "decode"),
    ("truncated pgm", GOOD, pgm(4, 3, PIXELS_4X3[:7]), "m.pgm", "truncated"),
    ("pgm without pixels", GOOD, b"P5\n0 0\n255\n", "m.pgm", "decode"),
    ("raw value", GOOD + "mode: raw\n", VALID, "m.pgm", "raw mode"),
]


@pytest.mark.parametrize(
    ("yaml_text", "image", "bad_file", "message"),
    [pytest.param(*case[1:], id=case[0]) for case in ERROR_CASES],
)
def test_broken_files_raise_map_format_error(
    tmp_path: Path, yaml_text: str | None, image: bytes | None, bad_file: str, message: str
) -> None:
    if yaml_text is not None:
        (tmp_path / "m.yaml").write_text(yaml_text)
    if image is not None:
        (tmp_path / "m.pgm").write_bytes(image)
    with pytest.raises(MapFormatError) as info:
        load_map(tmp_path / "m.yaml")
    assert isinstance(info.value, ValueError)
    assert info.value.path == tmp_path / bad_file
    assert bad_file in str(info.value)
    assert message in str(info.value)


def test_image_that_is_a_directory(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_text(GOOD)
    (tmp_path / "m.pgm").mkdir()
    with pytest.raises(MapFormatError, match=r"m\.pgm"):
        load_map(tmp_path / "m.yaml")


def test_yaml_that_is_not_text(tmp_path: Path) -> None:
    (tmp_path / "m.yaml").write_bytes(b"\xff\xfe\x00\x81binary")
    with pytest.raises(MapFormatError, match=r"m\.yaml"):
        load_map(tmp_path / "m.yaml")


def test_map_format_error_pickles() -> None:
    err = MapFormatError("/maps/m.yaml", "YAML file not found")
    copy = pickle.loads(pickle.dumps(err))
    assert isinstance(copy, MapFormatError)
    assert (copy.path, copy.problem, str(copy)) == (err.path, err.problem, str(err))


# -- writing -----------------------------------------------------------------------------


def test_save_writes_map_server_files(tmp_path: Path) -> None:
    grid = grid_from_strings(["#.?.", "...#", "?#.."], resolution=0.05)
    path = save_map(grid, tmp_path / "lab.yaml")
    assert path == tmp_path / "lab.yaml"
    assert (tmp_path / "lab.pgm").read_bytes() == pgm(4, 3, PIXELS_4X3)
    doc = yaml.safe_load(path.read_text())
    assert doc == {
        "image": "lab.pgm",
        "resolution": 0.05,
        "origin": [0.0, 0.0, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
        "mode": "trinary",
    }
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lab.pgm", "lab.yaml"]  # no temp files


def test_save_with_image_name_and_comments(tmp_path: Path) -> None:
    grid = grid_from_strings(["....", ".##.", "...."], resolution=0.1)
    pose = (0.35, 0.15, 0.25)
    comments = ["my map", "", start_pose_comment(pose)]
    save_map(grid, tmp_path / "a.yaml", image_name="b.pgm", comments=comments)
    lines = (tmp_path / "a.yaml").read_text().splitlines()
    assert lines[:3] == ["# my map", "#", f"# {start_pose_comment(pose)}"]
    mf = load_map(tmp_path / "a.yaml")
    assert mf.image_path == tmp_path / "b.pgm"
    assert mf.start_poses == (pose,)
    assert_same_grid(mf.grid, grid)


def test_save_overwrites_existing_files(tmp_path: Path) -> None:
    first = grid_from_strings(["..", ".."])
    second = grid_from_strings(["##", "#?"])
    save_map(first, tmp_path / "m.yaml")
    save_map(second, tmp_path / "m.yaml")
    assert_same_grid(load_map(tmp_path / "m.yaml").grid, second)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pgm", "m.yaml"]


@pytest.mark.parametrize("image_name", ["", "sub/m.pgm", "..", "/tmp/m.pgm"])
def test_save_rejects_image_paths(tmp_path: Path, image_name: str) -> None:
    with pytest.raises(ValueError, match="image_name"):
        save_map(grid_from_strings([".."]), tmp_path / "m.yaml", image_name=image_name)


def test_save_rejects_multiline_comments(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="single line"):
        save_map(grid_from_strings([".."]), tmp_path / "m.yaml", comments=["a\nb"])
    assert list(tmp_path.iterdir()) == []


def test_start_pose_comment_rejects_bad_poses() -> None:
    with pytest.raises(ValueError, match="three finite"):
        start_pose_comment((1.0, 2.0))
    with pytest.raises(ValueError, match="three finite"):
        start_pose_comment((1.0, math.inf, 0.0))


@settings(max_examples=60, deadline=None)
@given(
    data=hnp.arrays(
        np.int8,
        st.tuples(st.integers(1, 12), st.integers(1, 12)),
        elements=st.sampled_from([int(FREE), int(OCCUPIED), int(UNKNOWN)]),
    ),
    resolution=st.floats(1e-4, 1e3, allow_nan=False, allow_infinity=False),
    origin=st.tuples(
        st.floats(-1e6, 1e6, allow_nan=False),
        st.floats(-1e6, 1e6, allow_nan=False),
        st.floats(-math.pi, math.pi, allow_nan=False),
    ),
)
def test_round_trip_property(
    data: np.ndarray, resolution: float, origin: tuple[float, float, float]
) -> None:
    grid = OccupancyGrid(data, resolution, origin)
    with tempfile.TemporaryDirectory() as folder:
        mf = load_map(save_map(grid, Path(folder) / "map.yaml"))
    assert_same_grid(mf.grid, grid)

"""Exports read back: each format draws exactly the present dots, where SPEC section 1 puts them."""

import json
import xml.etree.ElementTree as ET

import gdstk
import numpy as np
import pytest
from PIL import Image

from phasepose import Target
from phasepose import exports as export_module
from phasepose.exports import dot_count, dot_image, export, layout_library, svg_text

SVG_NS = "{http://www.w3.org/2000/svg}"
READERS = {".gds": gdstk.read_gds, ".oas": gdstk.read_oas}


def expected_dots(target, r0, r1, c0, c1):
    """Present dots (r, c) of lines r0..r1, columns c0..c1, straight from the SPEC rule."""
    s = [int(v) for v in target.line_sequence]
    return {
        (r, c)
        for r in range(r0, r1 + 1)
        for c in range(c0, c1 + 1)
        if s[r] == 1 and s[c] == 1 and not (r % 3 == 0 and c % 3 == 0)
    }


def layout_dots(path, target):
    """Read a GDSII/OASIS file back and return its dots as {(r, c)}, checking their geometry."""
    lib = READERS[path.suffix](path)
    assert lib.unit == pytest.approx(1e-6)  # the tests use µm targets
    tol = lib.precision / lib.unit
    tops = lib.top_level()
    assert [cell.name for cell in tops] == [f"PHASEPOSE_{target.bits}BIT"]
    polygons = tops[0].get_polygons(layer=1, datatype=0)
    assert len(polygons) == len(tops[0].get_polygons())  # nothing on other layers
    p, d = target.period, target.dot_size
    dots = set()
    for poly in polygons:
        assert len(poly.points) == 4
        (xmin, ymin), (xmax, ymax) = poly.bounding_box()
        assert xmax - xmin == pytest.approx(d, abs=tol)
        assert ymax - ymin == pytest.approx(d, abs=tol)
        x, y = (xmin + xmax) / 2, (ymin + ymax) / 2
        c, r = round(x / p), round(-y / p)  # y up in the layout: row 0 at the top
        assert abs(x - c * p) <= tol and abs(-y - r * p) <= tol
        dots.add((r, c))
    assert len(dots) == len(polygons), "a dot is drawn twice"
    return dots, lib


# -- the whole target, small depths --------------------------------------------
@pytest.mark.parametrize("bits", [5, 6])
@pytest.mark.parametrize("ext", [".gds", ".oas"])
def test_layout_of_whole_target_flattens_to_every_dot(tmp_path, bits, ext):
    target = Target(bits=bits, period=9.0, unit="µm")
    path = tmp_path / f"t{ext}"
    export(target, path)
    dots, lib = layout_dots(path, target)
    L = target.n_lines
    assert dots == expected_dots(target, 0, L - 1, 0, L - 1)
    assert len(dots) == dot_count(target)
    assert lib.precision == pytest.approx(1e-9)
    names = {cell.name for cell in lib.cells}
    assert {"CELL_00", "CELL_01", "CELL_10", "CELL_11", "ROW_0", "ROW_1"} <= names


def test_layout_carries_the_descriptor(tmp_path):
    target = Target(bits=5, period=9.0, author="lab")
    path = tmp_path / "t.gds"
    export(target, path)
    (label,) = gdstk.read_gds(path).top_level()[0].labels
    assert json.loads(label.text) == target.to_descriptor()
    region = (90.0, 45.0, 100.0, 100.0)
    for ext in (".oas", ".png", ".svg"):
        export(target, tmp_path / f"r{ext}", region=region)
    (label,) = gdstk.read_oas(tmp_path / "r.oas").top_level()[0].labels
    assert label.origin == pytest.approx((90.0, -45.0))  # centre of the first dot
    with Image.open(tmp_path / "r.png") as im:
        text = im.text["phasepose"]
    desc = ET.parse(tmp_path / "r.svg").getroot().find(f"{SVG_NS}desc").text
    for found in (label.text, text, desc):
        assert Target.from_descriptor(json.loads(found)).region_of_interest == region


# -- regions ---------------------------------------------------------------------
def test_region_of_12_bit_target_cutting_coding_cells(tmp_path):
    target = Target(bits=12, period=9.0, unit="µm")
    region = (50100.0, 220.0, 300.0, 300.0)
    r0, r1, c0, c1 = target.region_lines(region)
    assert (r0 % 3, r1 % 3, c0 % 3) == (1, 1, 2)  # the region cuts coding cells
    expected = expected_dots(target, r0, r1, c0, c1)
    assert len(expected) == dot_count(target, region)
    for ext in (".gds", ".oas"):
        export(target, tmp_path / f"r{ext}", region=region)
        dots, _ = layout_dots(tmp_path / f"r{ext}", target)
        assert dots == expected


def test_region_of_interest_is_the_default_region(tmp_path):
    target = Target(bits=6, period=9.0, region_of_interest=(40.0, 13.0, 100.0, 61.0))
    r0, r1, c0, c1 = target.region_lines()
    assert (r0, r1, c0, c1) == (2, 8, 5, 15)
    export(target, tmp_path / "t.gds")
    dots, _ = layout_dots(tmp_path / "t.gds", target)
    assert dots == expected_dots(target, r0, r1, c0, c1)
    image = np.asarray(Image.open(_png(tmp_path, target)))
    assert image.shape == (2 * (r1 - r0) + 1, 2 * (c1 - c0) + 1)


@pytest.mark.parametrize("region", [(0.0, 0.0, 1.0, 1.0), (27.0, 27.0, 1.0, 1.0)])
def test_region_without_any_dot_gives_empty_pictures(tmp_path, region):
    target = Target(bits=5, period=9.0)  # dot (0, 0) and (3, 3) are coding-cell corners
    assert dot_count(target, region) == 0
    export(target, tmp_path / "t.gds", region=region)
    dots, _ = layout_dots(tmp_path / "t.gds", target)
    assert dots == set()
    assert np.count_nonzero(dot_image(target, region)) == 0


def test_whole_12_bit_hierarchy_is_small_and_holds_every_dot():
    target = Target(bits=12, period=9.0)
    library = layout_library(target)  # built in memory only: writing it is the benchmark's job
    assert sum(len(cell.references) for cell in library.cells) < 10_000

    memo = {}

    def dots_in(cell):
        if cell.name not in memo:
            memo[cell.name] = len(cell.polygons) + sum(
                max(1, ref.repetition.size) * dots_in(ref.cell) for ref in cell.references)
        return memo[cell.name]

    # Every line with s = 1 crosses every column with s = 1, except at the coding-cell
    # corners, whose lines (r % 3 == 0) always have s = 1.
    bits = target.code_bits
    cells, ones = bits.size, 2 * bits.size + int(bits.sum())
    (top,) = library.top_level()
    assert dots_in(top) == ones**2 - cells**2 == dot_count(target)


def test_dot_count_matches_counting():
    rng = np.random.default_rng(3)
    target = Target(bits=5, period=2.0)
    L = target.n_lines
    for _ in range(30):
        r0, c0 = rng.integers(0, L, 2)
        r1, c1 = r0 + rng.integers(0, L - r0), c0 + rng.integers(0, L - c0)
        region = (c0 * 2.0, r0 * 2.0, (c1 - c0) * 2.0 + 0.1, (r1 - r0) * 2.0 + 0.1)
        assert target.region_lines(region) == (r0, r1, c0, c1)
        assert dot_count(target, region) == len(expected_dots(target, r0, r1, c0, c1))


# -- PNG ---------------------------------------------------------------------------
def _png(tmp_path, target, region=None):
    path = tmp_path / "t.png"
    export(target, path, region=region)
    return path


@pytest.mark.parametrize("region", [None, (100.0, 40.0, 200.0, 150.0)])
def test_png_has_one_bright_pixel_per_dot(tmp_path, region):
    target = Target(bits=5, period=9.0)
    r0, r1, c0, c1 = target.region_lines(region)
    with Image.open(_png(tmp_path, target, region)) as im:
        assert im.mode == "L"
        assert "phasepose" in im.text
        image = np.asarray(im)
    expected = np.zeros((2 * (r1 - r0) + 1, 2 * (c1 - c0) + 1), dtype=np.uint8)
    for r in range(r0, r1 + 1):
        for c in range(c0, c1 + 1):
            if target.dot_present(r, c):
                expected[2 * (r - r0), 2 * (c - c0)] = 255
    np.testing.assert_array_equal(image, expected)
    np.testing.assert_array_equal(dot_image(target, region), expected)
    bright = {(r0 + v // 2, c0 + u // 2) for v, u in zip(*np.nonzero(image), strict=True)}
    assert bright == expected_dots(target, r0, r1, c0, c1)


# -- SVG ---------------------------------------------------------------------------
@pytest.mark.parametrize("region", [None, (100.0, 40.0, 200.0, 150.0)])
def test_svg_dots_sit_on_the_lattice(tmp_path, region):
    target = Target(bits=5, period=9.0, unit="µm")
    r0, r1, c0, c1 = target.region_lines(region)
    path = tmp_path / "t.svg"
    export(target, path, region=region)
    root = ET.parse(path).getroot()
    p, d = target.period, target.dot_size
    x0, y0, w, h = map(float, root.get("viewBox").split())
    assert (x0, y0) == pytest.approx((c0 * p - p / 4, r0 * p - p / 4))
    assert (w, h) == pytest.approx(((c1 - c0) * p + p / 2, (r1 - r0) * p + p / 2))
    assert root.get("width") == f"{w * 1e-3:.12g}mm"
    background = root.find(f"{SVG_NS}rect")
    assert background.get("id") == "background" and background.get("fill") == "black"
    group = root.find(f"{SVG_NS}g")
    assert group.get("id") == "dots" and group.get("fill") == "white"
    dots = set()
    for rect in group.iter(f"{SVG_NS}rect"):
        x, y = float(rect.get("x")), float(rect.get("y"))
        assert float(rect.get("width")) == float(rect.get("height")) == pytest.approx(d)
        cx, cy = x + d / 2, y + d / 2
        c, r = round(cx / p), round(cy / p)  # y down in SVG, as in the target frame
        assert (cx, cy) == pytest.approx((c * p, r * p), abs=1e-9)
        dots.add((r, c))
    assert dots == expected_dots(target, r0, r1, c0, c1)
    assert len(dots) == len(list(group))


def test_svg_size_is_in_millimetres():
    target = Target(bits=4, period=0.5, unit="mm")
    root = ET.fromstring(svg_text(target))
    side = (target.n_lines - 1) * 0.5 + 0.25
    assert root.get("width") == root.get("height") == f"{side:.12g}mm"


# -- JSON ---------------------------------------------------------------------------
def test_json_round_trip_records_the_region(tmp_path):
    target = Target(bits=7, period=9.0, description="test", extra={"foo": 1})
    export(target, tmp_path / "a.json")
    assert Target.load(tmp_path / "a.json") == target
    export(target, tmp_path / "b.json", region=(0, 0, 90, 45))
    back = Target.load(tmp_path / "b.json")
    assert back.region_of_interest == (0.0, 0.0, 90.0, 45.0)
    assert back.extra["foo"] == 1


# -- precision of the layouts ----------------------------------------------------------
@pytest.mark.parametrize(
    "unit, period, precision",
    [("µm", 9.0, 1e-9), ("µm", 10.0, 1e-8), ("mm", 1.0, 1e-6), ("mm", 0.009, 1e-9),
     ("nm", 500.0, 1e-10)],
)
def test_layout_precision_makes_dot_edges_exact(unit, period, precision):
    target = Target(bits=12, period=period, unit=unit)
    library = layout_library(target, region=(0, 0, period, period))
    assert library.precision == pytest.approx(precision)


def test_layout_too_large_for_32_bit_coordinates_is_refused(tmp_path):
    target = Target(bits=20, period=9.0)
    with pytest.raises(ValueError, match="32-bit"):
        export(target, tmp_path / "t.gds")
    assert list(tmp_path.iterdir()) == []
    # ...but a region near the origin is fine
    export(target, tmp_path / "t.gds", region=(0, 0, 100, 100))


# -- bad input: a ValueError and nothing left behind ------------------------------------
ALL_EXTS = [".json", ".png", ".svg", ".gds", ".oas"]


@pytest.mark.parametrize("name", ["t.txt", "t", "t.gds.bak", "t.PDF"])
def test_unknown_extension_is_refused(tmp_path, name):
    with pytest.raises(ValueError, match="unknown extension"):
        export(Target(bits=5, period=9.0), tmp_path / name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ext", ALL_EXTS)
def test_missing_folder_is_refused(tmp_path, ext):
    with pytest.raises(ValueError, match="cannot write"):
        export(Target(bits=5, period=9.0), tmp_path / "nowhere" / f"t{ext}")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ext", ALL_EXTS)
def test_destination_that_is_a_folder_is_refused(tmp_path, ext):
    (tmp_path / f"t{ext}").mkdir()
    with pytest.raises(ValueError, match="cannot write"):
        export(Target(bits=5, period=9.0), tmp_path / f"t{ext}")
    assert [p.name for p in tmp_path.iterdir()] == [f"t{ext}"]
    assert (tmp_path / f"t{ext}").is_dir()


@pytest.mark.parametrize("ext", ALL_EXTS)
@pytest.mark.parametrize(
    "region, message",
    [
        ((1e6, 0.0, 10.0, 10.0), "holds no dot"),
        ((-500.0, -500.0, 10.0, 10.0), "holds no dot"),
        ((0.0, 0.0, 0.0, 10.0), "positive width"),
        ((0.0, 0.0, 10.0, -1.0), "positive width"),
        ((0.0, 0.0, float("inf"), 10.0), "finite"),
        ((0.0, 0.0, 10.0), "4 numbers"),
    ],
)
def test_bad_region_is_refused(tmp_path, ext, region, message):
    with pytest.raises(ValueError, match=message):
        export(Target(bits=5, period=9.0), tmp_path / f"t{ext}", region=region)
    assert list(tmp_path.iterdir()) == []


def test_pictures_too_large_are_refused(tmp_path):
    with pytest.raises(ValueError, match="too large.*GDS/OASIS"):
        export(Target(bits=12, period=9.0), tmp_path / "t.svg")
    with pytest.raises(ValueError, match="too large.*GDS/OASIS"):
        export(Target(bits=13, period=9.0), tmp_path / "t.png")
    assert list(tmp_path.iterdir()) == []


def test_not_a_target_is_refused(tmp_path):
    with pytest.raises(ValueError, match="Target"):
        export({"bits": 5}, tmp_path / "t.png")


def test_failed_write_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "t.gds"
    path.write_bytes(b"old")

    class Failing:
        def write_gds(self, tmp):
            with open(tmp, "wb") as fh:
                fh.write(b"partial")
            raise RuntimeError("disk on fire")

    monkeypatch.setattr(export_module, "layout_library", lambda target, region: Failing())
    with pytest.raises(RuntimeError, match="disk on fire"):
        export(Target(bits=5, period=9.0), path)
    assert [p.name for p in tmp_path.iterdir()] == ["t.gds"]
    assert path.read_bytes() == b"old"


def test_layout_without_gdstk_says_how_to_install_it(tmp_path, monkeypatch):
    # gdstk is the optional "layout" extra: without it a GDSII or OASIS export
    # is refused with one line naming the extra, and nothing is written.
    import sys

    monkeypatch.setitem(sys.modules, "gdstk", None)
    for ext in (".gds", ".oas"):
        with pytest.raises(ValueError, match=r"phasepose\[layout\]"):
            export(Target(bits=4, period=9.0), tmp_path / f"t{ext}")
    assert list(tmp_path.iterdir()) == []

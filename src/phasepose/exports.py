"""Exports of a target, or of a region of it: JSON, PNG, SVG, GDSII and OASIS.

Every picture uses the frame of SPEC section 1: x to the right, y downwards, row 0
at the top, and the centre of dot ``(r, c)`` at ``x = c period``, ``y = r period``.

- PNG: one pixel per half period; dot ``(r, c)`` is the bright pixel
  ``(2 (r - r0), 2 (c - c0))``, ``(r0, c0)`` being the region's first dot.
- SVG: coordinates in the target unit (``viewBox``), physical size in mm; white
  dots on a black background.
- GDSII and OASIS: one rectangle per dot on layer 1, datatype 0, library unit the
  target unit.  Layout coordinates have y upwards, so dot ``(r, c)`` is centred at
  ``(c period, -r period)``: row 0 is at the top in a layout viewer, as in the
  pictures, and the fabricated target is not mirrored.

The layouts are hierarchical, which makes a whole 12-bit target (8.9e7 dots)
a file of a few hundred kilobytes; see :func:`layout_library`.

Every file is written through a temporary file in the destination folder and a
rename, so a failure never leaves a partial file behind.

Examples
--------
>>> from phasepose import Target, export
>>> target = Target(bits=8, period=20.0, unit="µm")
>>> export(target, "region.svg", region=(1000.0, 2000.0, 600.0, 600.0))
>>> open("region.svg").read().count("<rect")      # the background and 602 dots
603
"""

from __future__ import annotations

import io
import json
import math
import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ._files import atomic_write, temporary_beside
from .periodic import PeriodicTarget
from .target import UNITS_IN_METRES, Target

__all__ = [
    "EXPORT_FORMATS",
    "MAX_PNG_PIXELS",
    "MAX_SVG_DOTS",
    "DOT_LAYER",
    "DOT_DATATYPE",
    "export",
    "dot_count",
    "dot_image",
    "svg_text",
    "layout_library",
]

#: File extensions :func:`export` understands.
EXPORT_FORMATS = (".json", ".png", ".svg", ".gds", ".oas")
#: Largest PNG raster, in pixels (a whole 12-bit target is 6.1e8 pixels).
MAX_PNG_PIXELS = 2**31
#: Largest number of dots drawn in an SVG; GDSII or OASIS take whole targets.
MAX_SVG_DOTS = 2_000_000
#: GDSII/OASIS layer and datatype of the dots.
DOT_LAYER = 1
DOT_DATATYPE = 0
#: Layer and text type of the label that carries the JSON descriptor.
_LABEL_LAYER = 0
_LABEL_TEXTTYPE = 0
#: Largest coordinate of a GDSII file, in database units (signed 32-bit integers).
_MAX_DATABASE_COORDINATE = 2**31 - 1


# -- what is drawn -----------------------------------------------------------
def _lines(target: Target, region) -> tuple[int, int, int, int]:
    """``(r0, r1, c0, c1)`` of a region, or of the region of interest, or of the whole target."""
    if not isinstance(target, (Target, PeriodicTarget)):
        raise ValueError(f"expected a phasepose Target or PeriodicTarget, got "
                         f"{type(target).__name__}")
    return target.region_lines(region)


def dot_count(target: Target, region=None) -> int:
    """Number of dots present in a region of the target.

    Parameters
    ----------
    target : Target
        The target.
    region : tuple of 4 floats, optional
        ``(x, y, width, height)`` in the target unit; default the target's region
        of interest, else the whole target.

    Returns
    -------
    int
        Number of present dots among lines ``r0..r1`` and columns ``c0..c1``.

    Raises
    ------
    ValueError
        If ``target`` is not a Target or the region holds no dot.

    Notes
    -----
    Dot ``(r, c)`` is present iff ``s[r] = s[c] = 1`` and not
    ``r % 3 = c % 3 = 0``; every corner line (``r % 3 = 0``) has ``s[r] = 1``, so
    the count is ``R C - R3 C3``, with ``R`` (``C``) the rows (columns) of the
    region with ``s = 1`` and ``R3`` (``C3``) those that are multiples of 3.

    Examples
    --------
    >>> target = Target(bits=8, period=20.0)
    >>> dot_count(target), dot_count(target, (1000.0, 2000.0, 100.0, 60.0))
    (365637, 16)
    """
    r0, r1, c0, c1 = _lines(target, region)
    if isinstance(target, PeriodicTarget):
        return target.dot_count(region)
    s = target.line_sequence
    rows = int(np.count_nonzero(s[r0 : r1 + 1]))
    cols = int(np.count_nonzero(s[c0 : c1 + 1]))
    return rows * cols - _multiples_of_3(r0, r1) * _multiples_of_3(c0, c1)


def _multiples_of_3(lo: int, hi: int) -> int:
    """How many multiples of 3 lie in ``[lo, hi]`` (``lo >= 0``)."""
    return hi // 3 - (lo - 1) // 3


# -- PNG -----------------------------------------------------------------------
def dot_image(target: Target, region=None) -> np.ndarray:
    """The PNG raster of a region: one pixel per half period.

    Parameters
    ----------
    target : Target
        The target.
    region : tuple of 4 floats, optional
        ``(x, y, width, height)`` in the target unit; default the target's region
        of interest, else the whole target.

    Returns
    -------
    ndarray of uint8, shape (2 (r1 - r0) + 1, 2 (c1 - c0) + 1)
        255 at pixel ``(2 (r - r0), 2 (c - c0))`` for every present dot
        ``(r, c)``, 0 elsewhere (SPEC section 4).

    Raises
    ------
    ValueError
        If the region holds no dot, or the raster would exceed
        :data:`MAX_PNG_PIXELS`.

    Examples
    --------
    The first 5 x 5 lines of a target: line and column 0 are reference lines
    without their corner dot, line and column 1 carry code bit 0 (a 1):

    >>> dot_image(Target(bits=4, period=1.0), (0, 0, 4, 4)) // 255
    array([[0, 0, 1, 0, 1, 0, 0, 0, 1],
           [0, 0, 0, 0, 0, 0, 0, 0, 0],
           [1, 0, 1, 0, 1, 0, 1, 0, 1],
           [0, 0, 0, 0, 0, 0, 0, 0, 0],
           [1, 0, 1, 0, 1, 0, 1, 0, 1],
           [0, 0, 0, 0, 0, 0, 0, 0, 0],
           [0, 0, 1, 0, 1, 0, 0, 0, 1],
           [0, 0, 0, 0, 0, 0, 0, 0, 0],
           [1, 0, 1, 0, 1, 0, 1, 0, 1]], dtype=uint8)
    """
    r0, r1, c0, c1 = _lines(target, region)
    shape = (2 * (r1 - r0) + 1, 2 * (c1 - c0) + 1)
    if shape[0] * shape[1] > MAX_PNG_PIXELS:
        raise ValueError(
            f"a PNG of {shape[1]} x {shape[0]} pixels is too large (at most {MAX_PNG_PIXELS} "
            "pixels): export a region, or use GDS/OASIS for whole targets"
        )
    image = np.zeros(shape, dtype=np.uint8)
    rows = np.arange(r0, r1 + 1)[:, None]
    cols = np.arange(c0, c1 + 1)[None, :]
    image[::2, ::2] = target.dot_present(rows, cols) * np.uint8(255)
    return image


def _png_bytes(target: Target, region) -> bytes:
    from PIL import Image, PngImagePlugin

    image = Image.fromarray(dot_image(target, region))  # uint8, so mode "L"
    info = PngImagePlugin.PngInfo()
    info.add_text("phasepose", _descriptor_text(target, region))
    options = {"format": "PNG", "pnginfo": info}
    # The pixel is half a period: record it so that the picture prints to scale.
    pixels_per_metre = 2.0 / (target.period * UNITS_IN_METRES[target.unit])
    if pixels_per_metre >= 1.0:
        dpi = pixels_per_metre * 0.0254
        options["dpi"] = (dpi, dpi)
    out = io.BytesIO()
    image.save(out, **options)
    return out.getvalue()


# -- SVG -----------------------------------------------------------------------
def svg_text(target: Target, region=None) -> str:
    """The SVG picture of a region: white square dots on a black background.

    Parameters
    ----------
    target : Target
        The target.
    region : tuple of 4 floats, optional
        ``(x, y, width, height)`` in the target unit; default the target's region
        of interest, else the whole target.

    Returns
    -------
    str
        An SVG 1.1 document.  Its ``viewBox`` is in the target unit and in the
        target frame (dot ``(r, c)`` centred at ``(c period, r period)``, y down);
        ``width`` and ``height`` give the physical size in mm.  The background
        covers ``[c0 p - m, c1 p + m] x [r0 p - m, r1 p + m]`` with
        ``m = max(p / 4, dot_size / 2)``; the dots are the ``<rect>`` elements
        of the group ``id="dots"``.

    Raises
    ------
    ValueError
        If the region holds no dot, or more than :data:`MAX_SVG_DOTS`.

    Examples
    --------
    >>> svg = svg_text(Target(bits=8, period=20.0), (1000.0, 2000.0, 100.0, 60.0))
    >>> svg.count("<rect") - 1                   # the dots, without the background
    16
    >>> print(svg.splitlines()[2].strip())
    width="0.11mm" height="0.07mm"
    """
    r0, r1, c0, c1 = _lines(target, region)
    count = dot_count(target, region)
    if count > MAX_SVG_DOTS:
        raise ValueError(
            f"an SVG of {count} dots is too large (at most {MAX_SVG_DOTS}): export a region, "
            "or use GDS/OASIS for whole targets"
        )
    p, d = target.period, target.dot_size
    margin = max(p / 4, d / 2)
    x0, y0 = c0 * p - margin, r0 * p - margin
    width, height = (c1 - c0) * p + 2 * margin, (r1 - r0) * p + 2 * margin
    to_mm = UNITS_IN_METRES[target.unit] / 1e-3
    rows, cols = np.nonzero(
        target.dot_present(np.arange(r0, r1 + 1)[:, None], np.arange(c0, c1 + 1)[None, :])
    )
    xs = (cols + c0) * p - d / 2
    ys = (rows + r0) * p - d / 2
    size = _num(d)
    dots = "".join(
        f'<rect x="{_num(x)}" y="{_num(y)}" width="{size}" height="{size}"/>\n'
        for x, y in zip(xs.tolist(), ys.tolist(), strict=True)
    )
    title = _xml_escape(target.description or (
        "periodic target" if isinstance(target, PeriodicTarget) else f"{target.bits}-bit target"))
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<svg xmlns="http://www.w3.org/2000/svg" version="1.1"\n'
        f'     width="{_num(width * to_mm)}mm" height="{_num(height * to_mm)}mm"\n'
        f'     viewBox="{_num(x0)} {_num(y0)} {_num(width)} {_num(height)}">\n'
        f"<title>{title}</title>\n"
        f"<desc>{_xml_escape(_descriptor_text(target, region))}</desc>\n"
        f'<rect id="background" x="{_num(x0)}" y="{_num(y0)}" width="{_num(width)}" '
        f'height="{_num(height)}" fill="black"/>\n'
        '<g id="dots" fill="white" shape-rendering="crispEdges">\n'
        f"{dots}"
        "</g>\n"
        "</svg>\n"
    )


def _num(value: float) -> str:
    """A number for SVG: 12 significant digits, no float noise such as 0.30000000000000004."""
    return format(float(value) + 0.0, ".12g")


def _xml_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


# -- GDSII and OASIS -------------------------------------------------------------
def layout_library(target: Target, region=None):
    """The GDSII/OASIS layout of a region, as a hierarchical ``gdstk.Library``.

    Parameters
    ----------
    target : Target
        The target.
    region : tuple of 4 floats, optional
        ``(x, y, width, height)`` in the target unit; default the target's region
        of interest, else the whole target.

    Returns
    -------
    gdstk.Library
        Library unit: the target unit; precision: see Notes.  Its one top cell,
        ``PHASEPOSE_<n>BIT``, draws every present dot of the region as a square
        of side ``dot_size`` on layer 1, datatype 0, centred at
        ``(c period, -r period)``, and carries the JSON descriptor (with the
        region as its region of interest) as a text label on layer 0, at the
        centre of the region's first dot.

    Raises
    ------
    ValueError
        If gdstk (the ``layout`` extra) is not installed, the region holds no
        dot, or the layout reaches beyond the 32-bit coordinates of GDSII.

    Notes
    -----
    The dots of the 3 x 3 coding cell ``(i, j)`` (lines ``3i..3i+2``, columns
    ``3j..3j+2``) depend only on the row bit ``b_i`` and the column bit ``b_j``
    (SPEC section 1), so there are four cells ``CELL_<b_i><b_j>`` of 3, 5, 5 and
    8 dots.  A row of coding cells depends only on its row bit: ``ROW_0`` and
    ``ROW_1`` place the coding cells along x, one array reference per run of
    equal column bits, and the top cell places the rows along y, one array
    reference per run of equal row bits.  An m-sequence of ``2**n`` bits has
    about ``2**(n-1)`` runs, so a whole 12-bit target takes some 6000
    references.  A region that cuts coding cells adds the cut cells
    (``CELL_<b_i><b_j>_<a0><a1><k0><k1>``: local lines ``a0..a1``, columns
    ``k0..k1``) and cut rows (``ROW_<b_i>_<a0><a1>``).

    The precision (database unit) is the coarsest power of ten of metres, at
    most a thousandth of the period, at which the period and the half dot are
    whole numbers of database units, so that every dot edge is exact: 1 nm for a
    9 µm period, 1 µm for a 1 mm period.  When no power down to a millionth of
    that is exact, it is the finest one that keeps the coordinates within the 32
    bits of GDSII.

    Examples
    --------
    >>> library = layout_library(Target(bits=4, period=1.0))   # needs the layout extra
    >>> sorted(cell.name for cell in library.cells)
    ['CELL_00', 'CELL_01', 'CELL_10', 'CELL_11', 'PHASEPOSE_4BIT', 'ROW_0', 'ROW_1']
    """
    gdstk = _require_gdstk()
    if isinstance(target, PeriodicTarget):
        return _periodic_layout(gdstk, target, region)
    r0, r1, c0, c1 = _lines(target, region)
    bits = target.code_bits
    p = target.period
    unit = UNITS_IN_METRES[target.unit]
    library = gdstk.Library(
        name=f"PHASEPOSE_{target.bits}BIT", unit=unit,
        precision=_database_precision(target, (r1, c1)),
    )
    top = gdstk.Cell(f"PHASEPOSE_{target.bits}BIT")
    top.add(gdstk.Label(_descriptor_text(target, region), (c0 * p, -r0 * p), layer=_LABEL_LAYER,
                        texttype=_LABEL_TEXTTYPE))
    coding_cells: dict[tuple, object] = {}
    row_cells: dict[tuple, object] = {}

    def coding_cell(key):
        # key: (row bit, column bit, a0, a1, k0, k1), local lines a0..a1, columns k0..k1
        if key not in coding_cells:
            coding_cells[key] = _coding_cell(gdstk, target, *key)
        return coding_cells[key]

    def row_cell(key):
        # key: (row bit, a0, a1); the column range c0..c1 is the same for every row
        if key not in row_cells:
            cell = gdstk.Cell(_cell_name("ROW", key[0], None, key[1:], (0, 2)))
            runs = (
                (coding_cell((key[0], int(bits[j]), key[1], key[2], *_cut(j, c0, c1))), j)
                for j in range(c0 // 3, c1 // 3 + 1)
            )
            _place_runs(gdstk, cell, runs, (3 * p, 0.0))
            row_cells[key] = cell if cell.references else None
        return row_cells[key]

    runs = (
        (row_cell((int(bits[i]), *_cut(i, r0, r1))), i) for i in range(r0 // 3, r1 // 3 + 1)
    )
    _place_runs(gdstk, top, runs, (0.0, -3 * p))
    for cell in (*coding_cells.values(), *row_cells.values(), top):
        if cell is not None:
            library.add(cell)
    return library


def _periodic_layout(gdstk, target: PeriodicTarget, region):
    """The layout of a plain lattice: one dot cell, placed by one array reference."""
    r0, r1, c0, c1 = _lines(target, region)
    p, half = target.period, target.dot_size / 2
    library = gdstk.Library(name="PHASEPOSE_PERIODIC", unit=UNITS_IN_METRES[target.unit],
                            precision=_database_precision(target, (r1, c1)))
    dot = gdstk.Cell("DOT")
    dot.add(gdstk.rectangle((-half, -half), (half, half), layer=DOT_LAYER,
                            datatype=DOT_DATATYPE))
    top = gdstk.Cell("PHASEPOSE_PERIODIC")
    top.add(gdstk.Label(_descriptor_text(target, region), (c0 * p, -r0 * p),
                        layer=_LABEL_LAYER, texttype=_LABEL_TEXTTYPE))
    top.add(gdstk.Reference(dot, (c0 * p, -r0 * p), columns=c1 - c0 + 1, rows=r1 - r0 + 1,
                            spacing=(p, -p)))
    library.add(dot, top)
    return library


def _cut(k: int, lo: int, hi: int) -> tuple[int, int]:
    """Local lines ``(a0, a1)`` of coding cell ``k`` that fall in lines ``lo..hi``."""
    return max(0, lo - 3 * k), min(2, hi - 3 * k)


def _cell_name(kind: str, row_bit: int, col_bit, rows: tuple, cols: tuple) -> str:
    bits = f"{row_bit}" if col_bit is None else f"{row_bit}{col_bit}"
    cut = "" if rows == (0, 2) and cols == (0, 2) else (
        "_" + "".join(map(str, rows)) + ("" if col_bit is None else "".join(map(str, cols)))
    )
    return f"{kind}_{bits}{cut}"


def _coding_cell(gdstk, target: Target, row_bit, col_bit, a0, a1, k0, k1):
    """The dots of one coding cell, local lines ``a0..a1`` and columns ``k0..k1``; None if empty."""
    p, half = target.period, target.dot_size / 2
    cell = gdstk.Cell(_cell_name("CELL", row_bit, col_bit, (a0, a1), (k0, k1)))
    line_present = (1, row_bit, 1)
    col_present = (1, col_bit, 1)
    for a in range(a0, a1 + 1):
        for k in range(k0, k1 + 1):
            if line_present[a] and col_present[k] and not (a == 0 and k == 0):
                x, y = k * p, -a * p
                cell.add(gdstk.rectangle((x - half, y - half), (x + half, y + half),
                                         layer=DOT_LAYER, datatype=DOT_DATATYPE))
    return cell if cell.polygons else None


def _place_runs(gdstk, parent, cells_and_indices, step) -> None:
    """Add to ``parent`` one (array) reference per run of equal cells at consecutive indices.

    Cell ``k`` goes at ``k * step``; a run of ``m`` copies becomes a 1 x m or
    m x 1 array starting at the copy of least coordinate, so its spacing is
    positive.
    """
    sx, sy = step

    def flush(cell, first, m):
        if cell is None:
            return
        if m == 1:
            parent.add(gdstk.Reference(cell, (first * sx, first * sy)))
            return
        # gdstk arrays grow towards +x and +y: start from the copy of least coordinate
        start = first if (sx + sy) > 0 else first + m - 1
        origin = (start * sx, start * sy)
        if sx != 0:
            parent.add(gdstk.Reference(cell, origin, columns=m, rows=1, spacing=(abs(sx), 0.0)))
        else:
            parent.add(gdstk.Reference(cell, origin, columns=1, rows=m, spacing=(0.0, abs(sy))))

    current, first, m = None, None, 0
    for cell, k in cells_and_indices:
        if m and cell is current and k == first + m:
            m += 1
            continue
        if m:
            flush(current, first, m)
        current, first, m = cell, k, 1
    if m:
        flush(current, first, m)


def _database_precision(target: Target, last_lines: tuple[int, int]) -> float:
    """Database unit (metres) of the layout of a region whose last line and column are given."""
    unit = UNITS_IN_METRES[target.unit]
    reach = (max(last_lines) * target.period + target.dot_size) * unit
    coarsest = math.floor(math.log10(1e-3 * target.period * unit) + 1e-9)
    candidates = [10.0**e for e in range(coarsest, coarsest - 7, -1)]
    fitting = [q for q in candidates if reach / q < _MAX_DATABASE_COORDINATE]
    if not fitting:
        raise ValueError(
            f"the layout reaches {reach:g} m from the target origin, beyond the 32-bit "
            f"coordinates of GDSII/OASIS at a precision of {candidates[0]:g} m"
        )

    def whole(length: float, q: float) -> bool:
        ratio = length * unit / q
        return abs(ratio - round(ratio)) <= 1e-9 + 1e-12 * ratio  # float rounding only

    for q in fitting:
        if whole(target.period, q) and whole(target.dot_size / 2, q):
            return q
    return fitting[-1]


def _require_gdstk():
    """gdstk, the optional ``layout`` extra, or a ValueError saying how to install it."""
    try:
        import gdstk
    except ImportError:
        raise ValueError("GDSII and OASIS exports need gdstk: pip install 'phasepose[layout]'"
                         ) from None
    return gdstk


# -- writing ---------------------------------------------------------------------
def export(target: Target, path, region=None) -> None:
    """Write a target, or a region of it, in the format given by the file extension.

    Parameters
    ----------
    target : Target
        The target.
    path : str or path-like
        Output file: ``.json`` (descriptor), ``.png`` (:func:`dot_image`),
        ``.svg`` (:func:`svg_text`), ``.gds`` or ``.oas`` (:func:`layout_library`).
    region : tuple of 4 floats, optional
        ``(x, y, width, height)`` in the target unit; default the target's region
        of interest, else the whole target.  A ``.json`` descriptor always
        describes the whole target, and records ``region`` as its region of
        interest.

    Raises
    ------
    ValueError
        For an unknown extension, a region holding no line of the target, a
        picture too large for its format, or a file that cannot be written.

    Notes
    -----
    The file is written to a temporary file in the same folder and renamed, so
    it is either complete or not there at all.

    Examples
    --------
    >>> target = Target(bits=8, period=20.0, unit="µm")
    >>> export(target, "target.json")
    >>> export(target, "region.png", region=(1000.0, 2000.0, 600.0, 600.0))
    >>> Target.load("target.json") == target.with_(description="8-bit target")
    True
    >>> export(target, "target.bmp")
    Traceback (most recent call last):
    ...
    ValueError: cannot export to target.bmp: unknown extension '.bmp', use one of .json, ...
    """
    path = Path(os.fspath(path))
    ext = path.suffix.lower()
    if ext not in EXPORT_FORMATS:
        raise ValueError(
            f"cannot export to {path.name}: unknown extension {path.suffix or '(none)'!r}, "
            f"use one of {', '.join(EXPORT_FORMATS)}"
        )
    _lines(target, region)  # refuse a bad region before anything is built or written
    folder = path.parent
    if not folder.is_dir():
        raise ValueError(f"cannot write {path}: folder {folder} does not exist")
    if ext == ".json":
        try:
            (target if region is None else target.with_(region_of_interest=region)).save(path)
        except OSError as exc:
            raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None
    elif ext == ".png":
        _write_bytes(path, _png_bytes(target, region))
    elif ext == ".svg":
        _write_bytes(path, svg_text(target, region).encode("utf-8"))
    else:
        library = layout_library(target, region)
        with _temporary_beside(path) as tmp:
            if ext == ".gds":
                library.write_gds(tmp)
            else:
                library.write_oas(tmp)


def _write_bytes(path: Path, data: bytes) -> None:
    try:
        atomic_write(path, data)
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None


@contextmanager
def _temporary_beside(path: Path):
    """Yield a temporary path beside ``path``, renamed to it on success (:mod:`._files`)."""
    try:
        with temporary_beside(path) as tmp:
            yield tmp
    except OSError as exc:
        raise ValueError(f"cannot write {path}: {exc.strerror or exc}") from None


def _descriptor_text(target: Target, region=None) -> str:
    """The JSON descriptor on one line, ASCII only (for PNG text, SVG desc, GDS labels).

    An explicit ``region`` is recorded as the region of interest, so that the
    file says which part of the target it draws.
    """
    if region is not None:
        target = target.with_(region_of_interest=region)
    return json.dumps(target.to_descriptor(), ensure_ascii=True, separators=(",", ":"))

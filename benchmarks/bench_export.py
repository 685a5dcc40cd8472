"""Export a whole 12-bit, 9 µm target to GDSII and OASIS; time it, size it, and check it.

Usage::

    python benchmarks/bench_export.py [--bits 12] [--period 9] [--png]

For each format it prints the export time (s), the file size (MB) and the peak
resident memory of the process so far (MB, ``ru_maxrss``).  It then reads each
file back and checks, without flattening the 10**8 dots, that it draws exactly
the present dots of the target: every cell-row of the top cell is placed once,
and each distinct row cell, flattened, holds the dots of its three lines.
``--png`` also times the PNG raster of the whole target (slow, about 1 GB).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import gdstk
import numpy as np

from phasepose import Target
from phasepose.exports import export

READERS = {".gds": gdstk.read_gds, ".oas": gdstk.read_oas}


def peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def expected_count(target: Target) -> int:
    """Present dots of the whole target, from the code bits alone.

    ``N1 = 2 K + (ones among the K code bits)`` lines have ``s = 1``; every dot at
    their crossings is present except the ``K**2`` coding-cell corners.
    """
    bits = target.code_bits
    k = bits.size
    ones = 2 * k + int(bits.sum())
    return ones * ones - k * k


def count_from_hierarchy(cell, memo=None) -> int:
    """Dots under ``cell``: its own polygons plus, per reference, copies times the
    dots of the cell."""
    memo = {} if memo is None else memo
    if cell.name not in memo:
        memo[cell.name] = len(cell.polygons) + sum(
            max(1, ref.repetition.size) * count_from_hierarchy(ref.cell, memo)
            for ref in cell.references
        )
    return memo[cell.name]


def verify(path: Path, target: Target) -> int:
    """Check the file dot by dot, one cell-row at a time; return its dot count."""
    lib = READERS[path.suffix](path)
    (top,) = lib.top_level()
    p, L = target.period, target.n_lines
    tol = lib.precision / lib.unit
    row_of = {}
    for ref in top.references:
        offsets = ref.repetition.get_offsets() if ref.repetition.size else np.zeros((1, 2))
        for dx, dy in np.asarray(offsets):
            x, y = ref.origin[0] + dx, ref.origin[1] + dy
            i = round(-y / (3 * p))
            assert abs(x) <= tol and abs(-y - 3 * i * p) <= tol, (x, y)
            assert i not in row_of, f"cell-row {i} placed twice"
            row_of[i] = ref.cell
    drawn = {}
    for cell in {c.name: c for c in row_of.values()}.values():
        lines = np.zeros((3, L), dtype=bool)
        for poly in cell.get_polygons():
            (x0, y0), (x1, y1) = poly.bounding_box()
            cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
            a, c = round(-cy / p), round(cx / p)
            assert abs(cx - c * p) <= tol and abs(-cy - a * p) <= tol
            assert abs(x1 - x0 - target.dot_size) <= tol and abs(y1 - y0 - target.dot_size) <= tol
            assert not lines[a, c], "dot drawn twice"
            lines[a, c] = True
        drawn[cell.name] = lines
    columns = np.arange(L)[None, :]
    for i in range(L // 3):
        # cell-rows holding no dot at all are not placed
        lines = drawn[row_of[i].name] if i in row_of else np.zeros((3, L), dtype=bool)
        expected = target.dot_present(np.arange(3 * i, 3 * i + 3)[:, None], columns)
        assert np.array_equal(lines, expected), f"cell-row {i} differs"
    return count_from_hierarchy(top)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bits", type=int, default=12)
    parser.add_argument("--period", type=float, default=9.0)
    parser.add_argument("--png", action="store_true", help="also export the PNG raster")
    args = parser.parse_args()
    target = Target(bits=args.bits, period=args.period, unit="µm")
    expected = expected_count(target)
    print(f"target: {target.bits} bits, period {target.period} {target.unit}, "
          f"{target.n_lines} x {target.n_lines} lines, {expected} dots")
    with tempfile.TemporaryDirectory() as folder:
        paths = [Path(folder) / f"target{ext}" for ext in (".gds", ".oas")]
        if args.png:
            paths.append(Path(folder) / "target.png")
        for path in paths:
            start = time.perf_counter()
            export(target, path)
            elapsed = time.perf_counter() - start
            print(f"{path.suffix[1:]:>4}: {elapsed:8.3f} s  {path.stat().st_size / 1e6:9.3f} MB  "
                  f"peak memory {peak_memory_mb():7.1f} MB")
        for path in paths[:2]:
            start = time.perf_counter()
            count = verify(path, target)
            assert count == expected, (count, expected)
            print(f"{path.suffix[1:]:>4}: read back and checked dot by dot, {count} dots "
                  f"({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()

"""Shared fixtures: the real images of ../shared/data (never copied into the package)."""

import re
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _truth_table():
    """Parse the table of ../shared/data/README.md: file -> pose."""
    text = (DATA / "README.md").read_text(encoding="utf-8")
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 7 and re.match(r".+\.(jpg|png|tif+)$", cells[0]):
            rows[cells[0]] = dict(target=cells[1], size=cells[2], x=float(cells[3]),
                                  y=float(cells[4]), theta=float(cells[5]),
                                  pixel_size=float(cells[6]))
    return rows


@pytest.fixture(scope="session")
def real_image():
    if not (DATA / "README.md").exists():
        pytest.skip("../shared/data is not beside the checkout")
    from phasepose.io import read_image

    rows = _truth_table()
    name = "real-12bit-9um.jpg"
    return read_image(DATA / name), rows[name]


@pytest.fixture(scope="session")
def data_dir():
    return DATA

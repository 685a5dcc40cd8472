"""Target geometry and JSON descriptors."""

import json

import numpy as np
import pytest

from phasepose import Target
from phasepose.sequence import line_sequence


def test_dot_rule_of_spec():
    t = Target(bits=5, period=10.0)
    s = line_sequence(5)
    r, c = np.meshgrid(np.arange(t.n_lines), np.arange(t.n_lines), indexing="ij")
    expected = (s[r] == 1) & (s[c] == 1) & ~((r % 3 == 0) & (c % 3 == 0))
    assert np.array_equal(t.dot_present(r, c), expected)
    # Outside the target there are no dots.
    assert not t.dot_present(-1, 2) and not t.dot_present(2, t.n_lines)


def test_sizes():
    t = Target(bits=12, period=9.0, unit="um")
    assert t.unit == "µm"
    assert t.n_lines == 3 * (2**12 + 12 - 2)
    assert t.dot_size == 4.5
    assert t.size == pytest.approx(110857.5)


def test_descriptor_round_trip_keeps_unknown_keys(tmp_path):
    path = tmp_path / "t.json"
    path.write_text(json.dumps({"MegarenaPattern": {
        "description": "12-bit target", "unit": "um", "codeSize": 12, "period": 9.0,
        "regionOfInterest": [0, 0, 3000, 2000], "author": "lab", "date": "2026",
        "wafer": {"id": 7}}}), encoding="utf-8")
    t = Target.load(path)
    assert (t.bits, t.period, t.unit) == (12, 9.0, "µm")
    assert t.region_of_interest == (0.0, 0.0, 3000.0, 2000.0)
    assert t.extra["wafer"] == {"id": 7}
    out = tmp_path / "out.json"
    t.save(out)
    d = json.loads(out.read_text(encoding="utf-8"))["MegarenaPattern"]
    assert d["codeDepth"] == 12 and d["wafer"] == {"id": 7} and d["unit"] == "µm"
    assert Target.load(out) == t


@pytest.mark.parametrize("unit, canonical", [("nm", "nm"), ("um", "µm"), ("µm", "µm"),
                                             ("mm", "mm"), ("m", "m")])
def test_units(unit, canonical):
    assert Target(bits=8, period=1.0, unit=unit).unit == canonical


@pytest.mark.parametrize("kwargs, match", [
    (dict(bits=3, period=9.0), "depth"),
    (dict(bits=21, period=9.0), "depth"),
    (dict(bits=12, period=0.0), "period"),
    (dict(bits=12, period=-9.0), "period"),
    (dict(bits=12, period=float("nan")), "period"),
    (dict(bits=12, period=9.0, unit="furlong"), "unit"),
    (dict(bits=12, period=9.0, dot_size=10.0), "dot size"),
    (dict(bits=12, period=9.0, region_of_interest=(0, 0, -1, 5)), "region"),
])
def test_bad_targets(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Target(**kwargs)


@pytest.mark.parametrize("text, match", [
    ("{not json", "not valid JSON"),
    ('{"other": {}}', "MegarenaPattern"),
    ('{"MegarenaPattern": {"period": 9, "unit": "um"}}', "codeDepth"),
    ('{"MegarenaPattern": {"codeDepth": 12, "unit": "um"}}', "period"),
    ('{"MegarenaPattern": {"codeDepth": 12, "period": 9}}', "unit"),
    ('{"MegarenaPattern": {"codeDepth": 30, "period": 9, "unit": "um"}}', "depth"),
])
def test_malformed_descriptors(tmp_path, text, match):
    path = tmp_path / "bad.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=match):
        Target.load(path)


def test_missing_descriptor(tmp_path):
    with pytest.raises(ValueError, match="cannot read"):
        Target.load(tmp_path / "nope.json")

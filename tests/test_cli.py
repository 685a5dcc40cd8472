"""The command line of SPEC section 4, run in-process through ``main``."""

import json

import numpy as np
import pytest

from phasepose.cli import main
from phasepose.io import read_image, write_image

TARGET_ARGS = ["--bits", "12", "--period", "9"]
POSE_ARGS = ["--x", "5000", "--y", "7000", "--theta", "0.3", "--pixel-size", "0.9"]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_render_then_measure_round_trip(tmp_path, capsys):
    png = tmp_path / "a.png"
    code, out, err = run(capsys, "render", *TARGET_ARGS, *POSE_ARGS, "--size", "640x480",
                         "--blur-sigma", "1", "--read-noise", "5", "--black", "100",
                         "--white", "3000", "--bit-depth", "12", "--seed", "3", "-o", str(png))
    assert code == 0, err
    truth = json.loads((tmp_path / "a.json").read_text(encoding="utf-8"))
    assert truth["x"] == 5000 and truth["theta"] == 0.3 and truth["size"] == [640, 480]
    image = read_image(png)
    assert image.shape == (480, 640) and image.dtype == np.uint16 and image.max() <= 4095
    code, out, err = run(capsys, "measure", str(png), *TARGET_ARGS, "--json")
    assert code == 0, err
    row = json.loads(out.strip())
    for key in ("file", "found", "valid", "x", "y", "theta", "pixel_size", "unit", "reason"):
        assert key in row
    assert row["valid"] and row["reason"] is None
    assert abs(row["x"] - 5000) < 0.01 and abs(row["y"] - 7000) < 0.01


def test_render_tiff_and_mirrored(tmp_path, capsys):
    tif = tmp_path / "m.tif"
    code, _, err = run(capsys, "render", *TARGET_ARGS, *POSE_ARGS, "--size", "512x512",
                       "--mirrored", "-o", str(tif))
    assert code == 0, err
    code, out, _ = run(capsys, "measure", str(tif), *TARGET_ARGS, "--mirrored", "--json")
    row = json.loads(out)
    assert code == 0 and abs(row["x"] - 5000) < 0.01


def test_measure_with_descriptor_and_csv(tmp_path, capsys):
    desc = tmp_path / "t.json"
    assert run(capsys, "generate", *TARGET_ARGS, "-o", str(desc))[0] == 0
    png = tmp_path / "b.png"
    assert run(capsys, "render", "--target", str(desc), *POSE_ARGS, "--size", "400x400",
               "-o", str(png))[0] == 0
    flat = tmp_path / "flat.png"
    write_image(flat, np.full((300, 300), 128, np.uint8))
    table = tmp_path / "out.csv"
    code, out, err = run(capsys, "measure", str(png), str(flat), "--target", str(desc),
                         "--csv", str(table))
    assert code == 1  # one image was not valid
    lines = table.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("file,found,valid,x,y")
    assert len(lines) == 3
    assert ",True,True," in lines[1] and ",False,False," in lines[2]


def test_exit_status_2_and_one_line_errors(tmp_path, capsys):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    cases = [
        ("measure", str(tmp_path / "missing.png"), *TARGET_ARGS),
        ("measure", str(empty), *TARGET_ARGS),
        ("measure", str(empty), "--bits", "12"),
        ("measure", str(empty), "--bits", "40", "--period", "9"),
        ("render", *TARGET_ARGS, *POSE_ARGS, "--size", "0x480", "-o", str(tmp_path / "z.png")),
        ("render", *TARGET_ARGS, *POSE_ARGS, "--size", "64x64", "-o",
         str(tmp_path / "no" / "z.png")),
        ("render", *TARGET_ARGS, *POSE_ARGS, "--size", "64x64", "-o", str(tmp_path / "z.bmp")),
        ("render", *TARGET_ARGS, "--x", "1", "--y", "1", "--theta", "0", "--pixel-size", "-1",
         "--size", "64x64", "-o", str(tmp_path / "z.png")),
        ("generate", "--bits", "12", "--period", "-9", "-o", str(tmp_path / "t.svg")),
        ("generate", *TARGET_ARGS, "--unit", "inch", "-o", str(tmp_path / "t.svg")),
        ("generate", *TARGET_ARGS, "-o", str(tmp_path / "t.doc")),
        ("generate", "--target", str(empty), "-o", str(tmp_path / "t.svg")),
        ("bench", "--passes", "0"),
        ("bench", "--frames", "0"),
        ("bench", "--sizes", "32"),
        ("frobnicate",),
    ]
    for argv in cases:
        code, out, err = run(capsys, *argv)
        assert code == 2, argv
        assert err.strip() and len(err.strip().splitlines()) == 1, (argv, err)
        assert "Traceback" not in err
    # Nothing partial was left behind.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.png"]


def test_unreadable_image_among_good_ones_still_measures_the_others(tmp_path, capsys):
    png = tmp_path / "c.png"
    assert run(capsys, "render", *TARGET_ARGS, *POSE_ARGS, "--size", "400x400",
               "-o", str(png))[0] == 0
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    code, out, err = run(capsys, "measure", str(bad), str(png), *TARGET_ARGS, "--json")
    assert code == 2
    assert "bad.png" in err
    assert json.loads(out)["valid"]


@pytest.mark.parametrize("ext", ["json", "png", "svg", "gds", "oas"])
def test_generate_formats(tmp_path, capsys, ext):
    out = tmp_path / f"t.{ext}"
    code, _, err = run(capsys, "generate", "--bits", "5", "--period", "10", "--unit", "um",
                       "--region", "0", "0", "200", "200", "-o", str(out))
    assert code == 0, err
    assert out.stat().st_size > 0


def test_demo(capsys):
    code, out, _ = run(capsys, "demo")
    assert code == 0
    assert "valid" in out and "true" in out and "measured" in out

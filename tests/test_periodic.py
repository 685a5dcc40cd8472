"""Plain periodic targets (SPEC section 7): descriptor, exports, rendering and measurement."""

import json
import math

import numpy as np
import pytest

from phasepose import Detector, Pose, Target, render
from phasepose.cli import main
from phasepose.exports import dot_count, dot_image, export, svg_text
from phasepose.io import write_image
from phasepose.periodic import PeriodicTarget, load_target
from phasepose.simulator import Degradations

PERIOD = 9.0
GRID = PeriodicTarget(PERIOD, n_rows=6000, n_cols=6000)


def quarter_turned(x, y, q, mirrored):
    """The target coordinates, in a frame turned by ``q`` quarter turns, of (x, y).

    A measurement of a plain lattice knows its axes only up to a quarter turn:
    the frame it reports is the true one turned so that θ falls in (-π/4, π/4].
    """
    for _ in range(q % 4):
        x, y = (y, -x) if mirrored else (-y, x)
    return x, y


def errors(m, pose):
    """Errors of a periodic measurement: x, y modulo a period (px) and θ modulo π/2 (rad)."""
    q = round((pose.theta - m.theta) / (math.pi / 2))
    d_theta = pose.theta - m.theta - q * math.pi / 2
    x, y = quarter_turned(pose.x, pose.y, q, pose.mirrored)
    ex = math.remainder(m.x - x, PERIOD) / pose.pixel_size
    ey = math.remainder(m.y - y, PERIOD) / pose.pixel_size
    return ex, ey, d_theta


def random_poses(n, seed, ppp=(6.0, 14.0)):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x, y = rng.uniform(5000, 40000, 2)
        yield Pose(float(x), float(y), float(rng.uniform(-math.pi, math.pi)),
                   PERIOD / float(rng.uniform(*ppp)), bool(rng.integers(2)))


def test_descriptor_round_trip_and_checks(tmp_path):
    t = PeriodicTarget(5.0, unit="mm", n_rows=30, n_cols=40, dot_size=2.0, description="grid")
    d = t.to_descriptor()
    assert set(d) == {"PeriodicPattern"}
    assert d["PeriodicPattern"]["nRows"] == 30 and d["PeriodicPattern"]["nCols"] == 40
    assert PeriodicTarget.from_descriptor(json.loads(json.dumps(d))) == t
    t.save(tmp_path / "g.json")
    assert load_target(tmp_path / "g.json") == t and PeriodicTarget.load(tmp_path / "g.json") == t
    coded = Target(bits=5, period=9.0, description="5-bit")
    coded.save(tmp_path / "c.json")
    assert load_target(tmp_path / "c.json") == coded
    with pytest.raises(ValueError, match="encoded target"):
        PeriodicTarget.load(tmp_path / "c.json")
    with pytest.raises(ValueError, match="periodic target"):
        Target.load(tmp_path / "g.json")
    for bad, message in (({"nRows": 0}, "rows"), ({"nCols": 2.5}, "columns"),
                         ({"period": -1}, "period"), ({"dotSize": 20}, "dot size")):
        data = {"PeriodicPattern": {**d["PeriodicPattern"], **bad}}
        with pytest.raises(ValueError, match=message):
            PeriodicTarget.from_descriptor(data)
    data = {"PeriodicPattern": {k: v for k, v in d["PeriodicPattern"].items() if k != "nCols"}}
    with pytest.raises(ValueError, match="nCols"):
        PeriodicTarget.from_descriptor(data)


def test_exports_draw_every_dot(tmp_path):
    t = PeriodicTarget(PERIOD, n_rows=4, n_cols=7)
    image = dot_image(t)
    assert image.shape == (7, 13)
    assert np.array_equal(np.argwhere(image == 255), np.argwhere(np.ones((4, 7))) * 2)
    assert dot_count(t) == 28 and dot_count(t, region=(0, 0, 20, 10)) == 3 * 2
    assert svg_text(t).count("<rect x=") == 28
    for ext in (".json", ".png", ".svg"):
        export(t, tmp_path / f"t{ext}")
    gdstk = pytest.importorskip("gdstk")
    export(t, tmp_path / "t.gds")
    polygons = gdstk.read_gds(tmp_path / "t.gds").top_level()[0].get_polygons()
    centres = sorted((round(float(c[0]), 6), round(float(c[1]), 6))
                     for c in (p.points.mean(axis=0) for p in polygons))
    expected = sorted((c * PERIOD, -r * PERIOD) for r in range(4) for c in range(7))
    assert centres == expected


def test_noise_free_grids_measure_to_a_thousandth_of_a_pixel():
    measured = 0
    for pose in random_poses(16, seed=3):
        m = Detector(GRID, mirrored=pose.mirrored).measure(render(GRID, pose, (256, 256)))
        assert m.valid and m.found and m.absolute is False and m.bits == ()
        assert 0 <= m.x < PERIOD and 0 <= m.y < PERIOD
        assert -math.pi / 4 < m.theta <= math.pi / 4
        ex, ey, d_theta = errors(m, pose)
        assert max(abs(ex), abs(ey)) < 1e-3 and abs(d_theta) < 1e-4, (pose, ex, ey, d_theta)
        assert abs(m.pixel_size / pose.pixel_size - 1) < 1e-5
        measured += 1
    assert measured == 16


def test_noisy_grids_stay_within_their_uncertainty():
    camera = Degradations(blur_sigma=0.5, white=3000, bit_depth=12, shot_noise=True,
                          read_noise=2.0)
    right = 0
    for i, pose in enumerate(random_poses(10, seed=4)):
        image = render(GRID, pose, (384, 384), camera, seed=i)
        m = Detector(GRID, mirrored=pose.mirrored).measure(image)
        ex, ey, _ = errors(m, pose)
        # Within 5 standard uncertainties, and a few hundredths of a pixel.
        assert m.valid and abs(ex) * pose.pixel_size < 5 * m.uncertainty.x + 1e-6
        assert abs(ey) * pose.pixel_size < 5 * m.uncertainty.y + 1e-6
        right += max(abs(ex), abs(ey)) < 0.05
    assert right == 10


def test_dark_dots_and_refused_inputs():
    pose = Pose(1234.5, 2345.6, 0.3, PERIOD / 9.0)
    dark = 1.0 - render(GRID, pose, (256, 256))
    m = Detector(GRID, polarity="dark").measure(dark)
    ex, ey, d_theta = errors(m, pose)
    assert m.valid and max(abs(ex), abs(ey)) < 1e-3
    with pytest.raises(ValueError, match="polarity"):
        Detector(GRID, polarity="auto")
    noise = np.random.default_rng(0).normal(size=(256, 256))
    assert not Detector(GRID).measure(noise).valid


TARGET_ARGS = ["--periodic", "--period", "9", "--rows", "6000", "--cols", "6000"]


def test_cli_render_measure_and_mismatched_targets(tmp_path, capsys):
    out = tmp_path / "p.png"
    assert main(["render", *TARGET_ARGS, "--x", "1200.3", "--y", "1300.7", "--theta", "0.2",
                 "--pixel-size", "0.9", "--size", "320x256", "-o", str(out)]) == 0
    truth = json.loads((tmp_path / "p.json").read_text(encoding="utf-8"))
    assert "PeriodicPattern" in truth["target"]
    capsys.readouterr()
    assert main(["measure", str(out), "--periodic", "--period", "9", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["valid"] and abs(row["x"] - 1200.3 % 9) < 1e-3 and abs(row["y"] - 1300.7 % 9) < 1e-3
    grid, coded = tmp_path / "g.json", tmp_path / "c.json"
    assert main(["generate", "--periodic", "--period", "9", "-o", str(grid)]) == 0
    assert main(["generate", "--bits", "5", "--period", "9", "-o", str(coded)]) == 0
    capsys.readouterr()
    for argv, message in (([str(out), "--target", str(grid)], "add --periodic"),
                          ([str(out), "--target", str(coded), "--periodic"], "drop --periodic"),
                          ([str(out), "--periodic", "--bits", "12", "--period", "9"], "no code"),
                          ([str(out), "--periodic"], "needs --period")):
        assert main(["measure", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err


def test_written_periodic_frames_measure(tmp_path):
    pose = Pose(700.25, 811.5, -0.6, PERIOD / 10.0, True)
    write_image(tmp_path / "f.png", render(GRID, pose, (256, 256), Degradations(bit_depth=16)))
    from phasepose import read_image

    m = Detector(GRID, mirrored=True).measure(read_image(tmp_path / "f.png"))
    ex, ey, _ = errors(m, pose)
    assert m.valid and max(abs(ex), abs(ey)) < 2e-3

"""The Allan deviation, the campaign pictures and `phasepose inspect`."""

import math

import numpy as np
import pytest
import tifffile

from phasepose import Detector, Pose, Target
from phasepose.allan import allan_deviation, octave_factors
from phasepose.cli import main
from phasepose.io import write_image
from phasepose.simulator import Degradations, render
from phasepose.tables import CsvTable, fault_row

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9"]


# -- Allan deviation -------------------------------------------------------------
def brute_force_adev(y, m):
    """Straight from the definition, for checking."""
    diffs = []
    for k in range(len(y) - 2 * m + 1):
        a, b = y[k:k + m], y[k + m:k + 2 * m]
        if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            diffs.append(b.mean() - a.mean())
    return math.sqrt(0.5 * np.mean(np.square(diffs)))


def test_allan_deviation_matches_its_definition_with_gaps():
    rng = np.random.default_rng(3)
    y = 34000.0 + np.cumsum(rng.normal(0, 1e-3, 300)) + rng.normal(0, 2e-3, 300)
    y[[17, 18, 150, 299]] = np.nan
    tau, adev, pairs = allan_deviation(y, tau0=0.05)
    # m = 128 needs 256 samples in a row without a gap: there are none.
    assert np.allclose(tau, 0.05 * octave_factors(300)[:-1])
    for t, a, n in zip(tau, adev, pairs, strict=True):
        m = int(round(t / 0.05))
        assert a == pytest.approx(brute_force_adev(y, m), rel=1e-9)
        assert 0 < n <= 300 - 2 * m + 1


def test_allan_deviation_of_white_noise_and_of_a_drift():
    rng = np.random.default_rng(1)
    tau, adev, _ = allan_deviation(rng.normal(0.0, 2.0, 20000))
    small = tau <= 64
    assert adev[small] == pytest.approx(2.0 / np.sqrt(tau[small]), rel=0.1)
    tau, adev, _ = allan_deviation(5.0 + 0.3 * np.arange(1000), tau0=2.0)
    assert adev == pytest.approx(0.3 * (tau / 2.0) / np.sqrt(2), rel=1e-9)
    assert allan_deviation([1.0, 2.0])[0].size == 0
    with pytest.raises(ValueError, match="1-D"):
        allan_deviation(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="tau0"):
        allan_deviation(np.zeros(10), tau0=0)


# -- campaign pictures -------------------------------------------------------------
def synthetic_rows(n, *, static, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        t = 0.05 * i
        if static:
            x, y, th = (34000 + rng.normal(0, 2e-3), 26000 + rng.normal(0, 3e-3),
                        0.3 + rng.normal(0, 1e-6))
        else:
            x, y, th = 34000 + 3 * t, 26000 + np.sin(t), 0.3 + 1e-3 * t
        row = fault_row("stack.tif", i, t, "", "µm")
        row.update(found=True, valid=True, x=x, y=y, theta=th, pixel_size=0.61, reason=None)
        rows.append(row)
    rows[7].update(valid=False, x=None, y=None, reason="x: 5 code bits read, 13 needed")
    return rows


def write_table(path, rows):
    t = CsvTable(path)
    for r in rows:
        t.append(r)
    t.close()


@pytest.mark.parametrize("static", [False, True])
def test_plot_command_draws_a_campaign(tmp_path, capsys, static):
    pytest.importorskip("matplotlib")
    table = tmp_path / "run.csv"
    write_table(table, synthetic_rows(300, static=static))
    assert main(["plot", str(table)]) == 0
    png = tmp_path / "run.png"
    assert png.stat().st_size > 20000
    from PIL import Image

    with Image.open(png) as im:
        assert im.size[0] > 1000
    from phasepose.plots import campaign_figure
    from phasepose.tables import read_table

    fig = campaign_figure(read_table(table))
    titles = [ax.get_title() for ax in fig.axes]
    assert any("trajectory" in t for t in titles)
    assert any("Allan" in t for t in titles) == static
    assert any("σ =" in t for t in titles) == static
    assert "299 valid" in fig._suptitle.get_text()


def test_plot_errors(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    table = tmp_path / "run.csv"
    write_table(table, synthetic_rows(20, static=False))
    assert main(["plot", str(table), "--file", "other*"]) == 2
    assert main(["plot", str(tmp_path / "missing.csv")]) == 2
    assert main(["plot", str(table), "-o", str(tmp_path / "run.bmp")]) == 2
    write_table(tmp_path / "bad.csv", [fault_row("a.png", 0, None, "unreadable: x", "µm")])
    assert main(["plot", str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 4 and "Traceback" not in err


# -- one frame explained ---------------------------------------------------------------
@pytest.fixture(scope="module")
def frame():
    deg = Degradations(blur_sigma=1.0, black=200, white=3500, bit_depth=12, read_noise=3.0)
    pose = Pose(5000.0, 7000.0, 2.0, 9 / 6.5)
    return pose, render(TARGET, pose, (320, 288), deg, seed=4)


def test_explain_keeps_every_step(frame):
    from phasepose.explain import explain

    pose, image = frame
    ex = explain(Detector(TARGET), image)
    assert ex.measurement.valid
    assert ex.spectrum is not None and ex.peaks is not None and ex.planes is not None
    assert ex.cell.score > 0.75 and len(ex.lines) == 2
    # The x plane's phase grows along the target's x axis, at angle theta.
    g = ex.cell.sign[ex.x_plane] * ex.planes[ex.x_plane].mean_gradient()
    assert abs(math.remainder(math.atan2(g[1], g[0]) - pose.theta, 2 * math.pi)) < 1e-3
    wrapped = ex.wrapped_phase(0)
    assert wrapped.shape == image.shape and np.abs(wrapped).max() <= np.pi
    # The wrapped phase map follows the fitted plane.
    h, w = image.shape
    vv, uu = np.mgrid[0:h, 0:w]
    plane = ex.planes[0](uu - (w - 1) / 2, vv - (h - 1) / 2)
    diff = np.angle(np.exp(1j * (wrapped - plane)))[h // 4:3 * h // 4, w // 4:3 * w // 4]
    assert np.median(np.abs(diff)) < 0.1


def test_inspect_command(tmp_path, frame, capsys):
    pytest.importorskip("matplotlib")
    _, image = frame
    png = tmp_path / "f.png"
    write_image(png, image)
    assert main(["inspect", str(png), *TARGET_ARGS]) == 0
    out = tmp_path / "f-inspect.png"
    assert out.stat().st_size > 50000
    stack = tmp_path / "s.tif"
    tifffile.imwrite(stack, np.array([np.zeros_like(image), image]))
    assert main(["inspect", str(stack), "--frame", "1", *TARGET_ARGS, "-o",
                 str(tmp_path / "s.svg")]) == 0
    assert (tmp_path / "s.svg").read_text(encoding="utf-8").startswith("<?xml")
    # A frame that is not valid is drawn too, as far as it went; exit status 1.
    assert main(["inspect", str(stack), "--frame", "0", *TARGET_ARGS]) == 1
    assert (tmp_path / "s-frame0-inspect.png").exists()
    assert main(["inspect", str(stack), "--frame", "5", *TARGET_ARGS]) == 2
    assert main(["inspect", str(png), "--frame", "1", *TARGET_ARGS]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 2

"""The experiments of docs/ROBUSTNESS.md at a few trials and small images: the
invariants (no wrong valid position, bounded errors, resumable CSV), not timings."""

import csv
import importlib.util

import pytest

from phasepose.cli import main
from phasepose.experiments import NAMES, get, run
from phasepose.experiments.runner import Experiment, Summary, read_rows

SIZE = 384  # 9.6 px per period: the paper's field of view (40 periods) in a small image
PERIOD_PX = 9.6


# -- the runner ------------------------------------------------------------------------
CALLS = []


def _toy_trial(spec):
    CALLS.append(spec.index)
    return [{"value": spec.index * 10 + k, "seed": spec.config.seed} for k in range(3)]


def _toy_summary(rows, config, trials):
    return Summary({"rows": len(rows)}, f"{len(rows)} rows")


TOY = Experiment(name="toy", title="Toy", fields=("value", "seed"), run_trial=_toy_trial,
                 summarise=_toy_summary, default_trials=2)


def test_runner_resumes_extends_and_drops_cut_trials(tmp_path):
    CALLS.clear()
    s = run_toy(tmp_path, trials=2)
    assert s.figures["rows"] == 6 and sorted(CALLS) == [0, 1]
    CALLS.clear()
    run_toy(tmp_path, trials=2)
    assert CALLS == []                           # nothing to do
    run_toy(tmp_path, trials=3)
    assert CALLS == [2]                          # only the new trial
    # An interrupted write: the last trial's last row is cut.
    path = tmp_path / "toy.csv"
    text = path.read_text()
    path.write_text(text[: text.rstrip().rfind("\n")] + "\n2,3,2")
    CALLS.clear()
    s = run_toy(tmp_path, trials=3)
    assert CALLS == [2] and s.figures["rows"] == 9
    rows = read_rows(path)
    assert sorted(r["value"] for r in rows) == [0, 1, 2, 10, 11, 12, 20, 21, 22]
    assert "9 rows" in (tmp_path / "toy.md").read_text()
    with pytest.raises(ValueError, match="other settings"):
        run_toy(tmp_path, trials=3, seed=5)
    with pytest.raises(ValueError, match="trials"):
        run_toy(tmp_path, trials=0)


def run_toy(out, trials, seed=0):
    from phasepose.experiments.runner import run as run_experiment

    return run_experiment(TOY, trials=trials, seed=seed, size=64, out=out, workers=1,
                          progress=False)


def test_unknown_experiment():
    assert NAMES == ("occlusion", "noise-light", "defocus", "resolution", "tilt")
    with pytest.raises(ValueError, match="unknown experiment"):
        get("fog")


# -- the experiments, small -----------------------------------------------------------
def _assert_no_wrong_valid(rows, period_px):
    for r in rows:
        if r["valid"]:
            assert r["right"], r
            assert abs(r["error_x_px"]) < 0.25 * period_px and abs(r["error_y_px"]) < 0.25 * \
                period_px


def test_occlusion_small(tmp_path):
    rc = main(["experiment", "occlusion", "--trials", "2", "--size", str(SIZE), "--seed", "3",
               "--out", str(tmp_path), "--workers", "1"])
    assert rc == 0
    rows = read_rows(tmp_path / "occlusion.csv")
    assert len(rows) == 2 * 21
    _assert_no_wrong_valid(rows, PERIOD_PX)
    for r in rows:
        # Nested masks: the achieved fraction never falls short of the request.
        assert r["fraction"] >= r["fraction_requested"] - 1e-12
        if r["right"] and r["fraction_requested"] <= 0.3:
            assert abs(r["error_x_px"]) < 0.05 and abs(r["error_y_px"]) < 0.05
    clean = [r for r in rows if r["fraction_requested"] == 0]
    assert all(r["right"] for r in clean)
    # Never lying is not enough: up to 40 % covered, both trials decode right.
    assert all(r["right"] for r in rows if r["fraction_requested"] <= 0.4)
    assert not any(r["valid"] for r in rows if r["fraction_requested"] == 1.0)
    assert (tmp_path / "occlusion.md").read_text().startswith("# Occlusion")


def test_defocus_small(tmp_path):
    s = run("defocus", trials=1, seed=2, size=SIZE, out=tmp_path, workers=1, progress=False)
    rows = read_rows(tmp_path / "defocus.csv")
    assert len(rows) == 82
    _assert_no_wrong_valid(rows, PERIOD_PX)
    assert s.figures["wrong_valid"] == 0
    sharp = [r for r in rows if r["blur_periods"] == 0]
    assert all(r["right"] for r in sharp)
    assert s.figures["gauss"]["all_right_up_to"] >= 0.2


def test_noise_light_small(tmp_path):
    s = run("noise-light", trials=1, seed=4, size=SIZE, out=tmp_path, workers=1,
            progress=False)
    f = s.figures
    assert f["images"] == 100 and f["wrong_positions"] == 0
    assert f["bits"] > 100 * 12                      # most lines compared
    assert f["wrong_bit_rate"] < 0.05
    rows = read_rows(tmp_path / "noise-light.csv")
    images = {r["step"]: r for r in rows}
    assert all(not r["valid"] or r["right"] for r in images.values())
    assert images[0]["right"]
    assert sum(r["right"] for r in images.values()) >= 95   # not by refusing
    for r in rows:
        if r["axis"] and r["code_index"] >= 0:
            assert 0 < r["contrast"] <= 3754 / 4096 + 1e-9


def test_resolution_small(tmp_path):
    s = run("resolution", trials=6, seed=5, size=SIZE, out=tmp_path, workers=1,
            progress=False)
    for c in ("nominal", "low light"):
        f = s.figures[c]
        assert f["valid"] == 6 and f["wrong_valid"] == 0
        # The bound is a floor (loosely, over 6 frames) and the detector is not far above it.
        assert 0.3 < f["ratio_x"] < 30 and 0.3 < f["ratio_theta"] < 30
        assert abs(f["mean_x_px"]) < 0.05
        # The same frames with the profile step: valid and right alike, and
        # nearer the bound (about 1.1 against 3 at 400 frames; loosely here).
        assert f["profile_valid"] == 6 and f["profile_wrong_valid"] == 0
        assert 0.3 < f["profile_ratio_x"] < 3 and 0.3 < f["profile_ratio_theta"] < 3
        assert f["profile_std_x_px"] < f["std_x_px"]
        if importlib.util.find_spec("skimage"):
            # The cross-correlation's spread over frames 1 and up (measured 8e-4
            # and 0.06 px; its conversion: test_resolution_cross_correlation_...).
            assert 0 < f["pcc_std_x_px"] < 0.3 and 0 < f["pcc_std_y_px"] < 0.3
    assert s.figures["low light"]["std_x_px"] > 5 * s.figures["nominal"]["std_x_px"]


@pytest.mark.parametrize("seed", [0, 1])   # a pose seen from the front, one from the back
def test_resolution_cross_correlation_recovers_a_known_motion(seed):
    """The resolution experiment's phase cross-correlation, against its frame 0,
    of a frame whose content moved by a known step gives that step as the
    pose's motion along the target's axes, in pixels, with its sign (a frame
    against itself, the test this replaces, gives 0 whatever the conversion
    does).  The step is a whole number of pixels in the image: at fractions
    of a pixel the cross-correlation itself errs by 0.07 to 0.17 pixel on
    these noise-free 256-pixel images (measured at steps of 0.37 and 1 pixel)."""
    pytest.importorskip("skimage")
    from collections import namedtuple

    import numpy as np

    from phasepose import Pose
    from phasepose.experiments import resolution
    from phasepose.experiments.common import NOMINAL, TARGET
    from phasepose.simulator import render

    cfg = namedtuple("Config", "seed size scene")(seed, 256, "real-sampling")
    pose = resolution.the_pose(cfg.seed, cfg.size)
    assert pose.mirrored == bool(seed)
    content = np.array([-3.0, 2.0])               # image motion (u, v), pixels
    # u = centre + A ((X, Y) - (x, y)): the content moves by -A times the pose's motion.
    motion = -np.linalg.solve(pose.matrix, content)
    moved = Pose(pose.x + motion[0], pose.y + motion[1], pose.theta, pose.pixel_size,
                 pose.mirrored)
    image = render(TARGET, moved, (cfg.size, cfg.size), NOMINAL, seed=99)
    px, py, seconds = resolution._pcc(cfg, "nominal", image, pose)
    expected = motion / pose.pixel_size
    assert abs(expected).max() > 1
    # Measured within 0.03 pixel (noise and the content entering at the borders).
    assert px == pytest.approx(expected[0], abs=0.1)
    assert py == pytest.approx(expected[1], abs=0.1)
    assert seconds >= 0


def test_plots_are_written(tmp_path):
    pytest.importorskip("matplotlib")
    run("occlusion", trials=1, seed=1, size=SIZE, out=tmp_path, workers=1, progress=False)
    png = tmp_path / "occlusion.png"
    assert png.exists() and png.read_bytes()[:4] == b"\x89PNG"
    with open(tmp_path / "occlusion.csv", newline="") as fh:
        assert next(csv.reader(fh))[:2] == ["trial", "rows_in_trial"]

"""Campaigns of periodic targets: sequences unwrapped by continuity (SPEC section 7)."""

import math

import numpy as np
import pytest
import tifffile

from phasepose import Detector, Pose, render, run_campaign
from phasepose.periodic import PeriodicTarget
from phasepose.simulator import Degradations
from phasepose.unwrap import UnwrapRule, quarter_turn, unwrap_rows

PERIOD = 9.0
GRID = PeriodicTarget(PERIOD, n_rows=20000, n_cols=20000)


def test_quarter_turns_compose():
    for mirrored in (False, True):
        for turns in range(-5, 6):
            x, y = quarter_turn(1.5, -2.25, turns, mirrored)
            assert quarter_turn(x, y, -turns, mirrored) == pytest.approx((1.5, -2.25))
        assert quarter_turn(1.0, 0.0, 2, mirrored) == pytest.approx((-1.0, 0.0))


def rows_of(xs, ys, thetas, valid=None, sequence="s", positions=None):
    valid = valid or [True] * len(xs)
    positions = positions or list(range(len(xs)))
    return [(sequence, p, {"valid": v, "x": x, "y": y, "theta": t})
            for p, x, y, t, v in zip(positions, xs, ys, thetas, valid, strict=True)]


def test_a_drift_over_periods_is_counted():
    true_x = 3.0 + 2.0 * np.arange(40)          # 0.22 period a frame, 9 periods in all
    true_y = 5.0 - 1.0 * np.arange(40)
    rows = rows_of(list(true_x % PERIOD), list(true_y % PERIOD), [0.2] * 40)
    out = list(unwrap_rows(rows, PERIOD, False))
    assert [r["unwrapped"] for r in out] == [False] + [True] * 39
    assert np.allclose([r["x"] for r in out], true_x)
    assert np.allclose([r["y"] for r in out], true_y)


def test_a_rotation_through_a_quarter_turn_stays_continuous():
    # The angle crosses pi/4, where the measurement's frame jumps a quarter turn.
    thetas = np.linspace(0.6, 1.0, 21)
    measured = [math.remainder(t, math.pi / 2) for t in thetas]
    xs, ys = [], []
    for t, m in zip(thetas, measured, strict=True):
        turns = round((t - m) / (math.pi / 2))
        x, y = quarter_turn(4.0, 2.0, turns, False)
        xs.append(x % PERIOD)
        ys.append(y % PERIOD)
    out = list(unwrap_rows(rows_of(xs, ys, measured), PERIOD, False))
    assert np.allclose([r["theta"] for r in out], measured[0] + (thetas - thetas[0]))
    assert all(r["unwrapped"] for r in out[1:])
    first = out[0]
    assert np.allclose([r["x"] for r in out], first["x"]) and np.allclose(
        [r["y"] for r in out], first["y"])


def test_breaks_restart_the_run():
    xs = [1.0, 2.0, 3.0 + 4.0, 4.0, 5.0, 6.0]   # frame 2 jumps 0.55 period
    out = list(unwrap_rows(rows_of(xs, [0.0] * 6, [0.0] * 6), PERIOD, False))
    assert [r["unwrapped"] for r in out] == [False, True, False, False, True, True]
    # An invalid frame, and a gap in the sequence, also end the run.
    out = list(unwrap_rows(rows_of([1, 2, 3, 4], [0] * 4, [0] * 4,
                                   valid=[True, False, True, True]), PERIOD, False))
    assert [r["unwrapped"] for r in out] == [False, False, False, True]
    out = list(unwrap_rows(rows_of([1, 2, 3], [0] * 3, [0] * 3, positions=[0, 1, 3]),
                           PERIOD, False))
    assert [r["unwrapped"] for r in out] == [False, True, False]
    # Two sequences interleaved keep their own runs.
    rows = rows_of([1, 2], [0, 0], [0, 0], sequence="a") + rows_of([8, 7.5], [0, 0], [0, 0],
                                                                    sequence="b")
    rows = [rows[0], rows[2], rows[1], rows[3]]
    assert [r["unwrapped"] for r in unwrap_rows(rows, PERIOD, False)] == [False] * 2 + [True] * 2
    with pytest.raises(ValueError, match="max_step"):
        UnwrapRule(max_step=0.6)


def test_a_campaign_unwraps_a_drifting_stack(tmp_path):
    # 300 frames drifting 0.15 period a frame along x and 0.05 along y: 45
    # periods along x, measured modulo one, must come back whole.
    n = 300
    step = np.array([0.15, 0.05]) * PERIOD
    start = np.array([5000.3, 6000.7])
    camera = Degradations(white=3000, bit_depth=12, shot_noise=True, read_noise=2.0)
    frames = [render(GRID, Pose(*(start + i * step), 0.1, PERIOD / 8.0), (96, 96), camera,
                     seed=i) for i in range(n)]
    stack = tmp_path / "drift.tif"
    tifffile.imwrite(stack, np.array(frames))
    rows = []
    summary = run_campaign([stack], Detector(GRID), jobs=1, on_row=rows.append)
    assert summary.valid == n
    assert [r["unwrapped"] for r in rows] == [False] + [True] * (n - 1)
    assert all(r["absolute"] is False for r in rows)
    xs = np.array([r["x"] for r in rows])
    ys = np.array([r["y"] for r in rows])
    truth = start + np.arange(n)[:, None] * step
    # Relative to the first frame, to a few thousandths of a period: no jump.
    assert np.abs((xs - xs[0]) - (truth[:, 0] - truth[0, 0])).max() < 0.02 * PERIOD
    assert np.abs((ys - ys[0]) - (truth[:, 1] - truth[0, 1])).max() < 0.02 * PERIOD
    assert xs[-1] - xs[0] > 40 * PERIOD

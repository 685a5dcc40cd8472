"""The decision margin is a log-odds: on a small occlusion run, no margin bin has
more wrong best places than its margin claims; and the check itself can fail."""

import math

import pytest

from phasepose.experiments import run
from phasepose.experiments.calibration import (chance_of_so_few, claimed_rate, directions,
                                               is_calibrated, margin_table, placements)
from phasepose.experiments.runner import read_rows


def test_claimed_rate_is_the_log_odds():
    assert claimed_rate(0.0) == 0.5
    assert claimed_rate(12.0) == pytest.approx(1 / (1 + math.exp(12)))
    assert claimed_rate(12.0) < 1e-5 < claimed_rate(11.0)


def test_chance_of_so_few_and_the_directions_read_back():
    # 0 wrong of 110 where 12 % are allowed: 0.88 ** 110.
    assert chance_of_so_few(0, 110, 0.12) == pytest.approx(0.88 ** 110)
    assert chance_of_so_few(3, 10, 0.5) == pytest.approx(176 / 1024)
    assert claimed_rate(800.0) == 0.0 and claimed_rate(-800.0) == 1.0
    rows = [{"direction_odds": 40.0, "direction_right": 1},
            {"direction_odds": 13.0, "direction_right": 0},
            {"direction_odds": math.nan, "direction_right": -1}, {}]
    assert directions(rows) == [(40.0, False), (13.0, True)]
    assert not is_calibrated(margin_table(directions(rows)))


def test_a_margin_that_overstates_its_odds_is_not_calibrated():
    # 1 wrong place in 100 at 6 to 9 nats: the margin claims at most 0.25 %.
    samples = [(7.0, i == 0) for i in range(100)] + [(30.0, False)] * 50
    table = margin_table(samples)
    assert not is_calibrated(table)
    row = next(b for b in table if b["lo"] == 6.0)
    assert row["axes"] == 100 and row["wrong"] == 1 and row["rate"] == 0.01
    # Wrong places at 1 to 2 nats within the claim (27 %); under 1 nat,
    # near a tie of several places, no claim is made.
    assert is_calibrated(margin_table([(1.5, True)] + [(1.5, False)] * 3))
    assert is_calibrated(margin_table([(0.5, True)] * 3))


def test_margin_calibration_on_a_small_occlusion_run(tmp_path):
    """Six trials of the occlusion experiment at 320 px on the paper's scene
    (8 px per period, 21 levels each): every axis of every image whose run
    was placed, set against the unoccluded image of its trial."""
    run("occlusion", trials=6, seed=11, size=320, out=tmp_path, workers=1, progress=False)
    rows = read_rows(tmp_path / "occlusion.csv")
    samples = placements(rows, "occlusion")
    table = margin_table(samples)
    assert is_calibrated(table), table
    assert is_calibrated(margin_table(directions(rows)))
    # The check has something to bite on: placements below the decision
    # rule and right ones above it.  (Wrong best places below it are rare
    # now: none in this run since the undecided lines weigh in the margin;
    # that the check fails on them is the test above.)
    low = [w for m, w in samples if m < 12.0]
    assert len(low) >= 20
    high = [w for m, w in samples if m >= 12.0]
    assert len(high) >= 100 and not any(high)
    # And the decoder does not get there by refusing: most images up to 40 %
    # covered are right.
    easy = [r for r in rows if r["fraction_requested"] <= 0.4]
    assert sum(r["right"] for r in easy) >= 0.9 * len(easy)
    assert not any(r["wrong_valid"] for r in rows)

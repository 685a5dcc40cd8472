"""Lattices that end inside the field of view: refused, or measured within their stated uncertainty.

A grid's edge or an occluder distorts the band-passed lobes over the
filter's support; the fit used to take those samples and state an
uncertainty 100 times too small (``docs/DECODER.md``, "Edges and occluders").
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from phasepose import Detector, Pose, render, stages
from phasepose.config import DetectorConfig
from phasepose.experiments.common import NOMINAL, TARGET, random_pose, scene, trial_rng
from phasepose.io import read_image, write_image
from phasepose.periodic import PeriodicTarget

PERIOD = 9.0
#: The CLI's default periodic target: 100 x 100 dots, 900 units across.
SMALL_GRID = PeriodicTarget(PERIOD, n_rows=100, n_cols=100)


def ratios(m, pose, period=None):
    """Errors over stated uncertainties of x, y and theta (x, y modulo ``period``)."""
    ex, ey = m.x - pose.x, m.y - pose.y
    et = math.remainder(m.theta - pose.theta, 2 * math.pi)
    if period is not None:
        ex, ey = math.remainder(ex, period), math.remainder(ey, period)
    u = m.uncertainty
    return ex / u.x, ey / u.y, et / u.theta


def test_a_grid_whose_edge_crosses_the_field_is_measured_within_its_uncertainty(tmp_path):
    # The reproduction: the default 100 x 100 grid with the image centre
    # 3 units inside its corner, three quarters of the field without dots,
    # through a 16-bit PNG as the CLI reads it.  It was measured 0.039 px
    # off in x with u_x = 3.4e-4 (100 sigma), theta 32 sigma off.
    pose = Pose(x=3.0, y=4.0, theta=0.1, pixel_size=0.9)
    path = tmp_path / "g.png"
    write_image(path, render(SMALL_GRID, pose, (512, 512)))
    m = Detector(SMALL_GRID).measure(read_image(path))
    assert m.valid, m.reason
    assert all(abs(r) <= 3 for r in ratios(m, pose, PERIOD)), ratios(m, pose, PERIOD)
    # ... and the uncertainty is not blown up to say nothing: x within a
    # fiftieth of a period, theta within 1e-4 rad.
    assert m.uncertainty.x < PERIOD / 50 and m.uncertainty.theta < 1e-4


@pytest.mark.parametrize("t", [3.0, -46.1, -184.3])
def test_a_grid_seen_mostly_outside_is_refused_or_honest(t):
    # 256 pixels (t = 3: theta was 7.7e-4 rad off, valid), and 512 pixels
    # with only a corner of the grid in view (t = -184: 0.4 period off, valid).
    size = 256 if t > -100 else 512
    pose = Pose(x=t, y=t + 1.0, theta=0.1, pixel_size=0.9)
    m = Detector(SMALL_GRID).measure(render(SMALL_GRID, pose, (size, size)))
    if m.valid:
        assert all(abs(r) <= 3 for r in ratios(m, pose, PERIOD)), ratios(m, pose, PERIOD)
    else:
        assert "away from its edges" in m.reason


def test_a_grid_that_fills_the_field_keeps_its_accuracy():
    pose = Pose(x=453.0, y=454.0, theta=0.1, pixel_size=0.9)
    m = Detector(SMALL_GRID).measure(render(SMALL_GRID, pose, (512, 512)))
    assert m.valid
    assert abs(math.remainder(m.x - pose.x, PERIOD)) / 0.9 < 1e-4
    assert abs(math.remainder(m.y - pose.y, PERIOD)) / 0.9 < 1e-4
    assert abs(m.theta - pose.theta) < 1e-6


@pytest.mark.parametrize("fraction", [0.2, 0.4, 0.6])
def test_an_occluded_coded_image_is_measured_within_its_uncertainty(fraction):
    # The paper scene at 512 pixels, the nominal camera, black discs: the
    # poses of benchmarks/edges.py (seed 2026, trials 0 and 2).
    view = scene("paper")
    for trial in (0, 2):
        rng = trial_rng(2026, trial)
        pose = random_pose(rng, 512, scene_name=view)
        seed = int(rng.integers(2**32))
        deg = replace(NOMINAL, occlusion=fraction, occlusion_radius=view.occlusion_radius)
        m = Detector(TARGET, mirrored=pose.mirrored).measure(
            render(TARGET, pose, (512, 512), deg, seed=seed))
        if m.valid:
            r = ratios(m, pose)
            assert all(abs(v) <= 3.5 for v in r), (trial, r)


def test_the_fit_is_unchanged_without_a_boundary():
    # No hole in the lobes of an image on the lattice: both fits the same
    # to the last bit, so ordinary images keep their figures.
    pose = Pose(x=453.0, y=454.0, theta=0.3, pixel_size=0.9)
    image = render(SMALL_GRID, pose, (256, 256))
    cfg = DetectorConfig()
    lattice = stages.find_lattice(image, cfg.period_range, coded=False)
    fit = stages.fit_phase(lattice, stages.LobeFilters(cfg.bandwidth, 0.5), cfg.phase_model)
    coded = stages.fit_phase(replace(lattice, coded=True),
                             stages.LobeFilters(cfg.bandwidth, 0.5), cfg.phase_model)
    for a, b in zip(fit.planes, coded.planes, strict=True):
        assert a.boundary == 0.0
        assert (a.a, a.b, a.c) == (b.a, b.b, b.c) and np.array_equal(a.cov, b.cov)


def test_a_boundary_is_seen_and_left_out():
    pose = Pose(x=3.0, y=4.0, theta=0.1, pixel_size=0.9)
    image = render(SMALL_GRID, pose, (512, 512))
    cfg = DetectorConfig()
    lattice = stages.find_lattice(image, cfg.period_range, coded=False)
    filters = stages.LobeFilters(cfg.bandwidth, 0.5)
    plain = stages.fit_phase(lattice, filters, cfg.phase_model)
    kept = stages.fit_phase(replace(lattice, coded=True), filters, cfg.phase_model)
    for pl in plain.planes:
        assert 0.1 < pl.boundary < 0.5
    assert stages.lattice_check(plain, cfg.policy) is None
    # Without the samples near the edge, theta is right to 1e-5 rad; with
    # them it was 1.3e-4 off.
    errors = []
    for fit in (plain, kept):
        frame = stages.periodic_frame(fit.planes, 1, False, PERIOD)
        est = stages.estimate_pose(fit.planes, frame, PERIOD, {"x": 0, "y": 0})
        errors.append(abs(math.remainder(est.theta - pose.theta, math.pi / 2)))
    assert errors[0] < 1e-5 < 5e-5 < errors[1], errors

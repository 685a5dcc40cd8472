"""Unit tests of the decoding step (``phasepose.decoding``) on images of known pose.

The phase planes come from the phase step (``phasepose.phase``, tested in
``test_phase_stage.py``); everything this file checks is then known from the
pose alone (SPEC sections 1 and 2): where each lattice point is imaged, which
dots are present, which line of each plane is the corner line of the 3 x 3
cells, and which code bits the coding lines in view carry.  The evidence
model inside ``coding_lines`` (its LLR values) is not pinned here: only its
decisions, and the place they give.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from phasepose import Pose, Target, decoding, phase
from phasepose.model import coverage
from phasepose.sequence import code_bits
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=200, white=3500, bit_depth=12, shot_noise=20000, read_noise=2.0)

CASES = [((256, 320), Pose(40123.4, 60321.9, 0.4, 9.0 / 7.0, False)),
         ((320, 256), Pose(70001.2, 20444.4, -2.6, 9.0 / 6.5, True)),
         ((300, 300), Pose(50000.0, 50000.0, 0.003, 9.0 / 7.3, False)),
         ((288, 288), Pose(9000.0, 101000.0, 1.7, 9.0 / 6.8, True))]


def planes_of(image):
    """The phase step as the detector runs it: peaks, a first lobe for the
    frequency, the lobe there, planes."""
    shape = image.shape
    spec = phase.spectrum(phase.prepare(image)[0])
    peaks = phase.find_lattice_peaks(spec, shape)
    lobes = []
    for f in (peaks.f1, peaks.f2):
        sigma = 0.35 * math.hypot(*f) / 3
        first = phase.lobe(spec, shape, f, sigma, dot_fraction=None, cut=2.0)
        g = np.array(phase.start_gradient(first)) / (2 * np.pi)
        lobes.append(phase.lobe(spec, shape, g, 0.35 * math.hypot(*g) / 3))
    return phase.fit_phase_planes(lobes, model="radial")


class Truth:
    """What the pose says about each plane.

    Plane ``i`` measures target axis ``axis[i]`` (0: x, columns; 1: y, rows)
    with orientation ``sign[i]``: the target line through the points where
    ``Phi_i = 2 pi t`` is ``sign[i] (t - n[i])``.
    """

    def __init__(self, planes, pose: Pose, shape):
        self.pose, self.shape = pose, shape
        k = pose.pixel_size / TARGET.period
        m = -1.0 if pose.mirrored else 1.0
        t = pose.theta
        freqs = (k * np.array([math.cos(t), math.sin(t)]),
                 m * k * np.array([-math.sin(t), math.cos(t)]))
        self.axis, self.sign, self.n = [], [], []
        for pl in planes:
            dots = [abs(float(pl.frequency @ f)) / (k * k) for f in freqs]
            axis = int(np.argmax(dots))
            assert max(dots) > 0.99 and min(dots) < 0.01  # one plane per axis
            sign = int(np.sign(pl.frequency @ freqs[axis]))
            centre = (pose.x, pose.y)[axis] / TARGET.period
            n = (pl.c / (2 * np.pi) - sign * centre)
            assert abs(n - round(n)) < 1e-3
            self.axis.append(axis)
            self.sign.append(sign)
            self.n.append(int(round(n)))
        assert sorted(self.axis) == [0, 1]

    def line(self, i, t):
        """Target line index (column for axis 0, row for axis 1) of phase constant ``t``."""
        return self.sign[i] * (np.asarray(t) - self.n[i])

    def row_col(self, t1, t2):
        lines = [self.line(0, t1), self.line(1, t2)]
        row, col = lines[self.axis.index(1)], lines[self.axis.index(0)]
        assert np.all(row == np.rint(row)) and np.all(col == np.rint(col))
        return np.rint(row).astype(int), np.rint(col).astype(int)


@pytest.fixture(scope="module", params=range(len(CASES)))
def case(request):
    shape, pose = CASES[request.param]
    image = coverage(TARGET, pose, shape)
    planes = planes_of(image)
    return image, planes, Truth(planes, pose, shape)


def test_lattice_points_are_where_the_pose_images_the_dots(case):
    image, (p1, p2), truth = case
    h, w = image.shape
    t1, t2 = np.meshgrid(np.arange(-3, 4) + round(p1.c / (2 * np.pi)),
                         np.arange(-3, 4) + round(p2.c / (2 * np.pi)), indexing="ij")
    du, dv = decoding.lattice_points(p1, p2, t1, t2)
    r, c = truth.row_col(t1, t2)
    u, v = truth.pose.to_image(c * TARGET.period, r * TARGET.period, (h, w))
    # Measured within 2e-3 pixel (the planes' own error, a few 1e-4 rad).
    assert np.abs(du - (u - (w - 1) / 2)).max() < 5e-3
    assert np.abs(dv - (v - (h - 1) / 2)).max() < 5e-3


def test_site_samples_are_high_on_present_dots_and_low_elsewhere(case):
    image, (p1, p2), truth = case
    samples = decoding.sample_sites(image, p1, p2, p1.period)
    assert samples.area == decoding.site_box(p1.period) ** 2
    i1, i2 = np.nonzero(samples.inside)
    assert i1.size > 500
    values = samples.values[i1, i2]
    t1, t2 = samples.t1_lo + i1 / 2, samples.t2_lo + i2 / 2
    assert np.all((i1 + i2) % 2 == 0)                  # lattice points and cell corners only
    assert np.all(np.isnan(samples.values[~samples.inside]))
    point = (i1 % 2 == 0)                               # both integer: a lattice point
    r, c = truth.row_col(np.rint(t1[point]), np.rint(t2[point]))
    present = TARGET.dot_present(r, c)
    # The box (a third of a period, at the nearest pixel) lies inside the dot
    # (half a period) but for a corner of a turned dot's: measured 0.951 to 1 on
    # present dots, 0 on absent ones and on cell corners.
    assert np.all(values[point][present] > 0.9)
    assert np.all(values[point][~present] < 0.05)
    assert np.count_nonzero(~present) > 50
    assert np.all(values[~point] < 0.05)               # cell corners: background


@pytest.mark.parametrize("polarity", [1, -1])
def test_thumbnails_global_cell_and_coding_lines_match_the_pose(case, polarity):
    image, (p1, p2), truth = case
    if polarity < 0:
        # Dark dots on a bright background: the fundamental is negated, so
        # the planes are half a turn on, and the dots sit at half-integer
        # phase constants of them; thumbnail k of the dark polarity is then
        # the phase constant k of the bright planes.
        image = 1.0 - image
        for got in planes_of(image):
            for bright in (p1, p2):
                cos = float(got.frequency @ bright.frequency) / math.hypot(*bright.frequency) ** 2
                if abs(cos) > 0.99:  # the same axis, the same way (1) or the other (-1)
                    want = np.sign(cos) * bright.c + np.pi
                    assert abs(math.remainder(got.c - want, 2 * np.pi)) < 1e-3
        p1, p2 = (replace(pl, c=pl.c + np.pi) for pl in (p1, p2))
    samples = decoding.sample_sites(image, p1, p2, p1.period)
    th = decoding.thumbnails(samples, polarity)
    # Thumbnails: a dot-site mean of 1 on present dots, 0 on absent ones, background 0
    # (as the site samples above).
    k1, k2 = np.meshgrid(th.k1, th.k2, indexing="ij")
    r, c = truth.row_col(k1, k2)
    seen = th.n_fg > 0
    present = TARGET.dot_present(r, c)
    level = th.mean_fg if polarity > 0 else 1 + th.mean_fg   # dots are the maxima
    assert np.all(np.abs(level[seen & present] - 1) < 0.1)
    assert np.all(np.abs(level[seen & ~present]) < 0.05)
    both = seen & (th.n_bg == 4 * samples.area)
    background = th.mean_bg if polarity > 0 else 1 + th.mean_bg
    assert np.all(np.abs(background[both]) < 0.05)
    # The global cell: corner line and direction of each plane.
    sync = decoding.global_cell(th)
    assert sync.score > 0.9 and sync.margin > 0.3    # measured 0.957 and 0.42 at least
    for i in (0, 1):
        assert sync.sign[i] == truth.sign[i]
        ks = th.k1 if i == 0 else th.k2
        np.testing.assert_array_equal(sync.site(i, ks), truth.line(i, ks) % 3)
    # Coding lines: the bits of the code at their place.
    lines = decoding.coding_lines(th, sync)[:2]
    for i, ln in enumerate(lines):
        code_index = (truth.line(i, ln.k) - 1) / 3
        assert np.all(code_index == np.round(code_index))
        code_index = code_index.astype(int)
        assert np.all(np.diff(code_index) == 1)          # groups in target order
        np.testing.assert_array_equal(code_index - ln.groups, code_index[0] - ln.groups[0])
        assert np.count_nonzero(ln.decided) >= TARGET.bits + 1
        np.testing.assert_array_equal(ln.bits[ln.decided],
                                      code_bits(TARGET.bits)[code_index[ln.decided]])
        # Coding ratios: 0 or 1 (measured within 0.012).
        # A line decided from its local references may have no coding ratio of the
        # paper's (eq. 16: NaN where its cell references are cut by the border).
        ratio_known = ln.decided & np.isfinite(ln.ratio)
        assert np.count_nonzero(ratio_known) >= TARGET.bits
        assert np.all(np.abs(ln.ratio[ratio_known] - ln.bits[ratio_known]) < 0.05)
        match = ln.locate(TARGET.bits)
        assert match.start == code_index[0] and match.disagreements == 0


@pytest.mark.parametrize("k", range(len(CASES)))
def test_decisions_survive_camera_noise(k):
    """The same on a noisy 12-bit image: every decided bit right, at its place."""
    shape, pose = CASES[k]
    image = render(TARGET, pose, shape, CAMERA, seed=k)
    planes = planes_of(image)
    truth = Truth(planes, pose, shape)
    th = decoding.thumbnails(decoding.sample_sites(image, *planes, planes[0].period))
    sync = decoding.global_cell(th)
    assert tuple(sync.sign) == tuple(truth.sign)
    for i, ln in enumerate(decoding.coding_lines(th, sync)[:2]):
        code_index = ((truth.line(i, ln.k) - 1) // 3).astype(int)
        np.testing.assert_array_equal(ln.bits[ln.decided],
                                      code_bits(TARGET.bits)[code_index[ln.decided]])
        assert ln.locate(TARGET.bits).start == code_index[0]


def test_no_cell_without_contrast():
    """A blank image at the planes of a lattice: no global cell to synchronise on."""
    shape, pose = CASES[0]
    p1, p2 = planes_of(coverage(TARGET, pose, shape))
    th = decoding.thumbnails(decoding.sample_sites(np.full(shape, 0.5), p1, p2, p1.period))
    assert decoding.global_cell(th) is None


@pytest.mark.parametrize("k", range(len(CASES)))
def test_reversed_contrast_is_refused(k):
    """Behind a disc blur beyond its first transfer zero (radius 0.8 period) the
    lattice's contrast is reversed: the always-missing corners read brighter
    than their background and the synchronisation is refused, while the same
    pose sharp or blurred short of the zero passes the check."""
    shape, pose = CASES[k]
    ppp = TARGET.period / pose.pixel_size
    reasons = {}
    for radius in (0.0, 0.5, 0.8):
        camera = replace(CAMERA, blur_radius=radius * ppp) if radius else CAMERA
        image = render(TARGET, pose, shape, camera, seed=k)
        planes = planes_of(image)
        th = decoding.thumbnails(decoding.sample_sites(image, *planes, planes[0].period))
        sync = decoding.global_cell(th)
        ratio, z = decoding.corner_contrast(th, sync)
        reasons[radius] = (decoding.reversed_contrast(th, sync), ratio, z)
    assert reasons[0.0][0] is None and reasons[0.5][0] is None
    assert reasons[0.5][1] < 0.0  # blur darkens the absent corner against its background
    why, ratio, z = reasons[0.8]
    assert ratio > 0.1 and z > decoding.REVERSED_CORNER_Z
    assert "reversed contrast" in why


def test_a_dark_line_gains_its_bonus_only_when_dark_all_along():
    """DARK_LINE_BONUS goes to a line whose dots all read dark and sum to at
    least DARK_LINE_FROM nats for 0; a line with one lit dot, or a weak
    one, keeps the plain sum."""
    dots = np.array([[[-1.5, -1.5]], [[-1.5, 3.0]], [[-0.5, -0.5]]])  # [line, cell, dot]
    n = np.ones_like(dots)
    ref = np.ones((3, 1))
    ln = decoding._axis_lines(np.zeros_like(dots), n, dots, ref, 0 * ref, 0, 1, 0)
    np.testing.assert_allclose(ln.llr, [-3.0 - decoding.DARK_LINE_BONUS, 1.5, -1.0])


def test_noise_against_the_lit_level():
    """DotEvidence.noisy from MAX_NOISE_TO_LIT; a detector reading an image whose
    dots hardly stand out of the noise places no run (and says why)."""
    from phasepose.detector import Detector
    from phasepose.experiments.common import TARGET as PAPER_TARGET
    from phasepose.experiments.common import random_pose, trial_rng

    grid = np.zeros((2, 2))
    limit = decoding.MAX_NOISE_TO_LIT

    def evidence(sigma, lit):
        return decoding.DotEvidence(grid, grid, grid, grid, grid, sigma, lit)

    assert evidence(0.9 * limit, 1.0).noisy is False
    assert evidence(limit, 1.0).noisy and evidence(1.0, 0.0).noisy
    pose = random_pose(trial_rng(3, 0), 384)
    image = render(PAPER_TARGET, pose, (384, 384),
                   Degradations(black=0.0, white=3754.0, bit_depth=16, read_noise=12000.0),
                   seed=0)
    m = Detector(PAPER_TARGET, mirrored=pose.mirrored).measure(image)
    assert not m.valid and "hardly above the noise" in m.reason
    assert all(code.margin is None and code.start is None for code in m.bits)


@pytest.mark.parametrize("whole", [0, 10**9])
@pytest.mark.parametrize("theta", [0.0, 1e-13, math.pi / 2, math.pi / 4, -2.9, 0.7])
def test_every_site_in_view_is_sampled_and_none_beyond(theta, whole, monkeypatch):
    # Against every point of the half-grid solved for on its own: the sites
    # sampled are those whose box lies in the image, at any angle (along
    # the pixel axes the rows of the half-grid are flat), with distortion;
    # the half-grid's rows as intervals (larger images) or tested whole.
    monkeypatch.setattr(decoding, "_WHOLE_HALF_GRID", whole)
    rng = np.random.default_rng(7)
    h, w = 150, 230
    g = 2 * math.pi / 7.3
    common = dict(cov=np.zeros((3, 3)), rms=0.0, amplitude=1.0, samples=1, radial=2e-3,
                  half_size=(w / 2, h / 2))
    p1 = phase.PhasePlane(g * math.cos(theta), g * math.sin(theta), 3.1, **common)
    p2 = phase.PhasePlane(-g * math.sin(theta), g * math.cos(theta), -40.2, **common)
    image = rng.integers(0, 4096, (h, w)).astype(np.uint16)
    samples = decoding.sample_sites(image, p1, p2, 7.3)
    box = decoding.site_box(7.3)
    n1, n2 = samples.values.shape
    i1, i2 = np.meshgrid(np.arange(n1), np.arange(n2), indexing="ij")
    du, dv = decoding.lattice_points(p1, p2, samples.t1_lo + i1 / 2, samples.t2_lo + i2 / 2)
    u, v = du + (w - 1) / 2 - (box - 1) / 2, dv + (h - 1) / 2 - (box - 1) / 2
    u0, v0 = np.rint(u).astype(int), np.rint(v).astype(int)
    fits = (u0 >= 0) & (u0 <= w - box) & (v0 >= 0) & (v0 <= h - box) & ((i1 + i2) % 2 == 0)
    # The sampling solves for the points to 0.01 pixel: a point that close
    # to halfway between two pixels may take either.
    sure = (np.abs(u - u0) < 0.49) & (np.abs(v - v0) < 0.49)
    assert fits.sum() > 500 and fits.sum() < 0.5 * n1 * n2 and sure.mean() > 0.9
    np.testing.assert_array_equal(samples.inside[sure], fits[sure])
    both = fits & sure
    sums = [image[y:y + box, x:x + box].sum() for x, y in zip(u0[both], v0[both], strict=True)]
    np.testing.assert_allclose(samples.values[both], np.array(sums) / box**2, rtol=1e-12)


# Poses whose view of the target's x axis holds mostly 1s: the code starts with
# its run of 12 ones, and the 13 groups in view at 8 px per period (320 px)
# are centred 8 groups past it, so 12 or 13 of their coding lines code 1.
# The coding lines then read almost as bright as the always-present ones, and
# the global cell's second synchronisation (the x direction flipped, which
# swaps the two) comes within 0.09 to 0.14 of the best (main's decoder refused
# them as "the global cell is ambiguous").
MOSTLY_ONES = [Pose((3 * (6 + g) + 1.5) * 9.0, 40000.0, theta, 9.0 / 8.0, False)
               for g, theta in ((1, 0.3), (2, 0.3), (2, 2.0))]


@pytest.mark.parametrize("pose", MOSTLY_ONES)
def test_the_code_decides_a_direction_the_cell_leaves_open(pose):
    """The direction of an axis whose coding lines in view are mostly 1s is
    read from the code (both directions read and placed, their likelihoods
    compared): the image decodes right, with the direction of the pose."""
    from phasepose.detector import Detector

    image = render(TARGET, pose, (320, 320), CAMERA, seed=1)
    m = Detector(TARGET).measure(image, keep_steps=True)
    cell = m.stages.sync.cell
    opened = decoding.global_cell(m.stages.sync.thumbnails)
    assert opened.margin < 0.15 and len(opened.open_directions(0.15)) == 1
    assert m.valid, m.reason
    assert abs(m.x - pose.x) < 0.25 * TARGET.period and abs(m.y - pose.y) < 0.25 * TARGET.period
    truth = Truth(m.stages.phase.planes, pose, image.shape)
    assert tuple(cell.sign) == tuple(truth.sign)
    # The occlusion experiment's truth of the directions (its direction_right column).
    from phasepose.experiments.occlusion import direction_fields, true_signs
    assert true_signs(m.stages.phase.planes, pose) == tuple(truth.sign)
    assert direction_fields(m, pose)["direction_right"] == 1
    (axis,) = m.stages.codes.direction_odds
    assert m.stages.codes.direction_odds[axis] >= 12.0   # measured 232 to 598


def _wrong_direction_cases():
    """(image, sync, planes, truth) of the poses above and of CASES with noise."""
    from phasepose.detector import Detector

    out = []
    for shape, pose in [((320, 320), p) for p in MOSTLY_ONES] + CASES:
        image = render(TARGET, pose, shape, CAMERA, seed=2)
        m = Detector(TARGET, mirrored=pose.mirrored).measure(image, keep_steps=True)
        assert m.valid, m.reason
        out.append((m, pose))
    return out


def test_a_wrong_direction_never_gives_a_valid_position():
    """With either axis's direction flipped, the lines are read wrong: taken as
    certain, that axis is never placed; left open beside the right one, the
    code goes back to the right one."""
    from phasepose import IntegrityPolicy, stages

    policy = IntegrityPolicy()
    cases = _wrong_direction_cases()
    for m, pose in cases:
        st = m.stages
        good = st.sync.cell
        for axis in (0, 1):
            sign = list(good.sign)
            sign[axis] = -sign[axis]
            bad = good.with_sign(tuple(sign))
            sure = replace(bad, margin=1.0)
            codes = stages.read_codes(replace(st.sync, cell=sure), st.phase, TARGET,
                                      pose.mirrored, policy)
            name = "x" if codes.frame.x_axis == axis else "y"
            assert codes.reasons and codes.offsets[name] is None
            # The wrong one as the best, the right one 0.01 behind.
            i = decoding._SYNCS.index((bad.corner, bad.sign))
            scores = good.scores.copy()
            scores[i] = good.score + 0.01
            leading = replace(bad, score=good.score + 0.01, margin=0.01, scores=scores)
            assert axis in leading.open_directions(policy.min_cell_margin)
            codes = stages.read_codes(replace(st.sync, cell=leading), st.phase, TARGET,
                                      pose.mirrored, policy)
            assert codes.cell.sign == good.sign and not codes.reasons
            assert codes.offsets == st.codes.offsets
    assert len(cases) == len(MOSTLY_ONES) + len(CASES)


def test_open_directions_of_a_cell():
    """open_directions: () with a clear margin, the axes in doubt when every
    close synchronisation shares the corner, None when one has another corner."""
    cell = np.array([[0.0, 0.5, 1.0], [0.5, 0.25, 0.5], [1.0, 0.5, 1.0]])
    scores = np.zeros(36)
    best = decoding._SYNCS.index(((0, 0), (1, 1)))
    scores[best] = 0.9
    gc = decoding.GlobalCell(cell, (0, 0), (1, 1), 0.9, 0.5, scores)
    assert gc.open_directions(0.15) == ()
    flip = decoding._SYNCS.index(((0, 0), (1, -1)))
    scores[flip] = 0.8
    gc = replace(gc, margin=0.1)
    assert gc.open_directions(0.15) == (1,)
    flipped = gc.with_sign((1, -1))
    assert flipped.score == 0.8 and flipped.margin == pytest.approx(-0.1)
    scores[decoding._SYNCS.index(((1, 0), (1, 1)))] = 0.78
    assert gc.open_directions(0.15) is None
    assert replace(gc, scores=None).open_directions(0.15) is None

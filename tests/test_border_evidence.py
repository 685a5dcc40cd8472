"""Coding dots at the image's border (``decoding.dot_evidence``) on rendered images.

A coding dot near the border has some of its references out of the image.
Those say nothing: a dot whose references in view are all lit must get the
evidence of a dot among lit references, not that of a dot next to a dark
one, with the rims read or not.
"""

import numpy as np
import pytest
from scipy import ndimage

from phasepose import Detector, Pose, Target, decoding
from phasepose.experiments import hidden_table
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True, read_noise=1.0)
PERIOD_PX = 20.0
POSE = Pose(52345.6, 47890.1, 0.37, TARGET.period / PERIOD_PX, False)
SIZE = 400


def _evidence(image):
    m = Detector(TARGET).measure(image, keep_steps=True)
    assert m.stages.codes is not None, m.reason
    return m.stages, m.stages.codes.references["evidence"]


def _rings(st, ev):
    """Per site: coding, absent, and the inner/outer references in view and lit."""
    th, cell = st.sync.thumbnails, st.sync.cell
    a = cell.site(0, th.k1)[:, None]
    b = cell.site(1, th.k2)[None, :]
    seen = np.isfinite(th.mean_fg - th.mean_bg)
    ref = ((a != 1) & (b != 1) & ((a == 2) | (b == 2)) & seen).astype(float)
    lit = ref * (ev.p_lit > 0.9)
    count = {name: (ndimage.correlate(ref, ring, mode="constant"),
                    ndimage.correlate(lit, ring, mode="constant"))
             for name, ring in (("inner", decoding._INNER_RING),
                                ("outer", decoding._OUTER_RING))}
    coding = seen & ((a == 1) | (b == 1))
    # An absent coding dot reads dark against its lit level.
    absent = coding & (ev.contrast < 0.3 * ev.lit)
    return coding, absent, count


def _border_and_inside(coding, count, within):
    (n_in, lit_in), (n_out, lit_out) = count["inner"], count["outer"]
    all_lit = within & (lit_in == n_in) & (lit_out == n_out) & (n_out >= 3)
    border = coding & all_lit & (n_in == 2)
    inside = coding & all_lit & (n_in == 3) & (n_out == 5)
    return border, inside


@pytest.fixture(scope="module")
def clean():
    return _evidence(render(TARGET, POSE, (SIZE, SIZE), CAMERA, seed=3))


def test_a_dot_at_the_border_among_lit_references_reads_as_one_inside(clean):
    st, ev = clean
    assert ev.intact is None  # not occluded: the model without rims
    coding, absent, count = _rings(st, ev)
    border, inside = _border_and_inside(coding, count, np.ones_like(coding))
    assert border.sum() >= 4 and inside.sum() >= 50
    # The chance of being hidden is about that of a dot among lit references
    # (the table's first row, twice: measured on the masks), far from that of
    # one with a dark inner reference.
    first, second = decoding.HIDDEN_GIVEN_REFERENCES[:2]
    assert np.median(ev.hidden[inside]) == pytest.approx(first[0])
    assert np.median(ev.hidden[border]) <= 2.5 * first[0]
    assert ev.hidden[border].max() < 0.5 * second[0]
    # An absent dot there is nearly as confident a 0 as one inside the image.
    dark_border, dark_inside = border & absent, inside & absent
    assert dark_border.sum() >= 2 and dark_inside.sum() >= 20
    assert np.median(ev.llr[dark_border]) < np.median(ev.llr[dark_inside]) + 0.8
    assert ev.llr[dark_border].max() < np.log(second[0]) - 1.0


def test_a_dot_at_the_border_among_intact_rims_reads_as_one_inside():
    image = render(TARGET, POSE, (SIZE, SIZE), CAMERA, seed=3)
    image[:, :SIZE // 4] = 0  # occluded enough for the rims to be read
    st, ev = _evidence(image)
    assert ev.intact is not None and ev.rim_sharpness >= decoding.RIM_SHARP
    coding, absent, count = _rings(st, ev)
    # Away from the black quarter: the other three sides of the image.
    th = st.sync.thumbnails
    shift = 0.0 if st.sync.polarity > 0 else 0.5
    du, _ = decoding.lattice_points(*st.phase.planes, th.k1[:, None] + shift,
                                    th.k2[None, :] + shift)
    clear = du + (SIZE - 1) / 2 > SIZE // 4 + 3 * PERIOD_PX
    border, inside = _border_and_inside(coding, count, clear)
    border &= ev.intact >= 1.9
    inside &= ev.intact >= 2.9
    assert border.sum() >= 4 and inside.sum() >= 20
    # The rims' intact row, not their clipped one (about 0.34).
    clipped = min(min(block[1]) for block in decoding.HIDDEN_GIVEN_RIMS)
    assert np.median(ev.hidden[border]) < 0.1 * clipped
    assert np.median(ev.hidden[border]) <= 2.5 * np.median(ev.hidden[inside])


def test_the_masks_count_dots_at_the_border_and_inside():
    clear = hidden_table.measure_border(0.0, size=256, masks=2)
    assert clear["border"][0] > 20 and clear["inside"][0] > 100
    assert clear["border"][1] == 0 and clear["inside"][1] == 0
    # Half covered: fewer dots with all their references visible.
    covered = hidden_table.measure_border(0.5, size=256, masks=2)
    assert 0 < covered["border"][0] < clear["border"][0]
    assert 0 < covered["inside"][0] < clear["inside"][0]
    # All covered: none.
    assert hidden_table.measure_border(1.0, size=256, masks=1) == {"border": (0, 0),
                                                                   "inside": (0, 0)}

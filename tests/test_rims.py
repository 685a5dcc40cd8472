"""The references' rims (``decoding.sample_rims``, ``decoding.rim_states``) on rendered dots.

A reference dot clipped by a disc of known place must read clipped on the
side the disc crosses and intact elsewhere; intact dots must read intact;
and a dark coding dot must be a stronger 0 among intact references than
among clipped ones.  Under a blur that merges the rims the evidence falls
back to the model without rims.
"""

import math

import numpy as np
import pytest

from phasepose import Detector, Pose, Target, decoding
from phasepose.simulator import Degradations, render

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True, read_noise=1.0)
PERIOD_PX = 20.0
POSE = Pose(52345.6, 47890.1, 0.37, TARGET.period / PERIOD_PX, False)
SIZE = 400


def _stages(image):
    m = Detector(TARGET).measure(image, keep_steps=True)
    assert m.stages.codes is not None, m.reason
    return m


def _layout(st):
    th, cell = st.sync.thumbnails, st.sync.cell
    a = cell.site(0, th.k1)[:, None]
    b = cell.site(1, th.k2)[None, :]
    seen = np.isfinite(th.mean_fg - th.mean_bg)
    ref = (a != 1) & (b != 1) & ((a == 2) | (b == 2)) & seen
    return th, cell, a, b, seen, ref


def _pixel(st, i, j):
    """Pixel (u, v) of thumbnail site (i, j)."""
    th = st.sync.thumbnails
    shift = 0.0 if st.sync.polarity > 0 else 0.5
    du, dv = decoding.lattice_points(*st.phase.planes, th.k1[i] + shift, th.k2[j] + shift)
    return float(du) + (SIZE - 1) / 2, float(dv) + (SIZE - 1) / 2


def _direction(st, i, j, step):
    """Unit pixel vector from site (i, j) one lattice step ``step`` away."""
    u0, v0 = _pixel(st, i, j)
    u1, v1 = _pixel(st, i + step[0], j + step[1])
    d = np.array([u1 - u0, v1 - v0])
    return d / np.hypot(*d)


def _clip(image, centre, direction, depth):
    """The image with a black disc of radius 1.2 periods whose edge enters the
    dot at ``centre`` from ``direction`` by ``depth`` pixels."""
    radius, dot = 1.2 * PERIOD_PX, PERIOD_PX / 4
    c = np.asarray(centre) + direction * (radius + dot - depth)
    v, u = np.mgrid[:SIZE, :SIZE]
    out = image.copy()
    out[(u - c[0]) ** 2 + (v - c[1]) ** 2 <= radius**2] = 0
    return out


def _bite(image, centre, direction, depth):
    """The image with the dot at ``centre`` cut by a straight dark edge ``depth``
    pixels into it from ``direction`` (an occluder's edge, reaching no further
    than the dot's own neighbourhood)."""
    v, u = np.mgrid[:SIZE, :SIZE]
    du, dv = u - centre[0], v - centre[1]
    along = du * direction[0] + dv * direction[1]
    out = image.copy()
    out[(along > PERIOD_PX / 4 - depth) & (np.hypot(du, dv) < 0.4 * PERIOD_PX)] = 0
    return out


def _interior_site(th, want, margin=5):
    i, j = np.nonzero(want)
    mid = np.array(th.mean_fg.shape) / 2
    k = np.argmin(np.hypot(i - mid[0], j - mid[1]))
    assert margin <= i[k] < want.shape[0] - margin and margin <= j[k] < want.shape[1] - margin
    return int(i[k]), int(j[k])


def _occluded(image):
    """The image with its left quarter black: the rims are read from
    :data:`decoding.RIM_FROM` of the references dark."""
    out = image.copy()
    out[:, :SIZE // 4] = 0
    return out


@pytest.fixture(scope="module")
def clean():
    image = _occluded(render(TARGET, POSE, (SIZE, SIZE), CAMERA, seed=3))
    return image, _stages(image)


def test_intact_dots_read_intact_and_a_clipped_one_clipped_on_its_side(clean):
    image, m = clean
    st = m.stages
    th, cell, a, b, seen, ref = _layout(st)
    ev = st.codes.references["evidence"]
    src = decoding.RimSource(image, *st.phase.planes, st.phase.period_px, st.sync.polarity)
    states, sharp = decoding.rim_states(th, ref, ev.lit, ev.p_lit, src)
    grid = states.grid()
    assert sharp >= decoding.RIM_SHARP
    # Every lit reference well inside the image reads intact on all sides.
    inside = np.zeros_like(ref)
    inside[2:-2, 2:-2] = True
    lit = ref & inside & (ev.p_lit > 0.9)
    # Away from the dark quarter's edge (whose dots it clips).
    shift = 0.0 if st.sync.polarity > 0 else 0.5
    du, _ = decoding.lattice_points(*st.phase.planes, th.k1[:, None] + shift,
                                    th.k2[None, :] + shift)
    lit &= du + (SIZE - 1) / 2 > SIZE // 4 + PERIOD_PX
    assert lit.sum() > 80
    assert (grid[lit] > 0.9).mean() > 0.98
    # Clip one reference by 2 pixels (of its 5-pixel radius) from direction 0.
    i, j = _interior_site(th, ref & inside)
    d = _direction(st, i, j, decoding._RIM_STEPS[0])
    clipped = _clip(image, _pixel(st, i, j), d, 2.0)
    src = decoding.RimSource(clipped, *st.phase.planes, st.phase.period_px, st.sync.polarity)
    grid = decoding.rim_states(th, ref, ev.lit, ev.p_lit, src)[0].grid()
    state = grid[i, j] > 0.5
    # Directions 7, 0, 1 face the disc; 3, 4, 5 face away from it.
    assert not state[[7, 0, 1]].any(), state
    assert state[[3, 4, 5]].all(), state
    # A clip of a fifth of a pixel is no clip.
    barely = _clip(image, _pixel(st, i, j), d, -1.0)
    src = decoding.RimSource(barely, *st.phase.planes, st.phase.period_px, st.sync.polarity)
    grid = decoding.rim_states(th, ref, ev.lit, ev.p_lit, src)[0].grid()
    assert (grid[i, j] > 0.5).all()


def test_a_dark_dot_among_intact_references_is_a_stronger_zero_than_among_clipped_ones(clean):
    image, m = clean
    st = m.stages
    th, cell, a, b, seen, ref = _layout(st)
    ev = st.codes.references["evidence"]
    # An absent (dark) coding dot of an axis-1 coding line, inside the image.
    dark = (a == 1) & (b != 1) & seen & (ev.llr < -2)
    inside = np.zeros_like(dark)
    inside[3:-3, 3:-3] = True
    i, j = _interior_site(th, dark & inside)
    base = decoding.dot_evidence(th, cell)  # no rims: the model without them
    intact = decoding.dot_evidence(th, cell, decoding.RimSource(
        image, *st.phase.planes, st.phase.period_px, st.sync.polarity))
    assert intact.intact is not None and intact.intact[i, j] > 2.9
    assert intact.llr[i, j] < base.llr[i, j] - 0.5  # stronger than without rims
    # Clip its axial inner reference on the side facing it, not the dot itself.
    for step in decoding._RIM_STEPS:
        r = (i + step[0], j + step[1])
        if ref[r] and step[1] == 0:
            break
    d = _direction(st, *r, -step)
    clipped = _bite(image, _pixel(st, *r), d, 2.0)
    u, v = _pixel(st, i, j)
    assert clipped[int(round(v)), int(round(u))] == image[int(round(v)), int(round(u))]
    weak = decoding.dot_evidence(th, cell, decoding.RimSource(
        clipped, *st.phase.planes, st.phase.period_px, st.sync.polarity))
    assert weak.intact[i, j] < 2.1
    assert weak.llr[i, j] > intact.llr[i, j] + 1.0  # a weaker 0
    assert weak.llr[i, j] < 0  # still a 0


def test_the_rims_are_read_only_in_occluded_images():
    image = render(TARGET, POSE, (SIZE, SIZE), CAMERA, seed=3)
    ev = _stages(image).stages.codes.references["evidence"]
    assert ev.intact is None and math.isnan(ev.rim_sharpness)
    ev = _stages(_occluded(image)).stages.codes.references["evidence"]
    assert ev.intact is not None and ev.rim_sharpness >= decoding.RIM_SHARP


def test_blurred_rims_fall_back_to_the_model_without_rims():
    P = PERIOD_PX
    image = _occluded(render(TARGET, POSE, (SIZE, SIZE),
                             Degradations(black=0, white=3754, bit_depth=12, shot_noise=True,
                                          read_noise=1.0, blur_sigma=0.3 * P), seed=4))
    st = _stages(image).stages
    ev = st.codes.references["evidence"]
    assert ev.rim_sharpness < decoding.RIM_SHARP and ev.intact is None
    base = decoding.dot_evidence(st.sync.thumbnails, st.sync.cell)
    np.testing.assert_array_equal(np.isnan(ev.llr), np.isnan(base.llr))
    ok = np.isfinite(ev.llr)
    np.testing.assert_array_equal(ev.llr[ok], base.llr[ok])
    assert math.isfinite(ev.rim_sharpness)

"""The decoding step: from the phase planes to the absolute line orders.

Paper Section III-B, equations (4) to (17):

1. phase-driven localisation of dot centres and background (eqs. 4-5),
   with the phases at every pixel taken from the fitted planes;
2. thumbnails indexed by the line and column orders ``(k1, k2)`` (eqs. 6-12);
3. synchronisation by the 3x3 global cell (eqs. 13-15), which finds the
   always-missing corner and so removes the quarter-turn ambiguity;
4. the coding ratio and bit decision of every coding line against local
   foreground and background references (eqs. 16-17);
5. the place of the decoded bits in the code, by maximum likelihood over
   the whole run (:func:`phasepose.sequence.locate_run`).

Where the paper thresholds each coding ratio at 0.5, we also keep a soft
decision: the log-likelihood ratio (LLR) of each coding dot, read against
the always-present dots around it (:func:`dot_evidence`).  They tell,
locally, how bright a lit dot is there, and how likely the dot is to be
hidden (an occluder, dust, a patch out of the light): a dark coding dot
among lit references is a confident 0, one among dark references an
erasure.  Each dot's LLR is clipped, and a line's LLR is the sum over its
dots, the centre dots of its cells included as far as their crossing line
is known to code 1.  The run is then placed where the summed agreement is
largest, and the margin to the second-best place is a log-odds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy import ndimage

from .phase import PhasePlane, median
from .sequence import CodeMatch, code_bits, locate_run

__all__ = [
    "Thumbnails",
    "SiteSamples",
    "site_box",
    "lattice_points",
    "sample_sites",
    "thumbnails",
    "GlobalCell",
    "global_cell",
    "direction_log_odds",
    "CodingLines",
    "coding_lines",
    "DotEvidence",
    "dot_evidence",
    "RimSource",
    "rim_box",
    "sample_rims",
    "rim_states",
    "RimStates",
    "RIM_RADIUS",
    "RIM_OUTSIDE",
    "RIM_INTACT",
    "RIM_SHARP",
    "RIM_FROM",
    "HIDDEN_GIVEN_RIMS",
    "RIM_FRACTION_ROWS",
    "DOT_LLR_CLIP",
    "HIDDEN_GIVEN_REFERENCES",
    "LIT_WINDOW",
    "LIT_FLOOR",
    "ERASURE_HIDDEN",
    "PARTLY_HIDDEN",
    "EDGE_ARTEFACT",
    "ARTEFACT",
    "CROSSING_LLR_CLIP",
    "UNDECIDED_LLR",
    "DARK_LINE_BONUS",
    "DARK_LINE_BRIGHTEST",
    "DARK_LINE_FROM",
    "corner_contrast",
    "REVERSED_CORNER_Z",
    "REVERSED_CORNER_RATIO",
    "MAX_NOISE_TO_LIT",
    "reversed_contrast",
]

#: Largest |LLR| (nats) one coding dot may contribute to its line's decision.
#: A dark dot is bounded well below by its chance of being hidden (at most
#: log(1 / 0.008) = 4.8 nats); the clip bounds a lit one, which only an
#: unmodelled bright defect could fake: two lit dots are needed for the 12
#: nats of the decision rule.  At 3 nats (before the local evidence model)
#: a line with two lit dots was outvoted by a disc's worth of weakly dark ones.
DOT_LLR_CLIP = 8.0
#: Largest |LLR| (nats) of the crossing line that the centre dot (1, 1) of a
#: cell may lean on: it counts for this line only as much as the crossing
#: line is known to code 1 (odds of at most e^6 : 1).
CROSSING_LLR_CLIP = 6.0
#: Lines with |LLR| (nats) below this are undecided (odds under e^2 : 1).
#: At 1 nat, 1 to 2 % of the lines between 1 and 2 nats were wrong, and
#: with the 12-bit code at 40 periods across (every run of 13 to 17 lines
#: has a place one bit away) one wrong bit refuses the image.
UNDECIDED_LLR = 2.0

#: Nats added to the evidence for 0 of a line whose dots all read dark (none
#: above :data:`DARK_LINE_BRIGHTEST` nats) and sum to at least
#: :data:`DARK_LINE_FROM` nats for 0.  The dots' LLRs are summed as if each
#: were hidden independently; on the simulator's occlusion masks (paper's
#: discs, 50 to 70 % occluded, both scenes, 144 000 lines) a line that would
#: code 1 was hidden all along far less often than that sum claims: with sums
#: of 1 to 8 nats, at ``e^-(sum + 2.06)`` or less in every bin with data
#: (``docs/ROBUSTNESS.md``, section 0).
DARK_LINE_BONUS = 1.5
#: See :data:`DARK_LINE_BONUS`.
DARK_LINE_BRIGHTEST = 0.5
#: See :data:`DARK_LINE_BONUS`.
DARK_LINE_FROM = 2.0

_CENTRE_SITE = math.pi / 3  # eq. (4)
_BACKGROUND_SITE = 3 * math.pi / 4  # eq. (5)


@dataclass(frozen=True)
class Thumbnails:
    """Thumbnail images of an image, indexed by line orders (eqs. 6-11).

    ``k1[i]`` and ``k2[j]`` are the phase constants of row ``i`` and column
    ``j`` of every array; ``fg`` and ``bg`` are the summed intensities of the
    dot-centre and background pixels of each element, ``n_fg`` and ``n_bg``
    their pixel counts.
    """

    k1: np.ndarray
    k2: np.ndarray
    fg: np.ndarray
    bg: np.ndarray
    n_fg: np.ndarray
    n_bg: np.ndarray

    # Cached: the synchronisation and the coding lines both read the means.
    @cached_property
    def mean_fg(self) -> np.ndarray:
        """Mean dot-centre intensity ``T_f / N_f`` (eq. 10), NaN where empty."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n_fg > 0, self.fg / np.maximum(self.n_fg, 1), np.nan)

    @cached_property
    def mean_bg(self) -> np.ndarray:
        """Mean background intensity ``T_b / N_b`` (eq. 11), NaN where empty."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n_bg > 0, self.bg / np.maximum(self.n_bg, 1), np.nan)

    @property
    def ratio(self) -> np.ndarray:
        """Foreground over background ratio ``r`` (eq. 12)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.mean_fg / self.mean_bg


def site_box(period_px: float) -> int:
    """Side (pixels) of the square box that averages one site: a third of a period.

    The paper's dot-centre site ``|phi| < pi / 3`` (eq. 4) is a square of a
    third of a period; so is this box, which sits wholly inside a dot (half
    a period) even when its centre is off by half a pixel.
    """
    return max(1, int(round(period_px / 3.0)))


def lattice_points(plane1: PhasePlane, plane2: PhasePlane, t1, t2, *, exact: bool = True):
    """Pixel offsets ``(du, dv)`` from the image centre where ``Phi_i = 2 pi t_i``.

    Solved for the planes' linear part, then (``exact``) corrected twice by
    Newton steps for their distortion terms.
    """
    return _solve_lattice(plane1, plane2, _linear_inverse(plane1, plane2), t1, t2,
                          2 if exact else 0)


def _linear_inverse(plane1: PhasePlane, plane2: PhasePlane) -> np.ndarray:
    """Inverse of the Jacobian of the planes' linear part (rows: planes)."""
    return np.linalg.inv(np.array([[plane1.a, plane1.b], [plane2.a, plane2.b]]))


def _solve_lattice(plane1, plane2, inv, t1, t2, steps):
    """:func:`lattice_points` with the inverse Jacobian given, so that a
    caller that solves twice for the same planes inverts it once, and
    ``steps`` Newton steps for the distortion terms.

    A phase model with its own inverse (``plane1.solve_pair(plane2, t1,
    t2)``, the projective model of a tilted view,
    :class:`phasepose.projective.ProjectivePhase`) is solved by it instead.
    """
    solve_pair = getattr(plane1, "solve_pair", None)
    if solve_pair is not None:
        return solve_pair(plane2, t1, t2)
    phase1 = 2 * np.pi * np.asarray(t1)
    phase2 = 2 * np.pi * np.asarray(t2)
    r1 = phase1 - plane1.c
    r2 = phase2 - plane2.c
    du = inv[0, 0] * r1 + inv[0, 1] * r2
    dv = inv[1, 0] * r1 + inv[1, 1] * r2
    return _newton(plane1, plane2, inv, phase1, phase2, du, dv, steps)


def _newton(plane1, plane2, inv, phase1, phase2, du, dv, steps):
    """``steps`` Newton steps from ``(du, dv)`` towards the points where the
    planes' phases are ``phase1`` and ``phase2`` (none without distortion terms)."""
    if plane1.radial or plane1.higher or plane2.radial or plane2.higher:
        for _ in range(steps):
            e1 = phase1 - plane1(du, dv)
            e2 = phase2 - plane2(du, dv)
            du = du + inv[0, 0] * e1 + inv[0, 1] * e2
            dv = dv + inv[1, 0] * e1 + inv[1, 1] * e2
    return du, dv


@dataclass(frozen=True)
class SiteSamples:
    """Box averages of the image at the lattice points and cell corners.

    ``values[i, j]`` is the mean of the image over a site box centred where
    ``Phi_1 / 2 pi = t1_lo + i / 2`` and ``Phi_2 / 2 pi = t2_lo + j / 2``,
    for ``i + j`` even (the points that are dot centres for one polarity
    and cell corners for the other); NaN elsewhere or outside the image.
    ``area`` is the number of pixels in a box.
    """

    values: np.ndarray
    inside: np.ndarray
    t1_lo: int
    t2_lo: int
    area: float


# Half-grids of up to this many points (images of about 600 x 600 pixels
# at 10 pixels per period) are tested whole in :func:`sample_sites`: for
# larger ones, the intervals of :func:`_sites_near` cost less.
_WHOLE_HALF_GRID = 40_000


def sample_sites(image: np.ndarray, plane1: PhasePlane, plane2: PhasePlane,
                 period_px: float) -> SiteSamples:
    """Average the image over a site box at every lattice point and cell corner in view.

    Lattice points (integer phase constants) are the dot centres of bright
    dots, cell corners (both half-integer) those of dark dots, and each is
    the background of the other (eq. 5: the corner, furthest from the four
    dots around it).  A box of :func:`site_box` pixels is read at the pixel
    nearest each point: a few gathers per dot rather than a pass over the
    whole image.
    """
    h, w = image.shape
    corners_u = np.array([0, w - 1, 0, w - 1]) - (w - 1) / 2.0
    corners_v = np.array([0, 0, h - 1, h - 1]) - (h - 1) / 2.0
    t1c = plane1(corners_u, corners_v) / (2 * np.pi)
    t2c = plane2(corners_u, corners_v) / (2 * np.pi)
    t1_lo, t1_hi = int(np.floor(t1c.min())) - 1, int(np.ceil(t1c.max())) + 1
    t2_lo, t2_hi = int(np.floor(t2c.min())) - 1, int(np.ceil(t2c.max())) + 1
    n1, n2 = 2 * (t1_hi - t1_lo) + 1, 2 * (t2_hi - t2_lo) + 1
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    box = site_box(period_px)
    half = (box - 1) / 2.0
    inv = _linear_inverse(plane1, plane2)
    slack = 2.0
    projective = getattr(plane1, "solve_pair", None) is not None
    if not projective and n1 * n2 > _WHOLE_HALF_GRID:
        # The phases of the half-grid's rows and columns.
        phase1 = 2 * np.pi * (t1_lo + 0.5 * np.arange(n1))
        phase2 = 2 * np.pi * (t2_lo + 0.5 * np.arange(n2))
        i1, i2, du, dv = _sites_near(phase1 - plane1.c, phase2 - plane2.c, inv,
                                     cu - half + slack, cv - half + slack)
        grid = i1 * n2 + i2
    else:
        # A model with its own inverse, or a small half-grid: all of it.  The
        # bounds are symmetric about the centre, so one |du| test replaces two.
        du, dv = _solve_lattice(plane1, plane2, inv, t1_lo + 0.5 * np.arange(n1)[:, None],
                                t2_lo + 0.5 * np.arange(n2)[None, :], 0)
        near = (np.abs(du) <= cu - half + slack) & (np.abs(dv) <= cv - half + slack)
        near[0::2, 1::2] = False  # i + j odd: neither a lattice point nor a cell corner
        near[1::2, 0::2] = False
        grid = np.flatnonzero(near)
        i1, i2 = np.divmod(grid, n2)
    # The boxes need the points to a hundredth of a pixel.  The distortion
    # terms move them from the affine ones by at most ``moved`` pixels, and
    # each Newton step shrinks what is left by at least ``rate``: as many
    # steps (up to the two of lattice_points) as that takes.
    norm = np.abs(inv).sum(axis=1).max()
    moved = norm * max(plane1.distortion_bound(), plane2.distortion_bound())
    rate = norm * max(plane1.distortion_slope(), plane2.distortion_slope())
    steps = 0 if moved < 0.01 else 1 if moved * rate < 0.01 else 2
    if projective or n1 * n2 <= _WHOLE_HALF_GRID:
        du, dv = _solve_lattice(plane1, plane2, inv, t1_lo + 0.5 * i1, t2_lo + 0.5 * i2, steps)
    elif steps:
        du, dv = _newton(plane1, plane2, inv, phase1[i1], phase2[i2], du, dv, steps)
    u0 = np.rint(du + cu - half).astype(np.intp)  # first column of the box
    v0 = np.rint(dv + cv - half).astype(np.intp)
    ok = (u0 >= 0) & (u0 <= w - box) & (v0 >= 0) & (v0 <= h - box)
    grid = grid[ok]
    flat = np.ascontiguousarray(image).ravel()  # integer grey levels as they are
    sums = _box_sums(flat, (v0 * w + u0)[ok], box, w)
    values = np.full(n1 * n2, np.nan)
    values[grid] = sums / (box * box)
    inside = np.zeros(n1 * n2, dtype=bool)
    inside[grid] = True
    return SiteSamples(values.reshape(n1, n2), inside.reshape(n1, n2), t1_lo, t2_lo,
                       float(box * box))


def _sites_near(r1, r2, inv, lim_u, lim_v):
    """Half-grid indices ``(i1, i2)``, ``i1 + i2`` even, in row-major order, of
    the points whose affine position ``(du, dv)`` has ``|du| <= lim_u`` and
    ``|dv| <= lim_v``, and that position.

    ``r1`` and ``r2`` are the phases (rad) of the half-grid's rows and
    columns less the planes' phases at the centre: ``du = inv[0, 0] r1 +
    inv[0, 1] r2``.  It is linear along a row, so each row's points in view
    are an interval of ``i2``: the intervals are solved for (widened by a
    point each way), and their ends tested, with the values a test of the
    whole half-grid would compute.  The half-grid is about four times the
    points in view.
    """
    n1, n2 = r1.size, r2.size
    au, av = inv[0, 0] * r1, inv[1, 0] * r1  # per row
    bu, bv = inv[0, 1] * r2, inv[1, 1] * r2  # per column
    lo = np.zeros(n1)
    hi = np.full(n1, n2 - 1.0)
    step = r2[1] - r2[0] if n2 > 1 else 1.0  # r2 = r2[0] + step * i2
    for a_row, coef, lim in ((au, inv[0, 1], lim_u), (av, inv[1, 1], lim_v)):
        slope = coef * step
        base = a_row + coef * r2[0]
        if abs(slope) * n2 <= 1e-9 * (lim + 1.0):  # flat along the rows: all or none
            lo = np.where(np.abs(base) > lim + 1e-6 * (lim + 1.0), float(n2), lo)
            continue
        ends = np.sort(np.stack([(-lim - base) / slope, (lim - base) / slope]), axis=0)
        lo = np.maximum(lo, np.floor(ends[0]) - 1.0)
        hi = np.minimum(hi, np.ceil(ends[1]) + 1.0)
    lo = np.clip(lo, 0, n2).astype(np.intp)
    hi = np.clip(hi, -1, n2 - 1).astype(np.intp)
    rows = np.arange(n1)
    lo += (lo + rows) % 2  # the first point with i1 + i2 even
    hi -= (hi + rows) % 2

    def fails(j):  # the test at one point of each row
        j = np.clip(j, 0, n2 - 1)
        return (np.abs(au + bu[j]) > lim_u) | (np.abs(av + bv[j]) > lim_v)

    # ``du`` and ``dv`` are monotonic along a row (so is each rounding), so
    # the points that pass are an interval of each row: move the ends in
    # until they pass (a few steps at most; else test every point).
    exact = False
    for _ in range(4):
        out_lo, out_hi = (lo <= hi) & fails(lo), (lo <= hi) & fails(hi)
        if not (out_lo.any() or out_hi.any()):
            exact = True
            break
        lo += 2 * out_lo
        hi -= 2 * out_hi
    counts = np.maximum((hi - lo) // 2 + 1, 0)
    i1 = np.repeat(rows, counts)
    first = np.cumsum(counts) - counts
    i2 = np.repeat(lo - 2 * first, counts) + 2 * np.arange(i1.size)
    du = au[i1] + bu[i2]
    dv = av[i1] + bv[i2]
    if exact:
        return i1, i2, du, dv
    near = (np.abs(du) <= lim_u) & (np.abs(dv) <= lim_v)
    return i1[near], i2[near], du[near], dv[near]


def _box_sums(flat: np.ndarray, starts: np.ndarray, box: int, width: int) -> np.ndarray:
    """Sums (float64) of the ``box`` x ``box`` pixels of a raveled image from each start.

    One 1-D gather per box pixel, accumulated: a third to a half of the cost
    of one 2-D gather summed along its rows (a row sum per point is one call
    of numpy's inner loop per point).  The sums are accumulated in float32,
    exact on integer images.  Boxes of over 128 pixels (periods beyond 34
    pixels, few points) keep the 2-D gather.
    """
    offsets = (np.arange(box)[:, None] * width + np.arange(box)[None, :]).ravel()
    if offsets.size > 128:
        return flat[starts[:, None] + offsets[None, :]].sum(axis=1, dtype=np.float32) \
            .astype(np.float64)
    total = flat[offsets[0]:].take(starts).astype(np.float32, copy=False)
    for offset in offsets[1:]:
        total += flat[offset:].take(starts)
    return total.astype(np.float64)


#: Radius (periods) at which a dot's rim is read (its edge is at a quarter
#: period), and the radius of the readings just outside it.
RIM_RADIUS = 0.2
#: See :data:`RIM_RADIUS`.
RIM_OUTSIDE = 0.36
#: The rims are read only when at least this share of the references read
#: dark (an estimate of the occluded fraction).  Below it the lines' margins
#: stand far above the decision rule (every image of the occlusion runs is
#: right up to 35 % occluded without the rims), and reading them costs about
#: half an rfft2 of the image at 1024 pixels.
RIM_FROM = 0.1
# The eight directions of a dot's rim, 45 degrees apart in lattice steps
# (counter-clockwise from +k1): a coding site lies in one of them from each
# always-present dot of its inner ring.
_RIM_STEPS = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)])


@dataclass(frozen=True)
class RimSource:
    """What :func:`sample_rims` reads the dots' rims from: the image, the
    phase planes and the polarity of the dots (1 bright, -1 dark)."""

    image: np.ndarray
    plane1: PhasePlane
    plane2: PhasePlane
    period_px: float
    polarity: int = 1


def rim_box(period_px: float) -> int:
    """Side (pixels) of the boxes that read a dot's rim: a tenth of a period."""
    return max(1, int(round(period_px / 10.0)))


def sample_rims(source: RimSource, k1: np.ndarray, k2: np.ndarray,
                radius: float = RIM_RADIUS) -> np.ndarray:
    """Box means ``[n, 8]`` of the image at ``radius`` periods from the dot
    centres ``(k1, k2)`` (thumbnail phase constants), in the eight lattice
    directions 45 degrees apart (counter-clockwise from ``+k1``), negated for
    dark dots; NaN out of the image.

    An intact dot reads the same on every side of its rim; an occluder's edge
    across it darkens the side it crosses.
    """
    image = source.image
    h, w = image.shape
    shift = 0.0 if source.polarity > 0 else 0.5
    steps = _RIM_STEPS / np.hypot(_RIM_STEPS[:, 0], _RIM_STEPS[:, 1])[:, None] * radius
    t1 = np.asarray(k1, float) + shift
    t2 = np.asarray(k2, float) + shift
    p1, p2 = source.plane1, source.plane2
    inv = _linear_inverse(p1, p2)
    n = t1.size
    box = rim_box(source.period_px)
    half = (box - 1) / 2.0
    su, sv = 2 * np.pi * steps[:, 0], 2 * np.pi * steps[:, 1]
    if getattr(p1, "solve_pair", None) is None:
        # The dot centres to a hundredth of a pixel (the Newton steps of
        # :func:`sample_sites`), and the rims at a fixed offset from them:
        # over a fifth of a period the distortion terms bend the lattice by
        # far less than a pixel.
        norm = np.abs(inv).sum(axis=1).max()
        moved = norm * max(p1.distortion_bound(), p2.distortion_bound())
        rate = norm * max(p1.distortion_slope(), p2.distortion_slope())
        newton = 0 if moved < 0.01 else 1 if moved * rate < 0.01 else 2
        du, dv = _solve_lattice(p1, p2, inv, t1, t2, newton)
        off_u = (inv[0, 0] * su + inv[0, 1] * sv)[None, :]
        off_v = (inv[1, 0] * su + inv[1, 1] * sv)[None, :]
    else:
        # A projective view: the local Jacobian, from a tenth of a period
        # along each axis.
        du, dv = _solve_lattice(p1, p2, inv, np.concatenate([t1, t1 + 0.1, t1]),
                                np.concatenate([t2, t2, t2 + 0.1]), 2)
        su, sv = su / (0.2 * np.pi), sv / (0.2 * np.pi)
        off_u = (du[n:2 * n] - du[:n])[:, None] * su + (du[2 * n:] - du[:n])[:, None] * sv
        off_v = (dv[n:2 * n] - dv[:n])[:, None] * su + (dv[2 * n:] - dv[:n])[:, None] * sv
        du, dv = du[:n], dv[:n]
    cu = du + ((w - 1) / 2.0 - half)  # first column of a box at the centre
    cv = dv + ((h - 1) / 2.0 - half)
    u0 = np.rint(cu[:, None] + off_u).astype(np.intp)
    v0 = np.rint(cv[:, None] + off_v).astype(np.intp)
    ok = (u0 >= 0) & (u0 <= w - box) & (v0 >= 0) & (v0 <= h - box)
    starts = np.clip(v0, 0, h - box) * w + np.clip(u0, 0, w - box)
    out = _box_sums(np.ascontiguousarray(image).ravel(), starts.ravel(), box, w) \
        .reshape(n, len(steps)) * (float(np.sign(source.polarity)) / (box * box))
    out[~ok] = np.nan
    return out


def thumbnails(samples: SiteSamples, polarity: int = 1) -> Thumbnails:
    """Thumbnail images (eqs. 6-11) from site samples.

    Parameters
    ----------
    samples : SiteSamples
        The site-averaged image on the half-integer lattice (:func:`sample_sites`).
    polarity : {1, -1}
        Bright dots on a dark background (1: dot centres at integer phase
        constants) or dark on bright (-1: at half-integer ones, and the
        intensities are negated so that dots are always the maxima).

    Notes
    -----
    The paper sums, for each pair of phase constants ``(k1, k2)``, the
    pixels whose wrapped phases put them at the dot centre (eq. 4) or in the
    background around it (eq. 5).  Here the phase planes give the exact
    position of every dot centre, the image averaged over a site box is read
    there, and the background of a dot is the mean of the four corners of
    its cell, where eq. 5 puts it.  Same thumbnails, without classifying
    and binning every pixel.  Counts are in pixels (box areas), zero for
    sites out of the image.
    """
    off = 0 if polarity > 0 else 1
    area = float(samples.area)

    def site_sums(rows, cols):
        # Summed intensity and pixel count of each site box, zero out of view.
        ok = samples.inside[rows, cols]
        vals = samples.values[rows, cols]
        return np.where(ok, vals if polarity > 0 else -vals, 0.0) * area, np.where(ok, area, 0.0)

    # Nodes are every other half-grid point from ``off``, keeping those that
    # have their 4 diagonal neighbours (the cell corners) on the half-grid:
    # node p of an axis sits between corners p and p + 1 of the corner grid.
    fg, n_fg = site_sums(slice(2 - off, samples.values.shape[0] - 1, 2),
                         slice(2 - off, samples.values.shape[1] - 1, 2))
    corners, n_corners = site_sums(slice(1 - off, None, 2), slice(1 - off, None, 2))
    m1, m2 = fg.shape
    bg = np.zeros(fg.shape)
    n_bg = np.zeros(fg.shape)
    for d1 in (0, 1):
        for d2 in (0, 1):
            bg += corners[d1:d1 + m1, d2:d2 + m2]
            n_bg += n_corners[d1:d1 + m1, d2:d2 + m2]
    k1 = samples.t1_lo + 1 - off + np.arange(m1)
    k2 = samples.t2_lo + 1 - off + np.arange(m2)
    return Thumbnails(k1, k2, fg, bg, n_fg, n_bg)


# Expected presence of the dot at cell site (a, b): a, b = 0 for the line of
# always-missing corners, 1 for the coding line, 2 for the always-present line.
_CELL_TEMPLATE = np.array([[0.0, 0.5, 1.0],
                           [0.5, 0.25, 0.5],
                           [1.0, 0.5, 1.0]])


def _sync_templates():
    """The 36 synchronisations (corner residues, axis directions) and the
    z-normalised 3x3 pattern each predicts, flattened."""
    syncs, rows = [], []
    for c1 in range(3):
        for c2 in range(3):
            for s1 in (1, -1):
                for s2 in (1, -1):
                    a = (s1 * (np.arange(3) - c1)) % 3
                    b = (s2 * (np.arange(3) - c2)) % 3
                    t = _CELL_TEMPLATE[np.ix_(a, b)]
                    rows.append(((t - t.mean()) / t.std()).ravel())
                    syncs.append(((c1, c2), (s1, s2)))
    return syncs, np.array(rows)


_SYNCS, _SYNC_TEMPLATES = _sync_templates()


@dataclass(frozen=True)
class GlobalCell:
    """The 3x3 global cell (eqs. 13-15) and the synchronisation it gives.

    ``cell[u, v]`` is the mean contrast of dot sites with ``k1 = u`` and
    ``k2 = v`` (mod 3).  The synchronisation says that phase constant ``k``
    of axis ``i`` sits at cell site ``(sign[i] (k - corner[i])) mod 3``
    (0: corner line, 1: coding line, 2: always-present line).
    ``score`` is the correlation of the cell with the expected pattern,
    ``margin`` its excess over the best other synchronisation, and
    ``scores`` the correlations of all 36 (corner residues, directions), in
    the order of ``decoding._SYNCS`` (None when not known).
    """

    cell: np.ndarray
    corner: tuple[int, int]
    sign: tuple[int, int]
    score: float
    margin: float
    scores: np.ndarray | None = field(default=None, repr=False, compare=False)

    def site(self, axis: int, k: np.ndarray) -> np.ndarray:
        """Cell site (0, 1, 2) of phase constants ``k`` of an axis."""
        return (self.sign[axis] * (np.asarray(k) - self.corner[axis])) % 3

    def open_directions(self, margin: float) -> tuple[int, ...] | None:
        """The axes whose direction the cell leaves open, at a least ``margin``.

        ``()`` when the best synchronisation leads every other by ``margin``;
        the axes on which the synchronisations within ``margin`` of the best
        differ when they all share its corner (only the directions are in
        doubt: the code decides them, :func:`direction_log_odds`); None when
        one of them has another corner (or the scores are not known).

        A cell whose coding lines in view carry mostly 1s reads them almost
        as bright as the always-present lines: flipping that axis's direction
        (which swaps the two) scores nearly as well, while the corner, the
        line of always-missing dots, stays clear.
        """
        if self.margin >= margin:
            return ()
        if self.scores is None:
            return None
        near = np.flatnonzero(self.scores > self.score - margin)
        if any(_SYNCS[i][0] != self.corner for i in near):
            return None
        return tuple(ax for ax in (0, 1) if any(_SYNCS[i][1][ax] != self.sign[ax] for i in near))

    def with_sign(self, sign: tuple[int, int]) -> GlobalCell:
        """The same cell and corner with the axis directions ``sign``; its score
        and margin are that synchronisation's (the margin negative when
        another scores higher)."""
        sign = (int(sign[0]), int(sign[1]))
        if self.scores is None:
            raise ValueError("the cell's scores are not known: no other direction to take")
        i = _SYNCS.index((self.corner, sign))
        rest = np.delete(self.scores, i)
        return replace(self, sign=sign, score=float(self.scores[i]),
                       margin=float(self.scores[i] - rest.max()))


def _site_contrast(th: Thumbnails) -> tuple[np.ndarray, np.ndarray]:
    """Per-element dot-site contrast, normalised by a local scale, and its weight."""
    fg, bg = th.mean_fg, th.mean_bg
    contrast = fg - bg
    weight = np.where(np.isfinite(contrast), th.n_fg, 0.0)
    contrast = np.where(weight > 0, contrast, 0.0)
    return contrast, weight


def global_cell(th: Thumbnails) -> GlobalCell | None:
    """Aggregate the thumbnails modulo 3 and synchronise them (eqs. 13-15).

    Rather than classifying the nine sites by their order, all 36
    synchronisations (9 corners, 2 x 2 directions) are scored by the
    correlation of the global cell with the pattern they predict, so that
    the choice comes with a margin.
    """
    contrast, weight = _site_contrast(th)
    idx = (3 * (th.k1 % 3)[:, None] + (th.k2 % 3)[None, :]).ravel()
    wsum = np.bincount(idx, weights=weight.ravel(), minlength=9)
    csum = np.bincount(idx, weights=(contrast * weight).ravel(), minlength=9)
    if (wsum <= 0).any():
        return None
    cell = (csum / wsum).reshape(3, 3)
    if not np.isfinite(cell).all() or cell.max() <= cell.min():
        return None
    # (cell - mean) / std, written out as np.mean and np.std compute it.
    dev = cell - cell.sum() / 9
    z = (dev / math.sqrt((dev * dev).sum() / 9)).ravel()
    scores = _SYNC_TEMPLATES @ z / 9.0
    order = np.argsort(scores)[::-1]
    best = (float(scores[order[0]]), *_SYNCS[order[0]])
    second = (float(scores[order[1]]),)
    return GlobalCell(cell, best[1], best[2], best[0], best[0] - second[0], scores)


#: An image whose always-missing corners (0, 0) read brighter than their
#: background, by more than :data:`REVERSED_CORNER_RATIO` of the
#: always-present dots' contrast and with a z-score (the mean over its
#: standard error) above :data:`REVERSED_CORNER_Z`, is not the target the
#: decoder reads.  An absent dot reads at most its background: blur makes it
#: darker than the cell corners around it, which catch more of the dots'
#: light.  Beyond the disc blur's first transfer zero (radius 0.61 period) the
#: lattice's contrast is reversed: the corners read 2 to 74 % of the
#: references, with z-scores of 4 to 300, and every axis placed there was
#: wrong, some by margins of 42 nats.  Legitimate images (sharp, blurred,
#: occluded, in noise and uneven light) gave z-scores of at most 2.5.
REVERSED_CORNER_Z = 4.0
#: See :data:`REVERSED_CORNER_Z`.
REVERSED_CORNER_RATIO = 0.01
#: Largest noise of a dot contrast, as a fraction of the image's lit level,
#: at which the codes are read.  Decodable images (noise and uneven light,
#: Gaussian blur to 0.55 period, both scenes) read at most 0.54; behind a
#: disc blur near its second transfer zero (radius 1.05 period), where the
#: corners no longer read bright, 0.90 to 0.95, and their runs were placed
#: wrong by margins of up to 11 nats: the blur's pattern taken for noise, the
#: dots' LLRs are no log-odds there.
MAX_NOISE_TO_LIT = 0.75


def corner_contrast(th: Thumbnails, sync: GlobalCell) -> tuple[float, float]:
    """Mean contrast of the always-missing corners (0, 0), as a fraction of the
    always-present dots', and its z-score.

    The contrast of a site is its centre minus the mean of its cell corners
    (as :func:`global_cell` reads it); the z-score is the corners' mean
    over its standard error (from their own spread).  ``(nan, nan)`` with
    fewer than 8 corners or references in view.
    """
    a = sync.site(0, th.k1)[:, None]
    b = sync.site(1, th.k2)[None, :]
    with np.errstate(invalid="ignore"):
        x = th.mean_fg - th.mean_bg
    seen = np.isfinite(x)
    corners = x[(a == 0) & (b == 0) & seen]
    refs = x[(a != 1) & (b != 1) & ((a == 2) | (b == 2)) & seen]
    if corners.size < 8 or refs.size < 8:
        return math.nan, math.nan
    mean = float(corners.mean())
    level = float(refs.mean())
    ratio = mean / level if level > 0 else math.inf
    spread = float(corners.std(ddof=1))
    if spread <= 0.0:
        return ratio, math.copysign(math.inf, mean) if mean else 0.0
    return ratio, mean * math.sqrt(corners.size) / spread


def reversed_contrast(th: Thumbnails, sync: GlobalCell) -> str | None:
    """Why the lattice's contrast reads reversed (:data:`REVERSED_CORNER_Z`), or None."""
    ratio, z = corner_contrast(th, sync)
    if z > REVERSED_CORNER_Z and ratio > REVERSED_CORNER_RATIO:
        return (f"the always-missing dots read brighter than their background ({ratio:.0%} "
                f"of the present dots' contrast, z = {z:.1f}): reversed contrast, e.g. a "
                f"defocus beyond the blur's first transfer zero")
    return None


@dataclass(frozen=True)
class CodingLines:
    """The coding lines of one axis and their decisions (eqs. 16-17).

    Attributes
    ----------
    groups : ndarray of int
        Index ``m`` of each coding line's three-line group, in increasing
        target order (the coding line is phase constant ``k`` with
        ``sign (k - corner) = 3 m + 1``).
    k : ndarray of int
        Phase constant of each coding line.
    ratio : ndarray of float
        Coding ratio ``c_r`` (eq. 16): 0 at the background level, 1 at the
        foreground level; NaN where the line has no usable dot.
    llr : ndarray of float
        Log-likelihood ratio (nats) of bit 1 against bit 0.
    contrast : ndarray of float
        Mean foreground minus background of the line's reference dots.
    dots : ndarray of int
        Number of coding dots that took part.
    pixels : ndarray of int
        Number of dot-centre pixels that took part.
    """

    groups: np.ndarray
    k: np.ndarray
    ratio: np.ndarray
    llr: np.ndarray
    contrast: np.ndarray
    dots: np.ndarray
    pixels: np.ndarray

    @property
    def bits(self) -> np.ndarray:
        """Hard decisions (eq. 17): 1 where the LLR is positive."""
        return (self.llr > 0).astype(np.uint8)

    @property
    def decided(self) -> np.ndarray:
        """Lines whose |LLR| reaches :data:`UNDECIDED_LLR`; the others are
        coin flips, left out of the placement and reported as undecided."""
        return np.abs(self.llr) >= UNDECIDED_LLR

    def locate(self, depth: int) -> CodeMatch | None:
        """Place the run in the code by maximum likelihood (None if too few lines).

        Every line weighs its |LLR|, the undecided ones included: the margin
        is the log-odds of all that was read.  Its ``disagreements`` count
        the decided lines only (an undecided line that disagrees is a coin
        flip, not an error of the code).
        """
        if self.groups.size == 0:
            return None
        span = int(self.groups[-1] - self.groups[0]) + 1
        run = np.zeros(span, dtype=np.uint8)
        weight = np.zeros(span)
        decided = np.zeros(span, dtype=bool)
        idx = self.groups - self.groups[0]
        run[idx] = self.bits
        weight[idx] = np.where(np.isfinite(self.llr), np.abs(self.llr), 0.0)
        decided[idx] = self.decided
        match = locate_run(run, depth, weight)
        code = code_bits(depth)[match.start:match.start + span]
        wrong = int(np.count_nonzero((run != code) & decided))
        return CodeMatch(match.start, wrong, match.score, match.margin)

    def zero_evidence(self, depth: int) -> float:
        """Summed LLR (nats) of the lines that code 0 at the run's best place.

        The log-likelihood of the lines when each codes what the code holds
        at the best place, less that of all of them drawn: negative when the
        0-lines read dark, as they should.  0 with no line.
        """
        match = self.locate(depth)
        if match is None:
            return 0.0
        code = code_bits(depth)[match.start + (self.groups - self.groups[0])]
        llr = np.where(np.isfinite(self.llr), self.llr, 0.0)
        return float(llr[code == 0].sum())


def direction_log_odds(ours: CodingLines, theirs: CodingLines, depth: int) -> float:
    """Log-odds (nats) of an axis's direction against the other one, by the code.

    ``ours`` are the axis's coding lines read in one direction, ``theirs``
    in the other, where the coding line and the always-present line of each
    group swap places (:meth:`GlobalCell.with_sign`).  Each reading draws
    its always-present lines everywhere and its coding lines where the code
    holds 1 at the run's best place; every other dot of the two kinds of
    lines is the same under both.  With each line's LLR ``l`` (drawn against
    absent), the log-likelihood ratio of the two readings is::

        sum(l over their lines coding 0) - sum(l over our lines coding 0)

    large when our 0-lines read dark and the lines that the other reading
    takes for 0s read lit.  A run read from always-present lines is all 1s,
    which no place of the code holds over more than ``depth`` lines: the
    other reading must put its 0s on lines that are there.
    """
    return theirs.zero_evidence(depth) - ours.zero_evidence(depth)


def _cells(th: Thumbnails, sync: GlobalCell, *extra: np.ndarray):
    """Rearrange thumbnail elements into coding cells ``[m1, m2, a, b]``.

    Returns the mean dot-site intensity, the dot-site pixel counts, and for
    each axis the index of the first cell group; then each array of
    ``extra`` (one value per thumbnail element) rearranged the same way
    (NaN where a cell has no element).
    """
    a = sync.site(0, th.k1)
    b = sync.site(1, th.k2)
    # Cell group index along each axis, in target order.
    g1 = (sync.sign[0] * (th.k1 - sync.corner[0]) - a) // 3
    g2 = (sync.sign[1] * (th.k2 - sync.corner[1]) - b) // 3
    m1 = g1 - g1.min()
    m2 = g2 - g2.min()
    n1, n2 = int(m1.max()) + 1, int(m2.max()) + 1
    # Flat index of every thumbnail element in the C-ordered [m1, m2, a, b]
    # arrays; (m, a) is one-to-one with k on each axis, so no two collide.
    key = ((9 * n2 * m1 + 3 * a)[:, None] + (9 * m2 + b)[None, :]).ravel()

    def arranged(values, fill):
        out = np.full(n1 * n2 * 9, fill)
        out[key] = values.ravel()
        return out.reshape(n1, n2, 3, 3)

    return (arranged(th.mean_fg, np.nan), arranged(th.n_fg, 0.0), int(g1.min()),
            int(g2.min()), *(arranged(v, np.nan) for v in extra))


# Cell sites, as 3 a + b, of the always-present dots (0, 2), (2, 0), (2, 2)
# and of the coding dots of axis 1, (1, 0) and (1, 2), and of axis 2, (0, 1)
# and (2, 1).
_PRESENT_SITES = [2, 6, 8]
_CODING_SITES = ([3, 5], [1, 7])


def _sites(cells: np.ndarray, sites) -> np.ndarray:
    """The given sites of cells ``[m1, m2, a, b]``, as a C-ordered ``[m1, m2, site]`` array."""
    return np.take(cells.reshape(*cells.shape[:2], 9), sites, axis=-1)


def _axis_lines(coding, coding_n, dot_llr, fg_ref, bg_ref, g_min, sign, corner, centre=None):
    """The :class:`CodingLines` of one axis from its cells' coding dots and references.

    ``coding[m_axis, m_other, 2]`` holds the mean intensities of the two
    coding dots of each cell, ``coding_n`` their pixel counts and
    ``dot_llr`` their log-likelihood ratios (:func:`dot_evidence`, NaN where
    a dot is out of view); ``fg_ref`` and ``bg_ref[m_axis, m_other]`` are
    the cell's references, which give the coding ratio of eq. (16).  The
    sums over each line keep the arrays' layout (axis 2 comes transposed),
    which fixes the order in which numpy adds their terms.
    """
    contrast = fg_ref - bg_ref
    seen = (coding_n > 0) & np.isfinite(coding) & np.isfinite(dot_llr)
    ok = seen & (np.isfinite(contrast) & (contrast > 0))[..., None]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio_dot = (coding - bg_ref[..., None]) / contrast[..., None]
    llr_line = np.where(seen, dot_llr, 0.0).sum(axis=(1, 2))
    dots = seen.sum(axis=(1, 2))
    brightest = np.where(seen, dot_llr, -np.inf).max(axis=(1, 2), initial=-np.inf)
    if centre is not None:
        llr_line = llr_line + np.where(np.isfinite(centre), centre, 0.0).sum(axis=1)
        brightest = np.maximum(brightest, np.where(np.isfinite(centre), centre, -np.inf)
                               .max(axis=1, initial=-np.inf))
    # A line that reads dark all along is less likely a hidden 1 than the sum
    # of its dots says (:data:`DARK_LINE_BONUS`).
    dark = (brightest < DARK_LINE_BRIGHTEST) & (llr_line <= -DARK_LINE_FROM)
    llr_line = np.where(dark, llr_line - DARK_LINE_BONUS, llr_line)
    pixels = np.where(ok, coding_n, 0).sum(axis=(1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(ok, ratio_dot * coding_n, 0).sum(axis=(1, 2)) / pixels
        line_contrast = np.where(ok, contrast[..., None] * coding_n, 0).sum(axis=(1, 2)) / pixels
    ratio = np.where(pixels > 0, ratio, np.nan)
    groups = np.arange(coding.shape[0]) + g_min
    keep = dots > 0
    k = sign * (3 * groups + 1) + corner  # sign * (k - corner) = 3 m + 1
    return CodingLines(groups[keep], k[keep], ratio[keep], llr_line[keep],
                       line_contrast[keep], dots[keep], pixels[keep].astype(int))


# The always-present dots within sqrt(5) periods of a dot, its inner ring (up
# to sqrt(2)) apart (3 in the inner ring and 4 or 5 in the outer one around a
# coding dot), tell whether its place is visible: correlation kernels of both.
_INNER = 2  # squared radius of the inner ring
_RINGS = np.add.outer(np.arange(-2, 3) ** 2, np.arange(-2, 3) ** 2)
_INNER_RING = ((_RINGS > 0) & (_RINGS <= _INNER)).astype(float)
_OUTER_RING = ((_RINGS > _INNER) & (_RINGS <= 5)).astype(float)
#: Half side, in lattice steps, of the window over which the lit level of
#: the always-present dots is taken (9 x 9 dots, 27 of them always present).
LIT_WINDOW = 4
#: Chance that a dot is hidden (under an occluder, dust, out of the light)
#: when ``i`` of the 3 always-present dots within sqrt(2) periods of it
#: (row) and ``o`` of the 5 between sqrt(2) and sqrt(5) periods (column) are
#: dark, counted softly (the outer ring scaled to 5).  From the upper
#: envelope, rounded up and made monotonic, of what black discs of radius
#: 0.8 to 2.9 periods (the paper's discs at 40 periods across) covering 10
#: to 70 % of an image do, measured on the simulator's masks; discs of the
#: real-sampling scene (1.4 to 5.1 periods) stay below it.  The entries
#: under one half are half the envelope: with the envelope itself the
#: lines' LLRs were under-confident (no wrong line of 4 300 above 2 nats,
#: 30 trials at 30 to 80 % occlusion), and halved they still are
#: (``docs/ROBUSTNESS.md``, "the evidence model").
HIDDEN_GIVEN_REFERENCES = ((0.008, 0.015, 0.033, 0.14, 0.18, 0.2),
                           (0.13, 0.13, 0.21, 0.72, 0.75, 0.8),
                           (0.8, 0.8, 0.8, 0.8, 0.92, 0.95),
                           (0.99, 0.99, 0.99, 0.99, 0.99, 0.99))
#: With the rims read (:func:`sample_rims`), the chance that a coding dot is
#: hidden when its 3 inner references are lit and their rims facing it
#: intact (first row of each block), or lit with at least one rim facing it
#: clipped (second row), against the outer count as in
#: :data:`HIDDEN_GIVEN_REFERENCES`, whose other rows stay.  One block per
#: range of the image's occluded fraction, estimated as the share of its
#: references that read dark (:data:`RIM_FRACTION_ROWS`).  Measured on
#: rendered occluded images with the decoder's own reading of the rims
#: (``experiments.hidden_table --rims``, 2 700 images at 10 to 80 %, and 300
#: more at 40 and 70 %): each entry is the 95 % upper limit of the observed
#: rate, the envelope over the occluded fractions up to 0.1 above the
#: block's range, made monotonic along the outer count, rounded up, and
#: halved under one half as the first table is; the larger of the two runs'
#: (their rates at 70 % differ by more than chance: the dots of an image are
#: not independent).
HIDDEN_GIVEN_RIMS = (
    ((0.0018, 0.0034, 0.014, 0.11, 0.11, 0.16), (0.2, 0.2, 0.2, 0.57, 0.57, 1.0)),
    ((0.0034, 0.0043, 0.014, 0.11, 0.11, 0.16), (0.2, 0.2, 0.2, 0.57, 0.57, 1.0)),
    ((0.006, 0.0073, 0.017, 0.11, 0.11, 0.16), (0.21, 0.21, 0.21, 0.57, 0.57, 1.0)),
    ((0.0088, 0.0098, 0.018, 0.11, 0.11, 0.16), (0.21, 0.21, 0.21, 0.57, 0.57, 1.0)))
#: Upper ends of the estimated occluded fraction of the blocks of
#: :data:`HIDDEN_GIVEN_RIMS` (the last block takes the rest).
RIM_FRACTION_ROWS = (0.25, 0.45, 0.65)
#: A rim side reads intact when the least of its three boxes facing a coding
#: site (the direction and 45 degrees either side) reads at least this
#: fraction of what the image's lit references read there.
RIM_INTACT = 0.7
#: The rims are read only when they are sharp: the median, over lit
#: references, of the rim's reading less the reading just outside it
#: (:data:`RIM_OUTSIDE`), as a fraction of the rim's, reaches this.  Under
#: blur the two merge and a clipped rim no longer shows.
RIM_SHARP = 0.7
#: Below this fraction of the image's lit level, a window's lit level is
#: taken for dark (an occluded or unlit region): its dots are erasures.
LIT_FLOOR = 0.25
#: Above this chance of being hidden, a dark site is an erasure (LLR 0).
ERASURE_HIDDEN = 0.9
#: Chance that a drawn dot is cut by an occluder's edge (reads part-lit).
PARTLY_HIDDEN = 0.05
#: Chance that an absent dot reads up to a quarter of the lit level, as
#: densely there as a part-hidden drawn dot: an occluder darker than the
#: background across some cell corners makes an absent dot read a few
#: percent of the lit level; counted as evidence of a drawn dot, such dots
#: outvoted a line's others at 95 % occlusion (a wrong best place at 11 nats).
EDGE_ARTEFACT = PARTLY_HIDDEN / 4
#: Chance that an absent dot reads up to the lit level (a bright defect).
ARTEFACT = 1e-3


@dataclass(frozen=True)
class DotEvidence:
    """What each dot site of the thumbnails says, read against its neighbours.

    All arrays are indexed like the thumbnails ``[k1, k2]``.

    Attributes
    ----------
    contrast : ndarray
        Dot-centre mean minus the mean of its cell corners (NaN out of view).
    lit : ndarray
        Local contrast of a lit dot: the always-present dots of the
        surrounding window that are lit, averaged (:data:`LIT_WINDOW`).
    p_lit : ndarray
        Chance that each always-present dot is lit (0 elsewhere).
    hidden : ndarray
        Chance that a coding dot would be hidden, from the always-present
        dots near it (:data:`HIDDEN_GIVEN_REFERENCES`); NaN at the other
        sites and out of view.
    llr : ndarray
        Log-likelihood ratio (nats) of "a dot is drawn here" against "no dot"
        at each coding site, clipped to :data:`DOT_LLR_CLIP`; NaN at the
        other sites and out of view.
    sigma : float
        Noise (standard deviation) of one contrast.
    lit_image : float
        The image's lit level: the median of the references' contrasts over
        half their 90th percentile.
    intact : ndarray or None
        At each coding site, the (soft) number of its inner references that
        are lit with their rim facing it intact (:func:`rim_states`); None
        when the rims were not read.
    rim_sharpness : float
        The rims' sharpness (:data:`RIM_SHARP`); NaN when not read.
    """

    contrast: np.ndarray
    lit: np.ndarray
    p_lit: np.ndarray
    hidden: np.ndarray
    llr: np.ndarray
    sigma: float
    lit_image: float = math.nan
    intact: np.ndarray | None = None
    rim_sharpness: float = math.nan

    @property
    def noisy(self) -> bool:
        """Whether the noise reaches :data:`MAX_NOISE_TO_LIT` of the lit level."""
        return not self.sigma < MAX_NOISE_TO_LIT * self.lit_image


def _box_sum(a: np.ndarray, r: int) -> np.ndarray:
    """Sums of ``a`` over the ``(2 r + 1)`` square windows centred on each element
    (zero beyond the edges); ``a`` may be a stack ``[k, n1, n2]`` of arrays,
    summed plane by plane.  Two running sums (separable), a pass each."""
    w = 2 * r + 1
    size = (1,) * (a.ndim - 2) + (w, w)
    return ndimage.uniform_filter(a, size, mode="constant") * float(w * w)


def _bilinear(table: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``table`` interpolated at fractional indices ``(i, j)`` (within its shape)."""
    i0 = np.minimum(np.floor(i).astype(int), table.shape[0] - 2)
    j0 = np.minimum(np.floor(j).astype(int), table.shape[1] - 2)
    fi, fj = i - i0, j - j0
    return ((1 - fi) * (1 - fj) * table[i0, j0] + fi * (1 - fj) * table[i0 + 1, j0]
            + (1 - fi) * fj * table[i0, j0 + 1] + fi * fj * table[i0 + 1, j0 + 1])


def _sigmoid(g: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * g))


def _contrast_noise(x: np.ndarray, ref: np.ndarray) -> float:
    """Noise of one dot contrast, from pairs of adjacent always-present dots.

    The difference of two neighbours has twice the variance of one and, for
    Gaussian noise, is independent of their mean: pairs are kept where their
    mean is lit (over half the 90th percentile of the references), which
    drops the hidden ones without biasing the spread.  Robust (MAD).
    """
    values = x[ref]
    if values.size < 4:
        return 0.0
    top = float(np.percentile(values, 90))
    diffs = []
    # Each site against its next neighbour down, then across (views, no copies).
    for here, other, both in ((x[:-1], x[1:], ref[:-1] & ref[1:]),
                              (x[:, :-1], x[:, 1:], ref[:, :-1] & ref[:, 1:])):
        keep = both & (0.5 * (here + other) > 0.5 * top)
        diffs.append((here - other)[keep])
    d = np.concatenate(diffs)
    if d.size < 8:
        return 0.0
    # The quartile of |d|, not its median: under blur two neighbours differ
    # by the light their own neighbours (coded or not) spill on them, and at
    # least a quarter of the pairs see the same neighbours.
    return float(np.percentile(np.abs(d), 25)) / (0.3186 * math.sqrt(2.0))


def _log_flat(x, lo, hi, sigma):
    """Log density of a flat distribution on ``[lo, hi]`` seen through noise ``sigma``
    (Gaussian falloff beyond the ends, normalised to the normal's constants)."""
    span = np.maximum(hi - lo, 0.0) + 2.0 * sigma
    outside = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    return -np.log(span) - 0.5 * (outside / sigma) ** 2 + 0.5 * math.log(2 * math.pi)


def _presence_llr(x, lit, sigma, eps):
    """LLR of "a dot is drawn" for contrasts ``x``, lit level ``lit``, noise ``sigma``
    and chance ``eps`` that a drawn dot is hidden.

    A drawn dot reads ``lit`` (visible), 0 (hidden), or, with chance
    :data:`PARTLY_HIDDEN`, anything between (an occluder's edge across it).
    An absent dot reads 0; with chance :data:`EDGE_ARTEFACT` anything up to a
    quarter of ``lit`` (an occluder darker than the background across some
    of its cell corners), as densely as a part-hidden drawn dot there, so
    that such a reading says nothing; and with chance :data:`ARTEFACT`
    anything up to ``lit`` (a bright defect).  Densities are per
    ``log sigma``: the normal's constants cancel.
    """
    lit = np.maximum(lit, 0.0)
    log_n0 = -0.5 * (x / sigma) ** 2 - math.log(sigma)
    log_n1 = -0.5 * ((x - lit) / sigma) ** 2 - math.log(sigma)
    flat = _log_flat(x, 0.0, lit, sigma)
    low = _log_flat(x, 0.0, 0.25 * lit, sigma)
    eps = np.clip(eps, 1e-6, 1.0 - PARTLY_HIDDEN - 1e-6)
    one = np.logaddexp(np.logaddexp(np.log1p(-eps - PARTLY_HIDDEN) + log_n1,
                                    np.log(eps) + log_n0), math.log(PARTLY_HIDDEN) + flat)
    zero = np.logaddexp(np.logaddexp(math.log1p(-ARTEFACT - EDGE_ARTEFACT) + log_n0,
                                     math.log(EDGE_ARTEFACT) + low), math.log(ARTEFACT) + flat)
    return one - zero


def rim_states(th: Thumbnails, ref: np.ndarray, lit: np.ndarray, p_lit: np.ndarray,
               source: RimSource) -> tuple["RimStates | None", float]:
    """Which always-present dots are lit with their rim intact, per direction.

    Returns ``(states, sharpness)``: ``states`` (:class:`RimStates`) holds,
    at each reference read, its chance of being lit times whether its rim
    reads intact on the side of direction ``k`` (of :func:`sample_rims`; the least
    of the boxes in that direction and 45 degrees either side reaches
    :data:`RIM_INTACT` of what the image's lit references read there); the
    references with under a tenth of a chance of being lit are not read
    (their weight is 0).  ``sharpness`` is :data:`RIM_SHARP`'s measure.  ``(None, nan)``
    with fewer than 8 lit references.
    """
    # The dark references' rims count for nothing (their chance of being lit
    # weighs them): only those with a tenth of a chance of being lit are read.
    ii, jj = np.nonzero(ref & (p_lit >= 0.1))
    level = lit[ii, jj]
    good = (p_lit[ii, jj] > 0.9) & (level > 0)
    if np.count_nonzero(good) < 8:
        return None, math.nan
    rim = sample_rims(source, th.k1[ii], th.k2[jj])
    rim -= th.mean_bg[ii, jj][:, None]  # the rim's contrast
    good &= np.isfinite(rim).all(axis=1)
    n_good = int(np.count_nonzero(good))
    if n_good < 8:
        return None, math.nan
    # What an intact rim reads in each direction, per unit of lit level (the
    # pixel grid makes the boxes of the diagonals read a little
    # differently), from up to 256 lit references; the sharpness from up to
    # 128 of them.
    some = np.flatnonzero(good)[:: max(1, n_good // 256)]
    full = np.median(rim[some] / level[some, None], axis=0)
    if not (full > 0).all():
        return None, math.nan
    some = some[:: max(1, some.size // 128)]
    out = sample_rims(source, th.k1[ii[some]], th.k2[jj[some]], RIM_OUTSIDE)
    with np.errstate(invalid="ignore", divide="ignore"):
        drop = (rim[some] - out + th.mean_bg[ii[some], jj[some]][:, None]) \
            / (level[some, None] * full)
    drop = drop[np.isfinite(drop)]
    sharp = float(np.median(drop)) if drop.size else math.nan
    # The least of the three boxes facing each direction, against what an
    # intact rim reads there (NaN, out of the image, is not intact).
    rim *= 1.0 / full
    ext = rim[:, [7, 0, 1, 2, 3, 4, 5, 6, 7, 0]]
    least = np.minimum(np.minimum(ext[:, :-2], ext[:, 1:-1]), ext[:, 2:])
    with np.errstate(invalid="ignore"):
        state = least >= (RIM_INTACT * level)[:, None]
    return RimStates(ii, jj, state * p_lit[ii, jj][:, None], ref.shape), sharp


@dataclass(frozen=True)
class RimStates:
    """The rims read by :func:`rim_states`: at references ``(i, j)`` (thumbnail
    indices), ``intact[n, k]`` is the chance of being lit times whether the
    side of direction ``k`` (of :func:`sample_rims`) reads intact."""

    i: np.ndarray
    j: np.ndarray
    intact: np.ndarray
    shape: tuple

    def grid(self) -> np.ndarray:
        """``intact`` laid out like the thumbnails, ``[n1, n2, 8]`` (0 elsewhere)."""
        out = np.zeros((self.shape[0] * self.shape[1], 8))
        out[self.i * self.shape[1] + self.j] = self.intact
        return out.reshape(self.shape + (8,))

    def toward(self) -> np.ndarray:
        """At each site, the sum over the references next to it of their
        ``intact`` on the side facing it: the reference at ``r`` faces the
        site ``r + step_k`` with its side ``k``."""
        n1, n2 = self.shape
        i = self.i[:, None] + _RIM_STEPS[None, :, 0]
        j = self.j[:, None] + _RIM_STEPS[None, :, 1]
        ok = (i >= 0) & (i < n1) & (j >= 0) & (j < n2)
        return np.bincount((i * n2 + j)[ok], weights=self.intact[ok],
                           minlength=n1 * n2).reshape(n1, n2)


def dot_evidence(th: Thumbnails, sync: GlobalCell, rims: RimSource | None = None) -> DotEvidence:
    """The evidence of every dot site, against the always-present dots near it.

    Notes
    -----
    The paper's coding ratio (eq. 16) compares a coding dot with the
    foreground and background of its own image region.  Here it is made
    probabilistic and local:

    1. the contrast ``x`` of each dot site is its centre minus its cell
       corners (eq. 5's background), so a slow change of light cancels,
       less the mean contrast of the always-missing corners (0, 0) of the
       window, which under blur catch light from the dots around them as
       an absent coding dot does;
    2. the lit level ``L`` around each site is the mean contrast of the lit
       always-present dots of a window of :data:`LIT_WINDOW`, found by a
       few rounds of a two-level (lit or dark) mixture, which leaves the
       hidden ones out; the noise ``sigma`` of a contrast comes from pairs of
       adjacent lit references (:func:`_contrast_noise`);
    3. a dot drawn at a site reads ``L`` if it is visible and dark (as an
       absent dot) if it is hidden, with the chance ``eps`` of
       :data:`HIDDEN_GIVEN_REFERENCES` given how many of the always-present
       dots within sqrt(5) periods are dark.  So
       ``LLR = log((1 - eps) exp(L (x - L / 2) / sigma^2) + eps)``:
       a dark site among lit references is a confident 0 (``eps`` small),
       one among dark references says nothing (``eps`` near 1, ``L`` near 0);
       references out of the image say nothing: the rings are scaled to
       those in view (the inner one from 2, the outer one from 3), and a
       dot with an inner reference out of view takes ``1 - (1 - eps)^2``;
    4. with ``rims`` (the image the thumbnails come from), the references'
       rims are read too (:func:`rim_states`), in images with at least
       :data:`RIM_FROM` of their references dark and sharp rims
       (:data:`RIM_SHARP`): a site whose three inner references are lit
       with their rims facing it intact, or lit with one clipped, takes
       ``eps`` from :data:`HIDDEN_GIVEN_RIMS`.  Without ``rims`` (or
       where they are not read) the evidence is the same as before, bit
       for bit.
    """
    a = sync.site(0, th.k1)[:, None]
    b = sync.site(1, th.k2)[None, :]
    # Always present: cell sites (0, 2), (2, 0) and (2, 2).
    present = (a != 1) & (b != 1) & ((a == 2) | (b == 2))
    with np.errstate(invalid="ignore"):
        x = th.mean_fg - th.mean_bg
    seen = np.isfinite(x)
    # The dark level: the always-missing corners (0, 0) of the window, which
    # under blur catch light from the dots around them as an absent coding
    # dot does (0 on a sharp image).
    missing = (a == 0) & (b == 0) & seen
    n_missing, dark = _box_sum(np.stack([missing.astype(float), np.where(missing, x, 0.0)]),
                               LIT_WINDOW)
    dark = dark / np.maximum(n_missing, 1.0)
    x = x - np.maximum(dark, 0.0)
    ref = present & seen
    xz = np.where(seen, x, 0.0)
    values = xz[ref]
    top = float(np.percentile(values, 90)) if values.size else 0.0
    sigma = max(_contrast_noise(x, ref), 0.02 * abs(top), 1e-12)

    refs = ref.astype(float)
    n_win, lit = _box_sum(np.stack([refs, refs * xz]), LIT_WINDOW)
    lit = lit / np.maximum(n_win, 1.0)
    x_ref = xz[ref]
    inv_var = 1.0 / sigma**2

    def lit_chance(level):
        # Chance that each reference is lit, given the lit level (0 elsewhere).
        out = np.zeros(ref.shape)
        at = level[ref]
        out[ref] = _sigmoid(at * (x_ref - 0.5 * at) * inv_var)
        return out

    for _ in range(4):
        p_lit = lit_chance(lit)
        weight, total = _box_sum(np.stack([p_lit, p_lit * xz]), LIT_WINDOW)
        # Fewer than one lit reference in the window: keep the plain mean.
        lit = np.where(weight >= 1.0, total / np.maximum(weight, 1e-12), lit)
    lit = np.maximum(lit, 0.0)
    p_lit = lit_chance(lit)
    # The image's lit level: the references over half their 90th percentile.
    bright = values[values > 0.5 * top]
    lit_image = median(bright) if bright.size else 0.0
    dark_region = lit < LIT_FLOOR * lit_image

    both = np.stack([refs, np.where(ref, 1.0 - p_lit, 0.0)])
    n_in, dark_in = ndimage.correlate(both, _INNER_RING[None], mode="constant")
    n_out, dark_out = ndimage.correlate(both, _OUTER_RING[None], mode="constant")
    # Rings scaled to the references in view (out of the image, a reference
    # says nothing): the inner ring to 3 when 2 or more of its references are
    # in view, the outer one to 5 when 3 or more are; with fewer, those out
    # of view count as dark.
    scale_in = n_in >= 2
    inner = np.clip(np.where(scale_in, 3.0 * dark_in / np.maximum(n_in, 1.0),
                             dark_in + 3.0 - n_in), 0.0, 3.0)
    outer = np.clip(np.where(n_out >= 3, 5.0 * dark_out / np.maximum(n_out, 1.0),
                             dark_out + 5.0 - n_out), 0.0, 5.0)
    # The chance of being hidden and the LLR of the coding sites in view
    # only (NaN elsewhere): the lines read nothing else.
    coding = seen & ((a == 1) | (b == 1))
    table = np.asarray(HIDDEN_GIVEN_REFERENCES)
    # The image's occluded fraction, estimated as the share of its references
    # that read under half its lit level.
    share = float(np.count_nonzero(values < 0.5 * lit_image)) / max(values.size, 1)
    intact, sharp = (None, math.nan) if rims is None or share < RIM_FROM \
        else rim_states(th, ref, lit, p_lit, rims)
    if intact is not None and sharp >= RIM_SHARP:
        # All three inner references lit with their rims facing the site
        # intact, or lit with one clipped: the table's first row, split.
        # Scaled to the inner references in view, as the count of dark ones.
        intact = intact.toward()
        n_intact = np.where(scale_in, 3.0 * intact / np.maximum(n_in, 1.0), intact)
        clear = np.clip(n_intact[coding] - 2.0, 0.0, 1.0)
        rows = np.asarray(HIDDEN_GIVEN_RIMS)[np.searchsorted(RIM_FRACTION_ROWS, share)]
        table = np.vstack([rows[1], table[1:]])
        steps = np.arange(table.shape[1])
        eps_at = (clear * np.interp(outer[coding], steps, rows[0])
                  + (1.0 - clear) * _bilinear(table, inner[coding], outer[coding]))
    else:
        intact = None
        eps_at = _bilinear(table, inner[coding], outer[coding])
    # With an inner reference out of the image, a dot is hidden more often
    # than with all three in view and lit (on the masks, 1.6 to 1.9 times at
    # 10 to 70 % occluded, ``hidden_table --border``): as if by either of two
    # such chances.
    edge = (scale_in & (n_in < 3))[coding]
    eps_at = np.where(edge, 1.0 - (1.0 - eps_at) ** 2, eps_at)
    at = _presence_llr(xz[coding], lit[coding], sigma, eps_at)
    # Among mostly dark references a dark site is an erasure: the dots of a
    # line under one occluder are not independent votes.  A lit one still counts.
    at = np.where(eps_at >= ERASURE_HIDDEN, np.maximum(at, 0.0), at)
    # Where the window holds no lit reference, its lit level is whatever
    # the dark reads (an occluder darker than the background, or its edge
    # across the cell corners, reads a few percent): no evidence at all.
    at = np.where(dark_region[coding], 0.0, at)
    llr = np.full(seen.shape, np.nan)
    llr[coding] = np.clip(at, -DOT_LLR_CLIP, DOT_LLR_CLIP)
    eps = np.full(seen.shape, np.nan)
    eps[coding] = eps_at
    return DotEvidence(np.where(seen, x, np.nan), lit, p_lit, eps, llr, sigma, lit_image,
                       intact, sharp)


def coding_lines(th: Thumbnails, sync: GlobalCell,
                 rims: RimSource | None = None) -> tuple[CodingLines, CodingLines, dict]:
    """Coding ratio, soft decision and place of every coding line of both axes.

    For the coding line of group ``m`` on axis 1, the coding dots are the
    cell sites (1, 0) and (1, 2), which code for axis 1 only; the centre
    site (1, 1), which codes for both, is left out as in the paper.  The
    coding ratio (eq. 16) takes its references per coding cell: the
    foreground is the mean of the always-present sites (0, 2), (2, 0) and
    (2, 2), the background the always-missing corner (0, 0).  The line's
    LLR is the sum of its coding dots' (:func:`dot_evidence`), each read
    against the always-present dots around it.  Axis 2 is the same with
    the sites transposed.

    Returns the two :class:`CodingLines` and a dict of diagnostics: the noise
    scale of the dot contrasts, the cell references and the group offsets.
    """
    ev = dot_evidence(th, sync, rims)
    fg, cnt, g1_min, g2_min, dot_llr = _cells(th, sync, ev.llr)
    present = _sites(fg, _PRESENT_SITES)
    n_present = _sites(cnt, _PRESENT_SITES)
    usable = (n_present > 0) & np.isfinite(present)
    n_usable = usable.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref_fg = np.where(n_usable > 0, np.where(usable, present, 0.0).sum(axis=-1)
                          / np.maximum(n_usable, 1), np.nan)
    ref_bg = np.where(cnt[..., 0, 0] > 0, fg[..., 0, 0], np.nan)
    contrast_all = ref_fg - ref_bg
    contrast_all = contrast_all[np.isfinite(contrast_all)]
    typical = median(np.abs(contrast_all)) if contrast_all.size else 0.0
    hidden_refs = ev.p_lit[np.isfinite(ev.contrast) & (ev.p_lit > 0)]

    args = []
    for axis in (0, 1):
        sites = _CODING_SITES[axis]
        c, n, llr = (_sites(v, sites) for v in (fg, cnt, dot_llr))
        f, bgr = ref_fg, ref_bg
        if axis == 1:
            c, n, llr = (v.transpose(1, 0, 2) for v in (c, n, llr))
            f, bgr = f.T, bgr.T
        args.append((c, n, llr, f, bgr, (g1_min, g2_min)[axis], sync.sign[axis],
                     sync.corner[axis]))
    # The centre dot (1, 1) of a cell is drawn when both its lines code 1:
    # with the chance p that the crossing line codes 1 (from its other
    # dots), its LLR for this line is log(p exp(llr) + 1 - p).
    first = [np.where(np.isfinite(a[2]), a[2], 0.0).sum(axis=(1, 2)) for a in args]
    centre = dot_llr[..., 1, 1]
    lines = []
    for axis in (0, 1):
        crossing = np.clip(first[1 - axis], -CROSSING_LLR_CLIP, CROSSING_LLR_CLIP)
        p = _sigmoid(crossing)
        own = centre if axis == 0 else centre.T
        with np.errstate(invalid="ignore"):
            extra = np.log(p[None, :] * np.exp(own) + 1.0 - p[None, :])
        lines.append(_axis_lines(*args[axis], centre=extra))
    diag = {"sigma": ev.sigma, "typical_contrast": typical,
            "hidden": float(1.0 - hidden_refs.mean()) if hidden_refs.size else math.nan,
            "fg": fg, "cnt": cnt, "ref_fg": ref_fg, "ref_bg": ref_bg,
            "g_min": (g1_min, g2_min), "evidence": ev}
    return lines[0], lines[1], diag

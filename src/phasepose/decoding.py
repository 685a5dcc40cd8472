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
decision: the log-likelihood ratio (LLR) of each coding dot under a
two-level Gaussian model whose noise is measured on the always-present and
always-missing dots of the same image.  Each dot's LLR is clipped so that one
dust speck or occluded dot cannot outvote its line, and a line's LLR is the
sum over its dots.  The run is then placed where the summed agreement is
largest, and the margin to the second-best place is a log-odds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .phase import PhasePlane
from .sequence import CodeMatch, locate_run

__all__ = [
    "Thumbnails",
    "thumbnails",
    "GlobalCell",
    "global_cell",
    "CodingLines",
    "coding_lines",
    "DOT_LLR_CLIP",
]

#: Largest |LLR| (nats) one coding dot may contribute to its line's decision.
DOT_LLR_CLIP = 3.0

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

    @property
    def mean_fg(self) -> np.ndarray:
        """Mean dot-centre intensity ``T_f / N_f`` (eq. 10), NaN where empty."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n_fg > 0, self.fg / np.maximum(self.n_fg, 1), np.nan)

    @property
    def mean_bg(self) -> np.ndarray:
        """Mean background intensity ``T_b / N_b`` (eq. 11), NaN where empty."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.n_bg > 0, self.bg / np.maximum(self.n_bg, 1), np.nan)

    @property
    def ratio(self) -> np.ndarray:
        """Foreground over background ratio ``r`` (eq. 12)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.mean_fg / self.mean_bg


def thumbnails(image: np.ndarray, plane1: PhasePlane, plane2: PhasePlane,
               polarity: int = 1) -> Thumbnails:
    """Build the thumbnail images of ``image`` from two phase planes.

    Parameters
    ----------
    image : ndarray (H, W)
        The image, float.
    plane1, plane2 : PhasePlane
        The fitted phase planes; a dot centre has phase 0 (mod 2 pi) for
        bright dots (``polarity = 1``) and pi for dark dots (``polarity = -1``).
    polarity : {1, -1}
        Bright dots on a dark background (1) or dark on bright (-1).  For
        dark dots the image is inverted so that dots are always the maxima.

    Notes
    -----
    Every pixel's phase constants ``K = round(Phi / 2 pi)`` and wrapped
    phases come from the planes (one multiply-add per pixel), not from the
    band-passed images, so they are exact wherever the lattice is regular.
    """
    h, w = image.shape
    du = np.arange(w, dtype=np.float64) - (w - 1) / 2.0
    dv = np.arange(h, dtype=np.float64) - (h - 1) / 2.0
    shift = 0.0 if polarity > 0 else 0.5
    t1 = plane1(du[None, :], dv[:, None]) / (2 * np.pi) - shift
    t2 = plane2(du[None, :], dv[:, None]) / (2 * np.pi) - shift
    k1 = np.rint(t1)
    k2 = np.rint(t2)
    p1 = np.abs(t1 - k1) * (2 * np.pi)
    p2 = np.abs(t2 - k2) * (2 * np.pi)
    fg_site = (p1 < _CENTRE_SITE) & (p2 < _CENTRE_SITE)
    bg_site = (p1 >= _BACKGROUND_SITE) | (p2 >= _BACKGROUND_SITE)
    k1 = k1.astype(np.int64)
    k2 = k2.astype(np.int64)
    k1_lo, k1_hi = int(k1.min()), int(k1.max())
    k2_lo, k2_hi = int(k2.min()), int(k2.max())
    n1, n2 = k1_hi - k1_lo + 1, k2_hi - k2_lo + 1
    flat = (k1 - k1_lo) * n2 + (k2 - k2_lo)
    vals = image if polarity > 0 else -image
    size = n1 * n2
    fg = np.bincount(flat[fg_site], weights=vals[fg_site], minlength=size).reshape(n1, n2)
    bg = np.bincount(flat[bg_site], weights=vals[bg_site], minlength=size).reshape(n1, n2)
    n_fg = np.bincount(flat[fg_site], minlength=size).reshape(n1, n2)
    n_bg = np.bincount(flat[bg_site], minlength=size).reshape(n1, n2)
    return Thumbnails(np.arange(k1_lo, k1_hi + 1), np.arange(k2_lo, k2_hi + 1), fg, bg, n_fg, n_bg)


# Expected presence of the dot at cell site (a, b): a, b = 0 for the line of
# always-missing corners, 1 for the coding line, 2 for the always-present line.
_CELL_TEMPLATE = np.array([[0.0, 0.5, 1.0],
                           [0.5, 0.25, 0.5],
                           [1.0, 0.5, 1.0]])


@dataclass(frozen=True)
class GlobalCell:
    """The 3x3 global cell (eqs. 13-15) and the synchronisation it gives.

    ``cell[u, v]`` is the mean contrast of dot sites with ``k1 = u`` and
    ``k2 = v`` (mod 3).  The synchronisation says that phase constant ``k``
    of axis ``i`` sits at cell site ``(sign[i] (k - corner[i])) mod 3``
    (0: corner line, 1: coding line, 2: always-present line).
    ``score`` is the correlation of the cell with the expected pattern,
    ``margin`` its excess over the second-best synchronisation.
    """

    cell: np.ndarray
    corner: tuple[int, int]
    sign: tuple[int, int]
    score: float
    margin: float

    def site(self, axis: int, k: np.ndarray) -> np.ndarray:
        """Cell site (0, 1, 2) of phase constants ``k`` of an axis."""
        return (self.sign[axis] * (np.asarray(k) - self.corner[axis])) % 3


def _site_contrast(th: Thumbnails) -> tuple[np.ndarray, np.ndarray]:
    """Per-element dot-site contrast, normalised by a local scale, and its weight."""
    fg, bg = th.mean_fg, th.mean_bg
    contrast = fg - bg
    weight = np.where(np.isfinite(contrast), th.n_fg, 0).astype(float)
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
    r1 = th.k1 % 3
    r2 = th.k2 % 3
    cell = np.zeros((3, 3))
    for u in range(3):
        for v in range(3):
            sel = np.ix_(r1 == u, r2 == v)
            wsum = weight[sel].sum()
            cell[u, v] = (contrast[sel] * weight[sel]).sum() / wsum if wsum > 0 else np.nan
    if not np.all(np.isfinite(cell)) or np.ptp(cell) <= 0:
        return None
    z = (cell - cell.mean()) / cell.std()
    results = []
    for c1 in range(3):
        for c2 in range(3):
            for s1 in (1, -1):
                for s2 in (1, -1):
                    a = (s1 * (np.arange(3) - c1)) % 3
                    b = (s2 * (np.arange(3) - c2)) % 3
                    t = _CELL_TEMPLATE[np.ix_(a, b)]
                    tz = (t - t.mean()) / t.std()
                    results.append((float(np.mean(z * tz)), (c1, c2), (s1, s2)))
    results.sort(key=lambda r: r[0], reverse=True)
    best, second = results[0], results[1]
    return GlobalCell(cell, best[1], best[2], best[0], best[0] - second[0])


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

    def locate(self, depth: int) -> CodeMatch | None:
        """Place the run in the code by maximum likelihood (None if too few lines)."""
        if self.groups.size == 0:
            return None
        span = int(self.groups[-1] - self.groups[0]) + 1
        run = np.zeros(span, dtype=np.uint8)
        weight = np.zeros(span)
        idx = self.groups - self.groups[0]
        run[idx] = self.bits
        weight[idx] = np.abs(self.llr)
        return locate_run(run, depth, weight)


def _cells(th: Thumbnails, sync: GlobalCell):
    """Rearrange thumbnail elements into coding cells ``[m1, m2, a, b]``.

    Returns the mean dot-site intensity, the mean background, the dot-site
    pixel counts, and for each axis the phase constant of every cell row.
    """
    a = sync.site(0, th.k1)
    b = sync.site(1, th.k2)
    # Cell group index along each axis, in target order.
    g1 = (sync.sign[0] * (th.k1 - sync.corner[0]) - a) // 3
    g2 = (sync.sign[1] * (th.k2 - sync.corner[1]) - b) // 3
    m1 = g1 - g1.min()
    m2 = g2 - g2.min()
    n1, n2 = int(m1.max()) + 1, int(m2.max()) + 1
    fg = np.full((n1, n2, 3, 3), np.nan)
    bg = np.full((n1, n2, 3, 3), np.nan)
    cnt = np.zeros((n1, n2, 3, 3))
    mf, mb = th.mean_fg, th.mean_bg
    i1, i2 = np.meshgrid(np.arange(th.k1.size), np.arange(th.k2.size), indexing="ij")
    key = (m1[i1], m2[i2], a[i1], b[i2])
    fg[key] = mf
    bg[key] = mb
    cnt[key] = th.n_fg
    return fg, bg, cnt, int(g1.min()), int(g2.min())


def coding_lines(th: Thumbnails, sync: GlobalCell) -> tuple[CodingLines, CodingLines, dict]:
    """Coding ratio, soft decision and place of every coding line of both axes.

    For the coding line of group ``m`` on axis 1, the coding dots are the
    cell sites (1, 0) and (1, 2), which code for axis 1 only; the centre
    site (1, 1), which codes for both, is left out as in the paper.  The
    references are local, per coding cell: the foreground is the mean of the
    always-present sites (0, 2), (2, 0) and (2, 2), the background the
    always-missing corner (0, 0).  Axis 2 is the same with the sites
    transposed.

    Returns the two :class:`CodingLines` and a dict of diagnostics: the noise
    scale used for the LLRs and the group offsets.
    """
    fg, bg, cnt, g1_min, g2_min = _cells(th, sync)
    present = np.stack([fg[..., 0, 2], fg[..., 2, 0], fg[..., 2, 2]], axis=-1)
    n_present = np.stack([cnt[..., 0, 2], cnt[..., 2, 0], cnt[..., 2, 2]], axis=-1)
    usable = (n_present > 0) & np.isfinite(present)
    n_usable = usable.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref_fg = np.where(n_usable > 0, np.where(usable, present, 0.0).sum(axis=-1)
                          / np.maximum(n_usable, 1), np.nan)
    ref_bg = np.where(cnt[..., 0, 0] > 0, fg[..., 0, 0], np.nan)
    # Noise of one dot-site mean: spread of the always-present dots about
    # their cell's reference (robust), pooled over the image.
    dev = present - ref_fg[..., None]
    dev = dev[np.isfinite(dev) & (n_present > 0)]
    contrast_all = ref_fg - ref_bg
    typical = float(np.nanmedian(np.abs(contrast_all))) if np.any(np.isfinite(contrast_all)) else 0.0
    # The deviation of one of three from their mean has 2/3 of its variance.
    sigma = 1.4826 * float(np.median(np.abs(dev))) * math.sqrt(1.5) if dev.size else 0.0
    sigma = max(sigma, 0.02 * typical, 1e-12)

    def axis_lines(coding, coding_n, fg_ref, bg_ref, g_min, k_of_group, sign, corner):
        # coding: [m_axis, m_other, 2] intensities of the two coding dots per cell.
        contrast = fg_ref - bg_ref
        ok = (coding_n > 0) & np.isfinite(coding) & np.isfinite(contrast)[..., None] \
            & (contrast[..., None] > 0)
        mid = 0.5 * (fg_ref + bg_ref)[..., None]
        llr = np.where(ok, contrast[..., None] * (coding - mid) / sigma**2, 0.0)
        llr = np.clip(llr, -DOT_LLR_CLIP, DOT_LLR_CLIP)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio_dot = np.where(ok, (coding - bg_ref[..., None]) / contrast[..., None], np.nan)
        llr_line = llr.sum(axis=(1, 2))
        dots = ok.sum(axis=(1, 2))
        pixels = np.where(ok, coding_n, 0).sum(axis=(1, 2))
        wsum = np.where(ok, coding_n, 0).sum(axis=(1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.nansum(np.where(ok, ratio_dot * coding_n, 0), axis=(1, 2)) / wsum
            line_contrast = np.nansum(np.where(ok, contrast[..., None] * coding_n, 0),
                                      axis=(1, 2)) / wsum
        ratio = np.where(wsum > 0, ratio, np.nan)
        groups = np.arange(coding.shape[0]) + g_min
        keep = dots > 0
        k = sign * (3 * groups + 1) + corner  # sign * (k - corner) = 3 m + 1
        return CodingLines(groups[keep], k[keep], ratio[keep], llr_line[keep],
                           line_contrast[keep], dots[keep], pixels[keep].astype(int))

    c1 = np.stack([fg[..., 1, 0], fg[..., 1, 2]], axis=-1)
    n1 = np.stack([cnt[..., 1, 0], cnt[..., 1, 2]], axis=-1)
    lines1 = axis_lines(c1, n1, ref_fg, ref_bg, g1_min, None, sync.sign[0], sync.corner[0])
    c2 = np.stack([fg[..., 0, 1], fg[..., 2, 1]], axis=-1).transpose(1, 0, 2)
    n2 = np.stack([cnt[..., 0, 1], cnt[..., 2, 1]], axis=-1).transpose(1, 0, 2)
    lines2 = axis_lines(c2, n2, ref_fg.T, ref_bg.T, g2_min, None, sync.sign[1], sync.corner[1])
    diag = {"sigma": sigma, "typical_contrast": typical, "fg": fg, "cnt": cnt,
            "ref_fg": ref_fg, "ref_bg": ref_bg, "g_min": (g1_min, g2_min)}
    return lines1, lines2, diag

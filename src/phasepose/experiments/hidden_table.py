"""How often a coding dot is hidden, given which always-present dots around it are.

The measurement behind :data:`phasepose.decoding.HIDDEN_GIVEN_REFERENCES`:
the occlusion masks of the simulator (:func:`phasepose.simulator.occlusion_mask`,
the paper's black discs) are sampled on a square lattice of the scene's
period, at a random angle and offset, and for every coding dot (cell sites
(1, 0) and (1, 2) and their transposes) the state of the always-present dots
of its inner ring (within sqrt(2) periods, 3 of them) and outer ring (sqrt(2)
to sqrt(5), 4 or 5) is counted.  The result is the observed chance that the
dot is hidden, per (inner dark, outer dark) count.

:func:`measure_lines` measures what is behind
:data:`phasepose.decoding.DARK_LINE_BONUS`: on the same masks, the decoder's
evidence for 0 of a coding line that reads dark all along (its dots' LLRs
from the table, summed as the decoder sums them) against how often a line
that codes 1 there would be hidden all along.

From the shell::

    python -m phasepose.experiments.hidden_table --scene paper --size 1024 \\
        --fractions 0.1 0.4 0.7 --plot docs/images/robustness-hidden-table.png
    python -m phasepose.experiments.hidden_table --lines --scene paper --size 1024 \\
        --fractions 0.5 0.6 0.7 --masks 200
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from ..simulator import occlusion_mask
from .common import scene as get_scene

__all__ = ["measure", "measure_border", "measure_lines", "measure_rims",
           "measure_lines_rendered", "rim_table", "upper_limit", "LINE_BINS", "ROW_KEYS", "main"]

_PRESENT = {(0, 2), (2, 0), (2, 2)}
_CODING = ((1, 0), (1, 2), (0, 1), (2, 1))


def _rings(site):
    inner, outer = [], []
    for d1 in range(-2, 3):
        for d2 in range(-2, 3):
            r2 = d1 * d1 + d2 * d2
            if 0 < r2 <= 5 and ((site[0] + d1) % 3, (site[1] + d2) % 3) in _PRESENT:
                (inner if r2 <= 2 else outer).append((d1, d2))
    return inner, outer


def _sample(mask, a, b, size, period, offset, c, s):
    """The mask (1 hidden, 0 visible, -1 out of view) at lattice points ``(a, b)``."""
    x = size / 2 + (a * period + offset[0]) * c - (b * period + offset[1]) * s
    y = size / 2 + (a * period + offset[0]) * s + (b * period + offset[1]) * c
    xi, yi = np.rint(x).astype(int), np.rint(y).astype(int)
    ok = (xi >= 0) & (xi < size) & (yi >= 0) & (yi < size)
    v = np.full(a.shape, -1)
    v[ok] = mask[yi[ok], xi[ok]]
    return v


def measure(fraction: float, *, scene_name: str = "paper", size: int = 1024, masks: int = 40,
            seed: int = 0):
    """Counts ``(dots, hidden)`` of coding dots per (inner dark 0-3, outer dark 0-5).

    The outer count is scaled to 5 (a dot of sites (1, 2) has 4 outer
    references) and rounded.
    """
    view = get_scene(scene_name)
    period = view.period_px(size)
    rng = np.random.default_rng(seed)
    dots = np.zeros((4, 6), dtype=np.int64)
    hidden = np.zeros((4, 6), dtype=np.int64)
    n = int(0.75 * size / period) + 6
    i, j = np.meshgrid(np.arange(-n, n), np.arange(-n, n), indexing="ij")
    for _ in range(masks):
        mask = occlusion_mask((size, size), fraction, radius=view.occlusion_radius,
                              seed=int(rng.integers(2**31)))
        theta = rng.uniform(0, math.pi)
        frame = (size, period, rng.uniform(0, 3 * period, 2), math.cos(theta), math.sin(theta))

        def at(a, b, mask=mask, frame=frame):
            return _sample(mask, a, b, *frame)

        here = at(i, j)
        for site in _CODING:
            inner, outer = _rings(site)
            sel = (i % 3 == site[0]) & (j % 3 == site[1]) & (here >= 0)
            d_in = np.zeros(i.shape, int)
            d_out = np.zeros(i.shape, int)
            for d1, d2 in inner + outer:
                v = at(i + d1, j + d2)
                sel &= v >= 0
                if (d1, d2) in inner:
                    d_in += v == 1
                else:
                    d_out += v == 1
            d_out = np.rint(5.0 * d_out / len(outer)).astype(int)
            np.add.at(dots, (d_in[sel], d_out[sel]), 1)
            np.add.at(hidden, (d_in[sel], d_out[sel]), here[sel] == 1)
    return dots, hidden


def measure_border(fraction: float, *, scene_name: str = "paper", size: int = 1024,
                   masks: int = 40, seed: int = 0):
    """Counts ``(dots, hidden)`` of coding dots whose inner references in view
    are visible and whose outer ones in view (3 or more) too: ``"border"``,
    one inner reference out of the image; ``"inside"``, all of them in view.

    What is behind the chance that :func:`phasepose.decoding.dot_evidence`
    gives a dot with an inner reference out of the image.
    """
    view = get_scene(scene_name)
    period = view.period_px(size)
    rng = np.random.default_rng(seed)
    counts = {"border": [0, 0], "inside": [0, 0]}
    n = int(0.75 * size / period) + 6
    i, j = np.meshgrid(np.arange(-n, n), np.arange(-n, n), indexing="ij")
    for _ in range(masks):
        mask = occlusion_mask((size, size), fraction, radius=view.occlusion_radius,
                              seed=int(rng.integers(2**31)))
        theta = rng.uniform(0, math.pi)
        frame = (size, period, rng.uniform(0, 3 * period, 2), math.cos(theta), math.sin(theta))
        here = _sample(mask, i, j, *frame)
        for site in _CODING:
            inner, outer = _rings(site)
            sel = (i % 3 == site[0]) & (j % 3 == site[1]) & (here >= 0)
            tally = []
            for ring in (inner, outer):
                states = [_sample(mask, i + d1, j + d2, *frame) for d1, d2 in ring]
                tally.append((sum(v >= 0 for v in states), sum(v == 0 for v in states)))
            (n_in, lit_in), (n_out, lit_out) = tally
            clear = sel & (lit_in == n_in) & (lit_out == n_out) & (n_out >= 3)
            for key, want in (("border", clear & (n_in == 2)),
                              ("inside", clear & (n_in == 3) & (n_out == len(outer)))):
                counts[key][0] += int(want.sum())
                counts[key][1] += int(np.count_nonzero(here[want] == 1))
    return {key: tuple(value) for key, value in counts.items()}


#: Bins (nats) of a dark line's summed evidence for 0, for :func:`measure_lines`.
LINE_BINS = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 12.0, math.inf)


def measure_lines(fraction: float, *, scene_name: str = "paper", size: int = 1024,
                  masks: int = 200, placements: int = 4, seed: int = 1):
    """Counts ``(lines, hidden)`` per bin of :data:`LINE_BINS` of the decoder's
    evidence for 0 of a coding line that reads dark all along.

    For every coding line of a lattice laid at random on each mask (``placements``
    times), each of its dots in view reads dark (as under an occluder or as an
    absent dot); its LLR is the decoder's (:func:`phasepose.decoding._presence_llr`
    for a reading of 0, at a lit level of 3754 with the noise floor of 2 %, and
    ``eps`` from the table for its references' state on the mask, with the
    erasure and dark-window rules), and the line's evidence for 0 is minus their
    sum, the centre dots included where the crossing line (drawn at random)
    codes 1.  ``hidden`` counts the lines whose dots (those a line coding 1 would
    draw) are all covered: how often a 1 would read so.
    """
    from .. import decoding as dec

    view = get_scene(scene_name)
    period = view.period_px(size)
    rng = np.random.default_rng(seed)
    n = int(0.75 * size / period) + 4
    i, j = np.meshgrid(np.arange(-n, n), np.arange(-n, n), indexing="ij")
    a, b = i % 3, j % 3
    present = (a != 1) & (b != 1) & ((a == 2) | (b == 2))
    table = np.asarray(dec.HIDDEN_GIVEN_REFERENCES)
    lit, sigma = 3754.0, 0.02 * 3754.0
    edges = np.asarray(LINE_BINS)
    lines = np.zeros(edges.size - 1, dtype=np.int64)
    hidden = np.zeros(edges.size - 1, dtype=np.int64)
    for _ in range(masks):
        mask = occlusion_mask((size, size), fraction, radius=view.occlusion_radius,
                              seed=int(rng.integers(2**31)))
        for _ in range(placements):
            theta = rng.uniform(0, math.pi)
            offset = rng.uniform(0, 3 * period, 2)
            c, s = math.cos(theta), math.sin(theta)
            x = size / 2 + (i * period + offset[0]) * c - (j * period + offset[1]) * s
            y = size / 2 + (i * period + offset[0]) * s + (j * period + offset[1]) * c
            edge = period / 6
            view_ = (x >= edge) & (x < size - edge) & (y >= edge) & (y < size - edge)
            xi = np.clip(np.rint(x).astype(int), 0, size - 1)
            yi = np.clip(np.rint(y).astype(int), 0, size - 1)
            cov = mask[yi, xi] & view_
            ref = present & view_
            refs, dark = ref.astype(float), (ref & cov).astype(float)
            n_in, d_in, n_out, d_out = (ndimage.correlate(v, k, mode="constant")
                                        for k in (dec._INNER_RING, dec._OUTER_RING)
                                        for v in (refs, dark))
            inner = np.clip(d_in + 3.0 - n_in, 0.0, 3.0)
            outer = np.clip(np.where(n_out >= 3, 5.0 * d_out / np.maximum(n_out, 1.0),
                                     d_out + 5.0 - n_out), 0.0, 5.0)
            eps = dec._bilinear(table, inner, outer)
            llr = dec._presence_llr(np.zeros_like(eps), np.full_like(eps, lit), sigma, eps)
            llr = np.where(eps >= dec.ERASURE_HIDDEN, np.maximum(llr, 0.0), llr)
            lit_refs = dec._box_sum((ref & ~cov).astype(float), dec.LIT_WINDOW)
            llr = np.clip(np.where(lit_refs < 0.5, 0.0, llr), -dec.DOT_LLR_CLIP,
                          dec.DOT_LLR_CLIP)
            _tally_lines(lines, hidden, edges, a, b, llr, cov, view_, rng)
    return lines, hidden


def _tally_lines(lines, hidden, edges, a, b, llr, covered, seen, rng) -> None:
    """Bin, in place, every coding line (rows of ``a``, then of ``b.T``) with 6
    sites or more in view by its evidence for 0 if all its drawn dots read dark
    (``llr`` summed; a centre dot is drawn where a crossing line drawn at random
    codes 1), and count those of a bin that ``covered`` hides all along."""
    for sites, along, ev, cov, view_ in ((a, b, llr, covered, seen),
                                         (b.T, a.T, llr.T, covered.T, seen.T)):
        crossing = rng.integers(0, 2, size=ev.shape[1]) == 1
        for r in np.flatnonzero(sites[:, 0] == 1):
            drawn = view_[r] & ((along[r] != 1) | crossing)
            if np.count_nonzero(view_[r]) < 6:
                continue
            k = np.searchsorted(edges, -float(ev[r][drawn].sum()), side="right") - 1
            if 0 <= k < lines.size:
                lines[k] += 1
                hidden[k] += bool(np.all(cov[r][drawn]))


#: The states of :func:`measure_rims`.
ROW_KEYS = ("intact", "clipped", "all lit", "one dark, two intact", "one dark, not", "one dark")


def measure_rims(fraction: float, *, scene_name: str = "paper", size: int = 1024,
                 images: int = 40, seed: int = 11, blur: float = 0.0):
    """Counts ``(dots, hidden)`` of coding dots per state of their references,
    as the decoder reads them on rendered occluded images.

    Each image is a random pose of the experiments' target, rendered with the
    nominal camera, ``fraction`` occluded and a Gaussian blur of ``blur``
    periods, and measured by the default :class:`~phasepose.Detector`; for
    every coding site in view whose references are all in view, the state is
    read from the decoder's own :class:`~phasepose.decoding.DotEvidence`
    and the truth from the occlusion mask at the site's centre.  Returns a
    dict of ``(dots, hidden)`` arrays over the outer dark count 0-5 (rounded):
    ``"intact"`` (three inner references lit, each rim facing the site
    intact), ``"clipped"`` (three lit, not all intact), ``"all lit"``
    (either, the table's first row), and the count of images whose rims
    were read (``"sharp"``) out of ``"images"``.
    """
    from .. import decoding as dec
    from ..detector import Detector
    from ..simulator import render
    from .common import TARGET, camera, random_pose, trial_rng

    view = get_scene(scene_name)
    period = view.period_px(size)
    counts = {k: (np.zeros(6, np.int64), np.zeros(6, np.int64))
              for k in ROW_KEYS}
    counts["sharp"] = 0
    counts["images"] = 0
    for n in range(images):
        rng = trial_rng(seed, n)
        pose = random_pose(rng, size, scene_name=view)
        deg = camera(occlusion=fraction, occlusion_radius=view.occlusion_radius,
                     blur_sigma=blur * period)
        image, masks = render(TARGET, pose, (size, size), deg, seed=int(rng.integers(2**32)),
                              return_masks=True)
        st = Detector(TARGET, mirrored=pose.mirrored).measure(image, keep_steps=True).stages
        if st.codes is None:
            continue
        counts["images"] += 1
        ev, th, cell = st.codes.references["evidence"], st.sync.thumbnails, st.sync.cell
        if ev.intact is None:
            continue
        counts["sharp"] += 1
        a = cell.site(0, th.k1)[:, None]
        b = cell.site(1, th.k2)[None, :]
        seen = np.isfinite(ev.contrast)
        ref = (a != 1) & (b != 1) & ((a == 2) | (b == 2)) & seen
        refs = ref.astype(float)
        dark = np.where(ref, 1.0 - ev.p_lit, 0.0)
        n_in, d_in, n_out, d_out = (ndimage.correlate(v, k, mode="constant")
                                    for k in (dec._INNER_RING, dec._OUTER_RING)
                                    for v in (refs, dark))
        pattern = ((a != 1) & (b != 1) & ((a == 2) | (b == 2))).astype(float)
        full_in, n_all_out = (ndimage.correlate(pattern, k, mode="constant")
                              for k in (dec._INNER_RING, dec._OUTER_RING))
        coding = seen & ((a == 1) | (b == 1)) & (n_in == full_in) & (n_out == n_all_out)
        shift = 0.0 if st.sync.polarity > 0 else 0.5
        k1 = np.broadcast_to(th.k1[:, None], coding.shape)[coding] + shift
        k2 = np.broadcast_to(th.k2[None, :], coding.shape)[coding] + shift
        du, dv = dec.lattice_points(*st.phase.planes, k1, k2)
        u = np.clip(np.rint(du + (size - 1) / 2).astype(int), 0, size - 1)
        v = np.clip(np.rint(dv + (size - 1) / 2).astype(int), 0, size - 1)
        hidden = masks.occlusion[v, u]
        inner = d_in[coding]
        outer = np.clip(np.rint(5.0 * d_out[coding] / np.maximum(n_out[coding], 1)), 0, 5)
        outer = outer.astype(int)
        lit = inner < 0.5
        one = (inner >= 0.5) & (inner < 1.5)
        intact = ev.intact[coding]
        for key, sel in (("intact", lit & (intact > 2.5)), ("clipped", lit & (intact <= 2.5)),
                         ("all lit", lit), ("one dark, two intact", one & (intact > 1.5)),
                         ("one dark, not", one & (intact <= 1.5)), ("one dark", one)):
            np.add.at(counts[key][0], outer[sel], 1)
            np.add.at(counts[key][1], outer[sel], hidden[sel])
    return counts


def measure_lines_rendered(fraction: float, *, scene_name: str = "paper", size: int = 1024,
                           images: int = 40, seed: int = 13, rims: bool = True):
    """:func:`measure_lines` on rendered images, with the decoder's own
    chance that each coding dot is hidden (``DotEvidence.hidden``, the rims
    read when ``rims``).

    For every coding line in view (both axes; at least 6 coding sites in
    view), the evidence for 0 that its dots would give if all read dark
    (:func:`phasepose.decoding._presence_llr` at a reading of 0, the
    decoder's lit level, noise, erasure and dark-window rules; the centre
    dots where a crossing line drawn at random codes 1), against whether a
    line coding 1 there would be hidden all along (the occlusion mask at
    every dot it would draw).  Returns ``(lines, hidden)`` per bin of
    :data:`LINE_BINS`.
    """
    from .. import decoding as dec
    from ..detector import Detector
    from ..simulator import render
    from .common import TARGET, camera, random_pose, trial_rng

    view = get_scene(scene_name)
    edges = np.asarray(LINE_BINS)
    lines = np.zeros(edges.size - 1, dtype=np.int64)
    hidden = np.zeros(edges.size - 1, dtype=np.int64)
    rng_lines = np.random.default_rng(seed)
    saved = dec.RIM_SHARP
    if not rims:
        dec.RIM_SHARP = math.inf
    try:
        for n in range(images):
            rng = trial_rng(seed, n)
            pose = random_pose(rng, size, scene_name=view)
            deg = camera(occlusion=fraction, occlusion_radius=view.occlusion_radius)
            image, masks = render(TARGET, pose, (size, size), deg,
                                  seed=int(rng.integers(2**32)), return_masks=True)
            st = Detector(TARGET, mirrored=pose.mirrored).measure(image, keep_steps=True).stages
            if st.codes is None:
                continue
            ev, th, cell = st.codes.references["evidence"], st.sync.thumbnails, st.sync.cell
            a = np.broadcast_to(cell.site(0, th.k1)[:, None], ev.hidden.shape)
            b = np.broadcast_to(cell.site(1, th.k2)[None, :], ev.hidden.shape)
            coding = np.isfinite(ev.hidden)
            llr = np.zeros(ev.hidden.shape)
            at = dec._presence_llr(np.zeros(np.count_nonzero(coding)), ev.lit[coding], ev.sigma,
                                   ev.hidden[coding])
            at = np.where(ev.hidden[coding] >= dec.ERASURE_HIDDEN, np.maximum(at, 0.0), at)
            at = np.where(ev.lit[coding] < dec.LIT_FLOOR * ev.lit_image, 0.0, at)
            llr[coding] = np.clip(at, -dec.DOT_LLR_CLIP, dec.DOT_LLR_CLIP)
            shift = 0.0 if st.sync.polarity > 0 else 0.5
            k1 = np.broadcast_to(th.k1[:, None], coding.shape)[coding] + shift
            k2 = np.broadcast_to(th.k2[None, :], coding.shape)[coding] + shift
            du, dv = dec.lattice_points(*st.phase.planes, k1, k2)
            u = np.clip(np.rint(du + (size - 1) / 2).astype(int), 0, size - 1)
            v = np.clip(np.rint(dv + (size - 1) / 2).astype(int), 0, size - 1)
            cov = np.zeros(coding.shape, bool)
            cov[coding] = masks.occlusion[v, u]
            _tally_lines(lines, hidden, edges, a, b, llr, cov, coding, rng_lines)
    finally:
        dec.RIM_SHARP = saved
    return lines, hidden


def upper_limit(hidden: int, dots: int, level: float = 0.95) -> float:
    """One-sided upper confidence limit (Clopper-Pearson) of a rate ``hidden / dots``."""
    from scipy.stats import beta

    if dots == 0:
        return 1.0
    if hidden >= dots:
        return 1.0
    return float(beta.ppf(level, hidden + 1, dots - hidden))


def _round_up(x: float) -> float:
    """``x`` rounded up to two significant digits."""
    if x <= 0:
        return 0.0
    e = math.floor(math.log10(x)) - 1
    return min(1.0, math.ceil(round(x / 10.0**e, 9)) * 10.0**e)


def rim_table(counts: dict, edges=None, reach: float = 0.1):
    """:data:`phasepose.decoding.HIDDEN_GIVEN_RIMS` from :func:`measure_rims`
    counts per occluded fraction (``{fraction: counts}``).

    For each block (estimated fraction up to ``edges[i]``, the last one
    unbounded), each entry is the 95 % upper limit (:func:`upper_limit`) of
    the observed rate, the largest over the fractions up to ``edges[i] +
    reach`` (all for the last block), made monotonic along the outer count,
    rounded up to two digits and halved under one half (as the first table).
    """
    from ..decoding import RIM_FRACTION_ROWS

    edges = tuple(RIM_FRACTION_ROWS if edges is None else edges) + (math.inf,)
    table = []
    for top in edges:
        block = []
        for key in ("intact", "clipped"):
            env = np.zeros(6)
            for f, c in counts.items():
                if f <= top + reach + 1e-9:
                    dots, hidden = c[key]
                    env = np.maximum(env, [upper_limit(int(h), int(d))
                                           for d, h in zip(dots, hidden, strict=True)])
            env = np.maximum.accumulate(env)
            block.append(tuple(_round_up(v / 2 if v < 0.5 else v) for v in env))
        table.append(tuple(block))
    return tuple(table)


def _print_lines(total_lines, total_hidden):
    print("| evidence (nats) | lines | hidden all along | rate | -ln(rate) - lower edge "
          "| -ln(95 % upper limit) - lower edge |")
    print("|---|---|---|---|---|---|")
    for k in range(total_lines.size):
        n, h = int(total_lines[k]), int(total_hidden[k])
        rate = h / n if n else math.nan
        room = -math.log(rate) - LINE_BINS[k] if h else math.inf
        safe = -math.log(upper_limit(h, n)) - LINE_BINS[k] if n else math.nan
        print(f"| {LINE_BINS[k]:g} - {LINE_BINS[k + 1]:g} | {n} | {h} | {rate:.2e} | "
              f"{room:.2f} | {safe:.2f} |")


def main(argv=None) -> int:
    import argparse

    from ..decoding import HIDDEN_GIVEN_REFERENCES

    p = argparse.ArgumentParser(prog="python -m phasepose.experiments.hidden_table",
                                description=__doc__.split("\n")[0])
    p.add_argument("--scene", default="paper")
    p.add_argument("--size", type=int, default=1024)
    p.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.4, 0.7])
    p.add_argument("--masks", type=int, default=40)
    p.add_argument("--plot", help="PNG of the observed rates beside the decoder's table")
    p.add_argument("--lines", action="store_true",
                   help="measure the dark lines' evidence instead (measure_lines)")
    p.add_argument("--rims", action="store_true",
                   help="measure the rim states on rendered images (measure_rims; --masks "
                        "is then the number of images per level) and print the table")
    p.add_argument("--rendered-lines", action="store_true",
                   help="measure_lines on rendered images (--masks images per level)")
    p.add_argument("--blur", type=float, default=0.0,
                   help="Gaussian blur (periods) of the rendered images of --rims")
    p.add_argument("--border", action="store_true",
                   help="dots with an inner reference out of the image against dots inside "
                        "(measure_border)")
    p.add_argument("--seed", type=int, default=None)
    args = p.parse_args(argv)
    if args.border:
        for f in args.fractions:
            c = measure_border(f, scene_name=args.scene, size=args.size, masks=args.masks,
                               seed=0 if args.seed is None else args.seed)
            print(f"occlusion {f:.0%}, references in view all visible: " + "; ".join(
                f"{key} {h} of {d} hidden ({h / max(d, 1):.4f}, 95 % upper "
                f"{upper_limit(h, d):.4f})" for key, (d, h) in c.items()))
        return 0
    if args.rims:
        counts = {}
        for f in args.fractions:
            c = measure_rims(f, scene_name=args.scene, size=args.size, images=args.masks,
                             blur=args.blur, seed=11 if args.seed is None else args.seed)
            counts[f] = c
            print(f"occlusion {f:.0%}: {c['sharp']} of {c['images']} images with the rims "
                  "read; hidden / dots, outer dark 0-5")
            for key in ROW_KEYS:
                dots, hidden = c[key]
                cells = (f"{h / d:.4f} ({d})" if d else "  -  "
                         for d, h in zip(dots, hidden, strict=True))
                print(f"  {key:22s} " + "  ".join(cells))
        print("table:", rim_table(counts))
        return 0
    if args.rendered_lines:
        total_lines = np.zeros(len(LINE_BINS) - 1, dtype=np.int64)
        total_hidden = np.zeros_like(total_lines)
        for f in args.fractions:
            lines, hidden = measure_lines_rendered(f, scene_name=args.scene, size=args.size,
                                                   images=args.masks,
                                                   seed=13 if args.seed is None else args.seed)
            total_lines += lines
            total_hidden += hidden
        _print_lines(total_lines, total_hidden)
        return 0
    if args.lines:
        total_lines = np.zeros(len(LINE_BINS) - 1, dtype=np.int64)
        total_hidden = np.zeros_like(total_lines)
        for f in args.fractions:
            lines, hidden = measure_lines(f, scene_name=args.scene, size=args.size,
                                          masks=args.masks)
            total_lines += lines
            total_hidden += hidden
        print(f"scene {args.scene}, {args.size} px, {args.masks} masks per level at "
              f"{', '.join(f'{f:.0%}' for f in args.fractions)}: dark lines' evidence for 0")
        _print_lines(total_lines, total_hidden)
        return 0
    results = {}
    for f in args.fractions:
        dots, hidden = measure(f, scene_name=args.scene, size=args.size, masks=args.masks)
        results[f] = (dots, hidden)
        print(f"occlusion {f:.0%}: hidden / dots, rows inner dark 0-3, columns outer dark 0-5")
        for a in range(4):
            print("  " + "  ".join(f"{hidden[a, b] / dots[a, b]:.3f} ({dots[a, b]})"
                                   if dots[a, b] else "  -  " for b in range(6)))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        table = np.asarray(HIDDEN_GIVEN_REFERENCES)
        fig, axes = plt.subplots(1, 4, figsize=(12, 3.2), sharey=True)
        for a, ax in enumerate(axes):
            for f, (dots, hidden) in results.items():
                ok = dots[a] >= 20
                rate = np.where(ok, hidden[a] / np.maximum(dots[a], 1), np.nan)
                ax.plot(np.arange(6), rate, "o-", ms=4, label=f"observed, {f:.0%} occluded")
            ax.plot(np.arange(6), table[a], "k--", lw=1.5, label="decoder's table")
            ax.set_title(f"{a} of 3 inner references dark", fontsize=9)
            ax.set_xlabel("outer references dark (of 5)")
            ax.set_yscale("log")
            ax.set_ylim(1e-3, 1.2)
        axes[0].set_ylabel("chance the coding dot is hidden")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"Scene {args.scene}, {args.size} px, {args.masks} masks per level "
                     "(cells with at least 20 dots)", fontsize=9)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        plt.close(fig)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

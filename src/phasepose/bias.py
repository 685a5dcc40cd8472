"""The exact model's spectrum at a lobe's own bins, for the bias refinement.

:func:`phasepose.stages.bias_correction` measures the estimator's own bias
by running the phase step on the exact model of the target at the measured
pose.  Rendering that model (:func:`phasepose.model.coverage`) and taking its
full spectrum costs several times a fast measurement; the phase step only
reads the few thousand bins of each lobe's filter box
(:func:`phasepose.phase.lobe_box`).  :func:`model_box` computes the model's
spectrum there directly, from the closed-form transform of the dots.

Notes
-----
The prepared model is ``(g(n) - mean) T(n)``, ``g`` the coverage of pixel
``n`` (SPEC section 1) and ``T`` the taper of :func:`phasepose.phase.prepare`.
A dot ``d`` centred at ``x_d`` covers pixel ``n`` by ``c(n - x_d)``, with
``c = S * Pi`` the dot's square convolved with the pixel's, whose transform
``C(f)`` is the product of four sincs (two along the dot's sides, two along
the pixel's).  By Poisson's formula a dot's pixel samples have the
transform ``sum_m C(f + m) exp(-2 pi i (f + m) x_d)`` (``m`` integer pairs:
the aliases of its harmonics, which set the bias at small periods), and the
taper, smooth across a dot, is taken to first order about the dot's centre:
``T(n) ~ T_d + grad T_d (n - x_d)``, whose second term brings
``(i / 2 pi) grad C``.  So

    X(f) = sum_d exp(-2 pi i f x_d) [T_d A_d(f) + (i / 2 pi) grad T_d . B_d(f)]
           - mean T^(f),

``A_d(f) = sum_m C(f + m) exp(-2 pi i m x_d)``, ``B_d`` the same with
``grad C``.  Over a box (``f = f_c + phi``, ``|phi|`` a few hundredths of a
cycle) ``C(f)`` is applied exactly at every bin, and the rest (the aliases
``m != 0``, the taper's terms) is taken to first order in ``phi``, so ``X``
is three sums of the form ``sum_d s_d exp(-2 pi i f x_d)`` over the dots in
view, each a type-1 non-uniform FFT (FINUFFT) to the box, and the taper's
own transform ``T^`` (separable: two 1-D DFTs).  The zeroth order of the
rest is carried by the dots' own sum, as ``C(f) / C(f_c)`` times it, which
is it to first order in ``phi``; so per box one sum to
:data:`NUFFT_TOLERANCE` and two first-order ones to
:data:`CORRECTION_TOLERANCE`.  The model's phase fit is then one weighted
solve with the image fit's own last weights (:func:`refit_planes`).
Measured against the rendered model's spectrum, the bias so computed
agrees to about 1e-5 pixel (``tests/test_bias.py``).
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, replace

import numpy as np

from . import phase
from .pose import Pose
from .target import Target

__all__ = ["model_box", "model_lobes", "refit_planes", "ALIAS_ORDER", "NUFFT_TOLERANCE",
           "CORRECTION_TOLERANCE"]

#: Aliases ``m`` with ``|m_u|, |m_v| <= ALIAS_ORDER`` are summed.  With none
#: (the taper's terms kept), the bias was up to 1e-4 pixel off the rendered
#: model's at 6 pixels per period; with 2, about 1e-5; 3 changed it by less
#: than 1e-6 pixel, and 5 left the spectrum's error as it was.
ALIAS_ORDER = 2
#: Relative tolerance of the non-uniform FFT of the dots' own transforms, met
#: in single precision.  On the 175 poses of ``benchmarks/accuracy.py --poses
#: 200 --seed 2026`` of 512 x 512 pixels and more, 1e-4 against 1e-5 in
#: double precision left the default mode's error as it was (median 1.07e-6
#: against 1.04e-6 pixel, 99 % 2.09e-5 both, max 4.24e-5 and 4.25e-5), at
#: two thirds of the time (0.7 against 1.0 ms for two transforms of 6 400
#: dots to 85 x 85 bins).  Sixth session: from 1e-7 to 1e-4 the bias of 36
#: poses moved by less than 1e-7 pixel.
NUFFT_TOLERANCE = 1e-4
#: ... and of the corrections (aliases, taper), a few hundredths of the whole.
#: 1e-2 against 1e-3 left the error of the same 175 poses as it was (median
#: 1.07e-6, 99 % 2.07e-5, max 3.88e-5 pixel, against 1.04e-6, 2.09e-5 and
#: 4.25e-5; with the dots' own at 1e-4 too, 1.12e-6, 2.06e-5 and 3.87e-5);
#: 1e-3 against 1e-4 had moved the bias of 10 poses by at most 2.5e-7 pixel.
CORRECTION_TOLERANCE = 1e-2
#: The transforms are in single precision (:func:`_nufft`): their tolerances
#: are at least this.
SINGLE_PRECISION_TOLERANCE = 1e-4


def _dots(target: Target, pose: Pose, shape):
    """The present dots whose centre is in the image (where the taper is not 0):
    their image positions ``(u, v)`` and a :class:`_Lattice` of their lattice
    indices."""
    h, w = shape
    cu = np.array([-1.0, w, w, -1.0])  # the image's corners, and half a pixel more
    cv = np.array([-1.0, -1.0, h, h])
    X, Y = pose.to_target(cu, cv, shape)
    c0, c1 = target.line_range(float(X.min()), float(X.max()))
    r0, r1 = target.line_range(float(Y.min()), float(Y.max()))
    if c0 > c1 or r0 > r1:
        empty = np.empty(0, dtype=np.intp)
        return np.empty(0), np.empty(0), _Lattice(0.0, 0.0, np.zeros((2, 2)), empty, empty)
    # Presence of the grid of lines x columns by broadcasting a column of
    # lines against a row of columns, then the present ones' indices.
    present = target.dot_present(np.arange(r0, r1 + 1)[:, None], np.arange(c0, c1 + 1)[None, :])
    rr, cc = np.nonzero(present)
    # The dots lie on the lattice: (u, v) = (u0, v0) + step @ (col, row).
    u0, v0 = pose.to_image(c0 * target.period, r0 * target.period, shape)
    step = pose.matrix * target.period
    u = float(u0) + step[0, 0] * cc + step[0, 1] * rr
    v = float(v0) + step[1, 0] * cc + step[1, 1] * rr
    # Only the dots whose centre is in the image: the taper (_taper) is 0
    # at the others.
    seen = (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5)
    return u[seen], v[seen], _Lattice(float(u0), float(v0), step, cc[seen], rr[seen])


@dataclass(frozen=True)
class _Lattice:
    """Where the dots of :func:`_dots` are: ``(u, v) = (u0, v0) + step @ (col, row)``,
    ``col`` and ``row`` their lattice indices from the first column and line."""

    u0: float
    v0: float
    step: np.ndarray
    col: np.ndarray
    row: np.ndarray

    def phasors(self, a: float, b: float, dtype=np.complex128) -> np.ndarray:
        """``exp(-2 pi i (a u + b v))`` at each dot: the product of a column's and a
        line's phasor, gathered from two short tables (no exponential per dot),
        in ``dtype``."""
        ga = a * self.step[0, 0] + b * self.step[1, 0]  # cycles per column
        gb = a * self.step[0, 1] + b * self.step[1, 1]  # cycles per line
        cols = np.exp(-2j * np.pi * (ga * np.arange(int(self.col.max(initial=0)) + 1)
                                     + (a * self.u0 + b * self.v0))).astype(dtype, copy=False)
        rows = np.exp(-2j * np.pi * gb * np.arange(int(self.row.max(initial=0)) + 1)
                      ).astype(dtype, copy=False)
        return cols[self.col] * rows[self.row]


def _taper(x: np.ndarray, n: int):
    """The taper of :func:`phasepose.phase.prepare` along a side of ``n`` pixels, as a
    smooth function of the position ``x`` (pixels), and its derivative; 0 outside."""
    m = max(1, int(round(phase.TAPER * n)))
    # phase._taper's samples are 0.5 - 0.5 cos(pi (i + 1/2) / m) on the first m
    # pixels, mirrored on the last m: the same raised cosine, continued.
    t = np.ones_like(x)
    dt = np.zeros_like(x)
    d2t = np.zeros_like(x)
    for dist, sign in ((x + 0.5, 1.0), (n - 0.5 - x, -1.0)):
        ramp = dist < m
        a = np.pi * np.clip(dist[ramp], 0.0, None) / m
        t[ramp] *= 0.5 - 0.5 * np.cos(a)
        dt[ramp] = sign * 0.5 * np.pi / m * np.sin(a)
        d2t[ramp] = 0.5 * (np.pi / m) ** 2 * np.cos(a)
    out = (x < -0.5) | (x > n - 0.5)
    t[out] = 0.0
    dt[out] = 0.0
    d2t[out] = 0.0
    return t, dt, d2t


@functools.lru_cache(maxsize=8)
def _taper_spectrum(n: int) -> np.ndarray:
    """DFT of the sampled taper of a side of ``n`` pixels."""
    spec = np.fft.fft(phase._taper(n, phase.TAPER).astype(np.float64))
    spec.flags.writeable = False
    return spec


def _dot_transform(matrix: np.ndarray, side: float, fu, fv):
    """``C(f)``: transform of one dot (side ``side`` in target units, seen through
    ``matrix``) convolved with one pixel, at frequencies ``(fu, fv)`` (cycles/pixel)."""
    g1 = matrix[0, 0] * fu + matrix[1, 0] * fv
    g2 = matrix[0, 1] * fu + matrix[1, 1] * fv
    area = abs(np.linalg.det(matrix)) * side * side
    return area * np.sinc(side * g1) * np.sinc(side * g2) * np.sinc(fu) * np.sinc(fv)


def model_box(target: Target, pose: Pose, box: phase.LobeBox, *,
              polarity: int = 1) -> np.ndarray:
    """Spectrum of the prepared exact model (:func:`phasepose.phase.prepare` of
    :func:`phasepose.model.coverage`) at the bins of ``box``, complex64 (the
    transforms are single precision, to :data:`NUFFT_TOLERANCE`).

    ``polarity`` -1: the model of dark dots on a bright ground (``1 -
    coverage``).  See the module's Notes.
    """
    return _model_boxes(target, pose, [box], polarity)[0]


def model_lobes(target: Target, pose: Pose, shape, centres, sigmas, dot_fraction: float, *,
                polarity: int = 1, cut: float = 3.5) -> tuple:
    """The lobes that :func:`phasepose.phase.lobe` would filter at ``centres``
    (cycles/pixel, widths ``sigmas``) from the exact model's spectrum."""
    boxes = [phase.lobe_box(shape, f, sigma, cut) for f, sigma in zip(centres, sigmas,
                                                                       strict=True)]
    values = _model_boxes(target, pose, boxes, polarity)
    return tuple(phase.lobe_from_values(b, v, dot_fraction) for b, v in zip(boxes, values,
                                                                          strict=True))


def _model_boxes(target: Target, pose: Pose, boxes, polarity: int) -> list:
    """:func:`model_box` for several boxes of one image: one transform for all."""
    h, w = boxes[0].shape
    u, v, lat = _dots(target, pose, (h, w))
    tu, dtu, d2tu = _taper(u, w)
    tv, dtv, d2tv = _taper(v, h)
    t = tu * tv
    # The dots the taper reaches (its gradient not 0) first, then the others:
    # the border's terms are then on a leading slice, not a scattered mask.
    border = (dtu != 0) | (dtv != 0)
    order = np.concatenate([np.flatnonzero(border), np.flatnonzero(~border)])
    nb = int(np.count_nonzero(border))
    u, v, tu, tv, dtu, dtv, d2tu, d2tv, t, col, row = (
        a[order] for a in (u, v, tu, tv, dtu, dtv, d2tu, d2tv, t, lat.col, lat.row))
    lat = _Lattice(lat.u0, lat.v0, lat.step, col, row)
    side, mat = target.dot_size, pose.matrix
    orders = np.arange(-ALIAS_ORDER, ALIAS_ORDER + 1)
    n_orders = orders.size
    mu, mv = np.meshgrid(orders, orders, indexing="ij")  # [m_u, m_v]
    aliased = ((mu != 0) | (mv != 0)).ravel()
    # exp(-2 pi i m x_d) = (exp(-2 pi i u_d))^m_u (exp(-2 pi i v_d))^m_v, one
    # row per m (m_u major), a column per dot.  The corrections are a few
    # hundredths of the dots' own terms, and are transformed to
    # CORRECTION_TOLERANCE: they are computed in single precision.
    pu = _powers(lat.phasors(1.0, 0.0, np.complex64), orders)
    pv = _powers(lat.phasors(0.0, 1.0, np.complex64), orders)
    alias_phasors = (pu[:, None, :] * pv[None, :, :]).reshape(n_orders * n_orders, -1)
    t32 = t.astype(np.float32)
    first, second = 0.5j / np.pi, -0.125 / np.pi**2
    # Each dot's transform less its own C(f): the aliases m != 0 (a few
    # hundredths of it), and the taper across the dot, whose transform
    # brings derivatives of C; all to first order in f about the box
    # centre.  C(f) itself is applied exactly at every bin.  The derivatives
    # and the alias sums of all boxes in one evaluation and one product each.
    centres = np.array([box.f for box in boxes])
    deriv = np.array(_derivatives(mat, side, centres[:, 0, None, None] + mu,
                                  centres[:, 1, None, None] + mv, order=3))
    deriv = deriv.transpose(1, 0, 2, 3).reshape(len(boxes), 10, -1)  # [box, C.., m]
    # Per box: C, C_u, C_v over m != 0 at every dot; C_u .. C_vvv over every m
    # at the border's.
    alias_all = _alias_sums(alias_phasors, deriv[:, :3] * aliased)
    border_all = _alias_sums(alias_phasors[:, :nb], deriv[:, 1:])
    d00 = deriv[:, :, (n_orders * n_orders) // 2]  # [box, C..]: m = 0
    tx, ty = (dtu * tv)[:nb], (tu * dtv)[:nb]
    txx, txy, tyy = (d2tu * tv)[:nb], (dtu * dtv)[:nb], (tu * d2tv)[:nb]
    bx, by, bxx, bxy, byy = (x.astype(np.float32) for x in (tx, ty, txx, txy, tyy))
    mains, corrections = [], []
    for i, box in enumerate(boxes):
        c00 = [float(x) for x in d00[i]]
        q = t32 * alias_all[3 * i:3 * i + 3]
        c_u, c_v, c_uu, c_uv, c_vv, c_uuu, c_uuv, c_uvv, c_vvv = border_all[9 * i:9 * i + 9]
        # The taper's terms, m = 0 included: to first order in phi like the
        # aliases, they ride on the dots' own sum and the first-order ones.
        q[0, :nb] += first * (bx * c_u + by * c_v) \
            + second * (bxx * c_uu + 2 * bxy * c_uv + byy * c_vv)
        q[1, :nb] += first * (bx * c_uu + by * c_uv) \
            + second * (bxx * c_uuu + 2 * bxy * c_uuv + byy * c_uvv)
        q[2, :nb] += first * (bx * c_uv + by * c_vv) \
            + second * (bxx * c_uuv + 2 * bxy * c_uvv + byy * c_vvv)
        carrier = lat.phasors(box.ku0 / w, box.kv0 / h, np.complex64)
        # The zeroth order of the corrections rides on the dots' own term:
        # C(f) q0 / C(f_c) is q0 to first order in phi, whose slope goes into
        # the first-order terms; two transforms fewer, the same to first order.
        ratio = q[0] * np.float32(1.0 / c00[0])
        mains.append((t32 + ratio) * carrier)
        corrections.append((q[1] - np.float32(c00[1]) * ratio) * carrier)
        corrections.append((q[2] - np.float32(c00[2]) * ratio) * carrier)
    size = (max(b.vs.size for b in boxes), max(b.us.size for b in boxes))
    # The dots' own terms to NUFFT_TOLERANCE; the corrections, a few
    # hundredths of them, to CORRECTION_TOLERANCE.
    xs, ys = _angles(u, v, (h, w))
    main = _nufft(xs, ys, size, np.stack(mains), NUFFT_TOLERANCE)
    corr = _nufft(xs, ys, size, np.stack(corrections), CORRECTION_TOLERANCE)
    area = abs(np.linalg.det(mat)) * side * side
    inside = np.count_nonzero((u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5))
    mean = area * inside / (h * w)
    out = []
    for i, box in enumerate(boxes):
        r0 = (size[0] - box.vs.size) // 2
        c0 = (size[1] - box.us.size) // 2
        crop = (slice(None), slice(r0, r0 + box.vs.size), slice(c0, c0 + box.us.size))
        fs = corr[2 * i:2 * i + 2][crop]
        phi_u = (box.us / w - box.f[0]).astype(np.float32)[None, :]
        phi_v = (box.vs / h - box.f[1]).astype(np.float32)[:, None]
        # In single precision, as the transforms are.
        vals = _dot_transform_box(mat, side, box.us / w, box.vs / h) * main[i][crop[1:]]
        vals += phi_u * fs[0]
        vals += phi_v * fs[1]
        # The mean's part: the DC level times the taper's transform.
        vals -= np.outer((mean * _taper_spectrum(h)[box.vs % h]).astype(np.complex64),
                         _taper_spectrum(w)[box.us % w].astype(np.complex64))
        out.append(-vals if polarity < 0 else vals)
    return out


@functools.lru_cache(maxsize=4)
def _stencil(step: float):
    """The 4-point stencil of :func:`_derivatives` and the weights of the value,
    first, second and third derivative at 0 from its samples (exact for cubics)."""
    k = np.array([-1.5, -0.5, 0.5, 1.5]) * step
    vand = np.vander(k, 4, increasing=True).T
    weights = np.linalg.solve(vand, np.diag([1.0, 1.0, 2.0, 6.0]))  # columns: d^n
    k.flags.writeable = False
    weights.flags.writeable = False
    return k, weights


def _derivatives(matrix, side, fu, fv, order: int = 2, step: float = 1e-3):
    """``C`` and its partial derivatives in ``(fu, fv)`` up to ``order`` (1 to 3), at
    ``(fu, fv)``: ``C, C_u, C_v[, C_uu, C_uv, C_vv[, C_uuu, C_uuv, C_uvv, C_vvv]]``.

    By central differences on a 4 x 4 stencil, all sixteen points in one
    evaluation: ``C`` is a product of sincs, smooth on the scale of the step.
    """
    k, weights = _stencil(step)
    fu, fv = np.broadcast_arrays(np.asarray(fu, dtype=float), np.asarray(fv, dtype=float))
    extra = (1,) * fu.ndim
    grid = _dot_transform(matrix, side, fu[None, None] + k.reshape((4, 1) + extra),
                          fv[None, None] + k.reshape((1, 4) + extra))

    # Every (i, j) derivative at once: [i, j] = sum_ab weights[a, i] weights[b, j] grid[a, b].
    every = np.tensordot(weights.T, np.tensordot(weights.T, grid, axes=(1, 1)), axes=(1, 1))
    # every[j, i]: the second product's axis is the first stencil axis (u).
    pairs = [(0, 0), (1, 0), (0, 1)]
    if order >= 2:
        pairs += [(2, 0), (1, 1), (0, 2)]
    if order >= 3:
        pairs += [(3, 0), (2, 1), (1, 2), (0, 3)]
    return [every[i, j] for i, j in pairs]


#: Below this ``|a|`` the single-precision sinc of :func:`_sinc_of_sum` is its
#: series: above it, the sine's rounding (6e-8) divided by ``pi a`` stays
#: below 2e-6 of the value.
_SINC_SERIES = 1e-2


def _sinc_of_sum(x, y):
    """``sinc(a)`` for ``a = y[:, None] + x[None, :]`` (``x`` a row's and ``y`` a
    column's arguments, 1-D), in single precision: the sine of the sum as the
    imaginary part of a row of phasors times a column (no sine over the
    whole grid), the series where ``|a| <`` :data:`_SINC_SERIES`."""
    a = (y[:, None] + x[None, :]).astype(np.float32)
    phasor = np.exp(1j * np.pi * y).astype(np.complex64)[:, None] \
        * np.exp(1j * np.pi * x).astype(np.complex64)[None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        value = phasor.imag / a
    value *= np.float32(1.0 / np.pi)
    small = np.abs(a) < _SINC_SERIES
    if small.any():
        p2 = (np.pi * a[small].astype(np.float64)) ** 2
        value[small] = 1.0 - p2 / 6 + p2 * p2 / 120
    return value


def _dot_transform_box(matrix, side, fu, fv):
    """:func:`_dot_transform` at the bins ``(fu, fv)`` of a box (``fu`` a row's,
    ``fv`` a column's frequencies, 1-D), in single precision: shape
    (len(fv), len(fu)).

    To 1e-6 of its largest over the box, at a third of the time of double
    precision at 2048 pixels (0.46 against 1.46 ms for the value and both
    slopes over a box of 171 x 171 bins)."""
    fu = np.asarray(fu, dtype=float).ravel()
    fv = np.asarray(fv, dtype=float).ravel()
    area = abs(np.linalg.det(matrix)) * side * side
    s1 = _sinc_of_sum(side * matrix[0, 0] * fu, side * matrix[1, 0] * fv)
    s1 *= _sinc_of_sum(side * matrix[0, 1] * fu, side * matrix[1, 1] * fv)
    s1 *= np.sinc(fv).astype(np.float32)[:, None]
    s1 *= (area * np.sinc(fu)).astype(np.float32)[None, :]
    return s1


def _powers(base: np.ndarray, orders: np.ndarray) -> np.ndarray:
    """``base ** m`` (``base = exp(-2 pi i x)``, unit phasors) for each integer ``m``
    of the symmetric range ``orders``: shape (len(orders), len(base)), by products."""
    top = int(orders[-1])
    out = np.empty((orders.size, base.size), dtype=base.dtype)
    out[top] = 1.0
    for m in range(1, top + 1):
        np.multiply(out[top + m - 1], base, out=out[top + m])
        np.conjugate(out[top + m], out=out[top - m])
    return out


def _alias_sums(phasors: np.ndarray, coefficients: np.ndarray) -> np.ndarray:
    """``sum_m c[m] exp(-2 pi i m x_d)`` for each row ``c`` of the real
    ``coefficients`` (..., n_m) and dot ``d``, from ``phasors`` (n_m, D), the
    ``exp(-2 pi i m x_d)``: shape (rows, D), complex64.

    One real matrix product over the phasors' interleaved real and imaginary
    parts (the coefficients, products of sincs, are real).
    """
    coef = np.asarray(coefficients, dtype=np.float32).reshape(-1, phasors.shape[0])
    flat = np.ascontiguousarray(phasors, dtype=np.complex64).view(np.float32)
    return (coef @ flat).view(np.complex64)


#: Each thread's FINUFFT plans, by (transforms, size, tolerance, dtype): made
#: once for a stream of images whose boxes have one size.  A plan made
#: anew for each call cost 0.2 to 0.3 ms of each transform's 0.5 to 1.4 ms
#: (6 400 dots, 85 x 85 bins); with a kept plan only its points change, and
#: the result is the same to the last bit.
_PLANS = threading.local()
_MAX_PLANS = 8


def _plan(n_trans: int, size, tolerance: float, dtype):
    import finufft

    plans = getattr(_PLANS, "plans", None)
    if plans is None:
        plans = _PLANS.plans = {}
    key = (n_trans, size, tolerance, np.dtype(dtype).str)
    plan = plans.pop(key, None)
    if plan is None:
        if len(plans) >= _MAX_PLANS:
            plans.pop(next(iter(plans)))  # the oldest
        plan = finufft.Plan(1, size, n_trans=n_trans, eps=tolerance, isign=-1, dtype=dtype,
                            nthreads=1)
    plans[key] = plan  # the most recent last
    return plan


def _angles(u, v, shape):
    """The dots' positions as the non-uniform FFT's angles ``(2 pi v / H, 2 pi u / W)``,
    within ``(-pi / H, 2 pi)`` (FINUFFT takes ``[-3 pi, 3 pi]``), in single
    precision (the transforms are: a position to 1e-4 pixel at 2048 pixels)."""
    xs = (v * (2 * np.pi / shape[0])).astype(np.float32)
    ys = (u * (2 * np.pi / shape[1])).astype(np.float32)
    return xs, ys


def _nufft(xs, ys, size, strengths: np.ndarray, tolerance: float) -> np.ndarray:
    """``sum_d s_d exp(-i (kv xs_d + ku ys_d))`` at the bin offsets
    ``|kv| <= size[0] // 2``, ``|ku| <= size[1] // 2``, for each row ``s`` of
    ``strengths`` (the boxes' carriers already in them), ``xs, ys`` from
    :func:`_angles`, in single precision (``tolerance`` at least
    :data:`SINGLE_PRECISION_TOLERANCE`): shape (rows, *size), complex64."""
    if tolerance < SINGLE_PRECISION_TOLERANCE:
        raise ValueError(f"tolerance {tolerance} is finer than single precision meets")
    out_shape = (strengths.shape[0],) + tuple(size)
    if xs.size == 0:
        return np.zeros(out_shape, dtype=np.complex64)
    plan = _plan(strengths.shape[0], tuple(size), tolerance, np.complex64)
    plan.setpts(xs, ys)
    res = plan.execute(np.ascontiguousarray(strengths, dtype=np.complex64))
    return res.reshape(out_shape)


def refit_planes(lobes, planes, model: str = "radial"):
    """The planes that :func:`phasepose.phase.fit_phase_planes` fits to the model's
    ``lobes``, linearised about the image's ``planes``: one weighted least-squares
    solve with the weights of the image fit's last solve (``PhasePlane.weights``).

    None when a plane carries no weights or a lobe's grid is not its fit's.

    Notes
    -----
    The image's fit ends with ``p = p' + S_W(angle(z) - p')`` (``S_W`` the
    weighted least-squares solve with its last weights ``W``, ``p'`` the
    previous iterate), which is ``p = p_t + S_W(angle(z) - p_t)`` for any
    plane ``p_t``: so its error is ``S_W(angle(z) - p_t)`` with ``p_t`` the
    true planes.  The model, made at the measured pose, has the true planes
    ``p``, the image's, and the same phase errors as the image, to first
    order in the bias: ``S_W(angle(z_model) - p)`` is the image fit's
    error, whether its reweighting had converged or not.  One solve instead
    of the model's own three reweighted ones; and on a noisy image it is
    the bias of the fit with the weights that fit used.
    """
    if model not in phase.PHASE_MODELS:
        raise ValueError(f"phase model must be one of {phase.PHASE_MODELS}, got {model!r}")
    if any(pl.weights is None for pl in planes):
        return None
    h, w = lobes[0].shape
    cu, cv = (w - 1) / 2.0, (h - 1) / 2.0
    su, sv = w / 2.0, h / 2.0
    r2 = su * su + sv * sv
    n_free = 10 if model == "cubic" else 3
    radial = model == "radial"
    size = 2 * n_free + radial
    normal = np.zeros((size, size))
    rhs = np.zeros(size)
    for i, (lb, pl) in enumerate(zip(lobes, planes, strict=True)):
        wt = pl.weights
        if wt.size != lb.field.size:  # the fit took every other sample
            lb = replace(lb, field=lb.field[::2, ::2], u_grid=lb.u_grid[::2],
                         v_grid=lb.v_grid[::2])
            if wt.size != lb.field.size:
                return None
        mv, mu = lb.field.shape
        du = np.tile(lb.u_grid - cu, mv)
        dv = np.repeat(lb.v_grid - cv, mu)
        basis = np.empty((n_free + radial, du.size))
        basis[0], basis[1], basis[2] = du, dv, 1.0
        if model == "cubic":
            x, y = du / su, dv / sv
            for row, (p, q) in enumerate(phase._HIGHER_TERMS, start=3):
                basis[row] = x**p * y**q
        if radial:
            basis[-1] = (pl.a * du + pl.b * dv) * ((du * du + dv * dv) / r2)
        coef = np.concatenate([[pl.a, pl.b, pl.c], pl.higher[:n_free - 3],
                               [pl.radial] if radial else []])
        res = np.angle(lb.with_carrier()).ravel() - coef @ basis
        res -= (2 * np.pi) * np.rint(res * (0.5 / np.pi))
        phase._add_normal_equations(normal, rhs, basis, wt, res, i, n_free, radial)
    sol = phase._solve_scaled(normal, rhs)
    if sol is None:
        return None
    out = []
    for i, pl in enumerate(planes):
        d = sol[i * n_free:(i + 1) * n_free]
        higher = tuple(float(v + dv_) for v, dv_ in zip(pl.higher, d[3:], strict=False))
        out.append(replace(pl, a=pl.a + float(d[0]), b=pl.b + float(d[1]),
                           c=pl.c + float(d[2]), higher=higher if model == "cubic" else pl.higher,
                           radial=pl.radial + float(sol[-1]) if radial else pl.radial,
                           weights=None))
    return tuple(out)

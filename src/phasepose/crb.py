"""The Cramér-Rao bound of a pose measured from one image of the simulator's model.

No unbiased estimator of the pose from one image can have a smaller standard
deviation than this bound: it is the physical limit that the detector's
resolution (paper Table I) is compared with in ``docs/ROBUSTNESS.md``.

The image model is that of :func:`phasepose.simulator.render` without blur,
illumination, dust or occlusion: the mean grey level of pixel ``i`` is

    mu_i(p) = black + (white - black) c_i(x, y, theta, s)

with ``c`` the exact :func:`~phasepose.model.coverage`, and its noise is
Gaussian of variance

    var_i = gain mu_i + read_noise**2 + 1 / 12

(shot noise of gain ``gain = (2**bit_depth - 1) / full_well`` grey levels per
electron, read noise, and the uniform rounding error of the quantiser).  The
Fisher information of the parameters ``p`` is then

    F_jk = sum_i (d mu_i / d p_j) (d mu_i / d p_k) / var_i,

and the bound on ``p_j`` is ``sqrt((F^-1)_jj)``.  The term of the Gaussian
Fisher information in the derivative of ``var_i`` is left out: it stands for
information in the noise level itself, which a Poisson source does not give
(for pure Poisson noise the expression above is exact).

References
----------
S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation Theory*,
Prentice Hall (1993), eq. (3.31).

Examples
--------
>>> from phasepose import Degradations, Pose, Target
>>> from phasepose.crb import pose_crb
>>> camera = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True, read_noise=1.0)
>>> bound = pose_crb(Target(bits=6, period=9.0), Pose(300, 200, 0.3, 1.5), (64, 64), camera)
>>> f"{bound.x_px:.2g} px, {bound.theta:.2g} rad"
'0.00026 px, 9.9e-06 rad'
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .pose import Pose
from .model import coverage
from .simulator import Degradations
from .target import Target

__all__ = ["CramerRaoBound", "NUISANCE_PARAMETERS", "pose_crb"]

#: Parameters besides (x, y, theta) that may be estimated along with them.
NUISANCE_PARAMETERS = ("pixel_size", "black", "white")

# Central-difference steps: the largest displacement of a pixel of the image
# (at its corners for theta and the pixel size) is this many pixels.  The
# coverage is exact to ~1e-15 and piecewise quadratic in the displacement, so
# the derivative is exact to ~1e-12 and the truncation error is nil wherever
# no dot edge crosses a pixel corner within the step.
_STEP_PX = 1e-3


@dataclass(frozen=True)
class CramerRaoBound:
    """The bound on the pose at one pose and noise model.

    Attributes
    ----------
    x_px, y_px : float
        Bound (standard deviation) on ``x`` and ``y`` in pixels, along the
        target axes (``x`` and ``y`` divided by the pixel size).
    theta : float
        Bound on ``theta``, rad.
    x, y : float
        Bound on ``x`` and ``y`` in the target unit.
    parameters : tuple of str
        Names of the estimated parameters, the order of ``fisher``.
    fisher : ndarray (n, n)
        The Fisher information matrix (units of the parameters: target unit
        for ``x``, ``y`` and ``pixel_size``, rad, grey levels).
    covariance : ndarray (n, n)
        Its inverse, the bound on the covariance of the parameters.

    Examples
    --------
    >>> camera = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True,
    ...                       read_noise=1.0)
    >>> bound = pose_crb(Target(bits=6, period=9.0), Pose(300, 200, 0.3, 1.5), (64, 64),
    ...                  camera)
    >>> bound.parameters
    ('x', 'y', 'theta', 'pixel_size', 'black', 'white')
    >>> bound.bound("x") == bound.x
    True
    """

    x_px: float
    y_px: float
    theta: float
    x: float
    y: float
    parameters: tuple[str, ...]
    fisher: np.ndarray
    covariance: np.ndarray

    def bound(self, name: str) -> float:
        """Bound (standard deviation) on one estimated parameter.

        Parameters
        ----------
        name : str
            One of :attr:`parameters`.

        Returns
        -------
        float
            ``sqrt(covariance[i, i])``, in the unit of the parameter.

        Raises
        ------
        ValueError
            If ``name`` is not an estimated parameter.

        Examples
        --------
        >>> camera = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True)
        >>> bound = pose_crb(Target(bits=6, period=9.0), Pose(300, 200, 0.3, 1.5), (64, 64),
        ...                  camera, nuisance=())
        >>> bound.bound("pixel_size")
        Traceback (most recent call last):
        ...
        ValueError: 'pixel_size' is not one of the estimated parameters x, y, theta
        """
        if name not in self.parameters:
            raise ValueError(f"{name!r} is not one of the estimated parameters "
                             f"{', '.join(self.parameters)}")
        i = self.parameters.index(name)
        return math.sqrt(self.covariance[i, i])


def pose_crb(target: Target, pose: Pose, shape, degradations: Degradations, *,
             nuisance=NUISANCE_PARAMETERS, step_px: float = _STEP_PX) -> CramerRaoBound:
    """Cramér-Rao bound of (x, y, theta) of one image at ``pose``.

    Parameters
    ----------
    target : Target
        The target seen.
    pose : Pose
        The true pose.
    shape : tuple of 2 int
        Image size ``(H, W)``.
    degradations : Degradations
        The camera: ``black``, ``white``, ``bit_depth``, ``shot_noise`` and
        ``read_noise`` are used; blur, illumination, dust and occlusion must be
        off (the model above has none of them).
    nuisance : iterable of str
        Parameters estimated along with the pose, from
        :data:`NUISANCE_PARAMETERS`: an estimator that does not know the pixel
        size or the grey levels of the image pays for them.  The default
        (all three) is the detector's situation.
    step_px : float
        Central-difference step, as the largest displacement of a pixel.

    Returns
    -------
    CramerRaoBound

    Raises
    ------
    ValueError
        If the degradations hold something the model lacks, the noise
        variance is zero, or a nuisance parameter is unknown.

    Notes
    -----
    Derivatives with respect to the geometric parameters are central finite
    differences of :func:`~phasepose.model.coverage` (two renderings per
    parameter); those with respect to ``black`` and ``white`` are exact
    (``1 - c`` and ``c``).

    References
    ----------
    S. M. Kay, *Fundamentals of Statistical Signal Processing: Estimation
    Theory*, Prentice Hall (1993), eq. (3.31).  The detector's resolution
    that this bound is compared with is that of the paper's Table I: A. N.
    André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section IV-A,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    An estimator that knew the pixel size and the grey levels could do no
    worse than one that must estimate them too:

    >>> target = Target(bits=6, period=9.0)
    >>> pose = Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
    >>> camera = Degradations(black=0, white=3754, bit_depth=12, shot_noise=True,
    ...                       read_noise=1.0)
    >>> full = pose_crb(target, pose, (64, 64), camera)
    >>> known = pose_crb(target, pose, (64, 64), camera, nuisance=())
    >>> bool(known.x_px <= full.x_px)
    True
    >>> pose_crb(target, pose, (64, 64), Degradations(blur_sigma=1.0, read_noise=1.0))
    Traceback (most recent call last):
    ...
    ValueError: the bound's image model has no blur_sigma: set them to 0
    """
    if not isinstance(degradations, Degradations):
        raise ValueError("degradations must be a phasepose.simulator.Degradations, "
                         f"got {type(degradations).__name__}")
    d = degradations
    lacking = [name for name in ("blur_sigma", "blur_radius", "dust", "illumination", "occlusion")
               if getattr(d, name)]
    if lacking:
        raise ValueError(f"the bound's image model has no {', '.join(lacking)}: "
                         "set them to 0")
    nuisance = tuple(nuisance)
    unknown = [n for n in nuisance if n not in NUISANCE_PARAMETERS]
    if unknown:
        raise ValueError(f"unknown nuisance parameter(s) {', '.join(map(repr, unknown))}: "
                         f"use {', '.join(NUISANCE_PARAMETERS)}")
    if not (isinstance(step_px, (int, float)) and 0 < step_px <= 0.1):
        raise ValueError(f"step_px must be in (0, 0.1] pixel, got {step_px!r}")
    h, w = int(shape[0]), int(shape[1])

    c = coverage(target, pose, (h, w))
    dyn = d.white_level - d.black
    mean = d.black + dyn * c
    variance = _noise_variance(mean, d)

    half_diagonal = 0.5 * math.hypot(h, w)
    s = pose.pixel_size
    geometric = {
        "x": ("x", step_px * s),
        "y": ("y", step_px * s),
        "theta": ("theta", step_px / half_diagonal),
        "pixel_size": ("pixel_size", step_px / half_diagonal * s),
    }
    names = ("x", "y", "theta") + tuple(n for n in NUISANCE_PARAMETERS if n in nuisance)
    columns = []
    for name in names:
        if name in geometric:
            field, step = geometric[name]
            columns.append(dyn * _coverage_derivative(target, pose, (h, w), field, step))
        elif name == "black":
            columns.append(1.0 - c)
        else:  # white
            columns.append(c)
    fisher = _fisher(columns, variance)
    covariance = np.linalg.inv(fisher)
    sd = np.sqrt(np.diag(covariance))
    return CramerRaoBound(x_px=float(sd[0] / s), y_px=float(sd[1] / s), theta=float(sd[2]),
                          x=float(sd[0]), y=float(sd[1]), parameters=names,
                          fisher=fisher, covariance=covariance)


def _noise_variance(mean: np.ndarray, d: Degradations) -> np.ndarray:
    """Per-pixel variance (grey levels squared) of the shot + read + rounding noise."""
    full = 2**d.bit_depth - 1
    variance = np.full(mean.shape, d.read_noise**2 + 1.0 / 12.0)
    if d.full_well is not None:
        variance += (full / d.full_well) * np.maximum(mean, 0.0)
    return variance


def _coverage_derivative(target, pose, shape, field: str, step: float) -> np.ndarray:
    """Central difference of the coverage with respect to one pose field."""
    value = getattr(pose, field)
    plus = coverage(target, replace(pose, **{field: value + step}), shape)
    minus = coverage(target, replace(pose, **{field: value - step}), shape)
    plus -= minus
    plus /= 2.0 * step
    return plus


def _fisher(columns, variance: np.ndarray) -> np.ndarray:
    """``J^T diag(1 / var) J`` for the derivative images ``columns``."""
    n = len(columns)
    fisher = np.empty((n, n))
    weighted = [col / variance for col in columns]
    for j in range(n):
        for k in range(j, n):
            fisher[j, k] = fisher[k, j] = float(np.sum(weighted[j] * columns[k]))
    return fisher

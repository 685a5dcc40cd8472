"""The result of a measurement (SPEC section 3): frozen dataclasses, no numerics.

Examples
--------
>>> import phasepose
>>> target = phasepose.Target(bits=6, period=9.0)
>>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
>>> m = phasepose.Detector(target).measure(phasepose.render(target, truth, (128, 128)))
>>> m.valid, round(m.x, 3), round(m.y, 3), round(m.theta, 5)
(True, 300.0, 200.0, 0.3)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

__all__ = ["Measurement", "Uncertainty", "AxisCode", "POSE_3D_FIELDS"]

#: The fields of a 6-DoF measurement (SPEC section 6), None without a camera.
POSE_3D_FIELDS = ("rvec", "tvec", "tilt", "ambiguous", "rvec_alt", "tvec_alt", "u_rvec",
                  "u_tvec", "u_tilt")


#: The 6-DoF fields that are vectors of 3 components.
_POSE_3D_VECTORS = ("rvec", "tvec", "rvec_alt", "tvec_alt", "u_rvec", "u_tvec")


def _vector(name: str, value) -> tuple[float, float, float]:
    """A 6-DoF vector field as a tuple of 3 floats (from a list, a tuple or an array)."""
    import numpy as np

    v = np.asarray(value, dtype=float).reshape(-1)
    if v.size != 3:
        raise ValueError(f"{name} must have 3 components, got {v.size}")
    return tuple(float(x) for x in v)


def _rotation(rvec):
    from .camera import rotation_from_rvec

    return rotation_from_rvec(rvec)


@dataclass(frozen=True)
class Uncertainty:
    """Estimated standard uncertainties (k = 1) for one image.

    Attributes
    ----------
    x, y : float
        Of the position, in the target unit.
    theta : float
        Of the angle, rad.
    pixel_size : float
        Of the pixel size, target units per pixel.

    Notes
    -----
    They come from the residuals of the phase-plane fit (paper Section
    III-A), or of the dot-profile fit when the detector has one; NaN when
    not known.

    Examples
    --------
    >>> Uncertainty()
    Uncertainty(x=nan, y=nan, theta=nan, pixel_size=nan)
    """

    x: float = math.nan
    y: float = math.nan
    theta: float = math.nan
    pixel_size: float = math.nan


@dataclass(frozen=True)
class AxisCode:
    """Decoded code bits of one target axis (``"x"``: columns, ``"y"``: rows).

    Attributes
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    bits : tuple of int
        Hard decisions of the coding lines seen, in increasing target order;
        -1 for a group with no usable dot.
    coding_ratios : tuple of float
        Coding ratio of each line (eq. 16 of the paper), NaN where unusable.
    llr : tuple of float
        Log-likelihood ratio (nats) of each bit being 1.
    start : int or None
        Code index of the first bit at the best place in the code.
    disagreements : int or None
        Decided bits that differ from the code at that place.
    margin : float or None
        Log-odds (nats) of the best place over the second best.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section III-B,
    doi:10.1109/TIM.2020.3009353.

    Examples
    --------
    >>> code = AxisCode("x", bits=(1, 0, -1, 1), coding_ratios=(0.9, 0.1, math.nan, 0.8))
    >>> code.decided
    3
    """

    axis: str
    bits: tuple[int, ...] = ()
    coding_ratios: tuple[float, ...] = ()
    llr: tuple[float, ...] = ()
    start: int | None = None
    disagreements: int | None = None
    margin: float | None = None

    @property
    def decided(self) -> int:
        """Number of bits with a usable decision (not -1)."""
        return sum(1 for b in self.bits if b >= 0)


@dataclass(frozen=True)
class Measurement:
    """One image measured.

    Attributes
    ----------
    found : bool
        The periodic lattice was found (two spectral peaks, phase planes fitted).
    valid : bool
        The absolute position was decoded and passed its integrity checks
        (for a periodic target: the lattice was measured and passed its
        checks).
    x, y : float
        Target coordinates (``unit``) of the point imaged at the image centre
        ``((W - 1) / 2, (H - 1) / 2)``; NaN unless ``valid``.
    theta : float
        Angle (rad, in (-pi, pi]) of the target's x axis in the image, from
        +u towards +v; NaN unless ``found`` (its quarter turn is only known
        once the global cell is read, so it is NaN if that failed).
    pixel_size : float
        Target units per pixel; NaN unless ``found``.
    unit : str
        Length unit of the target.
    mirrored : bool
        The handedness the image was measured with.
    reason : str or None
        Why the measurement is not valid; None when it is.
    uncertainty : Uncertainty
        Standard uncertainties of x, y, theta, pixel size.
    bits : tuple of AxisCode
        Decoded bits of the x and y axes.
    fine : tuple of float
        Position of the centre modulo one period, ``(x, y)`` in ``unit``,
        known whenever the lattice and its quarter turn are (for relative
        motion and tracking); NaN otherwise.
    period_px : float
        Mean lattice period in pixels.
    image_shape : tuple of int
        ``(H, W)`` of the image.
    absolute : bool
        True for an encoded target; False for a periodic one (SPEC section
        7), whose ``x`` and ``y`` are known modulo one period, in
        ``[0, period)``, and ``theta`` modulo a quarter turn.
    tracked : bool
        The absolute position was carried over from the previous frame by
        phase continuity (:meth:`phasepose.Detector.track`), not decoded
        from this image's code.
    diagnostics : dict
        Figures of merit of each step (peak strength, fit residuals,
        global-cell score and margin, noise scale); not compared.
    track_state : phasepose.stages.TrackState or None
        What :meth:`phasepose.Detector.track` reuses from this valid
        measurement for the next frame; not compared, not written.
    stages : phasepose.stages.Stages or None
        Every stage's result, when measured with ``keep_steps=True``; not
        compared, not written.
    rvec, tvec : tuple of 3 float or None
        With a camera (SPEC section 6) and ``valid``: the Rodrigues vector
        (rad) of ``R`` and ``t`` (unit) in the camera frame, ``X_cam = R (X,
        Y, 0) + t``; ``tvec``'s z is NaN (None in JSON) for a telecentric
        camera.  None without a camera.  With a camera, ``x, y`` are at the
        principal point, ``theta`` the angle of the target's x axis there and
        ``pixel_size`` ``1 / sqrt(|det J|)``.
    tilt : float or None
        Angle (rad, in [0, pi/2)) between the optical axis and the target's normal.
    ambiguous : bool or None
        The image cannot tell the tilt from its mirror image about the
        optical axis (telecentric, or too weak a perspective); ``rvec_alt``
        and ``tvec_alt`` are then the other solution, which may be the true one.
    rvec_alt, tvec_alt : tuple of 3 float or None
        The other solution of the two-fold ambiguity (given whenever a
        camera is; the less likely one).
    u_rvec, u_tvec : tuple of 3 float or None
        Standard uncertainties of the components of rvec (rad) and tvec (unit).
    u_tilt : float or None
        Standard uncertainty of the tilt (rad).
    camera : phasepose.camera.Camera or None
        The camera the image was measured with (None: the in-plane pose of
        SPEC section 2, and no 6-DoF fields); not written.

    Notes
    -----
    The 6-DoF fields are tuples of Python floats, so that measurements
    compare, hash and write as JSON; they may be given as numpy arrays (any
    shape of 3 elements, such as OpenCV's ``(3, 1)``) and are stored as
    such tuples.  ``np.asarray(m.rvec)`` gives them back as arrays, and
    :attr:`rotation` (:attr:`rotation_alt`) the 3 x 3 matrix ``R`` of
    ``rvec`` (``rvec_alt``): ``X_cam = m.rotation @ (X, Y, 0) + m.tvec``.

    See Also
    --------
    phasepose.Detector.measure : makes one from an image.

    Examples
    --------
    >>> import phasepose
    >>> target = phasepose.Target(bits=6, period=9.0)
    >>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
    >>> detector = phasepose.Detector(target)
    >>> m = detector.measure(phasepose.render(target, truth, (128, 128)))
    >>> m.found, m.valid, m.reason
    (True, True, None)
    >>> abs(m.x - truth.x) < 1e-3 and abs(m.y - truth.y) < 1e-3
    True

    An image too small to hold enough code bits gives its lattice, not its
    position, and says why:

    >>> m = detector.measure(phasepose.render(target, truth, (48, 48)))
    >>> m.found, m.valid, math.isnan(m.x)
    (True, False, True)
    >>> print(m.reason)     # doctest: +ELLIPSIS
    x: ... code bits read, 7 needed (image too small or too degraded); y: ...
    """

    found: bool
    valid: bool
    x: float = math.nan
    y: float = math.nan
    theta: float = math.nan
    pixel_size: float = math.nan
    unit: str = "µm"
    mirrored: bool = False
    reason: str | None = None
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    bits: tuple[AxisCode, ...] = ()
    fine: tuple[float, float] = (math.nan, math.nan)
    period_px: float = math.nan
    image_shape: tuple[int, int] = (0, 0)
    tracked: bool = False
    absolute: bool = True
    diagnostics: dict = field(default_factory=dict, compare=False, repr=False)
    track_state: object = field(default=None, compare=False, repr=False)
    stages: object = field(default=None, compare=False, repr=False)
    rvec: tuple[float, float, float] | None = None
    tvec: tuple[float, float, float] | None = None
    tilt: float | None = None
    ambiguous: bool | None = None
    rvec_alt: tuple[float, float, float] | None = None
    tvec_alt: tuple[float, float, float] | None = None
    u_rvec: tuple[float, float, float] | None = None
    u_tvec: tuple[float, float, float] | None = None
    u_tilt: float | None = None
    camera: object = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        for name in _POSE_3D_VECTORS:  # numpy in: stored as tuples of 3 floats
            v = getattr(self, name)
            if v is not None and not (type(v) is tuple and len(v) == 3
                                      and all(type(x) is float for x in v)):
                object.__setattr__(self, name, _vector(name, v))
        for name in ("tilt", "u_tilt"):
            v = getattr(self, name)
            if v is not None and type(v) is not float:
                object.__setattr__(self, name, float(v))
        if self.ambiguous is not None and type(self.ambiguous) is not bool:
            object.__setattr__(self, "ambiguous", bool(self.ambiguous))

    @property
    def rotation(self):
        """``R`` (ndarray 3 x 3) of :attr:`rvec`, or None without a 6-DoF pose.

        Examples
        --------
        >>> m = Measurement(found=True, valid=True, rvec=(0.0, 0.0, math.pi / 2))
        >>> m.rotation.round(12).tolist()[0]
        [0.0, -1.0, 0.0]
        """
        return None if self.rvec is None else _rotation(self.rvec)

    @property
    def rotation_alt(self):
        """``R`` (ndarray 3 x 3) of :attr:`rvec_alt`, or None."""
        return None if self.rvec_alt is None else _rotation(self.rvec_alt)

    def to_dict(self) -> dict:
        """A JSON-ready dict of the measurement.

        Returns
        -------
        dict
            Every field but ``diagnostics`` (and the 6-DoF ones without a
            camera); ``uncertainty`` and ``bits`` as
            dicts, tuples as lists, and NaN or infinite numbers as None.

        Examples
        --------
        >>> import json
        >>> d = Measurement(found=False, valid=False, reason="no lattice").to_dict()
        >>> d["x"], d["reason"], d["uncertainty"]["x"]
        (None, 'no lattice', None)
        >>> json.loads(json.dumps(d)) == d
        True
        """

        def clean(v):
            if isinstance(v, float):
                return None if not math.isfinite(v) else v
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        skip = {"diagnostics", "track_state", "stages", "camera"}
        if self.camera is None:
            skip |= set(POSE_3D_FIELDS)
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in skip}
        d["uncertainty"] = asdict(self.uncertainty)
        d["bits"] = [asdict(b) for b in self.bits]
        return clean(d)

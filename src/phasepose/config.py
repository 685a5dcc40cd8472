"""One configuration of the detector, shared by the API, the command line and campaigns.

:class:`DetectorConfig` holds every option of a :class:`~phasepose.Detector`
except the target; :class:`IntegrityPolicy` holds the thresholds that decide
whether a measurement is ``valid``.  Both are frozen, validated on creation,
and written to and read from plain dicts (:meth:`DetectorConfig.to_dict`,
:meth:`DetectorConfig.from_dict`), which is what a campaign records beside
its table and what the command line builds from its options.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from .camera import Camera
from .phase import PHASE_MODELS

__all__ = ["IntegrityPolicy", "DetectorConfig", "PHASE_MODELS", "POLARITIES"]

#: Dot polarities: bright dots on dark, dark on bright, or decided per image.
POLARITIES = ("bright", "dark", "auto")


def _number(name: str, value, lo: float, hi: float, *, open_lo: bool = False,
            open_hi: bool = False) -> float:
    """``value`` as a float within ``lo .. hi``, or a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    low_ok = value > lo if open_lo else value >= lo
    high_ok = value < hi if open_hi else value <= hi
    if not (low_ok and high_ok):
        raise ValueError(f"{name} must be {'above' if open_lo else 'at least'} {lo:g} and "
                         f"{'below' if open_hi else 'at most'} {hi:g}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class IntegrityPolicy:
    """When a measurement is ``valid``: the integrity thresholds of every stage.

    The lattice stage's geometric checks, the synchronisation's and the code
    placement's all read their thresholds here.

    Attributes
    ----------
    min_margin : float
        Least log-odds (nats) of the best place of each axis's run in the
        code over the second best.  12 nats is odds of 160 000 to 1.
    min_extra_bits : int
        Decided bits needed beyond the code depth on each axis.  Each extra
        bit is one parity check of the code: with ``e`` of them, a run read
        from a foreign target (another depth) fits by chance with
        probability about ``2**-e`` per axis.
    min_cell_score : float
        Least correlation of the global cell with its expected pattern.
    min_cell_margin : float
        Least excess of that correlation over the second-best synchronisation.
    max_axis_skew : float
        Largest departure (rad) of the two lattice axes from a right angle.
    max_period_ratio : float
        Largest relative difference of the two axes' periods.  A square
        lattice seen face on has equal periods; two peaks 10 % apart are not
        one lattice (a tilted view, section 6 of the SPEC, is measured by
        the perspective model, not by this check).
    max_fit_rms : float
        Largest weighted RMS (rad) of a lobe's phase about its fitted plane.
        A fit that has failed (started on the wrong branch of the phase)
        leaves residuals spread over the whole turn, about 1.6 rad RMS.  The
        phase noise of the decodable images tried left at most 0.21 (very low
        light: a contrast of 6 grey levels), and the distortion of the real
        image of ``../shared/data`` 0.33 with the plane model.  Without this
        check such a fit once gave a valid position 0.3 pixel off.

    Raises
    ------
    ValueError
        For a threshold out of its range, naming it.

    Examples
    --------
    >>> from phasepose import IntegrityPolicy
    >>> IntegrityPolicy(min_margin=15.0).min_margin
    15.0
    >>> IntegrityPolicy(min_extra_bits=-1)
    Traceback (most recent call last):
    ...
    ValueError: min_extra_bits must be a whole number from 0 to 64, got -1
    """

    min_margin: float = 12.0
    min_extra_bits: int = 1
    min_cell_score: float = 0.75
    min_cell_margin: float = 0.15
    max_axis_skew: float = 0.05
    max_period_ratio: float = 0.1
    max_fit_rms: float = 1.0

    def __post_init__(self):
        _number("min_margin", self.min_margin, 0.0, 1000.0)
        if isinstance(self.min_extra_bits, bool) or not isinstance(self.min_extra_bits, int) \
                or not 0 <= self.min_extra_bits <= 64:
            raise ValueError(f"min_extra_bits must be a whole number from 0 to 64, "
                             f"got {self.min_extra_bits!r}")
        _number("min_cell_score", self.min_cell_score, -1.0, 1.0)
        _number("min_cell_margin", self.min_cell_margin, 0.0, 2.0)
        _number("max_axis_skew", self.max_axis_skew, 0.0, math.pi / 2, open_lo=True)
        _number("max_period_ratio", self.max_period_ratio, 0.0, 1.0, open_lo=True)
        _number("max_fit_rms", self.max_fit_rms, 0.0, math.pi, open_lo=True)


@dataclass(frozen=True)
class DetectorConfig:
    """Every option of a :class:`~phasepose.Detector` but its target.

    Attributes
    ----------
    mirrored : bool
        The target is seen from its back (through its glass).  The wrong
        choice still gives a valid pose, with x and y exchanged: say it.
    polarity : {"bright", "dark", "auto"}
        Bright dots on a dark background (default), dark dots on a bright
        one, or decide from each image (the polarity whose global cell is
        clearer).  The polarity is fixed by the target and its lighting, so
        say it: under a defocus disc of about 1.5 periods a bright-dot image
        is, at the frequencies the decoder reads, that of a dark-dot target
        1.5 periods away, and "auto" can pick that reading.
    bandwidth : float
        Standard deviation of the Gaussian band-pass filters, as a fraction
        of the code's sub-harmonic spacing ``f0 / 3``, from 0.05 to 0.5.
        Narrower filters reject more of an occluded image's spurious
        spectrum; wider ones follow a less regular lattice.
    period_range : tuple of float
        Lattice periods (pixels) searched, ``2.5 <= min < max <= 1000``.
    phase_model : {"radial", "plane", "cubic"}
        What is fitted to the lattice phase (:func:`phasepose.phase.fit_phase_planes`):
        planes plus the third-order radial distortion of the optics, shared
        by both axes (default); the paper's planes; or planes plus a free
        degree-3 polynomial each, for strongly distorted or tilted views.
    profile : bool
        After a valid decoding, refine the phase planes by a fit of the
        symmetric dot profile to every pixel of every present dot
        (:func:`phasepose.dotprofile.fit_profile`): the resolution step, at
        the Cramér-Rao bound on noise-limited images (``docs/ROBUSTNESS.md``).
    refine : bool
        After a valid decoding, remove the estimator's own bias, measured on
        an exact model image of the target at the measured pose.
    max_step : float
        Largest motion between frames, in periods, that
        :meth:`~phasepose.Detector.track` carries the absolute position over
        (above 0, below 0.5).
    policy : IntegrityPolicy
        The integrity thresholds of ``valid``.
    camera : Camera or None
        The camera (:class:`phasepose.camera.Camera`: focal length in pixels,
        ``inf`` telecentric, and principal point) for the 6-DoF pose of a
        tilted target (SPEC section 6).  None (default): the in-plane pose of
        section 2, as measured without it.  With a camera the lattice is
        searched and fitted as a projective image of the target plane
        (:mod:`phasepose.projective`); the bias refinement, which models a
        fronto-parallel image, is not applied, and ``profile`` is refused.

    Raises
    ------
    ValueError
        For an option out of its range, naming it.

    Examples
    --------
    >>> from phasepose import DetectorConfig, IntegrityPolicy
    >>> cfg = DetectorConfig(refine=False, policy=IntegrityPolicy(min_margin=15.0))
    >>> cfg.to_dict()["policy"]["min_margin"]
    15.0
    >>> DetectorConfig.from_dict(cfg.to_dict()) == cfg
    True
    """

    mirrored: bool = False
    polarity: str = "bright"
    bandwidth: float = 0.35
    period_range: tuple[float, float] = (4.0, 40.0)
    phase_model: str = "radial"
    profile: bool = False
    refine: bool = True
    max_step: float = 0.25
    policy: IntegrityPolicy = field(default_factory=IntegrityPolicy)
    camera: Camera | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        for name in ("mirrored", "profile", "refine"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if self.polarity not in POLARITIES:
            raise ValueError(f"polarity must be 'auto', 'bright' or 'dark', "
                             f"got {self.polarity!r}")
        set_(self, "bandwidth", _number("bandwidth", self.bandwidth, 0.05, 0.5))
        try:
            lo, hi = (float(v) for v in self.period_range)
        except (TypeError, ValueError):
            lo = hi = math.nan
        if not (2.5 <= lo < hi <= 1000):
            raise ValueError(f"period range must satisfy 2.5 <= min < max <= 1000 pixels, "
                             f"got {self.period_range!r}")
        set_(self, "period_range", (lo, hi))
        if self.phase_model not in PHASE_MODELS:
            raise ValueError(f"phase model must be one of {', '.join(PHASE_MODELS)}, "
                             f"got {self.phase_model!r}")
        set_(self, "max_step", _number("max_step", self.max_step, 0.0, 0.5, open_lo=True,
                                       open_hi=True))
        if not isinstance(self.policy, IntegrityPolicy):
            raise ValueError(f"policy must be an IntegrityPolicy, got "
                             f"{type(self.policy).__name__}")
        if self.camera is not None and not isinstance(self.camera, Camera):
            raise ValueError(f"camera must be a phasepose.camera.Camera or None, got "
                             f"{type(self.camera).__name__}")

    def to_dict(self) -> dict:
        """The configuration as plain JSON-ready data (the policy as a nested dict,
        the camera, when there is one, as ``{"focal_px", "principal"}``, a
        telecentric focal length as None).

        Without a camera the dict has no ``camera`` key: the settings that
        campaigns recorded before there was one still compare equal.
        """
        out = asdict(self)
        out["period_range"] = list(self.period_range)
        if self.camera is None:
            del out["camera"]
        else:
            out["camera"] = self.camera.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "DetectorConfig":
        """The configuration :meth:`to_dict` gave; unknown keys are a ValueError.

        Raises
        ------
        ValueError
            For an unknown key or an invalid value, naming it.
        """
        if not isinstance(data, dict):
            raise ValueError(f"a detector configuration must be a dict, got "
                             f"{type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown detector option(s): {', '.join(unknown)}")
        values = dict(data)
        if "policy" in values:
            policy = values["policy"]
            if isinstance(policy, dict):
                names = {f.name for f in fields(IntegrityPolicy)}
                bad = sorted(set(policy) - names)
                if bad:
                    raise ValueError(f"unknown integrity threshold(s): {', '.join(bad)}")
                values["policy"] = IntegrityPolicy(**policy)
        camera = values.get("camera")
        if isinstance(camera, dict):
            bad = sorted(set(camera) - {"focal_px", "principal"})
            if bad:
                raise ValueError(f"unknown camera key(s): {', '.join(bad)}")
            focal = camera.get("focal_px")
            principal = camera.get("principal")
            values["camera"] = Camera(math.inf if focal is None else focal,
                                      None if principal is None else tuple(principal))
        if "period_range" in values and isinstance(values["period_range"], list):
            values["period_range"] = tuple(values["period_range"])
        return cls(**values)

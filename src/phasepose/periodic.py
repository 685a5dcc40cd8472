"""Plain periodic targets (SPEC section 7): a lattice of dots with no code.

A :class:`PeriodicTarget` is a grid of ``n_rows`` x ``n_cols`` square dots of
side ``dot_size`` (default half the period), dot ``(r, c)`` centred at
``(c period, r period)``.  It draws, exports and renders like an encoded
:class:`~phasepose.Target` (it has the same lattice interface:
``dot_present``, ``line_range``, ``region_lines``), and a
:class:`~phasepose.Detector` built on it measures the pose of SPEC section 2
with ``x`` and ``y`` known modulo one period, in ``[0, period)``, and ``θ``
modulo a quarter turn, in ``(-π/4, π/4]``: such a measurement is
``absolute = False``.  With a camera (SPEC section 6) it also gives the
6-DoF pose, relative too: ``tvec`` is the position of the lattice node at
``(x, y) = (0, 0)`` of the measurement, and ``rvec`` the rotation of the axes
it chose, known modulo a quarter turn about the normal
(:func:`phasepose.stages.periodic_pose_3d`, ``docs/TILT.md``).

Descriptor (the reference tools' key names)::

    {"PeriodicPattern": {"period": 9.0, "unit": "µm", "nRows": 200, "nCols": 300}}
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from .target import (MAX_DESCRIPTOR_DEPTH, _descriptor_number, _nesting, _positive, _short,
                     _text, atomic_write, normalise_unit, region_numbers)

__all__ = ["PeriodicTarget", "load_target", "MAX_DOTS_PER_SIDE"]

#: Largest number of rows or columns a periodic target may have (a metre of
#: lattice at a 1 µm period).
MAX_DOTS_PER_SIDE = 10**6


def _count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not 1 <= value <= MAX_DOTS_PER_SIDE:
        raise ValueError(f"{name} must be a whole number from 1 to {MAX_DOTS_PER_SIDE}, "
                         f"got {_short(value)}")
    return int(value)


@dataclass(frozen=True)
class PeriodicTarget:
    """A plain lattice of square dots (SPEC section 7).

    Parameters
    ----------
    period : float
        Lattice period, in ``unit``.
    unit : str
        Length unit: nm, µm (um), mm or m.
    n_rows, n_cols : int
        Extent of the lattice in dots (what an export draws).
    dot_size : float, optional
        Side of the square dots, in ``unit``; default ``period / 2``.
    description : str, optional
        Free text kept in the descriptor.
    extra : mapping, optional
        Unknown descriptor keys, kept on a read-write round trip.

    Raises
    ------
    ValueError
        For a period, dot size or extent out of range, naming it.

    Examples
    --------
    >>> import phasepose
    >>> from phasepose.periodic import PeriodicTarget
    >>> grid = PeriodicTarget(9.0, n_rows=6000, n_cols=6000)
    >>> pose = phasepose.Pose(x=20013.7, y=30007.2, theta=0.41, pixel_size=9.0 / 11.0)
    >>> m = phasepose.Detector(grid).measure(phasepose.render(grid, pose, (256, 256)))
    >>> m.valid, m.absolute, round(m.x, 4), round(m.y, 4), round(m.theta, 4)
    (True, False, 6.7, 1.2, 0.41)
    """

    period: float
    unit: str = "µm"
    n_rows: int = 100
    n_cols: int = 100
    dot_size: float | None = None
    description: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "period", _positive("period", self.period))
        set_(self, "unit", normalise_unit(self.unit))
        set_(self, "n_rows", _count("the number of rows (nRows)", self.n_rows))
        set_(self, "n_cols", _count("the number of columns (nCols)", self.n_cols))
        dot = self.period / 2 if self.dot_size is None else _positive("dot size", self.dot_size)
        if dot > self.period:
            raise ValueError(f"dot size {dot} is larger than the period {self.period}")
        set_(self, "dot_size", dot)
        set_(self, "extra", MappingProxyType(dict(self.extra)))

    def __reduce__(self):  # the read-only mapping of extra keys does not pickle
        return (self.__class__, (self.period, self.unit, self.n_rows, self.n_cols,
                                 self.dot_size, self.description, dict(self.extra)))

    #: No code: the position is known modulo one period.
    absolute = False
    region_of_interest = None

    # -- the lattice (the interface the forward model and the exports use) --
    @property
    def n_lines(self) -> int:
        """The larger of the two extents, in lines."""
        return max(self.n_rows, self.n_cols)

    def dot_present(self, r, c) -> np.ndarray:
        """Boolean array: is dot ``(r, c)`` on the lattice?"""
        r = np.asarray(r)
        c = np.asarray(c)
        return (r >= 0) & (r < self.n_rows) & (c >= 0) & (c < self.n_cols)

    def line_range(self, lo: float, hi: float) -> tuple[int, int]:
        """First and last line whose dot overlaps ``[lo, hi]`` (target unit)."""
        half = self.dot_size / 2
        first = max(0, math.ceil((lo - half) / self.period))
        last = min(self.n_lines - 1, math.floor((hi + half) / self.period))
        return first, last

    def region_lines(self, region=None) -> tuple[int, int, int, int]:
        """``(r0, r1, c0, c1)``: inclusive row and column ranges of a region (default all)."""
        if region is None:
            return 0, self.n_rows - 1, 0, self.n_cols - 1
        x, y, w, h = region_numbers(region)
        c0, c1 = self.line_range(x, x + w)
        r0, r1 = self.line_range(y, y + h)
        c1, r1 = min(c1, self.n_cols - 1), min(r1, self.n_rows - 1)
        if c0 > c1 or r0 > r1:
            raise ValueError(f"region {tuple(region)} holds no dot of the target")
        return r0, r1, c0, c1

    def dot_count(self, region=None) -> int:
        """Number of dots in a region (default: the whole lattice)."""
        r0, r1, c0, c1 = self.region_lines(region)
        return (r1 - r0 + 1) * (c1 - c0 + 1)

    def with_(self, **changes) -> "PeriodicTarget":
        """A copy with some fields changed (a region of interest is not kept)."""
        changes.pop("region_of_interest", None)
        return replace(self, **changes)

    # -- descriptor ----------------------------------------------------------
    @classmethod
    def from_descriptor(cls, data: Mapping[str, Any]) -> "PeriodicTarget":
        """Build a periodic target from a parsed JSON descriptor (SPEC section 7).

        Raises
        ------
        ValueError
            If the descriptor is not a ``PeriodicPattern`` or lacks a required key.
        """
        if not isinstance(data, Mapping) or not isinstance(data.get("PeriodicPattern"),
                                                           Mapping):
            raise ValueError('a periodic target descriptor must hold a "PeriodicPattern" '
                             'object')
        if _nesting(data, MAX_DESCRIPTOR_DEPTH) > MAX_DESCRIPTOR_DEPTH:
            raise ValueError(f"a target descriptor is nested more than {MAX_DESCRIPTOR_DEPTH} "
                             "levels deep: it is not one")
        d = dict(data["PeriodicPattern"])
        for key in ("period", "unit", "nRows", "nCols"):
            if key not in d:
                raise ValueError(f'periodic target descriptor lacks the required key "{key}"')
        unit = d.pop("unit")
        if not isinstance(unit, str):
            raise ValueError(f"unit must be a string, got {_short(unit)}")
        dot = d.pop("dotSize", None)
        return cls(period=_descriptor_number("period", d.pop("period")), unit=unit,
                   n_rows=d.pop("nRows"), n_cols=d.pop("nCols"),
                   dot_size=None if dot is None else _descriptor_number("dotSize", dot),
                   description=_text(d.pop("description", "")), extra=d)

    def to_descriptor(self) -> dict[str, Any]:
        """The JSON descriptor of this target, unknown keys included."""
        d: dict[str, Any] = {"description": self.description or "periodic target",
                             "unit": self.unit, "period": self.period,
                             "nRows": self.n_rows, "nCols": self.n_cols}
        if not math.isclose(self.dot_size, self.period / 2):
            d["dotSize"] = self.dot_size
        for k, v in self.extra.items():
            d.setdefault(k, v)
        return {"PeriodicPattern": d}

    @property
    def size(self) -> float:
        """Side of the drawn lattice along its larger extent, in ``unit``."""
        return (self.n_lines - 1) * self.period + self.dot_size

    @classmethod
    def load(cls, path) -> "PeriodicTarget":
        """Read a JSON descriptor file of a periodic target."""
        target = load_target(path)
        if not isinstance(target, cls):
            raise ValueError(f"{path} describes an encoded target (MegarenaPattern), not a "
                             "periodic one")
        return target

    def save(self, path) -> None:
        """Write the JSON descriptor (atomically)."""
        atomic_write(path, json.dumps(self.to_descriptor(), indent=4, ensure_ascii=False) + "\n")


def load_target(path):
    """Read a target descriptor file: an encoded :class:`~phasepose.Target` or a
    :class:`PeriodicTarget`, by its top-level key.

    Raises
    ------
    ValueError
        If the file cannot be read, is not JSON, or describes neither.
    """
    from .target import Target

    path = Path(path)
    data = Target.read_descriptor(path)
    try:
        if isinstance(data, dict) and "PeriodicPattern" in data:
            return PeriodicTarget.from_descriptor(data)
        return Target.from_descriptor(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None

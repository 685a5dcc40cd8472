"""The encoded target: its lattice, its dots, and its JSON descriptor (SPEC section 1).

A target is a square lattice of square dots of period ``period`` and side
``dot_size`` (default ``period / 2``).  Dot ``(r, c)`` sits at ``x = c period``,
``y = r period`` and is present iff ``s[r] == s[c] == 1`` and not
``r % 3 == c % 3 == 0``, ``s`` being the line sequence of
:mod:`phasepose.sequence`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from ._files import atomic_write  # the package's one atomic write, re-exported here
from .sequence import check_depth, code_bits, line_sequence

__all__ = ["Target", "normalise_unit", "UNITS_IN_METRES", "atomic_write"]

#: Accepted length units and their size in metres; "um" is read as "µm".
UNITS_IN_METRES = {"nm": 1e-9, "µm": 1e-6, "mm": 1e-3, "m": 1.0}
_UNIT_ALIASES = {"um": "µm", "μm": "µm", "micron": "µm", "microns": "µm"}


def normalise_unit(unit: str) -> str:
    """Return the canonical spelling of a length unit, or raise ValueError."""
    if not isinstance(unit, str):
        raise ValueError(f"unit must be a string, got {unit!r}")
    u = _UNIT_ALIASES.get(unit.strip(), unit.strip())
    if u not in UNITS_IN_METRES:
        raise ValueError(f"unknown unit {unit!r}: use one of nm, µm (or um), mm, m")
    return u


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class Target:
    """An encoded target.

    Parameters
    ----------
    bits : int
        Code depth ``n``, 4 to 20.
    period : float
        Lattice period, in ``unit``.
    unit : str
        Length unit: nm, µm (um), mm or m.
    dot_size : float, optional
        Side of the square dots, in ``unit``; default ``period / 2``.
    region_of_interest : tuple of 4 floats, optional
        ``(x, y, width, height)`` in ``unit``: what an export draws by default.
    description, author, date : str, optional
        Free text kept in the descriptor.
    extra : mapping, optional
        Unknown descriptor keys, kept so that a read-write round trip loses nothing.
    """

    bits: int
    period: float
    unit: str = "µm"
    dot_size: float | None = None
    region_of_interest: tuple[float, float, float, float] | None = None
    description: str = ""
    author: str = ""
    date: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "bits", check_depth(self.bits))
        set_(self, "period", _positive("period", self.period))
        set_(self, "unit", normalise_unit(self.unit))
        dot = self.period / 2 if self.dot_size is None else _positive("dot size", self.dot_size)
        if dot > self.period:
            raise ValueError(f"dot size {dot} is larger than the period {self.period}")
        set_(self, "dot_size", dot)
        if self.region_of_interest is not None:
            roi = tuple(float(v) for v in self.region_of_interest)
            if len(roi) != 4 or not all(map(math.isfinite, roi)) or roi[2] <= 0 or roi[3] <= 0:
                raise ValueError("region of interest must be (x, y, width, height) with positive "
                                 "width and height")
            set_(self, "region_of_interest", roi)
        set_(self, "extra", MappingProxyType(dict(self.extra)))

    def __reduce__(self):  # the read-only mapping of extra keys does not pickle
        return (self.__class__, (self.bits, self.period, self.unit, self.dot_size,
                                 self.region_of_interest, self.description, self.author,
                                 self.date, dict(self.extra)))

    # -- the lattice ---------------------------------------------------------
    @property
    def n_lines(self) -> int:
        """Number of lattice lines (and columns) ``L = 3 (2**n + n - 2)``."""
        return 3 * (2**self.bits + self.bits - 2)

    @property
    def size(self) -> float:
        """Side of the drawn target, ``(L - 1) period + dot_size``, in ``unit``."""
        return (self.n_lines - 1) * self.period + self.dot_size

    @property
    def code_bits(self) -> np.ndarray:
        """The code bits (see :func:`phasepose.sequence.code_bits`)."""
        return code_bits(self.bits)

    @property
    def line_sequence(self) -> np.ndarray:
        """The line sequence ``s`` (see :func:`phasepose.sequence.line_sequence`)."""
        return line_sequence(self.bits)

    def dot_present(self, r, c) -> np.ndarray:
        """Boolean array: is dot ``(r, c)`` present?  Out-of-range lines have no dots."""
        r = np.asarray(r)
        c = np.asarray(c)
        L = self.n_lines
        s = self.line_sequence
        inside = (r >= 0) & (r < L) & (c >= 0) & (c < L)
        rr = np.clip(r, 0, L - 1)
        cc = np.clip(c, 0, L - 1)
        corner = (rr % 3 == 0) & (cc % 3 == 0)
        return inside & (s[rr] == 1) & (s[cc] == 1) & ~corner

    def line_range(self, lo: float, hi: float) -> tuple[int, int]:
        """First and last line whose dot overlaps ``[lo, hi]`` (target unit), clipped
        to the target."""
        half = self.dot_size / 2
        first = max(0, math.ceil((lo - half) / self.period))
        last = min(self.n_lines - 1, math.floor((hi + half) / self.period))
        return first, last

    def region_lines(self, region=None) -> tuple[int, int, int, int]:
        """``(r0, r1, c0, c1)``: inclusive line and column ranges of a region (default:
        the region of interest, or all)."""
        region = region if region is not None else self.region_of_interest
        if region is None:
            return 0, self.n_lines - 1, 0, self.n_lines - 1
        try:
            if isinstance(region, (str, bytes)):
                raise TypeError
            x, y, w, h = (float(v) for v in region)
        except (TypeError, ValueError):
            raise ValueError(
                f"a region must be 4 numbers (x, y, width, height), got {region!r}"
            ) from None
        if not all(map(math.isfinite, (x, y, w, h))):
            raise ValueError(f"a region must be 4 finite numbers, got {(x, y, w, h)}")
        if not (w > 0 and h > 0):
            raise ValueError("a region must have a positive width and height")
        c0, c1 = self.line_range(x, x + w)
        r0, r1 = self.line_range(y, y + h)
        if c0 > c1 or r0 > r1:
            raise ValueError(f"region {tuple(region)} holds no dot of the target")
        return r0, r1, c0, c1

    def with_(self, **changes) -> "Target":
        """A copy with some fields changed."""
        return replace(self, **changes)

    # -- descriptor ----------------------------------------------------------
    @classmethod
    def from_descriptor(cls, data: Mapping[str, Any]) -> "Target":
        """Build a target from a parsed JSON descriptor (SPEC section 1)."""
        if not isinstance(data, Mapping) or not isinstance(data.get("MegarenaPattern"), Mapping):
            raise ValueError('a target descriptor must hold a "MegarenaPattern" object')
        d = dict(data["MegarenaPattern"])
        depth_key = "codeDepth" if "codeDepth" in d else "codeSize"
        if depth_key not in d:
            raise ValueError('target descriptor lacks the required key "codeDepth" '
                             '(or "codeSize")')
        for key in ("period", "unit"):
            if key not in d:
                raise ValueError(f'target descriptor lacks the required key "{key}"')
        depth = d.pop(depth_key)
        d.pop("codeSize" if depth_key == "codeDepth" else "codeDepth", None)
        roi = d.pop("regionOfInterest", None)
        if roi is not None and (not isinstance(roi, (list, tuple)) or len(roi) != 4):
            raise ValueError("regionOfInterest must be a list of 4 numbers [x, y, width, height]")
        return cls(
            bits=depth,
            period=d.pop("period"),
            unit=d.pop("unit"),
            dot_size=d.pop("dotSize", None),
            region_of_interest=roi,
            description=str(d.pop("description", "")),
            author=str(d.pop("author", "")),
            date=str(d.pop("date", "")),
            extra=d,
        )

    def to_descriptor(self) -> dict[str, Any]:
        """The JSON descriptor of this target, unknown keys included."""
        d: dict[str, Any] = {"description": self.description or f"{self.bits}-bit target"}
        d["unit"] = self.unit
        d["codeDepth"] = self.bits
        d["period"] = self.period
        if not math.isclose(self.dot_size, self.period / 2):
            d["dotSize"] = self.dot_size
        if self.region_of_interest is not None:
            d["regionOfInterest"] = list(self.region_of_interest)
        if self.author:
            d["author"] = self.author
        if self.date:
            d["date"] = self.date
        for k, v in self.extra.items():
            d.setdefault(k, v)
        return {"MegarenaPattern": d}

    @classmethod
    def load(cls, path) -> "Target":
        """Read a JSON descriptor file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ValueError(f"cannot read target descriptor {path}: "
                             f"{exc.strerror or exc}") from None
        except UnicodeDecodeError:
            raise ValueError(f"target descriptor {path} is not UTF-8 text") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"target descriptor {path} is not valid JSON: {exc.msg} "
                             f"(line {exc.lineno})") from None
        try:
            return cls.from_descriptor(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def save(self, path) -> None:
        """Write the JSON descriptor (atomically)."""
        atomic_write(path, json.dumps(self.to_descriptor(), indent=4, ensure_ascii=False) + "\n")

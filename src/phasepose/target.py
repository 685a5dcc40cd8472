"""The encoded target: its lattice, its dots, and its JSON descriptor (SPEC section 1).

A target is a square lattice of square dots of period ``period`` and side
``dot_size`` (default ``period / 2``).  Dot ``(r, c)`` sits at ``x = c period``,
``y = r period`` and is present iff ``s[r] == s[c] == 1`` and not
``r % 3 == c % 3 == 0``, ``s`` being the line sequence of
:mod:`phasepose.sequence`.

References
----------
A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent, "Robust
phase-based decoding for absolute (X, Y, Θ) positioning by vision", IEEE Trans.
Instrum. Meas. 70 (2021), Section II, doi:10.1109/TIM.2020.3009353.

Examples
--------
>>> from phasepose import Target
>>> target = Target(bits=12, period=9.0, unit="µm")
>>> target.n_lines, target.size            # lines, and the side in µm
(12318, 110857.5)
"""

from __future__ import annotations

import json
import math
import reprlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from ._files import atomic_write, open_regular_file  # atomic_write re-exported here
from .sequence import MAX_DEPTH, MIN_DEPTH, check_depth, code_bits, line_sequence

__all__ = ["Target", "normalise_unit", "region_numbers", "UNITS_IN_METRES", "atomic_write"]

#: Accepted length units and their size in metres; "um" is read as "µm".
UNITS_IN_METRES = {"nm": 1e-9, "µm": 1e-6, "mm": 1e-3, "m": 1.0}
_UNIT_ALIASES = {"um": "µm", "μm": "µm", "micron": "µm", "microns": "µm"}


def normalise_unit(unit: str) -> str:
    """The canonical spelling of a length unit.

    Parameters
    ----------
    unit : str
        ``"nm"``, ``"µm"`` (also ``"um"``, ``"μm"``, ``"micron"``), ``"mm"`` or ``"m"``.

    Returns
    -------
    str
        A key of :data:`UNITS_IN_METRES`.

    Raises
    ------
    ValueError
        If ``unit`` is not a string or not a known length unit.

    Examples
    --------
    >>> normalise_unit("um")
    'µm'
    >>> normalise_unit("inch")
    Traceback (most recent call last):
    ...
    ValueError: unknown unit 'inch': use one of nm, µm (or um), mm, m
    """
    if not isinstance(unit, str):
        raise ValueError(f"unit must be a string, got {unit!r}")
    u = _UNIT_ALIASES.get(unit.strip(), unit.strip())
    if u not in UNITS_IN_METRES:
        raise ValueError(f"unknown unit {unit!r}: use one of nm, µm (or um), mm, m")
    return u


def region_numbers(region) -> tuple[float, float, float, float]:
    """``(x, y, width, height)`` of a region as floats, or a ValueError saying what is wrong.

    Shared by every kind of target (:meth:`Target.region_lines`,
    :meth:`phasepose.periodic.PeriodicTarget.region_lines`).

    Parameters
    ----------
    region : sequence of 4 numbers
        ``(x, y, width, height)`` in the target unit.

    Returns
    -------
    tuple of 4 float

    Raises
    ------
    ValueError
        Unless 4 finite numbers with a positive width and height.

    Examples
    --------
    >>> region_numbers([0, 1, 2, 3])
    (0.0, 1.0, 2.0, 3.0)
    """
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
    return x, y, w, h


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


#: Largest descriptor file read, in bytes (a descriptor is a few hundred bytes).
MAX_DESCRIPTOR_BYTES = 1 << 20
#: Deepest nesting of JSON objects and lists accepted in a descriptor (one holds 3 levels;
#: unknown keys are kept and written back, so they must stay printable and picklable).
MAX_DESCRIPTOR_DEPTH = 32


def _short(value, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for messages (one line)."""
    short = reprlib.Repr()
    short.maxlevel, short.maxstring, short.maxother, short.maxlong = 3, limit, limit, limit
    try:
        text = short.repr(value)
    except Exception:  # a value whose repr fails must not hide the message
        text = f"a {type(value).__name__}"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _descriptor_number(key: str, value, *, positive: bool = True) -> float:
    """A descriptor's number as a float; a positive finite one unless ``positive`` is False."""
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    if not _is_number(value):
        raise ValueError(f"{key} must be a number, got {_short(value)}")
    try:
        v = float(value)
    except OverflowError:
        v = math.inf
    if not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(f"{key} must be a {'positive ' if positive else ''}finite number, "
                         f"got {_short(value)}")
    return v


def _text(value) -> str:
    """A free-text field: a string, or a number or boolean written as text."""
    if isinstance(value, str):
        return value
    if value is None or isinstance(value, (int, float)):
        return "" if value is None else str(value)
    raise ValueError(f"description, author and date must be text, got {_short(value)}")


def _nesting(value, limit: int) -> int:
    """Depth of nested lists and mappings in ``value``, counted without recursion and up to
    ``limit + 1`` at most."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, Mapping):
            children = item.values()
        elif isinstance(item, (list, tuple)):
            children = item
        else:
            continue
        deepest = max(deepest, level)
        if deepest > limit:
            return deepest
        stack.extend((child, level + 1) for child in children)
    return deepest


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

    Raises
    ------
    ValueError
        If the depth is not supported, the period or dot size is not a
        positive number, the dot is larger than the period, the unit is
        unknown, or the region of interest is not four finite numbers with a
        positive width and height.

    See Also
    --------
    phasepose.export : write the target as JSON, PNG, SVG, GDSII or OASIS.

    References
    ----------
    A. N. André et al., IEEE Trans. Instrum. Meas. 70 (2021), Section II,
    doi:10.1109/TIM.2020.3009353; the descriptor is that of the authors'
    "Megarena" tools (SPEC section 1).

    Examples
    --------
    >>> target = Target(bits=12, period=9.0, unit="um")
    >>> target.unit, target.dot_size
    ('µm', 4.5)
    >>> bool(target.dot_present(0, 1)), bool(target.dot_present(0, 0))
    (True, False)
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
        """Whether dot ``(r, c)`` is present.

        Parameters
        ----------
        r, c : array_like of int
            Line (row) and column indices, broadcast together.

        Returns
        -------
        ndarray of bool
            True where ``s[r] == s[c] == 1`` and not ``r % 3 == c % 3 == 0``;
            lines and columns outside ``0 .. n_lines - 1`` have no dots.

        Examples
        --------
        >>> Target(bits=12, period=9.0).dot_present([0, 0, 1, -1], [0, 1, 1, 1])
        array([False,  True,  True, False])
        """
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
        """First and last line whose dots overlap an interval.

        Parameters
        ----------
        lo, hi : float
            The interval ``[lo, hi]`` along one target axis, in ``unit``.

        Returns
        -------
        (int, int)
            The first and last line index, clipped to the target; the first is
            larger than the last when no line's dots reach the interval.

        Examples
        --------
        >>> Target(bits=12, period=9.0).line_range(100.0, 130.0)
        (11, 14)
        """
        half = self.dot_size / 2
        first = max(0, math.ceil((lo - half) / self.period))
        last = min(self.n_lines - 1, math.floor((hi + half) / self.period))
        return first, last

    def region_lines(self, region=None) -> tuple[int, int, int, int]:
        """The lines and columns whose dots overlap a region.

        Parameters
        ----------
        region : tuple of 4 floats, optional
            ``(x, y, width, height)`` in ``unit``; default the region of
            interest, else the whole target.

        Returns
        -------
        (int, int, int, int)
            ``(r0, r1, c0, c1)``: the inclusive ranges of lines (along y) and
            columns (along x).

        Raises
        ------
        ValueError
            If the region is not four finite numbers with a positive width and
            height, or holds no dot of the target.

        Examples
        --------
        >>> Target(bits=12, period=9.0).region_lines((100.0, 200.0, 50.0, 50.0))
        (22, 28, 11, 16)
        """
        region = region if region is not None else self.region_of_interest
        if region is None:
            return 0, self.n_lines - 1, 0, self.n_lines - 1
        x, y, w, h = region_numbers(region)
        c0, c1 = self.line_range(x, x + w)
        r0, r1 = self.line_range(y, y + h)
        if c0 > c1 or r0 > r1:
            raise ValueError(f"region {tuple(region)} holds no dot of the target")
        return r0, r1, c0, c1

    def with_(self, **changes) -> "Target":
        """A copy with some fields changed.

        Parameters
        ----------
        **changes
            New values of fields of :class:`Target`; the others are kept
            (``dot_size`` too: pass it with a new ``period`` to change both).

        Returns
        -------
        Target

        Raises
        ------
        ValueError
            If the new fields make an invalid target.

        Examples
        --------
        >>> Target(bits=12, period=9.0).with_(region_of_interest=(0, 0, 90, 90)).region_lines()
        (0, 10, 0, 10)
        """
        return replace(self, **changes)

    # -- descriptor ----------------------------------------------------------
    @classmethod
    def from_descriptor(cls, data: Mapping[str, Any]) -> "Target":
        """Build a target from a parsed JSON descriptor (SPEC section 1).

        Parameters
        ----------
        data : mapping
            ``{"MegarenaPattern": {...}}`` with ``codeDepth`` (or the older
            ``codeSize``), ``period`` and ``unit``, and optionally ``dotSize``,
            ``regionOfInterest``, ``description``, ``author`` and ``date``;
            other keys are kept in :attr:`extra`.

        Returns
        -------
        Target

        Raises
        ------
        ValueError
            With a one-line message, for anything but a descriptor: missing keys,
            values of the wrong type, nesting deeper than
            :data:`MAX_DESCRIPTOR_DEPTH`, a periodic target's descriptor.

        Examples
        --------
        >>> d = {"MegarenaPattern": {"codeDepth": 12, "period": 9, "unit": "um", "lens": "x10"}}
        >>> target = Target.from_descriptor(d)
        >>> target.bits, target.period, dict(target.extra)
        (12, 9.0, {'lens': 'x10'})
        """
        if isinstance(data, Mapping) and "PeriodicPattern" in data:
            raise ValueError("this descriptor is a periodic target (PeriodicPattern), not an "
                             "encoded one: measure it with --periodic "
                             "(phasepose.periodic.PeriodicTarget)")
        if not isinstance(data, Mapping) or not isinstance(data.get("MegarenaPattern"), Mapping):
            raise ValueError('a target descriptor must hold a "MegarenaPattern" object')
        depth = _nesting(data, MAX_DESCRIPTOR_DEPTH)
        if depth > MAX_DESCRIPTOR_DEPTH:
            raise ValueError(f"a target descriptor is nested more than {MAX_DESCRIPTOR_DEPTH} "
                             "levels deep: it is not one")
        d = dict(data["MegarenaPattern"])
        depth_key = "codeDepth" if "codeDepth" in d else "codeSize"
        if depth_key not in d:
            raise ValueError('target descriptor lacks the required key "codeDepth" '
                             '(or "codeSize")')
        for key in ("period", "unit"):
            if key not in d:
                raise ValueError(f'target descriptor lacks the required key "{key}"')
        depth = d.pop(depth_key)
        if isinstance(depth, bool) or not isinstance(depth, int):
            raise ValueError(f"{depth_key} must be an integer, got {_short(depth)}")
        if not -1000 < depth < 1000:  # Target checks the range; a short number in the message
            raise ValueError(f"code depth {_short(depth)} is not supported: use {MIN_DEPTH} to "
                             f"{MAX_DEPTH} bits")
        d.pop("codeSize" if depth_key == "codeDepth" else "codeDepth", None)
        period = _descriptor_number("period", d.pop("period"))
        dot = d.pop("dotSize", None)
        dot = None if dot is None else _descriptor_number("dotSize", dot)
        unit = d.pop("unit")
        if not isinstance(unit, str):
            raise ValueError(f"unit must be a string, got {_short(unit)}")
        roi = d.pop("regionOfInterest", None)
        if roi is not None and (not isinstance(roi, (list, tuple)) or len(roi) != 4
                                or not all(_is_number(v) for v in roi)):
            raise ValueError("regionOfInterest must be a list of 4 numbers [x, y, width, "
                             f"height], got {_short(roi)}")
        if roi is not None:
            roi = tuple(_descriptor_number("regionOfInterest", v, positive=False) for v in roi)
        return cls(
            bits=depth,
            period=period,
            unit=unit,
            dot_size=dot,
            region_of_interest=roi,
            description=_text(d.pop("description", "")),
            author=_text(d.pop("author", "")),
            date=_text(d.pop("date", "")),
            extra=d,
        )

    def to_descriptor(self) -> dict[str, Any]:
        """The JSON descriptor of this target, unknown keys included.

        Returns
        -------
        dict
            ``{"MegarenaPattern": {...}}``, ready for :func:`json.dumps`;
            :meth:`from_descriptor` reads it back to an equal target (an empty
            description is written as ``"<n>-bit target"``).

        Examples
        --------
        >>> Target(bits=4, period=1.0).to_descriptor()["MegarenaPattern"]
        {'description': '4-bit target', 'unit': 'µm', 'codeDepth': 4, 'period': 1.0}
        """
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
        """Read a JSON descriptor file.

        Parameters
        ----------
        path : str or path-like
            A UTF-8 JSON file, as written by :meth:`save`.

        Returns
        -------
        Target

        Raises
        ------
        ValueError
            If the file cannot be read, is not JSON, or is not a valid
            descriptor; the message names the file.

        Examples
        --------
        >>> Target(bits=8, period=20.0, description="mask 1").save("t.json")
        >>> Target.load("t.json").description
        'mask 1'
        """
        path = Path(path)
        data = cls.read_descriptor(path)
        try:
            return cls.from_descriptor(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    @staticmethod
    def read_descriptor(path) -> Any:
        """The parsed JSON of a descriptor file, of any kind of target.

        Parameters
        ----------
        path : str or path-like
            A UTF-8 JSON file.

        Returns
        -------
        object
            The parsed JSON (not yet checked to be a descriptor).

        Raises
        ------
        ValueError
            If the file cannot be read or is not JSON; the message names the file.
            Only a regular file of at most :data:`MAX_DESCRIPTOR_BYTES` is read:
            a FIFO would block, ``/dev/zero`` never ends.

        Examples
        --------
        >>> Target(bits=8, period=20.0).save("t.json")
        >>> sorted(Target.read_descriptor("t.json"))
        ['MegarenaPattern']
        """
        path = Path(path)
        fh, size = open_regular_file(path, "a target descriptor (JSON file)", error=ValueError,
                                     cannot="cannot read target descriptor {path}: {why}")
        with fh:
            raw = b"" if size > MAX_DESCRIPTOR_BYTES else fh.read(MAX_DESCRIPTOR_BYTES + 1)
        if size > MAX_DESCRIPTOR_BYTES or len(raw) > MAX_DESCRIPTOR_BYTES:
            raise ValueError(f"target descriptor {path} is {max(size, len(raw))} bytes, more "
                             f"than a descriptor holds (at most {MAX_DESCRIPTOR_BYTES}): not read")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError(f"target descriptor {path} is not UTF-8 text") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"target descriptor {path} is not valid JSON: {exc.msg} "
                             f"(line {exc.lineno})") from None
        except RecursionError:
            raise ValueError(f"target descriptor {path} is nested too deeply to be one") from None
        except ValueError as exc:  # e.g. a number of more than 4300 digits
            raise ValueError(f"target descriptor {path} is not valid JSON: "
                             f"{_short(str(exc), 120)[1:-1]}") from None
        return data

    def save(self, path) -> None:
        """Write the JSON descriptor (atomically).

        Parameters
        ----------
        path : str or path-like
            The file to write.

        Raises
        ------
        OSError
            If the file cannot be written; no partial file is left.

        Examples
        --------
        >>> target = Target(bits=12, period=9.0, description="12-bit, 9 µm")
        >>> target.save("target.json")
        >>> Target.load("target.json") == target
        True
        """
        atomic_write(path, json.dumps(self.to_descriptor(), indent=4, ensure_ascii=False) + "\n")

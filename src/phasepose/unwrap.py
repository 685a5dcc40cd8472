"""Unwrapping a sequence of periodic-target measurements by continuity (SPEC section 7).

A plain lattice gives x and y modulo one period and θ modulo a quarter turn
(:mod:`phasepose.periodic`).  Along a sequence of frames (a stack, a video, the
images of a folder) that moves little from one frame to the next, the whole
motion is recovered by continuity: each frame's angle is taken at the quarter
turn nearest the previous frame's, its x and y are turned into that frame's
axes, and each is taken at the period nearest the previous frame's.  Such rows
are flagged ``unwrapped``; the first row of a sequence, and the first after a
break, keep the measured values.

The rule, and what breaks it: continuity cannot tell a step of ``d`` from
``d + period``, so a step of more than :attr:`UnwrapRule.max_step` of a period
(or of more than :attr:`UnwrapRule.max_turn` in angle) between two consecutive
frames, a frame that is not valid, or a gap in the sequence (a frame missing
or unreadable) ends the unwrapped run: the next valid frame starts a new one,
unflagged, from its measured values.  Positions are relative to the first
frame of each run, modulo nothing: a run that drifts over many periods keeps
counting them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Iterator

__all__ = ["UnwrapRule", "unwrap_rows", "quarter_turn"]


@dataclass(frozen=True)
class UnwrapRule:
    """When a periodic frame is unwrapped from the one before.

    Attributes
    ----------
    max_step : float
        Largest motion between consecutive frames, in periods, along either
        axis (below 0.5: half a period is where continuity breaks).
    max_turn : float
        Largest change of angle between consecutive frames, rad (below π/4).
    """

    max_step: float = 0.25
    max_turn: float = 0.2

    def __post_init__(self):
        if not (isinstance(self.max_step, (int, float)) and 0 < self.max_step < 0.5):
            raise ValueError(f"max_step must be between 0 and 0.5 period, got {self.max_step!r}")
        if not (isinstance(self.max_turn, (int, float)) and 0 < self.max_turn < math.pi / 4):
            raise ValueError(f"max_turn must be between 0 and pi/4 rad, got {self.max_turn!r}")


def quarter_turn(x: float, y: float, turns: int, mirrored: bool) -> tuple[float, float]:
    """Coordinates, in a target frame turned by ``turns`` quarter turns, of ``(x, y)``.

    A frame whose angle in the image is ``θ - turns π/2`` (the same lattice,
    its axes taken a quarter turn on) has these coordinates for the point
    ``(x, y)`` of the frame at ``θ``.

    Examples
    --------
    >>> quarter_turn(1.0, 2.0, 1, False)
    (-2.0, 1.0)
    >>> quarter_turn(1.0, 2.0, 4, True)
    (1.0, 2.0)
    """
    for _ in range(turns % 4):
        x, y = (y, -x) if mirrored else (-y, x)
    return x, y


@dataclass
class _Run:
    position: int
    x: float
    y: float
    theta: float


def unwrap_rows(rows: Iterable[tuple], period: float, mirrored: bool,
                rule: UnwrapRule | None = None) -> Iterator[dict]:
    """Unwrap the rows of periodic measurements, sequence by sequence, in frame order.

    Parameters
    ----------
    rows : iterable of (sequence, position, row)
        ``sequence`` names the sequence a row belongs to (None: a lone
        image), ``position`` its place in it, ``row`` a table row
        (:func:`phasepose.tables.measurement_row`) with ``valid``, ``x``,
        ``y`` and ``theta``.
    period : float
        The lattice period, in the rows' unit.
    mirrored : bool
        The handedness the frames were measured with.
    rule : UnwrapRule, optional

    Yields
    ------
    dict
        Each row, with ``x``, ``y`` and ``theta`` unwrapped and ``unwrapped``
        True where they were.

    Examples
    --------
    Three frames drifting by 0.2 period a frame, measured modulo a period:

    >>> rows = [("s", i, {"valid": True, "x": (4.0 + 1.8 * i) % 9, "y": 1.0, "theta": 0.1})
    ...         for i in range(3)]
    >>> [(round(r["x"], 3), r["unwrapped"]) for r in unwrap_rows(rows, 9.0, False)]
    [(4.0, False), (5.8, True), (7.6, True)]
    """
    rule = rule or UnwrapRule()
    runs: dict = {}
    for sequence, position, row in rows:
        row = dict(row)
        row["unwrapped"] = False
        run = runs.pop(sequence, None) if sequence is not None else None
        if not row.get("valid"):
            yield row
            continue
        x, y, theta = row["x"], row["y"], row["theta"]
        if run is not None and position == run.position + 1:
            turns = round((run.theta - theta) / (math.pi / 2))
            theta_u = theta + turns * math.pi / 2
            xu, yu = quarter_turn(x, y, -turns, mirrored)
            dx = math.remainder(xu - run.x, period)
            dy = math.remainder(yu - run.y, period)
            if (abs(theta_u - run.theta) <= rule.max_turn
                    and max(abs(dx), abs(dy)) <= rule.max_step * period):
                x, y, theta = run.x + dx, run.y + dy, theta_u
                row.update(x=x, y=y, theta=theta, unwrapped=True)
        if sequence is not None:
            runs[sequence] = _Run(position, x, y, theta)
        yield row

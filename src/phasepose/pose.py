"""The pose of a target in an image (SPEC section 2).

A target point ``(X, Y)`` (target unit) is imaged at pixel

    (u, v) = centre + R(theta) . M . ((X, Y) - (x, y)) / s

with ``centre = ((W - 1) / 2, (H - 1) / 2)``, ``u`` the column index, ``v`` the
row index, ``s`` the pixel size (target unit per pixel), ``R`` the rotation by
``theta`` (from ``+u`` towards ``+v``) and ``M = diag(1, -1)`` for a mirrored
target (seen from its back), the identity otherwise.

Examples
--------
>>> from phasepose import Pose
>>> pose = Pose(x=100.0, y=50.0, theta=0.5, pixel_size=2.0)
>>> [float(c) for c in pose.to_image(100.0, 50.0, shape=(101, 201))]   # the image centre
[100.0, 50.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Pose", "wrap_angle", "image_centre"]


def wrap_angle(theta):
    """Wrap an angle into ``(-pi, pi]``.

    Parameters
    ----------
    theta : float or array_like
        Angle(s), rad.

    Returns
    -------
    float or ndarray
        ``theta`` plus the multiple of ``2 pi`` that brings it into
        ``(-pi, pi]``; angles already there are returned exactly as given.

    Examples
    --------
    >>> wrap_angle(4.0)
    -2.2831853071795862
    >>> wrap_angle(-math.pi) == math.pi
    True
    """
    t = np.asarray(theta, dtype=float)
    # Angles already in range are returned exactly as given.
    w = np.where((t > -np.pi) & (t <= np.pi), t, np.pi - np.mod(np.pi - t, 2 * np.pi))
    return float(w) if w.ndim == 0 else w


def image_centre(shape) -> tuple[float, float]:
    """The image centre, the point whose pose is measured.

    Parameters
    ----------
    shape : tuple of int
        ``(H, W, ...)`` of an image array.

    Returns
    -------
    (float, float)
        ``(u, v) = ((W - 1) / 2, (H - 1) / 2)``: column, then row.

    Examples
    --------
    >>> image_centre((480, 640))
    (319.5, 239.5)
    """
    h, w = shape[:2]
    return (w - 1) / 2.0, (h - 1) / 2.0


@dataclass(frozen=True)
class Pose:
    """Pose of the target seen by the camera.

    Attributes
    ----------
    x, y : float
        Target coordinates (target unit) of the point imaged at the image centre.
    theta : float
        Angle (rad, in (-pi, pi]) of the target's x axis in the image, from +u towards +v.
    pixel_size : float
        Target units per pixel.
    mirrored : bool
        True when the target is seen from its back (``M = diag(1, -1)``).

    Raises
    ------
    ValueError
        If ``x``, ``y``, ``theta`` or ``pixel_size`` is not a finite number,
        or the pixel size is not positive.

    Examples
    --------
    ``theta`` is wrapped into ``(-pi, pi]``:

    >>> Pose(x=34827.5, y=26760.0, theta=7.0, pixel_size=0.6118)
    Pose(x=34827.5, y=26760.0, theta=0.7168146928204138, pixel_size=0.6118, mirrored=False)

    A mirrored pose turns the target's y axis the other way in the image:

    >>> [float(c) for c in Pose(0, 0, 0, 1.0).to_image(0.0, 1.0, (3, 3))]
    [1.0, 2.0]
    >>> [float(c) for c in Pose(0, 0, 0, 1.0, mirrored=True).to_image(0.0, 1.0, (3, 3))]
    [1.0, 0.0]
    """

    x: float
    y: float
    theta: float
    pixel_size: float
    mirrored: bool = False

    def __post_init__(self):
        for name in ("x", "y", "theta", "pixel_size"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
                raise ValueError(f"pose {name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.pixel_size <= 0:
            raise ValueError(f"pixel size must be positive, got {self.pixel_size}")
        object.__setattr__(self, "theta", wrap_angle(self.theta))
        object.__setattr__(self, "mirrored", bool(self.mirrored))

    @property
    def matrix(self) -> np.ndarray:
        """The 2 x 2 matrix ``R(theta) M / s`` taking target offsets to pixel offsets."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        m = -1.0 if self.mirrored else 1.0
        return np.array([[c, -s * m], [s, c * m]]) / self.pixel_size

    def to_image(self, X, Y, shape):
        """Where target points are imaged.

        Parameters
        ----------
        X, Y : float or array_like
            Target coordinates, in the target unit (broadcast together).
        shape : tuple of int
            ``(H, W)`` of the image.

        Returns
        -------
        u, v : float or ndarray
            Pixel coordinates: column ``u``, row ``v`` (SPEC section 2).

        Examples
        --------
        >>> pose = Pose(x=100.0, y=50.0, theta=0.5, pixel_size=2.0)
        >>> u, v = pose.to_image([100.0, 102.0], [50.0, 50.0], shape=(101, 201))
        >>> u.round(4), v.round(4)
        (array([100.    , 100.8776]), array([50.    , 50.4794]))
        """
        cu, cv = image_centre(shape)
        a = self.matrix
        dx = np.asarray(X, dtype=float) - self.x
        dy = np.asarray(Y, dtype=float) - self.y
        return cu + a[0, 0] * dx + a[0, 1] * dy, cv + a[1, 0] * dx + a[1, 1] * dy

    def to_target(self, u, v, shape):
        """The target points seen at given pixels; the inverse of :meth:`to_image`.

        Parameters
        ----------
        u, v : float or array_like
            Pixel coordinates: column, row (broadcast together).
        shape : tuple of int
            ``(H, W)`` of the image.

        Returns
        -------
        X, Y : float or ndarray
            Target coordinates, in the target unit.

        Examples
        --------
        >>> pose = Pose(x=100.0, y=50.0, theta=0.5, pixel_size=2.0)
        >>> X, Y = pose.to_target(*pose.to_image(102.0, 47.0, (101, 201)), (101, 201))
        >>> round(float(X), 9), round(float(Y), 9)
        (102.0, 47.0)
        """
        cu, cv = image_centre(shape)
        b = np.linalg.inv(self.matrix)
        du = np.asarray(u, dtype=float) - cu
        dv = np.asarray(v, dtype=float) - cv
        return self.x + b[0, 0] * du + b[0, 1] * dv, self.y + b[1, 0] * du + b[1, 1] * dv

    def to_dict(self) -> dict:
        """The pose as a JSON-ready dict.

        Returns
        -------
        dict
            ``x``, ``y``, ``theta``, ``pixel_size`` and ``mirrored``.

        Examples
        --------
        >>> Pose(x=100.0, y=50.0, theta=0.5, pixel_size=2.0).to_dict()
        {'x': 100.0, 'y': 50.0, 'theta': 0.5, 'pixel_size': 2.0, 'mirrored': False}
        """
        return {"x": self.x, "y": self.y, "theta": self.theta,
                "pixel_size": self.pixel_size, "mirrored": self.mirrored}

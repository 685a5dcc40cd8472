"""The pose of a target in an image (SPEC section 2).

A target point ``(X, Y)`` (target unit) is imaged at pixel

    (u, v) = centre + R(theta) . M . ((X, Y) - (x, y)) / s

with ``centre = ((W - 1) / 2, (H - 1) / 2)``, ``u`` the column index, ``v`` the
row index, ``s`` the pixel size (target unit per pixel), ``R`` the rotation by
``theta`` (from ``+u`` towards ``+v``) and ``M = diag(1, -1)`` for a mirrored
target (seen from its back), the identity otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Pose", "wrap_angle", "image_centre"]


def wrap_angle(theta):
    """Wrap an angle (rad) into ``(-pi, pi]``."""
    t = np.asarray(theta, dtype=float)
    # Angles already in range are returned exactly as given.
    w = np.where((t > -np.pi) & (t <= np.pi), t, np.pi - np.mod(np.pi - t, 2 * np.pi))
    return float(w) if w.ndim == 0 else w


def image_centre(shape) -> tuple[float, float]:
    """``(u, v)`` of the image centre for an array of ``shape = (H, W)``."""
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
        """The 2x2 matrix ``R(theta) M / s`` taking target offsets to pixel offsets."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        m = -1.0 if self.mirrored else 1.0
        return np.array([[c, -s * m], [s, c * m]]) / self.pixel_size

    def to_image(self, X, Y, shape):
        """Pixel coordinates ``(u, v)`` of target points ``(X, Y)`` in an image of ``shape``."""
        cu, cv = image_centre(shape)
        a = self.matrix
        dx = np.asarray(X, dtype=float) - self.x
        dy = np.asarray(Y, dtype=float) - self.y
        return cu + a[0, 0] * dx + a[0, 1] * dy, cv + a[1, 0] * dx + a[1, 1] * dy

    def to_target(self, u, v, shape):
        """Target coordinates ``(X, Y)`` of pixels ``(u, v)`` in an image of ``shape``."""
        cu, cv = image_centre(shape)
        b = np.linalg.inv(self.matrix)
        du = np.asarray(u, dtype=float) - cu
        dv = np.asarray(v, dtype=float) - cv
        return self.x + b[0, 0] * du + b[0, 1] * dv, self.y + b[1, 0] * du + b[1, 1] * dv

    def to_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "theta": self.theta,
                "pixel_size": self.pixel_size, "mirrored": self.mirrored}

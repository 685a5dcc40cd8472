"""The pinhole camera and the 6-DoF pose of a target (SPEC section 6).

Camera frame as in OpenCV: ``x_c`` along ``+u``, ``y_c`` along ``+v``, ``z_c``
forward along the optical axis.  A target point ``(X, Y, 0)`` (target unit) is at
``X_cam = R (X, Y, 0)^T + t`` and is imaged at

    (u, v) = (cu + f x_c / z_c, cv + f y_c / z_c)

for a pinhole of focal length ``f`` pixels and principal point ``(cu, cv)``
(by default the image centre).  A telecentric lens (``f = inf``) images it
orthographically, ``(u, v) = (cu, cv) + (x_c, y_c) / s`` with ``s`` the
pixel size (target unit per pixel).

:class:`TiltedPose` builds ``(R, t)`` from the in-plane pose of SPEC section 2
and two tilts, ``R = Rx(A) Ry(B) Rz(theta)`` (times ``diag(1, -1, -1)`` on the
right when mirrored) and ``t = (0, 0, f s) - R (x, y, 0)^T``: ``(x, y)`` is the
target point on the optical axis, at distance ``f s``.  With no tilt it is
the pose of SPEC section 2 exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .pose import Pose, image_centre, wrap_angle

__all__ = ["Camera", "TiltedPose", "rotation_from_rvec", "rvec_from_rotation",
           "tilt_of", "spec_angles"]


def _finite(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: focal length (pixels) and principal point.

    Parameters
    ----------
    focal_px : float
        Focal length in pixels, positive; ``math.inf`` for a telecentric
        lens (orthographic projection).
    principal : (float, float) or None
        Principal point ``(cu, cv)`` in pixels; None: the image centre
        ``((W - 1) / 2, (H - 1) / 2)`` of each image.

    Raises
    ------
    ValueError
        If the focal length is not a positive number (0, negative, NaN) or
        the principal point is not two finite numbers.
    """

    focal_px: float = math.inf
    principal: tuple[float, float] | None = None

    def __post_init__(self):
        f = self.focal_px
        bad = isinstance(f, bool) or not isinstance(f, (int, float, np.integer, np.floating))
        if bad or not float(f) > 0:  # NaN fails this too
            raise ValueError("focal length must be a positive number of pixels (inf for a "
                             f"telecentric lens), got {f!r}")
        object.__setattr__(self, "focal_px", float(f))
        if self.principal is not None:
            try:
                cu, cv = self.principal
            except (TypeError, ValueError):
                raise ValueError("principal point must be two numbers (cu, cv), got "
                                 f"{self.principal!r}") from None
            object.__setattr__(self, "principal", (_finite("principal point cu", cu),
                                                   _finite("principal point cv", cv)))

    @property
    def telecentric(self) -> bool:
        """True for an orthographic (telecentric) lens, ``f = inf``."""
        return math.isinf(self.focal_px)

    def principal_point(self, shape) -> tuple[float, float]:
        """``(cu, cv)`` in an image of ``shape = (H, W)``."""
        return image_centre(shape) if self.principal is None else self.principal

    def matrix(self, shape) -> np.ndarray:
        """The intrinsic matrix ``K`` (finite focal lengths only)."""
        cu, cv = self.principal_point(shape)
        f = self.focal_px
        return np.array([[f, 0.0, cu], [0.0, f, cv], [0.0, 0.0, 1.0]])

    def shifted(self, margin: int) -> "Camera":
        """The camera of a canvas with ``margin`` pixels added on every side."""
        if self.principal is None:
            return self
        return Camera(self.focal_px, (self.principal[0] + margin, self.principal[1] + margin))

    def to_dict(self) -> dict:
        return {"focal_px": None if self.telecentric else self.focal_px,
                "principal": None if self.principal is None else list(self.principal)}


# -- rotations -----------------------------------------------------------------
def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(b: float) -> np.ndarray:
    c, s = math.cos(b), math.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_rvec(rvec) -> np.ndarray:
    """The rotation matrix of a Rodrigues vector (rad), as OpenCV's ``Rodrigues``."""
    r = np.asarray(rvec, dtype=float).reshape(3)
    angle = float(np.linalg.norm(r))
    if angle < 1e-300:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * (kx @ kx)


def rvec_from_rotation(rot) -> np.ndarray:
    """The Rodrigues vector (rad, angle in [0, pi]) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(rot, dtype=float)).as_rotvec()


def tilt_of(rot) -> float:
    """Angle (rad, in [0, pi/2]) between the optical axis and the target's normal."""
    return math.acos(min(1.0, abs(float(np.asarray(rot)[2, 2]))))


def spec_angles(rot, scale: float) -> tuple[float, float]:
    """``(theta, pixel_size)`` of SPEC section 6 from ``J = scale R[:2, :2]``.

    ``J`` is ``d(u, v) / d(X, Y)`` at the principal point (``scale = f / d``,
    or ``1 / s`` telecentric): ``theta`` is the angle of its first column,
    the image of the target's x axis, and ``pixel_size = 1 / sqrt(|det J|)``.
    """
    jac = scale * np.asarray(rot)[:2, :2]
    return (wrap_angle(math.atan2(jac[1, 0], jac[0, 0])),
            1.0 / math.sqrt(abs(float(np.linalg.det(jac)))))


# -- the pose ------------------------------------------------------------------
@dataclass(frozen=True)
class TiltedPose:
    """The 6-DoF pose of a target, from the in-plane pose and two tilts.

    Attributes
    ----------
    x, y : float
        Target coordinates (unit) of the point on the optical axis, imaged at
        the principal point.
    theta : float
        In-plane rotation (rad), ``Rz(theta)``.
    pixel_size : float
        ``s``: target units per pixel of a fronto-parallel target at the
        distance of ``(x, y)``, ``f s`` (for a tilted target, SPEC section 6's
        pixel size ``1 / sqrt(|det J|)`` is ``s / sqrt(cos tilt)``).
    tilt_x, tilt_y : float
        The rotations ``A`` about the camera's x axis and ``B`` about its y
        axis (rad), each in ``(-pi/2, pi/2)``.
    mirrored : bool
        The target is seen from its back: ``R`` gets ``diag(1, -1, -1)`` on the right.
    """

    x: float
    y: float
    theta: float
    pixel_size: float
    tilt_x: float = 0.0
    tilt_y: float = 0.0
    mirrored: bool = False

    def __post_init__(self):
        for name in ("x", "y", "theta", "pixel_size", "tilt_x", "tilt_y"):
            object.__setattr__(self, name, _finite(f"pose {name}", getattr(self, name)))
        if self.pixel_size <= 0:
            raise ValueError(f"pixel size must be positive, got {self.pixel_size}")
        for name in ("tilt_x", "tilt_y"):
            if not abs(getattr(self, name)) < math.pi / 2:
                raise ValueError(f"{name} must be within (-pi/2, pi/2) rad, "
                                 f"got {getattr(self, name)!r}")
        object.__setattr__(self, "theta", wrap_angle(self.theta))
        object.__setattr__(self, "mirrored", bool(self.mirrored))

    @property
    def fronto_parallel(self) -> bool:
        """No tilt: the pose of SPEC section 2."""
        return self.tilt_x == 0 and self.tilt_y == 0

    @property
    def planar(self) -> Pose:
        """The in-plane pose (SPEC section 2), exact when :attr:`fronto_parallel`."""
        return Pose(self.x, self.y, self.theta, self.pixel_size, self.mirrored)

    @property
    def rotation(self) -> np.ndarray:
        """``R = Rx(A) Ry(B) Rz(theta)`` (``diag(1, -1, -1)`` on the right when mirrored)."""
        rot = _rx(self.tilt_x) @ _ry(self.tilt_y) @ _rz(self.theta)
        if self.mirrored:
            rot = rot * np.array([1.0, -1.0, -1.0])[None, :]
        return rot

    @property
    def rvec(self) -> np.ndarray:
        """The Rodrigues vector of :attr:`rotation` (rad)."""
        return rvec_from_rotation(self.rotation)

    @property
    def tilt(self) -> float:
        """Angle (rad) between the optical axis and the target's normal."""
        return tilt_of(self.rotation)

    def translation(self, camera: Camera) -> np.ndarray:
        """``t = (0, 0, f s) - R (x, y, 0)^T``; its z is NaN for a telecentric camera."""
        rot = self.rotation
        t = -(rot[:, 0] * self.x + rot[:, 1] * self.y)
        t[2] = math.nan if camera.telecentric else t[2] + camera.focal_px * self.pixel_size
        return t

    def homography(self, camera: Camera, shape) -> np.ndarray:
        """The 3x3 matrix taking ``(X, Y, 1)`` to ``(u, v, 1)`` up to scale.

        Its third row is positive on the target points in front of the camera.
        """
        rot = self.rotation
        t = self.translation(camera)
        cu, cv = camera.principal_point(shape)
        if camera.telecentric:
            s = self.pixel_size
            return np.array([[rot[0, 0] / s, rot[0, 1] / s, cu + t[0] / s],
                             [rot[1, 0] / s, rot[1, 1] / s, cv + t[1] / s],
                             [0.0, 0.0, 1.0]])
        return camera.matrix(shape) @ np.column_stack([rot[:, 0], rot[:, 1], t])

    def to_image(self, X, Y, shape, camera: Camera):
        """Pixel coordinates ``(u, v)`` of target points ``(X, Y)``."""
        return apply_homography(self.homography(camera, shape), X, Y)

    def to_target(self, u, v, shape, camera: Camera):
        """Target coordinates ``(X, Y)`` of pixels ``(u, v)`` (rays that meet the plane)."""
        return apply_homography(np.linalg.inv(self.homography(camera, shape)), u, v)

    def spec_pose(self, camera: Camera) -> tuple[float, float]:
        """``(theta, pixel_size)`` that a measurement reports (SPEC section 6)."""
        scale = 1.0 / self.pixel_size  # f / (f s), or 1 / s telecentric
        return spec_angles(self.rotation, scale)

    @classmethod
    def from_rt(cls, rot, tvec, camera: Camera, *, pixel_size: float | None = None):
        """The pose of a rotation and a translation (``pixel_size`` ``s``: needed
        telecentric, where ``t`` has no depth).

        ``mirrored`` when the target's normal points away from the camera
        (``R[2, 2] < 0``); the tilts and angle are the Tait-Bryan angles of
        ``R = Rx(A) Ry(B) Rz(theta)`` (``R diag(1, -1, -1)`` mirrored).
        """
        from scipy.spatial.transform import Rotation

        rot = np.asarray(rot, dtype=float)
        t = np.asarray(tvec, dtype=float)
        mirrored = bool(rot[2, 2] < 0)
        proper = rot * np.array([1.0, -1.0, -1.0])[None, :] if mirrored else rot
        a, b, theta = Rotation.from_matrix(proper).as_euler("XYZ")
        x, y = np.linalg.solve(rot[:2, :2], -t[:2])
        if pixel_size is None:
            pixel_size = (float(rot[2, :2] @ [x, y]) + t[2]) / camera.focal_px
        return cls(float(x), float(y), float(theta), float(pixel_size), float(a), float(b),
                   mirrored)

    def to_dict(self, camera: Camera | None = None) -> dict:
        out = {"x": self.x, "y": self.y, "theta": self.theta, "pixel_size": self.pixel_size,
               "tilt_x": self.tilt_x, "tilt_y": self.tilt_y, "mirrored": self.mirrored}
        if camera is not None:
            t = self.translation(camera)
            out["rvec"] = [float(v) for v in self.rvec]
            out["tvec"] = [float(v) if math.isfinite(v) else None for v in t]
            out["tilt"] = self.tilt
            out.update(camera.to_dict())
        return out


def apply_homography(hom: np.ndarray, a, b):
    """``(a, b)`` mapped by the 3x3 homography ``hom`` (arrays broadcast)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    w = hom[2, 0] * a + hom[2, 1] * b + hom[2, 2]
    return ((hom[0, 0] * a + hom[0, 1] * b + hom[0, 2]) / w,
            (hom[1, 0] * a + hom[1, 1] * b + hom[1, 2]) / w)

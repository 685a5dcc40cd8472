"""What the detector sees in one image, step by step: the data of ``phasepose inspect``.

:func:`explain` measures an image and keeps the intermediate results of each
step of the method that the paper's Figures 2 to 5 show: the spectrum and its
two lattice peaks, the band-passed lobes (the wrapped phase maps) and their
fitted phase planes, the thumbnails, the 3x3 global cell and the coding lines
with their decisions.  They are the detector's own stage results
(:class:`phasepose.stages.Stages`), kept by ``measure(image, keep_steps=True)``.  Figures are
drawn by :func:`phasepose.plots.inspection_figure`.

With a camera (SPEC section 6) the phases are the projective model's, the
thumbnails are sampled along it, and a valid measurement gives the
:class:`PerspectiveLattice`: the target's dots imaged through the homography
of the measured pose ``(R, t)`` and the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import decoding, stages
from .measurement import Measurement

__all__ = ["Explanation", "PerspectiveLattice", "explain", "perspective_lattice"]


@dataclass(frozen=True)
class PerspectiveLattice:
    """The target's lattice imaged through the measured 6-DoF pose (SPEC section 6).

    Attributes
    ----------
    homography : ndarray (3, 3)
        Takes target coordinates ``(X, Y, 1)`` (unit) to pixels ``(u, v, 1)``
        up to scale: ``K [r1 r2 t]`` of the measured ``R`` and ``t``, or its
        orthographic counterpart for a telecentric camera.
    rows, cols : ndarray of int
        Lattice line ``r`` and column ``c`` of each dot site in view.
    u, v : ndarray of float
        Pixel coordinates of the site's centre ``(c p, r p)``.
    present : ndarray of bool
        The target has a dot there (SPEC section 1).
    """

    homography: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    u: np.ndarray
    v: np.ndarray
    present: np.ndarray


def perspective_lattice(m: Measurement, target, shape, scale: float | None = None):
    """The dot sites in view through the pose of a valid measurement with a camera.

    ``scale`` (pixels per unit, ``1 / s``) is needed for a telecentric camera, whose
    ``t`` has no depth; None when ``m`` has no 6-DoF pose.
    """
    from .camera import apply_homography, rotation_from_rvec

    cam = m.camera
    if cam is None or m.rvec is None or not m.valid:
        return None
    rot = rotation_from_rvec(m.rvec)
    t = np.asarray(m.tvec, dtype=float)
    cu, cv = cam.principal_point(shape)
    if cam.telecentric:
        if scale is None:
            return None
        hom = np.array([[rot[0, 0] * scale, rot[0, 1] * scale, cu + t[0] * scale],
                        [rot[1, 0] * scale, rot[1, 1] * scale, cv + t[1] * scale],
                        [0.0, 0.0, 1.0]])
    else:
        hom = cam.matrix(shape) @ np.column_stack([rot[:, 0], rot[:, 1], t])
    h, w = shape
    # The target region seen: the image's corners taken back to the target plane
    # (a corner whose ray misses the plane, beyond its horizon: no lattice drawn).
    inv = np.linalg.inv(hom)
    corners = np.array([[0, w - 1, 0, w - 1], [0, 0, h - 1, h - 1], [1, 1, 1, 1]], float)
    back = inv @ corners
    if not np.all(back[2] * np.sign(inv[2] @ [(w - 1) / 2, (h - 1) / 2, 1]) > 0):
        return None
    x, y = back[0] / back[2], back[1] / back[2]
    p = target.period
    c0, c1 = (int(np.floor(np.nanmin(x) / p)) - 1, int(np.ceil(np.nanmax(x) / p)) + 1)
    r0, r1 = (int(np.floor(np.nanmin(y) / p)) - 1, int(np.ceil(np.nanmax(y) / p)) + 1)
    last = target.n_lines - 1
    c0, c1, r0, r1 = max(c0, 0), min(c1, last), max(r0, 0), min(r1, last)
    if c1 < c0 or r1 < r0 or (c1 - c0 + 1) * (r1 - r0 + 1) > 4 * h * w:
        return None
    rr, cc = np.meshgrid(np.arange(r0, r1 + 1), np.arange(c0, c1 + 1), indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()
    u, v = apply_homography(hom, cc * p, rr * p)
    keep = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    rr, cc, u, v = rr[keep], cc[keep], u[keep], v[keep]
    return PerspectiveLattice(hom, rr, cc, u, v, np.asarray(target.dot_present(rr, cc)))


@dataclass(frozen=True)
class Explanation:
    """The steps of one measurement.  A step that was not reached is None.

    Attributes
    ----------
    image : ndarray (H, W)
        The image, float32.
    measurement : Measurement
        The detector's result.
    spectrum : ndarray or None
        Real FFT of the prepared image (rows: all ``fv``, columns ``fu >= 0``).
    peaks : phasepose.phase.LatticePeaks or None
    lobes : tuple of 2 phasepose.phase.Lobe, or None
        The band-passed lobes whose angles are the wrapped phase maps.
    planes : tuple of 2 phasepose.phase.PhasePlane, or None
    polarity : int
        1 for bright dots, -1 for dark ones.
    thumbnails : phasepose.decoding.Thumbnails or None
    cell : phasepose.decoding.GlobalCell or None
    lines : tuple of 2 phasepose.decoding.CodingLines, or None
        The coding lines of planes 0 and 1.
    cell_references : dict or None
        Per coding cell ``[m1, m2]``: the foreground (``ref_fg``) and
        background (``ref_bg``) references and the group offsets ``g_min``.
    x_plane : int
        Which plane (0 or 1) runs along the target's x axis.
    depth : int
        Code depth of the target.
    perspective : PerspectiveLattice or None
        With a camera and a valid measurement: the target's dots imaged
        through the measured pose.
    """

    image: np.ndarray
    measurement: Measurement
    depth: int = 0
    spectrum: np.ndarray | None = None
    peaks: object = None
    lobes: tuple | None = None
    planes: tuple | None = None
    polarity: int = 1
    thumbnails: object = None
    cell: object = None
    lines: tuple | None = None
    cell_references: dict | None = None
    x_plane: int = 0
    perspective: PerspectiveLattice | None = None

    @property
    def y_plane(self) -> int:
        return 1 - self.x_plane

    def wrapped_phase(self, i: int) -> np.ndarray:
        """The wrapped phase (rad) of lobe ``i`` at every pixel (paper Fig. 2.c).

        The lobe is known on a coarse grid, demodulated by its carrier; the
        demodulated field is smooth, so it is interpolated (bilinearly) to
        every pixel and the carrier put back.
        """
        from scipy import ndimage

        lb = self.lobes[i]
        h, w = self.image.shape
        step_u = w / lb.u_grid.size
        step_v = h / lb.v_grid.size
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        coords = [vv / step_v, uu / step_u]
        field = (ndimage.map_coordinates(lb.field.real, coords, order=1, mode="grid-wrap")
                 + 1j * ndimage.map_coordinates(lb.field.imag, coords, order=1,
                                                mode="grid-wrap"))
        carrier = 2 * np.pi * (lb.ku * uu / w + lb.kv * vv / h)
        return np.angle(field * np.exp(1j * carrier))


def explain(detector, image) -> Explanation:
    """Measure ``image`` with ``detector`` and keep every step.

    Parameters
    ----------
    detector : phasepose.Detector
    image : array_like (H, W)

    Returns
    -------
    Explanation

    Raises
    ------
    ValueError
        If ``image`` is not a 2-D array of finite grey levels.
    """
    m = detector.measure(image, keep_steps=True)
    img = np.asarray(image, dtype=np.float32)
    st = m.stages
    lat, fit, sync, codes = st.lattice, st.phase, st.sync, st.codes
    spec = None if lat is None else lat.spectrum
    peaks = None if lat is None else lat.peaks
    lobes, planes = (None, None) if fit is None else (fit.lobes, fit.planes)
    pol = 1 if sync is None else sync.polarity
    th = None if sync is None else sync.thumbnails
    cell = None if sync is None else sync.cell
    n = detector.target.bits
    if cell is None:
        return Explanation(img, m, n, spec, peaks, lobes, planes, pol, th)
    if codes is None:
        # The cell was formed but judged ambiguous: read its lines anyway, to show them.
        lines1, lines2, refs = decoding.coding_lines(th, cell)
        x_plane = stages.AxisFrame.from_sync(planes, cell, pol, detector.mirrored).x_axis
    else:
        (lines1, lines2), refs, x_plane = codes.lines, codes.references, codes.frame.x_axis
    p3 = getattr(st, "pose_3d", None)
    persp = perspective_lattice(m, detector.target, img.shape,
                                None if p3 is None else p3.scale)
    return Explanation(img, m, n, spec, peaks, lobes, planes, pol, th, cell,
                       (lines1, lines2), refs, x_plane, persp)

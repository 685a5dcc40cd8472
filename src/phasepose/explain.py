"""What the detector sees in one image, step by step: the data of ``phasepose inspect``.

:func:`explain` measures an image and keeps the intermediate results of each
step of the method that the paper's Figures 2 to 5 show: the spectrum and its
two lattice peaks, the band-passed lobes (the wrapped phase maps) and their
fitted phase planes, the thumbnails, the 3x3 global cell and the coding lines
with their decisions.  They are the detector's own stage results
(:class:`phasepose.stages.Stages`), kept by ``measure(image, keep_steps=True)``.  Figures are
drawn by :func:`phasepose.plots.inspection_figure`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import decoding, stages
from .measurement import Measurement

__all__ = ["Explanation", "explain"]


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
    return Explanation(img, m, n, spec, peaks, lobes, planes, pol, th, cell,
                       (lines1, lines2), refs, x_plane)

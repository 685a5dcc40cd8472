"""phasepose: absolute in-plane (x, y, theta) positioning by vision.

A camera looks at a target carrying a pseudo-periodic dot lattice whose missing
lines and columns encode their own order with an LFSR sequence; from one image,
phasepose returns the absolute pose of the target point at the image centre.

Method: A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent,
"Robust phase-based decoding for absolute (X, Y, Θ) positioning by vision",
IEEE Trans. Instrum. Meas. 70 (2021), doi:10.1109/TIM.2020.3009353.

The names a user needs are exported here: the target (:class:`Target`,
:func:`export`), images (:func:`read_image`, :func:`render`,
:class:`Degradations`, :class:`Pose`), the measurement (:class:`Detector`,
:class:`DetectorConfig`, :class:`IntegrityPolicy`, :class:`Measurement`, :class:`Uncertainty`,
:class:`AxisCode`) and campaigns (:func:`run_campaign`).  The API reference
documents the modules behind them.

Examples
--------
Render an image of a target at a known pose, and measure the pose back:

>>> import phasepose
>>> target = phasepose.Target(bits=6, period=9.0, unit="µm")
>>> truth = phasepose.Pose(x=300.0, y=200.0, theta=0.3, pixel_size=1.5)
>>> image = phasepose.render(target, truth, (128, 128))
>>> m = phasepose.Detector(target).measure(image)
>>> m.valid, round(m.x, 3), round(m.y, 3), round(m.theta, 4)
(True, 300.0, 200.0, 0.3)
"""

from .campaign import run_campaign
from .config import DetectorConfig, IntegrityPolicy
from .detector import Detector
from .exports import export
from .io import read_image
from .measurement import AxisCode, Measurement, Uncertainty
from .pose import Pose
from .simulator import Degradations, render
from .target import Target

__version__ = "0.1.0"

__all__ = ["Target", "Detector", "DetectorConfig", "IntegrityPolicy", "Measurement",
           "Uncertainty", "AxisCode", "Pose", "render", "Degradations", "read_image", "export",
           "run_campaign", "__version__"]

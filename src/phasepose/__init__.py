"""phasepose: absolute in-plane (x, y, theta) positioning by vision.

A camera looks at a target carrying a pseudo-periodic dot lattice whose missing
lines and columns encode their own order with an LFSR sequence; from one image,
phasepose returns the absolute pose of the target point at the image centre.

Method: A. N. André, P. Sandoz, B. Mauzé, M. Jacquot, G. J. Laurent,
"Robust phase-based decoding for absolute (X, Y, Θ) positioning by vision",
IEEE Trans. Instrum. Meas. 70 (2021), doi:10.1109/TIM.2020.3009353.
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

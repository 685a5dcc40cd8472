"""Make the README pictures: a piece of target and a simulated camera image.

Run from the repository root: ``python docs/figures.py``.
"""

from pathlib import Path

import numpy as np

from phasepose import Pose, Target
from phasepose.exports import dot_image
from phasepose.io import write_image
from phasepose.simulator import Degradations, render

OUT = Path(__file__).resolve().parent / "images"


def main():
    OUT.mkdir(exist_ok=True)
    target = Target(bits=12, period=9.0, unit="µm")
    # 60 x 60 periods of the target, one pixel per half period, enlarged 4 times.
    piece = dot_image(target, region=(34560.0, 26730.0, 540.0, 540.0))
    write_image(OUT / "target.png", np.kron(piece, np.ones((4, 4), np.uint8)))
    pose = Pose(x=34827.5, y=26760.0, theta=2.9989, pixel_size=0.6118)
    deg = Degradations(blur_sigma=1.0, illumination=0.3, black=200, white=3500, bit_depth=12,
                       shot_noise=20000, read_noise=3.0, dust=5, occlusion=0.1)
    camera = render(target, pose, (428, 512), deg, seed=1)
    write_image(OUT / "camera.png", (camera / 4095.0 * 255).astype(np.uint8))


if __name__ == "__main__":
    main()

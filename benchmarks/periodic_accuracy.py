"""Accuracy of periodic-target measurements, noise-free (the table of docs/DECODER.md).

Run from the repository root:

    python benchmarks/periodic_accuracy.py [--poses 50] [--seed 11]

The poses and the error rule (x, y modulo a period, θ modulo a quarter turn)
are those of ``tests/test_periodic.py``.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_periodic import GRID, errors, random_poses  # noqa: E402

from phasepose import Detector, render  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=50)
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args(argv)
    if args.poses < 1:
        parser.error(f"--poses must be at least 1, got {args.poses}")
    print("| size | valid | x, y error: median, max (px) | θ error, max (rad) |")
    print("|---|---|---|---|")
    for size in (256, 512):
        position, angle, valid = [], [], 0
        for pose in random_poses(args.poses, seed=args.seed):
            m = Detector(GRID, mirrored=pose.mirrored).measure(render(GRID, pose, (size, size)))
            valid += m.valid
            ex, ey, d_theta = errors(m, pose)
            position += [abs(ex), abs(ey)]
            angle.append(abs(d_theta))
        print(f"| {size} x {size} | {valid} / {args.poses} | {np.median(position):.1e}, "
              f"{max(position):.1e} | {max(angle):.1e} |")


if __name__ == "__main__":
    main()

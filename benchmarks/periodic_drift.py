"""A campaign of a periodic target drifting over many periods, unwrapped by continuity.

Run from the repository root:

    python benchmarks/periodic_drift.py [--frames 2000] [--size 96] [--out DIR]

It renders a TIFF stack of a plain lattice (9 µm period, 8 px per period)
drifting by 0.15 period a frame along x and 0.05 along y with the angle
turning slowly through a quarter turn's boundary, with shot and read noise,
measures it with ``run_campaign`` (``phasepose measure`` in Python), and
prints how far the unwrapped positions stray from the truth relative to the
first frame, and how many rows were unwrapped (the table of docs/DECODER.md).
"""

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
import tifffile

from phasepose import Detector, Pose, render, run_campaign
from phasepose.periodic import PeriodicTarget
from phasepose.simulator import Degradations
from phasepose.unwrap import quarter_turn


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--out", default=None, help="folder for the stack (default: temporary)")
    args = parser.parse_args(argv)
    if args.frames < 2 or args.size < 32:
        parser.error("at least 2 frames of 32 px")
    period = 9.0
    grid = PeriodicTarget(period, n_rows=100_000, n_cols=100_000)
    step = np.array([0.15, 0.05]) * period
    start = np.array([50000.3, 60000.7])
    i = np.arange(args.frames)
    truth = start + i[:, None] * step
    thetas = 0.70 + 0.20 * i / args.frames            # crosses pi/4 half-way
    camera = Degradations(white=3000, bit_depth=12, shot_noise=True, read_noise=2.0)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.out or tmp)
        stack = folder / "drift.tif"
        frames = np.array([render(grid, Pose(*truth[k], thetas[k], period / 8.0),
                                  (args.size, args.size), camera, seed=int(k))
                           for k in i])
        tifffile.imwrite(stack, frames)
        rows = []
        summary = run_campaign([stack], Detector(grid), jobs=1, on_row=rows.append)
    xs = np.array([r["x"] for r in rows])
    ys = np.array([r["y"] for r in rows])
    th = np.array([r["theta"] for r in rows])
    # The first frame's axes are the truth's turned by q quarter turns.
    q = round((thetas[0] - th[0]) / (math.pi / 2))
    rel = np.array([quarter_turn(*(truth[k] - truth[0]), q, False) for k in i])
    err = np.hypot(xs - xs[0] - rel[:, 0], ys - ys[0] - rel[:, 1])
    err_theta = np.abs(th - th[0] - (thetas - thetas[0]))
    unwrapped = sum(bool(r["unwrapped"]) for r in rows)
    print(f"{args.frames} frames of {args.size} px: {summary.valid} valid, {unwrapped} "
          f"unwrapped; drift {np.hypot(*(truth[-1] - truth[0])) / period:.0f} periods, "
          f"angle {thetas[0]:.2f} to {thetas[-1]:.2f} rad")
    print(f"largest error relative to frame 0: {err.max():.4f} µm "
          f"({err.max() / period:.2e} period), angle {err_theta.max():.2e} rad; "
          f"median {np.median(err):.4f} µm")


if __name__ == "__main__":
    main()

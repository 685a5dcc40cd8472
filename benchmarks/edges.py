"""Error over stated uncertainty where the lattice ends inside the field of view.

Three families of images, each measured in the default mode:

* ``periodic``: a plain 100 x 100 grid (period 9, pixel 0.9) whose edge falls
  at various places in the field (the pose's x = y = t; t = 453 is the grid's
  middle, every pixel on the lattice);
* ``coded``: the paper's 12-bit target, paper scene, seen at its x = 0 end
  (the image centre at x = t);
* ``occluded``: the same target at random poses with black discs covering
  10 to 60 % of the image, noise-free and with the NOMINAL camera.

For each valid measurement it prints the error over the stated standard
uncertainty of x, y and theta (periodic: x and y modulo the period).

Usage::

    python benchmarks/edges.py [--size 512] [--family periodic coded occluded]
        [--trials 6] [--seed 2026]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

import phasepose
from phasepose.experiments.common import NOMINAL, TARGET, pixel_size, random_pose, scene, \
    trial_rng
from phasepose.periodic import PeriodicTarget
from phasepose.simulator import Degradations


def ratios(m, pose, period=None):
    """(error / u) of x, y, theta; None unless valid."""
    if not m.valid:
        return None
    ex, ey = m.x - pose.x, m.y - pose.y
    eth = math.remainder(m.theta - pose.theta, 2 * math.pi)
    if period is not None:
        ex, ey = math.remainder(ex, period), math.remainder(ey, period)
        eth = math.remainder(eth, math.pi / 2)
    u = m.uncertainty
    return ex, ey, eth, ex / u.x, ey / u.y, eth / u.theta


def line(label, m, pose, period=None, px=1.0):
    r = ratios(m, pose, period)
    if r is None:
        return f"{label:<28} refused: {m.reason}"
    ex, ey, eth, rx, ry, rt = r
    return (f"{label:<28} err/px x {ex / px:+.2e} y {ey / px:+.2e} th {eth:+.1e}   "
            f"err/u x {rx:+7.1f} y {ry:+7.1f} th {rt:+7.1f}")


def periodic(size, summary):
    target = PeriodicTarget(period=9.0, n_rows=100, n_cols=100)
    det = phasepose.Detector(target)
    half = 0.5 * size * 0.9
    for t in (-0.8 * half, -0.4 * half, 3.0, 0.4 * half, 0.8 * half, 1.2 * half, 453.0):
        pose = phasepose.Pose(x=t, y=t + 1.0, theta=0.1, pixel_size=0.9)
        img = phasepose.render(target, pose, (size, size))
        m = det.measure(img)
        print(line(f"periodic {size} t={t:7.1f}", m, pose, 9.0, 0.9))
        summary.append(("periodic", t != 453.0, ratios(m, pose, 9.0)))


def coded(size, summary):
    det = phasepose.Detector(TARGET)
    s = pixel_size(size)
    half = 0.5 * size * s
    for t in (-0.3 * half, 0.0, 0.3 * half, 0.6 * half, 0.9 * half, 1.5 * half):
        pose = phasepose.Pose(x=t, y=20000.0, theta=0.3, pixel_size=s)
        img = phasepose.render(TARGET, pose, (size, size))
        m = det.measure(img)
        print(line(f"coded {size} x={t:7.1f}", m, pose, None, s))
        summary.append(("coded", t < 1.4 * half, ratios(m, pose)))


def occluded(size, trials, seed, summary):
    view = scene("paper")
    for noisy in (False, True):
        for i in range(trials):
            rng = trial_rng(seed, i)
            pose = random_pose(rng, size, scene_name=view)
            render_seed = int(rng.integers(2**32))
            det = phasepose.Detector(TARGET, mirrored=pose.mirrored)
            for f in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6):
                deg = replace(NOMINAL if noisy else Degradations(), occlusion=f,
                              occlusion_radius=view.occlusion_radius)
                img = phasepose.render(TARGET, pose, (size, size), deg, seed=render_seed)
                m = det.measure(img)
                tag = "noisy" if noisy else "clean"
                print(line(f"occl {tag} #{i} {int(f * 100):2d}%", m, pose, None, pose.pixel_size))
                summary.append((f"occluded {tag}", f > 0, ratios(m, pose)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--family", nargs="+", default=["periodic", "coded", "occluded"])
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--seed", type=int, default=2026)
    a = ap.parse_args(argv)
    t0 = time.time()
    summary = []
    if "periodic" in a.family:
        periodic(a.size, summary)
    if "coded" in a.family:
        coded(a.size, summary)
    if "occluded" in a.family:
        occluded(a.size, a.trials, a.seed, summary)
    print()
    print(f"{'family':<18} {'edge':>5} {'valid':>9}   max |err/u| x, y, theta")
    for fam in dict.fromkeys(s[0] for s in summary):
        for edge in (False, True):
            rows = [r for f, e, r in summary if f == fam and e == edge]
            if not rows:
                continue
            ok = np.array([r[3:] for r in rows if r is not None]).reshape(-1, 3)
            worst = np.abs(ok).max(axis=0) if ok.size else [math.nan] * 3
            print(f"{fam:<18} {'yes' if edge else 'no':>5} {len(ok):>4}/{len(rows):<4}   "
                  + "  ".join(f"{v:7.1f}" for v in worst))
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()

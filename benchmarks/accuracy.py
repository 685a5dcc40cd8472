"""Fine accuracy of the decoder on noise-free rendered images.

    python benchmarks/accuracy.py [--poses N] [--seed S]

Random poses over the whole 12-bit target, all angles, both handednesses,
sizes 256 to 2048 (square and not), 6 to 30 pixels per period (at least 42
periods across the smaller side, what a 12-bit code needs); every image is
measured with the default detector, in fast mode (refine=False), and both
with the profile step (profile=True).
Prints the fraction valid, the worst absolute-position error, and the
distribution of fine errors in pixels and of theta errors in rad.
"""

import argparse
import math

import numpy as np

from phasepose import Detector, Pose, Target
from phasepose.simulator import render

SIZES = [(256, 256), (512, 512), (1024, 1024), (2048, 2048), (768, 512), (512, 1024),
         (1280, 960), (1024, 300)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    target = Target(bits=12, period=9.0)
    rng = np.random.default_rng(args.seed)
    modes = {"default": {}, "fast": {"refine": False},
             "profile": {"profile": True}, "profile, fast": {"profile": True, "refine": False}}
    rows = {mode: [] for mode in modes}
    for i in range(args.poses):
        w, h = SIZES[i % len(SIZES)]
        ppp = rng.uniform(6.0, max(6.0, min(30.0, min(w, h) / 42.0)))
        s = target.period / ppp
        margin = 0.75 * math.hypot(w, h) * s + 2 * target.period
        pose = Pose(*rng.uniform(margin, target.size - margin, 2),
                    rng.uniform(-math.pi, math.pi), s, bool(rng.integers(2)))
        image = render(target, pose, (h, w))
        for mode, options in modes.items():
            m = Detector(target, mirrored=pose.mirrored, **options).measure(image)
            if m.valid:
                e = max(abs(m.x - pose.x), abs(m.y - pose.y)) / s
                t = abs(math.remainder(m.theta - pose.theta, 2 * math.pi))
                rows[mode].append((e, t))
            else:
                rows[mode].append((math.nan, math.nan))
    print(f"{args.poses} noise-free poses, seed {args.seed}")
    print("| mode | valid | fine error median / 99 % / max (px) | "
          "theta error median / max (rad) |")
    print("|---|---|---|---|")
    for mode, r in rows.items():
        r = np.array(r)
        ok = np.isfinite(r[:, 0])
        e, t = r[ok, 0], r[ok, 1]
        print(f"| {mode} | {ok.sum()}/{len(r)} | {np.median(e):.1e} / {np.quantile(e, 0.99):.1e} / "
              f"{e.max():.1e} | {np.median(t):.1e} / {t.max():.1e} |")


if __name__ == "__main__":
    main()

"""Time the camera simulator on one core: 1024 x 1024 images of a 12-bit, 9 µm target.

Usage::

    python benchmarks/bench_render.py [--repeat 10] [--size 1024]

Prints the median time over ``--repeat`` renders at a random pose, for pixel
sizes of 0.9 µm (10 px per period) and 0.61 µm (14.8 px per period), without
and with every degradation.  Thread counts are pinned to 1 before numpy is
imported, so the numbers are single-core.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
             "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from phasepose import Pose, Target  # noqa: E402
from phasepose.simulator import Degradations, render  # noqa: E402

#: Every degradation of the paper's Section IV at once, at a moderate level.
ALL = Degradations(blur_sigma=1.0, blur_radius=1.5, dust=50, dust_radius=(1.0, 3.0),
                   illumination=0.5, occlusion=0.3, black=70.0, white=3754.0, bit_depth=12,
                   shot_noise=True, read_noise=2.0)


def _median_time(fn, repeat: int) -> float:
    fn()  # warm-up: page faults, FFT plans
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()

    target = Target(bits=12, period=9.0, unit="µm")
    rng = np.random.default_rng(args.seed)
    shape = (args.size, args.size)
    span = target.size
    print(f"phasepose render benchmark: {args.size} x {args.size} px, 12-bit target, "
          f"period 9 µm, median of {args.repeat}, single thread")
    print(f"python {platform.python_version()}, numpy {np.__version__}")
    print(f"{'pixel size':>10}  {'px/period':>9}  {'dots in view':>12}  {'theta':>7}  "
          f"{'none (ms)':>9}  {'all (ms)':>8}")
    for pixel_size in (0.9, 0.61):
        pose = Pose(x=rng.uniform(0.1, 0.9) * span, y=rng.uniform(0.1, 0.9) * span,
                    theta=rng.uniform(-np.pi, np.pi), pixel_size=pixel_size)
        # Dots whose centre is in the image, among the lines the image can see.
        X, Y = pose.to_target(np.array([0, args.size, args.size, 0]),
                              np.array([0, 0, args.size, args.size]), shape)
        c0, c1 = target.line_range(X.min(), X.max())
        r0, r1 = target.line_range(Y.min(), Y.max())
        rr, cc = np.meshgrid(np.arange(r0, r1 + 1), np.arange(c0, c1 + 1), indexing="ij")
        u, v = pose.to_image(cc * target.period, rr * target.period, shape)
        seen = (u >= 0) & (u < args.size) & (v >= 0) & (v < args.size)
        dots = int(np.count_nonzero(seen & target.dot_present(rr, cc)))
        plain = _median_time(lambda pose=pose: render(target, pose, shape), args.repeat)
        seeds = iter(range(10**6))
        degraded = _median_time(
            lambda pose=pose, seeds=seeds: render(target, pose, shape, ALL, seed=next(seeds)),
            args.repeat)
        print(f"{pixel_size:>7.2f} µm  {target.period / pixel_size:>9.2f}  {dots:>12d}  "
              f"{pose.theta:>7.3f}  {1e3 * plain:>9.1f}  {1e3 * degraded:>8.1f}")
    print(f"all = {ALL}")


if __name__ == "__main__":
    main()

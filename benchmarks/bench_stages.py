"""Where a fast-mode measurement spends its time, stage by stage, without a profiler.

Run from the repository root:

    python benchmarks/bench_stages.py [sizes...]      (default: 256 512 1024 2048)

For each size it renders the benchmark's images (``phasepose.bench``: a 12-bit
target, 10 pixels per period, 6.5 at 256), runs the stages of
:mod:`phasepose.stages` one after the other, as ``Detector.measure`` composes
them, and prints each stage's median wall time in milliseconds and in units
of one ``scipy.fft.rfft2`` of a float32 image of the same size.  A profiler
adds 10 to 50 % to the small steps; this does not.  "rest" is the whole
``measure`` less the stages: the checks and the result.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft as sfft  # noqa: E402

from phasepose import stages  # noqa: E402
from phasepose.bench import CAMERA, TARGET, _poses  # noqa: E402
from phasepose.detector import Detector  # noqa: E402
from phasepose.simulator import render  # noqa: E402

STEPS = ("lattice", "phase model", "synchronisation", "codes", "pose")


def stage_times(size: int, n_images: int = 12, passes: int = 3, seed: int = 5):
    """Median time (s) of each stage, of the whole measurement, and of one rfft2."""
    rng = np.random.default_rng(seed)
    ppp = 6.5 if size <= 256 else 10.0
    images = [render(TARGET, p, (size, size), CAMERA, seed=int(rng.integers(1 << 31)))
              for p in _poses(rng, size, ppp, n_images)]
    det = Detector(TARGET, refine=False)
    cfg = det.config
    filters = stages.LobeFilters(cfg.bandwidth, TARGET.dot_size / TARGET.period)
    times = {name: [] for name in ("measure",) + STEPS}
    for _ in range(passes):
        for img in images:
            t0 = time.perf_counter()
            if not det.measure(img).valid:
                raise RuntimeError(f"a benchmark image of {size} px did not decode")
            times["measure"].append(time.perf_counter() - t0)
            marks = [time.perf_counter()]
            lattice = stages.find_lattice(img, cfg.period_range)
            marks.append(time.perf_counter())
            fit = stages.fit_phase(lattice, filters, cfg.phase_model)
            marks.append(time.perf_counter())
            sync = stages.synchronise(img, fit, cfg.polarity)
            marks.append(time.perf_counter())
            codes = stages.read_codes(sync, fit, TARGET, cfg.mirrored, cfg.policy)
            marks.append(time.perf_counter())
            stages.estimate_pose(fit.planes, codes.frame, TARGET.period, codes.offsets)
            marks.append(time.perf_counter())
            for name, t_start, t_end in zip(STEPS, marks[:-1], marks[1:], strict=True):
                times[name].append(t_end - t_start)
    f32 = images[0].astype(np.float32)
    fft = []
    for _ in range(30):
        t0 = time.perf_counter()
        sfft.rfft2(f32)
        fft.append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}, statistics.median(fft)


def main(argv=None):
    parser = argparse.ArgumentParser(description="Time the stages of a fast-mode measurement.")
    parser.add_argument("sizes", type=int, nargs="*", default=[256, 512, 1024, 2048],
                        help="square image sizes, pixels (at least 64)")
    sizes = parser.parse_args(argv).sizes
    if any(v < 64 for v in sizes):
        parser.error(f"sizes must be at least 64 pixels, got {sizes}")
    results = {size: stage_times(size) for size in sizes}
    head = " | ".join(f"{s} px" for s in sizes)
    print(f"| step | {head} |")
    print("|---|" + "---|" * len(sizes))
    for name in STEPS + ("rest", "measure", "rfft2"):
        cells = []
        for size in sizes:
            med, fft = results[size]
            if name == "rest":
                value = med["measure"] - sum(med[s] for s in STEPS)
            elif name == "rfft2":
                value = fft
            else:
                value = med[name]
            cells.append(f"{value * 1e3:.3f} ms ({value / fft:.2f})")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

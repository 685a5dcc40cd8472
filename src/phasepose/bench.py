"""Speed and memory benchmark of a measurement (``phasepose bench``).

Times, in one process and one run, for square images of a 12-bit target at
about 10 pixels per period (6.5 at 256 x 256, so that the 36 periods a
12-bit code needs are in view): one ``scipy.fft.rfft2`` of a float32 image
of the same size (the yardstick), the full measurement in its fast mode
(``refine=False``), in the default mode (bias refinement) and with the
profile step (``profile=True, refine=False``), the tracking
mode on a slowly moving sequence, and the peak extra memory of a
measurement.  Then the throughput of a two-process pool against one
process.  Medians over ``passes`` passes of ``frames`` different poses;
nothing here is asserted.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import time
import tracemalloc

import numpy as np
import scipy
import scipy.fft as sfft

from .detector import Detector
from .pose import Pose
from .simulator import Degradations, render
from .target import Target

__all__ = ["run_benchmark", "machine_description"]

TARGET = Target(bits=12, period=9.0, unit="µm")
CAMERA = Degradations(black=150, white=3600, bit_depth=12, shot_noise=20000, read_noise=2.0)


def machine_description() -> str:
    """One line on the machine: cores, CPU model, Python and library versions."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (f"{os.cpu_count()} cores, {model}; Python {platform.python_version()}, "
            f"numpy {np.__version__}, scipy {scipy.__version__}")


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _times(detector, images) -> list[float]:
    """Seconds of each measurement of ``images`` by ``detector``, after a warm-up."""
    detector.measure(images[0])
    times = []
    for im in images:
        t0 = time.perf_counter()
        detector.measure(im)
        times.append(time.perf_counter() - t0)
    return times


def _poses(rng, size, ppp, n):
    s = TARGET.period / ppp
    margin = 0.75 * size * math.sqrt(2) * s + 2 * TARGET.period
    return [Pose(*rng.uniform(margin, TARGET.size - margin, 2), rng.uniform(-math.pi, math.pi),
                 s) for _ in range(n)]


def _peak_memory(fn) -> int:
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak - base


def run_benchmark(sizes=(256, 512, 1024, 2048), frames: int = 20, passes: int = 3,
                  seed: int = 1,
                  pool_size: int = 1024, pool_frames: int = 40, pool_rounds: int = 7,
                  out=print) -> dict:
    """Run the benchmark and print a markdown table; return the figures."""
    rng = np.random.default_rng(seed)
    fast = Detector(TARGET, refine=False)
    default = Detector(TARGET)
    profile = Detector(TARGET, refine=False, profile=True)
    results = {}
    out(f"machine: {machine_description()}")
    out(f"target: 12 bits, period 9 µm; camera: 12-bit, grey levels 150-3600, shot and read "
        f"noise; {frames} poses per size, {passes} passes, seed {seed}\n")
    out("| size | px/period | rfft2 (ms) | measure fast (ms) | ratio | fps | measure default "
        "(ms) | ratio | profile (ms) | track (ms) | track speed-up | peak memory (x image) | "
        "valid | max error (px) |")
    out("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for size in sizes:
        ppp = 6.5 if size <= 256 else 10.0
        poses = _poses(rng, size, ppp, frames)
        images = [render(TARGET, p, (size, size), CAMERA, seed=int(rng.integers(1 << 31)))
                  for p in poses]
        f32 = images[0].astype(np.float32)
        t_fft = _median_time(lambda f32=f32: sfft.rfft2(f32), max(20, frames))
        # Each mode over its own pass of the images, as a stream of frames
        # would be measured (interleaving the modes lets each one evict the
        # others' data: up to a third slower at 1024 x 1024); the passes of
        # the three modes in turn, ``passes`` times, so that a burst of load
        # on a shared machine falls on all of them.
        t_fast, t_def, t_prof = [], [], []
        for _ in range(passes):
            t_fast += _times(fast, images)
            t_def += _times(default, images)
            t_prof += _times(profile, images)
        errors, valid = [], 0
        for p, im in zip(poses, images, strict=True):
            md = default.measure(im)
            valid += md.valid
            if md.valid:
                errors.append(max(abs(md.x - p.x), abs(md.y - p.y)) / p.pixel_size)
        # A slow motion for tracking: a tenth of a period per frame.
        p0 = poses[0]
        seq = [Pose(p0.x + 0.09 * i * TARGET.period, p0.y - 0.05 * i * TARGET.period,
                    p0.theta + 2e-5 * i, p0.pixel_size) for i in range(frames)]
        seq_images = [render(TARGET, p, (size, size), CAMERA, seed=i) for i, p in enumerate(seq)]
        prev, t_track, t_cold = fast.measure(seq_images[0]), [], []
        for im in seq_images[1:]:
            t0 = time.perf_counter()
            prev = fast.track(im, prev)
            t_track.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            fast.measure(im)
            t_cold.append(time.perf_counter() - t0)
        mem = _peak_memory(lambda im=images[0]: fast.measure(im))
        r = dict(size=size, ppp=ppp, fft=t_fft, fast=statistics.median(t_fast),
                 default=statistics.median(t_def), profile=statistics.median(t_prof),
                 track=statistics.median(t_track),
                 track_cold=statistics.median(t_cold), memory=mem / (4.0 * size * size),
                 valid=valid, frames=frames, max_error=max(errors) if errors else math.nan)
        results[size] = r
        out(f"| {size} | {ppp:g} | {r['fft'] * 1e3:.2f} | {r['fast'] * 1e3:.2f} | "
            f"{r['fast'] / r['fft']:.1f} | {1 / r['fast']:.0f} | {r['default'] * 1e3:.1f} | "
            f"{r['default'] / r['fft']:.1f} | {r['profile'] * 1e3:.1f} | {r['track'] * 1e3:.2f} | "
            f"{r['track_cold'] / r['track']:.2f} | {r['memory']:.1f} | {valid}/{frames} | "
            f"{r['max_error']:.1e} |")
    if pool_frames:
        from .parallel import MeasurementPool, default_jobs

        ppp = 10.0
        poses = _poses(rng, pool_size, ppp, pool_frames)
        images = [render(TARGET, p, (pool_size, pool_size), CAMERA, seed=i)
                  for i, p in enumerate(poses)]
        jobs = default_jobs()
        # Rounds of one process, then the pool, on the same images, so that
        # one noisy round on a shared machine does not make the figures.
        t_one, t_pool = [], []
        with MeasurementPool(fast, jobs) as pool:
            list(pool.map(images[:jobs]))  # start the workers
            for _ in range(pool_rounds):
                t0 = time.perf_counter()
                for im in images:
                    fast.measure(im)
                t_one.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                list(pool.map(images))
                t_pool.append(time.perf_counter() - t0)
        one, par = pool_frames / statistics.median(t_one), pool_frames / statistics.median(t_pool)
        # The speed-up of each round (its two runs a second apart), then their median.
        gains = [a / b for a, b in zip(t_one, t_pool, strict=True)]
        gain = statistics.median(gains)
        results["pool"] = dict(jobs=jobs, one=one, pool=par, speedup=gain)
        out(f"\nthroughput at {pool_size} x {pool_size}, fast mode, {pool_frames} images, medians "
            f"of {pool_rounds} rounds: 1 process {one:.1f} fps, {jobs} processes {par:.1f} fps; "
            f"speed-up {gain:.2f} x (rounds from {min(gains):.2f} to {max(gains):.2f})")
    return results

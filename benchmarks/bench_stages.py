"""Where a measurement spends its time, stage by stage, without a profiler.

Run from the repository root:

    python benchmarks/bench_stages.py [sizes...]      (default: 256 512 1024 2048)
    python benchmarks/bench_stages.py 1024 --before /tmp/base/phasepose

For each size it renders the benchmark's images (``phasepose.bench``: a 12-bit
target, 10 pixels per period, 6.5 at 256), runs the stages of
:mod:`phasepose.stages` one after the other, as ``Detector.measure`` composes
them, and prints each stage's median CPU time (``time.process_time``: the
machine is shared, and the wall clock counts the time the process waited) in
milliseconds and in units of one ``scipy.fft.rfft2`` of a float32 image of
the same size, timed the same way.  A profiler adds 10 to 50 % to the small
steps; this does not.  "rest" is the whole
fast-mode ``measure`` less the stages (the checks and the result); "bias
refinement" is the default mode's :func:`~phasepose.stages.bias_correction`,
and "measure, default" the whole default-mode measurement.

``--before DIR`` times, in the same process and in turn within each pass, a
second copy of the package (``DIR`` is its ``phasepose`` directory, e.g. from
``git archive BASE src/phasepose``), and prints its column beside each size's.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft as sfft  # noqa: E402

import phasepose  # noqa: E402
import phasepose.bench  # noqa: E402, F401  (the submodules read below)
import phasepose.stages  # noqa: E402, F401

_clock = time.process_time  # CPU time of the process (one thread)

STEPS = ("lattice", "phase model", "synchronisation", "codes", "pose")
ROWS = STEPS + ("rest", "measure", "bias refinement", "measure, default", "rfft2")


def _run(pkg, images, times):
    """One pass of the stages of ``pkg`` (a copy of the package) over ``images``."""
    stages = pkg.stages
    target = pkg.bench.TARGET
    det = pkg.Detector(target, refine=False)
    full = pkg.Detector(target)
    cfg = det.config
    filters = stages.LobeFilters(cfg.bandwidth, target.dot_size / target.period)
    for img in images:
        t0 = _clock()
        if not det.measure(img).valid:
            raise RuntimeError(f"a benchmark image of {img.shape} px did not decode")
        times["measure"].append(_clock() - t0)
        t0 = _clock()
        full.measure(img)
        times["measure, default"].append(_clock() - t0)
        marks = [_clock()]
        lattice = stages.find_lattice(img, cfg.period_range)
        marks.append(_clock())
        fit = stages.fit_phase(lattice, filters, cfg.phase_model)
        marks.append(_clock())
        sync = stages.synchronise(img, fit, cfg.polarity)
        marks.append(_clock())
        codes = stages.read_codes(sync, fit, target, cfg.mirrored, cfg.policy)
        marks.append(_clock())
        pose = stages.estimate_pose(fit.planes, codes.frame, target.period, codes.offsets)
        marks.append(_clock())
        stages.bias_correction(target, cfg, filters, pose, fit.planes, lattice, codes.frame,
                               codes.offsets, centres=fit.centres)
        marks.append(_clock())
        for name, t_start, t_end in zip(STEPS + ("bias refinement",), marks[:-1], marks[1:],
                                        strict=True):
            times[name].append(t_end - t_start)


def _load_before(path: str):
    """The copy of the package at ``path`` (``bench_measure.load_before``)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_measure", Path(__file__).resolve().with_name("bench_measure.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.load_before(path)


def stage_times(size: int, n_images: int = 12, passes: int = 3, seed: int = 5):
    """Median time (s) of each fast-mode stage and of the whole fast-mode
    ``measure``, and of one rfft2 (s), for this package."""
    med = stage_table(size, [phasepose], n_images, passes, seed)[0]
    return {k: med[k] for k in ("measure",) + STEPS}, med["rfft2"]


def stage_table(size: int, pkgs, n_images: int = 12, passes: int = 3, seed: int = 5):
    """Median time (s) of each row of :data:`ROWS`, for each package of ``pkgs``."""
    from phasepose.bench import CAMERA, TARGET, _poses
    from phasepose.simulator import render

    rng = np.random.default_rng(seed)
    ppp = 6.5 if size <= 256 else 10.0
    images = [render(TARGET, p, (size, size), CAMERA, seed=int(rng.integers(1 << 31)))
              for p in _poses(rng, size, ppp, n_images)]
    times = [{name: [] for name in ROWS if name != "rest"} for _ in pkgs]
    f32 = images[0].astype(np.float32)
    for _ in range(passes):
        for pkg, tm in zip(pkgs, times, strict=True):
            _run(pkg, images, tm)
            for _ in range(10):
                t0 = _clock()
                sfft.rfft2(f32)
                tm["rfft2"].append(_clock() - t0)
    # One unit for every package: the rfft2 of the same image, whichever
    # pass timed it.
    unit = statistics.median([t for tm in times for t in tm["rfft2"]])
    out = []
    for tm in times:
        med = {k: statistics.median(v) for k, v in tm.items()}
        med["rest"] = med["measure"] - sum(med[s] for s in STEPS)
        med["rfft2"] = unit
        out.append(med)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description="Time the stages of a measurement.")
    parser.add_argument("sizes", type=int, nargs="*", default=[256, 512, 1024, 2048],
                        help="square image sizes, pixels (at least 64)")
    parser.add_argument("--before", metavar="DIR",
                        help="a copy of the package to time beside this one")
    args = parser.parse_args(argv)
    sizes = args.sizes
    if any(v < 64 for v in sizes):
        parser.error(f"sizes must be at least 64 pixels, got {sizes}")
    pkgs = [phasepose] + ([_load_before(args.before)] if args.before else [])
    print(f"load average {os.getloadavg()[0]:.1f}")
    results = {size: stage_table(size, pkgs) for size in sizes}
    labels = ["", " (before)"]
    head = " | ".join(f"{s} px{labels[i]}" for s in sizes for i in range(len(pkgs)))
    print(f"| step | {head} |")
    print("|---|" + "---|" * (len(sizes) * len(pkgs)))
    for name in ROWS:
        cells = []
        for size in sizes:
            for med in results[size]:
                value = med[name]
                cells.append(f"{value * 1e3:.3f} ms ({value / med['rfft2']:.2f})")
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

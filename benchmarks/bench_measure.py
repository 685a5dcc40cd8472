"""Speed and memory of a measurement: run from the repository root with

    python benchmarks/bench_measure.py            (or: phasepose bench)
    python benchmarks/bench_measure.py --rates [--sizes 256 1024 2048] [--frames 8]

The first prints the markdown table of ``phasepose bench`` (see
phasepose/bench.py for what each column is).  ``--rates`` prints the table
of issue 14 instead, in one run: per size, one float32 ``scipy.fft.rfft2`` of
a frame (the unit), the default mode with the bias refinement from the
model's spectrum at the lobes' bins (now) and with the rendered model (as
before, ``bias_correction(analytic=False)``), the fast mode
(``refine=False``), ``Detector.track`` on a slowly moving sequence, and a
stream with continuity (``phasepose.stack.measure_stack``, per frame).
Medians of CPU time (process time: the load of a shared machine weighs
less) over ``--passes`` passes of ``--frames`` poses; the modes in turn
within each pass.  Threads are pinned to one per process.  With
``--before DIR`` (a copy of the package's ``phasepose`` directory at another
commit, e.g. ``git archive BASE src/phasepose | tar -x -C /tmp/base``, then
``--before /tmp/base/src/phasepose``), that copy's default and fast modes are
timed too, in turn with the others within each pass: before and after in one
run.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft as sfft  # noqa: E402


def load_before(path: str):
    """A second copy of the package, from its ``phasepose`` directory ``path``
    (e.g. ``git archive BASE src/phasepose``), imported as ``phasepose_before``."""
    import importlib.util

    init = os.path.join(path, "__init__.py")
    if not os.path.isfile(init):
        raise SystemExit(f"--before: no package at {path} (no __init__.py)")
    spec = importlib.util.spec_from_file_location("phasepose_before", init,
                                                  submodule_search_locations=[path])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["phasepose_before"] = mod
    spec.loader.exec_module(mod)
    import phasepose_before.bench  # noqa: F401  (the submodules the benchmarks read)
    import phasepose_before.simulator  # noqa: F401
    import phasepose_before.stages  # noqa: F401
    return mod


def rates(sizes, frames: int, passes: int, seed: int, before=None) -> None:
    """Print the table of issue 14 (module docstring)."""
    from phasepose import Detector, stages
    from phasepose.bench import machine_description

    class Rendered(Detector):
        """The default detector with the bias refinement of the rendered model."""

        def _measure(self, img, **kw):
            real = stages.bias_correction
            stages.bias_correction = lambda *a, **k: real(*a, **{**k, "analytic": False})
            try:
                return super()._measure(img, **kw)
            finally:
                stages.bias_correction = real

    rng = np.random.default_rng(seed)
    print(f"machine: {machine_description()}; load average {os.getloadavg()[0]:.1f}")
    print(f"{frames} poses per size, {passes} passes, one thread, CPU time; ratios to one "
          f"rfft2 of the same run\n")
    extra = " default at base | fast at base |" if before else ""
    print("| size | rfft2 | default | default, rendered model | fast "
          f"(`refine=False`) | `track` | stream with continuity |{extra}")
    print("|---|---|---|---|---|---|---|" + ("---|---|" if before else ""))
    for size in sizes:
        _row(size, frames, passes, rng, Rendered, before)


def _transforms(f32, n: int) -> None:
    """``n`` float32 rfft2 of ``f32`` one after the other, each result dropped before the
    next, as a caller measuring one frame at a time would see it.  (Keeping the ``n``
    results alive, as this benchmark did before 15 December 2026, allocates fresh pages
    for each and made the unit 1.6 to 2.4 times larger than one transform: 4.8 against
    2.9 ms at 1024 px, so every ratio came out that much too small.)"""
    for _ in range(n):
        sfft.rfft2(f32)


def _row(size, frames, passes, rng, Rendered, before=None):
    """Measure and print one size's row of :func:`rates`."""
    from phasepose import Detector, Pose
    from phasepose.bench import CAMERA, TARGET, _poses
    from phasepose.simulator import render
    from phasepose.stack import measure_stack

    ppp = 6.5 if size <= 256 else 10.0
    poses = _poses(rng, size, ppp, frames)
    images = [render(TARGET, p, (size, size), CAMERA, seed=int(rng.integers(1 << 31)))
              for p in poses]
    p0 = poses[0]
    step = 0.02 * TARGET.period
    seq_poses = [Pose(p0.x + step * i, p0.y - 0.5 * step * i, p0.theta + 1e-5 * i,
                      p0.pixel_size) for i in range(frames + 1)]
    sequence = [render(TARGET, p, (size, size), CAMERA, seed=i)
                for i, p in enumerate(seq_poses)]
    f32 = images[0].astype(np.float32)
    dets = {"default": Detector(TARGET), "before": Rendered(TARGET),
            "fast": Detector(TARGET, refine=False)}
    if before is not None:
        dets["base default"] = before.Detector(before.bench.TARGET)
        dets["base fast"] = before.Detector(before.bench.TARGET, refine=False)
    for d in dets.values():
        d.measure(images[0])
    first = dets["default"].measure(sequence[0])

    def track():
        prev = first
        for img in sequence[1:]:
            prev = dets["default"].track(img, prev)

    work = {
        "rfft2": lambda: _transforms(f32, frames),
        "default": lambda: [dets["default"].measure(im) for im in images],
        "before": lambda: [dets["before"].measure(im) for im in images],
        "fast": lambda: [dets["fast"].measure(im) for im in images],
        "track": track,
        "stream": lambda: list(measure_stack(dets["default"], sequence[1:])),
    }
    if before is not None:
        work["base default"] = lambda: [dets["base default"].measure(im) for im in images]
        work["base fast"] = lambda: [dets["base fast"].measure(im) for im in images]
    times = {k: [] for k in work}
    for _ in range(passes):
        for name, fn in work.items():
            t0 = time.process_time()
            fn()
            times[name].append((time.process_time() - t0) / frames)
    med = {k: statistics.median(v) for k, v in times.items()}
    unit = med["rfft2"]

    def cell(k):
        return f"{med[k] * 1e3:.2f} ms ({med[k] / unit:.1f}x)"

    print(f"| {size} | {unit * 1e3:.3f} ms | {cell('default')} | {cell('before')} | "
          f"{cell('fast')} | {cell('track')} | {cell('stream')} |"
          + (f" {cell('base default')} | {cell('base fast')} |" if before else ""), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Speed of a measurement.")
    ap.add_argument("--rates", action="store_true", help="the table of issue 14")
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 2048])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--before", metavar="DIR",
                    help="with --rates: also time this copy of the package (its "
                         "phasepose directory), default and fast modes, in the same run")
    args = ap.parse_args(argv)
    if not args.rates:
        from phasepose.bench import run_benchmark

        run_benchmark()
        return
    if min(args.sizes) < 256 or args.frames < 1 or args.passes < 1:
        ap.error("sizes of 256 pixels and more, at least one frame and one pass")
    rates(args.sizes, args.frames, args.passes, args.seed,
          load_before(args.before) if args.before else None)


if __name__ == "__main__":
    sys.exit(main())

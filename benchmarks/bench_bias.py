"""The default mode's bias refinement alone (``stages.bias_correction``), CPU time.

Run from the repository root:

    python benchmarks/bench_bias.py [sizes...] [--poses N] [--passes P] [--before DIR]

For each size it renders the benchmark's images (``phasepose.bench``: a 12-bit
target, 10 pixels per period), measures each once with the default detector,
then times ``bias_correction`` alone on that measurement's stages, right after
a measurement of the same image (so that the image's own lobe filters are in
their cache, as in a measurement), and prints the median CPU time
(``time.process_time``) in milliseconds and in units of one float32
``scipy.fft.rfft2`` of the same size (timed the same way, each result
dropped).  The refinement is the difference between the default and the fast
mode of ``bench_measure.py --rates``, measured here without the rest of the
measurement and its noise.

``--before DIR`` times, in the same process and in turn within each pass, a
second copy of the package (``DIR`` is its ``phasepose`` directory, e.g. from
``git archive BASE src/phasepose``).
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
import phasepose.simulator  # noqa: E402, F401
import phasepose.stages  # noqa: E402, F401


def _cases(pkg, images):
    """Each image's measurement, and the arguments of its bias correction."""
    target = pkg.bench.TARGET
    det = pkg.Detector(target)
    out = []
    for img in images:
        m = det.measure(img, keep_steps=True)
        if not m.valid:
            raise RuntimeError(f"a benchmark image of {img.shape} px did not decode")
        st = m.stages
        raw = pkg.stages.estimate_pose(st.phase.planes, st.codes.frame, target.period,
                                       st.codes.offsets)
        out.append((img, det, (target, det.config, det._filters, raw, st.phase.planes,
                               st.lattice, st.codes.frame, st.codes.offsets),
                    st.phase.centres))
    return out


def _unit(size: int, repeats: int = 20) -> float:
    """CPU seconds of one float32 rfft2 of a ``size`` x ``size`` image (median)."""
    img = np.random.default_rng(0).random((size, size), dtype=np.float32)
    sfft.rfft2(img)
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        sfft.rfft2(img)
        times.append(time.process_time() - t0)
    return statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[1024, 2048])
    ap.add_argument("--poses", type=int, default=4)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--before", help="the phasepose directory of a second copy to compare")
    args = ap.parse_args(argv)
    pkgs = {"this tree": phasepose}
    if args.before:
        from bench_measure import load_before

        pkgs["before"] = load_before(args.before)
    print(f"load average {os.getloadavg()[0]:.1f}; {args.poses} poses, {args.passes} passes, "
          "one thread, CPU time\n")
    print("| size | rfft2 | " + " | ".join(pkgs) + " |")
    print("|---|---|" + "---|" * len(pkgs))
    for size in args.sizes:
        rng = np.random.default_rng(args.seed)
        poses = phasepose.bench._poses(rng, size, 10.0, args.poses)
        images = [phasepose.simulator.render(phasepose.bench.TARGET, p, (size, size))
                  for p in poses]
        cases = {name: (pkg, _cases(pkg, images)) for name, pkg in pkgs.items()}
        times = {name: [] for name in pkgs}
        for _ in range(args.passes):
            for name, (pkg, cc) in cases.items():
                for img, det, call, centres in cc:
                    det.measure(img)
                    t0 = time.process_time()
                    pkg.stages.bias_correction(*call, centres=centres)
                    times[name].append(time.process_time() - t0)
        unit = _unit(size)
        cells = [f"{statistics.median(t) * 1e3:.2f} ms ({statistics.median(t) / unit:.2f}x)"
                 for t in times.values()]
        print(f"| {size} | {unit * 1e3:.3f} ms | " + " | ".join(cells) + " |", flush=True)
    print(f"\nload average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

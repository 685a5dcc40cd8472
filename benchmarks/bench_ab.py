"""The fast mode of this package against another copy of it, image by image.

Run from the repository root:

    python benchmarks/bench_ab.py --before /tmp/base/src/phasepose [--sizes 1024 2048]

For each size, the benchmark's images (``phasepose.bench``: a 12-bit target,
10 pixels per period, 6.5 at 256, camera noise) are measured in the fast mode
(``refine=False``) by both copies in turn, image by image (which copy goes
first alternates), for ``--passes`` passes, with one float32 ``rfft2`` of a
frame timed after each image.  CPU time (``time.process_time``).  It prints,
for each copy, the mean over the images of each image's least time over the
passes, and the median of all its times, in ms and in rfft2 (the median
transform).  Interleaving image by image lets a burst of load on a shared
machine fall on both copies alike: ``bench_measure.py --rates`` times each
mode over a pass of frames of its own, and on a loaded machine its columns
differ by more than the copies do.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft as sfft  # noqa: E402

import phasepose  # noqa: E402


def _load_before(path: str):
    """The copy of the package at ``path`` (``bench_measure.load_before``)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_measure", Path(__file__).resolve().with_name("bench_measure.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.load_before(path)


def compare(size: int, before, n_images: int = 6, passes: int = 7, seed: int = 7) -> dict:
    """Times (s) of the fast mode of this package ("after") and of ``before``:
    per copy, the mean of the images' least times and the median of all, and
    the median rfft2."""
    from phasepose.bench import CAMERA, TARGET, _poses
    from phasepose.simulator import render

    rng = np.random.default_rng(seed)
    ppp = 6.5 if size <= 256 else 10.0
    images = [render(TARGET, p, (size, size), CAMERA, seed=int(rng.integers(1 << 31)))
              for p in _poses(rng, size, ppp, n_images)]
    dets = {"after": phasepose.Detector(TARGET, refine=False),
            "before": before.Detector(before.bench.TARGET, refine=False)}
    for det in dets.values():
        for img in images:
            if not det.measure(img).valid:
                raise RuntimeError(f"a benchmark image of {size} px did not decode")
    f32 = images[0].astype(np.float32)
    times = {k: np.empty((passes, n_images)) for k in ("after", "before", "rfft2")}
    for p in range(passes):
        for i, img in enumerate(images):
            for k in ("after", "before") if (p + i) % 2 else ("before", "after"):
                t0 = time.process_time()
                dets[k].measure(img)
                times[k][p, i] = time.process_time() - t0
            t0 = time.process_time()
            sfft.rfft2(f32)
            times["rfft2"][p, i] = time.process_time() - t0
    out = {k: (float(times[k].min(axis=0).mean()), float(np.median(times[k])))
           for k in ("after", "before")}
    out["rfft2"] = float(np.median(times["rfft2"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description="The fast mode against another copy.")
    ap.add_argument("--before", metavar="DIR", required=True,
                    help="the other copy's phasepose directory")
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 2048])
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--passes", type=int, default=7)
    args = ap.parse_args(argv)
    if min(args.sizes) < 256 or args.images < 1 or args.passes < 1:
        ap.error("sizes of 256 pixels and more, at least one image and one pass")
    before = _load_before(args.before)
    print(f"load average {os.getloadavg()[0]:.1f}; fast mode, {args.images} images, "
          f"{args.passes} passes, CPU time")
    print("| size | rfft2 | after: least / median | before: least / median |")
    print("|---|---|---|---|")
    for size in args.sizes:
        r = compare(size, before, args.images, args.passes)
        u = r["rfft2"]
        cells = [f"{r[k][0] * 1e3:.2f} ms ({r[k][0] / u:.2f}x) / {r[k][1] / u:.2f}x"
                 for k in ("after", "before")]
        print(f"| {size} | {u * 1e3:.3f} ms | {cells[0]} | {cells[1]} |", flush=True)


if __name__ == "__main__":
    main()

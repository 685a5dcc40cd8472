"""Where a fast-mode measurement spends its CPU time, function by function.

Run from the repository root:

    python benchmarks/bench_calls.py [sizes...] [--before DIR]

Each of the functions named in :data:`CALLS` is wrapped by a timer (CPU time,
``time.process_time``; an inner call's time counts in its caller's too), and
the fast mode (``refine=False``) measures the benchmark's images
(``phasepose.bench``) for ``--passes`` passes.  It prints each function's CPU
time per measurement in ms and in units of one float32 ``rfft2`` of a frame
(the median of the transforms timed after each pass), and the whole
measurement's.  With ``--before DIR`` (a copy's ``phasepose`` directory) that
copy is timed in turn with this one, pass by pass, in its own columns.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft as sfft  # noqa: E402

import phasepose  # noqa: E402

#: (module, function) of the package, in the order a measurement calls them.
CALLS = (("phase", "prepare"), ("phase", "spectrum"), ("phase", "find_lattice_peaks"),
         ("phase", "lobe"), ("phase", "start_gradient"), ("phase", "fit_phase_planes"),
         ("decoding", "sample_sites"), ("decoding", "thumbnails"),
         ("decoding", "global_cell"), ("stages", "read_codes"),
         ("decoding", "dot_evidence"))


def _wrap(pkg, totals: dict) -> list:
    """Put a CPU timer around each function of :data:`CALLS` in ``pkg``; the
    (module, name, function) to put back."""
    import importlib

    undo = []
    for mod_name, name in CALLS:
        mod = importlib.import_module(f"{pkg.__name__}.{mod_name}")
        fn = getattr(mod, name)

        @functools.wraps(fn)
        def timed(*a, _fn=fn, _key=f"{mod_name}.{name}", **k):
            t0 = time.process_time()
            try:
                return _fn(*a, **k)
            finally:
                totals[_key] = totals.get(_key, 0.0) + time.process_time() - t0

        undo.append((mod, name, fn))
        setattr(mod, name, timed)
        # The stages module calls some of them by their module's name, others
        # by name imported into it: both see the timer.
        stages = importlib.import_module(f"{pkg.__name__}.stages")
        if stages is not mod and getattr(stages, name, None) is fn:
            undo.append((stages, name, fn))
            setattr(stages, name, timed)
    return undo


def call_table(size: int, pkgs, n_images: int = 6, passes: int = 5, seed: int = 5):
    """Per package: {function: CPU s per measurement, "measure": ..., "rfft2": ...}."""
    from phasepose.bench import CAMERA, TARGET, _poses
    from phasepose.simulator import render

    rng = np.random.default_rng(seed)
    ppp = 6.5 if size <= 256 else 10.0
    images = [render(TARGET, p, (size, size), CAMERA, seed=int(rng.integers(1 << 31)))
              for p in _poses(rng, size, ppp, n_images)]
    totals = [{} for _ in pkgs]
    undo = []
    try:
        return _timed(pkgs, images, totals, undo, n_images, passes)
    finally:
        for mod, name, fn in undo:
            setattr(mod, name, fn)


def _timed(pkgs, images, totals, undo, n_images, passes):
    """:func:`call_table`'s passes, the timers put in ``undo``."""
    dets = []
    for pkg, tot in zip(pkgs, totals, strict=True):
        undo.extend(_wrap(pkg, tot))
        det = pkg.Detector(pkg.bench.TARGET, refine=False)
        for img in images:
            det.measure(img)
        tot.clear()
        dets.append(det)
    whole = [0.0 for _ in pkgs]
    units = []
    f32 = images[0].astype(np.float32)
    for _ in range(passes):
        for i, det in enumerate(dets):
            t0 = time.process_time()
            for img in images:
                det.measure(img)
            whole[i] += time.process_time() - t0
        for _ in range(n_images):
            t0 = time.process_time()
            sfft.rfft2(f32)
            units.append(time.process_time() - t0)
    n = passes * n_images
    out = []
    for tot, t in zip(totals, whole, strict=True):
        row = {k: v / n for k, v in tot.items()}
        row["measure"] = t / n
        row["rfft2"] = statistics.median(units)
        out.append(row)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description="CPU time of a measurement, function by function.")
    ap.add_argument("sizes", type=int, nargs="*", default=[1024, 2048])
    ap.add_argument("--before", metavar="DIR", help="a copy of the package to time beside this one")
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--passes", type=int, default=5)
    args = ap.parse_args(argv)
    if any(v < 64 for v in args.sizes) or args.images < 1 or args.passes < 1:
        ap.error("sizes of at least 64 pixels, at least one image and one pass")
    pkgs = [phasepose]
    if args.before:
        import importlib.util
        from pathlib import Path

        spec = importlib.util.spec_from_file_location(
            "bench_measure", Path(__file__).resolve().with_name("bench_measure.py"))
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        pkgs.append(module.load_before(args.before))
    print(f"load average {os.getloadavg()[0]:.1f}; fast mode, {args.images} images, "
          f"{args.passes} passes, CPU time per measurement")
    tables = {size: call_table(size, pkgs, args.images, args.passes) for size in args.sizes}
    labels = ["", " (before)"]
    head = " | ".join(f"{s} px{labels[i]}" for s in args.sizes for i in range(len(pkgs)))
    print(f"| function | {head} |")
    print("|---|" + "---|" * (len(args.sizes) * len(pkgs)))
    for key in [f"{m}.{n}" for m, n in CALLS] + ["measure", "rfft2"]:
        cells = [f"{row.get(key, 0.0) * 1e3:.3f} ms ({row.get(key, 0.0) / row['rfft2']:.2f})"
                 for size in args.sizes for row in tables[size]]
        print(f"| {key} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

"""Stacks: frames per second and rfft2 per frame, in memory on one core, and end to end.

    python benchmarks/bench_stack.py [--sizes 256 1024] [--frames 200 40] [--seed 3]
    python benchmarks/bench_stack.py --cli [--sizes 256 1024] [--frames 3000 300]

A slow-motion stack (a few pixels of motion per hundred frames, 12-bit
camera noise) of a 12-bit target is rendered in memory, then measured in one
process pinned to one thread: by ``phasepose.stack.measure_stack`` with
continuity (the default), without it, and frame by frame with
``Detector.measure``.  For each: frames per second, the time per frame in
units of one float32 ``scipy.fft.rfft2`` of a frame measured in the same
run, the fraction of frames valid and of valid frames right (within a
hundredth of a period of the truth), and for continuity the fraction of
frames tracked.  Then the peak memory of ``measure_stack`` over one batch
(tracemalloc) against the batch's own bytes.  CPU time (process time), so
that the load of a shared machine weighs less; nothing here is asserted.

With ``--cli``, the stack is written as a 16-bit TIFF and measured end to
end by the command ``phasepose measure STACK.tif --bits 12 --period 9 --csv
run.csv`` with no other flag (continuity on, all cores), and once with
``--no-continuity``: the command's wall time, start-up included, gives the
frames per second and the rfft2 per frame per core (wall time x cores /
frames, in units of the rfft2 of one frame timed here); its processes' CPU
time per frame, in rfft2, is shown too, and the same after the start-up
(the CPU time of the same command on the stack's first 5 frames taken off,
over the other frames: the steady cost, which a shared machine's load
inflates less than the wall time).  The table is read back against the
truth: the frames valid, the valid ones right, the rows tracked.
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.fft as sfft  # noqa: E402

from phasepose import Detector, Pose, Target  # noqa: E402
from phasepose.bench import machine_description  # noqa: E402
from phasepose.runners import default_jobs  # noqa: E402
from phasepose.tables import read_table  # noqa: E402
from phasepose.simulator import Degradations, render  # noqa: E402
from phasepose.stack import BATCH_BYTES, measure_stack  # noqa: E402

TARGET = Target(bits=12, period=9.0)
CAMERA = Degradations(black=150, white=3600, bit_depth=12, shot_noise=20000, read_noise=2.0)


def slow_stack(size: int, frames: int, seed: int):
    """Poses drifting by about 3 pixels per hundred frames, and their uint16 frames."""
    rng = np.random.default_rng(seed)
    ppp = 6.5 if size <= 256 else 10.0
    s = TARGET.period / ppp
    margin = 0.75 * size * math.sqrt(2) * s + 2 * TARGET.period + 0.1 * frames * s
    x0, y0 = rng.uniform(margin, TARGET.size - margin, 2)
    theta = rng.uniform(-math.pi, math.pi)
    step = 0.03 * s  # pixels per frame, in target units
    poses = [Pose(x0 + step * i, y0 - 0.5 * step * i, theta + 2e-5 * i, s)
             for i in range(frames)]
    stack = np.stack([render(TARGET, p, (size, size), CAMERA, seed=seed + i).astype(np.uint16)
                      for i, p in enumerate(poses)])
    return poses, stack


def _timed(fn):
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def _fft_time(frame) -> float:
    f32 = frame.astype(np.float32)
    sfft.rfft2(f32)
    return statistics.median(_timed(lambda: sfft.rfft2(f32))[0] for _ in range(31))


def _score(rows, poses):
    """Valid fraction, right/valid (within a hundredth of a period), tracked fraction."""
    n = len(poses)
    by_frame = {r["frame"]: r for r in rows}
    valid = [i for i in range(n) if by_frame.get(i, {}).get("valid")]
    good = sum(max(abs(by_frame[i]["x"] - poses[i].x), abs(by_frame[i]["y"] - poses[i].y))
               < 0.01 * TARGET.period for i in valid)
    tracked = sum(bool(by_frame.get(i, {}).get("tracked")) for i in range(n))
    return len(valid) / n, good, len(valid), tracked / n


def poses_frame(size, seed):
    """The first frame of the slow stack of ``size`` (to time an rfft2 of it again)."""
    return slow_stack(size, 1, seed)[1][0]


def _command(path, table, flag):
    """Run ``phasepose measure`` on ``path``: (exit status, stderr, wall s, CPU s)."""
    argv = [sys.executable, "-m", "phasepose.cli", "measure", str(path), "--bits", "12",
            "--period", "9", "--csv", str(table), "--overwrite", *flag]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return proc.returncode, proc.stderr.strip(), wall, cpu


def cli_runs(sizes, counts, seed):
    """``phasepose measure STACK.tif --csv`` end to end, with and without continuity."""
    import tifffile

    cores = default_jobs()
    print(f"end to end, {cores} cores: phasepose measure STACK.tif --bits 12 --period 9 "
          "--csv run.csv [flag]; wall time, start-up included\n")
    print("| size | frames | flag | frames/s | rfft2 per frame per core | CPU rfft2 per frame "
          "| the same after start-up | valid | right | tracked |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for size, n in zip(sizes, counts, strict=True):
        poses, stack = slow_stack(size, n, seed)
        t_fft = _fft_time(stack[0])
        with tempfile.TemporaryDirectory() as tmp:
            path, head = Path(tmp) / "stack.tif", Path(tmp) / "head.tif"
            tifffile.imwrite(path, stack)
            tifffile.imwrite(head, stack[:5])
            del stack
            for flag in ([], ["--no-continuity"]):
                table = Path(tmp) / "run.csv"
                name = " ".join(flag) or "(none)"
                _, _, _, cpu_head = _command(head, table, flag)
                code, err, wall, cpu = _command(path, table, flag)
                if code not in (0, 1):
                    print(f"| {size} | {n} | {name} | failed: {err} | | | | | | |")
                    continue
                valid, good, n_valid, tracked = _score(read_table(table), poses)
                steady = (cpu - cpu_head) / (n - 5) / t_fft
                print(f"| {size} | {n} | {name} | {n / wall:.0f} | "
                      f"{wall * cores / n / t_fft:.1f} | {cpu / n / t_fft:.1f} | "
                      f"{steady:.1f} | {valid:.1%} | {good}/{n_valid} | {tracked:.0%} |",
                      flush=True)
        print(f"| {size} | rfft2 | {t_fft * 1e3:.3f} ms before the commands, "
              f"{_fft_time(poses_frame(size, seed)) * 1e3:.3f} ms after | | | | | | | |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024])
    ap.add_argument("--frames", type=int, nargs="+", default=None,
                    help="frames per size (one number for all, or one per size; default "
                    "200 and 40, with --cli 3000 and 300)")
    ap.add_argument("--cli", action="store_true",
                    help="end to end: the phasepose measure command on a TIFF stack")
    ap.add_argument("--batch", type=int, default=None,
                    help="frames per batch (default: the library's, 16 MiB of float32)")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    frames = args.frames or ([3000, 300] if args.cli else [200, 40])[:len(args.sizes)]
    counts = frames * len(args.sizes) if len(frames) == 1 else frames
    if len(counts) != len(args.sizes) or min(args.sizes) < 64 or min(counts) < 2:
        ap.error("give one frame count, or one per size; sizes of 64 pixels and more, "
                 "2 frames and more")
    print(f"machine: {machine_description()}; load average {os.getloadavg()[0]:.1f}")
    if args.cli:
        cli_runs(args.sizes, counts, args.seed)
        print(f"load average after: {os.getloadavg()[0]:.1f}")
        return
    print(f"slow-motion stacks, 12-bit target, period 9, 12-bit camera; batch "
          f"{args.batch or 'default'}; one thread, CPU time\n")
    print("| size | frames | mode | frames/s | rfft2 per frame | valid | right | tracked |")
    print("|---|---|---|---|---|---|---|---|")
    det = Detector(TARGET)
    for size, n in zip(args.sizes, counts, strict=True):
        poses, stack = slow_stack(size, n, args.seed)
        f32 = stack[0].astype(np.float32)
        sfft.rfft2(f32)
        t_fft = statistics.median(_timed(lambda f32=f32: sfft.rfft2(f32))[0]
                                  for _ in range(31))
        det.measure(stack[0])  # warm-up
        modes = {
            "stack, continuity": lambda stack=stack: list(
                measure_stack(det, stack, batch=args.batch)),
            "stack, no continuity": lambda stack=stack: list(
                measure_stack(det, stack, track=False, batch=args.batch)),
            "frame by frame": lambda stack=stack: [det.measure(f) for f in stack],
        }
        for name, fn in modes.items():
            t, ms = _timed(fn)
            valid = [m for m in ms if m.valid]
            good = sum(max(abs(m.x - p.x), abs(m.y - p.y)) < 0.01 * TARGET.period
                       for m, p in zip(ms, poses, strict=True) if m.valid)
            tracked = sum(m.tracked for m in ms)
            print(f"| {size} | {n} | {name} | {n / t:.0f} | {t / n / t_fft:.1f} | "
                  f"{len(valid) / n:.1%} | {good}/{len(valid)} | {tracked / n:.0%} |",
                  flush=True)
        batch = stack[:args.batch or max(1, BATCH_BYTES // (4 * size * size))]
        list(measure_stack(det, batch, batch=len(batch)))
        tracemalloc.start()
        list(measure_stack(det, batch, batch=len(batch)))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"| {size} | memory | peak of one batch of {len(batch)} uint16 frames: "
              f"{peak / batch.nbytes:.1f} x the batch | | | | | |", flush=True)
        print(f"| {size} | rfft2 | {t_fft * 1e3:.3f} ms | | | | | |")


if __name__ == "__main__":
    main()

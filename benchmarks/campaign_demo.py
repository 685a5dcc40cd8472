"""A measurement campaign from end to end: render, measure, resume, Dask, compare, draw.

Renders a slow simulated stage motion (a drift with a slow wobble, a slow
rotation, a few nanometres of stage jitter) seen by a noisy 12-bit camera,
as a folder of PNG files and as one 12-bit multi-page TIFF stack; then, each
with one ``phasepose`` command:

1. measures the folder and the stack (all cores);
2. measures the stack again, interrupts it (SIGINT, as Ctrl-C) a third of the
   way through, reruns the same command, and checks that the table is the
   same as the uninterrupted one, byte for byte;
3. measures the stack on a Dask LocalCluster on loopback (``--dask``) and
   checks that the table is the same again;
4. compares the table with the true motion;
5. draws ``phasepose plot`` (the motion, and a short static run for the
   stability pictures) and ``phasepose inspect`` of one frame.

Run from the repository root::

    python benchmarks/campaign_demo.py --frames 2000 --out /tmp/campaign --images docs/images

The figures of ``docs/CAMPAIGNS.md`` come from that command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from phasepose import Pose, Target
from phasepose.runners import ProcessRunner, default_jobs
from phasepose.tables import read_table

TARGET = Target(bits=12, period=9.0, unit="µm")
TARGET_ARGS = ["--bits", "12", "--period", "9"]
FPS = 20.0  # frames per second of the simulated camera
PIXEL = 9.0 / 6.5  # µm per pixel: 6.5 pixels per period
X0, Y0, THETA0 = 34827.5, 26760.0, 0.41


def motion(i: np.ndarray, n: int, seed: int = 7):
    """The true pose of frame ``i`` of ``n``: a 30 µm drift along x with a
    2 µm wobble, a 6 µm swing in y, a 3 mrad rotation, 3 nm of jitter."""
    t = np.asarray(i, dtype=float) / FPS
    span = n / FPS
    jitter = np.random.default_rng(seed).normal(0.0, 3e-3, (2, n))
    x = X0 + 30.0 * t / span + 2.0 * np.sin(2 * np.pi * t / (span / 3)) + jitter[0][i]
    y = Y0 + 6.0 * np.sin(np.pi * t / span) + jitter[1][i]
    theta = THETA0 + 3e-3 * np.sin(2 * np.pi * t / span)
    return x, y, theta


def _degradations():
    from phasepose.simulator import Degradations

    return Degradations(blur_sigma=1.0, illumination=0.2, black=180, white=3600, bit_depth=12,
                        shot_noise=20000, read_noise=3.0)


def _render_chunk(args):
    from phasepose.io import write_image
    from phasepose.simulator import render

    indices, n, size, folder, static = args
    out = []
    for i in indices:
        if static:
            pose = Pose(X0, Y0, THETA0, PIXEL)
        else:
            x, y, th = motion(np.array([i]), n)
            pose = Pose(float(x[0]), float(y[0]), float(th[0]), PIXEL)
        image = render(TARGET, pose, (size, size), _degradations(), seed=1000 + i)
        if folder is not None:
            write_image(Path(folder) / f"frame{i:05d}.png", image, bit_depth=16)
        out.append(image)
    return indices, out


def _render_work(_state, args, _array):
    return _render_chunk(args)


def render_campaign(n, size, out: Path, jobs, *, static=False, folder=True):
    """Render the frames (in parallel) into a folder of PNG and a TIFF stack."""
    import tifffile

    frames_dir = out / "frames" if folder else None
    if frames_dir is not None:
        frames_dir.mkdir(parents=True, exist_ok=True)
    chunks = [list(range(k, min(n, k + 50))) for k in range(0, n, 50)]
    stack = np.zeros((n, size, size), np.uint16)
    items = [((c, n, size, frames_dir and str(frames_dir), static), None) for c in chunks]
    with ProcessRunner(_render_work, None, jobs) as runner:  # the package's one runner
        for o in runner.map(items):
            if o.error is not None:
                raise o.error
            indices, images = o.value
            stack[indices] = images
    path = out / ("static.tif" if static else "stack.tif")
    tifffile.imwrite(path, stack, imagej=True, metadata={"finterval": 1 / FPS, "axes": "TYX"})
    return path, frames_dir


def phasepose(*argv, check=True):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "phasepose.cli", *map(str, argv)],
                       capture_output=True, text=True)
    if check and r.returncode not in (0, 1):
        raise SystemExit(f"phasepose {' '.join(map(str, argv))} failed: {r.stderr}")
    return r, time.perf_counter() - t0


def _default_sigint():
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def interrupted_then_resumed(stack: Path, table: Path, n: int):
    """Measure, SIGINT a third of the way, rerun; return the seconds of both runs."""
    argv = [sys.executable, "-m", "phasepose.cli", "measure", str(stack), *TARGET_ARGS,
            "--csv", str(table)]
    table.unlink(missing_ok=True)
    t0 = time.perf_counter()
    # Ctrl-C reaches a whole process group: the command's and its workers'.  A shell
    # that starts this script in the background ignores SIGINT for it, and that
    # would be inherited: give the command the default disposition back.
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)
    while proc.poll() is None:
        if table.exists() and table.read_bytes().count(b"\n") > n // 3:
            os.killpg(proc.pid, signal.SIGINT)
            break
        time.sleep(0.02)
    _, err = proc.communicate()
    first = time.perf_counter() - t0
    rows_before = len(read_table(table))
    r, second = phasepose("measure", stack, *TARGET_ARGS, "--csv", table)
    return {"exit_status_interrupted": proc.returncode, "message": err.strip(),
            "rows_when_interrupted": rows_before, "seconds": first + second,
            "exit_status_resumed": r.returncode}


def compare(rows, n):
    x, y, theta = motion(np.arange(n), n)
    valid = np.array([r["valid"] for r in rows])
    mx = np.array([r["x"] if r["valid"] else np.nan for r in rows])
    my = np.array([r["y"] if r["valid"] else np.nan for r in rows])
    mt = np.array([r["theta"] if r["valid"] else np.nan for r in rows])
    ex, ey = mx - x, my - y
    et = np.array([math.remainder(a - b, 2 * math.pi) for a, b in zip(mt, theta, strict=True)])
    # A valid position off by a period or more is a wrong decoding, not noise.
    wrong = valid & ((np.abs(ex) > 1.0) | (np.abs(ey) > 1.0))
    right = valid & ~wrong
    return {
        "frames": n, "valid": int(valid.sum()), "wrong_valid": int(wrong.sum()),
        "wrong_frames": [int(i) for i in np.nonzero(wrong)[0]],
        "wrong_errors_um": [[round(float(ex[i]), 4), round(float(ey[i]), 4)]
                            for i in np.nonzero(wrong)[0]],
        "max_abs_error_x_um": float(np.max(np.abs(ex[right]))),
        "max_abs_error_y_um": float(np.max(np.abs(ey[right]))),
        "rms_error_x_um": float(np.sqrt(np.mean(ex[right] ** 2))),
        "rms_error_y_um": float(np.sqrt(np.mean(ey[right] ** 2))),
        "max_abs_error_theta_rad": float(np.max(np.abs(et[right]))),
        "not_valid_frames": [int(i) for i in np.nonzero(~valid)[0]],
    }


def failed_example(size, out: Path, images: Path):
    """Inspect a frame that is not valid: half the view occluded by black discs."""
    from dataclasses import replace

    from phasepose.io import write_image
    from phasepose.simulator import render

    deg = replace(_degradations(), occlusion=0.5)
    image = render(TARGET, Pose(X0, Y0, THETA0, PIXEL), (size, size), deg, seed=2)
    path = out / "occluded.png"
    write_image(path, image, bit_depth=16)
    phasepose("inspect", path, *TARGET_ARGS, "-o", images / "inspect-failed.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--size", type=int, default=384, help="image side, pixels")
    ap.add_argument("--out", type=Path, default=Path("campaign-demo"))
    ap.add_argument("--jobs", type=int, default=default_jobs())
    ap.add_argument("--images", type=Path, help="write the README pictures here")
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    n = args.frames
    report = {"frames": n, "size": args.size, "jobs": args.jobs}

    t0 = time.perf_counter()
    stack, folder = render_campaign(n, args.size, out, args.jobs)
    report["render_seconds"] = time.perf_counter() - t0
    print(f"rendered {n} frames of {args.size}x{args.size} in {report['render_seconds']:.1f} s")

    for name, source in (("folder", folder), ("stack", stack)):
        table = out / f"{name}.csv"
        r, secs = phasepose("measure", source, *TARGET_ARGS, "--csv", table, "--overwrite",
                            "--jobs", args.jobs)
        report[f"{name}_seconds"] = secs
        report[f"{name}_fps"] = n / secs
        report[f"{name}_exit_status"] = r.returncode
        print(f"measured the {name}: {secs:.1f} s, {n / secs:.1f} frames/s (exit {r.returncode})")
    same = [(a["x"], a["y"], a["theta"]) for a in read_table(out / "folder.csv")] == \
        [(b["x"], b["y"], b["theta"]) for b in read_table(out / "stack.csv")]
    report["folder_equals_stack"] = same

    resumed = out / "resumed.csv"
    report["resume"] = interrupted_then_resumed(stack, resumed, n)
    report["resume"]["identical_table"] = resumed.read_bytes() == (out / "stack.csv").read_bytes()
    print(f"interrupted at {report['resume']['rows_when_interrupted']} rows, resumed: "
          f"identical table: {report['resume']['identical_table']}")

    if not args.no_dask:
        from distributed import LocalCluster

        with LocalCluster(n_workers=args.jobs, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as cluster:
            r, secs = phasepose("measure", stack, *TARGET_ARGS, "--csv", out / "dask.csv",
                                "--overwrite", "--dask", cluster.scheduler_address)
        report["dask_seconds"] = secs
        report["dask_identical_table"] = (out / "dask.csv").read_bytes() == \
            (out / "stack.csv").read_bytes()
        print(f"Dask: {secs:.1f} s, identical table: {report['dask_identical_table']}")

    report["truth"] = compare(read_table(out / "stack.csv"), n)
    print(json.dumps(report["truth"], indent=1))

    if args.images:
        args.images.mkdir(parents=True, exist_ok=True)
        phasepose("plot", out / "stack.csv", "-o", args.images / "campaign-motion.png",
                  "--title", f"simulated stage motion ({n} frames)")
        static_n = min(n, 600)
        static_stack, _ = render_campaign(static_n, args.size, out, args.jobs, static=True,
                                          folder=False)
        phasepose("measure", static_stack, *TARGET_ARGS, "--csv", out / "static.csv",
                  "--overwrite")
        phasepose("plot", out / "static.csv", "-o", args.images / "campaign-static.png",
                  "--title", f"static target ({static_n} frames)")
        phasepose("inspect", stack, "--frame", n // 2, *TARGET_ARGS, "-o",
                  args.images / "inspect.png")
        failed_example(args.size, out, args.images)
        print(f"pictures in {args.images}")
    (out / "summary.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"summary in {out / 'summary.json'}")


if __name__ == "__main__":
    main()

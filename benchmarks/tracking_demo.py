"""Tracking through passing occlusions: ``phasepose measure --track`` against the truth.

Renders a slow stage motion (about 0.03 period per frame along x, a slower
swing in y, a slow rotation) of a 12-bit 9 µm target seen by a noisy 12-bit
camera (384 x 384 pixels, 6.5 pixels per period) as one multi-page TIFF
stack, with six occlusion events of 15 to 40 frames:

* ``disc``: a black disc of radius 230 pixels crosses the view;
* ``debris``: 85 % of the view covered by random black discs (the paper's
  occlusion model);
* ``window``: all hidden but a window of radius 90 pixels that wanders about
  the centre: about 9 coding lines per axis, fewer than the 13 a 12-bit
  code needs, so that no decoder can read it;
* ``jump 1``: the window, and the stage jumps by exactly one period along x
  in its middle (the worst case for phase continuity: the lattice looks the
  same);
* ``jump 0.6``: the window and a jump of 0.6 period;
* ``end``: the window until the last frame (a run there is never confirmed).

Then it measures the stack with and without ``--track`` (one ``phasepose``
command each) and compares both tables with the true motion, event by event.

Run from the repository root::

    python benchmarks/tracking_demo.py --out /tmp/tracking

The figures of the Tracking section of ``docs/CAMPAIGNS.md`` come from it.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from phasepose import Pose, Target
from phasepose.simulator import Degradations, render
from phasepose.tables import read_table

TARGET = Target(bits=12, period=9.0, unit="µm")
PERIOD = 9.0
SIZE = 384
FRAMES = 400
CAMERA = dict(blur_sigma=1.0, black=200, white=3500, bit_depth=12, read_noise=3.0,
              shot_noise=20000, illumination=0.2)
# name: (first frame, last frame, occluded fraction, "disc" or "window", jump in
# periods along x from the middle frame on)
EVENTS = {
    "disc": (40, 79, "disc", 0.0),
    "debris": (110, 129, 0.85, 0.0),
    "window": (170, 189, "window", 0.0),
    "jump 1": (230, 249, "window", 1.0),
    "jump 0.6": (300, 319, "window", 0.6),
    "end": (385, FRAMES - 1, "window", 0.0),
}
DISC_RADIUS = 230.0
WINDOW_RADIUS = 90.0


def true_pose(i: int) -> Pose:
    """Frame ``i``: 0.03 period per frame along x with a wobble, a swing in y, a slow turn."""
    x = 34827.5 + 0.03 * PERIOD * i + 0.5 * math.sin(2 * math.pi * i / 150)
    y = 26760.0 + 4.0 * math.sin(math.pi * i / FRAMES)
    for first, last, _, jump in EVENTS.values():
        if jump and i >= (first + last + 1) // 2:
            x += jump * PERIOD
    return Pose(x, y, 0.41 + 2e-3 * math.sin(2 * math.pi * i / FRAMES), PERIOD / 6.5)


def frame_image(i: int) -> np.ndarray:
    first, last, kind, _ = next((e for e in EVENTS.values() if e[0] <= i <= e[1]),
                                (0, 0, 0.0, 0.0))
    fraction = kind if isinstance(kind, float) else 0.0
    image = render(TARGET, true_pose(i), (SIZE, SIZE), Degradations(occlusion=fraction, **CAMERA),
                   seed=i)
    v, u = np.mgrid[0:SIZE, 0:SIZE]
    if kind == "disc":
        r = DISC_RADIUS
        cu = -r + (SIZE + 2 * r) * (i - first + 0.5) / (last - first + 1)
        image[(u - cu) ** 2 + (v - SIZE / 2) ** 2 < r * r] = 0
    elif kind == "window":
        cu, cv = SIZE / 2 + 50 * math.cos(0.3 * i), SIZE / 2 + 50 * math.sin(0.3 * i)
        image[(u - cu) ** 2 + (v - cv) ** 2 > WINDOW_RADIUS**2] = 0
    return image


def measure(stack: Path, table: Path, *extra) -> float:
    t0 = time.perf_counter()
    code = subprocess.run([sys.executable, "-m", "phasepose.cli", "measure", str(stack),
                           "--bits", "12", "--period", "9", "--csv", str(table),
                           "--overwrite", *extra]).returncode
    if code not in (0, 1):
        raise SystemExit(f"phasepose measure failed with exit status {code}")
    return time.perf_counter() - t0


def compare(rows) -> dict:
    """Per event: frames, valid cold or tracked, largest error, wrong valid positions."""
    out = {}
    spans = dict(EVENTS, **{"outside": (None, None, None, None)})
    inside = {i for f, last, _, _ in EVENTS.values() for i in range(f, last + 1)}
    for name, (first, last, _, _) in spans.items():
        sel = [r for r in rows if (r["frame"] not in inside if first is None
                                   else first <= r["frame"] <= last)]
        valid = [r for r in sel if r["valid"]]
        errors = [max(abs(r["x"] - true_pose(r["frame"]).x), abs(r["y"] - true_pose(r["frame"]).y))
                  for r in valid]
        out[name] = {"frames": len(sel), "valid": len(valid),
                     "tracked": sum(r["tracked"] for r in sel),
                     "max_error_um": max(errors, default=None),
                     "wrong_valid": sum(e > 0.1 * PERIOD for e in errors)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/tracking"))
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args(argv)
    import tifffile

    args.out.mkdir(parents=True, exist_ok=True)
    stack = args.out / "stack.tif"
    t0 = time.perf_counter()
    tifffile.imwrite(stack, np.array([frame_image(i) for i in range(FRAMES)]), imagej=True,
                     metadata={"finterval": 0.05, "axes": "TYX"})
    summary = {"render_s": time.perf_counter() - t0}
    jobs = [] if args.jobs is None else ["--jobs", str(args.jobs)]
    for name, extra in (("cold", []), ("track", ["--track"])):
        table = args.out / f"{name}.csv"
        summary[name + "_s"] = measure(stack, table, *extra, *jobs)
        summary[name] = compare(read_table(table))
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"{'event':10s}{'frames':>8s}{'valid cold':>12s}{'valid tracked':>15s}"
          f"{'of which tracked':>18s}{'max error (nm)':>16s}{'wrong':>7s}")
    for name in summary["cold"]:
        c, t = summary["cold"][name], summary["track"][name]
        err = "" if t["max_error_um"] is None else f"{1e3 * t['max_error_um']:.1f}"
        print(f"{name:10s}{c['frames']:8d}{c['valid']:12d}{t['valid']:15d}{t['tracked']:18d}"
              f"{err:>16s}{c['wrong_valid'] + t['wrong_valid']:7d}")
    print(f"render {summary['render_s']:.1f} s, measure {summary['cold_s']:.1f} s, "
          f"measure --track {summary['track_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
